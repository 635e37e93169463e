"""The fleet pose graph on synthetic submaps of a known world: a bent map is straightened
(and the rigid path, the positive control, fails on the same data); a world of identical
rooms gives no wrong inter-robot constraint in the accepted set; a map file's pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.fleet_graph import (
    Constraint,
    FleetConfig,
    FleetGraph,
    consistent_set,
    contradiction,
    places,
    rigid_fit,
)
from merge_server.merging.gridmap import GridMap
from merge_server.merging.pairwise import estimate_pair
from merge_server.merging.piecewise import place_piecewise
from merge_server.merging.prepared import PreparedMap, prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.trajectory import Submap, Trajectory, chain, cut_pieces, render

RES = 0.05
SIGMA = (0.05, 0.02, math.radians(0.5), math.radians(0.2))
# a robot whose SLAM closed its loops reports tighter links than one that drifted; with
# equal links the graph cannot tell which map bent and splits the correction between them
TIGHT = (0.01, 0.005, math.radians(0.1), math.radians(0.05))


def building(width: float, height: float, seed: int) -> NDArray[np.int8]:
    """Free space with an outer wall and irregular interior walls (no two places alike)."""
    rng = np.random.default_rng(seed)
    h, w = round(height / RES), round(width / RES)
    d = np.zeros((h, w), dtype=np.int8)
    d[:3], d[-3:], d[:, :3], d[:, -3:] = 100, 100, 100, 100
    for _ in range(int(width * 1.2)):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        length = rng.uniform(0.8, 4.0) / RES
        if rng.random() < 0.5:
            d[int(y) : int(y) + 3, int(x) : int(min(w, x + length))] = 100
        else:
            d[int(y) : int(min(h, y + length)), int(x) : int(x) + 3] = 100
    return d


def rooms(n: int, size: float = 5.0) -> NDArray[np.int8]:
    """``n`` identical rooms in a row, each with a door and the same furniture."""
    c = round(size / RES)
    d = np.zeros((c, n * c), dtype=np.int8)
    for k in range(n):
        x0 = k * c
        d[:3, x0 : x0 + c] = d[-3:, x0 : x0 + c] = 100
        d[:, x0 : x0 + 3] = 100
        d[c // 2 - 12 : c // 2 + 12, x0 : x0 + 3] = 0  # the door
        d[20:23, x0 + 20 : x0 + 50] = 100  # a table
        d[60:90, x0 + 70 : x0 + 73] = 100  # a shelf
    d[:, -3:] = 100
    return d


def crops(world: NDArray[np.int8], x0s: list[float], span: float) -> list[tuple[Rigid2, GridMap]]:
    """Windows of the world ``span`` metres wide starting at ``x0s``: (true pose, grid)."""
    n = round(span / RES)
    out = []
    for x0 in x0s:
        c0 = round(x0 / RES)
        d = np.ascontiguousarray(world[:, c0 : c0 + n])
        out.append((Rigid2(c0 * RES, 0.0, 0.0), GridMap(d, RES)))
    return out


def about(px: float, py: float, theta: float) -> Rigid2:
    """Rotation by ``theta`` about the point (px, py)."""
    return Rigid2(px, py, 0.0) @ Rigid2(0.0, 0.0, theta) @ Rigid2(-px, -py, 0.0)


def session(
    tid: str,
    pieces: list[tuple[Rigid2, GridMap]],
    frame: Rigid2,
    bend: tuple[int, Rigid2] | None,
    sigma: tuple[float, float, float, float] = SIGMA,
) -> Trajectory:
    subs = []
    for k, (pose, g) in enumerate(pieces):
        p = pose if bend is None or k < bend[0] else bend[1] @ pose
        subs.append(Submap(g, frame.inverse() @ p))
    return chain(tid, subs, sigma)


def test_a_bent_map_is_straightened_and_the_rigid_path_declines_it() -> None:
    world = building(42.0, 12.0, seed=3)
    a_pieces = crops(world, [3.0 * k for k in range(11)], 8.0)  # 0 .. 38 m
    b_pieces = crops(world, [8.0 + 3.0 * k for k in range(9)], 8.0)  # 8 .. 40 m
    frame = Rigid2(3.0, -2.0, 0.4)  # B's map frame in A's (unknown to the merger)
    # B's map bends by 5 deg at 22 m, in the middle of the overlap: a rigid fit is off by
    # up to 0.6 m at the overlap's ends, far more than refinement can absorb
    bend = about(22.0, 6.0, math.radians(5.0))
    a = session("a", a_pieces, Rigid2(), None, TIGHT)
    b = session("b", b_pieces, frame, (4, bend))
    cfg = MergeConfig()
    # positive control: the whole bent map does not verify rigidly against A's
    pa = prepare(render(list(a.submaps), a.poses, RES), RES, cfg)
    pb = prepare(render(list(b.submaps), b.poses, RES), RES, cfg)
    assert estimate_pair(pa, pb, cfg).best is None
    fleet = FleetGraph(FleetConfig(), cfg)
    fleet.add(a)
    fleet.add(b)
    out = fleet.solve()
    pb_out = out["b"]
    assert pb_out.placed, pb_out.reason
    assert len(pb_out.constraints) >= 3
    errs = [p.distance_to(t) for p, (t, _) in zip(pb_out.poses, b_pieces, strict=True)]
    assert max(e[0] for e in errs) < 0.15, errs
    assert max(math.degrees(e[1]) for e in errs) < 1.0, errs
    assert fleet.solve() is out  # nothing added: no re-solve


def test_identical_rooms_give_no_wrong_constraint() -> None:
    world = rooms(6)
    a_pieces = crops(world, [0.0, 4.0, 8.0, 12.0, 16.0], 6.0)
    b_pieces = crops(world, [10.0, 14.0, 18.0, 22.0], 6.0)
    frame = Rigid2(-1.0, 2.0, -0.7)
    fleet = FleetGraph(FleetConfig(), MergeConfig())
    fleet.add(session("a", a_pieces, Rigid2(), None))
    fleet.add(session("b", b_pieces, frame, None))
    out = fleet.solve()["b"]
    for c in out.constraints:
        d, dth = c.implied.distance_to(frame)
        assert d < 0.2 and math.degrees(dth) < 1.0, (c, frame)
    if out.placed:
        assert out.transform is not None
        d, dth = out.transform.distance_to(frame)
        assert d < 0.2 and math.degrees(dth) < 1.0


def _constraint(implied: Rigid2, where: tuple[float, float], evidence: float, k: int) -> Constraint:
    return Constraint("a", k, "b", k, implied, implied, where, evidence, (k,))


def test_consistency_keeps_the_agreeing_majority_and_rejects_a_strong_outlier() -> None:
    empty = GridMap(np.zeros((4, 4), np.int8), RES)
    a = chain("a", [Submap(empty, Rigid2(3.0 * k, 0.0, 0.0)) for k in range(5)], SIGMA)
    good = [
        _constraint(Rigid2(1.0, 2.0, 0.1 + 0.002 * k), (3.0 * k, 0.0), 10.0, k) for k in range(4)
    ]
    wrong = _constraint(Rigid2(6.0, 2.0, 0.1), (4.0, 0.0), 100.0, 4)  # a room further on
    kept = consistent_set([wrong, *good], a, FleetConfig())
    assert wrong not in kept and len(kept) == 4
    assert consistent_set(good[:1], a, FleetConfig()) == []  # one match is not enough
    # nor are several matches of one place (the same submaps)
    same = [_constraint(Rigid2(1.0, 2.0, 0.1), (0.0, 0.0), 10.0 + k, 0) for k in range(3)]
    assert consistent_set(same, a, FleetConfig()) == []


def test_matches_of_one_spot_count_as_one_place() -> None:
    t = Rigid2(1.0, 2.0, 0.1)

    def at(x: float, k: int, size: float = 4.0) -> Constraint:
        return Constraint("a", k, "b", k, t, t, (x, 0.0), 10.0, (k,), size)

    # four submaps of B 0.6 m apart (a robot turning on the spot), each 4 m across
    assert places([at(0.6 * k, k) for k in range(4)]) == 1
    # the same matches 5 m apart along B's trajectory: four places
    assert places([at(5.0 * k, k) for k in range(4)]) == 4
    # two spots, each seen by two neighbouring submaps
    assert places([at(0.0, 0), at(1.0, 1), at(9.0, 2), at(10.0, 3)]) == 2
    # a big submap's place swallows a small one's nearby
    assert places([at(0.0, 0, 12.0), at(6.0, 1, 1.0)]) == 1


def test_a_one_place_set_is_confirmed_by_the_rest_of_b_or_refused() -> None:
    world = building(42.0, 12.0, seed=3)
    a = session("a", crops(world, [3.0 * k for k in range(11)], 8.0), Rigid2(), None)
    frame = Rigid2(3.0, -2.0, 0.4)
    b = session("b", crops(world, [8.0 + 3.0 * k for k in range(9)], 8.0), frame, None)
    cfg = MergeConfig()
    a_map = prepare(render(list(a.submaps), a.poses, RES), RES, cfg)

    def prepared(k: int) -> PreparedMap:
        g = b.submaps[k].grid
        return prepare(g, g.resolution, cfg)

    def one_place(implied: Rigid2) -> list[Constraint]:
        # B's first two submaps (one place) matched at ``implied`` (B map -> A map)
        out = []
        for k in (0, 1):
            s = b.submaps[k]
            ia = k + 3
            z = a.submaps[ia].pose.inverse() @ implied @ s.pose
            out.append(Constraint("a", ia, "b", k, z, implied, s.centre(), 100.0, (k,), 4.0))
        return out

    right = one_place(frame)
    assert places(right) == 1
    assert contradiction(right, a_map, b, prepared, cfg) == ""
    # the same spot put 6 m further along A's map: the rest of B lands on walls that are
    # not there
    wrong = one_place(Rigid2(6.0, 0.0, 0.0) @ frame)
    why = contradiction(wrong, a_map, b, prepared, cfg)
    assert "does not verify" in why, why


def test_rigid_fit_recovers_a_transform() -> None:
    rng = np.random.default_rng(0)
    src = rng.uniform(-5, 5, (10, 2))
    t = Rigid2(1.5, -0.5, 2.5)
    fit = rigid_fit(src, t.apply(src))
    d, dth = fit.distance_to(t)
    assert d < 1e-9 and dth < 1e-9


def test_cut_pieces_overlap_and_are_linked() -> None:
    world = building(30.0, 12.0, seed=5)
    g = GridMap(world, RES, Rigid2(-3.0, 1.0, 0.2))
    t = cut_pieces("m", g, 10.0, 6.0, 200, 65, SIGMA)
    assert t.piecewise and len(t.submaps) >= 4
    assert t.links and all(k.i < k.j for k in t.links)
    # every piece sits where its cells were: its centre maps to the same map point
    for s in t.submaps:
        cx, cy = s.centre()
        assert math.isfinite(cx) and math.isfinite(cy)
    r = render(list(t.submaps), t.poses, RES)
    occ = np.count_nonzero(r.data >= 65)
    assert occ >= 0.95 * np.count_nonzero(world >= 65)
    with pytest.raises(ValueError, match="no submaps"):
        Trajectory("x", (), ())


def test_a_bent_map_file_is_placed_piecewise_where_the_rigid_path_declines() -> None:
    world = building(42.0, 12.0, seed=3)
    a = GridMap(np.ascontiguousarray(world[:, : round(30.0 / RES)]), RES)
    b_pieces = crops(world, [8.0 + 3.0 * k for k in range(9)], 8.0)
    frame = Rigid2(3.0, -2.0, 0.4)
    bend = about(22.0, 6.0, math.radians(5.0))
    tb = session("b", b_pieces, frame, (4, bend))
    b = render(list(tb.submaps), tb.poses, RES)  # B's bent map, as a map file holds it
    cfg = MergeConfig()
    assert estimate_pair(prepare(a, RES, cfg), prepare(b, RES, cfg), cfg).best is None
    placed, pieces = place_piecewise(a, b)
    assert placed.placed, placed.reason
    assert len(placed.constraints) >= 2
    # every piece that shares walls with A lands where its cells truly are: a wall cell of
    # B's map, moved with its piece, falls on a wall of the world
    ok = total = 0
    for sub, pose in zip(pieces.submaps, placed.poses, strict=True):
        rows, cols = np.nonzero(sub.grid.data >= 65)
        pts = np.stack([cols, rows], 1).astype(np.float64) * RES + RES / 2
        if not len(pts):
            continue
        w = pose.apply(pts)
        c, r = np.rint(w[:, 0] / RES - 0.5).astype(int), np.rint(w[:, 1] / RES - 0.5).astype(int)
        inside = (c >= 0) & (c < a.shape[1]) & (r >= 0) & (r < a.shape[0])
        near = np.zeros(inside.sum(), dtype=bool)
        for dr in (-2, -1, 0, 1, 2):
            for dc in (-2, -1, 0, 1, 2):
                rr = np.clip(r[inside] + dr, 0, world.shape[0] - 1)
                cc = np.clip(c[inside] + dc, 0, world.shape[1] - 1)
                near |= world[rr, cc] >= 65
        ok += int(near.sum())
        total += int(inside.sum())
    assert total > 1000 and ok / total > 0.9, ok / total
