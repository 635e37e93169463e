"""Heading search: the best rotation of a scan about the predicted position, tried on a
coarse map before Gauss-Newton starts.

A constant-velocity prediction is good in translation (a few centimetres at 5.5 Hz) but
not in heading when the turn rate changes: a robot that stops a 1.5 rad/s turn at
3 rad/s^2 is 0.1 rad off the prediction one scan later. Gauss-Newton on the map's
bilinear surface only sees the walls within a cell or two of each point, which at 4 m is
0.05 rad on a 20 cm level, so from there it converges short of the optimum. The sum of
squared residuals over a fan of headings, on the coarsest level and a subsample of the
scan, is a few thousand bilinear look-ups and finds the basin at once.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from protocol.se2 import Pose, wrap
from robot_agent.slam.grid import LogOddsGrid

__all__ = ["heading_search", "heading_step"]

F64 = NDArray[np.float64]
_MAX_POINTS = 120  # the search subsamples the scan to at most this many points


def heading_step(grid: LogOddsGrid, pts: F64) -> float:
    """The angular step that moves the scan's typical point by half a cell of ``grid``."""
    reach = float(np.median(np.hypot(pts[0], pts[1]))) if pts.shape[1] else 1.0
    return 0.5 * grid.resolution / min(max(reach, 1.0), 8.0)


def heading_search(grid: LogOddsGrid, pts: F64, start: Pose, window: float) -> Pose:
    """``start`` turned to the heading within ``start[2] ± window`` where the base-frame
    points ``pts`` (2 x N, metres) fit ``grid`` best (least sum of (1 - M)^2), refined
    between the fan's steps by a parabola; the position is kept."""
    n = pts.shape[1]
    if n == 0 or window <= 0.0:
        return start
    if n > _MAX_POINTS:
        pts = pts[:, np.linspace(0, n - 1, _MAX_POINTS).astype(np.intp)]
    step = heading_step(grid, pts)
    k = max(1, math.ceil(window / step))
    offsets = step * np.arange(-k, k + 1)
    th = start[2] + offsets
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    inv_r = 1.0 / grid.resolution
    u = (c * pts[0] - s * pts[1] + (start[0] - grid.origin[0])) * inv_r
    v = (s * pts[0] + c * pts[1] + (start[1] - grid.origin[1])) * inv_r
    value = grid.sample(np.stack((u.reshape(-1), v.reshape(-1)))).value
    res = 1.0 - value.reshape(th.size, -1)
    sse = np.einsum("ij,ij->i", res, res)
    i = int(np.argmin(sse))
    best = float(offsets[i])
    if 0 < i < th.size - 1:
        lo, mid, hi = float(sse[i - 1]), float(sse[i]), float(sse[i + 1])
        curve = lo - 2.0 * mid + hi
        if curve > 0.0:
            best += 0.5 * step * (lo - hi) / curve
    return (start[0], start[1], wrap(start[2] + best))
