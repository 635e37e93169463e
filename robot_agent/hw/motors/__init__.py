"""Motor backends behind :class:`~robot_agent.hw.interfaces.MotorDriver`: the registry that
maps a config name to a backend, H-bridges over GPIO, and the adaptor that drives a
simulated base."""
