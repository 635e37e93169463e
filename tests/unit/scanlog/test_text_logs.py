"""CARMEN and BreezySLAM readers, format detection: bad lines name their line number, a
truncated last line is skipped with a warning."""

from __future__ import annotations

import gzip
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from robot_agent.scanlog import ScanLogError, detect_format, open_log
from robot_agent.scanlog.carmen import carmen_angles, read_carmen
from robot_agent.scanlog.formats import count_records


def _flaser(k: int, n: int = 180) -> str:
    ranges = " ".join(f"{1.0 + 0.01 * i:.2f}" for i in range(n))
    x, y, th = 0.5 * k, 0.1 * k, 0.05 * k
    return f"FLASER {n} {ranges} {x} {y} {th} {x} {y} {th} {10.0 + k:.4f} host {10.0 + k:.4f}"


def _carmen(lines: int = 4, neff: bool = True) -> str:
    out = [
        "# message formats defined: PARAM SYNC ODOM FLASER",
        "PARAM robot_front_laser_max 30.0 x 0",
    ]
    for k in range(lines):
        out.append(f"ODOM {0.5 * k} 0 0 0 0 0 {9.5 + k} host {9.5 + k}")
        out.append(_flaser(k))
        if neff:
            out.append("NEFF 10")
    return "\n".join(out) + "\n"


def test_carmen_reads_flaser_with_angles_odometry_and_truth(tmp_path: Path) -> None:
    path = tmp_path / "a.log"
    path.write_text(_carmen())
    info = open_log(path)
    recs = list(info.records)
    assert info.format == "carmen" and len(recs) == 4 == count_records(path, "carmen")
    assert info.meta["range_max"] == 30.0
    r = recs[2]
    assert r.stamp == 12.0 and r.odometry == (1.0, 0.2, 0.1)
    assert r.truth == (1.0, 0.2, 0.1)  # GMapping-corrected log (NEFF lines): FLASER is truth
    assert r.angles[0] == pytest.approx(-math.pi / 2)
    assert np.diff(r.angles) == pytest.approx(np.full(179, math.radians(1)))
    assert r.ranges[3] == pytest.approx(1.03)


def test_carmen_without_neff_has_no_truth_and_gz_is_read(tmp_path: Path) -> None:
    path = tmp_path / "a.log.gz"
    with gzip.open(path, "wt") as f:
        f.write(_carmen(neff=False))
    recs = list(open_log(path).records)
    assert len(recs) == 4 and all(r.truth is None for r in recs)
    assert detect_format(path) == "carmen"


def test_carmen_robotlaser1_gives_its_own_angles(tmp_path: Path) -> None:
    n = 5
    line = (
        f"ROBOTLASER1 0 -1.0 2.0 0.5 30 0.01 0 {n} 1 2 3 4 5 0 "
        "0.1 0.2 0.3 1.0 2.0 0.5 0 0 0 0 0 77.5 host 77.5"
    )
    path = tmp_path / "r.log"
    path.write_text(line + "\n")
    (r,) = list(read_carmen(path))
    assert r.angles == pytest.approx([-1.0, -0.5, 0.0, 0.5, 1.0])
    assert r.odometry == (1.0, 2.0, 0.5) and r.stamp == 77.5


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("FLASER 180 1 2 3", "FLASER: expected 180 ranges, the line has only 3"),
        ("FLASER x 1 2", "FLASER: beam count is not a number: 'x'"),
        ("FLASER 3 1 2 zz 0 0 0 0 0 0 1 h 1", "FLASER: range 'zz' is not a number"),
        ("FLASER 2 1 2 0 0 0 0 0 0", "FLASER: missing ipc timestamp"),
        ("ODOM 1 2", "ODOM: missing odometry theta"),
    ],
)
def test_carmen_bad_lines_name_the_line(tmp_path: Path, bad: str, message: str) -> None:
    path = tmp_path / "bad.log"
    lines = _carmen(2).splitlines()
    lines.insert(3, bad)  # line 4
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScanLogError, match=f"bad.log:4: {message}"):
        list(read_carmen(path))


def test_carmen_truncated_last_line_is_skipped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "cut.log"
    text = _carmen(3)
    path.write_text(text + _flaser(3)[:400])  # the recorder died mid-line
    with caplog.at_level(logging.WARNING):
        recs = list(read_carmen(path))
    assert len(recs) == 3
    assert "truncated last line skipped" in caplog.text and "cut.log:12" in caplog.text


def test_carmen_angle_conventions() -> None:
    assert carmen_angles(181)[-1] == pytest.approx(math.pi / 2)
    assert carmen_angles(360)[-1] == pytest.approx(math.radians(89.5))
    assert carmen_angles(361)[180] == pytest.approx(0.0)


def _dat_line(k: int, left: int, right: int, beams: int = 682) -> str:
    head = [str(1_000_000 + 100_000 * k), "0", str(left), str(right)] + ["0"] * 20
    ranges = [str(1000 + (i % 7)) if i % 11 else "0" for i in range(beams + 1)]
    return " ".join(head + ranges)


def test_breezyslam_reads_scans_and_integrates_odometry(tmp_path: Path) -> None:
    path = tmp_path / "exp.dat"
    # 2000 ticks = 180 degrees of wheel: pi * 0.077 m per 2000 ticks
    lines = [_dat_line(0, 0, 0), _dat_line(1, 2000, 2000), _dat_line(2, 2000, 4000)]
    path.write_text("\n".join(lines) + "\n")
    info = open_log(path)
    recs = list(info.records)
    assert info.format == "breezyslam" and len(recs) == 3
    assert info.meta["sensor_pose"] == [0.145, 0.0, 0.0]
    r1, r2 = recs[1], recs[2]
    assert r1.stamp == pytest.approx(1.1)
    assert len(r1) == 682 and r1.ranges[0] == 0.0 and r1.ranges[1] == pytest.approx(1.001)
    assert r1.angles[0] == pytest.approx(math.radians(-120)) and r1.angles[-1] == pytest.approx(
        math.radians(120)
    )
    # BreezySLAM's rover: forward = r (a_l + a_r), turn = r (a_r - a_l) / half_axle
    assert r1.odometry is not None and r1.odometry[0] == pytest.approx(2 * math.pi * 0.077)
    assert r2.odometry is not None and r2.odometry[2] == pytest.approx(
        math.pi * 0.077 / 0.165
    )  # only the right wheel moved: a left turn
    assert r1.times is not None and r1.times[-1] == pytest.approx(r1.stamp)
    assert r1.times[0] < r1.stamp - 0.06


def test_breezyslam_bad_and_truncated_lines(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "exp.dat"
    bad = _dat_line(1, 0, 0).split()
    bad[30] = "oops"
    path.write_text(_dat_line(0, 0, 0) + "\n" + " ".join(bad) + "\n")
    with pytest.raises(ScanLogError, match=r"exp.dat:2: field 31 is not a number: 'oops'"):
        list(open_log(path).records)
    path.write_text(_dat_line(0, 0, 0) + "\n" + _dat_line(1, 0, 0)[:900])
    with caplog.at_level(logging.WARNING):
        recs = list(open_log(path, "breezyslam").records)
    assert len(recs) == 1 and "exp.dat:2: truncated last line skipped" in caplog.text


def test_unknown_formats_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("hello\nworld\n")
    with pytest.raises(ScanLogError, match="cannot tell the log format"):
        open_log(path)
    with pytest.raises(ScanLogError, match="no such file"):
        open_log(tmp_path / "missing.log")
