"""The rectified Middlebury 2014 "Motorcycle" pair shipped with scikit-image
(``skimage.data.stereo_motorcycle``, downsampled 4x), with cameras from the calibration in its
docstring: focal 994.978 px, principal point (311.193, 254.877) px in the left image, the right
image's principal point shifted by ``doffs`` = 31.086 px in x, baseline 193.001 mm.

Rectified means both cameras have the same rotation and the right camera sits ``baseline`` to the
right of the left one, so epipolar lines are image rows: ``F ~ [[0, 0, 0], [0, 0, -1], [0, 1, 0]]``.
World = left camera frame, units mm.
"""

from __future__ import annotations

import numpy as np

from helpers import geometry

__all__ = ["load_motorcycle", "FOCAL_PX", "PRINCIPAL_POINT", "DOFFS_PX", "BASELINE_MM"]

FOCAL_PX = 994.978
PRINCIPAL_POINT = (311.193, 254.877)
DOFFS_PX = 31.086
BASELINE_MM = 193.001


def load_motorcycle() -> dict:
    """The motorcycle pair in the book's pair layout.

    Returns:
        dict with ``images (2, 500, 741, 3) uint8`` (left, right), ``K (2, 3, 3)``,
        ``extrinsics (2, 3, 4)`` (camera-from-world, world = left camera, mm), ``F (3, 3)``
        (``x2^T F x1 = 0``, unit norm), ``disparity (500, 741)`` float (left image, NaN = unknown;
        ``x_right = x_left - disparity``) and ``meta``.
    """
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    f, (cx, cy) = FOCAL_PX, PRINCIPAL_POINT
    K1 = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    K2 = K1.copy()
    K2[0, 2] = cx + DOFFS_PX
    T1 = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    T2 = np.concatenate([np.eye(3), np.array([[-BASELINE_MM], [0.0], [0.0]])], 1)  # centre at +x
    F = geometry.fundamental_from_cameras(K1, T1, K2, T2)
    disp = np.asarray(disp, np.float64)
    if disp.ndim == 3:
        disp = disp[..., 0]
    meta = {"dataset": "middlebury2014", "scene": "motorcycle", "rectified": True,
            "baseline_mm": BASELINE_MM, "angle_deg": 0.0}
    return {"images": np.stack([left, right]), "K": np.stack([K1, K2]),
            "extrinsics": np.stack([T1, T2]), "F": F, "disparity": disp, "meta": meta}
