"""VGGT (Wang et al., CVPR 2025) in one readable file, hookable, checkpoint-compatible.

What is here, top to bottom (nanoGPT style; every piece is importable on its own, e.g. by the
model organism at a small config), and what it uses from its neighbours:

* :class:`VGGTConfig` and :data:`PRESETS` (``"1b"``: the released VGGT-1B; ``"tiny"``: the fixture
  config of ``../shared/fixtures/README.md``).
* :class:`Attention` (optional q/k LayerNorm over the head dim, optional RoPE; the pattern goes
  through :func:`helpers.models.hooks.attention`, so it is materialised only when hooked),
  :class:`Mlp`, :class:`LayerScale`, :class:`Block` (pre-norm, LayerScale on both residuals).
* :class:`DinoVisionTransformer`: DINOv2 ViT with register tokens, the aggregator's patch embed
  (bicubic, antialiased interpolation of the positional embedding to the input's patch grid).
* :class:`Aggregator`: camera and register tokens, ``depth`` alternating frame / global blocks.
  Layer i returns ``concat(frame block i output, global block i output)`` ``(B, S, P, 2C)``.
* :class:`CameraHead`: trunk of plain blocks over the S camera tokens, adaLN modulation by the
  current pose encoding, 4 refinement iterations.
* :class:`VGGT` (:class:`~helpers.models.hooks.HookedModel`): ``forward(views) -> Prediction`` in the
  book's conventions, and :func:`load_vggt`, the ``helpers.models.load("vggt", ...)`` entry point.

Elsewhere: :mod:`helpers.models.rope` (2D RoPE, base 100, and the tokens' positions),
:mod:`helpers.models.pose_encoding` (the camera head's 9-vector ``[T, quaternion x y z w, fov_h,
fov_w]`` <-> extrinsics and intrinsics, official conventions), :mod:`helpers.models.dpt` (the
optional depth and point heads, ``VGGTConfig(dense_heads=True)``) and
:mod:`helpers.models.checkpoints` (reading and strictly loading the weight file).

State-dict keys, shapes and order equal the official ``facebookresearch/vggt`` ones (commit
44b3afb) for ``aggregator.*`` and ``camera_head.*`` and, with ``dense_heads=True``,
``point_head.*`` and ``depth_head.*`` (tested: the full 1B key list minus ``track_head.*``). The
aggregator, camera head and pose conversions are checked against the official outputs stored in
``../shared/fixtures``; the DPT heads only by their keys and shapes (no fixture holds their
outputs). The tracking head is not implemented. :func:`load_vggt` loads every tensor of the
modules it builds strictly and reports the checkpoint keys of heads it did not build
(``model.ignored_keys``).

Hook points (``model.hook_names()`` lists them all)::

    layers.{i}.hook_camera_token                 (B, S, 2C)   camera token of every view after layer i
    layers.{i}.hook_features                     (B, S, P, 2C) patch tokens after layer i
    aggregator.frame_blocks.{i}.attn.hook_pattern   (B*S, heads, T, T)   within-frame attention
    aggregator.global_blocks.{i}.attn.hook_pattern  (B, heads, S*T, S*T) all views; see attention_sites
    <every block above>.attn.hook_scores         the same block's pre-softmax scores q k^T / sqrt(Dh)
    aggregator.patch_embed.blocks.{j}.attn.hook_pattern   DINOv2 (per image)
    camera_head.trunk.{j}.attn.hook_pattern      (B, heads, S, S)   camera trunk, across views

with ``T = 5 + P`` tokens per frame: index 0 the camera token, 1..4 registers, 5.. the patches
(row-major). ``C`` is the aggregator width (1024 for VGGT-1B). Replacing ``hook_camera_token`` or
``hook_features`` writes the global-block half (channels C..2C) back into the residual stream, so
patching changes every later layer; the frame half only feeds the heads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from helpers.models._fixture_weights import rule_state_dict
from helpers.models.checkpoints import load_state_dict_checked, read_checkpoint
from helpers.models.dpt import DPTHead
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, LayerHooks, Prediction, attention, check_views
from helpers.models.pose_encoding import corner_to_centre_intrinsics, pose_encoding_to_extri_intri, relative_to_first
from helpers.models.rope import patch_positions, rope_2d

__all__ = [
    "VGGTConfig", "PRESETS", "Attention", "Mlp", "LayerScale", "Block", "PatchEmbed", "DinoVisionTransformer",
    "Aggregator", "CameraHead", "activate_pose", "VGGT", "load_vggt", "HEAD_PREFIXES",
    "DOWNLOAD_HINT",
]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)

# DINOv2 variants the aggregator can use as patch embed: name -> (embed_dim, depth, num_heads).
DINO_VARIANTS = {
    "dinov2_vits14_reg": (384, 12, 6),
    "dinov2_vitb14_reg": (768, 12, 12),
    "dinov2_vitl14_reg": (1024, 24, 16),
}


@dataclass(frozen=True)
class VGGTConfig:
    """Hyper-parameters of the aggregator and camera head (defaults: the released VGGT-1B).

    ``patch_embed`` is a DINOv2 variant of :data:`DINO_VARIANTS` or ``"conv"`` (a single strided
    convolution, as the official code also allows). The camera head works on ``2 * embed_dim``.
    """

    img_size: int = 518
    patch_size: int = 14
    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    num_register_tokens: int = 4
    patch_embed: str = "dinov2_vitl14_reg"
    qk_norm: bool = True
    rope_freq: float = 100.0
    init_values: float = 0.01
    camera_trunk_depth: int = 4
    camera_num_heads: int = 16
    camera_iterations: int = 4
    dense_heads: bool = False  # the DPT depth and point heads (checkpoint keys depth_head.*, point_head.*)
    dense_layers: tuple[int, ...] = (4, 11, 17, 23)  # the aggregator layers the DPT heads read
    dense_features: int = 256
    dense_out_channels: tuple[int, ...] = (256, 512, 1024, 1024)


PRESETS = {
    "1b": VGGTConfig(),
    "tiny": VGGTConfig(img_size=56, embed_dim=384, depth=2, num_heads=6, patch_embed="dinov2_vits14_reg",
                       camera_trunk_depth=1, camera_num_heads=6),
}


# ----------------------------------------------------------------------------- building blocks

class Attention(nn.Module):
    """Multi-head self-attention with optional q/k LayerNorm (over the head dim) and 2D RoPE.

    Keys: ``qkv``, ``q_norm``, ``k_norm`` (only with ``qk_norm``), ``proj``. The pattern hook point
    ``hook_pattern`` sees the post-softmax probabilities ``(B, heads, N, N)``; ``hook_scores`` the
    pre-softmax scores ``q k^T / sqrt(Dh)`` (after q/k norm and RoPE) of the same shape.
    """

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool = True, proj_bias: bool = True,
                 qk_norm: bool = False, rope_freq: float | None = None, norm_eps: float = 1e-5) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.q_norm = nn.LayerNorm(self.head_dim, eps=norm_eps) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(self.head_dim, eps=norm_eps) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim, bias=proj_bias)
        self.rope_freq = rope_freq
        self.hook_pattern = HookPoint()
        self.hook_scores = HookPoint()  # no parameters: state dicts are unchanged

    def forward(self, x: Tensor, pos: Tensor | None = None) -> Tensor:
        B, N, C = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k = self.q_norm(q), self.k_norm(k)
        if self.rope_freq is not None and pos is not None:
            q, k = rope_2d(q, pos, self.rope_freq), rope_2d(k, pos, self.rope_freq)
        x = attention(q, k, v, self.hook_pattern, self.hook_scores)
        return self.proj(x.transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    """``fc2(gelu(fc1(x)))`` (exact GELU)."""

    def __init__(self, in_features: int, hidden_features: int, out_features: int | None = None,
                 bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features, bias=bias)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_features, out_features or in_features, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class LayerScale(nn.Module):
    """Per-channel scale ``gamma`` of a residual branch (key ``gamma``)."""

    def __init__(self, dim: int, init_values: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(init_values * torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block: ``x += ls1(attn(norm1 x)); x += ls2(mlp(norm2 x))``.

    ``norm_eps`` is 1e-5 in the aggregator and camera head, 1e-6 in DINOv2. ``init_values=None``
    drops LayerScale (identity, no keys).
    """

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, qkv_bias: bool = True,
                 proj_bias: bool = True, ffn_bias: bool = True, init_values: float | None = None,
                 qk_norm: bool = False, rope_freq: float | None = None, norm_eps: float = 1e-5) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = Attention(dim, num_heads, qkv_bias=qkv_bias, proj_bias=proj_bias, qk_norm=qk_norm,
                              rope_freq=rope_freq)
        self.ls1 = LayerScale(dim, init_values) if init_values else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), bias=ffn_bias)
        self.ls2 = LayerScale(dim, init_values) if init_values else nn.Identity()

    def forward(self, x: Tensor, pos: Tensor | None = None) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), pos=pos))
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    """``(N, 3, H, W)`` -> ``(N, H/p * W/p, dim)``: a strided convolution (key ``proj``)."""

    def __init__(self, patch_size: int, embed_dim: int, in_chans: int = 3) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class DinoVisionTransformer(nn.Module):
    """DINOv2 ViT with register tokens, as VGGT builds it (LayerScale init 1, LayerNorm eps 1e-6).

    ``forward(x (N, 3, H, W))`` returns the official dict: ``x_norm_clstoken (N, D)``,
    ``x_norm_regtokens (N, R, D)``, ``x_norm_patchtokens (N, P, D)``, ``x_prenorm``.
    Token order inside: class, registers, patches; the registers get no positional embedding.
    """

    def __init__(self, img_size: int, patch_size: int, embed_dim: int, depth: int, num_heads: int,
                 mlp_ratio: float = 4.0, num_register_tokens: int = 4, init_values: float = 1.0) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.num_register_tokens = num_register_tokens
        num_patches = (img_size // patch_size) ** 2
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, num_patches + 1, embed_dim))
        self.register_tokens = nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim))
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))  # in the checkpoint, unused
        self.patch_embed = PatchEmbed(patch_size, embed_dim)
        self.blocks = nn.ModuleList(Block(embed_dim, num_heads, mlp_ratio, init_values=init_values, norm_eps=1e-6)
                                    for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim, eps=1e-6)

    def interpolate_pos_encoding(self, rows: int, cols: int) -> Tensor:
        """``(1, 1 + rows*cols, D)``: class slot unchanged, the square grid resized bicubic + antialias."""
        n = self.pos_embed.shape[1] - 1
        m = int(math.sqrt(n))
        if rows * cols == n and rows == cols:
            return self.pos_embed
        pos = self.pos_embed.float()
        grid = pos[:, 1:].reshape(1, m, m, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, size=(rows, cols), mode="bicubic", antialias=True)
        grid = grid.permute(0, 2, 3, 1).reshape(1, rows * cols, -1)
        return torch.cat([pos[:, :1], grid], dim=1).to(self.pos_embed.dtype)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        rows, cols = x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size
        x = self.patch_embed(x)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), x], dim=1)
        x = x + self.interpolate_pos_encoding(rows, cols).to(x.dtype)
        x = torch.cat([x[:, :1], self.register_tokens.expand(x.shape[0], -1, -1), x[:, 1:]], dim=1)
        for block in self.blocks:
            x = block(x)
        x_norm = self.norm(x)
        r = self.num_register_tokens
        return {"x_norm_clstoken": x_norm[:, 0], "x_norm_regtokens": x_norm[:, 1:r + 1],
                "x_norm_patchtokens": x_norm[:, r + 1:], "x_prenorm": x}


def _first_and_rest(token: Tensor, B: int, S: int) -> Tensor:
    """``(1, 2, X, C)`` -> ``(B*S, X, C)``: slot 0 for frame 0, slot 1 for frames 1..S-1."""
    first = token[:, :1].expand(B, 1, *token.shape[2:])
    rest = token[:, 1:].expand(B, S - 1, *token.shape[2:])
    return torch.cat([first, rest], dim=1).reshape(B * S, *token.shape[2:])


class Aggregator(nn.Module):
    """DINOv2 patch tokens + camera/register tokens, then ``depth`` x (frame block, global block).

    ``forward(images (B, S, 3, H, W) in [0, 1], layer_hooks=None, keep=None)`` returns the list of
    per-layer outputs ``(B, S, T, 2C)`` (frame block i output ++ global block i output) and
    ``patch_start_idx`` (= 1 + registers = 5). ``keep`` (a set of layer indices) keeps only those
    entries (the others are None), which saves memory at full size; ``layer_hooks`` is a sequence
    of :class:`~helpers.models.hooks.LayerHooks` called after every layer.
    """

    def __init__(self, img_size: int = 518, patch_size: int = 14, embed_dim: int = 1024, depth: int = 24,
                 num_heads: int = 16, mlp_ratio: float = 4.0, num_register_tokens: int = 4,
                 patch_embed: str = "dinov2_vitl14_reg", qk_norm: bool = True, rope_freq: float = 100.0,
                 init_values: float = 0.01) -> None:
        super().__init__()
        if patch_embed == "conv":
            self.patch_embed = PatchEmbed(patch_size, embed_dim)
        elif patch_embed in DINO_VARIANTS:
            dim, dino_depth, heads = DINO_VARIANTS[patch_embed]
            self.patch_embed = DinoVisionTransformer(img_size, patch_size, dim, dino_depth, heads,
                                                     num_register_tokens=num_register_tokens)
        else:
            raise ValueError(f"unknown patch_embed {patch_embed!r}; choose 'conv' or one of {list(DINO_VARIANTS)}")
        block = dict(dim=embed_dim, num_heads=num_heads, mlp_ratio=mlp_ratio, init_values=init_values,
                     qk_norm=qk_norm, rope_freq=rope_freq if rope_freq > 0 else None)
        self.frame_blocks = nn.ModuleList(Block(**block) for _ in range(depth))
        self.global_blocks = nn.ModuleList(Block(**block) for _ in range(depth))
        self.camera_token = nn.Parameter(torch.zeros(1, 2, 1, embed_dim))
        self.register_token = nn.Parameter(torch.zeros(1, 2, num_register_tokens, embed_dim))
        self.patch_size = patch_size
        self.depth = depth
        self.patch_start_idx = 1 + num_register_tokens
        self.register_buffer("_resnet_mean", torch.tensor(_IMAGENET_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_resnet_std", torch.tensor(_IMAGENET_STD).view(1, 1, 3, 1, 1), persistent=False)

    def patch_tokens(self, images: Tensor) -> Tensor:
        """``(B, S, 3, H, W)`` in [0, 1] -> normalised -> patch embed -> ``(B*S, P, D)``."""
        B, S, C, H, W = images.shape
        x = ((images - self._resnet_mean) / self._resnet_std).reshape(B * S, C, H, W)
        out = self.patch_embed(x)
        return out["x_norm_patchtokens"] if isinstance(out, dict) else out

    def forward(self, images: Tensor, layer_hooks: Sequence[LayerHooks] | None = None,
                keep: set[int] | None = None) -> tuple[list[Tensor | None], int]:
        B, S, _, H, W = images.shape
        patches = self.patch_tokens(images)
        tokens = torch.cat([_first_and_rest(self.camera_token, B, S), _first_and_rest(self.register_token, B, S),
                            patches], dim=1)
        _, T, C = tokens.shape
        ps = self.patch_start_idx
        pos = patch_positions(B * S, H // self.patch_size, W // self.patch_size, ps, device=images.device)
        outputs: list[Tensor | None] = []
        for i in range(self.depth):
            tokens = self.frame_blocks[i](tokens.reshape(B * S, T, C), pos=pos)
            frame_out = tokens.reshape(B, S, T, C)
            tokens = self.global_blocks[i](tokens.reshape(B, S * T, C), pos=pos.reshape(B, S * T, 2))
            global_out = tokens.reshape(B, S, T, C)
            out = None
            if layer_hooks is not None:
                h = layer_hooks[i]
                if h.hook_camera_token.active or h.hook_features.active:
                    out = torch.cat([frame_out, global_out], dim=-1)
                    cam = h.hook_camera_token(out[:, :, 0])
                    feat = h.hook_features(out[:, :, ps:])
                    if cam is not out[:, :, 0] or feat is not out[:, :, ps:]:
                        out = torch.cat([cam[:, :, None], out[:, :, 1:ps], feat], dim=2)
                        tokens = out[..., C:].reshape(B, S * T, C)
            if keep is None or i in keep:
                outputs.append(out if out is not None else torch.cat([frame_out, global_out], dim=-1))
            else:
                outputs.append(None)
        return outputs, ps


# ----------------------------------------------------------------------------- camera head

def activate_pose(enc: Tensor, trans_act: str = "linear", quat_act: str = "linear", fl_act: str = "relu") -> Tensor:
    """Activation of the raw 9-vector: identity on T and quaternion, ReLU on the two FoVs (defaults)."""
    acts = {"linear": lambda x: x, "relu": F.relu, "exp": torch.exp,
            "inv_log": lambda x: torch.sign(x) * torch.expm1(x.abs())}
    return torch.cat([acts[trans_act](enc[..., :3]), acts[quat_act](enc[..., 3:7]), acts[fl_act](enc[..., 7:])], -1)


class CameraHead(nn.Module):
    """Camera tokens of the last layer -> pose encodings, refined ``num_iterations`` times.

    Each iteration embeds the current (pre-activation) encoding, modulates the normed camera tokens
    with it (adaLN: shift, scale, gate), runs the trunk (plain blocks, attention across the S views),
    and adds the predicted delta. Returns the list of activated encodings ``(B, S, 9)``.
    """

    def __init__(self, dim_in: int = 2048, trunk_depth: int = 4, num_heads: int = 16, mlp_ratio: float = 4.0,
                 init_values: float = 0.01, trans_act: str = "linear", quat_act: str = "linear",
                 fl_act: str = "relu") -> None:
        super().__init__()
        self.target_dim = 9
        self.acts = dict(trans_act=trans_act, quat_act=quat_act, fl_act=fl_act)
        self.trunk = nn.Sequential(*[Block(dim_in, num_heads, mlp_ratio, init_values=init_values)
                                     for _ in range(trunk_depth)])
        self.token_norm = nn.LayerNorm(dim_in)
        self.trunk_norm = nn.LayerNorm(dim_in)
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, self.target_dim))
        self.embed_pose = nn.Linear(self.target_dim, dim_in)
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim_in, 3 * dim_in))
        self.adaln_norm = nn.LayerNorm(dim_in, elementwise_affine=False, eps=1e-6)
        self.pose_branch = Mlp(dim_in, dim_in // 2, self.target_dim)

    def forward(self, camera_tokens: Tensor, num_iterations: int = 4) -> list[Tensor]:
        """``camera_tokens (B, S, dim_in)`` (token 0 of the last aggregator output) -> list of ``(B, S, 9)``."""
        tokens = self.token_norm(camera_tokens)
        B, S, _ = tokens.shape
        enc = None
        out = []
        for _ in range(num_iterations):
            cond = self.empty_pose_tokens.expand(B, S, -1) if enc is None else enc.detach()
            shift, scale, gate = self.poseLN_modulation(self.embed_pose(cond)).chunk(3, dim=-1)
            x = gate * (self.adaln_norm(tokens) * (1 + scale) + shift) + tokens
            delta = self.pose_branch(self.trunk_norm(self.trunk(x)))
            enc = delta if enc is None else enc + delta
            out.append(activate_pose(enc, **self.acts))
        return out


# ----------------------------------------------------------------------------- the hooked model

class VGGT(HookedModel):
    """Aggregator + camera head behind the book's hook interface (see the module docstring).

    ``forward(views (B, S, 3, H, W) in [0, 1]) -> Prediction`` with

    * ``extrinsics``: the predicted camera-from-world poses re-expressed in view 0's predicted
      camera frame (``T_i T_0^-1``; view 0 is exactly the identity; VGGT's own world is the first
      camera already, up to its prediction error), OpenCV axes as VGGT's;
    * ``intrinsics``: VGGT's principal point ``(W/2, H/2)`` is in the pixel-corner convention, so we
      subtract 0.5 to get the book's pixel-centre convention (``cx = W/2 - 0.5``);
    * ``valid``: every camera entry finite (a FoV of exactly 0 gives an infinite focal length);
    * ``extras``: ``pose_enc (B, S, 9)`` (last iteration), ``pose_enc_iters (iters, B, S, 9)``,
      ``extrinsics_vggt`` (the raw predicted extrinsics); with ``config.dense_heads`` also
      ``depth (B, S, H, W)``, ``depth_conf``, ``world_points (B, S, H, W, 3)`` (moved to view 0's
      predicted camera frame, like ``extrinsics``) and ``world_points_conf``.
    """

    def __init__(self, config: VGGTConfig = VGGTConfig()) -> None:
        super().__init__()
        c = self.config = config
        self.aggregator = Aggregator(c.img_size, c.patch_size, c.embed_dim, c.depth, c.num_heads, c.mlp_ratio,
                                     c.num_register_tokens, c.patch_embed, c.qk_norm, c.rope_freq, c.init_values)
        self.camera_head = CameraHead(2 * c.embed_dim, c.camera_trunk_depth, c.camera_num_heads, c.mlp_ratio,
                                      init_values=c.init_values)
        if c.dense_heads:
            dpt = dict(features=c.dense_features, out_channels=c.dense_out_channels, layers=c.dense_layers)
            self.point_head = DPTHead(2 * c.embed_dim, c.patch_size, 4, "inv_log", **dpt)
            self.depth_head = DPTHead(2 * c.embed_dim, c.patch_size, 2, "exp", **dpt)
        self.layers = nn.ModuleList(LayerHooks() for _ in range(c.depth))
        self.num_layers = c.depth
        self.patch_size = c.patch_size
        self.image_size = c.img_size
        self.ignored_keys: list[str] = []
        self.setup_hooks()

    def forward(self, views: Tensor) -> Prediction:
        check_views(views, self.patch_size, "VGGT")
        H, W = views.shape[-2:]
        keep = {self.num_layers - 1} | (set(self.config.dense_layers) if self.config.dense_heads else set())
        outputs, ps = self.aggregator(views, layer_hooks=self.layers, keep=keep)
        encs = self.camera_head(outputs[-1][:, :, 0], self.config.camera_iterations)
        dense = {}
        if self.config.dense_heads:
            depth, depth_conf = self.depth_head(outputs, (H, W), ps)
            points, points_conf = self.point_head(outputs, (H, W), ps)
            dense = {"depth": depth[..., 0], "depth_conf": depth_conf, "world_points": points,
                     "world_points_conf": points_conf}
        del outputs
        raw_E, K = pose_encoding_to_extri_intri(encs[-1], (H, W))
        K = corner_to_centre_intrinsics(K)
        E = relative_to_first(raw_E)
        if "world_points" in dense:  # VGGT's world frame -> view 0's predicted camera frame, as E
            R0, t0 = raw_E[:, 0, :, :3], raw_E[:, 0, :, 3]
            dense["world_points"] = torch.einsum("bij,bshwj->bshwi", R0, dense["world_points"]) + t0[:, None, None, None]
        valid = torch.isfinite(E).flatten(1).all(1) & torch.isfinite(K).flatten(1).all(1)
        return Prediction(extrinsics=E, intrinsics=K, valid=valid, image_hw=(int(H), int(W)),
                          extras={"pose_enc": encs[-1], "pose_enc_iters": torch.stack(encs),
                                  "extrinsics_vggt": raw_E, **dense})

    def tokens_per_view(self, image_hw: tuple[int, int]) -> int:
        rows, cols = image_hw[0] // self.patch_size, image_hw[1] // self.patch_size
        return self.aggregator.patch_start_idx + rows * cols

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        """The global blocks: queries and keys are all views' tokens, ``frame * T + t``, patches from 5."""
        grid = (image_hw[0] // self.patch_size, image_hw[1] // self.patch_size)
        views = tuple(range(num_views))
        return [AttentionSite(f"aggregator.global_blocks.{i}.attn.hook_pattern", i, views, views,
                              self.tokens_per_view(image_hw), self.aggregator.patch_start_idx, grid)
                for i in range(self.num_layers)]


# ----------------------------------------------------------------------------- loading

HEAD_PREFIXES = ("depth_head.", "point_head.", "track_head.")
DOWNLOAD_HINT = ("Download the official VGGT-1B weights, the file model.pt (or model.safetensors), from the "
                 "Hugging Face model repository facebook/VGGT-1B (https://huggingface.co/facebook/VGGT-1B), put "
                 "it anywhere on this machine and pass its path, e.g. load('vggt', checkpoint='/path/model.pt') "
                 "or papermill ... -p MODEL vggt -p CHECKPOINT /path/model.pt.")


def load_vggt(checkpoint: Path | str | None = None, preset: str | None = None, **config) -> VGGT:
    """Build VGGT and load weights; the ``helpers.models.load("vggt", ...)`` entry point.

    Args:
        checkpoint: local ``model.pt`` / ``model.safetensors`` of facebook/VGGT-1B, or None for
            weights from the fixtures' deterministic rule (``N(0, 0.02^2)``, norms ``1 + N``: a
            random but reproducible model, for tests and demos).
        preset: ``"1b"`` (default with a checkpoint) or ``"tiny"`` (default without one).
        **config: :class:`VGGTConfig` fields overriding the preset.

    The aggregator and camera head (and, with ``dense_heads=True``, the depth and point heads) load
    with strict key and shape matching; the checkpoint's other heads are listed in
    ``model.ignored_keys`` (always ``track_head.*``, not implemented).
    """
    preset = preset or ("1b" if checkpoint is not None else "tiny")
    if preset not in PRESETS:
        raise ValueError(f"unknown VGGT preset {preset!r}; choose one of {list(PRESETS)}")
    known = {f.name for f in fields(VGGTConfig)}
    if set(config) - known:
        raise TypeError(f"unknown VGGT config fields {sorted(set(config) - known)}; known: {sorted(known)}")
    cfg = replace(PRESETS[preset], **config)
    if checkpoint is None:
        with torch.device("meta"):
            model = VGGT(cfg)
        model.load_state_dict(rule_state_dict(model), strict=True, assign=True)
    else:
        path = Path(checkpoint)
        sd = read_checkpoint(path, "VGGT", DOWNLOAD_HINT).state_dict  # read first: fail before building 5 GB
        with torch.device("meta"):  # no memory until the checkpoint's tensors are assigned
            model = VGGT(cfg)
        skip = ("track_head.",) + (() if cfg.dense_heads else ("depth_head.", "point_head."))
        model.ignored_keys = load_state_dict_checked(
            model, sd, path, "VGGT", ignore_prefixes=skip, hint=DOWNLOAD_HINT,
            config_hint="Check the config (preset='1b' for VGGT-1B).", assign=True)
    # the non-persistent buffers are in no state dict: create them on the CPU
    model.aggregator.register_buffer("_resnet_mean", torch.tensor(_IMAGENET_MEAN).view(1, 1, 3, 1, 1), persistent=False)
    model.aggregator.register_buffer("_resnet_std", torch.tensor(_IMAGENET_STD).view(1, 1, 3, 1, 1), persistent=False)
    leftover = [n for n, t in [*model.named_parameters(), *model.named_buffers()] if t.is_meta]
    assert not leftover, f"not loaded: {leftover[:3]}"
    if checkpoint is not None and model.ignored_keys:
        heads = sorted({k.split(".")[0] for k in model.ignored_keys})
        print(f"VGGT: loaded aggregator + camera head from {path}; ignored {len(model.ignored_keys)} tensors "
              f"of heads not built (track head: not implemented; depth/point: dense_heads=True): {', '.join(heads)}")
    return model.eval()
