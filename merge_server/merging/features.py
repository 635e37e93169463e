"""ORB features on a wall image: walls only, softened, so corners of walls (not the
free/unknown frontier or the ends of laser rays) are what gets described."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import PreparedMap

__all__ = ["Features", "match_candidates", "orb_features", "wall_image"]

BORDER = 32  # ORB drops keypoints within ~patchSize of the border: pad so walls there count


@dataclass(frozen=True, eq=False)
class Features:
    pts: NDArray[np.float64]  # (N, 2) keypoints, level pixels
    angles: NDArray[np.float64]  # (N,) keypoint orientations, radians
    descriptors: NDArray[np.uint8]  # (N, 32)


def wall_image(walls: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Walls blurred into ridges (grey 0..255), padded by :data:`BORDER`."""
    img = cv2.GaussianBlur(walls.astype(np.float32), (0, 0), 1.0) * (255.0 / 0.4)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return np.asarray(cv2.copyMakeBorder(img, BORDER, BORDER, BORDER, BORDER, cv2.BORDER_CONSTANT))


def orb_features(pm: PreparedMap, factor: int, cfg: MergeConfig) -> Features:
    """ORB keypoints and descriptors of the walls at level ``factor``, cached."""
    hit = pm.cache.get(("orb", factor))
    if isinstance(hit, Features):
        return hit
    orb = cv2.ORB.create(
        nfeatures=cfg.orb_features,
        scaleFactor=1.3,
        nlevels=3,
        edgeThreshold=15,
        patchSize=31,
        fastThreshold=8,
    )
    kps, des = orb.detectAndCompute(wall_image(pm.level(factor).walls), None)
    if des is None or not kps:
        out = Features(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 32), dtype=np.uint8))
    else:
        pts = np.array([k.pt for k in kps], dtype=np.float64) - BORDER
        ang = np.radians(np.array([k.angle for k in kps], dtype=np.float64))
        out = Features(pts, ang, np.asarray(des, dtype=np.uint8))
    pm.cache[("orb", factor)] = out
    return out


def match_candidates(
    fa: Features, fb: Features, k: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Brute-force Hamming: each B descriptor's ``k`` nearest A descriptors, as (indices in
    A, indices in B). No ratio test: on occupancy grids the right match is often not the
    nearest one, and the guided RANSAC copes with the outliers."""
    if len(fa.descriptors) < 2 or len(fb.descriptors) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    found = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(fb.descriptors, fa.descriptors, k=k)
    pairs = np.array([(m.trainIdx, m.queryIdx) for ms in found for m in ms], dtype=np.int64)
    if not len(pairs):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return pairs[:, 0], pairs[:, 1]
