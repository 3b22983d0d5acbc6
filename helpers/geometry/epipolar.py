"""E and F from cameras and their errors: essential and fundamental matrices, the rank-2
projection, algebraic / Sampson / symmetric epipolar distances, epipolar lines and epipoles
(H&Z ch. 9, 11).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry._core import _check_matrix, _check_pair, _check_tensor, _homogeneous, numpy_io
from helpers.geometry.cameras import relative_pose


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


