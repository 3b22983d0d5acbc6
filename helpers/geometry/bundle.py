"""A small bundle adjustment: cameras and points refined together on reprojection error
(scipy least_squares with a sparse Jacobian; H&Z sec. 18.1).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import Tensor

from helpers.geometry._core import to_numpy


def _float64(x: Any, name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)
    a = a.astype(np.float64)
    if a.shape[a.ndim - len(shape_tail):] != shape_tail or a.ndim != len(shape_tail) + 1:
        tail = ", ".join(str(s) for s in shape_tail)
        raise ValueError(f"{name} must have shape (n, {tail}), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains {int((~np.isfinite(a)).sum())} NaN or inf value(s)")
    return a


def bundle_adjust(K, T_init, X_init, observations, fix_first: bool = True, fix_scale: bool = True,
                  loss: str = "linear", f_scale: float = 1.0, max_nfev: int | None = None,
                  tol: float = 1e-10, verbose: int = 0):
    """Bundle adjustment of camera poses and 3D points, intrinsics fixed (H&Z sec. 18.1, A6.3).

    Minimises the squared reprojection error ``sum_m |x_m - proj(K_c, T_c, X_p)|^2`` over the
    observations ``m = (c, p, x_m)`` with ``scipy.optimize.least_squares`` (``method='trf'``,
    ``x_scale='jac'``, finite differences with ``jac_sparsity``: observation m depends only on
    camera c and point p, the sparse structure that H&Z sec. A6.3 exploits).

    Parameters: camera c's rotation as an axis-angle increment ``w_c`` on its initial rotation,
    ``R_c = exp([w_c]_x) R_c^0``, its translation ``t_c``, and each point's ``X_p``. The gauge (a
    similarity of the whole scene changes no reprojection, H&Z sec. 18.1): with ``fix_first`` camera
    0 is held at its initial pose (6 DoF) and, with ``fix_scale``, the distance between the centres
    of cameras 0 and 1 stays at its initial value: camera 1's centre moves on that sphere (2
    parameters for its direction) instead of having a free translation. ``fix_first=False`` fixes
    nothing: the optimum is then defined only up to a similarity (trf copes with the rank-deficient
    Jacobian).

    Everything is numpy float64 (tensors are converted; the results are numpy).

    Args:
        K: ``(3, 3)`` shared or ``(C, 3, 3)`` per camera; T_init: ``(C, 3, 4)`` camera-from-world;
            X_init: ``(P, 3)``; observations: ``(camera_index (M,), point_index (M,), pixels (M, 2))``.
        loss, f_scale: passed to least_squares (``'huber'``, ``'soft_l1'`` ... for outliers).
        max_nfev, tol: least_squares' iteration cap and its ``ftol = xtol = gtol``.
    Returns:
        T ``(C, 3, 4)``, X ``(P, 3)``, rms_before, rms_after: the root-mean-square reprojection error
        in px, ``sqrt(mean_m |x_m - proj|^2)`` (the distance per observation, as
        ``cv2.calibrateCamera`` reports; with noise sigma per coordinate it is about ``sqrt(2) sigma``
        at the truth).
    Raises:
        ValueError: shapes, NaN/inf, indices out of range, fewer than 2 cameras (with ``fix_scale``),
            coincident first two camera centres, or an initial point behind (depth <= 0) a camera
            that observes it.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix
    from scipy.spatial.transform import Rotation

    T0 = _float64(T_init, "T_init", (3, 4))
    X0 = _float64(X_init, "X_init", (3,))
    C, P = T0.shape[0], X0.shape[0]
    Kn = K.detach().cpu().numpy() if isinstance(K, Tensor) else np.asarray(K)
    Kn = Kn.astype(np.float64)
    if Kn.shape == (3, 3):
        Kn = np.broadcast_to(Kn, (C, 3, 3))
    if Kn.shape != (C, 3, 3) or not np.isfinite(Kn).all():
        raise ValueError(f"K must be a finite (3, 3) or ({C}, 3, 3) array, got shape {Kn.shape}")
    if not isinstance(observations, (tuple, list)) or len(observations) != 3:
        raise ValueError("observations must be a tuple (camera_index (M,), point_index (M,), pixels (M, 2))")
    cam = np.asarray(to_numpy(observations[0])).astype(np.int64).ravel()
    pt = np.asarray(to_numpy(observations[1])).astype(np.int64).ravel()
    uv = _float64(observations[2], "pixels", (2,))
    M = uv.shape[0]
    if cam.shape != (M,) or pt.shape != (M,):
        raise ValueError(f"camera_index and point_index must have shape ({M},) like pixels, got "
                         f"{cam.shape} and {pt.shape}")
    if M == 0 or cam.min() < 0 or cam.max() >= C or pt.min() < 0 or pt.max() >= P:
        raise ValueError(f"observation indices out of range: cameras must be in [0, {C}), points in "
                         f"[0, {P}), and there must be at least one observation")
    fix_scale = fix_scale and fix_first
    if fix_scale and C < 2:
        raise ValueError(f"fix_scale needs at least 2 cameras, got {C}")

    R0, t0 = T0[:, :, :3], T0[:, :, 3]
    centres = -np.einsum("cji,cj->ci", R0, t0)  # C = -R^T t
    rot_cams = np.arange(1 if fix_first else 0, C)
    trans_cams = np.arange(2 if fix_scale else (1 if fix_first else 0), C)
    n_rot, n_tr = 3 * len(rot_cams), 3 * len(trans_cams)
    n_dir = 2 if fix_scale else 0
    off_tr, off_dir, off_X = n_rot, n_rot + n_tr, n_rot + n_tr + n_dir
    if fix_scale:
        base0 = centres[1] - centres[0]
        b0 = np.linalg.norm(base0)
        if b0 <= 1e-12 * max(1.0, np.abs(centres).max()):
            raise ValueError("cameras 0 and 1 share a centre: their distance cannot fix the scale "
                             "(reorder the cameras so that the first two have a baseline)")
        u0 = base0 / b0
        basis = np.linalg.svd(u0[None])[2][1:].T  # (3, 2) orthonormal, perpendicular to u0

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R, t = R0.copy(), t0.copy()
        if len(rot_cams):
            R[rot_cams] = Rotation.from_rotvec(p[:n_rot].reshape(-1, 3)).as_matrix() @ R0[rot_cams]
        if len(trans_cams):
            t[trans_cams] = p[off_tr:off_dir].reshape(-1, 3)
        if fix_scale:
            u = u0 + basis @ p[off_dir:off_X]
            t[1] = -R[1] @ (centres[0] + b0 * u / np.linalg.norm(u))
        return R, t, p[off_X:].reshape(P, 3)

    def reproject(R, t, X):
        Xc = np.einsum("mij,mj->mi", R[cam], X[pt]) + t[cam]
        x = np.einsum("mij,mj->mi", Kn[cam], Xc)
        return x[:, :2] / x[:, 2:], Xc[:, 2]

    def residuals(p: np.ndarray) -> np.ndarray:
        return (reproject(*unpack(p))[0] - uv).ravel()

    proj0, depth0 = reproject(R0, t0, X0)
    if (depth0 <= 0).any():
        m = int(np.argmax(depth0 <= 0))
        raise ValueError(f"{int((depth0 <= 0).sum())} observation(s) of points behind their camera "
                         f"(depth <= 0), e.g. point {pt[m]} in camera {cam[m]}: fix the initial points "
                         "(triangulate them) or the observations")
    rms_before = float(np.sqrt(((proj0 - uv) ** 2).sum(1).mean()))

    # Jacobian structure: rows 2m, 2m+1 depend on camera cam[m]'s parameters and point pt[m]'s
    cols_of_cam = [[] for _ in range(C)]
    for i, c in enumerate(rot_cams):
        cols_of_cam[c] += [3 * i, 3 * i + 1, 3 * i + 2]
    for i, c in enumerate(trans_cams):
        cols_of_cam[c] += [off_tr + 3 * i, off_tr + 3 * i + 1, off_tr + 3 * i + 2]
    if fix_scale:
        cols_of_cam[1] += [off_dir, off_dir + 1]
    rows, cols = [], []
    for c in range(C):
        m = np.nonzero(cam == c)[0]
        if len(m) and cols_of_cam[c]:
            cc = np.asarray(cols_of_cam[c])
            r = np.concatenate([2 * m, 2 * m + 1])
            rows.append(np.repeat(r, len(cc)))
            cols.append(np.tile(cc, len(r)))
    r = np.concatenate([2 * np.arange(M), 2 * np.arange(M) + 1])
    rows.append(np.repeat(r, 3))
    cols.append(off_X + 3 * np.tile(pt, 2).repeat(3) + np.tile([0, 1, 2], 2 * M))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n_par = off_X + 3 * P
    sparsity = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * M, n_par)).tocsr()
    sparsity.data[:] = 1.0

    p0 = np.concatenate([np.zeros(n_rot), t0[trans_cams].ravel(), np.zeros(n_dir), X0.ravel()])
    # tight LSMR tolerances for the trust-region subproblem: with the defaults (1e-8) trf stalls
    # ~1e-4 deg short of the optimum that COLMAP/Ceres reaches; with these it agrees to ~1e-9.
    res = least_squares(residuals, p0, jac_sparsity=sparsity, method="trf", x_scale="jac", loss=loss,
                        f_scale=f_scale, ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev, verbose=verbose,
                        tr_solver="lsmr", tr_options={"atol": 1e-14, "btol": 1e-14})
    R, t, X = unpack(res.x)
    rms_after = float(np.sqrt((residuals(res.x).reshape(M, 2) ** 2).sum(1).mean()))
    return np.concatenate([R, t[:, :, None]], -1), X.copy(), rms_before, rms_after
