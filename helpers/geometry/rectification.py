"""Calibrated stereo rectification (Bouguet's method, as ``cv2.stereoRectify``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry._core import _check_finite, _check_matrix, _vec3, numpy_io
from helpers.geometry.epipolar import skew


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


