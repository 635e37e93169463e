"""Simulator numbers: ray-casting throughput, simulated seconds per wall second, coverage.

    .venv/bin/python benchmarks/sim_speed.py [--seeds 3] [--speed-seconds 60]
        [--coverage-seconds 180] [--out bench-out/sim] [--json out.json]

1. Ray casting in willow_garage (0.05 m cells, 12 m range), beams from random free poses:
   beams/s for one lidar turn (360 beams) per call (what a live robot does), six turns per
   call (one second of simulation stepped at once) and 200 turns per call, per CPU second
   (this process) and per wall second (the machine is shared). Baseline, same
   run: a naive per-beam Python ray march at 1/10 cell (``raycast.march_one``). Also the
   share of one core that a simulated A1 (360 beams at 5.5 Hz) costs per robot.
2. One simulated robot in willow_garage (A1 lidar, slipping base, automatic route):
   simulated seconds per wall second (and per CPU second, the machine is shared), stepped
   as ``fleetmap sim-log`` does (0.5 s) and as the real-time loop does (20 ms ticks).
3. Coverage of a 3-minute automatic route at 0.5 m/s in willow_garage and aws_small_house:
   share of the known free space seen within 4 m and within the lidar's 12 m, median over
   seeds. Baseline, same run: random goals through the same planner and follower (the
   "drive somewhere random" route). PNGs of the routes go to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import ROOT, SHARED
from fleetmap.devtools.progress import Progress
from protocol.mapfile import write_png
from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.routes import RouteSpec
from robot_agent.sim.raycast import RayCaster, march_one
from robot_agent.sim.render import draw_paths
from robot_agent.sim.simulation import Simulation
from robot_agent.sim.world import World

WILLOW = SHARED / "maps" / "willow_garage" / "willow-full-0.05.yaml"
HOUSE = SHARED / "maps" / "aws_small_house" / "map.yaml"


def median_times(fn: Any, repeat: int) -> tuple[float, float]:
    """Median (wall, CPU) seconds of ``fn`` after one warm-up. The machine is shared: CPU
    time (this process only) is the steadier number, wall time what a user waits."""
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _world(path: Path) -> World:
    if not path.is_file():
        raise SystemExit(f"map not found: {path}; set FLEETMAP_SHARED_DATA")
    return World.from_map(path)


def raycast_numbers(world: World, bar: Progress) -> dict[str, float]:
    rc = RayCaster(world)
    rng = np.random.default_rng(0)
    xs, ys = world.sample_free(rng, 200, 0.3)
    ang = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    out: dict[str, float] = {}
    for per_call in (1, 6, 200):
        bx = [np.repeat(xs[i : i + per_call], 360) for i in range(0, 200, per_call)]
        by = [np.repeat(ys[i : i + per_call], 360) for i in range(0, 200, per_call)]
        ba = [np.tile(ang, len(b) // 360) for b in bx]

        def cast_all(bx: list[Any] = bx, by: list[Any] = by, ba: list[Any] = ba) -> None:
            for x, y, a in zip(bx, by, ba, strict=True):
                rc.cast(x, y, a, 12.0)

        wall, cpu = median_times(cast_all, 5)
        out[f"beams_per_s_{per_call}_turns_per_call"] = 200 * 360 / cpu
        out[f"beams_per_wall_s_{per_call}_turns_per_call"] = 200 * 360 / wall
        bar.update(1)
    # the naive baseline on a subset (it is ~100x slower)
    sub = [
        (float(xs[i]), float(ys[i]), float(ang[j])) for i in range(20) for j in range(0, 360, 10)
    ]

    def naive() -> None:
        for x, y, a in sub:
            march_one(world, x, y, a, 12.0)

    wall, cpu = median_times(naive, 3)
    out["naive_beams_per_s"] = len(sub) / cpu
    out["naive_beams_per_wall_s"] = len(sub) / wall
    bar.update(1)
    exact = np.array([float(rc.cast(x, y, a, 12.0)) for x, y, a in sub])
    rough = np.array([march_one(world, x, y, a, 12.0) for x, y, a in sub])
    same = (np.isinf(exact) & np.isinf(rough)) | (np.abs(exact - rough) < 0.01)
    out["naive_agrees_within_1cm"] = float(same.mean())
    single = out["beams_per_s_1_turns_per_call"]
    out["ratio_vs_naive_1_turn"] = single / out["naive_beams_per_s"]
    out["ratio_vs_naive_6_turns"] = out["beams_per_s_6_turns_per_call"] / out["naive_beams_per_s"]
    out["a1_core_share_per_robot"] = 360 * 5.5 / single
    out["a1_core_share_per_robot_batched_6"] = 360 * 5.5 / out["beams_per_s_6_turns_per_call"]
    return out


def sim_speed(world: World, seconds: float, seeds: int, bar: Progress) -> dict[str, float]:
    caster = RayCaster(world)
    out: dict[str, float] = {}
    for label, step in (("sim_log_0.5s", 0.5), ("realtime_ticks_0.02s", 0.02)):
        wall, cpu = [], []
        for seed in range(seeds):
            sim = Simulation(world, seed=seed, caster=caster)
            t0, c0 = time.perf_counter(), time.process_time()
            while sim.time < seconds - 1e-9:
                sim.step(step)
                sim.revolutions()
            wall.append(seconds / (time.perf_counter() - t0))
            cpu.append(seconds / (time.process_time() - c0))
            bar.update(1)
        out[f"{label}_sim_s_per_wall_s"] = statistics.median(wall)
        out[f"{label}_sim_s_per_cpu_s"] = statistics.median(cpu)
    out["realtime_core_share_per_robot"] = 1.0 / out["realtime_ticks_0.02s_sim_s_per_cpu_s"]
    return out


def coverage(
    world: World, label: str, seconds: float, seeds: int, out_dir: Path, bar: Progress
) -> dict[str, Any]:
    caster = RayCaster(world)
    result: dict[str, Any] = {}
    routes = {"explorer": RouteSpec(), "random_goals": RouteSpec(min_gain=math.inf)}
    for name, spec in routes.items():
        near, far, dist = [], [], []
        for seed in range(seeds):
            sim = Simulation(world, seed=seed, route=spec, caster=caster, with_lidar=False)
            sim.step(seconds)
            near.append(sim.coverage)
            t, x, y, _ = sim.truth.arrays()
            lidar_range = CoverageMap(world, caster, sensor_range=12.0, beams=360)
            every = max(1, round(0.5 / float(np.median(np.diff(t)))))
            lidar_range.observe(x[::every], y[::every])
            far.append(lidar_range.fraction)
            dist.append(sim.base.distance)
            if seed == 0:
                img = draw_paths(
                    world, [np.stack([x, y], axis=1)], seen=sim.autopilot.coverage.seen
                )
                write_png(out_dir / f"{label}_{name}_seed0.png", img)
            bar.update(1)
        result[name] = {
            "coverage_4m_median": statistics.median(near),
            "coverage_12m_median": statistics.median(far),
            "coverage_4m_all": [round(c, 4) for c in near],
            "distance_m_median": statistics.median(dist),
        }
    result["ratio_4m_explorer_vs_random"] = (
        result["explorer"]["coverage_4m_median"] / result["random_goals"]["coverage_4m_median"]
    )
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--speed-seconds", type=float, default=60.0)
    ap.add_argument("--coverage-seconds", type=float, default=180.0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench-out" / "sim")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    willow, house = _world(WILLOW), _world(HOUSE)
    total = 4 + 2 * args.seeds + 2 * 2 * args.seeds
    with Progress(total, "sim_speed") as bar:
        results: dict[str, Any] = {
            "raycast_willow": raycast_numbers(willow, bar),
            "speed_willow": sim_speed(willow, args.speed_seconds, args.seeds, bar),
            "coverage_3min": {
                label: coverage(w, label, args.coverage_seconds, args.seeds, args.out, bar)
                for label, w in (("willow_garage", willow), ("aws_small_house", house))
            },
        }
    rc = results["raycast_willow"]
    print("ray casting, willow_garage, 12 m (beams per CPU second; per wall second):")
    for k in ("1", "6", "200"):
        print(
            f"  {k:>3} turn(s) per call   {rc[f'beams_per_s_{k}_turns_per_call']:>12,.0f} beams/s "
            f"({rc[f'beams_per_wall_s_{k}_turns_per_call']:,.0f})"
        )
    print(
        f"  naive Python march    {rc['naive_beams_per_s']:>12,.0f} beams/s "
        f"({rc['naive_beams_per_wall_s']:,.0f}) (baseline)"
    )
    print(
        f"  ratio vs naive        {rc['ratio_vs_naive_1_turn']:.0f}x (1 turn/call), "
        f"{rc['ratio_vs_naive_6_turns']:.0f}x (6 turns/call)"
    )
    print(
        f"  A1 (360 x 5.5 Hz)     {100 * rc['a1_core_share_per_robot']:.2f} % of a core per robot "
        f"({100 * rc['a1_core_share_per_robot_batched_6']:.2f} % batched)"
    )
    sp = results["speed_willow"]
    print("one robot in willow_garage (lidar + slipping base + automatic route):")
    for label in ("sim_log_0.5s", "realtime_ticks_0.02s"):
        print(
            f"  steps of {label.split('_')[-1]:<6} {sp[f'{label}_sim_s_per_wall_s']:6.1f} sim s "
            f"per wall s, {sp[f'{label}_sim_s_per_cpu_s']:6.1f} per CPU s"
        )
    print(
        f"  real time costs {100 * sp['realtime_core_share_per_robot']:.1f} % of a core per robot"
    )
    secs, seeds = args.coverage_seconds, args.seeds
    print(f"coverage of a {secs:.0f} s route at 0.5 m/s (median of {seeds} seeds):")
    for name, c in results["coverage_3min"].items():
        e, r = c["explorer"], c["random_goals"]
        print(
            f"  {name:<22} seen within 4 m {e['coverage_4m_median']:6.1%}  within 12 m "
            f"{e['coverage_12m_median']:6.1%}  | random goals {r['coverage_4m_median']:6.1%} / "
            f"{r['coverage_12m_median']:6.1%}  ratio {c['ratio_4m_explorer_vs_random']:.2f}x"
        )
    print(f"route PNGs: {args.out}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
