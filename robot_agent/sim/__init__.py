"""The simulator: a robot with an RPLIDAR A1 and a kiwi base in any map_server map.

Modules (one concept each):

* ``world``       walls / free space / clearance of a map (:class:`World`)
* ``raycast``     vectorised exact ray casting (:class:`RayCaster`)
* ``trajectory``  timed poses, interpolated (:class:`PoseHistory`)
* ``lidar``       the A1 model (:class:`SimulatedLidar`, :class:`LidarSpec`) and the scene
                  adapter for the byte-exact emulator (:class:`LidarScene`)
* ``base``        the omni base with slip and walls (:class:`OmniBase`, :class:`BaseSpec`)
* ``autopilot``   automatic routes through the true world (:class:`Autopilot`), planned
                  and followed with :mod:`robot_agent.nav`
* ``truthlog``    the true and the estimated trajectory side by side
* ``devices``     the byte-exact RPLIDAR emulator and a fake GPIO chip
* ``worlds``      the bundled worlds (:func:`~robot_agent.sim.worlds.bundled_world`)
* ``simulation``  all of it on a virtual clock (:class:`Simulation`)
* ``realtime``    the same against a real clock for the agent (:class:`RealtimeSimulation`,
                  whose ``lidar()`` is a LidarDriver and ``set_wheel_rates`` the motors' target)
* ``render``  the PNG ``fleetmap sim-log`` writes (its log is a fleetmap scan log)
"""

from robot_agent.nav.routes import RouteSpec
from robot_agent.sim.autopilot import Autopilot
from robot_agent.sim.base import BaseSpec, OmniBase
from robot_agent.sim.lidar import LidarScene, LidarSpec, SimulatedLidar
from robot_agent.sim.raycast import RayCaster
from robot_agent.sim.realtime import RealtimeSimulation, SimLidarDriver
from robot_agent.sim.simulation import Simulation, random_start_poses
from robot_agent.sim.world import World

__all__ = [
    "Autopilot",
    "BaseSpec",
    "LidarScene",
    "LidarSpec",
    "OmniBase",
    "RayCaster",
    "RealtimeSimulation",
    "RouteSpec",
    "SimLidarDriver",
    "SimulatedLidar",
    "Simulation",
    "World",
    "random_start_poses",
]
