"""The merge server's state file keeps the maps robots left behind (retired) with the rest."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from merge_server.merging.engine import Placement
from merge_server.merging.se2 import Rigid2
from merge_server.state import load_fleet_state, save_fleet_state
from protocol.grid import OccupancyGrid
from protocol.gridcodec import decode_snapshot


def _grid(seed: int) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(40, 30))
    return OccupancyGrid(data, 0.05, 1.0, -2.0, 0.3)


def test_retired_maps_survive_a_save_and_load(tmp_path: Path) -> None:
    path = tmp_path / "merge-server.state"
    old, new, ref = _grid(1), _grid(2), _grid(3)
    snap = {
        "robots": {"r1": ("00000000000000a1", 4, ref), "r2": ("00000000000000b2", 2, new)},
        "engine": {"version": 1, "retired": {"r2@00000000000000b1": "r2"}},
        "placements": {
            "r1": Placement("r1", True, Rigid2(), 1.0, "reference"),
            "r2": Placement(
                "r2", True, Rigid2(1.0, 2.0, 0.5), 0.9, "orb", map_id="00000000000000b1"
            ),
        },
        "retired": {"r2@00000000000000b1": ("00000000000000b1", old)},
        "global": ("00000000000000ff", 7, ref),
    }
    save_fleet_state(path, snap)
    got, message = load_fleet_state(path)
    assert got is not None, message
    (node,) = got.retired
    assert node == "r2@00000000000000b1" and got.retired[node].map_id == "00000000000000b1"
    assert decode_snapshot(got.retired[node]).equals(old)
    assert got.robot_maps["r2"].map_id == "00000000000000b2"
    assert got.placements["r2"] == (1.0, 2.0, 0.5, 0.9, 0.0, 1.0)
    assert got.placement_maps == {"r2": "00000000000000b1"}  # the old map's, not r2's current
    assert got.engine_state["retired"] == {node: "r2"}
