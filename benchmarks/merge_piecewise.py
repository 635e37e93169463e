"""The real multi-robot map sets of ../shared/data/maps through the rigid and the piecewise
path (the pairs and triples of benchmarks/merge_real.py without ground truth).

    .venv/bin/python benchmarks/merge_piecewise.py [--json F]

NO GROUND TRUTH: these maps have none, so this reports placements and self-consistency
only (for a triple placed pairwise, how well the three transforms close the cycle). For each
pair: the rigid engine's verdict, and when it declines, whether the piecewise path
(merge_server.merging.piecewise: 10 m pieces every 6 m, the fleet graph) places it, with
how many consistent piece matches, and its rigid fit.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

from benchmarks.common import SHARED
from fleetmap.devtools.progress import Progress
from merge_server.convert import from_occupancy
from merge_server.merging.config import MergeConfig
from merge_server.merging.pairwise import estimate_pair
from merge_server.merging.piecewise import place_piecewise
from merge_server.merging.prepared import prepare
from merge_server.merging.se2 import Rigid2
from protocol.mapfile import read_map

MAPS = SHARED / "maps"
SETS = {
    "isr_small gmapping 1-3": [f"mrgs_isr_multirobot/isr_small_gmapping_{k}" for k in (1, 2, 3)],
    "isr_small karto 1-3": [f"mrgs_isr_multirobot/isr_small_karto_{k}" for k in (1, 2, 3)],
    "intel inner/outer": ["mrgs_isr_multirobot/intel_inner", "mrgs_isr_multirobot/intel_outer"],
    "arena gmapping 1/2": [f"mrgs_isr_multirobot/arena_gmapping_{k}" for k in (1, 2)],
    "LongCorridor 1/2": [f"carpin_mapmerge_data/LongCorridor{k}" for k in (1, 2)],
    "LongRun 6/7": [f"carpin_mapmerge_data/LongRun{k}" for k in (6, 7)],
    "mapa 1/2": [f"carpin_mapmerge_data/mapa{k}" for k in (1, 2)],
}
CFG = MergeConfig()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    out: dict[str, Any] = {}
    npairs = sum(len(v) * (len(v) - 1) // 2 for v in SETS.values())
    with Progress(npairs, "map pairs") as bar:
        for name, stems in SETS.items():
            grids = [from_occupancy(read_map(MAPS / f"{s}.yaml")) for s in stems]
            ts: dict[tuple[int, int], Rigid2] = {}
            pairs: dict[str, Any] = {}
            for i, j in itertools.combinations(range(len(grids)), 2):
                a, b = grids[i], grids[j]
                key = f"{i + 1}<-{j + 1}"
                r = estimate_pair(prepare(a, a.resolution, CFG), prepare(b, a.resolution, CFG), CFG)
                if r.best is not None:
                    ts[(i, j)] = r.best.transform
                    pairs[key] = {"path": "rigid", "theta_deg": _deg(r.best.transform)}
                else:
                    pp, pieces = place_piecewise(a, b)
                    row: dict[str, Any] = {
                        "path": "piecewise" if pp.placed else "declined",
                        "rigid_reason": r.reason,
                        "pieces": len(pieces.submaps),
                        "candidates": pp.candidates,
                        "constraints": len(pp.constraints),
                    }
                    if pp.placed and pp.transform is not None:
                        ts[(i, j)] = pp.transform
                        row["theta_deg"] = _deg(pp.transform)
                    else:
                        row["reason"] = pp.reason
                    pairs[key] = row
                bar.update(1)
            res: dict[str, Any] = {"pairs": pairs}
            if len(grids) == 3 and len(ts) == 3:
                loop = ts[(0, 1)] @ ts[(1, 2)] @ ts[(0, 2)].inverse()
                res["cycle_closure"] = {
                    "rot_deg": round(math.degrees(abs(loop.theta)), 3),
                    "trans_m": round(math.hypot(loop.x, loop.y), 3),
                }
            out[name] = res
            print(json.dumps({name: res}), file=sys.stderr)
    for name, res in out.items():
        cells = [
            f"{k}: {v['path']}"
            + (f" ({v['constraints']}/{v['candidates']})" if "constraints" in v else "")
            for k, v in res["pairs"].items()
        ]
        cyc = res.get("cycle_closure")
        tail = f"  cycle {cyc['rot_deg']:.2f}° {cyc['trans_m']:.2f} m" if cyc else ""
        print(f"{name:<24} {'; '.join(cells)}{tail}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


def _deg(t: Rigid2) -> float:
    return round(math.degrees(t.theta), 2)


if __name__ == "__main__":
    raise SystemExit(main())
