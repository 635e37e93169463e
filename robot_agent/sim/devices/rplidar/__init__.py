"""A byte-exact RPLIDAR emulator: device model, scenes, faults, fake serial port and pty.

    emu = EmulatedRPLidar("A1", scene)          # real time; clock=VirtualClock() for tests
    lidar = RPLidar(emu.url, model="A1")        # the real driver, through serial_for_url
    link = emu.pty("/tmp/rplidar")              # or the same device on a pseudo-terminal

The scene contract: ``scene(angles, t) -> distances``; ``angles`` a float64 array of
REP-103 angles (rad, counter-clockwise, lidar frame, x = the device's 0° mark), ``t`` a
float (s, emulator clock: the middle sample of a span of at most 10 ms), distances in
metres (0, inf or nan = no return). Building an :class:`EmulatedRPLidar` registers the
``rplidaremu://`` pyserial URL handler (:func:`register_url_handler` does it alone).
"""

from __future__ import annotations

from robot_agent.sim.devices.rplidar.device import DeviceModel, DeviceState, RequestRecord, Scene
from robot_agent.sim.devices.rplidar.emulated import SCHEME, EmulatedRPLidar, register_url_handler
from robot_agent.sim.devices.rplidar.faults import Faults
from robot_agent.sim.devices.rplidar.profiles import PROFILES, DeviceProfile, ModeSpec, profile
from robot_agent.sim.devices.rplidar.scene import RoomScene, SmoothScene

__all__ = [
    "PROFILES",
    "SCHEME",
    "DeviceModel",
    "DeviceProfile",
    "DeviceState",
    "EmulatedRPLidar",
    "Faults",
    "ModeSpec",
    "RequestRecord",
    "RoomScene",
    "Scene",
    "SmoothScene",
    "profile",
    "register_url_handler",
]
