"""MergeEngine: pinned reference, temporal stability, unplaced robots, persistence."""

from __future__ import annotations

import json
import math

import numpy as np

from merge_server.merging.engine import MergeEngine
from merge_server.merging.gridmap import GridMap
from merge_server.merging.se2 import Rigid2
from tests.unit.merging.helpers import errors, featureless, grid, willow_pair


def _grown(g: GridMap, keep: float) -> GridMap:
    """The same map with only the first ``keep`` of its columns explored (a map that grows)."""
    d = g.data.copy()
    d[:, int(d.shape[1] * keep) :] = -1
    return GridMap(d, g.resolution, g.origin)


def test_reference_is_pinned_even_before_its_map_arrives() -> None:
    p = willow_pair(0.6, 11)
    eng = MergeEngine(reference="b")
    eng.update("a", grid(p.a))
    first = eng.solve()
    assert not first["a"].placed and "reference" in first["a"].reason
    eng.update("b", grid(p.b))
    out = eng.solve()
    assert eng.reference == "b"
    assert out["b"].method == "reference" and out["b"].transform == Rigid2()
    assert out["a"].placed and out["a"].transform is not None
    rot, trans = errors(out["a"].transform.inverse(), p.truth, p.b)
    assert rot < 0.5 and trans < 1.5


def test_reference_frame_and_transforms_stay_put_while_maps_grow() -> None:
    p = willow_pair(0.6, 12)
    eng = MergeEngine()
    eng.update("a", _grown(grid(p.a), 0.7))
    eng.update("b", grid(p.b))
    t1 = eng.solve()["b"].transform
    f1 = eng.fuse()
    assert t1 is not None and f1 is not None
    eng.update("a", grid(p.a))  # robot a explored more
    out = eng.solve()
    t2 = out["b"].transform
    f2 = eng.fuse()
    assert t2 is not None and f2 is not None
    assert out["a"].transform == Rigid2()
    dt, dth = t1.distance_to(t2)
    assert dt < 0.5 * 0.05 and dth < math.radians(0.2)  # no jump: at most a sub-cell refinement
    # the merged lattice is the reference's: cell boundaries do not move as the map grows
    shift = np.array([f2.grid.origin.x - f1.grid.origin.x, f2.grid.origin.y - f1.grid.origin.y])
    np.testing.assert_allclose(shift / 0.05, np.round(shift / 0.05), atol=1e-9)


def test_a_fuse_only_update_keeps_the_placement_and_grows_the_global_map() -> None:
    p = willow_pair(0.6, 12)
    eng = MergeEngine()
    eng.update("a", grid(p.a))
    eng.update("b", _grown(grid(p.b), 0.6), reestimate=False)  # new: estimated anyway
    t1 = eng.solve()["b"].transform
    f1 = eng.fuse()
    assert t1 is not None and f1 is not None
    eng.update("b", grid(p.b), reestimate=False)
    out = eng.solve()
    f2 = eng.fuse()
    assert f2 is not None and out["b"].transform == t1  # not moved, not re-estimated
    assert (f2.grid.data >= 0).sum() > (f1.grid.data >= 0).sum()  # but b's new part is in


def test_an_unplaced_robot_waits_for_its_estimate() -> None:
    eng = MergeEngine()
    p = willow_pair(0.6, 11)
    eng.update("a", grid(p.a))
    eng.update("b", featureless())
    assert not eng.solve()["b"].placed
    eng.update("b", grid(p.b), reestimate=False)  # a fuse-only update: no pair work
    assert not eng.solve()["b"].placed
    eng.update("b", grid(p.b))
    assert eng.solve()["b"].placed


def test_a_worse_estimate_never_replaces_a_better_one() -> None:
    p = willow_pair(0.6, 13)
    eng = MergeEngine()
    eng.update("a", grid(p.a))
    eng.update("b", grid(p.b))
    before = eng.solve()["b"]
    assert before.placed
    # robot b's next map is much worse (walls dropped, noise): its estimate must not win
    rng = np.random.default_rng(0)
    d = p.b.data.copy()
    walls = np.nonzero(d >= 65)
    drop = rng.random(len(walls[0])) < 0.5
    d[walls[0][drop], walls[1][drop]] = 0
    free = np.nonzero(d == 0)
    salt = rng.random(len(free[0])) < 0.02
    d[free[0][salt], free[1][salt]] = 100
    eng.update("b", GridMap(d, p.b.resolution, grid(p.b).origin))
    after = eng.solve()["b"]
    assert after.placed and after.transform == before.transform


def test_a_better_estimate_replaces_a_poor_kept_one() -> None:
    p = willow_pair(0.6, 14)
    poor = p.truth @ Rigid2(0.15, -0.1, math.radians(1.5))
    eng = MergeEngine(reference="a")
    eng.load_state(
        {
            "version": 1,
            "reference": "a",
            "edges": [
                {
                    "a": "a",
                    "b": "b",
                    "x": poor.x,
                    "y": poor.y,
                    "theta": poor.theta,
                    "score": 0.9,
                    "weight": 0.9,
                    "method": "orb",
                }
            ],
        }
    )
    eng.update("a", grid(p.a))
    eng.update("b", grid(p.b))
    t = eng.solve()["b"].transform
    assert t is not None
    rot, trans = errors(t, p.truth, p.b)
    assert rot < 0.5 and trans < 1.5


def test_unplaced_robot_is_reported_not_dropped_and_init_pose_places_it() -> None:
    p = willow_pair(0.6, 15)
    eng = MergeEngine()
    eng.update("a", grid(p.a))
    eng.update("b", grid(p.b))
    eng.update("c", featureless())
    out = eng.solve()
    assert set(out) == {"a", "b", "c"}
    assert out["b"].placed and not out["c"].placed and out["c"].reason
    fused = eng.fuse()
    assert fused is not None and set(fused.layers) == {"a", "b"}
    pose = Rigid2(3.0, -1.0, 0.4)
    eng.set_initial_pose("c", pose)
    c = eng.solve()["c"]
    assert c.placed and c.method == "init_pose" and c.transform == pose


def test_state_round_trips_through_json() -> None:
    p = willow_pair(0.6, 16)
    eng = MergeEngine()
    eng.update("a", grid(p.a))
    eng.update("b", grid(p.b))
    t = eng.solve()["b"].transform
    saved = json.loads(json.dumps(eng.state()))
    again = MergeEngine()
    again.load_state(saved)
    again.update("a", grid(p.a))
    again.update("b", grid(p.b))
    assert again.reference == "a"
    assert again.solve()["b"].transform == t


def test_bad_state_names_the_field() -> None:
    eng = MergeEngine()
    try:
        eng.load_state({"version": 1, "edges": [{"a": "x", "b": "y", "x": 0.0}]})
    except ValueError as e:
        assert "edges[0]" in str(e)
    else:
        raise AssertionError("bad state accepted")
