"""Cameras of an image pair from DUSt3R's pointmaps (the study's post-processing of DUSt3R).

DUSt3R predicts no cameras: for every pixel of both views a 3D point in view 1's camera frame and
a confidence. :func:`recover_pair_cameras` (batched, torch in) and :func:`recover_pair` (one pair,
numpy) turn those into the book's cameras as DUSt3R's own pair viewer does: view 1's focal from its
pointmap (:func:`estimate_focal`, Weiszfeld), view 2's pose (and focal) by PnP RANSAC, with the
failures counted as invalid instead of falling back to the identity. :func:`recover_pair_cameras`
says exactly where it differs from the viewer.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from scipy.optimize import least_squares
from torch import Tensor

__all__ = ["pixel_grid", "estimate_focal", "recover_pair", "recover_pair_cameras"]


def pixel_grid(h: int, w: int) -> np.ndarray:
    """``(H, W, 2)`` float64 pixel centres ``(x, y)``, OpenCV convention (top-left centre = (0, 0))."""
    ys, xs = np.mgrid[:h, :w].astype(np.float64)
    return np.stack((xs, ys), -1)


def estimate_focal(pts3d: np.ndarray, pixels: np.ndarray, iters: int = 10) -> float:
    """Focal f (pixels) of a camera seeing ``pts3d (N, 3)`` (its own frame) at ``pixels (N, 2)``
    relative to the principal point, minimising ``sum |pixel - f * (x, y) / z|``.

    DUSt3R's ``estimate_focal_knowing_depth(focal_mode='weiszfeld')``: the least-squares focal,
    then ``iters`` re-weighted least-squares (Weiszfeld) steps with weights 1 / residual.
    """
    pts3d, pixels = np.asarray(pts3d, np.float64), np.asarray(pixels, np.float64)
    xy = np.nan_to_num(pts3d[:, :2] / pts3d[:, 2:3], nan=0.0, posinf=0.0, neginf=0.0)
    dot_xy_px, dot_xy_xy = (xy * pixels).sum(-1), (xy * xy).sum(-1)
    focal = dot_xy_px.mean() / dot_xy_xy.mean()
    for _ in range(iters):
        w = 1.0 / np.clip(np.linalg.norm(pixels - focal * xy, axis=-1), 1e-8, None)
        focal = (w * dot_xy_px).mean() / (w * dot_xy_xy).mean()
    return float(focal)


def _intrinsics(f: float, pp: np.ndarray) -> np.ndarray:
    return np.array([[f, 0.0, pp[0]], [0.0, f, pp[1]], [0.0, 0.0, 1.0]])


def _project(X: np.ndarray, R: np.ndarray, t: np.ndarray, f: float, pp: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` of points ``X (N, 3)`` seen by camera ``[R | t]`` with focal f, principal point pp."""
    Xc = X @ R.T + t
    return f * Xc[:, :2] / np.clip(Xc[:, 2:3], 1e-9, None) + pp


def _refine_focal_pose(X, x, pp, f, rvec, t, reproj_px, max_points, rng):
    """Minimise the robust (Huber, scale ``reproj_px``) reprojection error over (log f, rotation,
    translation), from a PnP start, on that start's inliers (at most ``max_points`` of them)."""
    R = cv2.Rodrigues(rvec)[0]
    inl = np.flatnonzero(np.linalg.norm(_project(X, R, t, f, pp) - x, axis=-1) < reproj_px)
    if len(inl) < 8:
        return f, rvec, t
    if len(inl) > max_points:
        inl = rng.choice(inl, max_points, replace=False)
    Xi, xi = X[inl], x[inl]

    def residual(p):
        return (_project(Xi, cv2.Rodrigues(p[1:4])[0], p[4:], np.exp(p[0]), pp) - xi).ravel()

    p0 = np.concatenate(([np.log(f)], rvec, t))
    res = least_squares(residual, p0, loss="huber", f_scale=reproj_px, x_scale="jac", max_nfev=200)
    if not np.isfinite(res.x).all():
        return f, rvec, t
    return float(np.exp(res.x[0])), res.x[1:4], res.x[4:]


def recover_pair(pts3d_1, pts3d_2, conf_1, conf_2, *, min_conf: float = 3.0, min_points: int = 16,
                 min_inlier_ratio: float = 0.1, reproj_px: float = 5.0, ransac_iters: int = 100,
                 max_search_points: int = 4096, pts3d_2_own=None, seed: int = 0) -> dict:
    """Cameras of one pair from DUSt3R's pointmaps (numpy, one pair; see :func:`recover_pair_cameras`).

    Returns ``dict(extrinsics (2, 3, 4), intrinsics (2, 3, 3), valid: bool, reason: str,
    inliers: int)``; NaN cameras where ``valid`` is False.
    """
    p1, p2 = np.asarray(pts3d_1, np.float64), np.asarray(pts3d_2, np.float64)
    c1, c2 = np.asarray(conf_1, np.float64), np.asarray(conf_2, np.float64)
    h, w = p1.shape[:2]
    pp = np.array([(w - 1) / 2.0, (h - 1) / 2.0])  # image centre, pixel-centre convention
    pix = pixel_grid(h, w)
    nan = dict(extrinsics=np.full((2, 3, 4), np.nan), intrinsics=np.full((2, 3, 3), np.nan),
               valid=False, inliers=0)

    def fail(reason: str) -> dict:
        return dict(nan, reason=reason)

    # 1. focal of view 1 from its own pointmap (its camera frame is the world)
    m1 = (c1 > min_conf) & np.isfinite(p1).all(-1) & np.isfinite(c1) & (p1[..., 2] > 0)
    if m1.sum() < min_points:
        return fail(f"view 1: {int(m1.sum())} confident points in front of the camera < {min_points}")
    f1 = estimate_focal(p1[m1], pix[m1] - pp)
    if not (np.isfinite(f1) and f1 > 0):
        return fail(f"view 1: focal estimate {f1:.3g} is not positive and finite")

    # 2. pose of view 2 by PnP RANSAC on (view-2 pixel, view-2 point in view-1 frame)
    m2 = (c2 > min_conf) & np.isfinite(p2).all(-1) & np.isfinite(c2)
    n2 = int(m2.sum())
    if n2 < min_points:
        return fail(f"view 2: {n2} confident points < {min_points}")
    X, x = p2[m2], pix[m2]
    rng = np.random.default_rng(seed)
    sub = rng.choice(n2, max_search_points, replace=False) if n2 > max_search_points else slice(None)

    def pnp(f, Xs, xs):
        cv2.setRNGSeed(seed)
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                Xs.astype(np.float32), xs.astype(np.float32), _intrinsics(f, pp).astype(np.float32), None,
                iterationsCount=ransac_iters, reprojectionError=reproj_px, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            return None
        if not ok or inl is None or len(inl) < 4 or not np.isfinite(tvec).all():
            return None
        return rvec.reshape(3), tvec.reshape(3), len(inl)

    if pts3d_2_own is not None:  # DUSt3R's pair viewer: view 2's focal from its own-frame pointmap
        q = np.asarray(pts3d_2_own, np.float64)
        mq = m2 & np.isfinite(q).all(-1) & (q[..., 2] > 0)
        f2 = estimate_focal(q[mq], pix[mq] - pp) if mq.sum() >= min_points else np.nan
        if not (np.isfinite(f2) and f2 > 0):
            return fail(f"view 2: focal estimate {f2:.3g} from its own pointmap is not positive and finite")
        sol = pnp(f2, X, x)
        if sol is None:
            return fail("view 2: PnP RANSAC found no pose")
        rvec, t = sol[:2]
    else:  # focal and pose of view 2 jointly
        s = max(h, w)
        best = None
        for f in [f1, *np.geomspace(s / 2, 3 * s, 21)]:  # view 1's focal, then DUSt3R's fast_pnp grid
            sol = pnp(f, X[sub], x[sub])
            if sol is not None and (best is None or sol[2] > best[3]):
                best = (f, *sol)
        if best is None:
            return fail("view 2: PnP RANSAC found no pose at any tentative focal")
        f2, rvec, t, _ = best
        f2, rvec, t = _refine_focal_pose(X, x, pp, f2, rvec, t, reproj_px, max_search_points, rng)
    R = cv2.Rodrigues(rvec)[0]
    err = np.linalg.norm(_project(X, R, t, f2, pp) - x, axis=-1)
    inl = np.flatnonzero(err < reproj_px)
    if not (np.isfinite(f2) and f2 > 0):
        return fail(f"view 2: focal estimate {f2:.3g} is not positive and finite")
    if len(inl) < max(min_points, min_inlier_ratio * n2):
        return fail(f"view 2: PnP pose has {len(inl)} inliers of {n2} confident points "
                    f"(< max({min_points}, {min_inlier_ratio} x {n2}))")
    ext = np.stack([np.eye(3, 4), np.concatenate((R, t[:, None]), 1)])
    K = np.stack([_intrinsics(f1, pp), _intrinsics(f2, pp)])
    if not (np.isfinite(ext).all() and np.isfinite(K).all()):
        return fail("non-finite camera")
    return dict(extrinsics=ext, intrinsics=K, valid=True, reason="", inliers=int(len(inl)))


def recover_pair_cameras(pts3d_1: Tensor, pts3d_2: Tensor, conf_1: Tensor, conf_2: Tensor,
                         **kwargs) -> tuple[Tensor, Tensor, Tensor]:
    """Cameras of a batch of pairs from DUSt3R's pointmaps (the study's post-processing).

    Args:
        pts3d_1: ``(B, H, W, 3)`` view 1's pointmap in its own camera frame (head 1).
        pts3d_2: ``(B, H, W, 3)`` view 2's pointmap in view 1's frame (head 2).
        conf_1, conf_2: ``(B, H, W)`` confidences (>= 1).
        kwargs: of :func:`recover_pair`: ``min_conf=3`` (DUSt3R's default confidence threshold),
            ``min_points=16``, ``min_inlier_ratio=0.1``, ``reproj_px=5``, ``ransac_iters=100``,
            ``max_search_points=4096``, ``pts3d_2_own`` (``(B, H, W, 3)``, view 2's pointmap in its own frame,
            e.g. head 1 of the swapped pair).

    Returns:
        extrinsics ``(B, 2, 3, 4)`` camera-from-world, world = view 1's camera (view 1 is [I | 0]);
        intrinsics ``(B, 2, 3, 3)`` with principal point at the image centre ((W-1)/2, (H-1)/2);
        valid ``(B,)`` bool. Invalid pairs have NaN cameras.

    Method (DUSt3R's ``PairViewer``, with the differences said here):

    1. Focal of view 1 from its own pointmap: Weiszfeld estimate (:func:`estimate_focal`) over the
       confident points (conf > ``min_conf``) in front of the camera; principal point at the centre.
       DUSt3R uses every pixel and pp = (W/2, H/2), half a pixel off the centre in our convention.
    2. Pose of view 2: ``cv2.solvePnPRansac`` (SQPnP, ``ransac_iters`` iterations, ``reproj_px`` px)
       between view-2 pixels and view 2's confident points in view 1's frame, which gives
       camera-from-world directly. DUSt3R's pair viewer takes view 2's focal from view 2's own
       pointmap, which needs a second forward pass on the swapped pair; give that pointmap as
       ``pts3d_2_own`` to do exactly this. Without it (``forward`` runs one pass, so that hooks and
       knockouts act on one pair) focal and pose of view 2 are estimated jointly: PnP RANSAC at
       tentative focals (view 1's, then DUSt3R's ``fast_pnp`` grid ``geomspace(S/2, 3S, 21)``,
       S = max(H, W); on at most ``max_search_points`` points) keeps the start with most inliers,
       then the robust (Huber) reprojection error is minimised over (focal, R, t) on its inliers.
       (Alternating PnP with the Weiszfeld focal of ``R X + t`` was tried first: it stalls at a wrong
       focal because focal and depth translation trade off.)
    3. Invalid (``valid`` False, NaN cameras) when either view has fewer than ``min_points``
       confident points, a focal is not positive and finite, PnP finds no pose, or the final pose
       has fewer than ``max(min_points, min_inlier_ratio * N)`` inliers (< ``reproj_px``) among
       view 2's N confident points. DUSt3R's viewer silently falls back to the identity pose where
       PnP fails; the study counts such pairs as invalid. ``min_inlier_ratio=0`` accepts any pose
       PnP returns.
    """
    own = kwargs.pop("pts3d_2_own", None)
    arrays = [t.detach().float().cpu().numpy() for t in (pts3d_1, pts3d_2, conf_1, conf_2)]
    own = None if own is None else own.detach().float().cpu().numpy()
    exts, Ks, valid = [], [], []
    for b in range(arrays[0].shape[0]):
        r = recover_pair(*(a[b] for a in arrays), pts3d_2_own=None if own is None else own[b], **kwargs)
        exts.append(r["extrinsics"])
        Ks.append(r["intrinsics"])
        valid.append(r["valid"])
    return (torch.from_numpy(np.stack(exts)).float(), torch.from_numpy(np.stack(Ks)).float(),
            torch.tensor(valid, dtype=torch.bool))
