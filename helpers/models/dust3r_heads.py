"""DUSt3R's output heads: the linear head and the DPT adapter (``DPTOutputAdapter_fix``) that turn
decoder tokens ``(B, P, C)`` into a full-resolution ``(B, 4, H, W)`` map (xyz, confidence), and
:func:`postprocess`, which reads that map as a pointmap. Key names follow the official checkpoints."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def postprocess(out: Tensor) -> tuple[Tensor, Tensor]:
    """Head output ``(B, 4, H, W)`` -> pts3d ``(B, H, W, 3)`` (depth mode exp), conf ``(B, H, W)``."""
    fmap = out.permute(0, 2, 3, 1)
    xyz = fmap[..., :3]
    d = xyz.norm(dim=-1, keepdim=True)
    pts3d = xyz / d.clip(min=1e-8) * torch.expm1(d)
    conf = 1.0 + fmap[..., 3].exp()
    return pts3d, conf


class LinearHead(nn.Module):
    """Each last-layer token -> its 16 x 16 pixels x (xyz, conf), pixel-shuffled into place."""

    def __init__(self, dec_dim: int, patch_size: int):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Linear(dec_dim, 4 * patch_size ** 2)

    def forward(self, tokens: list[Tensor], hw: tuple[int, int]) -> Tensor:
        p = self.patch_size
        feat = self.proj(tokens[-1]).transpose(1, 2).unflatten(-1, (hw[0] // p, hw[1] // p))
        return F.pixel_shuffle(feat, p)


class ResidualConvUnit(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.conv1, self.conv2 = nn.Conv2d(c, c, 3, padding=1), nn.Conv2d(c, c, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """DPT refinement: (+ residual unit of the skip), residual unit, 2x bilinear (align corners), 1x1 conv."""

    def __init__(self, c: int):
        super().__init__()
        self.out_conv = nn.Conv2d(c, c, 1)
        self.resConfUnit1 = ResidualConvUnit(c)
        self.resConfUnit2 = ResidualConvUnit(c)

    def forward(self, x: Tensor, skip: Tensor | None = None) -> Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(x)


class DPT(nn.Module):
    """The DPT adapter of DUSt3R (``DPTOutputAdapter_fix``): 4 levels -> full-resolution 4 channels."""

    def __init__(self, dims: list[int], hooks: list[int], patch_size: int,
                 layer_dims=(96, 192, 384, 768), feature_dim: int = 256, last_dim: int = 128):
        super().__init__()
        self.hooks, self.patch_size = hooks, patch_size
        self.scratch = nn.Module()
        rn = [nn.Conv2d(d, feature_dim, 3, padding=1, bias=False) for d in layer_dims]
        for i, conv in enumerate(rn):  # registered twice, as in the official checkpoints
            setattr(self.scratch, f"layer{i + 1}_rn", conv)
        self.scratch.layer_rn = nn.ModuleList(rn)
        for i in range(1, 5):
            setattr(self.scratch, f"refinenet{i}", FusionBlock(feature_dim))
        self.head = nn.Sequential(
            nn.Conv2d(feature_dim, feature_dim // 2, 3, padding=1),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(feature_dim // 2, last_dim, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(last_dim, 4, 1))
        d0, d1, d2, d3 = layer_dims
        self.act_postprocess = nn.ModuleList([
            nn.Sequential(nn.Conv2d(dims[0], d0, 1), nn.ConvTranspose2d(d0, d0, 4, stride=4)),
            nn.Sequential(nn.Conv2d(dims[1], d1, 1), nn.ConvTranspose2d(d1, d1, 2, stride=2)),
            nn.Sequential(nn.Conv2d(dims[2], d2, 1)),
            nn.Sequential(nn.Conv2d(dims[3], d3, 1), nn.Conv2d(d3, d3, 3, stride=2, padding=1)),
        ])

    def forward(self, tokens: list[Tensor], hw: tuple[int, int]) -> Tensor:
        gh, gw = hw[0] // self.patch_size, hw[1] // self.patch_size
        levels = [tokens[h].transpose(1, 2).unflatten(-1, (gh, gw)) for h in self.hooks]
        levels = [rn(post(x)) for x, post, rn in zip(levels, self.act_postprocess, self.scratch.layer_rn)]
        s = self.scratch
        path = s.refinenet4(levels[3])[:, :, :levels[2].shape[2], :levels[2].shape[3]]
        path = s.refinenet3(path, levels[2])
        path = s.refinenet2(path, levels[1])
        path = s.refinenet1(path, levels[0])
        return self.head(path)
