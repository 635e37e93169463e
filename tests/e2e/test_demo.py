"""The README's main command, as a user runs it: ``fleetmap demo`` with its defaults (a
merge server and two robot agents as separate processes on loopback, in the bundled
world), scored against the simulator's ground truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from protocol.mapfile import read_map

pytestmark = pytest.mark.slow


def test_the_demo_merges_the_fleet_map(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "fleetmap.cli", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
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
    assert report["latency_ms_median"] < 1000
    grid = read_map(out / "global_map.yaml")
    assert (grid.data >= 0).sum() * grid.resolution**2 > 50.0  # m² of the house mapped
    img = cv2.imread(str(out / "global_map_paths.png"))
    assert img is not None and img.ndim == 3
    for rid in ("r1", "r2"):
        assert (out / rid / "truth.csv").exists()
