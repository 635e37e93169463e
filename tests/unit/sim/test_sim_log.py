"""``fleetmap sim-log`` end to end, and the interim log bundle it writes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fleetmap.cli import main
from robot_agent.sim.recording import LOG_FORMAT, NpzLogWriter, ScanRecord, read_log
from tests.unit.sim.worlds import BOOKSTORE


def test_sim_log_writes_the_log_the_truth_png_and_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs" / "run.npz"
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
    log = read_log(out)
    assert summary["scans"] == len(log.records) and 40 <= len(log.records) <= 46
    assert summary["png"] == str(out.with_suffix(".png"))
    assert log.meta["seed"] == 5 and log.meta["max_speed"] == 0.4
    assert log.meta["lidar"]["samples_per_turn"] == 360
    prev = -math.inf
    for r in log.records:
        assert r.t > prev and r.times[0] >= r.t  # stamped at the turn's first sample
        prev = r.t
        assert np.all((r.times >= r.t) & (r.times < r.t + 0.2))
        assert np.all((r.ranges >= 0.15) & (r.ranges <= 12.0)) and r.quality.dtype == np.uint8
        assert r.truth is not None and r.odometry is not None and r.truth_lidar is not None
    # truth at the scan stamps agrees with the full-rate trajectory
    k = len(log.records) // 2
    t = log.records[k].t
    x = float(np.interp(t, log.truth_t, log.truth_pose[:, 0]))
    assert log.records[k].truth is not None and log.records[k].truth[0] == pytest.approx(x)
    assert log.records[0].odometry == pytest.approx((0.0, 0.0, 0.0), abs=0.02)
    moved = np.hypot(*np.diff(log.truth_pose[:, :2], axis=0).T).sum()
    assert moved == pytest.approx(summary["distance_m"], abs=1e-3) and moved > 1.0
    img = cv2.imread(str(out.with_suffix(".png")))
    assert img is not None and img.shape == (384, 384, 3)
    assert (img[:, :, 2] > 150).sum() > 20  # the red path is drawn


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


def test_log_bundle_round_trip_and_damaged_files(tmp_path: Path) -> None:
    p = tmp_path / "l.npz"
    with NpzLogWriter(p, {"k": 1}) as w:
        w.write(
            ScanRecord(
                1.0,
                np.array([0.1, 0.2]),
                np.array([1.0, 2.0]),
                (0.0, 0.0, 0.0),
                (1.0, 2.0, 3.0),
                times=np.array([1.0, 1.1]),
                quality=np.array([40, 41], dtype=np.uint8),
            )
        )
        w.write(ScanRecord(2.0, np.array([0.3]), np.array([3.0])))
        w.write_truth(np.array([0.0, 1.0]), np.zeros((2, 3)))
    log = read_log(p)
    assert log.meta == {"k": 1} and len(log.records) == 2
    a, b = log.records
    assert a.ranges.tolist() == [1.0, 2.0] and a.truth == (1.0, 2.0, 3.0) and a.truth_lidar is None
    assert b.angles.tolist() == [0.3] and b.odometry is None and b.times.tolist() == [2.0]
    assert a.times.tolist() == [1.0, 1.1] and a.quality.tolist() == [40, 41]
    assert np.load(p)["format"] == LOG_FORMAT
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"bad\.npz: not a readable"):
        read_log(bad)
    np.savez(tmp_path / "other.npz", stamp=np.zeros(1))
    with pytest.raises(ValueError, match=r"other.npz: missing field\(s\) format"):
        read_log(tmp_path / "other.npz")
