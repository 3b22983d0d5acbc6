"""From E back to cameras and points: the four (R, t) of an essential matrix, linear
triangulation, and the cheirality test that picks the pose (H&Z sec. 9.6, 12.2).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry._core import _check_finite, _check_matches, _check_matrix, numpy_io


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


