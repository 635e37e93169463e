"""The worlds shipped with fleetmap (map_server maps, each with its SOURCE note)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["bundled_world"]


def bundled_world(name: str = "small_house") -> Path:
    """A bundled world's map_server YAML: ``small_house`` or ``bookstore``."""
    path = Path(str(resources.files(__name__) / f"{name}.yaml"))
    if not path.is_file():
        raise FileNotFoundError(f"no bundled world {name!r} at {path}")
    return path
