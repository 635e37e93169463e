"""The live fleet graph, fed submap by submap as a server receives them: a bent map is
straightened (the rigid path, the positive control, declines the same data), identical rooms
give no wrong constraint in the accepted set, a restarted robot is a new trajectory, work is
incremental, and the state round-trips. The canvas fuses like :func:`fuse` and moves items
without leaving anything behind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.merging import live_graph
from merge_server.merging.canvas import Canvas
from merge_server.merging.config import MergeConfig
from merge_server.merging.fleet_graph import Constraint, FleetConfig, places
from merge_server.merging.fuse import fuse
from merge_server.merging.gridmap import GridMap
from merge_server.merging.live_graph import LiveGraph, LivePlacement, OwnLink
from merge_server.merging.pairwise import estimate_pair
from merge_server.merging.prepared import prepare
from merge_server.merging.se2 import Rigid2
from merge_server.merging.trajectory import Submap, render, shared
from tests.unit.merging.test_fleet_graph import RES, about, building, crops, rooms

Pieces = list[tuple[Rigid2, GridMap]]
TIGHT = (0.01, math.radians(0.1))


def own(pieces: Pieces, frame: Rigid2, bend: tuple[int, Rigid2] | None = None) -> list[Submap]:
    """The submaps a robot whose map frame is ``frame`` (in the world) would publish, its
    map bent by ``bend`` = (from submap k on, this world-frame rotation)."""
    out = []
    for k, (pose, g) in enumerate(pieces):
        p = pose if bend is None or k < bend[0] else bend[1] @ pose
        out.append(Submap(g, frame.inverse() @ p))
    return out


def links(subs: list[Submap], sigma: tuple[float, float]) -> tuple[OwnLink, ...]:
    """A robot's own links between consecutive submaps, as it would publish them."""
    return tuple(
        OwnLink(k, k + 1, subs[k].pose.inverse() @ subs[k + 1].pose, *sigma)
        for k in range(len(subs) - 1)
    )


def feed(
    g: LiveGraph,
    streams: dict[str, list[Submap]],
    sigmas: dict[str, tuple[float, float]] | None = None,
) -> None:
    """Interleave the robots' submaps as they would arrive, stepping after each; robots
    in ``sigmas`` also publish their own links with those standard deviations."""
    n = max(len(v) for v in streams.values())
    for k in range(n):
        for tid, subs in streams.items():
            if k < len(subs):
                g.add_submap(tid, k, subs[k])
                if sigmas and tid in sigmas:
                    g.set_poses(tid, {}, links(subs[: k + 1], sigmas[tid]))
        g.step(budget=4)
    while g.pending:
        g.step(budget=4)


def bent_world() -> tuple[Pieces, Pieces, Rigid2, Rigid2]:
    world = building(42.0, 12.0, seed=3)
    a = crops(world, [3.0 * k for k in range(11)], 8.0)
    b = crops(world, [8.0 + 3.0 * k for k in range(9)], 8.0)
    return a, b, Rigid2(3.0, -2.0, 0.4), about(22.0, 6.0, math.radians(5.0))


def test_a_bent_map_fed_submap_by_submap_is_straightened() -> None:
    a_pieces, b_pieces, frame, bend = bent_world()
    a_subs, b_subs = own(a_pieces, Rigid2()), own(b_pieces, frame, (4, bend))
    cfg = MergeConfig()
    # positive control: B's whole bent map does not verify rigidly against A's
    pa = prepare(render(a_subs, [s.pose for s in a_subs], RES), RES, cfg)
    pb = prepare(render(b_subs, [s.pose for s in b_subs], RES), RES, cfg)
    assert estimate_pair(pa, pb, cfg).best is None
    g = LiveGraph(FleetConfig(), cfg, reference="a")
    # robot a closed its loops (it publishes tight links); b drifted (the drift model):
    # with equal links the graph cannot tell which map bent and splits the correction
    feed(g, {"a": a_subs, "b": b_subs}, {"a": TIGHT})
    out = g.placements()["b"]
    assert out.placed, out.reason
    assert out.constraints >= 3
    errs = [out.poses[k].distance_to(t) for k, (t, _) in enumerate(b_pieces)]
    assert max(e[0] for e in errs) < 0.15, errs
    assert max(math.degrees(e[1]) for e in errs) < 1.0, errs
    a_out = g.placements()["a"]
    d0, th0 = a_out.poses[0].distance_to(a_pieces[0][0])
    assert d0 < 1e-6 and th0 < 1e-8  # the pin
    # nothing new: no match, no solve
    calls, solves = g.match_calls, g.solves
    assert not g.step()
    assert (g.match_calls, g.solves) == (calls, solves)


def test_a_new_submap_costs_at_most_two_matches_and_one_warm_solve() -> None:
    a_pieces, b_pieces, frame, _ = bent_world()
    a_subs, b_subs = own(a_pieces, Rigid2()), own(b_pieces, frame)
    g = LiveGraph(reference="a")
    feed(g, {"a": a_subs[:-1], "b": b_subs})
    assert g.placements()["b"].placed
    solves, calls = g.solves, g.match_calls
    g.add_submap("a", 10, a_subs[10])  # the reference's map grows
    assert 10 in g.placements()["a"].poses  # placed through its link at once
    g.step()
    assert g.match_calls - calls <= 2  # alone, and with its predecessors at most
    got = g.placements()["a"].poses[10]
    d, dth = got.distance_to(a_pieces[10][0])
    assert d < 0.05 and math.degrees(dth) < 0.2
    # a new constraint, if any, re-solves warm; no constraint, no solve
    assert g.solves - solves <= 1


def test_identical_rooms_give_no_wrong_constraint_in_the_accepted_set() -> None:
    world = rooms(6)
    a_pieces = crops(world, [0.0, 4.0, 8.0, 12.0, 16.0], 6.0)
    b_pieces = crops(world, [10.0, 14.0, 18.0, 22.0], 6.0)
    frame = Rigid2(-1.0, 2.0, -0.7)
    a_subs, b_subs = own(a_pieces, Rigid2()), own(b_pieces, frame)
    g = LiveGraph(reference="a")
    feed(g, {"a": a_subs, "b": b_subs})
    acc = g.accepted()
    for ms in acc.values():
        for m in ms:
            implied = a_subs[m.sa].pose @ m.z @ b_subs[m.sb].pose.inverse()
            d, dth = implied.distance_to(frame)
            assert d < 0.2 and math.degrees(dth) < 1.0, (m, frame)
    out = g.placements()["b"]
    if out.placed:
        assert out.transform is not None
        d, dth = out.transform.distance_to(frame)
        assert d < 0.2 and math.degrees(dth) < 1.0
    # the candidates did include wrong ones (a room further on): the test can fail
    assert sum(len(v) for v in g._matches.values()) >= sum(len(v) for v in acc.values())


def test_a_restarted_robot_is_a_new_trajectory_placed_on_its_own_evidence() -> None:
    a_pieces, b_pieces, frame, _ = bent_world()
    a_subs, b_subs = own(a_pieces, Rigid2()), own(b_pieces, frame)
    g = LiveGraph(reference="a")
    feed(g, {"a": a_subs, "b": b_subs[:5]})
    before = g.placements()["b"]
    assert before.placed
    g.retire("b", "b@old")
    out = g.placements()
    assert "b" not in out and out["b@old"].placed
    assert out["b@old"].poses == before.poses  # the old map stays where it was
    frame2 = Rigid2(-4.0, 1.0, -1.2)  # the new map's frame: nothing to do with the old
    g.add_submap("b", 0, own(b_pieces, frame2)[6])
    g.step()
    new = g.placements()["b"]
    assert not new.placed  # one submap: one piece of evidence, never the old transform
    for k, s in enumerate(own(b_pieces, frame2)[7:], start=1):
        g.add_submap("b", k, s)
        g.step()
    new = g.placements()["b"]
    assert new.placed, new.reason
    assert new.transform is not None
    d, dth = new.transform.distance_to(frame2)
    assert d < 0.15 and math.degrees(dth) < 1.0


def test_state_round_trips_without_matching_again() -> None:
    a_pieces, b_pieces, frame, _ = bent_world()
    a_subs, b_subs = own(a_pieces, Rigid2()), own(b_pieces, frame)
    g = LiveGraph(reference="a")
    feed(g, {"a": a_subs[:6], "b": b_subs[:4]})
    grids = {(t, s): g.submap(t, s).grid for t in g.trajectories for s in g.submap_ids(t)}
    h = LiveGraph(reference="a")
    h.load_state(g.state(), grids)
    h.step()
    assert h.match_calls == 0
    p, q = g.placements(), h.placements()
    assert p.keys() == q.keys()
    for tid in p:
        assert p[tid].placed == q[tid].placed
        for s, pose in p[tid].poses.items():
            d, dth = pose.distance_to(q[tid].poses[s])
            assert d < 1e-3 and dth < 1e-4


def test_canvas_fuses_like_fuse_and_moves_without_residue() -> None:
    world = building(20.0, 10.0, seed=5)
    pieces = crops(world, [0.0, 5.0, 10.0], 8.0)
    ref = pieces[0][1]
    grids = {"ref": ref} | {str(k): g for k, (_, g) in enumerate(pieces)}
    poses = {"ref": Rigid2()} | {str(k): p for k, (p, _) in enumerate(pieces)}
    want = fuse(grids, poses, "ref")
    c = Canvas(RES, ref.origin)
    for k in grids:
        c.put(k, grids[k], poses[k])
    got = c.grid()
    assert got is not None
    assert got.shape == want.grid.shape and got.origin == want.grid.origin
    assert np.array_equal(got.data, want.grid.data)
    before = got.data.copy()
    assert not c.put("1", grids["1"], poses["1"] @ Rigid2(0.001, 0.0, 0.0))  # < 1/4 cell
    assert c.put("1", grids["1"], poses["1"] @ Rigid2(0.7, 0.3, 0.05))
    moved = c.grid()
    assert moved is not None and not np.array_equal(moved.data[: before.shape[0]], before)
    c.put("1", grids["1"], poses["1"])
    back = c.grid()
    assert back is not None and np.array_equal(back.data, before)
    assert c.remove("2") and not c.remove("2")


def test_a_chain_of_unplaced_robots_is_given_out_only_when_its_links_are_strong() -> None:
    # a (the reference) -- b -- c: c overlaps only b, b is placed only through a, and a's
    # map reaches b only after b and c have mapped everything; b's submaps are 6 m apart
    # (each match of one is a place of its own)
    world = building(74.0, 12.0, seed=11)
    a_pieces = crops(world, [3.0 * k for k in range(15)], 8.0)  # 0 .. 50 m
    b_pieces = crops(world, [27.0 + 6.0 * k for k in range(5)], 8.0)  # 27 .. 59 m
    c_pieces = crops(world, [50.0 + 3.0 * k for k in range(5)], 8.0)  # 50 .. 70 m: not a
    fb, fc = Rigid2(4.0, -3.0, 1.1), Rigid2(-6.0, 2.0, -2.3)
    a_subs, b_subs, c_subs = own(a_pieces, Rigid2()), own(b_pieces, fb), own(c_pieces, fc)
    cfg = FleetConfig(strong_places=4)
    g = LiveGraph(cfg, reference="a")
    feed(g, {"a": a_subs[:2], "b": b_subs, "c": c_subs})  # a's map ends at 11 m
    out = g.placements()
    assert not out["b"].placed and not out["c"].placed
    # the two unplaced robots were matched against each other: one accepted set
    assert g.accepted().get(("b", "c")), g.placements()["c"].reason
    seen: dict[str, list[Rigid2]] = {"b": [], "c": []}

    def grow(upto: int) -> dict[str, LivePlacement]:
        """a maps on to submap ``upto``; every transform b and c are given is kept."""
        for k in range(len(g.submap_ids("a")), upto):
            g.add_submap("a", k, a_subs[k])
            while g.pending:
                g.step(budget=1)
                out = g.placements()
                for tid, got in seen.items():
                    t = out[tid].transform
                    if out[tid].placed and t is not None:
                        got.append(t)
        return g.placements()

    out = grow(11)  # a's map reaches 38 m: b's first two submaps and a bit of the third
    assert out["b"].placed, out["b"].reason
    assert places(_constraints(g, "a", "b")) < cfg.strong_places
    # c is solved with b (its submaps are matched where that puts them) but not given
    # out: it hangs on b by a set that hangs on a weak one
    assert not out["c"].placed and "not given out" in out["c"].reason, out["c"].reason
    out = grow(15)  # a's map reaches 50 m: all b's overlap with it
    assert places(_constraints(g, "a", "b")) >= cfg.strong_places
    assert out["c"].placed, out["c"].reason
    # every constraint ties two submaps that share a good part of their extent
    for (ta, tb), ms in g.accepted().items():
        for m in ms:
            share = shared(g.submap(tb, m.sb), g.submap(ta, m.sa), m.z)
            assert share >= live_graph.MIN_SHARED, (ta, tb, m, share)
    for tid, frame in (("b", fb), ("c", fc)):
        assert seen[tid]
        for tf in seen[tid]:  # every transform it was ever given
            d, dth = tf.distance_to(frame)
            assert d < 0.15 and math.degrees(dth) < 1.0, (tid, tf, frame)


def test_shared_is_the_part_of_a_submap_inside_another() -> None:
    world = building(40.0, 12.0, seed=1)
    (pa, ga), (pb, gb) = crops(world, [0.0, 7.0], 8.0)
    a, b = Submap(ga, pa), Submap(gb, pb)
    assert shared(a, a, Rigid2()) == pytest.approx(1.0)
    assert shared(b, a, pa.inverse() @ pb) == pytest.approx(1.0 / 8.0)  # a 1 m sliver
    assert shared(b, a, Rigid2(4.0, 0.0, 0.0)) == pytest.approx(0.5)
    assert shared(b, a, Rigid2(9.0, 0.0, 0.0)) == 0.0


def _constraints(g: LiveGraph, a: str, b: str) -> list[Constraint]:
    """The accepted matches of (a, b) as constraints at B's submaps (their places)."""
    out = []
    for m in g.accepted()[(a, b)]:
        sb = g.submap(b, m.sb)
        out.append(Constraint(a, m.sa, b, m.sb, m.z, m.z, sb.centre(), 1.0, (m.sb,), sb.radius()))
    return out


def test_an_unplaced_submap_is_searched_only_in_its_most_similar_maps() -> None:
    # eight robots along one building, none overlapping the reference: each new submap of
    # an unplaced robot costs a bounded number of searches, not one per robot
    world = building(100.0, 12.0, seed=13)
    g = LiveGraph(reference="r0")
    g.add_submap("r0", 0, own(crops(world, [0.0], 8.0), Rigid2())[0])
    for k in range(1, 8):
        pieces = crops(world, [10.0 * k + 3.0 * j for j in range(3)], 8.0)
        for j, s in enumerate(own(pieces, Rigid2(k, -k, 0.3 * k))):
            g.add_submap(f"r{k}", j, s)
    while g.pending:
        g.step(budget=8)
    calls = g.match_calls
    g.add_submap("r4", 3, own(crops(world, [49.0], 8.0), Rigid2(4, -4, 1.2))[0])
    while g.pending:
        g.step(budget=8)
    assert 0 < g.match_calls - calls <= 2 * live_graph.SHORTLIST  # alone, and in a group


def test_prepared_grids_held_stay_bounded_and_are_rebuilt_alike(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # three robots' 22 submaps arrive one by one; with room for two submap grids and one
    # whole map, the graph rebuilds what it dropped and accepts exactly what it accepts
    # with room for all (the control, which does hold more than the bound)
    world = building(56.0, 12.0, seed=11)
    streams = {
        "a": own(crops(world, [3.0 * k for k in range(9)], 8.0), Rigid2()),
        "b": own(crops(world, [14.0 + 3.0 * k for k in range(8)], 8.0), Rigid2(4.0, -3.0, 1.1)),
        "c": own(crops(world, [34.0 + 3.0 * k for k in range(5)], 8.0), Rigid2(-6.0, 2.0, -2.3)),
    }
    runs = {}
    for single, whole in ((2, 1), (1000, 1000)):
        monkeypatch.setattr(live_graph, "SUBMAP_GRIDS_KEPT", single)
        monkeypatch.setattr(live_graph, "WHOLE_GRIDS_KEPT", whole)
        g = LiveGraph(reference="a")
        peak = 0
        for k in range(9):
            for tid, subs in streams.items():
                if k < len(subs):
                    g.add_submap(tid, k, subs[k])
            g.step(budget=4)
            peak = max(peak, g.grids_held)
        while g.pending:
            g.step(budget=4)
            peak = max(peak, g.grids_held)
        runs[single] = (peak, g.accepted(), g.placements())
    assert runs[2][0] <= 2 + 1
    assert runs[1000][0] > 2 + 1
    assert runs[2][1] == runs[1000][1] and runs[2][1]
    for tid in streams:
        assert runs[2][2][tid].placed and runs[2][2][tid].poses == runs[1000][2][tid].poses


def test_a_canvas_growing_along_a_strip_does_not_widen() -> None:
    # 60 submaps of 20 x 20 cells end to end along x: the arrays grow along the strip
    # only (they widened by half on every growth: a 350 m fleet's canvas was 2.4 GB), and
    # the fused map is still every item, nothing else
    c = Canvas(0.05, Rigid2())
    sub = np.zeros((20, 20), np.int8)
    sub[5, :] = 100
    for k in range(60):
        c.put(f"s{k}", GridMap(sub.copy(), 0.05), Rigid2(1.0 * k, 0.0, 0.0))
    rows, cols = c._lo.shape
    assert rows <= 20 + 2 * 64, (rows, cols)
    assert 1200 <= cols <= 2 * 1200, (rows, cols)
    g = c.grid()
    assert g is not None and g.shape == (20, 1200)
    assert (g.data[5] == 100).all() and (g.data[:5] == 0).all() and (g.data[6:] == 0).all()
