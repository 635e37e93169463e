"""Place a map file that no rigid transform fits: cut it into overlapping pieces where it
has walls (pseudo-submaps held to the pieces they overlap by soft constraints), match the
pieces against the reference map, keep the consistent matches, and solve the fleet graph.

The same rule as the rigid path holds: a piece is moved only on verified, consistent
evidence (pieces without a match follow their neighbours), and the map is placed only if at
least ``FleetConfig.min_inliers`` pieces agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from merge_server.merging.config import MergeConfig
from merge_server.merging.fleet_graph import FleetConfig, FleetGraph, TrajectoryPlacement
from merge_server.merging.gridmap import GridMap
from merge_server.merging.trajectory import Trajectory, cut_pieces

__all__ = ["PieceConfig", "place_piecewise"]


@dataclass(frozen=True)
class PieceConfig:
    size: float = 10.0  # m, side of a piece (the 8-15 m)
    step: float = 6.0  # m between pieces (4 m of overlap)
    min_wall: float = 10.0  # m of wall a piece needs (occupied cells x resolution)
    # soft links between overlapping pieces: 5 cm + 2 %, 0.5 deg + 0.2 deg per metre
    sigma: tuple[float, float, float, float] = (0.05, 0.02, math.radians(0.5), math.radians(0.2))
    reference_stiffness: float = 10.0  # the reference map's pieces: links this much tighter


def place_piecewise(
    a: GridMap,
    b: GridMap,
    pcfg: PieceConfig | None = None,
    fcfg: FleetConfig | None = None,
    mcfg: MergeConfig | None = None,
) -> tuple[TrajectoryPlacement, Trajectory]:
    """B's pieces placed in A's map frame, and B's pieces. A is cut too (so that matches
    at different places of A count as independent evidence), but held ``reference_stiffness``
    times tighter: the reference map stays as it is unless the evidence is overwhelming."""
    pc, mc = pcfg or PieceConfig(), mcfg or MergeConfig()
    stiff = tuple(v / pc.reference_stiffness for v in pc.sigma)
    assert len(stiff) == 4
    ta = cut_pieces(
        "a",
        a,
        pc.size,
        pc.step,
        max(1, round(pc.min_wall / a.resolution)),
        mc.occupied_min,
        (stiff[0], stiff[1], stiff[2], stiff[3]),
    )
    min_cells = max(1, round(pc.min_wall / b.resolution))
    tb = cut_pieces("b", b, pc.size, pc.step, min_cells, mc.occupied_min, pc.sigma)
    fleet = FleetGraph(fcfg or FleetConfig(), mc)
    fleet.add(ta)
    fleet.add(tb)
    return fleet.solve()["b"], tb
