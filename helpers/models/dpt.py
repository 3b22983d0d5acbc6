"""VGGT's DPT dense head (the depth and point heads; ``VGGTConfig(dense_heads=True)``).

Four aggregator layers are projected, resized to four scales, fused coarse to fine by RefineNet
blocks (DPT, Ranftl et al. 2021) and upsampled to the input resolution; a sin-cos embedding of the
image's uv grid is added before the fusion and before the output convolutions. Keys as the
official ``vggt.heads.dpt_head.DPTHead``. (DUSt3R's DPT adapter is a different variant, in
:mod:`helpers.models.dust3r`.)
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["DPTHead", "FeatureFusionBlock", "ResidualConvUnit", "grid_embedding", "uv_grid"]


def uv_grid(width: int, height: int, aspect_ratio: float, dtype=None, device=None) -> Tensor:
    """``(height, width, 2)`` normalised view-plane coordinates: the image diagonal spans [-1, 1] (MoGe)."""
    diag = (aspect_ratio ** 2 + 1.0) ** 0.5
    sx, sy = aspect_ratio / diag, 1.0 / diag
    x = torch.linspace(-sx * (width - 1) / width, sx * (width - 1) / width, width, dtype=dtype, device=device)
    y = torch.linspace(-sy * (height - 1) / height, sy * (height - 1) / height, height, dtype=dtype, device=device)
    uu, vv = torch.meshgrid(x, y, indexing="xy")
    return torch.stack((uu, vv), dim=-1)


def _sincos(dim: int, pos: Tensor, omega_0: float = 100.0) -> Tensor:
    omega = torch.arange(dim // 2, dtype=torch.double, device=pos.device) / (dim / 2.0)
    out = pos.reshape(-1)[:, None] * (1.0 / omega_0 ** omega)[None]
    return torch.cat([out.sin(), out.cos()], dim=1).float()


def grid_embedding(x: Tensor, W: int, H: int, ratio: float = 0.1) -> Tensor:
    """``x (N, C, h, w)`` plus ``ratio`` x a sin-cos embedding of the uv grid (x in the first C/2 channels)."""
    h, w, c = x.shape[-2], x.shape[-1], x.shape[1]
    uv = uv_grid(w, h, W / H, dtype=x.dtype, device=x.device).reshape(-1, 2)
    emb = torch.cat([_sincos(c // 2, uv[:, 0]), _sincos(c // 2, uv[:, 1])], dim=-1).view(h, w, c)
    return x + (emb * ratio).permute(2, 0, 1)[None].to(x.dtype)


class ResidualConvUnit(nn.Module):
    """``conv2(relu(conv1(relu(x)))) + relu(x)``: the official unit applies an in-place ReLU to its
    input, so its skip connection carries ``relu(x)``; we write that out."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        x = F.relu(x)
        return self.conv2(F.relu(self.conv1(x))) + x


class FeatureFusionBlock(nn.Module):
    """``out_conv(upsample(rcu2(x + rcu1(skip))))`` (bilinear, align_corners), as DPT's RefineNet."""

    def __init__(self, features: int, has_residual: bool = True) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, 1)
        if has_residual:
            self.resConfUnit1 = ResidualConvUnit(features)
        self.has_residual = has_residual
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: Tensor, skip: Tensor | None = None, size=None) -> Tensor:
        if self.has_residual:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


class DPTHead(nn.Module):
    """VGGT's dense head: four aggregator layers -> a per-pixel map and a confidence.

    ``forward(outputs, image_hw, patch_start_idx)`` reads ``outputs[i]`` for ``i`` in ``layers``
    (``(B, S, T, 2C)``) and returns ``(pred (B, S, H, W, output_dim - 1), conf (B, S, H, W))``;
    ``activation`` is ``"exp"`` for the depth head and ``"inv_log"`` for the point head, the
    confidence is ``1 + exp``. Keys as the official ``DPTHead``.
    """

    def __init__(self, dim_in: int, patch_size: int = 14, output_dim: int = 4, activation: str = "inv_log",
                 features: int = 256, out_channels: Sequence[int] = (256, 512, 1024, 1024),
                 layers: Sequence[int] = (4, 11, 17, 23)) -> None:
        super().__init__()
        self.patch_size, self.activation, self.layers = patch_size, activation, tuple(layers)
        self.norm = nn.LayerNorm(dim_in)
        self.projects = nn.ModuleList(nn.Conv2d(dim_in, oc, 1) for oc in out_channels)
        self.resize_layers = nn.ModuleList([
            nn.ConvTranspose2d(out_channels[0], out_channels[0], kernel_size=4, stride=4),
            nn.ConvTranspose2d(out_channels[1], out_channels[1], kernel_size=2, stride=2),
            nn.Identity(),
            nn.Conv2d(out_channels[3], out_channels[3], kernel_size=3, stride=2, padding=1)])
        self.scratch = nn.Module()
        for i, oc in enumerate(out_channels):
            setattr(self.scratch, f"layer{i + 1}_rn", nn.Conv2d(oc, features, 3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(self.scratch, f"refinenet{i}", FeatureFusionBlock(features, has_residual=i != 4))
        self.scratch.output_conv1 = nn.Conv2d(features, features // 2, 3, padding=1)
        self.scratch.output_conv2 = nn.Sequential(nn.Conv2d(features // 2, 32, 3, padding=1), nn.ReLU(),
                                                  nn.Conv2d(32, output_dim, 1))

    def forward(self, outputs: Sequence[Tensor], image_hw: tuple[int, int], patch_start_idx: int) -> tuple[Tensor, Tensor]:
        H, W = image_hw
        h, w = H // self.patch_size, W // self.patch_size
        B, S = outputs[self.layers[0]].shape[:2]
        maps = []
        for k, layer in enumerate(self.layers):
            x = self.norm(outputs[layer][:, :, patch_start_idx:].reshape(B * S, h * w, -1))
            x = x.permute(0, 2, 1).reshape(B * S, -1, h, w)
            x = grid_embedding(self.projects[k](x), W, H)
            maps.append(self.resize_layers[k](x))
        sc = self.scratch
        l1, l2, l3, l4 = (getattr(sc, f"layer{i + 1}_rn")(m) for i, m in enumerate(maps))
        x = sc.refinenet4(l4, size=l3.shape[2:])
        x = sc.refinenet3(x, l3, size=l2.shape[2:])
        x = sc.refinenet2(x, l2, size=l1.shape[2:])
        x = sc.output_conv1(sc.refinenet1(x, l1))
        x = F.interpolate(x, size=(h * self.patch_size, w * self.patch_size), mode="bilinear", align_corners=True)
        x = sc.output_conv2(grid_embedding(x, W, H)).permute(0, 2, 3, 1)  # (B*S, H, W, output_dim)
        pred, conf = x[..., :-1], 1 + x[..., -1].exp()
        if self.activation == "exp":
            pred = pred.exp()
        elif self.activation == "inv_log":
            pred = torch.sign(pred) * torch.expm1(pred.abs())
        else:
            raise ValueError(f"unknown DPT activation {self.activation!r}")
        return pred.reshape(B, S, *pred.shape[1:]), conf.reshape(B, S, *conf.shape[1:])
