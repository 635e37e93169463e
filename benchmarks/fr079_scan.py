"""What the local SLAM's match saw at one scan of the full FR079 log (a diagnostic).

    FLEETMAP_SHARED_DATA=/work/shared/data .venv/bin/python benchmarks/fr079_scan.py \
        [--scan 4174] [--out fr079-scan.png]

Replays the log (clean stamps, no odometry) up to the scan, then matches it the way
``HectorSlam.update`` does first (heading fan and Gauss-Newton from the prediction) and
prints where that match went, how much of the scan agrees with the map there, at the
prediction and at the last pose plus the odometry increment (a stand-in for the truth over
one 0.2 s step), and what ``update`` finally keeps. The PNG draws the map before the scan,
the previous scan at its pose, and this scan at the odometry pose and at Gauss-Newton's
match. FR079 is reporting data: this looks at a result, it tunes nothing.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.fr079 import DATA
from fleetmap.devtools.progress import Progress
from protocol.se2 import Pose, compose, relative, transform_points
from robot_agent.replay import slam_config_for
from robot_agent.scanlog import open_log
from robot_agent.slam.hector import HectorSlam
from robot_agent.slam.quality import agreement
from robot_agent.slam.scan import scan_points


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scan", type=int, default=4174)
    p.add_argument("--out", type=Path, default=Path("fr079-scan.png"))
    args = p.parse_args(argv)
    info = open_log(DATA / "fr079-complete.log.gz")
    recs = list(info.records)
    if not 1 <= args.scan < len(recs):
        raise SystemExit(f"--scan must be in 1..{len(recs) - 1}")
    slam = HectorSlam(slam_config_for(info.meta))
    with Progress(args.scan, "replay") as bar:
        for rec in recs[: args.scan]:
            slam.update(rec.scan)
            bar.update(1)
    c, k = slam.config, args.scan
    last = slam.pose
    raw = scan_points(recs[k].scan, c.min_range, c.max_range, c.sensor_pose)
    gap = recs[k].stamp - recs[k - 1].stamp
    pred = slam._motion.predict(slam._time + gap)  # the prediction update() makes
    xy = raw.recentred().deskewed(None)
    gn = slam._match(xy, None, pred.pose, pred, search=True).level.pose
    odo = compose(last, relative(recs[k - 1].odometry, recs[k].odometry))
    level = slam.map.levels[1]

    def show(name: str, pose: Pose) -> None:
        step = relative(last, pose)
        print(
            f"{name:<22} ({pose[0]:+.3f}, {pose[1]:+.3f}, {math.degrees(pose[2]):+7.2f} deg)  "
            f"step {math.hypot(step[0], step[1]):.3f} m / {gap:.3f} s  "
            f"agrees {agreement(level, xy, pose).fraction:.2f}"
        )

    show("last pose", last)
    show("prediction", pred.pose)
    show("last + odometry", odo)
    show("Gauss-Newton", gn)
    occ, res, (ox, oy) = slam.occupancy()
    kept = slam.update(recs[k].scan)
    print(f"update() keeps        matched={kept.matched} recovered={kept.recovered}")
    show("update() pose", kept.pose)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8))
    h, w = occ.shape
    img = np.where(occ < 0, 50, occ).astype(float)
    ax.imshow(img, cmap="gray_r", origin="lower", extent=(ox, ox + w * res, oy, oy + h * res))
    prev = scan_points(recs[k - 1].scan, c.min_range, c.max_range, c.sensor_pose).xy
    for pts, pose, col, label in [
        (prev, last, "tab:green", f"scan {k - 1} at its pose"),
        (xy, odo, "tab:blue", f"scan {k} at last pose + odometry"),
        (xy, gn, "tab:red", f"scan {k} where Gauss-Newton went"),
    ]:
        x, y = transform_points(pose, pts[0], pts[1])
        ax.plot(x, y, ".", ms=3, color=col, label=label)
        ax.plot(pose[0], pose[1], "o", color=col)
    ax.set_xlim(last[0] - 5, last[0] + 5)
    ax.set_ylim(last[1] - 5, last[1] + 5)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"FR079 scan {k}, clean stamps: the map before it")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
