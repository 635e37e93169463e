from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.statefile import StateFileError, load_or_move_aside, load_state, save_state


def _data() -> dict[str, object]:
    return {
        "pose": [1.0, 2.0, 0.5],
        "map_id": "abcd",
        "levels": [
            np.arange(12, dtype=np.float32).reshape(3, 4),
            np.array([[-1, 0, 100]], dtype=np.int8),
        ],
        "nested": {"seq": 7, "flags": np.array([True, False])},
    }


def test_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "state.bin"
    save_state(p, "agent", 1, _data())
    out = load_state(p, "agent", 1)
    assert out["pose"] == [1.0, 2.0, 0.5] and out["nested"]["seq"] == 7
    assert np.array_equal(out["levels"][0], np.arange(12, dtype=np.float32).reshape(3, 4))
    assert out["levels"][1].dtype == np.int8 and out["nested"]["flags"].dtype == bool


@pytest.mark.parametrize("damage", ["truncate", "flip", "magic", "empty"])
def test_damaged_files_are_detected_and_moved_aside(tmp_path: Path, damage: str) -> None:
    p = tmp_path / "state.bin"
    save_state(p, "agent", 1, _data())
    blob = bytearray(p.read_bytes())
    if damage == "truncate":
        blob = blob[: len(blob) // 2]
    elif damage == "flip":
        blob[-10] ^= 0x40
    elif damage == "magic":
        blob[0:4] = b"JUNK"
    else:
        blob = bytearray()
    p.write_bytes(bytes(blob))
    with pytest.raises(StateFileError):
        load_state(p, "agent", 1)
    data, msg = load_or_move_aside(p, "agent", 1)
    assert data is None and "moved aside" in msg
    assert not p.exists()
    (moved,) = list(tmp_path.iterdir())
    assert moved.read_bytes() == bytes(blob)  # kept byte for byte, never deleted


def test_wrong_kind_or_version(tmp_path: Path) -> None:
    p = tmp_path / "s"
    save_state(p, "server", 2, {})
    with pytest.raises(StateFileError, match="kind 'server'"):
        load_state(p, "agent", 2)
    with pytest.raises(StateFileError, match="version 2"):
        load_state(p, "server", 3)


def test_missing_file_is_not_an_error(tmp_path: Path) -> None:
    data, msg = load_or_move_aside(tmp_path / "none", "agent", 1)
    assert data is None and "no saved state" in msg
