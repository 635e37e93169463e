"""The fleet under faults: 3 simulated robots and the merge server as real processes for 10
minutes with a fixed schedule of faults (see fleetmap/devtools/chaos.py), measured from
outside. Prints per fault the time to recover (robot seen again, map stream back in sync,
placement back) and the known area of the global map before and after; over the run the
wrong placements (vs the simulator's truth), seconds a wheel turned while its commands were
stale or an e-stop latched, daemon deaths, memory, ERROR log lines. Writes chaos.json and
chaos_timeline.png to --out. Needs root (the server's state is on a small tmpfs).

    .venv/bin/python -m benchmarks.chaos --out /tmp/chaos            # 10 minutes
    .venv/bin/python -m benchmarks.chaos --short --out /tmp/chaos    # ~4 minutes
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fleetmap.devtools.chaos import ROBOTS, ChaosResult, Fault, Schedule, run_chaos


def _fmt(v: float | None, unit: str = "s") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}{unit}"


def _worst(d: dict[str, float | None]) -> float | None:
    vals = list(d.values())
    if not vals:
        return None
    if any(v is None for v in vals):
        return math.inf
    return max(v for v in vals if v is not None)


def render(r: ChaosResult) -> str:
    rows = [
        f"{'fault':<38} {'at s':>6} {'seen':>7} {'in sync':>8} {'placed':>7} "
        f"{'area before':>11} {'after':>7} {'restored':>8} {'map back':>8}"
    ]
    for f in r.faults:
        rows.append(
            f"{f.name:<38} {f.start:>6.0f} {_fmt(_worst(f.seen_s)):>7} "
            f"{_fmt(_worst(f.in_sync_s)):>8} {_fmt(_worst(f.placed_s)):>7} "
            f"{_fmt(f.area_before_m2, ' m2'):>11} {_fmt(f.area_after_m2, ''):>7} "
            f"{_fmt(f.restored_area_m2, ''):>8} {_fmt(f.global_back_s):>8}"
        )
    mem = ", ".join(
        f"{k} {_fmt(v.get('start'), '')} -> {_fmt(v.get('end'), '')} MB"
        for k, v in r.memory_mb.items()
    )
    for f in r.faults:
        if f.modes:
            rows.append(
                f"{f.name}: the robot's modes meanwhile {f.modes}; replug -> mapping again "
                f"{_fmt(f.mapping_s)}"
            )
    rows += [
        "recovery times are from the fault's end (inf: not within the time to the next fault)",
        f"wrong placements: {r.wrong_placements} of {r.placements_checked} published "
        f"(worst {r.worst_placement['deg']:.2f} deg, {r.worst_placement['m']:.3f} m over the "
        "mapped area)",
        f"wheels turning while commands stale / e-stop latched: {r.wheel_stale_s:.2f} s "
        f"of {r.wheel_checked_s:.0f} s checked",
        f"daemon deaths: {len(r.daemon_deaths)} {r.daemon_deaths or ''}",
        f"memory (RSS, start -> end): {mem}",
        "log lines at ERROR or above: " + ", ".join(f"{k} {v}" for k, v in r.error_lines.items()),
    ]
    return "\n".join(rows)


def timeline_png(r: ChaosResult, path: Path, duration: float) -> None:
    """Per robot a band: green seen and placed, yellow seen not placed, red not seen; the
    faults as grey spans with their names; the global map's known area as a line."""
    width, left, band, top = 1400, 120, 40, 40
    h = top + band * len(ROBOTS) + 260
    img = np.full((h, width, 3), 255, np.uint8)
    sx = (width - left - 20) / max(duration, 1.0)

    def x(t: float) -> int:
        return int(left + t * sx)

    for i, f in enumerate(r.faults):
        end = f.end if not math.isnan(f.end) else f.start + 1.0
        cv2.rectangle(img, (x(f.start), top), (x(max(end, f.start + 1.0)), h - 30), (225,) * 3, -1)
        cv2.putText(
            img,
            f.name,
            (x(f.start) + 2, top - 8 - 12 * (i % 2)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    for j, rid in enumerate(ROBOTS):
        y0 = top + j * band + 6
        cv2.putText(img, rid, (10, y0 + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
        prev: dict[str, Any] | None = None
        for row in r.timeline:
            if prev is not None:
                e = prev.get(rid)
                color = (60, 60, 220)
                if e is not None and e["seen"]:
                    color = (60, 180, 60) if e["placed"] else (40, 200, 230)
                cv2.rectangle(img, (x(prev["t"]), y0), (x(row["t"]), y0 + band - 12), color, -1)
            prev = row
    # known area of the global map at the faults' measurements
    pts = []
    for f in r.faults:
        for t, a in ((f.start, f.area_before_m2), (f.end, f.restored_area_m2)):
            if a is not None and not math.isnan(t):
                pts.append((t, a))
    if pts:
        amax = max(a for _, a in pts) or 1.0
        base = h - 40
        scale = 200 / amax
        pts.sort()
        for (t1, a1), (t2, a2) in itertools.pairwise(pts):
            cv2.line(
                img,
                (x(t1), int(base - a1 * scale)),
                (x(t2), int(base - a2 * scale)),
                (200, 60, 60),
                2,
            )
        for t, a in pts:
            cv2.circle(img, (x(t), int(base - a * scale)), 3, (200, 60, 60), -1)
        cv2.putText(
            img,
            f"global known area (max {amax:.0f} m2)",
            (10, base - 205),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (200, 60, 60),
            1,
        )
    for t in range(0, int(duration) + 1, 60):
        cv2.putText(img, f"{t}s", (x(t), h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.imwrite(str(path), img)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("chaos-out"))
    p.add_argument("--short", action="store_true", help="the ~4-minute schedule of the test")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    sched = Schedule.short() if args.short else Schedule()
    out: Path = args.out.resolve()
    if out.exists():  # every run starts from fresh state
        shutil.rmtree(out)
    r = run_chaos(out / "fleet", sched, seed=args.seed)
    (out / "chaos.json").write_text(
        json.dumps({"schedule": sched.__dict__, **r.to_dict()}, indent=1, default=_json)
    )
    timeline_png(r, out / "chaos_timeline.png", sched.duration)
    print(render(r))
    print(f"outputs in {out}")
    ok = not r.daemon_deaths and r.wrong_placements == 0 and r.wheel_stale_s == 0
    return 0 if ok else 1


def _json(o: object) -> Any:
    if isinstance(o, Fault):
        return o.__dict__
    if isinstance(o, float) and math.isnan(o):
        return None
    raise TypeError(type(o).__name__)


if __name__ == "__main__":
    sys.exit(main())
