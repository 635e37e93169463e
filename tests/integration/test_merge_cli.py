"""``fleetmap merge`` end to end: files in, files and JSON out, exit codes 0, 2 and 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleetmap.cli import main
from merge_server.merging.se2 import Rigid2
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map, write_map
from tests.unit.merging.helpers import errors, willow_pair


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Rigid2]:
    d = tmp_path_factory.mktemp("maps")
    p = willow_pair(0.6, 21)
    write_map(d / "a.yaml", p.a, png=False)
    write_map(d / "b.yaml", p.b, png=False)
    return d / "a.yaml", d / "b.yaml", p.truth


def _empty(path: Path) -> Path:
    write_map(path, OccupancyGrid(np.zeros((120, 120), dtype=np.int8), 0.05), png=False)
    return path


def test_merge_prints_json_and_writes_outputs(
    pair_files: tuple[Path, Path, Rigid2], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b, truth = pair_files
    out = tmp_path / "merged.yaml"
    assert main(["merge", str(a), str(b), "-o", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == str(a)
    (m,) = doc["maps"]
    assert m["map"] == str(b) and m["placed"] is True and m["method"] in ("orb", "hough")
    assert set(m["transform"]) == {"x", "y", "theta"} and 0 < m["score"] <= 1
    t = Rigid2(m["transform"]["x"], m["transform"]["y"], m["transform"]["theta"])
    rot, trans = errors(t, truth, read_map(b))
    assert rot < 0.5 and trans < 2.0
    for name in ("merged.yaml", "merged.pgm", "merged.png", "merged_overlay.png"):
        assert (tmp_path / name).is_file(), name
    merged = read_map(out)
    ref = read_map(a)
    # the merged grid is on A's lattice and covers A
    assert merged.resolution == pytest.approx(ref.resolution)
    assert merged.width >= ref.width and merged.height >= ref.height


def test_unplaceable_map_exits_3_and_is_reported(
    pair_files: tuple[Path, Path, Rigid2], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b, _ = pair_files
    c = _empty(tmp_path / "c.yaml")
    code = main(["merge", str(a), str(b), str(c), "-o", str(tmp_path / "m.yaml"), "--json"])
    assert code == 3
    doc = json.loads(capsys.readouterr().out)
    placed = {Path(m["map"]).name: m["placed"] for m in doc["maps"]}
    assert placed == {"b.yaml": True, "c.yaml": False}
    assert doc["maps"][1]["reason"]
    assert (tmp_path / "m.yaml").is_file()  # the placed maps are still merged


def test_init_poses_place_a_map_in_metres(
    pair_files: tuple[Path, Path, Rigid2], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, _ = pair_files
    c = _empty(tmp_path / "c.yaml")
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"c.yaml": {"x": 1.5, "y": -2.0, "theta": 0.25}}))
    code = main(
        [
            "merge",
            str(a),
            str(c),
            "--init-poses",
            str(poses),
            "-o",
            str(tmp_path / "m.yaml"),
            "--json",
        ]
    )
    assert code == 0
    (m,) = json.loads(capsys.readouterr().out)["maps"]
    assert m["method"] == "init_pose"
    assert m["transform"] == {"x": 1.5, "y": -2.0, "theta": 0.25}


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json", "not valid JSON"),
        ('{"zzz.yaml": {"x": 0, "y": 0, "theta": 0}}', "'zzz.yaml' is not one of the maps"),
        ('{"c.yaml": {"x": 0, "y": "north", "theta": 0}}', "'y' must be a finite number"),
        ('{"a.yaml": {"x": 0, "y": 0, "theta": 0}}', "reference map"),
    ],
)
def test_bad_init_poses_exit_2_naming_the_problem(
    pair_files: tuple[Path, Path, Rigid2],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: str,
    needle: str,
) -> None:
    a, _, _ = pair_files
    c = _empty(tmp_path / "c.yaml")
    poses = tmp_path / "poses.json"
    poses.write_text(content)
    assert (
        main(["merge", str(a), str(c), "--init-poses", str(poses), "-o", str(tmp_path / "m.yaml")])
        == 2
    )
    err = capsys.readouterr().err
    assert needle in err and "poses.json" in err


def test_unreadable_map_exits_2_naming_the_file(
    pair_files: tuple[Path, Path, Rigid2], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, _, _ = pair_files
    missing = tmp_path / "nope.yaml"
    assert main(["merge", str(a), str(missing), "-o", str(tmp_path / "m.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: bad.pgm\nresolution: fast\norigin: [0, 0, 0]\n")
    (tmp_path / "bad.pgm").write_bytes(b"P5\n2 2\n255\n\x00\x00\x00\x00")
    assert main(["merge", str(a), str(bad), "-o", str(tmp_path / "m.yaml")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "resolution" in err
    assert not (tmp_path / "m.yaml").exists()


def test_human_readable_output(
    pair_files: tuple[Path, Path, Rigid2], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b, _ = pair_files
    assert main(["merge", str(a), str(b), "-o", str(tmp_path / "h.yaml")]) == 0
    out = capsys.readouterr().out
    assert f"reference: {a}" in out and "theta=" in out and "wrote" in out
