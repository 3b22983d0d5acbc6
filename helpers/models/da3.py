"""Depth Anything 3 (the ``depth-anything-3`` package) behind the book's hook interface, baukit style.

We do not re-implement DA3: :class:`DA3` holds the package's own ``DepthAnything3Net`` and adds
hook points with PyTorch forward hooks, so the computation stays the package's code.

* **Attention patterns.** Every backbone block's ``attn`` (the package's ``Attention``: q/k
  LayerNorm from ``qknorm_start``, 2D RoPE from ``rope_start``) gets a ``hook_pattern``
  :class:`~helpers.models.hooks.HookPoint`. While that hook point has a hook, a pre-forward hook
  switches the module to its own unfused path (``softmax(q k^T / sqrt(d))`` from its normed,
  rotated q and k) and a forward hook on its ``attn_drop`` (identity in eval) passes the
  post-softmax probabilities through ``hook_pattern``, which may replace them (knockout: zeroed,
  not renormalised). Without hooks the fused kernel runs, exactly as the package does.
* **Per-layer tokens.** "Layer i" is backbone block i. A forward hook on block i reshapes its
  output to ``(B, S, N, C)`` and calls ``layers.{i}.hook_camera_token`` on token 0 ``(B, S, C)``
  and ``layers.{i}.hook_features`` on the patch tokens ``(B, S, P, C)``; a replaced value is
  written back. Token 0 is DINOv2's class token before ``alt_start`` and DA3's camera token from
  block ``alt_start`` on (the package overwrites it there). ``C`` is the backbone width (384 for
  DA3-small), not the ``2C`` concatenation the camera decoder reads.
* **Views.** The reference view is always view 0 (``ref_view_strategy="first"``), so hook
  indices mean the same view (the package reorders views for S >= 3 otherwise).
* **Global blocks** are ``i >= alt_start`` with ``i`` odd (5, 7, 9, 11 for DA3-small); they attend
  over all ``S * (1 + P)`` tokens, token index ``view * (1 + P) + t``, patches from 1. DA3 gives
  every patch the same RoPE position in the global blocks (its ``pos_nodiff``), so only the
  local blocks see 2D positions.

Cameras (``Prediction``): the package's ``pose_encoding_to_extri_intri`` and ``affine_inverse``
give camera-from-world ``[R | t]`` (OpenCV axes); we re-express them in view 0's frame and
subtract 0.5 from the principal point ``(W/2, H/2)`` (pixel-corner -> pixel-centre convention).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from helpers.models._fixture_weights import rule_state_dict
from helpers.models.checkpoints import CheckpointError, load_state_dict_checked, read_checkpoint
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, LayerHooks, Prediction, check_views
from helpers.models.pose_encoding import corner_to_centre_intrinsics, relative_to_first

__all__ = ["DA3", "load_da3", "build_da3_net", "infer_da3_preset", "DA3_PRESETS", "DOWNLOAD_HINT"]

DA3_PRESETS = ("da3-small", "da3-base", "da3-large", "da3-giant")
_HF = {"da3-small": "DA3-SMALL", "da3-base": "DA3-BASE", "da3-large": "DA3-LARGE", "da3-giant": "DA3-GIANT"}
DOWNLOAD_HINT = ("Download a DA3 any-view checkpoint, the file model.safetensors, from the Hugging Face model "
                 "repository depth-anything/DA3-SMALL (or DA3-BASE, DA3-LARGE, DA3-GIANT; "
                 "https://huggingface.co/depth-anything), and pass its path together with the matching preset, "
                 "e.g. load('da3', checkpoint='/path/model.safetensors', preset='da3-small').")
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _import_da3():
    try:
        with warnings.catch_warnings():  # omegaconf's deprecation of the package's resolver registration
            warnings.simplefilter("ignore", UserWarning)
            from depth_anything_3.cfg import create_object, load_config
            from depth_anything_3.registry import MODEL_REGISTRY
            from depth_anything_3.utils.logger import LOG_LEVELS, logger
        if "DA3_LOG_LEVEL" not in os.environ:  # its INFO lines ("using MLP layer as FFN", ...) are noise here
            logger.level = LOG_LEVELS["WARN"]
    except ModuleNotFoundError as err:
        raise ModuleNotFoundError(
            f"DA3 needs the package depth-anything-3 (missing module {err.name!r}). Install it without its "
            "dependencies (they would replace CPU torch): .venv/bin/pip install --no-deps -r "
            "environment-nodeps.txt (scripts/setup_env.sh does this).") from None
    return create_object, load_config, MODEL_REGISTRY


def build_da3_net(preset: str = "da3-small", device: str | None = None) -> nn.Module:
    """The package's ``DepthAnything3Net`` for ``preset`` (its YAML config), default-initialised.

    The giant preset's Gaussian-splatting head is left out (the checkpoint's ``gs_head.*`` /
    ``gs_adapter.*`` keys are ignored when loading). ``device="meta"`` builds it without memory (to count parameters or list keys); the package's
    DINOv2 calls ``.item()`` on a ``torch.linspace`` while building, so that one runs on the CPU.
    """
    create_object, load_config, registry = _import_da3()
    if preset not in DA3_PRESETS:
        raise ValueError(f"unknown DA3 preset {preset!r}: the book needs a model with a camera decoder, "
                         f"one of {DA3_PRESETS} (the package also has {sorted(set(registry) - set(DA3_PRESETS))})")
    config = load_config(registry[preset])
    for unused in ("gs_head", "gs_adapter"):  # DA3-giant's 3D-Gaussian branch: not needed, imports `evo`
        if unused in config:
            del config[unused]
    if device != "meta":
        return create_object(config)
    linspace = torch.linspace
    torch.linspace = lambda *a, **k: linspace(*a, **{**k, "device": "cpu"})
    try:
        with torch.device("meta"):
            return create_object(config)
    finally:
        torch.linspace = linspace


class DA3(HookedModel):
    """A ``DepthAnything3Net`` with hook points (see the module docstring).

    ``forward(views (B, S, 3, H, W) in [0, 1]) -> Prediction``; ``with_depth=True`` also runs the
    package's depth head (``extras["depth"]``, ``extras["depth_conf"]``). ``extras["pose_enc"]``
    is the camera decoder's raw 9-vector ``[T, quat xyzw, fov_h, fov_w]``. Keep the weights in
    float32 and use ``torch.autocast`` for half precision, as the package's own API does (its
    camera decoder runs in float32).
    """

    patch_size = 14
    image_size = 504  # the package's default processing resolution

    def __init__(self, net: nn.Module, preset: str = "da3-small", with_depth: bool = False) -> None:
        super().__init__()
        self.net = net
        self.preset = preset
        self.with_depth = with_depth
        vit = net.backbone.pretrained
        self.num_layers = len(vit.blocks)
        self.alt_start = vit.alt_start
        self.num_register_tokens = vit.num_register_tokens
        self.layers = nn.ModuleList(LayerHooks() for _ in range(self.num_layers))
        self._views_shape: tuple[int, int] | None = None
        self._pose_enc: Tensor | None = None
        for i, block in enumerate(vit.blocks):
            block.attn.hook_pattern = HookPoint()  # no parameters: the state dict is unchanged
            block.attn.register_forward_pre_hook(_choose_attention_path)
            block.attn.attn_drop.register_forward_hook(_pattern_hook(block.attn))
            block.register_forward_hook(self._layer_hook(i))
        if net.cam_dec is None:
            raise ValueError(f"{preset} has no camera decoder; the book needs predicted cameras")
        net.cam_dec.register_forward_hook(self._remember_pose_enc)
        self.register_buffer("_mean", torch.tensor(_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(_STD).view(1, 1, 3, 1, 1), persistent=False)
        self.setup_hooks()

    def global_layers(self) -> list[int]:
        return [i for i in range(self.num_layers) if self.alt_start != -1 and i >= self.alt_start and i % 2 == 1]

    # -- hooks
    def _layer_hook(self, i: int):
        def hook(block: nn.Module, args, output: Tensor):
            h = self.layers[i]
            if not (h.hook_camera_token.active or h.hook_features.active):
                return None
            B, S = self._views_shape
            x = output.reshape(B, S, -1, output.shape[-1])
            ps = 1 + self.num_register_tokens
            cam = h.hook_camera_token(x[:, :, 0])
            feat = h.hook_features(x[:, :, ps:])
            if cam is x[:, :, 0] and feat is x[:, :, ps:]:
                return None
            x = torch.cat([cam[:, :, None], x[:, :, 1:ps], feat], dim=2)
            return x.reshape(output.shape)
        return hook

    def _remember_pose_enc(self, module, args, output):
        self._pose_enc = output

    # -- forward
    def forward(self, views: Tensor) -> Prediction:
        check_views(views, self.patch_size, "DA3")
        B, S, _, H, W = views.shape
        x = (views - self._mean.to(views)) / self._std.to(views)
        self._views_shape = (B, S)
        try:
            if self.with_depth:
                out = self.net(x, ref_view_strategy="first")
            else:  # the package's own camera path, without the depth head
                from addict import Dict
                feats, _ = self.net.backbone(x, cam_token=None, export_feat_layers=[], ref_view_strategy="first")
                with torch.autocast(device_type=x.device.type, enabled=False):  # as DepthAnything3Net.forward
                    out = self.net._process_camera_estimation(feats, H, W, Dict())
        finally:
            self._views_shape = None
        E_raw, K = out.extrinsics[..., :3, :4], corner_to_centre_intrinsics(out.intrinsics)
        E = relative_to_first(E_raw)
        valid = torch.isfinite(E).flatten(1).all(1) & torch.isfinite(K).flatten(1).all(1)
        extras = {"pose_enc": self._pose_enc, "extrinsics_da3": E_raw}
        if self.with_depth:
            extras.update(depth=out.depth, depth_conf=out.depth_conf)
        return Prediction(extrinsics=E, intrinsics=K, valid=valid, image_hw=(int(H), int(W)), extras=extras)

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        """The global blocks: all views' tokens, ``view * (1 + R + P) + t``, patches from ``1 + R``."""
        grid = (image_hw[0] // self.patch_size, image_hw[1] // self.patch_size)
        ps = 1 + self.num_register_tokens
        views = tuple(range(num_views))
        return [AttentionSite(f"net.backbone.pretrained.blocks.{i}.attn.hook_pattern", i, views, views,
                              ps + grid[0] * grid[1], ps, grid) for i in self.global_layers()]


def _choose_attention_path(attn: nn.Module, args) -> None:
    """Unfused (pattern materialised) only while someone hooks this block's pattern."""
    attn.fused_attn = not attn.hook_pattern.active


def _pattern_hook(attn: nn.Module):
    def hook(dropout: nn.Module, args, output: Tensor):
        return attn.hook_pattern(output) if attn.hook_pattern.active else None
    return hook


def _shape_signature(state: dict) -> dict[str, tuple[int, ...]]:
    """Shapes of the keys outside the ignored Gaussian-splatting branch (what tells presets apart)."""
    return {k: tuple(v.shape) for k, v in state.items() if not k.startswith(("gs_head.", "gs_adapter."))}


def infer_da3_preset(state: dict) -> str:
    """The DA3 preset whose architecture has exactly ``state``'s keys and shapes.

    Each preset is built on the meta device (no memory) and compared key by key. Raises
    :class:`CheckpointError` naming the closest preset and what differs when none fits.
    """
    found = _shape_signature(state)
    mismatch = {}
    for preset in DA3_PRESETS:
        own = _shape_signature(build_da3_net(preset, device="meta").state_dict())
        diff = [k for k in own if found.get(k) != own[k]] + [k for k in found if k not in own]
        if not diff:
            return preset
        mismatch[preset] = diff
    best = min(mismatch, key=lambda p: len(mismatch[p]))
    examples = [(k, found.get(k)) for k in mismatch[best][:3]]
    raise CheckpointError(f"the file is not a DA3 checkpoint of any preset {DA3_PRESETS}: closest is {best!r}, which differs in "
                          f"{len(mismatch[best])} tensors (key, shape in the file): {examples}. {DOWNLOAD_HINT}")


def load_da3(checkpoint: Path | str | None = None, preset: str | None = None, with_depth: bool = False) -> DA3:
    """``helpers.models.load("da3", ...)``: the package's model for ``preset`` with our hooks.

    Args:
        checkpoint: local ``model.safetensors`` (or ``.pt``) of depth-anything/DA3-SMALL (or -BASE,
            -LARGE, -GIANT), or None for the fixtures' deterministic-rule weights (random but
            reproducible).
        preset: ``"da3-small"``, ``"da3-base"``, ``"da3-large"`` or ``"da3-giant"``; None: inferred from
            the checkpoint's shapes (:func:`infer_da3_preset`), ``"da3-small"`` without one. A preset
            that does not fit the file is an error naming the preset that does.
        with_depth: also run the depth head in ``forward``.
    """
    if checkpoint is not None:
        sd = read_checkpoint(Path(checkpoint), what=f"DA3 ({preset or 'any preset'})", hint=DOWNLOAD_HINT).state_dict
        if sd and all(k.startswith("model.") for k in sd):
            sd = {k[len("model."):]: v for k, v in sd.items()}
        fits = infer_da3_preset(sd)
        if preset is not None and preset != fits:
            raise CheckpointError(f"{checkpoint} is a {fits} checkpoint, not {preset}: pass preset={fits!r} "
                                  f"(or leave it out: it is inferred from the file)")
        preset = fits
    preset = preset or "da3-small"
    net = build_da3_net(preset, device="meta")  # no memory until the weights are assigned (it has no buffers)
    if checkpoint is None:
        net.load_state_dict(rule_state_dict(net), strict=True, assign=True)
    else:
        load_state_dict_checked(net, sd, Path(checkpoint), what=f"DA3 ({preset})",
                                ignore_prefixes=("gs_head.", "gs_adapter."), hint=DOWNLOAD_HINT, assign=True)
    leftover = [n for n, t in [*net.named_parameters(), *net.named_buffers()] if t.is_meta]
    if leftover:
        raise RuntimeError(f"DA3 tensors left unloaded (a package version with new buffers?): {leftover[:3]}")
    return DA3(net.eval(), preset, with_depth).eval()
