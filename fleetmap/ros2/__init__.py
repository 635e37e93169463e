"""fleetmap in ROS 2, laptop side only: live through zenoh-bridge-ros2dds or rmw_zenoh
(``fleetmap ros2``), recorded as a rosbag2 with MCAP (``fleetmap record``) and back
(``fleetmap replay``). Robots never import this package."""
