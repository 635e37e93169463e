"""``fleetmap merge`` on ``fleetmap slam`` session directories: one simulated tour cut into
two overlapping sessions, each mapped by the graph SLAM, merged through the fleet graph;
exit codes 0, 2 (an unreadable session, named) and 3 (a session of another building)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fleetmap.cli import main
from fleetmap.devtools.synthetic.slam_world import OFFICE_TOUR, corridor, drive, office
from merge_server.merging.se2 import Rigid2
from protocol.mapfile import read_map
from robot_agent.scanlog import ScanLogWriter, ScanRecord
from robot_agent.slam.scan import Scan

Runs = list[tuple[Scan, tuple[float, float, float]]]
Tour = tuple[Runs, Runs, Runs, Rigid2]


def _session(d: Path, name: str, runs: Runs, capsys: pytest.CaptureFixture[str]) -> Path:
    log = d / f"{name}.fmlog"
    with ScanLogWriter(log, {"robot": name, "lidar": "rplidar-a1", "range_max": 12.0}) as w:
        for scan, truth in runs:
            w.write(ScanRecord(scan, truth=truth))
    out = d / name
    assert main(["slam", str(log), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    return out


@pytest.fixture(scope="module")
def tour() -> Tour:
    """The office tour cut into A (the first 60 %) and B (the last 60 %), a corridor drive
    (another building), and B's true map frame in A's."""
    runs = drive(office(), OFFICE_TOUR)
    n = len(runs)
    a, b = runs[: n * 6 // 10], runs[n * 4 // 10 :]
    other = drive(corridor(), [(0.0, 0.0), (12.0, 0.0)], max_scans=80)
    return a, b, other, Rigid2(*a[0][1]).inverse() @ Rigid2(*b[0][1])


def test_two_sessions_merge_through_the_graph(
    tour: Tour, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b, _, truth = tour
    sa, sb = _session(tmp_path, "a", a, capsys), _session(tmp_path, "b", b, capsys)
    out = tmp_path / "merged.yaml"
    assert main(["merge", str(sa), str(sb), "-o", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == str(sa)
    ra, rb = doc["sessions"]
    assert ra["placed"] and rb["placed"] and rb["constraints"] >= 2
    t = Rigid2(rb["transform"]["x"], rb["transform"]["y"], rb["transform"]["theta"])
    dist, dth = t.distance_to(truth)
    assert dist < 0.1 and math.degrees(dth) < 1.0, (t, truth)
    assert len(rb["submap_poses"]) == rb["submaps"]
    # the optimized trajectory of B, in A's frame, follows B's true path
    frame = Rigid2(*a[0][1]).inverse()
    true_at = {round(scan.stamp, 6): Rigid2(*pose) for scan, pose in b}
    errs = []
    for stamp, x, y, _ in rb["trajectory"]:
        p = frame @ true_at[round(stamp, 6)]
        errs.append(math.hypot(p.x - x, p.y - y))
    assert len(errs) > 20 and max(errs) < 0.15, max(errs)
    merged = read_map(out)
    assert merged.width * merged.resolution > 10.0  # both halves of the 14 m office
    assert set(doc["outputs"]) >= {str(out)}


def test_a_session_of_another_building_exits_3(
    tour: Tour, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, other, _ = tour
    sa, so = _session(tmp_path, "a", a, capsys), _session(tmp_path, "c", other, capsys)
    assert main(["merge", str(sa), str(so), "-o", str(tmp_path / "m.yaml"), "--json"]) == 3
    (_, rc) = json.loads(capsys.readouterr().out)["sessions"]
    assert rc["placed"] is False and rc["reason"]


def test_an_unreadable_session_exits_2_naming_the_file(
    tour: Tour, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, _, _ = tour
    sa = _session(tmp_path, "a", a, capsys)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "graph.json").write_text('{"format": "fleetmap-graph", "version": 7}')
    assert main(["merge", str(sa), str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad / "graph.json") in err and "version" in err
    assert main(["merge", str(sa), str(tmp_path / "nowhere.yaml")]) == 2
    assert "give either session directories or map files" in capsys.readouterr().err
