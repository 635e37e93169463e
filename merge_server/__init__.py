"""The laptop's merge server: subscribes to every robot's map and publishes one global map."""

__version__ = "0.1.0"
