"""DUSt3R (Wang et al., CVPR 2024), checkpoint-compatible and hookable, in one file.

DUSt3R takes a *pair* of images and predicts, for every pixel of both, a 3D point expressed in the
camera frame of view 1 (a "pointmap") and a confidence. There are no cameras in its output: the book
recovers them from the pointmaps (:func:`recover_pair_cameras`), as DUSt3R's own pair viewer does.

Architecture (the official ``AsymmetricCroCo3DStereo``, naver/dust3r @ 4c24a6e, croco @ d7de070)
------------------------------------------------------------------------------------------------
1. A **shared CroCo encoder**: a 16 px patch embedding (one conv), ViT blocks with 2D RoPE (base 100)
   on q and k (no positional embedding added to the tokens), a final LayerNorm. Both images run
   through it as one batch ``[view 1; view 2]``.
2. Two **asymmetric decoders** (``dec_blocks`` for view 1, ``dec_blocks2`` for view 2) after a shared
   ``decoder_embed`` Linear. Block i of each decoder does self-attention on its own view, then
   cross-attention from its own tokens (queries) to the *other* view's tokens of block i-1 (keys and
   values, after ``norm_y``), then an MLP. Both decoders step in lockstep: the "layer i" of the study.
3. Two **heads** (``downstream_head1``, ``downstream_head2``): a linear head (each decoder token ->
   16 x 16 pixels x 4 channels, pixel-shuffled) or a DPT head (four decoder levels [0, L/2, 3L/4, L]
   of the list [encoder output, block 0, ..., block L-2, dec_norm(block L-1)] fused at full
   resolution). Output activations: ``pts3d = xyz / |xyz| * expm1(|xyz|)`` (depth mode ``exp``) and
   ``conf = 1 + exp(c)`` (conf mode ``exp``, vmin 1).

State-dict keys are those of the official checkpoints (``DUSt3R_ViTLarge_BaseDecoder_224_linear.pth``,
``..._512_linear.pth``, ``..._512_dpt.pth``), so they load with strict key matching; the DPT head keeps
the official double registration of its ``scratch.layer{1..4}_rn`` convs as ``scratch.layer_rn.{0..3}``.

Differences from the official code, none of which changes a number for landscape inputs:
RoPE is the pure-PyTorch form (the official fallback when cuRoPE2D is not compiled; the same maths);
the patch embedding never transposes portrait images (the official *file loader* swaps
``ManyAR_PatchEmbed`` for ``PatchEmbedDust3R`` and sets ``landscape_only=False``, which is what we do);
the attention uses :func:`helpers.models.hooks.attention` (fused SDPA without hooks, the explicit
softmax with hooks; equal to float32 tolerance).

Hooks (see :mod:`helpers.models.hooks`)
---------------------------------------
=============================================  ===================  ==========================================
name                                           shape                meaning
=============================================  ===================  ==========================================
``enc_blocks.{j}.attn.hook_pattern``           (2B, h, P, P)        encoder self-attention; batch is
                                                                    [view 1 of every pair; view 2 of every pair]
``dec_blocks.{i}.attn.hook_pattern``           (B, h, P, P)         decoder 1 (view 1) self-attention
``dec_blocks2.{i}.attn.hook_pattern``          (B, h, P, P)         decoder 2 (view 2) self-attention
``dec_blocks.{i}.cross_attn.hook_pattern``     (B, h, P, P)         view 1 queries -> view 2 keys (cross-view)
``dec_blocks2.{i}.cross_attn.hook_pattern``    (B, h, P, P)         view 2 queries -> view 1 keys (cross-view)
``<each of the above>.hook_scores``            as its hook_pattern  pre-softmax scores q k^T / sqrt(Dh)
``layers.{i}.hook_features``                   (B, 2, P, C_dec)     raw outputs of decoder block i: view 1
                                                                    (decoder 1) and view 2 (decoder 2) stacked
=============================================  ===================  ==========================================

P = (H/16)(W/16) patches, row-major; there are no special tokens (``patch_start = 0``). DUSt3R has
**no camera token**, so there is no ``layers.{i}.hook_camera_token`` (asking for it raises a KeyError
listing what exists); the probing chapter averages ``hook_features`` over patches, as the study does.
A hook on ``hook_features`` may return a replacement, which the next block and the heads then see.
"""

from __future__ import annotations

import argparse
import ast
import math
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, Prediction, attention, check_views

PATCH = 16
DOWNLOAD_HINT = (
    "Download an official DUSt3R checkpoint yourself (nothing is downloaded for you): the naver/dust3r "
    "GitHub README, section 'Checkpoints', links DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth (the study's "
    "model), DUSt3R_ViTLarge_BaseDecoder_512_linear.pth and DUSt3R_ViTLarge_BaseDecoder_224_linear.pth "
    "(also on the Hugging Face hub as naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt); save the .pth "
    "(or a .safetensors of its 'model' state dict) anywhere and pass its path as checkpoint=PATH.")


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DUSt3RConfig:
    """Architecture of one DUSt3R variant (the official constructor arguments that matter)."""

    enc_embed_dim: int = 1024
    enc_depth: int = 24
    enc_num_heads: int = 16
    dec_embed_dim: int = 768
    dec_depth: int = 12
    dec_num_heads: int = 12
    head_type: str = "dpt"  # "linear" or "dpt"
    img_size: tuple[int, int] = (512, 512)  # nominal training size; nothing depends on it with RoPE
    patch_size: int = PATCH
    mlp_ratio: float = 4.0
    rope_freq: float = 100.0
    norm_eps: float = 1e-6


CONFIGS = {
    "DUSt3R_ViTLarge_BaseDecoder_224_linear": DUSt3RConfig(head_type="linear", img_size=(224, 224)),
    "DUSt3R_ViTLarge_BaseDecoder_512_linear": DUSt3RConfig(head_type="linear", img_size=(512, 512)),
    "DUSt3R_ViTLarge_BaseDecoder_512_dpt": DUSt3RConfig(head_type="dpt", img_size=(512, 512)),
    # the tiny configurations of ../shared/fixtures (deterministic weights, CI tests)
    "tiny_linear": DUSt3RConfig(64, 2, 4, 48, 2, 4, "linear", (64, 64)),
    "tiny_dpt": DUSt3RConfig(64, 2, 4, 48, 12, 4, "dpt", (64, 64)),
}


# ----------------------------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------------------------

def rope2d(x: Tensor, pos: Tensor, base: float = 100.0) -> Tensor:
    """CroCo's 2D rotary embedding: ``x (B, h, N, Dh)`` rotated by ``pos (B, N, 2)`` = (y, x) integer.

    The first half of the head dimension is rotated by the row (y), the second half by the column
    (x); within each half (D = Dh/2) element j pairs with j + D/2 ("rotate half") at angle
    ``pos * base^(-2j/D)``.
    """
    d = x.shape[-1] // 2
    inv_freq = 1.0 / (base ** (torch.arange(0, d, 2, device=x.device).float() / d))

    def rotate(t: Tensor, p: Tensor) -> Tensor:  # t (B, h, N, D), p (B, N)
        freqs = (p.float()[..., None] * inv_freq).to(t.dtype)
        freqs = torch.cat((freqs, freqs), dim=-1)[:, None]  # (B, 1, N, D)
        t1, t2 = t.chunk(2, dim=-1)
        return t * freqs.cos() + torch.cat((-t2, t1), dim=-1) * freqs.sin()

    y, xx = x.chunk(2, dim=-1)
    return torch.cat((rotate(y, pos[..., 0]), rotate(xx, pos[..., 1])), dim=-1)


def _heads(t: Tensor, n: int) -> Tensor:  # (B, N, C) -> (B, n, N, C/n)
    return t.unflatten(-1, (n, -1)).transpose(1, 2)


class Attention(nn.Module):
    """Self-attention with RoPE on q and k; the pattern is ``attn.hook_pattern``."""

    def __init__(self, dim: int, num_heads: int, rope_freq: float):
        super().__init__()
        self.num_heads, self.rope_freq = num_heads, rope_freq
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.hook_pattern = HookPoint()
        self.hook_scores = HookPoint()  # pre-softmax scores; no parameters

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        q, k, v = self.qkv(x).unflatten(-1, (3, self.num_heads, -1)).permute(2, 0, 3, 1, 4)
        q, k = rope2d(q, pos, self.rope_freq), rope2d(k, pos, self.rope_freq)
        out = attention(q, k, v, self.hook_pattern, self.hook_scores)  # (B, h, N, Dh)
        return self.proj(out.transpose(1, 2).flatten(2))


class CrossAttention(nn.Module):
    """Queries from this view (positions ``qpos``), keys/values from the other (``kpos``)."""

    def __init__(self, dim: int, num_heads: int, rope_freq: float):
        super().__init__()
        self.num_heads, self.rope_freq = num_heads, rope_freq
        self.projq, self.projk, self.projv = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.hook_pattern = HookPoint()
        self.hook_scores = HookPoint()  # pre-softmax scores; no parameters

    def forward(self, x: Tensor, y: Tensor, qpos: Tensor, kpos: Tensor) -> Tensor:
        n = self.num_heads
        q = rope2d(_heads(self.projq(x), n), qpos, self.rope_freq)
        k = rope2d(_heads(self.projk(y), n), kpos, self.rope_freq)
        out = attention(q, k, _heads(self.projv(y), n), self.hook_pattern, self.hook_scores)
        return self.proj(out.transpose(1, 2).flatten(2))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Encoder block: x += attn(norm1 x); x += mlp(norm2 x)."""

    def __init__(self, dim: int, num_heads: int, cfg: DUSt3RConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.attn = Attention(dim, num_heads, cfg.rope_freq)
        self.norm2 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.mlp = Mlp(dim, int(dim * cfg.mlp_ratio))

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x), pos)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """Decoder block: self-attention, cross-attention to the other view (``norm_y`` on it), MLP."""

    def __init__(self, dim: int, num_heads: int, cfg: DUSt3RConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.attn = Attention(dim, num_heads, cfg.rope_freq)
        self.cross_attn = CrossAttention(dim, num_heads, cfg.rope_freq)
        self.norm2 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.norm3 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.mlp = Mlp(dim, int(dim * cfg.mlp_ratio))
        self.norm_y = nn.LayerNorm(dim, eps=cfg.norm_eps)

    def forward(self, x: Tensor, y: Tensor, xpos: Tensor, ypos: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x), xpos)
        x = x + self.cross_attn(self.norm2(x), self.norm_y(y), xpos, ypos)
        return x + self.mlp(self.norm3(x))


class PatchEmbed(nn.Module):
    """16 x 16 conv patches, row-major tokens; positions (y, x) from 0."""

    def __init__(self, dim: int, patch_size: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch_size, patch_size)

    def forward(self, img: Tensor) -> tuple[Tensor, Tensor]:
        x = self.proj(img)  # (B, C, h, w)
        h, w = x.shape[-2:]
        ys, xs = torch.meshgrid(torch.arange(h, device=img.device), torch.arange(w, device=img.device),
                                indexing="ij")
        pos = torch.stack((ys, xs), -1).reshape(1, h * w, 2).expand(img.shape[0], -1, -1)
        return x.flatten(2).transpose(1, 2), pos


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


class DPTHead(nn.Module):
    def __init__(self, cfg: DUSt3RConfig):
        super().__init__()
        L, e, d = cfg.dec_depth, cfg.enc_embed_dim, cfg.dec_embed_dim
        if L <= 9:
            raise ValueError(f"the DPT head needs dec_depth > 9 (got {L}), as the official factory")
        self.dpt = DPT([e, d, d, d], [0, L * 2 // 4, L * 3 // 4, L], cfg.patch_size)

    def forward(self, tokens: list[Tensor], hw: tuple[int, int]) -> Tensor:
        return self.dpt(tokens, hw)


class LayerFeatures(nn.Module):
    """Per-layer standard hook of DUSt3R: only ``hook_features`` (no camera token exists)."""

    def __init__(self) -> None:
        super().__init__()
        self.hook_features = HookPoint()


# ----------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------

class DUSt3R(HookedModel):
    """``AsymmetricCroCo3DStereo`` behind the book's interface.

    ``forward(views (B, 2, 3, H, W) in [0, 1]) -> Prediction``: cameras recovered from the pointmaps
    (:func:`recover_pair_cameras`; ``valid`` False where that fails), extras ``pts3d_1``, ``pts3d_2``
    ``(B, H, W, 3)`` (both in view 1's camera frame), ``conf_1``, ``conf_2`` ``(B, H, W)``, and the same
    stacked as ``world_points (B, 2, H, W, 3)`` and ``conf (B, 2, H, W)``.
    :meth:`pointmaps` is the network alone on images in [-1, 1].
    """

    def __init__(self, cfg: DUSt3RConfig = CONFIGS["DUSt3R_ViTLarge_BaseDecoder_512_dpt"], **recovery):
        super().__init__()
        self.cfg = cfg
        self.recovery = dict(recovery)  # keyword arguments of recover_pair_cameras
        self.num_layers = cfg.dec_depth
        self.patch_size, self.image_size = cfg.patch_size, max(cfg.img_size)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.dec_embed_dim))  # unused (CroCo pretraining)
        self.patch_embed = PatchEmbed(cfg.enc_embed_dim, cfg.patch_size)
        self.enc_blocks = nn.ModuleList(Block(cfg.enc_embed_dim, cfg.enc_num_heads, cfg)
                                        for _ in range(cfg.enc_depth))
        self.enc_norm = nn.LayerNorm(cfg.enc_embed_dim, eps=cfg.norm_eps)
        self.decoder_embed = nn.Linear(cfg.enc_embed_dim, cfg.dec_embed_dim)
        self.dec_blocks = nn.ModuleList(DecoderBlock(cfg.dec_embed_dim, cfg.dec_num_heads, cfg)
                                        for _ in range(cfg.dec_depth))
        self.dec_norm = nn.LayerNorm(cfg.dec_embed_dim, eps=cfg.norm_eps)
        self.dec_blocks2 = nn.ModuleList(DecoderBlock(cfg.dec_embed_dim, cfg.dec_num_heads, cfg)
                                         for _ in range(cfg.dec_depth))
        if cfg.head_type == "linear":
            self.downstream_head1 = LinearHead(cfg.dec_embed_dim, cfg.patch_size)
            self.downstream_head2 = LinearHead(cfg.dec_embed_dim, cfg.patch_size)
        elif cfg.head_type == "dpt":
            self.downstream_head1, self.downstream_head2 = DPTHead(cfg), DPTHead(cfg)
        else:
            raise ValueError(f"head_type must be 'linear' or 'dpt', got {cfg.head_type!r}")
        self.layers = nn.ModuleList(LayerFeatures() for _ in range(cfg.dec_depth))
        self.setup_hooks()

    # -- the network --------------------------------------------------------------------------
    def pointmaps(self, img1: Tensor, img2: Tensor) -> dict[str, Tensor]:
        """The network on a pair of normalised images ``(B, 3, H, W)`` in [-1, 1].

        Returns ``pts3d_1``, ``pts3d_2`` ``(B, H, W, 3)`` in view 1's frame, ``conf_1``, ``conf_2``.
        """
        B, hw = img1.shape[0], tuple(img1.shape[-2:])
        x, pos = self.patch_embed(torch.cat((img1, img2)))
        for blk in self.enc_blocks:
            x = blk(x, pos)
        x = self.enc_norm(x)
        (e1, e2), (p1, p2) = x.chunk(2), pos.chunk(2)

        f1, f2 = self.decoder_embed(e1), self.decoder_embed(e2)
        outs1, outs2 = [e1], [e2]
        for blk1, blk2, hooks in zip(self.dec_blocks, self.dec_blocks2, self.layers):
            f1, f2 = blk1(f1, f2, p1, p2), blk2(f2, f1, p2, p1)  # each sees the other's previous layer
            if hooks.hook_features.active:
                f1, f2 = hooks.hook_features(torch.stack((f1, f2), dim=1)).unbind(1)
            outs1.append(f1)
            outs2.append(f2)
        outs1[-1], outs2[-1] = self.dec_norm(outs1[-1]), self.dec_norm(outs2[-1])

        dtype = next(self.downstream_head1.parameters()).dtype  # the official heads run in float32
        pts1, conf1 = postprocess(self.downstream_head1([t.to(dtype) for t in outs1], hw))
        pts2, conf2 = postprocess(self.downstream_head2([t.to(dtype) for t in outs2], hw))
        return {"pts3d_1": pts1, "pts3d_2": pts2, "conf_1": conf1, "conf_2": conf2}

    def forward(self, views: Tensor) -> Prediction:
        check_views(views, self.cfg.patch_size, "DUSt3R")
        if views.shape[1] != 2:
            raise ValueError(f"DUSt3R takes a pair of views (B, 2, 3, H, W); got {views.shape[1]} views")
        img = views.to(self.patch_embed.proj.weight.dtype) * 2.0 - 1.0  # DUSt3R's ImgNorm (mean = std = 0.5)
        out = self.pointmaps(img[:, 0], img[:, 1])
        ext, K, valid = recover_pair_cameras(out["pts3d_1"], out["pts3d_2"], out["conf_1"], out["conf_2"],
                                             **self.recovery)
        extras = dict(out)
        extras["world_points"] = torch.stack((out["pts3d_1"], out["pts3d_2"]), dim=1)
        extras["conf"] = torch.stack((out["conf_1"], out["conf_2"]), dim=1)
        return Prediction(extrinsics=ext.to(views.device), intrinsics=K.to(views.device),
                          valid=valid.to(views.device), image_hw=tuple(views.shape[-2:]), extras=extras)

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        """The decoder cross-attentions, two per layer: decoder 1 (view 0 -> view 1), decoder 2 (1 -> 0)."""
        if num_views != 2:
            raise ValueError(f"DUSt3R works on pairs: num_views must be 2, got {num_views}")
        p = self.cfg.patch_size
        grid = (image_hw[0] // p, image_hw[1] // p)
        sites = []
        for i in range(self.num_layers):
            for dec, q, k in (("dec_blocks", 0, 1), ("dec_blocks2", 1, 0)):
                sites.append(AttentionSite(name=f"{dec}.{i}.cross_attn.hook_pattern", layer=i,
                                           query_views=(q,), key_views=(k,),
                                           tokens_per_view=grid[0] * grid[1], patch_start=0, grid=grid))
        return sites

    # -- weights ------------------------------------------------------------------------------
    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As ``nn.Module``'s; like the official model, copies ``dec_blocks.*`` to ``dec_blocks2.*``
        when a checkpoint has no second decoder (CroCo-pretrained files)."""
        sd = dict(state_dict)
        if not any(k.startswith("dec_blocks2.") for k in sd):
            sd.update({"dec_blocks2." + k[len("dec_blocks."):]: v for k, v in state_dict.items()
                       if k.startswith("dec_blocks.")})
        return super().load_state_dict(sd, strict=strict, assign=assign)


# ----------------------------------------------------------------------------------------------
# Cameras from pointmaps (the study's post-processing)
# ----------------------------------------------------------------------------------------------

def pixel_grid(h: int, w: int) -> np.ndarray:
    """``(H, W, 2)`` float64 pixel centres ``(x, y)``, OpenCV convention (top-left centre = (0, 0))."""
    ys, xs = np.mgrid[:h, :w].astype(np.float64)
    return np.stack((xs, ys), -1)


def estimate_focal(pts3d: np.ndarray, pixels: np.ndarray, iters: int = 10) -> float:
    """Focal f (pixels) of a camera seeing ``pts3d (N, 3)`` (its own frame) at ``pixels (N, 2)``
    relative to the principal point, minimising ``sum |pixel - f * (x, y) / z|``.

    DUSt3R's ``estimate_focal_knowing_depth(focal_mode='weiszfeld')``: the least-squares focal,
    then ``iters`` re-weighted least-squares (Weiszfeld) steps with weights 1 / residual.
    """
    pts3d, pixels = np.asarray(pts3d, np.float64), np.asarray(pixels, np.float64)
    xy = np.nan_to_num(pts3d[:, :2] / pts3d[:, 2:3], nan=0.0, posinf=0.0, neginf=0.0)
    dot_xy_px, dot_xy_xy = (xy * pixels).sum(-1), (xy * xy).sum(-1)
    focal = dot_xy_px.mean() / dot_xy_xy.mean()
    for _ in range(iters):
        w = 1.0 / np.clip(np.linalg.norm(pixels - focal * xy, axis=-1), 1e-8, None)
        focal = (w * dot_xy_px).mean() / (w * dot_xy_xy).mean()
    return float(focal)


def _intrinsics(f: float, pp: np.ndarray) -> np.ndarray:
    return np.array([[f, 0.0, pp[0]], [0.0, f, pp[1]], [0.0, 0.0, 1.0]])


def _project(X: np.ndarray, R: np.ndarray, t: np.ndarray, f: float, pp: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` of points ``X (N, 3)`` seen by camera ``[R | t]`` with focal f, principal point pp."""
    Xc = X @ R.T + t
    return f * Xc[:, :2] / np.clip(Xc[:, 2:3], 1e-9, None) + pp


def _refine_focal_pose(X, x, pp, f, rvec, t, reproj_px, max_points, rng):
    """Minimise the robust (Huber, scale ``reproj_px``) reprojection error over (log f, rotation,
    translation), from a PnP start, on that start's inliers (at most ``max_points`` of them)."""
    import cv2
    from scipy.optimize import least_squares

    R = cv2.Rodrigues(rvec)[0]
    inl = np.flatnonzero(np.linalg.norm(_project(X, R, t, f, pp) - x, axis=-1) < reproj_px)
    if len(inl) < 8:
        return f, rvec, t
    if len(inl) > max_points:
        inl = rng.choice(inl, max_points, replace=False)
    Xi, xi = X[inl], x[inl]

    def residual(p):
        return (_project(Xi, cv2.Rodrigues(p[1:4])[0], p[4:], np.exp(p[0]), pp) - xi).ravel()

    p0 = np.concatenate(([np.log(f)], rvec, t))
    res = least_squares(residual, p0, loss="huber", f_scale=reproj_px, x_scale="jac", max_nfev=200)
    if not np.isfinite(res.x).all():
        return f, rvec, t
    return float(np.exp(res.x[0])), res.x[1:4], res.x[4:]


def recover_pair(pts3d_1, pts3d_2, conf_1, conf_2, *, min_conf: float = 3.0, min_points: int = 16,
                 min_inlier_ratio: float = 0.1, reproj_px: float = 5.0, ransac_iters: int = 100,
                 max_search_points: int = 4096, pts3d_2_own=None, seed: int = 0) -> dict:
    """Cameras of one pair from DUSt3R's pointmaps (numpy, one pair; see :func:`recover_pair_cameras`).

    Returns ``dict(extrinsics (2, 3, 4), intrinsics (2, 3, 3), valid: bool, reason: str,
    inliers: int)``; NaN cameras where ``valid`` is False.
    """
    p1, p2 = np.asarray(pts3d_1, np.float64), np.asarray(pts3d_2, np.float64)
    c1, c2 = np.asarray(conf_1, np.float64), np.asarray(conf_2, np.float64)
    h, w = p1.shape[:2]
    pp = np.array([(w - 1) / 2.0, (h - 1) / 2.0])  # image centre, pixel-centre convention
    pix = pixel_grid(h, w)
    nan = dict(extrinsics=np.full((2, 3, 4), np.nan), intrinsics=np.full((2, 3, 3), np.nan),
               valid=False, inliers=0)

    def fail(reason: str) -> dict:
        return dict(nan, reason=reason)

    # 1. focal of view 1 from its own pointmap (its camera frame is the world)
    m1 = (c1 > min_conf) & np.isfinite(p1).all(-1) & np.isfinite(c1) & (p1[..., 2] > 0)
    if m1.sum() < min_points:
        return fail(f"view 1: {int(m1.sum())} confident points in front of the camera < {min_points}")
    f1 = estimate_focal(p1[m1], pix[m1] - pp)
    if not (np.isfinite(f1) and f1 > 0):
        return fail(f"view 1: focal estimate {f1:.3g} is not positive and finite")

    # 2. pose of view 2 by PnP RANSAC on (view-2 pixel, view-2 point in view-1 frame)
    m2 = (c2 > min_conf) & np.isfinite(p2).all(-1) & np.isfinite(c2)
    n2 = int(m2.sum())
    if n2 < min_points:
        return fail(f"view 2: {n2} confident points < {min_points}")
    X, x = p2[m2], pix[m2]
    import cv2  # local: only needed here

    rng = np.random.default_rng(seed)
    sub = rng.choice(n2, max_search_points, replace=False) if n2 > max_search_points else slice(None)

    def pnp(f, Xs, xs):
        cv2.setRNGSeed(seed)
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                Xs.astype(np.float32), xs.astype(np.float32), _intrinsics(f, pp).astype(np.float32), None,
                iterationsCount=ransac_iters, reprojectionError=reproj_px, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            return None
        if not ok or inl is None or len(inl) < 4 or not np.isfinite(tvec).all():
            return None
        return rvec.reshape(3), tvec.reshape(3), len(inl)

    if pts3d_2_own is not None:  # DUSt3R's pair viewer: view 2's focal from its own-frame pointmap
        q = np.asarray(pts3d_2_own, np.float64)
        mq = m2 & np.isfinite(q).all(-1) & (q[..., 2] > 0)
        f2 = estimate_focal(q[mq], pix[mq] - pp) if mq.sum() >= min_points else np.nan
        if not (np.isfinite(f2) and f2 > 0):
            return fail(f"view 2: focal estimate {f2:.3g} from its own pointmap is not positive and finite")
        sol = pnp(f2, X, x)
        if sol is None:
            return fail("view 2: PnP RANSAC found no pose")
        rvec, t = sol[:2]
    else:  # focal and pose of view 2 jointly
        s = max(h, w)
        best = None
        for f in [f1, *np.geomspace(s / 2, 3 * s, 21)]:  # view 1's focal, then DUSt3R's fast_pnp grid
            sol = pnp(f, X[sub], x[sub])
            if sol is not None and (best is None or sol[2] > best[3]):
                best = (f, *sol)
        if best is None:
            return fail("view 2: PnP RANSAC found no pose at any tentative focal")
        f2, rvec, t, _ = best
        f2, rvec, t = _refine_focal_pose(X, x, pp, f2, rvec, t, reproj_px, max_search_points, rng)
    R = cv2.Rodrigues(rvec)[0]
    err = np.linalg.norm(_project(X, R, t, f2, pp) - x, axis=-1)
    inl = np.flatnonzero(err < reproj_px)
    if not (np.isfinite(f2) and f2 > 0):
        return fail(f"view 2: focal estimate {f2:.3g} is not positive and finite")
    if len(inl) < max(min_points, min_inlier_ratio * n2):
        return fail(f"view 2: PnP pose has {len(inl)} inliers of {n2} confident points "
                    f"(< max({min_points}, {min_inlier_ratio} x {n2}))")
    ext = np.stack([np.eye(3, 4), np.concatenate((R, t[:, None]), 1)])
    K = np.stack([_intrinsics(f1, pp), _intrinsics(f2, pp)])
    if not (np.isfinite(ext).all() and np.isfinite(K).all()):
        return fail("non-finite camera")
    return dict(extrinsics=ext, intrinsics=K, valid=True, reason="", inliers=int(len(inl)))


def recover_pair_cameras(pts3d_1: Tensor, pts3d_2: Tensor, conf_1: Tensor, conf_2: Tensor,
                         **kwargs) -> tuple[Tensor, Tensor, Tensor]:
    """Cameras of a batch of pairs from DUSt3R's pointmaps (the study's post-processing).

    Args:
        pts3d_1: ``(B, H, W, 3)`` view 1's pointmap in its own camera frame (head 1).
        pts3d_2: ``(B, H, W, 3)`` view 2's pointmap in view 1's frame (head 2).
        conf_1, conf_2: ``(B, H, W)`` confidences (>= 1).
        kwargs: of :func:`recover_pair`: ``min_conf=3`` (DUSt3R's default confidence threshold),
            ``min_points=16``, ``min_inlier_ratio=0.1``, ``reproj_px=5``, ``ransac_iters=100``,
            ``max_search_points=4096``, ``pts3d_2_own`` (``(B, H, W, 3)``, view 2's pointmap in its own frame,
            e.g. head 1 of the swapped pair).

    Returns:
        extrinsics ``(B, 2, 3, 4)`` camera-from-world, world = view 1's camera (view 1 is [I | 0]);
        intrinsics ``(B, 2, 3, 3)`` with principal point at the image centre ((W-1)/2, (H-1)/2);
        valid ``(B,)`` bool. Invalid pairs have NaN cameras.

    Method (DUSt3R's ``PairViewer``, with the differences said here):

    1. Focal of view 1 from its own pointmap: Weiszfeld estimate (:func:`estimate_focal`) over the
       confident points (conf > ``min_conf``) in front of the camera; principal point at the centre.
       DUSt3R uses every pixel and pp = (W/2, H/2), half a pixel off the centre in our convention.
    2. Pose of view 2: ``cv2.solvePnPRansac`` (SQPnP, ``ransac_iters`` iterations, ``reproj_px`` px)
       between view-2 pixels and view 2's confident points in view 1's frame, which gives
       camera-from-world directly. DUSt3R's pair viewer takes view 2's focal from view 2's own
       pointmap, which needs a second forward pass on the swapped pair; give that pointmap as
       ``pts3d_2_own`` to do exactly this. Without it (``forward`` runs one pass, so that hooks and
       knockouts act on one pair) focal and pose of view 2 are estimated jointly: PnP RANSAC at
       tentative focals (view 1's, then DUSt3R's ``fast_pnp`` grid ``geomspace(S/2, 3S, 21)``,
       S = max(H, W); on at most ``max_search_points`` points) keeps the start with most inliers,
       then the robust (Huber) reprojection error is minimised over (focal, R, t) on its inliers.
       (Alternating PnP with the Weiszfeld focal of ``R X + t`` was tried first: it stalls at a wrong
       focal because focal and depth translation trade off.)
    3. Invalid (``valid`` False, NaN cameras) when either view has fewer than ``min_points``
       confident points, a focal is not positive and finite, PnP finds no pose, or the final pose
       has fewer than ``max(min_points, min_inlier_ratio * N)`` inliers (< ``reproj_px``) among
       view 2's N confident points. DUSt3R's viewer silently falls back to the identity pose where
       PnP fails; the study counts such pairs as invalid. ``min_inlier_ratio=0`` accepts any pose
       PnP returns.
    """
    own = kwargs.pop("pts3d_2_own", None)
    arrays = [t.detach().float().cpu().numpy() for t in (pts3d_1, pts3d_2, conf_1, conf_2)]
    own = None if own is None else own.detach().float().cpu().numpy()
    exts, Ks, valid = [], [], []
    for b in range(arrays[0].shape[0]):
        r = recover_pair(*(a[b] for a in arrays), pts3d_2_own=None if own is None else own[b], **kwargs)
        exts.append(r["extrinsics"])
        Ks.append(r["intrinsics"])
        valid.append(r["valid"])
    return (torch.from_numpy(np.stack(exts)).float(), torch.from_numpy(np.stack(Ks)).float(),
            torch.tensor(valid, dtype=torch.bool))


# ----------------------------------------------------------------------------------------------
# Loading official checkpoints
# ----------------------------------------------------------------------------------------------

def _parse_args_string(s: str) -> dict:
    """Keyword arguments of the official ``ckpt['args'].model`` string, e.g.
    ``"AsymmetricCroCo3DStereo(pos_embed='RoPE100', ..., depth_mode=('exp', -inf, inf), ...)"``,
    read with ``ast`` (literals only; ``inf`` is the one name allowed); never ``eval``'d."""
    call = ast.parse(s.strip(), mode="eval").body
    if not isinstance(call, ast.Call):
        raise ValueError(f"not a constructor call: {s[:80]!r}")

    def lit(node):
        if isinstance(node, ast.Name) and node.id == "inf":
            return math.inf
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -lit(node.operand)
        if isinstance(node, (ast.Tuple, ast.List)):
            return tuple(lit(e) for e in node.elts)
        return ast.literal_eval(node)

    out = {}
    for kw in call.keywords:
        try:
            out[kw.arg] = lit(kw.value)
        except (ValueError, TypeError, SyntaxError):
            pass  # a value we do not need (e.g. a norm_layer partial)
    return out


def config_from_state_dict(sd: dict, args: dict | None = None) -> DUSt3RConfig:
    """The architecture from the key layout and shapes (and the official args string if present).

    Head counts are not visible in the shapes: they come from ``args`` or, without it, from the head
    dimension 64 of every official DUSt3R (1024/16 encoder, 768/12 decoder).
    """
    args = args or {}
    supported = {"output_mode": "pts3d", "depth_mode": ("exp", -math.inf, math.inf),
                 "conf_mode": ("exp", 1, math.inf), "pos_embed": "RoPE100"}
    for name, value in supported.items():
        if name in args and args[name] != value:
            raise NotImplementedError(f"this DUSt3R implementation supports {name}={value!r} (every "
                                      f"official checkpoint); the checkpoint says {args[name]!r}")
    enc_dim, _, patch, _ = sd["patch_embed.proj.weight"].shape
    dec_dim = sd["decoder_embed.weight"].shape[0]
    enc_depth = len({k.split(".")[1] for k in sd if k.startswith("enc_blocks.")})
    dec_depth = len({k.split(".")[1] for k in sd if k.startswith("dec_blocks.")})
    head = "dpt" if any(k.startswith("downstream_head1.dpt.") for k in sd) else "linear"
    img = args.get("img_size", (224, 224) if head == "linear" else (512, 512))
    img = tuple(img) if isinstance(img, (tuple, list)) else (int(img), int(img))
    return DUSt3RConfig(enc_embed_dim=int(enc_dim), enc_depth=enc_depth,
                        enc_num_heads=int(args.get("enc_num_heads", enc_dim // 64)),
                        dec_embed_dim=int(dec_dim), dec_depth=dec_depth,
                        dec_num_heads=int(args.get("dec_num_heads", dec_dim // 64)),
                        head_type=args.get("head_type", head), img_size=img, patch_size=int(patch))


_REQUIRED = ("patch_embed.proj.weight", "enc_blocks.0.attn.qkv.weight", "decoder_embed.weight",
             "dec_blocks.0.cross_attn.projq.weight")


def read_checkpoint(path: Path) -> tuple[dict, dict]:
    """``(state_dict, args)`` of an official ``.pth`` ({'model', 'args'}) or a ``.safetensors`` file.

    ``torch.load(weights_only=True)``: the official files pickle ``args`` as an ``argparse.Namespace``
    (plain strings and numbers), which is the one extra class allowed.
    """
    path = Path(path)
    what = "an official DUSt3R checkpoint (.pth holding {'model': state_dict, 'args': ...}, or .safetensors)"
    if not path.is_file():
        raise FileNotFoundError(f"DUSt3R checkpoint {path} does not exist; expected {what}. {DOWNLOAD_HINT}")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file
            obj = load_file(str(path))
        else:
            with torch.serialization.safe_globals([argparse.Namespace]):
                obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated, corrupt, or not a weights file
        raise ValueError(f"could not read DUSt3R checkpoint {path} ({type(err).__name__}: "
                         f"{str(err)[:200]}); the file may be truncated or corrupt (compare its size "
                         f"with the download). Expected {what}. {DOWNLOAD_HINT}") from err
    args: dict = {}
    if isinstance(obj, dict) and isinstance(obj.get("model"), dict):
        a = obj.get("args")
        model_str = getattr(a, "model", None) if a is not None else None
        if isinstance(model_str, str):
            try:
                args = _parse_args_string(model_str)
            except (SyntaxError, ValueError):
                args = {}
        obj = obj["model"]
    if not isinstance(obj, dict) or not all(isinstance(v, Tensor) for v in obj.values()):
        raise ValueError(f"{path} holds no state dict of tensors; expected {what}. {DOWNLOAD_HINT}")
    missing = [k for k in _REQUIRED if k not in obj]
    if missing:
        found = ", ".join(list(obj)[:3])
        hint = " (it looks like a VGGT checkpoint)" if any(k.startswith("aggregator.") for k in obj) else ""
        raise ValueError(f"{path} is not a DUSt3R checkpoint{hint}: keys {missing} are missing "
                         f"(found e.g. {found}). Expected {what}. {DOWNLOAD_HINT}")
    return obj, args


def rule_weights(model: nn.Module) -> dict[str, Tensor]:
    """The deterministic weights of ``../shared/fixtures`` (its README) for every state-dict entry.

    ``w = default_rng(crc32(key)).standard_normal(shape).astype(float32) * 0.02``, ``1 + w`` for a
    LayerNorm's weight; a tensor registered under two keys (the DPT ``layer_rn`` aliases) gets the
    value of its first key in state-dict order. With a tiny config this is the fixtures' model.
    """
    out: dict[str, Tensor] = {}
    first: dict[int, str] = {}
    for key, value in model.state_dict(keep_vars=True).items():
        if id(value) in first:
            out[key] = out[first[id(value)]]
            continue
        first[id(value)] = key
        w = np.random.default_rng(zlib.crc32(key.encode("utf-8"))).standard_normal(tuple(value.shape))
        w = w.astype(np.float32) * np.float32(0.02)
        owner = model.get_submodule(key.rsplit(".", 1)[0]) if "." in key else model
        if key.endswith(".weight") and value.dim() == 1 and isinstance(owner, nn.LayerNorm):
            w = (np.float32(1.0) + w).astype(np.float32)
        out[key] = torch.from_numpy(w)
    return out


def load_dust3r(checkpoint: Path | None = None, config: str | DUSt3RConfig | None = None,
                device: str | torch.device = "cpu", **options) -> DUSt3R:
    """Build DUSt3R and load ``checkpoint`` (strict key matching); the registry's ``load("dust3r")``.

    Args:
        checkpoint: official ``.pth`` or ``.safetensors``; None fills ``config`` with the fixtures'
            deterministic weights (:func:`rule_weights`: reproducible random weights for tests and
            demos; its pointmaps mean nothing), or leaves them empty on the meta device.
        config: a name of :data:`CONFIGS` or a :class:`DUSt3RConfig`; default: read from the
            checkpoint (its args string and key layout), else ``"tiny_linear"``.
        device: where to put the model (``"meta"`` builds it without memory).
        options: keyword arguments of :func:`recover_pair_cameras` used by ``forward``
            (``min_conf``, ``min_inlier_ratio``, ...), or fields of :class:`DUSt3RConfig` overriding it.
    """
    fields = set(DUSt3RConfig.__dataclass_fields__)
    overrides = {k: options.pop(k) for k in list(options) if k in fields}
    cfg = CONFIGS[config] if isinstance(config, str) else config
    sd, args = (None, {}) if checkpoint is None else read_checkpoint(Path(checkpoint))
    if cfg is None:
        cfg = CONFIGS["tiny_linear"] if sd is None else config_from_state_dict(sd, args)
    cfg = replace(cfg, **overrides)
    with torch.device(device):
        model = DUSt3R(cfg, **options)
    if sd is None and torch.device(device).type != "meta":
        sd = rule_weights(model)
    if sd is not None:
        try:
            model.load_state_dict(sd, strict=True)
        except RuntimeError as err:
            raise ValueError(f"DUSt3R checkpoint {checkpoint} does not match the architecture "
                             f"{asdict(cfg)}: {str(err)[:600]}. {DOWNLOAD_HINT}") from err
    return model.eval()


__all__ = ["CONFIGS", "DUSt3R", "DUSt3RConfig", "config_from_state_dict", "estimate_focal",
           "load_dust3r", "pixel_grid", "read_checkpoint", "recover_pair", "recover_pair_cameras",
           "rule_weights"]
