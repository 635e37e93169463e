"""Pictures of simulated runs: the world with paths drawn on it (BGR images for PNGs)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.mapfile import grid_to_image
from robot_agent.sim.world import World

__all__ = ["PALETTE", "draw_paths"]

# BGR colours for successive paths (truth first)
PALETTE = ((40, 40, 220), (200, 120, 30), (40, 160, 40), (160, 40, 160), (20, 150, 200))


def draw_paths(
    world: World,
    paths: list[NDArray[np.float64]],
    *,
    seen: NDArray[np.bool_] | None = None,
    scale: int = 1,
) -> NDArray[np.uint8]:
    """The world's map as map_saver draws it, with each (k, 2) world-metre path as a
    polyline (start: filled circle, end: ring) and optionally the ``seen`` cells tinted."""
    grey = grid_to_image(world.grid)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    if seen is not None:
        tint = np.flipud(seen & world.free)
        img[tint] = (0.55 * img[tint] + 0.45 * np.array([120, 230, 120])).astype(np.uint8)
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    h = world.shape[0]
    for i, xy in enumerate(paths):
        if len(xy) == 0:
            continue
        u, v = world.to_cells(xy[:, 0], xy[:, 1])
        pts = np.stack([u * scale, (h - v) * scale], axis=1).round().astype(np.int32)
        colour = PALETTE[i % len(PALETTE)]
        cv2.polylines(img, [pts], False, colour, max(1, scale // 2), cv2.LINE_AA)
        cv2.circle(img, tuple(int(c) for c in pts[0]), 3 * scale, colour, -1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(c) for c in pts[-1]), 3 * scale, colour, 1, cv2.LINE_AA)
    return np.ascontiguousarray(img)
