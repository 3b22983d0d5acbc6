"""Two-view geometry the book teaches: cameras, projection, E and F, errors, 8-point, RANSAC.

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
    "epipolar_lines", "epipoles", "normalize_fundamental",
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
