"""Hypothesis search: guided RANSAC among mostly wrong matches, Hough-spectrum rotations and
the correlation that places B for a given rotation, on a real map."""

from __future__ import annotations

import math

import numpy as np

from merge_server.merging.config import MergeConfig
from merge_server.merging.hough import correlate, hough_spectrum, rotation_candidates
from merge_server.merging.pairwise import displacement, to_pixels
from merge_server.merging.prepared import prepare, rescale
from merge_server.merging.rigid import guided_ransac
from merge_server.merging.search import level_factor, orb_hypotheses
from tests.unit.merging.helpers import grid, willow_pair

CFG = MergeConfig()


def test_guided_ransac_finds_the_model_among_mostly_wrong_matches() -> None:
    rng = np.random.default_rng(5)
    th, t = math.radians(127.0), np.array([40.0, -25.0])
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    pb = rng.uniform(0, 300, (2000, 2))
    pa = rng.uniform(0, 300, (2000, 2))  # 98 % wrong matches
    turn = rng.uniform(-math.pi, math.pi, 2000)
    good = rng.choice(2000, 40, replace=False)
    pa[good] = pb[good] @ rot.T + t + rng.normal(0, 0.5, (40, 2))
    turn[good] = th + rng.normal(0, math.radians(8), 40)  # keypoint orientations, roughly
    models = guided_ransac(
        pa,
        pb,
        turn,
        samples=50000,
        threshold=2.5,
        angle_tolerance=math.radians(25),
        min_inliers=6,
        hypotheses=3,
    )
    m, inliers = models[0]
    assert inliers >= 30
    assert abs(math.atan2(m[1, 0], m[0, 0]) - th) < math.radians(0.5)
    np.testing.assert_allclose(m[:2, 2], t, atol=1.0)


def test_guided_ransac_finds_nothing_in_pure_noise() -> None:
    rng = np.random.default_rng(6)
    pa, pb = rng.uniform(0, 300, (1500, 2)), rng.uniform(0, 300, (1500, 2))
    turn = rng.uniform(-math.pi, math.pi, 1500)
    models = guided_ransac(
        pa,
        pb,
        turn,
        samples=50000,
        threshold=2.5,
        angle_tolerance=math.radians(25),
        min_inliers=6,
        hypotheses=3,
    )
    assert all(n < 6 for _, n in models)


def test_hough_spectrum_rotations_include_the_true_one_and_correlation_places_b() -> None:
    p = willow_pair(0.5, 2)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    truth = to_pixels(a, b, p.truth)
    th = math.atan2(truth[1, 0], truth[0, 0])
    cands = rotation_candidates(hough_spectrum(a), hough_spectrum(b), CFG.hough_rotations)
    off = min(abs((math.degrees(c - th) + 180) % 360 - 180) for c in cands)
    assert off < 1.5, [math.degrees(c) for c in cands]
    f = level_factor(a, b, CFG.correlation_size)
    (value, best), *_ = sorted(correlate(a.level(f), b.level(f), [th], 3), key=lambda v: -v[0])
    assert value > 0
    assert displacement(b, rescale(best, f, 1), truth) < 3 * f


def test_orb_hypotheses_contain_the_truth_on_a_real_map() -> None:
    p = willow_pair(0.7, 3)
    a = prepare(grid(p.a), p.a.resolution, CFG)
    b = prepare(grid(p.b), p.a.resolution, CFG)
    truth = to_pixels(a, b, p.truth)
    hyps = orb_hypotheses(a, b, CFG)
    assert hyps and all(h.method == "orb" for h in hyps)
    assert min(displacement(b, h.pixels, truth) for h in hyps) < 4 * hyps[0].factor
