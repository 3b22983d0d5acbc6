"""DUSt3R (Wang et al., CVPR 2024), checkpoint-compatible and hookable.

DUSt3R takes a *pair* of images and predicts, for every pixel of both, a 3D point expressed in the
camera frame of view 1 (a "pointmap") and a confidence. There are no cameras in its output: the book
recovers them from the pointmaps (:func:`helpers.models.pointmap_cameras.recover_pair_cameras`), as
DUSt3R's own pair viewer does. The network, its hooks and its loader are here; the self-attention,
MLP and encoder block are VGGT's (:mod:`helpers.models.vggt`, without LayerScale and q/k norm), the
2D RoPE and token positions are :mod:`helpers.models.rope` (the same maths as VGGT's), the file is
read by :func:`helpers.models.checkpoints.read_checkpoint`.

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
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
from torch import Tensor, nn

from helpers.models._fixture_weights import rule_state_dict
from helpers.models.checkpoints import CheckpointError, read_checkpoint
from helpers.models.dust3r_heads import DPT, LinearHead, postprocess
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, Prediction, attention, check_views
from helpers.models.pointmap_cameras import recover_pair_cameras
from helpers.models.rope import patch_positions, rope_2d
from helpers.models.vggt import Attention, Block, Mlp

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

def _heads(t: Tensor, n: int) -> Tensor:  # (B, N, C) -> (B, n, N, C/n)
    return t.unflatten(-1, (n, -1)).transpose(1, 2)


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
        q = rope_2d(_heads(self.projq(x), n), qpos, self.rope_freq)
        k = rope_2d(_heads(self.projk(y), n), kpos, self.rope_freq)
        out = attention(q, k, _heads(self.projv(y), n), self.hook_pattern, self.hook_scores)
        return self.proj(out.transpose(1, 2).flatten(2))


class DecoderBlock(nn.Module):
    """Decoder block: self-attention, cross-attention to the other view (``norm_y`` on it), MLP."""

    def __init__(self, dim: int, num_heads: int, cfg: DUSt3RConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=cfg.norm_eps)
        self.attn = Attention(dim, num_heads, rope_freq=cfg.rope_freq)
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
        return x.flatten(2).transpose(1, 2), patch_positions(img.shape[0], h, w, 0, img.device)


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
        # VGGT's pre-norm block without LayerScale and q/k norm (Identity: no keys), RoPE on q and k
        self.enc_blocks = nn.ModuleList(Block(cfg.enc_embed_dim, cfg.enc_num_heads, cfg.mlp_ratio, init_values=None,
                                              rope_freq=cfg.rope_freq, norm_eps=cfg.norm_eps)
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
        hw = tuple(img1.shape[-2:])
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


_EXPECTED = "Expected an official DUSt3R checkpoint (.pth holding {'model': state_dict, 'args': ...}, or .safetensors)."


def read_dust3r_checkpoint(path: Path) -> tuple[dict, dict]:
    """``(state_dict, args)`` of an official ``.pth`` ({'model', 'args'}) or a ``.safetensors`` file.

    Read by :func:`helpers.models.checkpoints.read_checkpoint` (``torch.load(weights_only=True)``:
    the official files pickle ``args`` as an ``argparse.Namespace`` of plain strings and numbers,
    the one extra class allowed); ``args`` are the keyword arguments of its model string
    (:func:`_parse_args_string`), ``{}`` without one.
    """
    ckpt = read_checkpoint(path, "DUSt3R", f"{_EXPECTED} {DOWNLOAD_HINT}", allowed_globals=[argparse.Namespace])
    sd, args = ckpt.state_dict, {}
    model_str = getattr(ckpt.extras.get("args"), "model", None)
    if isinstance(model_str, str):
        try:
            args = _parse_args_string(model_str)
        except (SyntaxError, ValueError):
            args = {}
    missing = [k for k in _REQUIRED if k not in sd]
    if missing:
        found = ", ".join(list(sd)[:3])
        looks = " (it looks like a VGGT checkpoint)" if any(k.startswith("aggregator.") for k in sd) else ""
        raise CheckpointError(f"{path} is not a DUSt3R checkpoint{looks}: keys {missing} are missing "
                              f"(found e.g. {found}). {_EXPECTED} {DOWNLOAD_HINT}")
    return sd, args


def load_dust3r(checkpoint: Path | None = None, config: str | DUSt3RConfig | None = None,
                device: str | torch.device = "cpu", **options) -> DUSt3R:
    """Build DUSt3R and load ``checkpoint`` (strict key matching); the registry's ``load("dust3r")``.

    Args:
        checkpoint: official ``.pth`` or ``.safetensors``; None fills ``config`` with the fixtures'
            deterministic weights (:func:`helpers.models._fixture_weights.rule_state_dict`, aliases
            shared: reproducible random weights for tests and demos; its pointmaps mean nothing), or
            leaves them empty on the meta device.
        config: a name of :data:`CONFIGS` or a :class:`DUSt3RConfig`; default: read from the
            checkpoint (its args string and key layout), else ``"tiny_linear"``.
        device: where to put the model (``"meta"`` builds it without memory).
        options: keyword arguments of :func:`recover_pair_cameras` used by ``forward``
            (``min_conf``, ``min_inlier_ratio``, ...), or fields of :class:`DUSt3RConfig` overriding it.
    """
    fields = set(DUSt3RConfig.__dataclass_fields__)
    overrides = {k: options.pop(k) for k in list(options) if k in fields}
    cfg = CONFIGS[config] if isinstance(config, str) else config
    sd, args = (None, {}) if checkpoint is None else read_dust3r_checkpoint(Path(checkpoint))
    if cfg is None:
        cfg = CONFIGS["tiny_linear"] if sd is None else config_from_state_dict(sd, args)
    cfg = replace(cfg, **overrides)
    with torch.device(device):
        model = DUSt3R(cfg, **options)
    if sd is None and torch.device(device).type != "meta":
        sd = rule_state_dict(model, share_aliases=True)
    if sd is not None:
        try:
            model.load_state_dict(sd, strict=True)
        except RuntimeError as err:
            raise ValueError(f"DUSt3R checkpoint {checkpoint} does not match the architecture "
                             f"{asdict(cfg)}: {str(err)[:600]}. {DOWNLOAD_HINT}") from err
    return model.eval()


__all__ = ["CONFIGS", "DUSt3R", "DUSt3RConfig", "config_from_state_dict", "load_dust3r", "read_dust3r_checkpoint"]
