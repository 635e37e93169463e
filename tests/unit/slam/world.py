"""Synthetic worlds for SLAM tests: line-segment walls, exact vectorised ray casting."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robot_agent.slam.scan import Scan

F64 = NDArray[np.float64]


def box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def office() -> F64:
    """A 14 m x 10 m office: outer walls, two rooms with doors, pillars and a cupboard."""
    walls: list[tuple[float, float, float, float]] = []
    walls += box(-4.0, -3.0, 10.0, 7.0)
    walls += [(3.0, -3.0, 3.0, 1.0), (3.0, 2.2, 3.0, 7.0)]  # wall with a door
    walls += [(3.0, 3.5, 6.0, 3.5), (7.2, 3.5, 10.0, 3.5)]  # second wall, door at 6..7.2
    walls += box(-2.5, 4.0, -1.5, 5.5)  # cupboard
    walls += box(0.5, -1.0, 0.9, -0.6)  # pillar
    walls += box(6.0, -1.5, 6.4, -1.1)  # pillar
    walls += [(-4.0, 1.0, -3.0, 2.0)]  # a slanted corner
    walls += box(7.5, 5.0, 8.7, 5.6)  # table
    return np.array(walls, dtype=np.float64)


def corridor(length: float = 60.0, width: float = 2.0) -> F64:
    """Two long parallel walls and nothing else: translation along x is unobservable."""
    h = width / 2
    return np.array([(-length / 2, -h, length / 2, -h), (-length / 2, h, length / 2, h)])


def cast(walls: F64, x: F64, y: F64, angles: F64, max_range: float = 12.0) -> F64:
    """Range from (x[i], y[i]) along world angle angles[i] to the nearest wall (inf: none)."""
    dx, dy = np.cos(angles), np.sin(angles)
    ax, ay, bx, by = walls[:, 0], walls[:, 1], walls[:, 2], walls[:, 3]
    ex, ey = bx - ax, by - ay  # segment directions
    denom = dx[:, None] * ey[None, :] - dy[:, None] * ex[None, :]
    wx, wy = ax[None, :] - x[:, None], ay[None, :] - y[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey[None, :] - wy * ex[None, :]) / denom  # along the ray
        u = (wx * dy[:, None] - wy * dx[:, None]) / denom  # along the segment
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf)
    r = t.min(axis=1)
    r[r > max_range] = np.inf
    return r


def lidar_scan(
    walls: F64,
    pose: tuple[float, float, float],
    beams: int = 360,
    fov: float = 2 * math.pi,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    stamp: float = 0.0,
    twist: tuple[float, float, float] = (0.0, 0.0, 0.0),
    period: float = 0.0,
    max_range: float = 12.0,
) -> Scan:
    """A scan from ``pose``; with ``period`` > 0 beam i is measured at stamp + (i/n - 1)
    * period while the base moves with ``twist`` (body frame), so the scan is skewed."""
    n = beams
    if fov >= 2 * math.pi - 1e-9:
        angles = -math.pi + np.arange(n) * (2 * math.pi / n)
    else:
        angles = -fov / 2 + np.arange(n) * (fov / (n - 1))
    times = stamp + (np.arange(n) / n - 1.0) * period if period > 0 else np.full(n, stamp)
    dt = times - stamp
    vx, vy, wz = twist
    th = pose[2] + wz * dt  # small-motion base pose at each beam time
    c0, s0 = math.cos(pose[2]), math.sin(pose[2])
    bx = pose[0] + (c0 * vx - s0 * vy) * dt
    by = pose[1] + (s0 * vx + c0 * vy) * dt
    r = cast(walls, bx, by, th + angles, max_range)
    if noise > 0:
        g = rng if rng is not None else np.random.default_rng(0)
        r = r + g.normal(0.0, noise, size=n)
    r[~np.isfinite(r)] = 0.0  # no return, as an RPLIDAR reports it
    return Scan(angles, r, times, stamp)
