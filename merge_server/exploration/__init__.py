"""Coordinated exploration on the global map: frontiers, their information gain, and which
robot goes where (pure algorithms: arrays in, small dataclasses out)."""
