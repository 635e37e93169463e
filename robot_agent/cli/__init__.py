"""Subcommands of the `fleetmap` CLI that belong to the robot side (lidar, slam, sim)."""
