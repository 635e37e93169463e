"""The README's main command, as a user runs it: ``fleetmap demo`` with its defaults (a
merge server and two robot agents as separate processes on loopback, in the bundled
world), scored against the simulator's ground truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import pytest

from protocol.mapfile import read_map

pytestmark = pytest.mark.slow


def _demo(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "fleetmap.cli", "demo", "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def _started_empty(out: Path, report: dict[str, Any]) -> None:
    """The run's merge server restored nothing (its log and status say so), and every
    placement it reports came after that robot's first map of this run."""
    log = (out / "logs" / "merge-server.log").read_text()
    assert "starting empty, no robot map or placement restored" in log, log[-2000:]
    assert "restored " not in log.replace("no robot map or placement restored", "")
    assert report["resumed"] is False
    assert report["server_restored"] == {"robot_maps": 0, "placements": 0}
    for r in report["robots"]:
        assert r["placed_after_s"] is not None and r["first_map_after_s"] is not None, r
        assert r["placed_after_s"] >= r["first_map_after_s"], r


def test_the_demo_merges_the_fleet_map(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = _demo(out)
    assert "merged: yes" in proc.stdout and "demo [" in proc.stderr  # table and progress bar
    report = json.loads((out / "report.json").read_text())
    assert report["merged"] and report["n_robots"] == 2
    assert report["exit_codes"] == {"robots": [0, 0], "server": 0}
    for r in report["robots"]:
        assert r["placed"], r
        assert r["scans"] > 100
        assert r["ate_aligned_m"] < 0.08, r  # the map's shape (TUM's ATE)
        assert r["ate_rms_m"] < 0.25, r  # in the true start frame: the frame's slow turn too
        assert r["map_bytes_per_s"] < 5000, r
        if r["robot"] != "r1":  # r1 is the reference; the error includes both maps' drift
            assert r["transform_error_deg"] < 2.0 and r["transform_error_m"] < 0.2, r
    # (latency and placement times are figures for benchmarks/demo_fleet.py, not asserted)
    _started_empty(out, report)
    grid = read_map(out / "global_map.yaml")
    assert (grid.data >= 0).sum() * grid.resolution**2 > 50.0  # m² of the house mapped
    img = cv2.imread(str(out / "global_map_paths.png"))
    assert img is not None and img.ndim == 3
    for rid in ("r1", "r2"):
        assert (out / rid / "truth.csv").exists()


def test_a_second_demo_into_the_same_folder_starts_empty(tmp_path: Path) -> None:
    """The first run leaves server and robot state in --out; the second must not pass it
    off as its own: no restored placement, every placement time from the second run."""
    out = tmp_path / "demo"
    _demo(out, "--duration", "40")
    first = json.loads((out / "report.json").read_text())
    assert (out / "server" / "merge-server.state").exists()  # there is state to restore
    _demo(out, "--duration", "40")
    second = json.loads((out / "report.json").read_text())
    assert second["merged"], second
    _started_empty(out, second)
    assert first["resumed"] is False and second["resumed"] is False
