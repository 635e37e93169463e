"""fleetmap.ros2 stays laptop side: nothing on a robot (robot_agent), in the merge server or
in protocol/ imports it, and it imports neither daemon."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_only_the_cli_reaches_the_ros2_package() -> None:
    offenders = [
        str(p.relative_to(ROOT))
        for pkg in ("robot_agent", "merge_server", "protocol")
        for p in (ROOT / pkg).rglob("*.py")
        if any(m == "fleetmap.ros2" or m.startswith("fleetmap.ros2.") for m in _imports(p))
    ]
    assert offenders == []


def test_the_ros2_package_imports_no_daemon() -> None:
    files = list((ROOT / "fleetmap" / "ros2").rglob("*.py"))
    assert len(files) >= 10
    for p in files:
        bad = [m for m in _imports(p) if m.split(".")[0] in ("robot_agent", "merge_server")]
        assert bad == [], (p, bad)
