"""2D rotary position embedding (RoPE) of VGGT and DUSt3R/CroCo, and VGGT's token positions.

Both models rotate q and k by a token's integer (row, column): the first half of the head dimension
by the row, the second half by the column, "rotate half" pairing within each half, base 100. The
two official implementations are the same maths (VGGT's ``RotaryPositionEmbedding2D``, CroCo's
pure-PyTorch ``RoPE2D``), so there is one function here.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["rope_2d", "patch_positions"]


def patch_positions(batch: int, rows: int, cols: int, num_special: int, device=None) -> Tensor:
    """``(batch, num_special + rows*cols, 2)`` int64 (y, x) RoPE positions of one frame's tokens.

    Patch tokens get ``(row + 1, col + 1)`` (row-major), the special tokens (camera, registers) ``(0, 0)``.
    """
    y, x = torch.meshgrid(torch.arange(rows, device=device), torch.arange(cols, device=device), indexing="ij")
    pos = torch.stack([y.flatten(), x.flatten()], dim=-1) + (1 if num_special > 0 else 0)
    pos = torch.cat([pos.new_zeros(num_special, 2), pos], dim=0)
    return pos[None].expand(batch, -1, -1)


def _rotate_half(x: Tensor) -> Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat((-x2, x1), dim=-1)


def rope_2d(x: Tensor, pos: Tensor, base: float = 100.0) -> Tensor:
    """2D RoPE: ``x (B, heads, N, Dh)``, ``pos (B, N, 2)`` integer (y, x) -> rotated ``x``.

    The first half of the head dim is rotated by y, the second by x. Within a half of size D,
    element j pairs with j + D/2 at frequency ``base ** (-2j / D)`` (the official RoPE2D).
    """
    d = x.shape[-1] // 2
    inv_freq = 1.0 / (base ** (torch.arange(0, d, 2, device=x.device).float() / d))
    out = []
    for half, p in zip(x.chunk(2, dim=-1), (pos[..., 0], pos[..., 1])):
        angles = (p.float()[..., None] * inv_freq).to(x.dtype)
        angles = torch.cat((angles, angles), dim=-1)[:, None]  # (B, 1, N, D)
        out.append(half * angles.cos() + _rotate_half(half) * angles.sin())
    return torch.cat(out, dim=-1)
