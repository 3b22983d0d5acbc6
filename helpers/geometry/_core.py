"""Shared plumbing of the geometry package: numpy-in/numpy-out, input checks with messages that
name what was got, Hartley normalisation and the epipolar design matrix.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor


def to_numpy(obj: Any) -> Any:
    """Tensors -> numpy arrays (detached, on the CPU), recursively through tuples, lists and dicts;
    anything else (numpy arrays, numbers, None) is returned unchanged."""
    if isinstance(obj, Tensor):
        return obj.detach().cpu().numpy()
    if isinstance(obj, tuple):
        return tuple(to_numpy(o) for o in obj)
    if isinstance(obj, list):
        return [to_numpy(o) for o in obj]
    if isinstance(obj, dict):
        return {k: to_numpy(v) for k, v in obj.items()}
    return obj


def _to_torch(obj: Any, like: Tensor | None = None) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        if not arr.flags.writeable:  # e.g. read from an npz or memory-mapped: torch cannot wrap it safely
            arr = arr.copy()
        t = torch.from_numpy(arr)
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
        return out if like is not None else to_numpy(out)

    return wrapper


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


def _constructor(fn: Callable) -> Callable:
    """Decorator for functions that build cameras from plain numbers: the result is a tensor only
    when some argument is a tensor, numpy (float64) otherwise (floats, tuples, lists, arrays)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        out = fn(*args, **kwargs)  # the function builds float64 tensors from non-tensor input
        return out if any(isinstance(a, Tensor) for a in (*args, *kwargs.values())) else to_numpy(out)

    return wrapper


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


def _euclidean(pts: Any, name: str) -> Tensor:
    """(*, N, 2|3) -> (*, N, 2)."""
    pts = _check_tensor(pts, name)
    if pts.dim() < 2 or pts.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (*, N, 2) or (*, N, 3), got {tuple(pts.shape)}")
    return pts if pts.shape[-1] == 2 else pts[..., :2] / pts[..., 2:3]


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


