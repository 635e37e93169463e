"""Real hardware only: the driver Protocols (``interfaces``), clocks, the RPLIDAR driver
(``rplidar/``) and the motor backends (``motors/``). Nothing here imports the simulation;
the stand-ins the drivers can talk to live in :mod:`robot_agent.sim.devices`."""
