from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.errors import DecodeError
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map, read_map_yaml, write_map

DATA = Path(__file__).resolve().parents[1] / "data" / "maps"


def test_real_map_reads_with_ros_conventions() -> None:
    g = read_map(DATA / "aws_bookstore" / "map.yaml")
    assert (g.width, g.height, g.resolution) == (384, 384, 0.05)
    assert (g.origin_x, g.origin_y) == (-10.0, -10.0)
    values = set(np.unique(g.data).tolist())
    assert values <= {-1, 0, 100} and {-1, 0, 100} <= values
    # the PGM's top row is the map's last row
    raw = (DATA / "aws_bookstore" / "map.pgm").read_bytes()
    top_pixel = raw[-384 * 384]
    assert (g.data[-1, 0] == -1) == (top_pixel == 205)


def test_write_then_read_is_exact_for_trinary(tmp_path: Path) -> None:
    g = read_map(DATA / "aws_bookstore" / "map.yaml")
    written = write_map(tmp_path / "out.yaml", g)
    assert [p.name for p in written] == ["out.yaml", "out.pgm", "out.png"]
    back = read_map(tmp_path / "out.yaml")
    assert back.equals(g)


def test_png_maps_and_modes(tmp_path: Path) -> None:
    import cv2

    img = np.array([[0, 128, 255], [205, 30, 254]], dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "m.png"), img)
    base = "image: m.png\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\noccupied_thresh: 0.65\n"
    (tmp_path / "t.yaml").write_text(base + "free_thresh: 0.196\nnegate: 0\n")
    t = read_map(tmp_path / "t.yaml")
    assert t.data[1].tolist() == [100, -1, 0] and t.data[0].tolist() == [-1, 100, 0]
    (tmp_path / "n.yaml").write_text(base + "free_thresh: 0.196\nnegate: 1\n")
    n = read_map(tmp_path / "n.yaml")
    assert n.data[1].tolist() == [0, -1, 100]
    (tmp_path / "s.yaml").write_text(base + "free_thresh: 0.196\nmode: scale\n")
    s = read_map(tmp_path / "s.yaml")
    assert s.data[1, 1] == round(99 * ((1 - 128 / 255) - 0.196) / (0.65 - 0.196))
    (tmp_path / "r.yaml").write_text(base + "free_thresh: 0.196\nmode: raw\n")
    r = read_map(tmp_path / "r.yaml")
    assert r.data[1].tolist() == [0, -1, -1] and r.data[0].tolist() == [-1, 30, -1]


@pytest.mark.parametrize(
    ("yaml", "match"),
    [
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "missing key 'image'"),
        ("image: x.pgm\norigin: [0, 0, 0]\n", "missing key 'resolution'"),
        ("image: x.pgm\nresolution: -1\norigin: [0, 0, 0]\n", r":2: 'resolution'"),
        ("image: x.pgm\nresolution: 0.05\norigin: [0, 0]\n", r":3: 'origin'"),
        ("image: x.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n", r":4: 'mode'"),
        ("image: x.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nthis line is bad\n", r":4: expected"),
    ],
)
def test_bad_yaml_names_file_line_and_key(tmp_path: Path, yaml: str, match: str) -> None:
    (tmp_path / "bad.yaml").write_text(yaml)
    with pytest.raises(DecodeError, match=match) as e:
        read_map_yaml(tmp_path / "bad.yaml")
    assert "bad.yaml" in str(e.value)


def test_missing_and_truncated_images(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(DecodeError, match="not found"):
        read_map(tmp_path / "m.yaml")
    (tmp_path / "m.pgm").write_bytes(b"P5\n10 10\n255\n" + b"\x00" * 50)
    with pytest.raises(DecodeError, match="truncated"):
        read_map(tmp_path / "m.yaml")


def test_grid_world_cell_round_trip() -> None:
    g = OccupancyGrid.unknown(50, 40, 0.05, -1.0, 2.0, 0.3)
    cols, rows = np.meshgrid(np.arange(50), np.arange(40))
    x, y = g.cell_to_world(cols, rows)
    c2, r2 = g.world_to_cell(x, y)
    assert np.array_equal(c2, cols) and np.array_equal(r2, rows)
