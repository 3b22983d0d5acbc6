"""Two-view geometry the book teaches: cameras, projection, E and F, errors, 8-point, RANSAC,
7-point, decomposing E and the cheirality test, triangulation, homographies (DLT, plane-induced,
the planar degeneracy of F), calibrated rectification and a small bundle adjustment.

Everything is torch and batched over leading dimensions (``*``), in the style of
``kornia.geometry.epipolar``: docstrings give shapes, inputs are checked with messages that name
what was got, and each function cites the equation of Hartley & Zisserman, *Multiple View
Geometry*, 2nd ed. (H&Z) that it implements. A function given numpy arrays returns numpy arrays
(computed in float64); given tensors it returns tensors and is differentiable where it says so.

Conventions (CONTRIBUTING.md): pixels in the OpenCV convention (centre of the top-left pixel is
(0, 0)); cameras with OpenCV axes (x right, y down, z forward), extrinsics camera-from-world
``T = [R | t]`` with ``x_cam = R X + t``; ``F`` maps view-1 points to view-2 lines,
``x2^T F x1 = 0``. Points are ``(*, N, 2)`` pixels or ``(*, N, 3)`` homogeneous.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "intrinsics_from_focal", "look_at", "relative_pose", "skew", "essential_from_pose",
    "fundamental_from_essential", "fundamental_from_cameras", "project", "rank2_projection",
    "algebraic_error", "sampson_distance", "symmetric_epipolar_distance", "singular_value_ratio",
    "eight_point", "ransac_fundamental", "camera_angle_deg", "rotation_angle_deg",
    "epipolar_lines", "epipoles", "normalize_fundamental", "projection_matrix", "decompose_essential",
    "triangulate_points", "pose_from_essential", "seven_point", "fundamental_nullity",
    "homography_dlt", "homography_from_plane", "rectify_calibrated", "bundle_adjust",
]


# ----------------------------------------------------------------------------- numpy in, numpy out
def _to_numpy(obj: Any) -> Any:
    if isinstance(obj, Tensor):
        return obj.detach().cpu().numpy()
    if isinstance(obj, tuple):
        return tuple(_to_numpy(o) for o in obj)
    if isinstance(obj, list):
        return [_to_numpy(o) for o in obj]
    if isinstance(obj, dict):
        return {k: _to_numpy(v) for k, v in obj.items()}
    return obj


def _to_torch(obj: Any, like: Tensor | None = None) -> Any:
    if isinstance(obj, np.ndarray):
        t = torch.from_numpy(np.ascontiguousarray(obj))
        if t.dtype == torch.bool:
            return t if like is None else t.to(like.device)
        return t.double() if like is None else t.to(like.device, like.dtype)
    return obj


def numpy_io(fn: Callable) -> Callable:
    """Decorator: numpy in, numpy out. If any argument is a numpy array and none is a tensor,
    numpy arguments become float64 tensors (booleans stay boolean) and tensors in the result come
    back as numpy arrays. Mixed with tensors, numpy arguments take the first tensor's dtype and
    device, and the result stays torch."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        values = (*args, *kwargs.values())
        if not any(isinstance(a, np.ndarray) for a in values):
            return fn(*args, **kwargs)
        like = next((a for a in values if isinstance(a, Tensor)), None)
        args = tuple(_to_torch(a, like) for a in args)
        kwargs = {k: _to_torch(v, like) for k, v in kwargs.items()}
        out = fn(*args, **kwargs)
        return out if like is not None else _to_numpy(out)

    return wrapper


# ----------------------------------------------------------------------------- input checks
def _check_tensor(x: Any, name: str) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or numpy.ndarray, got {type(x).__name__}")
    return x


def _check_matrix(M: Any, name: str, shape: tuple[int, int] = (3, 3)) -> Tensor:
    M = _check_tensor(M, name)
    if M.dim() < 2 or tuple(M.shape[-2:]) != shape:
        raise ValueError(f"{name} must have shape (*, {shape[0]}, {shape[1]}), got {tuple(M.shape)}")
    return M


def _check_finite(x: Tensor, name: str) -> None:
    # one reduction first (NaN and inf propagate through a sum); count only when it is not finite
    if not bool(torch.isfinite(x.detach().sum())) and not torch.isfinite(x).all():
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} contains {bad} NaN or inf value(s)")


def _homogeneous(pts: Any, name: str) -> Tensor:
    """(*, N, 2|3) -> (*, N, 3) homogeneous."""
    pts = _check_tensor(pts, name)
    if pts.dim() < 2 or pts.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (*, N, 2) or (*, N, 3), got {tuple(pts.shape)}")
    if pts.shape[-1] == 2:
        pts = torch.cat([pts, torch.ones_like(pts[..., :1])], dim=-1)
    return pts


def _check_pair(pts1: Any, pts2: Any) -> tuple[Tensor, Tensor]:
    x1, x2 = _homogeneous(pts1, "pts1"), _homogeneous(pts2, "pts2")
    if x1.shape != x2.shape:
        raise ValueError(f"pts1 and pts2 must have the same shape, got {tuple(pts1.shape)} and "
                         f"{tuple(pts2.shape)}")
    return x1, x2


def _as_tensor(x: Any, like: Tensor | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x
    dtype = like.dtype if like is not None else torch.float64
    device = like.device if like is not None else None
    return torch.as_tensor(x, dtype=dtype, device=device)


# ----------------------------------------------------------------------------- cameras
def _constructor(fn: Callable) -> Callable:
    """Decorator for functions that build cameras from plain numbers: the result is a tensor only
    when some argument is a tensor, numpy (float64) otherwise (floats, tuples, lists, arrays)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        out = fn(*args, **kwargs)  # the function builds float64 tensors from non-tensor input
        return out if any(isinstance(a, Tensor) for a in (*args, *kwargs.values())) else _to_numpy(out)

    return wrapper


@_constructor
def intrinsics_from_focal(focal_mm, width: int, height: int, sensor_width_mm: float = 36.0) -> Tensor:
    """Pinhole intrinsics from a focal length in mm and the sensor width (H&Z eq. 6.4).

    ``fx = fy = focal_mm / sensor_width_mm * width``; the principal point is the image centre in the
    OpenCV pixel convention, ``cx = (width - 1) / 2``, ``cy = (height - 1) / 2``.

    Args:
        focal_mm: float or ``(*,)``.
    Returns:
        K ``(*, 3, 3)``: a tensor if ``focal_mm`` is one, else a float64 numpy array.
    """
    f = _as_tensor(focal_mm)
    if not f.is_floating_point():
        f = f.double()
    if width <= 0 or height <= 0 or sensor_width_mm <= 0:
        raise ValueError(f"width, height and sensor_width_mm must be positive, got {width}, {height}, "
                         f"{sensor_width_mm}")
    if (f <= 0).any():
        raise ValueError(f"focal_mm must be positive, got {f}")
    fx = f / sensor_width_mm * width
    K = torch.zeros(*f.shape, 3, 3, dtype=f.dtype, device=f.device)
    K[..., 0, 0] = fx
    K[..., 1, 1] = fx
    K[..., 0, 2] = (width - 1) / 2.0
    K[..., 1, 2] = (height - 1) / 2.0
    K[..., 2, 2] = 1.0
    return K


@_constructor
def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> Tensor:
    """Camera-from-world extrinsics of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera z axis points from ``eye`` to ``target``, y points "down" (against ``up``) and
    x = y × z points right. ``x_cam = R X + t`` with ``t = -R eye`` (H&Z eq. 6.6).

    Args:
        eye, target: ``(*, 3)`` world points. up: ``(*, 3)`` or ``(3,)`` world up direction.
    Returns:
        T ``(*, 3, 4)`` = ``[R | t]``: a tensor if an argument is one, else a float64 numpy array.
    """
    eye = _as_tensor(eye)
    target = _as_tensor(target, eye)
    up = _as_tensor(up, eye)
    for n, v in (("eye", eye), ("target", target), ("up", up)):
        if v.shape[-1:] != (3,):
            raise ValueError(f"{n} must have shape (*, 3), got {tuple(v.shape)}")
    eye, target, up = torch.broadcast_tensors(eye, target, up)
    z = target - eye
    zn = z.norm(dim=-1, keepdim=True)
    if (zn < 1e-12).any():
        raise ValueError("eye and target coincide: the viewing direction is undefined")
    z = z / zn
    x = torch.linalg.cross(z, up, dim=-1)
    xn = x.norm(dim=-1, keepdim=True)
    if (xn < 1e-9 * up.norm(dim=-1, keepdim=True)).any():
        raise ValueError("up is parallel to the viewing direction: choose another up vector")
    x = x / xn
    y = torch.linalg.cross(z, x, dim=-1)
    R = torch.stack([x, y, z], dim=-2)
    t = -(R @ eye.unsqueeze(-1))
    return torch.cat([R, t], dim=-1)


@numpy_io
def relative_pose(T1, T2) -> tuple[Tensor, Tensor]:
    """Pose of camera 2 relative to camera 1: ``x_cam2 = R x_cam1 + t``.

    ``R = R2 R1^T``, ``t = t2 - R t1`` (H&Z sec. 9.2: camera 1 becomes ``[I | 0]``).

    Args:
        T1, T2: ``(*, 3, 4)`` camera-from-world extrinsics.
    Returns:
        R ``(*, 3, 3)``, t ``(*, 3)``.
    """
    T1, T2 = _check_matrix(T1, "T1", (3, 4)), _check_matrix(T2, "T2", (3, 4))
    R1, t1, R2, t2 = T1[..., :3], T1[..., 3], T2[..., :3], T2[..., 3]
    R = R2 @ R1.transpose(-1, -2)
    t = t2 - (R @ t1.unsqueeze(-1)).squeeze(-1)
    return R, t


@numpy_io
def skew(v) -> Tensor:
    """Cross-product matrix ``[v]_x`` with ``[v]_x w = v × w`` (H&Z A4.5).

    Args:
        v: ``(*, 3)``.
    Returns:
        ``(*, 3, 3)``.
    """
    v = _check_tensor(v, "v")
    if v.shape[-1:] != (3,):
        raise ValueError(f"v must have shape (*, 3), got {tuple(v.shape)}")
    z = torch.zeros_like(v[..., 0])
    a, b, c = v.unbind(-1)
    return torch.stack([torch.stack([z, -c, b], -1),
                        torch.stack([c, z, -a], -1),
                        torch.stack([-b, a, z], -1)], -2)


@numpy_io
def essential_from_pose(R, t, eps: float = 1e-9) -> Tensor:
    """Essential matrix ``E = [t]_x R`` (H&Z eq. 9.8) of a relative pose ``x_cam2 = R x_cam1 + t``.

    Args:
        R: ``(*, 3, 3)``; t: ``(*, 3)``; eps: smallest accepted ``|t|``.
    Returns:
        E ``(*, 3, 3)``.
    Raises:
        ValueError: if ``|t| <= eps``: coincident camera centres have no epipolar geometry.
    """
    R = _check_matrix(R, "R")
    t = _check_tensor(t, "t")
    if t.shape[-1:] != (3,):
        raise ValueError(f"t must have shape (*, 3), got {tuple(t.shape)}")
    n = t.norm(dim=-1)
    if (n <= eps).any():
        raise ValueError(f"coincident camera centres (|t| = {float(n.min()):.3g} <= {eps:g}): a pure "
                         "rotation has no epipolar geometry and E = [t]_x R is undefined (zero)")
    return skew(t) @ R


@numpy_io
def fundamental_from_essential(E, K1, K2) -> Tensor:
    """``F = K2^{-T} E K1^{-1}`` (H&Z eq. 9.12).

    Args:
        E, K1, K2: ``(*, 3, 3)``.
    Returns:
        F ``(*, 3, 3)``, not normalised (see :func:`normalize_fundamental`).
    """
    E, K1, K2 = _check_matrix(E, "E"), _check_matrix(K1, "K1"), _check_matrix(K2, "K2")
    return torch.linalg.inv(K2).transpose(-1, -2) @ E @ torch.linalg.inv(K1)


@numpy_io
def fundamental_from_cameras(K1, T1, K2, T2, eps: float = 1e-9) -> Tensor:
    """Fundamental matrix of two calibrated cameras: ``x2^T F x1 = 0`` (H&Z eq. 9.2 via 9.12).

    Args:
        K1, K2: ``(*, 3, 3)``; T1, T2: ``(*, 3, 4)`` camera-from-world.
    Returns:
        F ``(*, 3, 3)`` with unit Frobenius norm and fixed sign (:func:`normalize_fundamental`).
    """
    R, t = relative_pose(T1, T2)
    return normalize_fundamental(fundamental_from_essential(essential_from_pose(R, t, eps), K1, K2))


@numpy_io
def project(K, T, X, return_depth: bool = False):
    """Project world points to pixels, ``x ~ K [R | t] X`` (H&Z eq. 6.8).

    Args:
        K: ``(*, 3, 3)``; T: ``(*, 3, 4)``; X: ``(*, N, 3)`` world points.
    Returns:
        pts ``(*, N, 2)``, and depth ``(*, N)`` (z in the camera frame) if ``return_depth``.
    """
    K, T = _check_matrix(K, "K"), _check_matrix(T, "T", (3, 4))
    X = _check_tensor(X, "X")
    if X.dim() < 2 or X.shape[-1] != 3:
        raise ValueError(f"X must have shape (*, N, 3), got {tuple(X.shape)}")
    Xc = X @ T[..., :3].transpose(-1, -2) + T[..., 3].unsqueeze(-2)
    x = Xc @ K.transpose(-1, -2)
    pts = x[..., :2] / x[..., 2:3]
    return (pts, Xc[..., 2]) if return_depth else pts


# ----------------------------------------------------------------------------- F and its errors
@numpy_io
def rank2_projection(F) -> Tensor:
    """Closest rank-2 matrix in Frobenius norm: zero the smallest singular value (H&Z sec. 11.1.1).

    Args:
        F: ``(*, 3, 3)``.
    Returns:
        ``(*, 3, 3)`` = ``U diag(s1, s2, 0) V^T``.
    """
    F = _check_matrix(F, "F")
    U, S, Vh = torch.linalg.svd(F)
    S = torch.cat([S[..., :2], torch.zeros_like(S[..., 2:])], dim=-1)
    return U @ torch.diag_embed(S) @ Vh


@numpy_io
def normalize_fundamental(F, eps: float = 1e-12) -> Tensor:
    """Scale ``F`` to unit Frobenius norm and fix its sign so that its largest-magnitude entry is
    positive (F is defined up to scale, H&Z sec. 9.2.4).

    Args:
        F: ``(*, 3, 3)``.
    Returns:
        ``(*, 3, 3)``.
    """
    F = _check_matrix(F, "F")
    flat = F.flatten(-2)
    idx = flat.abs().argmax(dim=-1, keepdim=True)
    sign = torch.sign(torch.gather(flat, -1, idx))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    norm = flat.norm(dim=-1, keepdim=True).clamp_min(eps)
    return (flat * sign / norm).reshape(F.shape)


@numpy_io
def algebraic_error(pts1, pts2, F) -> Tensor:
    """Signed algebraic residual ``x2^T F x1`` (H&Z eq. 11.2): zero for a perfect match, but its
    value scales with ``F`` and with the pixel coordinates, so it has no unit.

    Args:
        pts1, pts2: ``(*, N, 2|3)``; F: ``(*, 3, 3)``.
    Returns:
        ``(*, N)``.
    """
    x1, x2 = _check_pair(pts1, pts2)
    F = _check_matrix(F, "F")
    return ((x2 @ F) * x1).sum(-1)


@numpy_io
def sampson_distance(pts1, pts2, F, squared: bool = True, eps: float = 1e-12) -> Tensor:
    """Sampson distance, the first-order geometric error of a match (H&Z eq. 11.9), as the study
    defines it (sec. 3.1)::

        d = (x2^T F x1)^2 / (|(F x1)_{1:2}|^2 + |(F^T x2)_{1:2}|^2)      [px^2]

    It does not change when ``F`` is rescaled, and it is in pixels (squared); ``squared=False``
    gives its root, the value the book reports. Same as ``cv2.sampsonDistance``.

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels (homogeneous with last coordinate 1); F: ``(*, 3, 3)``.
    Returns:
        ``(*, N)``.
    """
    x1, x2 = _check_pair(pts1, pts2)
    F = _check_matrix(F, "F")
    Fx1 = x1 @ F.transpose(-1, -2)  # (*, N, 3): rows are F x1
    Ftx2 = x2 @ F  # rows are F^T x2
    num = (x2 * Fx1).sum(-1) ** 2
    den = Fx1[..., 0] ** 2 + Fx1[..., 1] ** 2 + Ftx2[..., 0] ** 2 + Ftx2[..., 1] ** 2
    d = num / den.clamp_min(eps)
    return d if squared else d.clamp_min(0).sqrt()


@numpy_io
def symmetric_epipolar_distance(pts1, pts2, F, squared: bool = True, eps: float = 1e-12) -> Tensor:
    """Symmetric epipolar distance (H&Z eq. 11.10): the squared distances of x2 to the line F x1
    and of x1 to the line F^T x2, summed::

        d = (x2^T F x1)^2 (1 / |(F x1)_{1:2}|^2 + 1 / |(F^T x2)_{1:2}|^2)      [px^2]

    Args:
        pts1, pts2: ``(*, N, 2|3)``; F: ``(*, 3, 3)``.
    Returns:
        ``(*, N)`` (the root if ``squared=False``).
    """
    x1, x2 = _check_pair(pts1, pts2)
    F = _check_matrix(F, "F")
    Fx1 = x1 @ F.transpose(-1, -2)
    Ftx2 = x2 @ F
    num = (x2 * Fx1).sum(-1) ** 2
    d = num * (1.0 / (Fx1[..., 0] ** 2 + Fx1[..., 1] ** 2).clamp_min(eps)
               + 1.0 / (Ftx2[..., 0] ** 2 + Ftx2[..., 1] ** 2).clamp_min(eps))
    return d if squared else d.clamp_min(0).sqrt()


@numpy_io
def singular_value_ratio(F) -> Tensor:
    """``sigma3 / sigma1`` of ``F``: 0 for a valid (rank-2) fundamental matrix; the study accepts
    values below 1e-3 (sec. 3.1).

    Args:
        F: ``(*, 3, 3)``.
    Returns:
        ``(*,)``.
    """
    F = _check_matrix(F, "F")
    S = torch.linalg.svdvals(F)
    return S[..., 2] / S[..., 0].clamp_min(torch.finfo(S.dtype).tiny)


@numpy_io
def epipolar_lines(pts, F, which: int = 1) -> Tensor:
    """Epipolar lines ``(a, b, c)`` with ``a x + b y + c = 0`` and ``a^2 + b^2 = 1`` (H&Z eq. 9.3).

    As ``cv2.computeCorrespondEpilines``, ``which`` names the image that holds ``pts``:
    ``which=1`` gives lines ``F x1`` in image 2, ``which=2`` gives lines ``F^T x2`` in image 1.

    Args:
        pts: ``(*, N, 2|3)``; F: ``(*, 3, 3)``; which: 1 or 2.
    Returns:
        ``(*, N, 3)``.
    """
    x = _homogeneous(pts, "pts")
    F = _check_matrix(F, "F")
    if which not in (1, 2):
        raise ValueError(f"which must be 1 (points in image 1) or 2 (points in image 2), got {which!r}")
    M = F if which == 1 else F.transpose(-1, -2)
    lines = x @ M.transpose(-1, -2)
    return lines / lines[..., :2].norm(dim=-1, keepdim=True).clamp_min(1e-300)


@numpy_io
def epipoles(F) -> tuple[Tensor, Tensor]:
    """Epipoles, the null vectors of ``F``: ``F e1 = 0`` and ``F^T e2 = 0`` (H&Z result 9.1).

    Every epipolar line in image 1 passes through ``e1`` and every one in image 2 through ``e2``,
    which is possible only because F has rank 2.

    Args:
        F: ``(*, 3, 3)``.
    Returns:
        e1, e2 ``(*, 3)`` homogeneous (unit norm; divide by the last coordinate for pixels).
    """
    F = _check_matrix(F, "F")
    U, _, Vh = torch.linalg.svd(F)
    return Vh[..., 2, :], U[..., :, 2]


# ----------------------------------------------------------------------------- 8-point and RANSAC
def _hartley_normalisation(x: Tensor, w: Tensor | None) -> Tensor:
    """Similarity ``T (*, 3, 3)`` moving the (weighted) centroid of ``x (*, N, 2)`` to the origin and
    its mean distance to sqrt(2) (H&Z alg. 4.2 / sec. 11.2)."""
    if w is None:
        c = x.mean(-2)  # (*, 2)
        d = (x - c.unsqueeze(-2)).norm(dim=-1).mean(-1)  # (*,)
    else:
        wsum = w.sum(-1, keepdim=True).clamp_min(1e-12)
        c = (w.unsqueeze(-1) * x).sum(-2) / wsum
        d = ((x - c.unsqueeze(-2)).norm(dim=-1) * w).sum(-1) / wsum.squeeze(-1)
    s = math.sqrt(2.0) / d.clamp_min(1e-12)
    T = torch.zeros(*x.shape[:-2], 3, 3, dtype=x.dtype, device=x.device)
    T[..., 0, 0] = s
    T[..., 1, 1] = s
    T[..., 0, 2] = -s * c[..., 0]
    T[..., 1, 2] = -s * c[..., 1]
    T[..., 2, 2] = 1.0
    return T


def eight_point(pts1, pts2, weights=None, normalize: bool = True) -> Any:
    """(Weighted) normalised 8-point algorithm (H&Z alg. 11.1), batched and differentiable.

    1. If ``normalize``, move each image's points to centroid 0 and mean distance sqrt(2)
       (Hartley 1997; without it the linear system is badly conditioned in pixel units).
    2. Each match gives one row of ``A f = 0`` from ``x2^T F x1 = 0`` (H&Z eq. 11.3); ``f`` is the
       right singular vector of ``diag(sqrt(w)) A`` with the smallest singular value, i.e. the
       eigenvector of ``A^T diag(w) A`` with the smallest eigenvalue (solved in float64).
    3. Project to rank 2 (:func:`rank2_projection`), undo the normalisation, ``F = T2^T F T1``.

    Gradients flow to points and weights through the eigen-decomposition (defined when the two
    smallest eigenvalues differ, i.e. for non-degenerate point sets).

    Args:
        pts1, pts2: ``(*, N, 2)`` pixels, ``N >= 8``; weights: ``(*, N)`` non-negative or None.
        normalize: Hartley normalisation (True) or the unnormalised 8-point (False).
    Returns:
        F ``(*, 3, 3)`` with unit Frobenius norm, sign fixed (:func:`normalize_fundamental`).
    Raises:
        ValueError: fewer than 8 matches, NaN/inf, mismatched shapes.
    """
    is_np = any(isinstance(a, np.ndarray) for a in (pts1, pts2, weights))
    if is_np:
        pts1, pts2, weights = _to_torch(pts1), _to_torch(pts2), _to_torch(weights)
    F = _eight_point(pts1, pts2, weights, normalize)
    return _to_numpy(F) if is_np else F


def _euclidean(pts: Any, name: str) -> Tensor:
    """(*, N, 2|3) -> (*, N, 2)."""
    pts = _check_tensor(pts, name)
    if pts.dim() < 2 or pts.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (*, N, 2) or (*, N, 3), got {tuple(pts.shape)}")
    return pts if pts.shape[-1] == 2 else pts[..., :2] / pts[..., 2:3]


def _smallest_eigenvector(M: Tensor, iters: int = 6, tol: float = 1e-13) -> Tensor:
    """Unit eigenvector of the smallest eigenvalue of symmetric PSD ``M (*, n, n)`` (float64).

    Fast path: shifted inverse iteration with one Cholesky factorisation per matrix (batched
    LAPACK ``eigh`` costs ~20 us per 9 x 9 matrix on a CPU, the Cholesky path ~3 us). Matrices
    whose factorisation fails or whose residual ``|M v - (v^T M v) v|`` stays above ``tol`` times
    the largest eigenvalue (slow convergence: nearly equal smallest eigenvalues) fall back to
    ``torch.linalg.eigh``. Differentiable either way.
    """
    n = M.shape[-1]
    flat = M.reshape(-1, n, n)
    scale = flat.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-300)  # trace >= lambda_max
    shift = (1e-13 * scale)[:, None, None] * torch.eye(n, dtype=M.dtype, device=M.device)
    L, info = torch.linalg.cholesky_ex(flat + shift)
    ok = info == 0
    v = torch.ones(flat.shape[0], n, 1, dtype=M.dtype, device=M.device) / math.sqrt(n)
    v = v + 1e-3 * torch.arange(n, dtype=M.dtype, device=M.device)[None, :, None]  # generic start
    Lsafe = torch.where(ok[:, None, None], L, torch.eye(n, dtype=M.dtype, device=M.device))
    for _ in range(iters):
        v = torch.cholesky_solve(v, Lsafe)
        v = v / v.norm(dim=-2, keepdim=True).clamp_min(1e-300)
    Mv = flat @ v
    resid = (Mv - (v * Mv).sum(-2, keepdim=True) * v).norm(dim=(-2, -1))
    ok = ok & (resid <= tol * scale)
    v = v[..., 0]
    if not bool(ok.all()):
        bad = (~ok).nonzero()[:, 0]
        vb = torch.linalg.eigh(flat[bad])[1][..., :, 0]
        v = v.index_put((bad,), vb)
    return v.reshape(M.shape[:-1])


def _eight_point(pts1, pts2, weights, normalize: bool) -> Tensor:
    x1, x2 = _euclidean(pts1, "pts1"), _euclidean(pts2, "pts2")
    if x1.shape != x2.shape:
        raise ValueError(f"pts1 and pts2 must have the same shape, got {tuple(pts1.shape)} and "
                         f"{tuple(pts2.shape)}")
    if x1.shape[-2] < 8:
        raise ValueError(f"the 8-point algorithm needs at least 8 matches, got {x1.shape[-2]}")
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
    if weights is None:
        w = None
    else:
        w = _check_tensor(weights, "weights").to(x1.dtype)
        if w.shape != x1.shape[:-1]:
            raise ValueError(f"weights must have shape {tuple(x1.shape[:-1])} (*, N), got {tuple(w.shape)}")
        _check_finite(w, "weights")
        if (w < 0).any():
            raise ValueError("weights must be non-negative")
    if normalize:
        T1, T2 = _hartley_normalisation(x1, w), _hartley_normalisation(x2, w)
        x1 = x1 * T1[..., 0:1, 0:1] + T1[..., :2, 2].unsqueeze(-2)  # T1 applied to (x, y, 1)
        x2 = x2 * T2[..., 0:1, 0:1] + T2[..., :2, 2].unsqueeze(-2)
    one = torch.ones_like(x1[..., :1])
    x1, x2 = torch.cat([x1, one], -1), torch.cat([x2, one], -1)
    # Row of A for f = F flattened row-major: x2^T F x1 = sum_ij x2_i x1_j F_ij (H&Z eq. 11.3),
    # i.e. (u2 u1, u2 v1, u2, v2 u1, v2 v1, v2, u1, v1, 1).
    A = (x2.unsqueeze(-1) * x1.unsqueeze(-2)).flatten(-2)
    # f = eigenvector of the smallest eigenvalue of A^T W A (9 x 9; the right singular vector of
    # sqrt(W) A), computed in float64 whatever the input dtype, as OpenCV does: much faster than
    # batched SVDs of the (N, 9) matrices.
    Ad = A.double()
    if weights is None:
        M = Ad.transpose(-1, -2) @ Ad
    else:
        M = (Ad * w.double().clamp_min(0).unsqueeze(-1)).transpose(-1, -2) @ Ad
    f = _smallest_eigenvector(M).to(A.dtype)
    F = rank2_projection(f.reshape(*A.shape[:-2], 3, 3))
    if normalize:
        F = T2.transpose(-1, -2) @ F @ T1
    return normalize_fundamental(F)


def ransac_fundamental(pts1, pts2, threshold: float = 1.0, confidence: float = 0.999,
                       max_iters: int = 2000, batch_size: int = 64, seed: int | None = 0,
                       generator: torch.Generator | None = None, return_iterations: bool = False):
    """RANSAC for F with the normalised 8-point algorithm as its minimal solver (H&Z alg. 11.4).

    Repeat: draw 8 matches at random, fit F to them, count as inliers the matches whose Sampson
    distance (root, px) is below ``threshold``, keep the F with most inliers. After each round the
    number of rounds still needed is updated from the best inlier ratio ``w`` (H&Z eq. 4.18):
    ``k = log(1 - confidence) / log(1 - w^8)``. Finally F is refit on all inliers (8-point), the
    inliers are recounted with it, and it is refit once more.

    Hypotheses are drawn ``batch_size`` at a time and solved as one batch. The batches are small,
    so the loop runs on one torch thread (restored afterwards): intra-op threads only add
    synchronisation there, which costs 10x on a busy machine.

    Args:
        pts1, pts2: ``(N, 2)`` pixels, ``N >= 8``; threshold: inlier Sampson distance in px.
        seed: seeds a fresh ``torch.Generator`` (ignored if ``generator`` is given).
    Returns:
        F ``(3, 3)`` (unit norm), inliers ``(N,)`` bool, and with ``return_iterations`` the number
        of minimal samples drawn. numpy in -> numpy out.
    """
    is_np = isinstance(pts1, np.ndarray) or isinstance(pts2, np.ndarray)
    if is_np:
        pts1, pts2 = _to_torch(pts1), _to_torch(pts2)
    x1, x2 = _check_pair(pts1, pts2)
    if x1.dim() != 2:
        raise ValueError(f"ransac_fundamental takes one pair of point sets (N, 2), got {tuple(pts1.shape)}")
    n = x1.shape[0]
    if n < 8:
        raise ValueError(f"RANSAC for F needs at least 8 matches, got {n}")
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if max_iters < 1 or batch_size < 1:
        raise ValueError(f"max_iters and batch_size must be >= 1, got {max_iters} and {batch_size}")
    x1 = (x1[:, :2] / x1[:, 2:]).detach()
    x2 = (x2[:, :2] / x2[:, 2:]).detach()
    if generator is None:
        generator = torch.Generator(device="cpu")
        generator.manual_seed(0 if seed is None else seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        F, inl, iters = _ransac_loop(x1, x2, float(threshold) ** 2, confidence, max_iters, batch_size,
                                     generator)
    finally:
        torch.set_num_threads(threads)
    out = (F, inl, iters) if return_iterations else (F, inl)
    return _to_numpy(out) if is_np else out


def _ransac_loop(x1: Tensor, x2: Tensor, thr2: float, confidence: float, max_iters: int,
                 batch_size: int, generator: torch.Generator) -> tuple[Tensor, Tensor, int]:
    n = x1.shape[0]
    best_count, best_F = -1, None
    needed, it = max_iters, 0
    while it < min(needed, max_iters):
        b = min(batch_size, max_iters - it)
        idx = torch.rand(b, n, generator=generator).argsort(dim=1)[:, :8].to(x1.device)
        Fs = _eight_point(x1[idx], x2[idx], None, True)  # (b, 3, 3)
        d = sampson_distance(x1.expand(b, n, 2), x2.expand(b, n, 2), Fs)  # (b, n)
        counts = (d < thr2).sum(1)
        k = int(counts.argmax())
        if int(counts[k]) > best_count:
            best_count, best_F = int(counts[k]), Fs[k]
            w = best_count / n
            if w >= 1.0:
                needed = 0
            elif w > 0:
                needed = math.ceil(math.log(1 - confidence) / math.log(max(1 - w ** 8, 1e-300)))
        it += b
    F = best_F
    for _ in range(2):  # refit on inliers, recount, refit
        inl = sampson_distance(x1, x2, F) < thr2
        if int(inl.sum()) < 8:
            break
        F = _eight_point(x1[inl], x2[inl], None, True)
    return F, sampson_distance(x1, x2, F) < thr2, it


# ----------------------------------------------------------------------------- angles
@numpy_io
def camera_angle_deg(T1, T2) -> Tensor:
    """Angle in degrees between the optical axes of two cameras (the study's pair binning angle).

    The optical axis of ``[R | t]`` in world coordinates is the third row of ``R``.

    Args:
        T1, T2: ``(*, 3, 4)`` (or ``(*, 3, 3)`` rotations).
    Returns:
        ``(*,)``.
    """
    T1, T2 = _check_tensor(T1, "T1"), _check_tensor(T2, "T2")
    for n, T in (("T1", T1), ("T2", T2)):
        if T.dim() < 2 or T.shape[-2] != 3 or T.shape[-1] not in (3, 4):
            raise ValueError(f"{n} must have shape (*, 3, 4) or (*, 3, 3), got {tuple(T.shape)}")
    z1, z2 = T1[..., 2, :3], T2[..., 2, :3]
    c = (z1 * z2).sum(-1) / (z1.norm(dim=-1) * z2.norm(dim=-1))
    return torch.rad2deg(torch.arccos(c.clamp(-1.0, 1.0)))


@numpy_io
def rotation_angle_deg(R1, R2) -> Tensor:
    """Geodesic angle in degrees of the rotation taking ``R1`` to ``R2``:
    ``arccos((tr(R2 R1^T) - 1) / 2)`` (H&Z A4.3.2).

    Args:
        R1, R2: ``(*, 3, 3)``.
    Returns:
        ``(*,)``.
    """
    R1, R2 = _check_matrix(R1, "R1"), _check_matrix(R2, "R2")
    tr = (R2 * R1).sum((-1, -2))  # tr(R2 R1^T)
    return torch.rad2deg(torch.arccos(((tr - 1) / 2).clamp(-1.0, 1.0)))


# ----------------------------------------------------------------------------- shared pieces
def _check_matches(pts1: Any, pts2: Any, min_n: int, what: str) -> tuple[Tensor, Tensor]:
    """Euclidean ``(*, N, 2)`` copies of two match sets, checked: same shape, ``N >= min_n``, finite."""
    x1, x2 = _euclidean(pts1, "pts1"), _euclidean(pts2, "pts2")
    if x1.shape != x2.shape:
        raise ValueError(f"pts1 and pts2 must have the same shape, got {tuple(pts1.shape)} and "
                         f"{tuple(pts2.shape)}")
    if x1.shape[-2] < min_n:
        raise ValueError(f"{what} needs at least {min_n} matches, got {x1.shape[-2]}")
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
    return x1, x2


def _apply_similarity(T: Tensor, x: Tensor) -> Tensor:
    """``T (*, 3, 3)`` from :func:`_hartley_normalisation` applied to ``x (*, N, 2)``."""
    return x * T[..., 0:1, 0:1] + T[..., :2, 2].unsqueeze(-2)


def _right_singular(A: Tensor) -> tuple[Tensor, Tensor]:
    """Singular values ``(*, n)`` (descending) and right singular vectors ``Vh (*, n, n)`` of
    ``A (*, m, n)``, also when ``m < n``: zero rows are appended, so the missing singular values are
    0 and the last rows of ``Vh`` span the null space."""
    m, n = A.shape[-2:]
    if m < n:
        A = torch.cat([A, A.new_zeros(*A.shape[:-2], n - m, n)], dim=-2)
    _, S, Vh = torch.linalg.svd(A, full_matrices=False)
    return S, Vh


def _epipolar_design(x1: Tensor, x2: Tensor) -> Tensor:
    """Rows of ``A f = 0`` from ``x2^T F x1 = 0`` (H&Z eq. 11.3), ``f`` = F row-major: ``(*, N, 9)``."""
    one = torch.ones_like(x1[..., :1])
    x1, x2 = torch.cat([x1, one], -1), torch.cat([x2, one], -1)
    return (x2.unsqueeze(-1) * x1.unsqueeze(-2)).flatten(-2)


def _vec3(v: Any, name: str, like: Tensor) -> Tensor:
    v = _as_tensor(v, like)
    if v.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (*, 3), got {tuple(v.shape)}")
    return v


@numpy_io
def projection_matrix(K, T) -> Tensor:
    """Camera matrix ``P = K [R | t]`` (H&Z eq. 6.8): ``x ~ P (X, 1)``.

    Args:
        K: ``(*, 3, 3)``; T: ``(*, 3, 4)`` camera-from-world.
    Returns:
        P ``(*, 3, 4)``.
    """
    K, T = _check_matrix(K, "K"), _check_matrix(T, "T", (3, 4))
    return K @ T


# ----------------------------------------------------------------------------- E -> (R, t)
@numpy_io
def decompose_essential(E, eps: float = 1e-9) -> tuple[Tensor, Tensor]:
    """The four relative poses of an essential matrix (H&Z result 9.19).

    With ``E = U diag(1, 1, 0) V^T`` (``U`` and ``V`` made rotations by flipping their sign where
    ``det < 0``; E is defined up to sign anyway) and ``W = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]``::

        R in {U W V^T, U W^T V^T},   t = +-u3 (third column of U, unit norm)

    the four ``x_cam2 = R x_cam1 + t`` that satisfy ``E ~ [t]_x R``; only one puts the points in
    front of both cameras (:func:`pose_from_essential`). The same set as
    ``cv2.decomposeEssentialMat``'s ``{R1, R2} x {t, -t}`` (the signs an SVD picks may swap which
    rotation comes first and flip t).

    Args:
        E: ``(*, 3, 3)``, rank 2 (a noisy estimate is fine: only its SVD is used).
    Returns:
        R ``(*, 4, 3, 3)`` and t ``(*, 4, 3)``, in the order ``(R1, t), (R2, t), (R1, -t), (R2, -t)``
        (the order in which ``cv2.recoverPose`` breaks ties).
    Raises:
        ValueError: NaN/inf, or ``sigma2 <= eps * sigma1`` (rank < 2: no epipolar geometry).
    """
    E = _check_matrix(E, "E")
    _check_finite(E, "E")
    U, S, Vh = torch.linalg.svd(E)
    if (S[..., 1] <= eps * S[..., 0]).any() or (S[..., 0] == 0).any():
        raise ValueError(f"E has rank < 2 (singular values {S.reshape(-1, 3)[0].tolist()} ...): an "
                         "essential matrix has two equal non-zero singular values (H&Z result 9.18)")
    U = U * torch.sign(torch.linalg.det(U))[..., None, None]
    Vh = Vh * torch.sign(torch.linalg.det(Vh))[..., None, None]
    W = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=E.dtype, device=E.device)
    R1, R2 = U @ W @ Vh, U @ W.T @ Vh
    t = U[..., :, 2]
    return torch.stack([R1, R2, R1, R2], dim=-3), torch.stack([t, t, -t, -t], dim=-2)


# ----------------------------------------------------------------------------- triangulation
def _triangulate_homogeneous(P1: Tensor, P2: Tensor, x1: Tensor, x2: Tensor) -> Tensor:
    """DLT of H&Z sec. 12.2: ``(*, N, 4)`` unit homogeneous points from ``P (*, 3, 4)``, ``x (*, N, 2)``."""
    P1, P2 = P1.unsqueeze(-3), P2.unsqueeze(-3)  # (*, 1, 3, 4): one row set per point
    A = torch.stack([x1[..., 0:1] * P1[..., 2, :] - P1[..., 0, :],
                     x1[..., 1:2] * P1[..., 2, :] - P1[..., 1, :],
                     x2[..., 0:1] * P2[..., 2, :] - P2[..., 0, :],
                     x2[..., 1:2] * P2[..., 2, :] - P2[..., 1, :]], dim=-2)  # (*, N, 4, 4)
    return torch.linalg.svd(A)[2][..., -1, :]


@numpy_io
def triangulate_points(P1, P2, pts1, pts2) -> Tensor:
    """Linear (DLT) triangulation of matches (H&Z sec. 12.2, the homogeneous method).

    For each match, ``x ~ P X`` gives two rows per view, ``x p3^T - p1^T`` and ``y p3^T - p2^T``
    (``pi^T`` the rows of ``P``); ``X`` is the right singular vector of the ``4 x 4`` system with the
    smallest singular value. No normalisation and no refinement, like ``cv2.triangulatePoints``
    (which returns the homogeneous ``X``; we divide by its last coordinate). The result minimises an
    algebraic, not a geometric, error: exact on noise-free matches, not optimal under noise
    (H&Z sec. 12.3 gives the optimal method).

    Args:
        P1, P2: ``(*, 3, 4)`` camera matrices (:func:`projection_matrix`; ``[I | 0]``, ``[R | t]``
            for normalised coordinates). pts1, pts2: ``(*, N, 2|3)`` pixels.
    Returns:
        X ``(*, N, 3)``; points at infinity (last coordinate 0, e.g. zero parallax) come out inf/NaN.
    Raises:
        ValueError: mismatched shapes, NaN/inf.
    """
    P1, P2 = _check_matrix(P1, "P1", (3, 4)), _check_matrix(P2, "P2", (3, 4))
    x1, x2 = _check_matches(pts1, pts2, 1, "triangulation")
    Xh = _triangulate_homogeneous(P1, P2, x1, x2)
    return Xh[..., :3] / Xh[..., 3:]


@numpy_io
def pose_from_essential(E, pts1, pts2, K1, K2, max_depth: float = 50.0):
    """Relative pose from E and matches: the cheirality test (H&Z sec. 9.6.3).

    Of the four poses of :func:`decompose_essential`, keep the one that puts most triangulated
    matches in front of both cameras. As ``cv2.recoverPose``: the pixels are normalised with
    ``K^-1``, each match is triangulated (:func:`triangulate_points` with ``[I | 0]`` and
    ``[R | t]``), and a point counts when its depth in both cameras is positive and below
    ``max_depth`` (OpenCV's ``distanceThresh = 50``; the unit is the baseline, ``|t| = 1``): far
    points have almost no parallax and their side is noise. Ties go to the first pose in the
    order of :func:`decompose_essential`.

    Args:
        E: ``(*, 3, 3)`` with ``x2n^T E x1n = 0`` for normalised coordinates ``xn = K^-1 x``.
        pts1, pts2: ``(*, N, 2|3)`` pixels; K1, K2: ``(*, 3, 3)``.
    Returns:
        R ``(*, 3, 3)``, t ``(*, 3)`` with ``|t| = 1`` (``x_cam2 = R x_cam1 + t``; the scale of t is
        not observable), n_in_front ``(*,)`` int64: the matches that passed for the chosen pose.
    Raises:
        ValueError: shapes, NaN/inf, no match, E of rank < 2, or no pose with any point in front of
            both cameras (E does not belong to these matches).
    """
    x1, x2 = _check_matches(pts1, pts2, 1, "pose_from_essential")
    K1, K2 = _check_matrix(K1, "K1"), _check_matrix(K2, "K2")
    Rs, ts = decompose_essential(E)  # (*, 4, 3, 3), (*, 4, 3)

    def normalised(x: Tensor, K: Tensor) -> Tensor:
        xh = torch.cat([x, torch.ones_like(x[..., :1])], -1) @ torch.linalg.inv(K).transpose(-1, -2)
        return xh[..., :2] / xh[..., 2:]

    n1, n2 = normalised(x1, K1).unsqueeze(-3), normalised(x2, K2).unsqueeze(-3)  # (*, 1, N, 2)
    P2 = torch.cat([Rs, ts.unsqueeze(-1)], -1)  # (*, 4, 3, 4)
    P1 = torch.eye(3, 4, dtype=P2.dtype, device=P2.device).expand_as(P2)
    Xh = _triangulate_homogeneous(P1, P2, n1, n2)  # (*, 4, N, 4)
    w = Xh[..., 3]
    front1 = Xh[..., 2] * w > 0
    X = Xh[..., :3] / torch.where(w == 0, torch.ones_like(w), w).unsqueeze(-1)
    z2 = (X @ Rs.transpose(-1, -2) + ts.unsqueeze(-2))[..., 2]
    ok = front1 & (X[..., 2] < max_depth) & (z2 > 0) & (z2 < max_depth)
    counts = ok.sum(-1)  # (*, 4)
    best = counts.argmax(-1)  # the first maximum: ties as cv2.recoverPose
    n_in_front = counts.gather(-1, best.unsqueeze(-1)).squeeze(-1)
    if (n_in_front == 0).any():
        raise ValueError("none of the four poses of E puts any match in front of both cameras: E does "
                         "not belong to these matches (check the order of pts1/pts2 and that "
                         "x2^T K2^-T E K1^-1 x1 = 0)")
    R = Rs.gather(-3, best[..., None, None, None].expand(*best.shape, 1, 3, 3)).squeeze(-3)
    t = ts.gather(-2, best[..., None, None].expand(*best.shape, 1, 3)).squeeze(-2)
    return R, t, n_in_front


# ----------------------------------------------------------------------------- 7-point
def _cofactor(M: Tensor) -> Tensor:
    """Cofactor matrix of ``(*, 3, 3)``: its rows are cross products of the rows of M."""
    r0, r1, r2 = M.unbind(-2)
    return torch.stack([torch.linalg.cross(r1, r2, dim=-1), torch.linalg.cross(r2, r0, dim=-1),
                        torch.linalg.cross(r0, r1, dim=-1)], dim=-2)


@numpy_io
def seven_point(pts1, pts2, rtol: float = 1e-9, imag_tol: float = 1e-8) -> tuple[Tensor, Tensor]:
    """The 7-point algorithm: the 1 or 3 fundamental matrices through 7 matches (H&Z sec. 11.1.2).

    1. Hartley-normalise both point sets (as :func:`eight_point`) and build the ``7 x 9`` system
       ``A f = 0`` (H&Z eq. 11.3). Its null space is 2-dimensional, spanned by ``F1, F2`` (the two
       last right singular vectors of A), so ``F = a F1 + b F2``.
    2. ``det(a F1 + b F2) = 0`` (rank 2) is a homogeneous cubic in ``(a, b)``, H&Z's
       ``det(a F1 + (1 - a) F2) = 0`` up to the parametrisation:
       ``det F1 a^3 + tr(adj(F1) F2) a^2 b + tr(adj(F2) F1) a b^2 + det F2 b^3``. It has 1 or 3
       real roots (ratios ``a / b``, solved as the eigenvalues of the companion matrix, in the
       variable whose leading coefficient is larger, then polished by Newton steps); a root is real
       when its imaginary part is below ``imag_tol`` times ``max(1, |root|)``.
    3. Each root gives one F; undo the normalisation, ``F = T2^T F T1``.

    Return type: the solutions are stacked in a fixed-size tensor padded with NaN, plus their count
    (OpenCV instead stacks them as a ``(3 k, 3)`` array). With more than 7 matches the two smallest
    right singular vectors are used (a least-squares null space).

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels, ``N >= 7`` (exactly 7 for the minimal solver).
        rtol: the system is degenerate when its 7th singular value is below ``rtol`` times its first.
    Returns:
        F ``(*, 3, 3, 3)``: ``F[..., i, :, :]`` for ``i < count`` are the solutions (unit Frobenius
        norm, sign fixed by :func:`normalize_fundamental`, in no particular order), the rest NaN;
        count ``(*,)`` int64, 1 or 3.
    Raises:
        ValueError: fewer than 7 matches, NaN/inf, mismatched shapes, or a degenerate sample: the
            rank of the 7-point system is below 7 (coplanar scene points or a pure rotation, where
            every ``F = H^-T [v]_x`` fits, or repeated / collinear points), so F is not determined.
    """
    x1, x2 = _check_matches(pts1, pts2, 7, "the 7-point algorithm")
    dtype = x1.dtype
    x1, x2 = x1.double(), x2.double()  # the cubic's roots need float64 whatever the input dtype
    T1, T2 = _hartley_normalisation(x1, None), _hartley_normalisation(x2, None)
    A = _epipolar_design(_apply_similarity(T1, x1), _apply_similarity(T2, x2))
    S, Vh = _right_singular(A)
    if (S[..., 6] <= rtol * S[..., 0]).any():
        ratio = float((S[..., 6] / S[..., 0]).min())
        raise ValueError(f"degenerate 7-point sample: the 7-point system has rank < 7 (sigma7 / sigma1 "
                         f"= {ratio:.2g} <= {rtol:g}); coplanar scene points (or a pure rotation) fit a "
                         "3-parameter family of F, so F is not determined. Use points off the plane "
                         "or estimate a homography (homography_dlt)")
    F1, F2 = Vh[..., 7, :].unflatten(-1, (3, 3)), Vh[..., 8, :].unflatten(-1, (3, 3))
    d3, d0 = torch.linalg.det(F1), torch.linalg.det(F2)
    d2, d1 = (_cofactor(F1) * F2).sum((-1, -2)), (_cofactor(F2) * F1).sum((-1, -2))
    # h(a, b) = d3 a^3 + d2 a^2 b + d1 a b^2 + d0 b^3; solve for a/b (F = z F1 + F2) when |d3| >= |d0|,
    # else for b/a (F = F1 + z F2): the leading coefficient is then the larger one.
    in_a = d3.abs() >= d0.abs()
    c = torch.where(in_a.unsqueeze(-1), torch.stack([d3, d2, d1, d0], -1), torch.stack([d0, d1, d2, d3], -1))
    b = c[..., 1:] / c[..., :1]  # monic z^3 + b0 z^2 + b1 z + b2
    comp = torch.zeros(*b.shape[:-1], 3, 3, dtype=b.dtype, device=b.device)
    comp[..., 0, :] = -b
    comp[..., 1, 0] = 1.0
    comp[..., 2, 1] = 1.0
    z = torch.linalg.eigvals(comp)  # (*, 3) complex
    real = z.imag.abs() <= imag_tol * z.abs().clamp_min(1.0)
    zr = z.real
    for _ in range(2):  # Newton polish of the (real parts of the) roots
        p = ((zr + b[..., :1]) * zr + b[..., 1:2]) * zr + b[..., 2:]
        dp = (3 * zr + 2 * b[..., :1]) * zr + b[..., 1:2]
        zr = torch.where(dp.abs() > 0, zr - p / torch.where(dp == 0, torch.ones_like(dp), dp), zr)
    order = torch.sort((~real).to(torch.int8), dim=-1, stable=True).indices  # real roots first
    zr, real = zr.gather(-1, order), real.gather(-1, order)
    zz = zr[..., None, None]
    F = torch.where(in_a[..., None, None, None], zz * F1.unsqueeze(-3) + F2.unsqueeze(-3),
                    F1.unsqueeze(-3) + zz * F2.unsqueeze(-3))  # (*, 3, 3, 3)
    F = normalize_fundamental(T2.transpose(-1, -2).unsqueeze(-3) @ F @ T1.unsqueeze(-3))
    F = torch.where(real[..., None, None], F, torch.full_like(F, float("nan")))
    return F.to(dtype), real.sum(-1)


@numpy_io
def fundamental_nullity(pts1, pts2, rtol: float = 1e-8) -> tuple[Tensor, Tensor]:
    """How many F fit the matches: the null space of the (Hartley-normalised) 8-point system.

    For matches in general position ``A f = 0`` (H&Z eq. 11.3) has a 1-dimensional null space: F is
    determined up to scale. When all scene points lie on a plane (or the cameras share a centre),
    ``x2 = H x1`` for a homography H and every ``F = H^-T [v]_x`` (any v) fits: the null space has
    dimension >= 3 and the 8-point algorithm returns an arbitrary member of it (H&Z sec. 11.9).

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels, ``N >= 8``; rtol: threshold on ``sigma_i / sigma_1``.
    Returns:
        nullity ``(*,)`` int64: the number of singular values ``<= rtol * sigma_1`` (1 for general
        noise-free matches, >= 3 for coplanar ones; noise makes them small but not zero, so
        look at the values), and s ``(*, 9)`` float64: the singular values divided by the largest,
        descending (with N = 8 the 9th is 0 by construction).
    """
    x1, x2 = _check_matches(pts1, pts2, 8, "fundamental_nullity")
    x1, x2 = x1.double(), x2.double()
    T1, T2 = _hartley_normalisation(x1, None), _hartley_normalisation(x2, None)
    S, _ = _right_singular(_epipolar_design(_apply_similarity(T1, x1), _apply_similarity(T2, x2)))
    s = S / S[..., :1].clamp_min(torch.finfo(S.dtype).tiny)
    return (s <= rtol).sum(-1), s


# ----------------------------------------------------------------------------- homographies
def _normalize_homography(H: Tensor) -> Tensor:
    """Scale so that ``H[2, 2] = 1`` (as ``cv2.findHomography``), or to unit Frobenius norm where
    ``|H[2, 2]|`` is below 1e-12 of it (the origin of view 1 maps to infinity)."""
    n = H.flatten(-2).norm(dim=-1)[..., None, None]
    h22 = H[..., 2:3, 2:3]
    small = h22.abs() <= 1e-12 * n
    return H / torch.where(small, n.clamp_min(torch.finfo(H.dtype).tiny), h22)


@numpy_io
def homography_dlt(pts1, pts2, normalize: bool = True, rtol: float = 1e-10) -> Tensor:
    """Homography ``x2 ~ H x1`` by the normalised DLT (H&Z alg. 4.2), batched.

    1. If ``normalize``, similarities T1, T2 move each point set to centroid 0 and mean distance
       sqrt(2) (H&Z sec. 4.4.4).
    2. Each match gives two rows of ``A h = 0`` (H&Z eq. 4.3 with ``w' = 1``):
       ``(0^T, -x1^T, y2 x1^T)`` and ``(x1^T, 0^T, -x2 x1^T)``; h is the right singular vector of A
       with the smallest singular value (H&Z alg. 4.1).
    3. Undo the normalisation, ``H = T2^-1 H~ T1``, and scale to ``H[2, 2] = 1``.

    This minimises the algebraic error. ``cv2.findHomography(method=0)`` starts from the same kind
    of DLT and then refines H by Levenberg-Marquardt on the transfer error in image 2, so on noisy
    matches the two differ slightly (the tests state by how much); on exact matches they agree.

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels, ``N >= 4``; rtol: degeneracy threshold on
            ``sigma8 / sigma1``.
    Returns:
        H ``(*, 3, 3)`` with ``H[2, 2] = 1`` (unit Frobenius norm in the rare case ``H[2, 2] ~ 0``).
    Raises:
        ValueError: fewer than 4 matches, NaN/inf, shapes, or a degenerate configuration (three of
            four points collinear, repeated points: ``sigma8 <= rtol * sigma1``, H not determined).
    """
    x1, x2 = _check_matches(pts1, pts2, 4, "homography_dlt")
    dtype = x1.dtype
    x1, x2 = x1.double(), x2.double()  # solved in float64 whatever the input dtype (as eight_point)
    if normalize:
        T1, T2 = _hartley_normalisation(x1, None), _hartley_normalisation(x2, None)
        x1, x2 = _apply_similarity(T1, x1), _apply_similarity(T2, x2)
    one, zero = torch.ones_like(x1[..., :1]), torch.zeros_like(x1)
    X1 = torch.cat([x1, one], -1)  # (*, N, 3)
    zero = torch.cat([zero, torch.zeros_like(one)], -1)
    ra = torch.cat([zero, -X1, x2[..., 1:2] * X1], -1)
    rb = torch.cat([X1, zero, -x2[..., 0:1] * X1], -1)
    A = torch.stack([ra, rb], -2).flatten(-3, -2)  # (*, 2N, 9)
    S, Vh = _right_singular(A)
    if (S[..., 7] <= rtol * S[..., 0]).any():
        raise ValueError(f"degenerate matches for a homography: the DLT system has rank < 8 "
                         f"(sigma8 / sigma1 = {float((S[..., 7] / S[..., 0]).min()):.2g}); three of "
                         "four points are collinear or points repeat, so H is not determined")
    H = Vh[..., 8, :].unflatten(-1, (3, 3))
    if normalize:
        H = torch.linalg.inv(T2) @ H @ T1
    return _normalize_homography(H).to(dtype)


@numpy_io
def homography_from_plane(K1, T1, K2, T2, n, d, eps: float = 1e-12) -> Tensor:
    """The homography induced by a plane between two calibrated views (H&Z result 13.1).

    Sign convention: the plane is ``{X : n^T X + d = 0}`` with ``X`` in **camera-1 coordinates**, i.e.
    H&Z's plane ``pi = (v^T, 1)^T`` with ``v = n / d``. Then with ``x_cam2 = R x_cam1 + t``
    (:func:`relative_pose`)::

        H = K2 (R - t n^T / d) K1^-1,      x2 ~ H x1 for the image of every point of the plane.

    For a plane at distance ``d0 > 0`` in front of camera 1 with unit normal n pointing away from it
    (``n^T X = d0`` on the plane), pass ``d = -d0``: this is the ``K2 (R + t n^T / d0) K1^-1`` of
    Ma et al. and Szeliski. Only ``n / d`` matters (n need not be unit).

    Args:
        K1, K2: ``(*, 3, 3)``; T1, T2: ``(*, 3, 4)`` camera-from-world; n: ``(*, 3)``; d: ``(*,)``
            or a number.
    Returns:
        H ``(*, 3, 3)`` scaled to ``H[2, 2] = 1`` (as :func:`homography_dlt`).
    Raises:
        ValueError: ``|d| <= eps |n|``: the plane passes through camera 1's centre and its image is
            a line, not a homography.
    """
    K1, K2 = _check_matrix(K1, "K1"), _check_matrix(K2, "K2")
    R, t = relative_pose(T1, T2)
    n = _vec3(n, "n", R)
    d = _as_tensor(d, R)
    if (d.abs() <= eps * n.norm(dim=-1)).any():
        raise ValueError(f"d = {d.flatten()[0].item():.3g}: the plane n^T X + d = 0 passes through camera "
                         "1's centre, whose image of it is a line, not a homography")
    M = R - t.unsqueeze(-1) * (n / d.unsqueeze(-1)).unsqueeze(-2)
    return _normalize_homography(K2 @ M @ torch.linalg.inv(K1))


# ----------------------------------------------------------------------------- rectification
def _quaternion_from_matrix(R: Tensor) -> Tensor:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of rotations ``(*, 3, 3)`` (Shepperd's method:
    of the four algebraically equal formulas, the one with the largest pivot)."""
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    piv = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                       1 - m00 - m11 + m22], -1)
    cand = torch.stack([torch.stack([piv[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
                        torch.stack([m21 - m12, piv[..., 1], m01 + m10, m02 + m20], -1),
                        torch.stack([m02 - m20, m01 + m10, piv[..., 2], m12 + m21], -1),
                        torch.stack([m10 - m01, m02 + m20, m12 + m21, piv[..., 3]], -1)], -2)
    k = piv.argmax(-1)
    q = cand.gather(-2, k[..., None, None].expand(*k.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0)


def _matrix_from_quaternion(q: Tensor) -> Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _rotation_about(axis: Tensor, angle: Tensor) -> Tensor:
    """Rodrigues' formula ``I + sin(a) [k]_x + (1 - cos(a)) [k]_x^2`` for unit ``k (*, 3)``, ``a (*,)``."""
    Kx = skew(axis)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3, dtype=axis.dtype, device=axis.device) + s * Kx + (1 - c) * (Kx @ Kx)


@numpy_io
def rectify_calibrated(K1, K2, R, t, image_size, zero_disparity: bool = True):
    """Calibrated stereo rectification, Bouguet's method as ``cv2.stereoRectify`` (no distortion;
    the calibrated counterpart of H&Z sec. 11.12): rotate both cameras, about their centres, to a
    common orientation whose x axis is the baseline, so epipolar lines become image rows.

    1. Split the relative rotation in two halves, ``R = H H`` (half the angle about the same axis):
       camera 1 turns by ``H``, camera 2 by ``H^T``, so both look the same way; the baseline is
       then ``H^T t``.
    2. A second rotation ``W_R`` (about ``H^T t x e``, by the angle between them) turns the baseline
       onto ``e = +-x`` (horizontal stereo; ``+-y`` when the baseline's y component is the larger):
       ``R1 = W_R H``, ``R2 = W_R H^T``, and ``R2 t = (+-|t|, 0, 0)``.
    3. New intrinsics: ``f`` = mean of the two ``fy`` (``fx`` for vertical stereo), both cameras; the
       principal points centre the rotated image corners (OpenCV's ``alpha = -1``: no zoom, no
       crop), and with ``zero_disparity`` (``cv2.CALIB_ZERO_DISPARITY``) both get their mean, so
       points at infinity have zero disparity; without it only the coordinate across the baseline
       is shared.

    Conventions (OpenCV's): ``R1`` maps camera-1 coordinates to the rectified camera-1 frame
    (``x_rect = R1 x_cam1``); ``P1 = Kn [I | 0]`` and ``P2 = Kn' [I | (R2 t)]`` project points of
    the rectified camera-1 frame, so pixel x1 goes to ``P1[:, :3] R1 K1^-1 x1`` (and x2 to
    ``P2[:, :3] R2 K2^-1 x2``), where matches have equal y (horizontal stereo).
    ``cv2.stereoRectify`` computes the principal points from the corners in float32, so its P1, P2
    differ from ours by ~1e-4 px (R1, R2 agree to machine precision).

    Args:
        K1, K2: ``(*, 3, 3)``; R: ``(*, 3, 3)`` and t: ``(*, 3)`` with ``x_cam2 = R x_cam1 + t``
            (:func:`relative_pose`, the ``R, T`` of ``cv2.stereoRectify``); image_size: ``(width,
            height)`` in pixels, as OpenCV's ``imageSize``.
    Returns:
        R1, R2 ``(*, 3, 3)``, P1, P2 ``(*, 3, 4)``.
    Raises:
        ValueError: ``t = 0`` (no baseline), NaN/inf, shapes.
    """
    K1, K2, R = _check_matrix(K1, "K1"), _check_matrix(K2, "K2"), _check_matrix(R, "R")
    t = _vec3(t, "t", R)
    for name, v in (("R", R), ("t", t), ("K1", K1), ("K2", K2)):
        _check_finite(v, name)
    width, height = (int(v) for v in image_size)
    if width <= 0 or height <= 0:
        raise ValueError(f"image_size must be (width, height) > 0, got {tuple(image_size)}")
    if (t.norm(dim=-1) == 0).any():
        raise ValueError("t = 0: the cameras share a centre and cannot be rectified (no baseline)")
    q = _quaternion_from_matrix(R)
    qh = q + torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=q.dtype, device=q.device)  # sqrt of q (w >= 0)
    Hh = _matrix_from_quaternion(qh / qh.norm(dim=-1, keepdim=True))  # R = Hh @ Hh
    tt = (Hh.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)
    idx = (tt[..., 0].abs() <= tt[..., 1].abs()).long()  # 0: horizontal, 1: vertical (as OpenCV)
    c = tt.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    e = torch.nn.functional.one_hot(idx, 3).to(tt.dtype) * torch.where(c > 0, 1.0, -1.0).to(tt.dtype).unsqueeze(-1)
    ww = torch.linalg.cross(tt, e, dim=-1)
    angle = torch.arccos((c.abs() / tt.norm(dim=-1)).clamp(max=1.0))
    WR = _rotation_about(ww / ww.norm(dim=-1, keepdim=True).clamp_min(1e-300), angle)
    R1, R2 = WR @ Hh, WR @ Hh.transpose(-1, -2)
    t_rect = (R2 @ t.unsqueeze(-1)).squeeze(-1)
    j = (1 - idx)[..., None, None]
    f = (K1.diagonal(dim1=-2, dim2=-1).gather(-1, j[..., 0]) +
         K2.diagonal(dim1=-2, dim2=-1).gather(-1, j[..., 0])).squeeze(-1) / 2
    corners = torch.tensor([[0.0, 0.0, 1.0], [width - 1, 0.0, 1.0], [0.0, height - 1, 1.0],
                            [width - 1, height - 1, 1.0]], dtype=R.dtype, device=R.device)
    centre = torch.tensor([(width - 1) / 2, (height - 1) / 2], dtype=R.dtype, device=R.device)
    cc = []
    for K, Rk in ((K1, R1), (K2, R2)):
        rays = corners @ (Rk @ torch.linalg.inv(K)).transpose(-1, -2)  # (*, 4, 3)
        cc.append(centre - f[..., None] * (rays[..., :2] / rays[..., 2:]).mean(-2))
    mean = (cc[0] + cc[1]) / 2
    if zero_disparity:
        cc = [mean, mean]
    else:  # share the coordinate across the baseline: y for horizontal, x for vertical stereo
        across = torch.nn.functional.one_hot(1 - idx, 2).bool()
        cc = [torch.where(across, mean, cc[0]), torch.where(across, mean, cc[1])]
    Ps = []
    for k in range(2):
        P = torch.zeros(*f.shape, 3, 4, dtype=R.dtype, device=R.device)
        P[..., 0, 0] = f
        P[..., 1, 1] = f
        P[..., :2, 2] = cc[k]
        P[..., 2, 2] = 1.0
        Ps.append(P)
    base = f * t_rect.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    Ps[1][..., 3] = torch.nn.functional.one_hot(idx, 3).to(R.dtype) * base.unsqueeze(-1)
    return R1, R2, Ps[0], Ps[1]


# ----------------------------------------------------------------------------- bundle adjustment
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
    cam = np.asarray(_to_numpy(observations[0])).astype(np.int64).ravel()
    pt = np.asarray(_to_numpy(observations[1])).astype(np.int64).ravel()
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
