"""The RPLIDAR driver (A1, A2, A3, C1, S1, S2) over serial: link, session, scan modes,
measurement decoding and revolutions; :class:`~robot_agent.hw.rplidar.driver.RPLidar` is
the :class:`~robot_agent.hw.interfaces.LidarDriver`."""
