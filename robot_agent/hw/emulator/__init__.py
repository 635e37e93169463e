"""A byte-exact RPLIDAR emulator: device model, scenes, faults, fake serial port and pty.

Importing this package registers the ``rplidaremu://`` pyserial URL handler.
"""

from __future__ import annotations

import serial

from robot_agent.hw.emulator.device import DeviceModel, DeviceState, RequestRecord, Scene
from robot_agent.hw.emulator.emulated import SCHEME, EmulatedRPLidar
from robot_agent.hw.emulator.faults import Faults
from robot_agent.hw.emulator.profiles import PROFILES, DeviceProfile, ModeSpec, profile
from robot_agent.hw.emulator.scene import RoomScene, SmoothScene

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
]

if __name__ not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(__name__)
