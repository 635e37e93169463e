"""The user's umbrella CLI (``fleetmap ...``): the one place that composes robot_agent and
merge_server, which never import each other."""

__version__ = "0.1.0"
