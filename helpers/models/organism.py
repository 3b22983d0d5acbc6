"""The model organism: a tiny VGGT, trained here on the synthetic scenes, whose weights ship in the repo.

It has VGGT's shape (Wang et al. 2025) at a size a laptop CPU runs in milliseconds:

* ``aggregator.patch_embed``: a small convolutional stem (stride 16) instead of DINOv2; each view of
  ``H x W`` pixels becomes ``(H/16) x (W/16)`` patch tokens of width ``dim``.
* ``aggregator.camera_token (1, 2, 1, C)`` and ``aggregator.register_token (1, 2, R, C)``: slot 0 for
  the reference view (view 0), slot 1 for every other view, prepended to each view's patches. Token
  layout per view: ``[camera, registers x R, patches (row-major)]``, as VGGT.
* ``aggregator.frame_blocks.{i}`` / ``aggregator.global_blocks.{i}``: alternating attention. A frame
  block attends within one view; a global block attends over the tokens of all views. Blocks are
  VGGT's (pre-norm, q/k LayerNorm, 2D RoPE on patch positions, LayerScale), with the same module
  names, so the organism's state dict reads like a small VGGT's. The blocks, the 2D RoPE and the
  pose-encoding conversions *are* VGGT's code (:mod:`helpers.models.vggt`); what differs is the
  stem (no DINOv2), the width of what the camera head reads (the last global block's camera token,
  ``C``, not VGGT's frame+global concatenation ``2C``) and the heads (an MLP camera head instead
  of VGGT's iterative trunk; linear point and track heads instead of DPT).
* ``camera_head``: an MLP on each view's final camera token -> VGGT's 9-d pose encoding
  ``absT_quaR_FoV`` = ``[t (3), quaternion xyzw (4), fov_h, fov_w]`` -> extrinsics (camera-from-world,
  OpenCV axes, world = view 0's camera) and intrinsics.
* ``point_head``: a linear per-token head that unfolds to a point map of every view in the reference
  frame at 1/4 resolution (``world_points``), as VGGT's point head (DPT there).
* ``track_head``: a linear projection of the final patch tokens; the dot products between views score
  patch correspondences. It stands in for VGGT's track head and gives training a direct
  cross-view matching signal.
* ``match_head`` (config ``match_head``): a linear head on the final patch tokens that regresses, for every patch, *where* its
  surface point lands in the other view (view 0's patches -> view 1, the other views' -> view 0), in
  ``[-1, 1]`` image units (``match_xy (B, S, P, 2)``): VGGT's track head is trained with an L1 loss on
  predicted track coordinates, and this is that loss at patch resolution. It asks every patch token
  to carry its own displacement between the views, which is what relative pose is read from.
"Layer i" (the study's unit, see :mod:`helpers.models.hooks`) is frame block i followed by global
block i; ``layers.{i}.hook_camera_token`` and ``layers.{i}.hook_features`` read the tokens after it.

Load the shipped weights with ``helpers.models.load("organism")``; earlier training snapshots with
``load("organism", checkpoint="step-2000")`` (see :func:`available_checkpoints`) or a path.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import Tensor, nn

from helpers.models.checkpoints import CheckpointError, read_checkpoint, read_metadata
from helpers.models.hooks import AttentionSite, HookedModel, LayerHooks, Prediction, check_views
from helpers.models.pose_encoding import corner_to_centre_intrinsics
from helpers.models.pose_encoding import pose_encoding_to_extri_intri as _vggt_enc_to_cams
from helpers.models.rope import patch_positions
from helpers.models.vggt import Block

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
FINAL = "final"


@dataclass
class OrganismConfig:
    """Sizes of the organism. The shipped checkpoint stores its own config; these are its defaults."""

    image_size: int = 96           # nominal training resolution (any multiple of patch_size works)
    patch_size: int = 8
    dim: int = 96
    depth: int = 8                 # number of layers (frame + global block pairs)
    num_heads: int = 4
    mlp_ratio: float = 4.0
    num_register_tokens: int = 4
    rope_freq: float = 100.0
    init_values: float = 1.0       # LayerScale init (VGGT: 0.01, which stalls the camera token when training from scratch)
    point_stride: int = 4          # point map resolution = image / point_stride
    track_dim: int = 64
    stem_channels: tuple[int, int] = (32, 64)
    reference_identity: bool = True   # view 0's rotation and translation are the identity by construction
    match_head: bool = False          # a head regressing where each patch lands in the other view (see Organism)

    @classmethod
    def tiny(cls) -> "OrganismConfig":
        """A configuration for fast tests."""
        return cls(image_size=32, patch_size=16, dim=32, depth=2, num_heads=2, num_register_tokens=1,
                   track_dim=16, stem_channels=(8, 16))


# ----------------------------------------------------------------------------------------------
# Blocks: VGGT's own (helpers/models/vggt.py), at the organism's width


def make_block(cfg: OrganismConfig) -> Block:
    """VGGT's aggregator block (pre-norm, q/k LayerNorm, 2D RoPE base 100, LayerScale, eps 1e-5)."""
    return Block(cfg.dim, cfg.num_heads, mlp_ratio=cfg.mlp_ratio, init_values=cfg.init_values,
                 qk_norm=True, rope_freq=cfg.rope_freq)


class PatchEmbed(nn.Module):
    """Convolutional stem, total stride ``patch_size`` (two stride-2 3x3 convs, then a patchify conv),
    plus a learned absolute position embedding ``pos_embed (1, g*g, C)`` for the nominal
    ``g x g`` grid, bicubically interpolated to other grids (as DINOv2's, which VGGT's patch
    tokens carry). RoPE alone tells attention *relative* positions; the absolute embedding lets a
    token's value say where in the image it is, which reading a relative pose off matches needs.
    It starts at zero (so checkpoints without it load unchanged).
    """

    def __init__(self, cfg: OrganismConfig) -> None:
        super().__init__()
        c1, c2 = cfg.stem_channels
        if cfg.patch_size % 4:
            raise ValueError(f"patch_size must be a multiple of 4, got {cfg.patch_size}")
        self.conv1 = nn.Conv2d(3, c1, 3, stride=2, padding=1)
        self.conv2 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.proj = nn.Conv2d(c2, cfg.dim, cfg.patch_size // 4, stride=cfg.patch_size // 4)
        self.norm = nn.LayerNorm(cfg.dim)
        self.grid = cfg.image_size // cfg.patch_size
        self.pos_embed = nn.Parameter(torch.zeros(1, self.grid * self.grid, cfg.dim))

    def position_embedding(self, rows: int, cols: int) -> Tensor:
        if (rows, cols) == (self.grid, self.grid):
            return self.pos_embed
        g = self.pos_embed.reshape(1, self.grid, self.grid, -1).permute(0, 3, 1, 2)
        g = F.interpolate(g, size=(rows, cols), mode="bicubic", antialias=True, align_corners=False)
        return g.permute(0, 2, 3, 1).reshape(1, rows * cols, -1)

    def forward(self, images: Tensor) -> Tensor:
        x = (images - 0.5) / 0.25
        x = F.gelu(self.conv2(F.gelu(self.conv1(x))))
        x = self.proj(x)                                    # (N, C, h, w)
        rows, cols = x.shape[-2:]
        x = self.norm(x.flatten(2).transpose(1, 2))         # (N, h*w, C)
        return x + self.position_embedding(rows, cols)


class Aggregator(nn.Module):
    def __init__(self, cfg: OrganismConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.patch_embed = PatchEmbed(cfg)
        self.camera_token = nn.Parameter(torch.randn(1, 2, 1, cfg.dim) * 0.02)
        self.register_token = nn.Parameter(torch.randn(1, 2, cfg.num_register_tokens, cfg.dim) * 0.02)
        self.frame_blocks = nn.ModuleList(make_block(cfg) for _ in range(cfg.depth))
        self.global_blocks = nn.ModuleList(make_block(cfg) for _ in range(cfg.depth))
        self.patch_start_idx = 1 + cfg.num_register_tokens


def _expand_slots(token: Tensor, b: int, s: int) -> Tensor:
    """``(1, 2, n, C)`` -> ``(B, S, n, C)``: slot 0 for view 0, slot 1 for the other views."""
    first = token[:, :1].expand(b, 1, *token.shape[2:])
    rest = token[:, 1:].expand(b, s - 1, *token.shape[2:])
    return torch.cat([first, rest], dim=1)


# ----------------------------------------------------------------------------------------------
# Pose encoding (VGGT's absT_quaR_FoV), OpenCV camera-from-world


def pose_encoding_to_extri_intri(enc: Tensor, image_hw: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """``(*, 9)`` -> extrinsics ``(*, 3, 4)``, intrinsics ``(*, 3, 3)`` in the book's pixel convention.

    VGGT's conversion (:func:`helpers.models.pose_encoding.pose_encoding_to_extri_intri`), with the principal
    point moved from VGGT's ``(W/2, H/2)`` (pixel-corner origin) to ``((W-1)/2, (H-1)/2)``.
    """
    ext, K = _vggt_enc_to_cams(enc, image_hw)
    return ext, corner_to_centre_intrinsics(K)


# ----------------------------------------------------------------------------------------------
# The model


class Organism(HookedModel):
    """Tiny VGGT. ``forward(views (B, S, 3, H, W) in [0, 1]) -> Prediction``.

    ``Prediction.extras``: ``pose_enc (B, S, 9)``, ``world_points (B, S, H/4, W/4, 3)`` (reference
    frame, the training scale: the mean distance of view 0's points to its camera is 1),
    ``track_features (B, S, P, track_dim)`` (unit-norm patch descriptors of the track head).
    """

    def __init__(self, cfg: OrganismConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or OrganismConfig()
        self.num_layers = cfg.depth
        self.patch_size = cfg.patch_size
        self.aggregator = Aggregator(cfg)
        self.layers = nn.ModuleList(LayerHooks() for _ in range(cfg.depth))
        self.camera_head = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.dim), nn.GELU(),
                                         nn.Linear(cfg.dim, 9))
        r = cfg.patch_size // cfg.point_stride
        self.point_head = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, 3 * r * r))
        self.track_head = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.track_dim))
        self.track_temperature = nn.Parameter(torch.tensor(math.log(10.0)))
        if cfg.match_head:
            self.match_head = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, 2))
        self._init_weights()
        self.setup_hooks()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
        # start the camera head near the identity rotation and a 50-degree field of view; small
        # (not zero) weights, so the camera loss reaches the trunk from the first step
        last = self.camera_head[-1]
        nn.init.trunc_normal_(last.weight, std=0.002)
        with torch.no_grad():
            last.bias.copy_(torch.tensor([0, 0, 0, 0, 0, 0, 1, 0.87, 0.87]))

    @property
    def tokens_per_view(self) -> int:
        return self.aggregator.patch_start_idx  # + patches, added per image size in attention_sites

    def forward(self, views: Tensor) -> Prediction:
        check_views(views, self.patch_size, "organism")
        b, s, _, h, w = views.shape
        if s < 2:
            raise ValueError(f"organism needs at least 2 views (the reference view first); got {s}")
        agg, cfg = self.aggregator, self.cfg
        rows, cols = h // self.patch_size, w // self.patch_size
        patches = agg.patch_embed(views.reshape(b * s, 3, h, w)).reshape(b, s, rows * cols, cfg.dim)
        special = torch.cat([_expand_slots(agg.camera_token, b, s), _expand_slots(agg.register_token, b, s)], 2)
        x = torch.cat([special.to(patches.dtype), patches], dim=2)          # (B, S, T, C)
        t = x.shape[2]
        pos = patch_positions(b * s, rows, cols, agg.patch_start_idx, views.device)      # (B*S, T, 2)
        pos_global = pos.reshape(b, s * t, 2)
        for i in range(cfg.depth):
            x = agg.frame_blocks[i](x.reshape(b * s, t, cfg.dim), pos).reshape(b, s, t, cfg.dim)
            x = agg.global_blocks[i](x.reshape(b, s * t, cfg.dim), pos_global).reshape(b, s, t, cfg.dim)
            cam = self.layers[i].hook_camera_token(x[:, :, 0])
            feats = self.layers[i].hook_features(x[:, :, agg.patch_start_idx:])
            if self.layers[i].hook_camera_token.active or self.layers[i].hook_features.active:
                x = torch.cat([cam[:, :, None], x[:, :, 1:agg.patch_start_idx], feats], dim=2)
        cam, feats = x[:, :, 0], x[:, :, agg.patch_start_idx:]
        track = F.normalize(self.track_head(feats), dim=-1)
        enc = self.camera_head(cam)
        if self.cfg.reference_identity:  # world = view 0's camera: only its fields of view are predicted
            ident = enc.new_tensor([0, 0, 0, 0, 0, 0, 1.0]).expand(b, 1, 7)
            enc = torch.cat([torch.cat([ident, enc[:, :1, 7:]], -1), enc[:, 1:]], 1)
        ext, K = pose_encoding_to_extri_intri(enc, (h, w))
        r = cfg.patch_size // cfg.point_stride
        pts = self.point_head(feats).reshape(b, s, rows, cols, r, r, 3)
        pts = pts.permute(0, 1, 2, 4, 3, 5, 6).reshape(b, s, rows * r, cols * r, 3)
        valid = torch.isfinite(ext).flatten(1).all(1) & torch.isfinite(K).flatten(1).all(1)
        extras = {"pose_enc": enc, "world_points": pts, "track_features": track}
        if self.cfg.match_head:
            extras["match_xy"] = self.match_head(feats)
        return Prediction(extrinsics=ext, intrinsics=K, valid=valid, image_hw=(h, w), extras=extras)

    def track_logits(self, pred: Prediction, src: int = 0, dst: int = 1) -> Tensor:
        """``(B, P_src, P_dst)`` correspondence scores of the track head (softmax over dst patches)."""
        f = pred.extras["track_features"]
        return self.track_temperature.exp() * f[:, src] @ f[:, dst].transpose(-1, -2)

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        """One site per global block (``aggregator.global_blocks.{i}.attn.hook_pattern``)."""
        grid = (image_hw[0] // self.patch_size, image_hw[1] // self.patch_size)
        tpv = self.aggregator.patch_start_idx + grid[0] * grid[1]
        views = tuple(range(num_views))
        return [AttentionSite(f"aggregator.global_blocks.{i}.attn.hook_pattern", i, views, views, tpv,
                              self.aggregator.patch_start_idx, grid) for i in range(self.num_layers)]

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


# ----------------------------------------------------------------------------------------------
# Checkpoints: safetensors with the config in the metadata


def save_checkpoint(model: Organism, path: str | Path, meta: dict | None = None, half: bool = True) -> Path:
    """Write ``model``'s weights (fp16 unless ``half=False``) and config to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: (v.half() if half and v.is_floating_point() else v).contiguous()
             for k, v in model.state_dict().items()}
    metadata = {"format": "organism-v1", "config": json.dumps(asdict(model.cfg))}
    metadata.update({k: json.dumps(v) for k, v in (meta or {}).items()})
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(state, str(tmp), metadata=metadata)
    tmp.replace(path)
    return path


def available_checkpoints(weights_dir: str | Path = WEIGHTS_DIR) -> dict[str, Path]:
    """Shipped snapshots by name, in training order: ``{"init": ..., "step-1500": ..., "final": ...}``."""
    def order(p: Path):
        name = p.stem[len("organism_"):]
        if name == "init":
            return (0, 0)
        if name.startswith("step-") and name[5:].isdigit():
            return (1, int(name[5:]))
        return (2, 0) if name == FINAL else (1, float("inf"))

    return {p.stem[len("organism_"):]: p for p in sorted(Path(weights_dir).glob("organism_*.safetensors"), key=order)}


def resolve_checkpoint(checkpoint: str | Path | None, weights_dir: str | Path = WEIGHTS_DIR) -> Path:
    """``None`` -> the shipped final checkpoint; a snapshot name (``"step-2000"``) -> its file; else a path."""
    if checkpoint is None:
        checkpoint = FINAL
    p = Path(checkpoint)
    if p.is_file():
        return p
    name = str(checkpoint)
    shipped = available_checkpoints(weights_dir)
    if name in shipped:
        return shipped[name]
    if p.suffix or p.parent != Path("."):
        raise FileNotFoundError(
            f"organism checkpoint {p} does not exist. The shipped ones are {sorted(shipped)} in {weights_dir}; "
            "train your own with `python data_scripts/train_organism.py --help`.")
    raise FileNotFoundError(
        f"no shipped organism snapshot named {name!r} in {weights_dir}; available: {sorted(shipped) or 'none'}. "
        "A fresh clone has them under helpers/weights/ (git lfs is not used); "
        "or pass the path of a checkpoint written by data_scripts/train_organism.py.")


REEXPORT_HINT = "Re-copy it from the repository (helpers/weights/) or re-export it with data_scripts/train_organism.py."


def read_organism_checkpoint(path: str | Path) -> tuple[dict[str, Tensor], dict[str, str]]:
    """State dict (float32) and metadata (config, training step, ...) of an organism safetensors file.

    Read with :func:`helpers.models.checkpoints.read_checkpoint` (its errors); a file without the
    organism's metadata format is a :class:`~helpers.models.checkpoints.CheckpointError` too.
    """
    ckpt = read_checkpoint(path, "organism", REEXPORT_HINT)
    _check_organism_format(path, ckpt.metadata)
    return {k: v.float() for k, v in ckpt.state_dict.items()}, ckpt.metadata


def read_organism_metadata(path: str | Path) -> dict[str, str]:
    """``read_organism_checkpoint(path)[1]`` (config, training step, ...) without reading the tensors.

    Only the safetensors header is read (:func:`helpers.models.checkpoints.read_metadata`); the same errors.
    """
    meta = read_metadata(path, "organism", REEXPORT_HINT)
    _check_organism_format(path, meta)
    return meta


def _check_organism_format(path: str | Path, meta: dict[str, str]) -> None:
    if meta.get("format") != "organism-v1":
        raise CheckpointError(f"{path} is not an organism checkpoint (metadata format "
                              f"{meta.get('format')!r}). {REEXPORT_HINT}")


def load_organism(checkpoint: str | Path | None = None, *, pretrained: bool = True, **config) -> Organism:
    """Build the organism and load a checkpoint.

    Args:
        checkpoint: None for the shipped final checkpoint; a shipped snapshot name such as
            ``"step-2000"`` or ``"init"`` (the untrained weights, same seed); or a file path.
        pretrained: False builds a randomly initialised model (``config`` overrides the defaults).
        config: :class:`OrganismConfig` fields, only with ``pretrained=False``.
    """
    if not pretrained:
        return Organism(OrganismConfig(**config)).eval()
    if config:
        raise TypeError(f"load_organism: config overrides {sorted(config)} need pretrained=False; "
                        "a checkpoint carries its own config")
    path = resolve_checkpoint(checkpoint)
    state, meta = read_organism_checkpoint(path)
    cfg_dict = json.loads(meta["config"])
    cfg_dict["stem_channels"] = tuple(cfg_dict["stem_channels"])
    cfg_dict.setdefault("match_head", any(k.startswith("match_head.") for k in state))
    model = Organism(OrganismConfig(**cfg_dict))
    if "aggregator.patch_embed.pos_embed" not in state:  # checkpoints from before the position embedding
        state["aggregator.patch_embed.pos_embed"] = torch.zeros_like(model.aggregator.patch_embed.pos_embed)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"{path} does not match the organism architecture: missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]}")
    model.checkpoint_path = path
    model.checkpoint_meta = {k: json.loads(v) for k, v in meta.items() if k not in ("format",)}
    return model.eval()
