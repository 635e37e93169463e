"""For simulated robots: the true and the estimated trajectory side by side (CSV), which the
demo and the benchmarks read to compute ATE and merge errors against the simulator."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.persist import atomic_write_bytes

if TYPE_CHECKING:
    from robot_agent.agent import Agent
    from robot_agent.sim.realtime import RealtimeSimulation

__all__ = ["write_truth"]


def write_truth(path: Path, agent: Agent, rt: RealtimeSimulation) -> None:
    """``# robot <id> start x y theta``: the world pose of the robot's map frame (the true pose
    at its first scan composed with the inverse of the SLAM's estimate there), then one row
    per scan: ``t,true_x,true_y,true_theta,est_x,est_y,est_theta`` (true in the world frame,
    estimated in the robot's own map frame)."""
    rows = list(agent.truth_rows)
    sx, sy, sth = rt.sim.start_pose
    if rows:
        sx, sy, sth = _map_frame(rows[0].true, rows[0].est)
    out = io.StringIO()
    out.write(f"# robot {agent.robot_id} start {sx:.6f} {sy:.6f} {sth:.6f}\n")
    out.write("t,true_x,true_y,true_theta,est_x,est_y,est_theta\n")
    for r in rows:
        out.write(
            f"{r.t:.6f},{r.true[0]:.6f},{r.true[1]:.6f},{r.true[2]:.6f},"
            f"{r.est[0]:.6f},{r.est[1]:.6f},{r.est[2]:.6f}\n"
        )
    atomic_write_bytes(path, out.getvalue().encode(), fsync=False)


def _map_frame(
    true: tuple[float, float, float], est: tuple[float, float, float]
) -> tuple[float, float, float]:
    """T_world_map = T_world_base * inv(T_map_base)."""
    ex, ey, eth = est
    th = true[2] - eth
    c, s = math.cos(th), math.sin(th)
    return (
        true[0] - (c * ex - s * ey),
        true[1] - (s * ex + c * ey),
        math.atan2(math.sin(th), math.cos(th)),
    )
