"""The omni base's control, pure: kinematics (body twist <-> wheel rates), acceleration
limits, the command watchdog, dead-reckoning odometry and the drive controller that steps
them; the daemon's drive train (``robot_agent.drivetrain``) runs it against the motors."""
