"""ORB features on a wall image: occupied cells only, softened, so corners of walls (not the
free/unknown frontier or the ends of laser rays) are what gets described."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from merge_server.merging.config import MergeConfig
from merge_server.merging.prepared import SearchLevel

__all__ = ["match_features", "orb_features", "wall_image"]

BORDER = 32  # ORB drops keypoints within ~patchSize of the border: pad so walls there count


def wall_image(occ: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Occupied pixels blurred into ridges (grey 0..255), padded by :data:`BORDER`."""
    img = cv2.GaussianBlur(occ.astype(np.float32), (0, 0), 1.0) * (255.0 / 0.4)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return np.asarray(cv2.copyMakeBorder(img, BORDER, BORDER, BORDER, BORDER, cv2.BORDER_CONSTANT))


def orb_features(
    lv: SearchLevel, cfg: MergeConfig
) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """Keypoint positions (search-level pixels) and ORB descriptors, cached on the level."""
    if lv.keypoints is None or lv.descriptors is None:
        orb = cv2.ORB.create(
            nfeatures=cfg.orb_features,
            scaleFactor=1.3,
            nlevels=3,
            edgeThreshold=15,
            patchSize=31,
            fastThreshold=8,
        )
        kps, des = orb.detectAndCompute(wall_image(lv.occ), None)
        if des is None or not kps:
            lv.keypoints = np.zeros((0, 2))
            lv.descriptors = np.zeros((0, 32), dtype=np.uint8)
        else:
            lv.keypoints = np.array([k.pt for k in kps], dtype=np.float64) - BORDER
            lv.descriptors = np.asarray(des, dtype=np.uint8)
    return lv.keypoints, lv.descriptors


def match_features(
    des_a: NDArray[np.uint8], des_b: NDArray[np.uint8], ratio: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Brute-force Hamming 2-NN from B to A with Lowe's ratio test: (indices in A, in B)."""
    if len(des_a) < 2 or len(des_b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    ia, ib = [], []
    for m in bf.knnMatch(des_b, des_a, k=2):
        if len(m) == 2 and m[0].distance < ratio * m[1].distance:
            ia.append(m[0].trainIdx)
            ib.append(m[0].queryIdx)
    return np.array(ia, dtype=np.int64), np.array(ib, dtype=np.int64)
