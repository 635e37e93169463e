"""A colour picture of a merge: each robot's map in its own colour, conflicts in magenta."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from merge_server.merging.fuse import FusedMap
from protocol.grid import OCCUPIED_MIN

__all__ = ["PALETTE", "overlay_image"]

# BGR, distinguishable on grey (Okabe-Ito)
PALETTE = [
    (178, 114, 0),
    (0, 159, 230),
    (115, 158, 0),
    (0, 94, 213),
    (167, 121, 204),
    (233, 180, 86),
    (66, 228, 240),
    (0, 0, 0),
]
CONFLICT = (255, 0, 255)


def overlay_image(fused: FusedMap, occupied_min: int = OCCUPIED_MIN) -> NDArray[np.uint8]:
    """BGR image, top row = highest y (as map images are stored)."""
    h, w = fused.grid.shape
    img = np.full((h, w, 3), 205, dtype=np.float32)
    free = fused.grid.data == 0
    img[free] = 250
    for i, layer in enumerate(fused.layers.values()):
        colour = np.array(PALETTE[i % len(PALETTE)], dtype=np.float32)
        seen_free = (layer >= 0) & (layer < occupied_min)
        img[seen_free] = 0.85 * img[seen_free] + 0.15 * colour
    for i, layer in enumerate(fused.layers.values()):
        img[layer >= occupied_min] = PALETTE[i % len(PALETTE)]
    img[fused.conflict] = CONFLICT
    return np.ascontiguousarray(np.flipud(img.astype(np.uint8)))
