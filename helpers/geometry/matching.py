"""Classical matching baselines (OpenCV): SIFT + Lowe's ratio test, and F from matches with
RANSAC, MAGSAC++ or the plain 8-point algorithm.

Chapters 1, 3 and 7 use these as "the classical pipeline": SIFT -> ratio test -> robust F. Points
are ``(N, 2)`` float32 in the OpenCV pixel convention (centre of the top-left pixel is (0, 0)),
which is also the convention of OpenCV's keypoints. ``estimate_fundamental`` returns ``None`` for
F when the estimator fails, which later chapters count as an invalid output.
"""

from __future__ import annotations

import cv2
import numpy as np

from helpers import geometry

__all__ = ["sift_matches", "estimate_fundamental", "METHODS"]

METHODS = {"ransac": cv2.FM_RANSAC, "magsac": cv2.USAC_MAGSAC, "8point": cv2.FM_8POINT}


def _gray(img: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"{name} must be (H, W) or (H, W, 3) RGB, got shape {img.shape}")
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.max() <= 1.0:
            img = img * 255.0
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img if img.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)


def sift_matches(img1: np.ndarray, img2: np.ndarray, ratio: float = 0.8,
                 max_features: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints (``cv2.SIFT_create``) matched by brute force with Lowe's ratio test.

    A match of a view-1 descriptor is kept when its nearest view-2 descriptor is closer than
    ``ratio`` times the second nearest (Lowe 2004, sec. 7.1).

    Args:
        img1, img2: ``(H, W, 3)`` uint8 RGB (or gray, or float in [0, 1]).
        ratio: Lowe ratio threshold. max_features: SIFT keeps the strongest this many.
    Returns:
        pts1, pts2 ``(N, 2)`` float32 pixel coordinates of the matches (N may be 0).
    """
    g1, g2 = _gray(img1, "img1"), _gray(img2, "img2")
    sift = cv2.SIFT_create(nfeatures=int(max_features))
    kp1, d1 = sift.detectAndCompute(g1, None)
    kp2, d2 = sift.detectAndCompute(g2, None)
    empty = np.zeros((0, 2), np.float32)
    if d1 is None or d2 is None or len(kp1) < 2 or len(kp2) < 2:
        return empty, empty.copy()
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not good:
        return empty, empty.copy()
    pts1 = np.float32([kp1[m.queryIdx].pt for m in good])
    pts2 = np.float32([kp2[m.trainIdx].pt for m in good])
    return pts1, pts2


def estimate_fundamental(pts1: np.ndarray, pts2: np.ndarray, method: str = "ransac",
                         threshold: float = 1.0, confidence: float = 0.999,
                         max_iters: int = 10000, seed: int = 0):
    """F from matches with ``cv2.findFundamentalMat`` (``x2^T F x1 = 0``).

    Args:
        pts1, pts2: ``(N, 2)`` pixels.
        method: ``"ransac"`` (FM_RANSAC), ``"magsac"`` (USAC_MAGSAC, MAGSAC++) or ``"8point"``
            (FM_8POINT on all matches, no outlier rejection).
        threshold: inlier threshold in px (RANSAC: distance to the epipolar line; MAGSAC: its
            noise scale bound). confidence, max_iters: robust estimator settings.
        seed: seeds OpenCV's random generator (``cv2.setRNGSeed``) so runs repeat.
    Returns:
        ``(F, inliers)``: F ``(3, 3)`` float64 with unit Frobenius norm and fixed sign, inliers
        ``(N,)`` bool; ``(None, None)`` when there are fewer than 8 matches or OpenCV finds no F (or raises
        on a degenerate configuration).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    p1 = np.ascontiguousarray(np.asarray(pts1, np.float64).reshape(-1, 2))
    p2 = np.ascontiguousarray(np.asarray(pts2, np.float64).reshape(-1, 2))
    if p1.shape != p2.shape:
        raise ValueError(f"pts1 and pts2 must have the same shape, got {p1.shape} and {p2.shape}")
    if len(p1) < 8 or not (np.isfinite(p1).all() and np.isfinite(p2).all()):
        return None, None
    cv2.setRNGSeed(int(seed))
    try:
        if method == "8point":
            F, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_8POINT)
        else:
            F, mask = cv2.findFundamentalMat(p1, p2, METHODS[method], float(threshold),
                                             float(confidence), int(max_iters))
    except cv2.error:  # USAC asserts on degenerate samples (e.g. all matches on a line): no F
        return None, None
    if F is None or F.shape != (3, 3) or not np.isfinite(F).all():
        return None, None
    inliers = np.ones(len(p1), bool) if mask is None else mask.ravel().astype(bool)
    return geometry.normalize_fundamental(np.asarray(F, np.float64)), inliers
