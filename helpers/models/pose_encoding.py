"""VGGT's camera parametrisation (the "pose encoding") and quaternions, shared by VGGT, the organism
and the planted models.

A pose encoding is the 9-vector ``[T (3), quaternion x y z w (3..6), fov_h, fov_w]`` of a
camera-from-world pose and a pinhole camera, in the official conventions: principal point at
``(W/2, H/2)``, pixel-corner origin. :func:`quat_to_mat` / :func:`mat_to_quat` are the official
quaternion conversions (scalar last). :func:`relative_to_first` re-expresses predicted cameras in
view 0's frame and :func:`corner_to_centre_intrinsics` moves the principal point to the book's
pixel-centre origin (what every model's ``Prediction`` reports).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry import relative_pose

__all__ = ["quat_to_mat", "mat_to_quat", "pose_encoding_to_extri_intri", "extri_intri_to_pose_encoding",
           "relative_to_first", "corner_to_centre_intrinsics"]


def quat_to_mat(quat: Tensor) -> Tensor:
    """``(*, 4)`` quaternion x, y, z, w (scalar last, any norm) -> ``(*, 3, 3)`` rotation."""
    i, j, k, r = torch.unbind(quat, -1)
    two_s = 2.0 / (quat * quat).sum(-1)
    o = torch.stack((1 - two_s * (j * j + k * k), two_s * (i * j - k * r), two_s * (i * k + j * r),
                     two_s * (i * j + k * r), 1 - two_s * (i * i + k * k), two_s * (j * k - i * r),
                     two_s * (i * k - j * r), two_s * (j * k + i * r), 1 - two_s * (i * i + j * j)), -1)
    return o.reshape(quat.shape[:-1] + (3, 3))


def mat_to_quat(R: Tensor) -> Tensor:
    """``(*, 3, 3)`` rotation -> ``(*, 4)`` unit quaternion x, y, z, w with w >= 0 (best-conditioned branch)."""
    batch = R.shape[:-2]
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = torch.unbind(R.reshape(batch + (9,)), -1)
    q2 = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    q_abs = torch.where(q2 > 0, torch.sqrt(q2.clamp_min(0)), torch.zeros_like(q2))
    cand = torch.stack([
        torch.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], -1),
        torch.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], -1),
        torch.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], -1),
        torch.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], -1)], -2)  # rows: r, i, j, k
    cand = cand / (2.0 * q_abs[..., None].clamp_min(0.1))
    best = q_abs.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(batch + (1, 4))).squeeze(-2)[..., [1, 2, 3, 0]]
    return torch.where(q[..., 3:4] < 0, -q, q)


def pose_encoding_to_extri_intri(pose_enc: Tensor, image_size_hw: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """``(B, S, 9)`` -> extrinsics ``(B, S, 3, 4)`` camera-from-world and intrinsics ``(B, S, 3, 3)``.

    The official convention: ``fx = (W/2) / tan(fov_w/2)``, ``fy = (H/2) / tan(fov_h/2)``,
    principal point ``(W/2, H/2)`` with the origin at the corner of the top-left pixel. A FoV of 0
    (ReLU'd negative prediction) gives an infinite focal length, as the official code does.
    """
    H, W = image_size_hw
    R = quat_to_mat(pose_enc[..., 3:7])
    extrinsics = torch.cat([R, pose_enc[..., :3, None]], dim=-1)
    fy = (H / 2.0) / torch.tan(pose_enc[..., 7] / 2.0)
    fx = (W / 2.0) / torch.tan(pose_enc[..., 8] / 2.0)
    K = pose_enc.new_zeros(pose_enc.shape[:-1] + (3, 3))
    K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = fx, fy, W / 2, H / 2, 1.0
    return extrinsics, K


def extri_intri_to_pose_encoding(extrinsics: Tensor, intrinsics: Tensor, image_size_hw: tuple[int, int]) -> Tensor:
    """Inverse of :func:`pose_encoding_to_extri_intri` (quaternion normalised, w >= 0)."""
    H, W = image_size_hw
    quat = mat_to_quat(extrinsics[..., :3, :3])
    fov_h = 2 * torch.atan((H / 2) / intrinsics[..., 1, 1])
    fov_w = 2 * torch.atan((W / 2) / intrinsics[..., 0, 0])
    return torch.cat([extrinsics[..., :3, 3], quat, fov_h[..., None], fov_w[..., None]], dim=-1).float()


def relative_to_first(E: Tensor) -> Tensor:
    """``(B, S, 3, 4)`` camera-from-world -> the same cameras with world = camera 0's frame."""
    R, t = relative_pose(E[:, :1], E)
    return torch.cat([R, t[..., None]], dim=-1)


def corner_to_centre_intrinsics(K: Tensor) -> Tensor:
    """``(*, 3, 3)`` intrinsics whose pixel origin is the corner of the top-left pixel (VGGT's and DA3's
    principal point ``(W/2, H/2)``) -> the book's convention, origin at that pixel's centre: a copy
    with the principal point moved by -0.5 px in x and y."""
    K = K.clone()
    K[..., 0, 2] -= 0.5
    K[..., 1, 2] -= 0.5
    return K
