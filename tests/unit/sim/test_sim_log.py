"""``fleetmap sim-log`` end to end, and the interim log bundle it writes."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fleetmap.cli import main
from robot_agent.scanlog.formats import open_log
from tests.unit.sim.worlds import BOOKSTORE


def test_sim_log_writes_the_log_the_truth_png_and_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs" / "run.fmlog"
    rc = main(
        [
            "sim-log",
            "--world",
            str(BOOKSTORE),
            "--duration",
            "8",
            "--out",
            str(out),
            "--seed",
            "5",
            "--speed",
            "0.4",
            "--turn-rate",
            "1.0",
        ]
    )
    assert rc == 0
    io = capsys.readouterr()
    summary = json.loads(io.out.strip().splitlines()[-1])
    assert "sim-log" in io.err  # the progress bar
    info = open_log(out)
    assert info.format == "fleetmap"
    records = list(info.records)
    assert summary["scans"] == len(records) and 40 <= len(records) <= 46
    assert summary["png"] == str(out.with_suffix(".png"))
    assert info.meta["seed"] == 5 and info.meta["max_speed"] == 0.4
    assert info.meta["lidar"]["samples_per_turn"] == 360
    assert info.meta["sensor_pose"] == [0.0, 0.0, 0.0] and info.meta["range_max"] == 12.0
    prev = -math.inf
    for r in records:
        assert r.stamp > prev and r.times is not None
        prev = r.stamp
        # stamped at the last sample
        assert np.all((r.times <= r.stamp) & (r.times > r.stamp - 0.2))
        assert np.all((r.ranges >= 0.15) & (r.ranges <= 12.0))
        assert r.truth is not None and r.odometry is not None
    # one turn (0.18 s) after the start: odometry is still near its origin
    assert records[0].odometry == pytest.approx((0.0, 0.0, 0.0), abs=0.2)
    moved = sum(
        math.hypot(b.truth[0] - a.truth[0], b.truth[1] - a.truth[1])  # type: ignore[index]
        for a, b in itertools.pairwise(records)
    )
    assert moved > 1.0 and moved == pytest.approx(summary["distance_m"], rel=0.2)
    img = cv2.imread(str(out.with_suffix(".png")))
    assert img is not None and img.shape == (384, 384, 3)
    assert (img[:, :, 2] > 150).sum() > 20  # the red path is drawn
    # the log replays through the SLAM with the truth it carries
    assert main(["slam", str(out), "--out", str(tmp_path / "slam"), "--quiet"]) == 0
    slam = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert slam["scans"] == len(records) and "ate_rms" in json.dumps(slam)


def test_sim_log_refuses_bad_input_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.yaml"
    assert main(["sim-log", "--world", str(missing), "--duration", "5", "--out", "x.npz"]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    args = ["sim-log", "--world", str(BOOKSTORE), "--duration", "1", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a.npz"), "--start=-10,-10,0"]) == 2
    assert "overlaps a wall" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*args, "--out", str(tmp_path / "a.npz"), "--start", "1,2"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["sim-log", "--world", str(BOOKSTORE), "--duration", "-3", "--out", "x.npz"])
    (tmp_path / "dir.npz").mkdir()
    assert main([*args, "--out", str(tmp_path / "dir.npz")]) == 1
    assert "cannot write" in capsys.readouterr().err
