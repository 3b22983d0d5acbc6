"""Homographies: DLT estimation and the homography induced by a plane (H&Z ch. 4, sec. 13.1).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry._core import (
    _apply_similarity, _as_tensor, _check_matches, _check_matrix, _hartley_normalisation,
    _right_singular, _vec3, numpy_io,
)
from helpers.geometry.cameras import relative_pose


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


