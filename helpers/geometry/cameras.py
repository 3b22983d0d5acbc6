"""Cameras: intrinsics from a focal length, look-at poses, relative pose, projection, camera
matrices, and the angles between cameras (H&Z ch. 6).
"""

from __future__ import annotations

import torch
from torch import Tensor

from helpers.geometry._core import _as_tensor, _check_matrix, _check_tensor, _constructor, numpy_io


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


