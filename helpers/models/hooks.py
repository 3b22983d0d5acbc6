"""The hook interface every model in the book shares: the organism, VGGT, DUSt3R and DA3.

The design follows TransformerLens: identity modules (:class:`HookPoint`) sit at every activation a
chapter reads or edits, they have predictable names, one method lists them, and tracing or editing
is a plain call around a forward pass. HookPoints have no parameters or buffers, so they never
change a state dict and official checkpoints still load with strict key matching.

Conventions (stated once, used by every model)
------------------------------------------------
* Input ``views``: ``(B, S, 3, H, W)`` float in [0, 1], RGB. View 0 is the reference view.
* Output cameras (:class:`Prediction`): ``extrinsics (B, S, 3, 4)`` = ``[R | t]`` camera-from-world,
  OpenCV axes (x right, y down, z forward), world = the camera frame of view 0 up to the model's
  scale; ``intrinsics (B, S, 3, 3)`` in pixels of the input image, OpenCV pixel convention (the
  centre of the top-left pixel is (0, 0)). Each wrapper converts from its model's own convention.
* Attention patterns are post-softmax probabilities ``(B, heads, N_query, N_key)``; rows sum to 1.
  Attention scores (``hook_scores``) are the logits before that softmax, same shape.
* Knockout zeroes post-softmax probabilities and does not renormalise (as the study does).

Standard hook names (each model lists its own with :meth:`HookedModel.hook_names`)
----------------------------------------------------------------------------------
===================================  =====================  =============================================
name                                 shape                  meaning
===================================  =====================  =============================================
``layers.{i}.hook_camera_token``     (B, S, C)              camera token of every view after layer i
                                                            (camera-token models: organism, VGGT, DA3)
``layers.{i}.hook_features``         (B, S, P, C)           patch tokens of every view after layer i
``<module path>.attn.hook_pattern``  (B, heads, Nq, Nk)     post-softmax attention of one block; the
                                                            cross-view ones are listed, with their token
                                                            layout, by ``attention_sites``
``<module path>.attn.hook_scores``   (B, heads, Nq, Nk)     pre-softmax scores ``q k^T / sqrt(Dh)`` of the
                                                            same block (the softmax's logits; a hook may
                                                            replace them). Organism, VGGT and DUSt3R;
                                                            DA3's blocks (the package's own attention)
                                                            have ``hook_pattern`` only
===================================  =====================  =============================================

"Layer i" means what the study calls layer i: for VGGT one frame block followed by one global block
(24 layers), for DUSt3R one decoder block of each decoder (12), for DA3 one backbone block.
"""

from __future__ import annotations

import fnmatch
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

HookFn = Callable[[Tensor, str], "Tensor | None"]


class HookPoint(nn.Module):
    """Identity module whose output hooks may read or replace.

    A hook is ``fn(tensor, name) -> tensor | None``; returning a tensor replaces the activation.
    Hooks run in the order they were added. ``active`` is True while any hook is attached, which
    lets attention modules compute the explicit pattern only where someone asked for it.
    """

    def __init__(self) -> None:
        super().__init__()
        self.name = ""  # filled in by HookedModel.setup_hooks
        self._fns: list[HookFn] = []

    @property
    def active(self) -> bool:
        return bool(self._fns)

    def add(self, fn: HookFn) -> Callable[[], None]:
        self._fns.append(fn)
        return lambda: self._fns.remove(fn) if fn in self._fns else None

    def forward(self, x: Tensor) -> Tensor:
        for fn in list(self._fns):
            out = fn(x, self.name)
            if out is not None:
                x = out
        return x


def attention(q: Tensor, k: Tensor, v: Tensor, hook_pattern: HookPoint,
              hook_scores: HookPoint | None = None) -> Tensor:
    """Scaled dot-product attention that materialises scores and pattern only when a hook is attached.

    Args:
        q: ``(B, heads, Nq, Dh)``; k, v: ``(B, heads, Nk, Dh)``.
        hook_pattern: the block's pattern hook point (post-softmax probabilities).
        hook_scores: the block's pre-softmax score hook point, or None for a block without one.

    Returns:
        ``(B, heads, Nq, Dh)``. Without hooks this is the fused kernel; with hooks it is
        ``hook_pattern(softmax(hook_scores(q k^T / sqrt(Dh)))) @ v`` (equal to float32 tolerance,
        tested). A hook on the scores that returns a tensor edits the logits the softmax sees.
    """
    scores_hooked = hook_scores is not None and hook_scores.active
    if not hook_pattern.active and not scores_hooked:
        return F.scaled_dot_product_attention(q, k, v)
    scores = q @ k.transpose(-2, -1) * q.shape[-1] ** -0.5
    if scores_hooked:
        scores = hook_scores(scores)
    pattern = hook_pattern(scores.softmax(dim=-1))
    return pattern @ v


class LayerHooks(nn.Module):
    """The per-layer standard hook points: ``layers.{i}.hook_camera_token`` and ``.hook_features``."""

    def __init__(self) -> None:
        super().__init__()
        self.hook_camera_token = HookPoint()
        self.hook_features = HookPoint()


@dataclass(frozen=True)
class AttentionSite:
    """Where one cross-view attention pattern lives in token space.

    ``query_views`` / ``key_views`` are the views whose tokens make up the query / key axis, in
    order; each contributes ``tokens_per_view`` tokens, of which the patches start at
    ``patch_start`` and are row-major on a ``grid = (rows, cols)`` of patches. VGGT's global
    attention: query_views = key_views = (0, ..., S-1), patch_start = 5. DUSt3R's decoder-1
    cross-attention: query_views = (0,), key_views = (1,), patch_start = 0.
    """

    name: str
    layer: int
    query_views: tuple[int, ...]
    key_views: tuple[int, ...]
    tokens_per_view: int
    patch_start: int
    grid: tuple[int, int]

    @property
    def num_patches(self) -> int:
        return self.grid[0] * self.grid[1]

    def patch_tokens(self, axis: str, view: int) -> slice:
        """Token slice of ``view``'s patches on the ``"query"`` or ``"key"`` axis."""
        views = self.query_views if axis == "query" else self.key_views
        if view not in views:
            raise ValueError(f"view {view} is not on the {axis} axis of {self.name} (views {views})")
        start = views.index(view) * self.tokens_per_view + self.patch_start
        return slice(start, start + self.num_patches)

    def covers(self, src: int, dst: int) -> bool:
        return src in self.query_views and dst in self.key_views

    def patch_block(self, pattern: Tensor, src: int, dst: int) -> Tensor:
        """``(B, heads, Nq, Nk)`` -> ``(B, heads, P, P)``: attention of src-view patches to dst-view patches."""
        return pattern[..., self.patch_tokens("query", src), self.patch_tokens("key", dst)]

    def token_mask(self, patch_mask: Tensor, src: int, dst: int) -> Tensor:
        """Lift a patch-level mask ``(*, P, P)`` (src patch -> dst patch) to token space ``(*, Nq, Nk)``."""
        nq = len(self.query_views) * self.tokens_per_view
        nk = len(self.key_views) * self.tokens_per_view
        out = patch_mask.new_zeros(*patch_mask.shape[:-2], nq, nk, dtype=torch.bool)
        out[..., self.patch_tokens("query", src), self.patch_tokens("key", dst)] = patch_mask.bool()
        return out


@dataclass
class Prediction:
    """Cameras (and whatever dense outputs the model has) for a batch of view sets.

    extrinsics: ``(B, S, 3, 4)`` camera-from-world, OpenCV axes, world = view 0's camera frame.
    intrinsics: ``(B, S, 3, 3)`` pixels, OpenCV pixel-centre convention.
    valid: ``(B,)`` bool, False where the model produced no usable camera (non-finite values,
        DUSt3R pose recovery failing); chapters count these as failures, as the study does.
    extras: e.g. ``depth (B, S, H, W)``, ``world_points (B, S, H, W, 3)``, ``conf (B, S, H, W)``.
    """

    extrinsics: Tensor
    intrinsics: Tensor
    valid: Tensor
    image_hw: tuple[int, int]
    extras: dict[str, Tensor] = field(default_factory=dict)


@dataclass
class Knockout:
    """Zero post-softmax attention at one hook point (no renormalisation).

    heads: head indices to edit, or None for all heads.
    mask: bool ``(Nq, Nk)`` or ``(B, Nq, Nk)`` of entries to zero, or None for the whole head.
    """

    name: str
    heads: Sequence[int] | None = None
    mask: Tensor | None = None

    def __call__(self, pattern: Tensor, name: str) -> Tensor:
        heads = list(range(pattern.shape[1])) if self.heads is None else list(self.heads)
        if not heads:
            return pattern
        out = pattern.clone()
        sub = out[:, heads]
        if self.mask is None:
            sub = torch.zeros_like(sub)
        else:
            mask = self.mask.to(pattern.device)
            if mask.shape[-2:] != pattern.shape[-2:]:
                raise ValueError(f"knockout mask {tuple(mask.shape)} does not match pattern "
                                 f"{tuple(pattern.shape)} at {name}")
            mask = mask[:, None] if mask.dim() == 3 else mask
            sub = sub.masked_fill(mask, 0.0)
        out[:, heads] = sub
        return out


@dataclass
class Patch:
    """Activation patching: replace the activation at ``name`` by ``value`` where ``where`` is True.

    value: a tensor of the activation's shape (e.g. cached from a clean run).
    where: bool tensor broadcastable to it, or None to replace everything; e.g. for a pattern
        ``(B, heads, Nq, Nk)``, a ``(1, heads, 1, 1)`` head selector patches whole heads.
    """

    name: str
    value: Tensor
    where: Tensor | None = None

    def __call__(self, x: Tensor, name: str) -> Tensor:
        value = self.value.to(x.device, x.dtype)
        return value.clone() if self.where is None else torch.where(self.where.to(x.device), value, x)


class Trace(dict):
    """What ``run_with_trace`` recorded: hook name -> tensor (or whatever a reducer returned)."""

    def stack(self, pattern: str) -> Tensor:
        """Stack every entry whose name matches ``pattern`` (fnmatch), in layer order."""
        keys = sorted((k for k in self if fnmatch.fnmatch(k, pattern)), key=_natural_key)
        if not keys:
            raise KeyError(f"no traced hook matches {pattern!r}; traced: {sorted(self)[:6]}...")
        return torch.stack([self[k] for k in keys])


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part for part in name.split(".")]


class HookedModel(nn.Module):
    """Base class: tracing and interventions around ``forward(views) -> Prediction``.

    Subclasses build their modules, call :meth:`setup_hooks` at the end of ``__init__``, and
    implement ``forward`` and ``attention_sites``.
    """

    num_layers: int = 0
    #: patch size in pixels; image side (px) the model was trained at, which chapters render at by default
    patch_size: int = 0
    image_size: int = 0

    def setup_hooks(self) -> None:
        """Give every HookPoint its module path as name (call at the end of ``__init__``)."""
        self._hook_points = {}
        for path, module in self.named_modules():
            if isinstance(module, HookPoint):
                module.name = path
                self._hook_points[path] = module

    def hook_names(self) -> list[str]:
        """Every hook point of this model, in module order."""
        return list(self._hook_points)

    def hook_point(self, name: str) -> HookPoint:
        try:
            return self._hook_points[name]
        except KeyError:
            close = [n for n in self._hook_points if name.split(".")[-1] in n][:5]
            raise KeyError(f"{type(self).__name__} has no hook point {name!r}; similar: {close}. "
                           "model.hook_names() lists them all.") from None

    def resolve(self, names: str | Iterable[str]) -> list[str]:
        """Expand names and fnmatch patterns (``"layers.*.hook_camera_token"``) to hook names."""
        names = [names] if isinstance(names, str) else list(names)
        out: list[str] = []
        for pattern in names:
            hits = [n for n in self._hook_points if fnmatch.fnmatch(n, pattern)]
            if not hits:
                self.hook_point(pattern)  # raises with suggestions
            out += [h for h in hits if h not in out]
        return out

    @contextmanager
    def hooks(self, fns: Mapping[str, HookFn]) -> Iterator[None]:
        """Attach ``{hook name or pattern: fn}`` for the duration of the block."""
        removers = []
        try:
            for pattern, fn in fns.items():
                for name in self.resolve(pattern):
                    removers.append(self._hook_points[name].add(fn))
            yield
        finally:
            for remove in removers:
                remove()

    @contextmanager
    def intervene(self, *edits: Knockout | Patch) -> Iterator[None]:
        """Apply knockouts / patches (each names its hook point) inside the block."""
        removers = [self.hook_point(e.name).add(e) for e in edits]
        try:
            yield
        finally:
            for remove in removers:
                remove()

    @torch.no_grad()
    def run_with_trace(self, views: Tensor, names: str | Iterable[str],
                       reduce: Callable[[Tensor, str], object] | Mapping[str, Callable] | None = None,
                       ) -> tuple[Prediction, Trace]:
        """Forward pass that records the activations at ``names`` (names or fnmatch patterns).

        ``reduce(tensor, name)`` is applied inside the hook, so only its result is kept: this is
        how a chapter scores all 24 x 16 heads of full-size VGGT without holding more than one
        layer's attention. A mapping gives one reducer per pattern.
        """
        trace = Trace()

        def record(fn: Callable | None) -> HookFn:
            def hook(x: Tensor, name: str) -> None:
                trace[name] = x.detach().clone() if fn is None else fn(x, name)
            return hook

        if isinstance(reduce, Mapping):
            fns = {n: record(fn) for n, fn in reduce.items()}
            fns.update({n: record(None) for n in ([names] if isinstance(names, str) else names)
                        if n not in fns})
        else:
            fns = {n: record(reduce) for n in ([names] if isinstance(names, str) else names)}
        with self.hooks(fns):
            pred = self(views)
        return pred, trace

    def attention_sites(self, num_views: int, image_hw: tuple[int, int]) -> list[AttentionSite]:
        """The cross-view attention patterns of this model for ``num_views`` views of ``image_hw``."""
        raise NotImplementedError


def check_views(views: Tensor, patch_size: int, name: str) -> None:
    """Raise a clear error unless ``views`` is ``(B, S, 3, H, W)`` in [0, 1] with H, W multiples of ``patch_size``."""
    if views.dim() != 5 or views.shape[2] != 3:
        raise ValueError(f"{name} expects views of shape (B, S, 3, H, W); got {tuple(views.shape)}")
    h, w = views.shape[-2:]
    if h % patch_size or w % patch_size:
        raise ValueError(f"{name}: image size {h}x{w} is not a multiple of the patch size {patch_size}; "
                         f"resize or crop to e.g. {h // patch_size * patch_size}x{w // patch_size * patch_size}")
    if views.is_floating_point() and (views.min() < -1e-3 or views.max() > 1 + 1e-3):
        raise ValueError(f"{name} expects pixel values in [0, 1]; got range "
                         f"[{views.min().item():.3g}, {views.max().item():.3g}] (divide uint8 images by 255)")
