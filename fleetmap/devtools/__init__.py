"""Helpers for offline tools, not for the daemons: a progress bar on stderr and /proc usage.
The CLI subcommands (``robot_agent/cli``, ``merge_server/cli``), ``fleetmap`` and the
benchmarks import them; the daemons and the algorithms never do."""
