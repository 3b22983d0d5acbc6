"""Attention knockout and activation patching on cross-view attention (chapter 6; study sec. 4.3, app. D).

Knockout zeroes post-softmax attention probabilities of chosen layer-head pairs (no renormalisation,
:class:`~helpers.models.hooks.Knockout`) at one of four localities, from least to most local:

===============  ===============================================================================
``whole_head``   the whole pattern of the head at the cross-view site (mask ``None``): VGGT's and
                 the organism's global attention, DUSt3R's cross-attention
``image_map``    for every source-view patch **that has a ground-truth correspondence**, all of its
                 attention to the target view's patch tokens (appendix D: "for a given layer-head
                 combination and correspondence mapping ... for a patch x in image 1 (source), we
                 set all patches in image 2 (target) to 0"). Source patches without a match, the
                 camera/register tokens and attention within the source view are left alone: for
                 the matched patches global attention becomes frame attention.
``block``        for each source patch, its corresponding target patch(es) dilated to a 5x5 block
                 on the target patch grid (appendix D says "its 5 neighbouring patches ... forming
                 a 5x5 block"; we follow the 5x5 block, i.e. a Chebyshev radius of 2)
``patch``        only the direct correspondences (the patch-level map of chapter 2)
===============  ===============================================================================

Each locality has two directions: ``"12"`` edits view-1 queries attending to view-2 keys, ``"21"``
the reverse. ``whole_head`` edits every site of the layer that covers the direction (for the
organism, VGGT and DA3 one global site, so both directions are the same edit; for DUSt3R,
decoder 1's cross-attention for "12" and decoder 2's for "21").

Patch-level masks are built from :func:`helpers.data.patch_correspondences` maps ``(P_src,
P_dst)`` (source = query view) and lifted to token space with
:meth:`~helpers.models.hooks.AttentionSite.token_mask`.

Public API
----------
``LOCALITIES``, ``DIRECTIONS``, ``HEAD_SET_ORDER``
``locality_mask(corr, locality, grid, block_size=5)`` -> bool ``(*, P_src, P_dst)``
``knockout_edits(sites, head_set, locality, direction, corr=None, block_size=5)`` -> ``list[Knockout]``
``select_head_sets(acc, n_heads, seed, n_spread=None, direction=None, subset="all", exclude_layers=())``
-> ``dict[name, list[(layer, head)]]``; ``random_head_set(acc, size, seed)``;
``random_head_draws(acc, n_draws=10, n_heads, seed)`` (many random baselines)
``views_from_samples(samples)``, ``correspondence_maps(samples, patch_size, direction)``
``pair_errors(pred, samples)`` -> ``(errors (B,), valid (B,))``
``clean_run(model, samples)``, ``corrupted_run(model, samples)`` -> :class:`CleanRun`
``knockout_effect(model, samples, head_set, locality, direction, clean=None)`` -> :class:`EffectTable`
``knockout_grid(model, samples, head_sets, ...)`` -> ``list[EffectTable]``; ``format_effects``, ``plot_effects``
``corrupt_partners(samples)``, ``corrupted_views``, ``patching_effects(model, samples, head_sets)``
-> ``list[PatchingResult]`` (``patching_effect`` for one set), ``format_patching``; ``show_localities``
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from helpers import stats
from helpers.models.hooks import AttentionSite, HookedModel, Knockout, Prediction
from helpers.data.pairs import views_from_samples
from helpers.tables import Table

LOCALITIES = ("whole_head", "image_map", "block", "patch")
DIRECTIONS = ("12", "21")
LOCALITY_TITLES = {"whole_head": "Whole heads", "image_map": "Image map", "block": "Block", "patch": "Patch"}
HEAD_SET_ORDER = ("random early", "matching (one layer)", "matching (spread)", "random late")

HeadSet = Sequence[tuple[int, int]]


def _src_dst(direction: str) -> tuple[int, int]:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS} (view 1 -> view 2 or back); got {direction!r}")
    return (0, 1) if direction == "12" else (1, 0)


# ----------------------------------------------------------------------------------------------
# Masks and edits
# ----------------------------------------------------------------------------------------------

def locality_mask(corr: Tensor, locality: str, grid: tuple[int, int], block_size: int = 5) -> Tensor:
    """Patch-level entries to zero for one locality.

    Args:
        corr: bool ``(*, P_src, P_dst)``: source patch i has a match in target patch j
            (:func:`helpers.data.patch_correspondences`), ``P_dst = grid[0] * grid[1]``.
        locality: ``"image_map"``, ``"block"`` or ``"patch"`` (``"whole_head"`` needs no mask).
        grid: ``(rows, cols)`` of the target view's patch grid (row-major patch order).
        block_size: odd side of the block around each corresponding patch (the study: 5).

    Returns:
        bool ``(*, P_src, P_dst)``. Rows of source patches without any correspondence are all False
        for every locality.
    """
    corr = torch.as_tensor(corr).bool()
    rows, cols = grid
    if corr.shape[-1] != rows * cols:
        raise ValueError(f"correspondence map {tuple(corr.shape)} has {corr.shape[-1]} target patches, "
                         f"grid {grid} has {rows * cols}")
    if locality == "patch":
        return corr.clone()
    if locality == "image_map":
        return corr.any(-1, keepdim=True).expand(corr.shape).clone()
    if locality == "block":
        if block_size % 2 != 1:
            raise ValueError(f"block_size must be odd (a block centred on the patch); got {block_size}")
        lead = corr.shape[:-1]
        img = corr.reshape(-1, 1, rows, cols).float()
        out = F.max_pool2d(img, block_size, stride=1, padding=block_size // 2) > 0
        return out.reshape(*lead, rows * cols)
    raise ValueError(f"locality must be one of {LOCALITIES[1:]} here (whole_head needs no mask); got {locality!r}")


def _group_heads(head_set: HeadSet) -> dict[int, list[int]]:
    by_layer: dict[int, list[int]] = {}
    for layer, head in head_set:
        by_layer.setdefault(int(layer), [])
        if int(head) not in by_layer[int(layer)]:
            by_layer[int(layer)].append(int(head))
    return {k: sorted(v) for k, v in sorted(by_layer.items())}


def knockout_edits(sites: Sequence[AttentionSite], head_set: HeadSet, locality: str, direction: str,
                   corr: Tensor | None = None, block_size: int = 5) -> list[Knockout]:
    """Knockout edits for ``head_set`` at ``locality`` in ``direction``.

    Args:
        sites: the model's cross-view sites (``model.attention_sites(num_views, image_hw)``).
        head_set: ``(layer, head)`` pairs; layers are the study's layer indices (``AttentionSite.layer``).
        locality: one of :data:`LOCALITIES`.
        direction: ``"12"`` (view-1 queries -> view-2 keys) or ``"21"``.
        corr: bool ``(P_src, P_dst)`` or ``(B, P_src, P_dst)`` patch correspondences in this
            direction (source = query view); not needed for ``whole_head``.

    Returns:
        one :class:`Knockout` per site of a layer in ``head_set`` that covers the direction; an empty
        list for an empty head set. Raises if a layer of the set has no such site.
    """
    src, dst = _src_dst(direction)
    if locality not in LOCALITIES:
        raise ValueError(f"locality must be one of {LOCALITIES}; got {locality!r}")
    if locality != "whole_head" and corr is None:
        raise ValueError(f"locality {locality!r} needs the patch correspondence map `corr`")
    edits: list[Knockout] = []
    for layer, heads in _group_heads(head_set).items():
        layer_sites = [s for s in sites if s.layer == layer and s.covers(src, dst)]
        if not layer_sites:
            raise ValueError(f"layer {layer} has no cross-view attention site covering view {src + 1} -> "
                             f"view {dst + 1}; layers with sites: {sorted({s.layer for s in sites})}")
        for site in layer_sites:
            if locality == "whole_head":
                edits.append(Knockout(site.name, heads, None))
                continue
            patch_mask = locality_mask(corr, locality, site.grid, block_size)
            edits.append(Knockout(site.name, heads, site.token_mask(patch_mask, src, dst)))
    return edits


# ----------------------------------------------------------------------------------------------
# Head sets
# ----------------------------------------------------------------------------------------------

def _acc_array(acc, subset: str = "all") -> tuple[np.ndarray, list[int]]:
    """``(layers, heads, 2)`` accuracy array and the layer indices it is indexed by."""
    arr = getattr(acc, "disp_acc" if subset == "displaced" else "acc", acc)
    arr = arr.detach().cpu().numpy() if isinstance(arr, Tensor) else np.asarray(arr, dtype=float)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3:
        raise ValueError(f"expected head accuracy (layers, heads, 2); got shape {arr.shape}")
    layers = getattr(acc, "layers", None)
    layers = list(range(arr.shape[0])) if layers is None else [int(x) for x in layers]
    if len(layers) != arr.shape[0]:
        raise ValueError(f"{len(layers)} layer indices for an accuracy table of {arr.shape[0]} layers")
    return arr, layers


def select_head_sets(acc, n_heads: int = 4, seed: int = 0, n_spread: int | None = None,
                     direction: str | None = None, subset: str = "all",
                     exclude_layers: Iterable[int] = ()) -> dict[str, list[tuple[int, int]]]:
    """Layer-head sets to knock out: the study's two effective kinds and its two random baselines.

    Args:
        acc: chapter 5's :class:`~helpers.experiments.attention.HeadAccuracy` (``.acc (layers, heads, 2)``,
            optional ``.layers``) or the array itself.
        n_heads: size of the one-layer set and of both random sets.
        seed: seeds the random sets.
        n_spread: size of the spread set (default ``max(2, n_heads - 1)``): the best heads of the
            model, at most one per layer ("fewer heads spread over several layers").
        direction: rank by ``"12"``, ``"21"`` or (None) the mean of both directions (NaN, a direction
            no site of the layer covers, is ignored).
        subset: ``"all"`` source patches (the study) or ``"displaced"`` ones (``acc.disp_acc``).
        exclude_layers: layers the two *matching* sets may not use (e.g. the last layer of a
            camera-token model, whose patch-query rows cannot reach the cameras).

    Returns:
        ``{"random early": ..., "matching (one layer)": ..., "matching (spread)": ..., "random late": ...}``
        (the order of :data:`HEAD_SET_ORDER`), each a sorted list of ``(layer, head)``. The random sets
        are drawn from the first / last third of the layers, without replacement, leaving out the
        heads of the two matching sets and the ``n_heads`` best heads of the model.
    """
    arr, layers = _acc_array(acc, subset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        score = np.nanmean(arr, -1) if direction is None else arr[..., DIRECTIONS.index(direction)]
    score = np.nan_to_num(score, nan=-1.0)
    excluded = np.array([layer in set(exclude_layers) for layer in layers])
    if excluded.all():
        raise ValueError(f"exclude_layers {sorted(exclude_layers)} leaves no layer to select from")
    ranked = np.where(excluded[:, None], -np.inf, score)
    n_layers, n_h = score.shape
    n_heads = min(n_heads, n_h)
    n_spread = max(2, n_heads - 1) if n_spread is None else n_spread
    n_spread = min(n_spread, n_layers)
    n_spread = min(n_spread, int((~excluded).sum()))
    order = np.argsort(-score, axis=1, kind="stable")  # best heads first, per layer
    top_sum = np.take_along_axis(ranked, order, axis=1)[:, :n_heads].sum(1)
    best = int(np.argmax(top_sum))
    one_layer = [(layers[best], int(h)) for h in order[best, :n_heads]]
    best_per_layer = ranked[np.arange(n_layers), order[:, 0]]
    spread_layers = np.argsort(-best_per_layer, kind="stable")[:n_spread]
    spread = [(layers[i], int(order[i, 0])) for i in spread_layers]

    rng = np.random.default_rng(seed)
    third = max(1, math.ceil(n_layers / 3))

    # random baselines leave out the matching sets and the model's best heads overall (which may
    # sit in an excluded layer)
    flat = np.argsort(-score, axis=None, kind="stable")[:n_heads]
    chosen = set(one_layer) | set(spread) | {(layers[i // n_h], int(i % n_h)) for i in flat}

    def draw(layer_idx: Sequence[int]) -> list[tuple[int, int]]:
        pool = [(layers[i], h) for i in layer_idx for h in range(n_h) if (layers[i], h) not in chosen]
        pick = rng.choice(len(pool), size=min(n_heads, len(pool)), replace=False)
        return sorted(pool[i] for i in pick)

    return {"random early": draw(range(third)), "matching (one layer)": sorted(one_layer),
            "matching (spread)": sorted(spread), "random late": draw(range(n_layers - third, n_layers))}


def random_head_draws(acc, n_draws: int = 10, n_heads: int = 4, seed: int = 0,
                      **select_kw) -> dict[str, list[tuple[int, int]]]:
    """``n_draws`` random baselines of :func:`select_head_sets`, alternating early and late.

    Draws 0 and 1 are ``select_head_sets(acc, n_heads, seed)``'s ``"random early"`` / ``"random late"``
    (same names); draw k >= 2 is the early (k even) or late (k odd) set of seed ``seed + k // 2``,
    named ``"random early #2"``, ``"random late #2"``, ... Many draws give the random-head effect as a
    distribution, against which one matching set is judged (:func:`helpers.verdicts.knockout_claims`
    ``random_draws``). ``select_kw``: ``n_spread``, ``direction``, ``subset``, ``exclude_layers``.
    """
    if n_draws < 1:
        raise ValueError(f"n_draws must be >= 1, got {n_draws}")
    out: dict[str, list[tuple[int, int]]] = {}
    for k in range(n_draws):
        where = "early" if k % 2 == 0 else "late"
        sets = select_head_sets(acc, n_heads, seed + k // 2, **select_kw)
        out[f"random {where}" + ("" if k < 2 else f" #{k // 2 + 1}")] = sets[f"random {where}"]
    return out


def random_head_set(acc_or_shape, size: int, seed: int) -> list[tuple[int, int]]:
    """``size`` distinct ``(layer, head)`` pairs drawn uniformly over all layers (seeded)."""
    if isinstance(acc_or_shape, tuple):
        layers, n_h = list(range(acc_or_shape[0])), acc_or_shape[1]
    else:
        arr, layers = _acc_array(acc_or_shape)
        n_h = arr.shape[1]
    pool = [(layer, h) for layer in layers for h in range(n_h)]
    pick = np.random.default_rng(seed).choice(len(pool), size=min(size, len(pool)), replace=False)
    return sorted(pool[i] for i in pick)


# ----------------------------------------------------------------------------------------------
# Running the model on pairs and scoring its cameras
# ----------------------------------------------------------------------------------------------


def _patch_size(site: AttentionSite, image_hw: tuple[int, int]) -> int:
    ph, pw = image_hw[0] // site.grid[0], image_hw[1] // site.grid[1]
    if ph != pw or ph * site.grid[0] != image_hw[0] or pw * site.grid[1] != image_hw[1]:
        raise ValueError(f"site {site.name}: grid {site.grid} does not tile image {image_hw} with square patches")
    return ph


def correspondence_maps(samples: Sequence, patch_size: int, direction: str) -> Tensor:
    """bool ``(B, P_src, P_dst)``: :func:`helpers.data.patch_correspondences` of each sample."""
    from helpers.data import patch_correspondences

    return torch.stack([torch.as_tensor(np.asarray(patch_correspondences(s, patch_size, direction=direction)))
                        .bool() for s in samples])


def pair_errors(pred: Prediction, samples: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Sampson error (px) of the F from the predicted cameras of views 1, 2 on each pair's GT matches.

    The book's score of one pair (:func:`helpers.scoring.sampson_rms`, as chapter 3): the mean
    root Sampson distance over its ground-truth correspondences (``pts1 -> pts2``), with F from
    :func:`helpers.scoring.pose_fundamental`. Returns ``(errors (B,), valid (B,))``; a pair is
    invalid where the model flags its cameras invalid (``pred.valid``; DUSt3R's failed pose
    recovery), where the predicted cameras define no F (coincident centres) or where the error is
    not finite.
    """
    from helpers.scoring import pose_fundamental, sampson_rms

    K = pred.intrinsics.detach().double().cpu().numpy()
    T = pred.extrinsics.detach().double().cpu().numpy()
    Fs = pose_fundamental(K[:, 0], T[:, 0], K[:, 1], T[:, 1])  # NaN where no F
    errs = np.full(len(samples), np.nan)
    valid = pred.valid.detach().cpu().numpy().astype(bool).copy()
    for b, s in enumerate(samples):
        if not valid[b] or not np.isfinite(Fs[b]).all() or len(s.pts1) == 0:
            valid[b] = False
            continue
        errs[b] = sampson_rms(np.asarray(s.pts1), np.asarray(s.pts2), Fs[b])
        valid[b] = bool(np.isfinite(errs[b]))
    return errs, valid


def _batches(n: int, size: int) -> Iterable[slice]:
    for i in range(0, n, size):
        yield slice(i, min(n, i + size))


def _config(s) -> str:
    meta = getattr(s, "meta", {}) or {}
    return str(meta.get("config", meta.get("camera_config", "?")))


@dataclass
class CleanRun:
    """Errors of the unedited model on ``samples`` (computed once, shared by every knockout)."""

    errors: np.ndarray
    valid: np.ndarray
    configs: list[str]
    maps: dict = field(default_factory=dict)  # (patch_size, direction) -> bool (N, P_src, P_dst), filled lazily

    def correspondence_maps(self, samples: Sequence, patch_size: int, direction: str) -> Tensor:
        """:func:`correspondence_maps` of all ``samples``, computed once per patch size and direction."""
        key = (int(patch_size), direction)
        if key not in self.maps:
            self.maps[key] = correspondence_maps(samples, patch_size, direction)
        return self.maps[key]

    @property
    def median(self) -> float:
        return float(np.median(self.errors[self.valid])) if self.valid.any() else float("nan")


@torch.no_grad()
def _run(model: HookedModel, samples: Sequence, edits_fn=None, batch_size: int = 8,
         views_fn=None) -> tuple[np.ndarray, np.ndarray]:
    device = next(model.parameters()).device
    errs, valid = [], []
    for sl in _batches(len(samples), batch_size):
        batch = samples[sl]
        views = views_from_samples(batch, device) if views_fn is None else views_fn(batch, sl).to(device)
        edits = [] if edits_fn is None else edits_fn(batch, sl, views)
        with model.intervene(*edits):
            pred = model(views)
        e, v = pair_errors(pred, batch)
        errs.append(e)
        valid.append(v)
    return np.concatenate(errs), np.concatenate(valid)


def clean_run(model: HookedModel, samples: Sequence, batch_size: int = 8) -> CleanRun:
    """Run the unedited model on ``samples`` and score its cameras."""
    errs, valid = _run(model, list(samples), batch_size=batch_size)
    return CleanRun(errs, valid, [_config(s) for s in samples])


def corrupted_run(model: HookedModel, samples: Sequence, partners: Sequence[int] | None = None,
                  batch_size: int = 8) -> CleanRun:
    """The unedited model on each pair with view 2 replaced by an unrelated view (:func:`corrupt_partners`),
    scored against the *original* pair's ground truth: how much the cameras depend on view 2 at all."""
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else list(partners)
    views = corrupted_views(samples, partners)
    errs, valid = _run(model, samples, batch_size=batch_size, views_fn=lambda batch, sl: views[sl])
    return CleanRun(errs, valid, [_config(s) for s in samples])


@dataclass
class EffectTable:
    """Per-pair Sampson errors of one knockout against the clean run.

    ``delta = intervened - clean`` (px); medians are over pairs valid in both runs (the study reports
    DUSt3R's image-map and whole-head results on valid cases only); ``failures`` counts pairs whose
    intervened cameras are invalid, ``new_failures`` those of them that were valid when clean.
    """

    head_set: str
    heads: list[tuple[int, int]]
    locality: str
    direction: str
    clean: np.ndarray
    intervened: np.ndarray
    valid_clean: np.ndarray
    valid_intervened: np.ndarray
    configs: list[str] = field(default_factory=list)

    @property
    def both_valid(self) -> np.ndarray:
        return self.valid_clean & self.valid_intervened

    @property
    def delta(self) -> np.ndarray:
        return self.intervened - self.clean

    @property
    def median_delta(self) -> float:
        ok = self.both_valid
        return float(np.median(self.delta[ok])) if ok.any() else float("nan")

    def median_delta_interval(self, n_boot: int = 1000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
        """Percentile bootstrap interval of :attr:`median_delta` over the pairs valid in both runs
        (NaN, NaN with fewer than 2 such pairs)."""
        d = self.delta[self.both_valid]
        if len(d) < 2:
            return float("nan"), float("nan")
        reps = stats.bootstrap(lambda idx: np.median(d[idx], axis=1), len(d), n_boot=n_boot, seed=seed)
        return stats.percentile_interval(reps, level)

    @property
    def median_clean(self) -> float:
        ok = self.both_valid
        return float(np.median(self.clean[ok])) if ok.any() else float("nan")

    @property
    def median_intervened(self) -> float:
        ok = self.both_valid
        return float(np.median(self.intervened[ok])) if ok.any() else float("nan")

    @property
    def failures(self) -> int:
        """Pairs whose intervened cameras are invalid (the study's failure count)."""
        return int((~self.valid_intervened).sum())

    @property
    def new_failures(self) -> int:
        """Pairs valid in the clean run and invalid after the knockout."""
        return int((self.valid_clean & ~self.valid_intervened).sum())

    def per_config(self) -> dict[str, float]:
        """Median ``delta`` per camera configuration (valid pairs)."""
        out = {}
        for c in sorted(set(self.configs)):
            ok = self.both_valid & np.array([x == c for x in self.configs])
            out[c] = float(np.median(self.delta[ok])) if ok.any() else float("nan")
        return out

    def summary(self) -> dict:
        return {"head_set": self.head_set, "locality": self.locality, "direction": self.direction,
                "n": int(len(self.clean)), "median_clean": self.median_clean,
                "median_intervened": self.median_intervened, "median_delta": self.median_delta,
                "failures": self.failures, "new_failures": self.new_failures}


def knockout_effect(model: HookedModel, samples: Sequence, head_set: HeadSet, locality: str,
                    direction: str = "12", *, clean: CleanRun | None = None, name: str = "",
                    block_size: int = 5, batch_size: int = 8) -> EffectTable:
    """Sampson error of the F from the model's cameras with ``head_set`` knocked out vs clean.

    Args:
        model: any :class:`HookedModel` with ``attention_sites``.
        samples: PairSamples (the study: the synthetic test split at 50 mm, all configurations).
        head_set: ``(layer, head)`` pairs.
        locality, direction: see :func:`knockout_edits`.
        clean: a :func:`clean_run` on the same samples (computed here if None).
        name: label of the head set in the table.

    Returns:
        :class:`EffectTable` (medians, per-configuration medians, failure count).
    """
    samples = list(samples)
    clean = clean_run(model, samples, batch_size) if clean is None else clean
    if len(clean.errors) != len(samples):
        raise ValueError(f"clean run has {len(clean.errors)} pairs, samples {len(samples)}")
    src, dst = _src_dst(direction)
    head_set = [(int(a), int(b)) for a, b in head_set]

    def edits_fn(batch, sl, views):
        if not head_set:
            return []
        hw = tuple(views.shape[-2:])
        sites = model.attention_sites(views.shape[1], hw)
        corr = None
        if locality != "whole_head":
            site = next(s for s in sites if s.covers(src, dst))
            corr = clean.correspondence_maps(samples, _patch_size(site, hw), direction)[sl]
        return knockout_edits(sites, head_set, locality, direction, corr, block_size)

    errs, valid = _run(model, samples, edits_fn, batch_size)
    return EffectTable(name, head_set, locality, direction, clean.errors, errs, clean.valid, valid,
                       clean.configs)


def knockout_grid(model: HookedModel, samples: Sequence, head_sets: Mapping[str, HeadSet],
                  localities: Sequence[str] = LOCALITIES, directions: Sequence[str] = DIRECTIONS,
                  clean: CleanRun | None = None, batch_size: int = 8) -> list[EffectTable]:
    """:func:`knockout_effect` for every head set x locality x direction.

    ``whole_head`` is run once per distinct edit: where the same site covers both directions (global
    attention) the "21" table is the "12" one relabelled rather than a second identical run.
    """
    samples = list(samples)
    clean = clean_run(model, samples, batch_size) if clean is None else clean
    views = views_from_samples(samples[:1])
    sites = model.attention_sites(views.shape[1], tuple(views.shape[-2:]))
    symmetric = all(s.covers(0, 1) and s.covers(1, 0) for s in sites)
    out = []
    for loc in localities:
        for d in directions:
            for name, hs in head_sets.items():
                if loc == "whole_head" and symmetric and d != directions[0]:
                    prev = next(t for t in out if t.head_set == name and t.locality == loc)
                    out.append(EffectTable(name, prev.heads, loc, d, prev.clean, prev.intervened,
                                           prev.valid_clean, prev.valid_intervened, prev.configs))
                    continue
                out.append(knockout_effect(model, samples, hs, loc, d, clean=clean, name=name,
                                           batch_size=batch_size))
    return out


def _fmt(x: float, digits: int = 3) -> str:
    if not np.isfinite(x):
        return "nan"
    return f"{x:.{digits}g}"


def format_effects(tables: Sequence[EffectTable], digits: int = 3, max_rows: int = 12) -> Table:
    """A table: locality, direction, head set, median clean / intervened / delta, failures (plain text
    as a ``str``, HTML in a notebook with the rows after ``max_rows`` folded)."""
    header = ["locality", "dir", "head set", "clean", "knocked", "delta", "fail"]
    rows = [[t.locality, t.direction, t.head_set, _fmt(t.median_clean, digits), _fmt(t.median_intervened, digits),
             _fmt(t.median_delta, digits), f"{t.failures}/{len(t.clean)}"] for t in tables]
    lines = [f"{'locality':<11} {'dir':<4} {'head set':<22} {'clean':>7} {'knocked':>8} {'delta':>9} {'fail':>6}"]
    for t in tables:
        lines.append(f"{t.locality:<11} {t.direction:<4} {t.head_set:<22} {_fmt(t.median_clean, digits):>7} "
                     f"{_fmt(t.median_intervened, digits):>8} {_fmt(t.median_delta, digits):>9} "
                     f"{t.failures:>3}/{len(t.clean):<2}")
    return Table(rows, header, max_rows=max_rows, text="\n".join(lines))


def plot_effects(tables: Sequence[EffectTable], title: str = "", axes=None):
    """Bar plots like the study's figure: one panel per locality, bars per head set, one colour per
    direction; the whiskers are 95 % pair-bootstrap intervals of each median increase."""
    import matplotlib.pyplot as plt

    locs = [loc for loc in LOCALITIES if any(t.locality == loc for t in tables)]
    names = [n for n in HEAD_SET_ORDER if any(t.head_set == n for t in tables)]
    names += sorted({t.head_set for t in tables} - set(names))
    dirs = [d for d in DIRECTIONS if any(t.direction == d for t in tables)]
    if axes is None:  # two panels a row: legible in the book's column
        cols = min(2, len(locs))
        rows = -(-len(locs) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.6 * rows), squeeze=False)
        for ax in axes.flat[len(locs):]:
            ax.axis("off")
        axes = list(axes.flat)
    else:
        fig = axes[0].figure
    width = 0.8 / max(1, len(dirs))
    for ax, loc in zip(axes, locs):
        for k, d in enumerate(dirs):
            vals, lo, hi = [], [], []
            for n in names:
                t = next((t for t in tables if t.locality == loc and t.direction == d and t.head_set == n), None)
                vals.append(np.nan if t is None else t.median_delta)
                a, b = (np.nan, np.nan) if t is None else t.median_delta_interval()
                lo.append(vals[-1] - a)
                hi.append(b - vals[-1])
            x = np.arange(len(names)) + (k - (len(dirs) - 1) / 2) * width
            ax.bar(x, vals, width, label=f"{d[0]}->{d[1]}")
            ax.errorbar(x, vals, yerr=np.nan_to_num([lo, hi]), fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([n.replace(" (", "\n(") for n in names], rotation=45, ha="right", fontsize=9)
        ax.set_title(LOCALITY_TITLES[loc])
    for ax in axes[::2]:
        ax.set_ylabel("median Sampson error increase (px)")
    axes[0].legend(fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_pair_scatter(tables: Sequence[EffectTable], locality: str = "whole_head", direction: str | None = None,
                      ax=None):
    """Per pair: clean against knocked-out Sampson error (px, log axes), one colour per head set, for one
    locality (and direction: default the first). Points above the diagonal got worse."""
    import matplotlib.pyplot as plt

    chosen = [t for t in tables if t.locality == locality]
    if not chosen:
        raise ValueError(f"no knockout of locality {locality!r}; have {sorted({t.locality for t in tables})}")
    direction = direction or chosen[0].direction
    chosen = [t for t in chosen if t.direction == direction]
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.5))
    lo, hi = np.inf, 0.0
    for t in chosen:
        ok = t.both_valid
        ax.scatter(t.clean[ok], t.intervened[ok], s=14, alpha=0.75, label=f"{t.head_set} (n={int(ok.sum())})")
        if ok.any():
            lo, hi = min(lo, t.clean[ok].min(), t.intervened[ok].min()), max(hi, t.clean[ok].max(), t.intervened[ok].max())
    if np.isfinite(lo) and hi > 0:
        lim = (max(lo * 0.8, 1e-3), hi * 1.25)
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set(xscale="log", yscale="log", xlim=lim, ylim=lim)
    ax.set(xlabel="clean Sampson error (px)", ylabel="after the knockout (px)",
           title=f"{LOCALITY_TITLES[locality]} knockout, {direction[0]}->{direction[1]}, per pair")
    ax.legend(fontsize=9)
    return ax


# ----------------------------------------------------------------------------------------------
# Activation patching
# ----------------------------------------------------------------------------------------------

def _scene_key(s, i: int):
    meta = getattr(s, "meta", {}) or {}
    for key in ("scene_id", "scene", "instance", "instance_id"):
        if key in meta:
            return meta[key]
    return i


def corrupt_partners(samples: Sequence) -> list[int]:
    """For each pair i, the index of the nearest later pair (cyclically) from a different scene."""
    keys = [_scene_key(s, i) for i, s in enumerate(samples)]
    n = len(samples)
    out = []
    for i in range(n):
        j = next(((i + k) % n for k in range(1, n) if keys[(i + k) % n] != keys[i]), (i + 1) % n)
        out.append(j)
    return out


def corrupted_views(samples: Sequence, partners: Sequence[int], device="cpu") -> Tensor:
    """Views of each pair with view 2 replaced by view 2 of its partner pair (an unrelated view)."""
    views = views_from_samples(samples, device)
    out = views.clone()
    out[:, 1] = views[list(partners), 1]
    return out


@dataclass
class HeadPatch:
    """Replace the pattern of ``heads`` at hook ``name`` by ``value`` ``(B, len(heads), Nq, Nk)``.

    The same edit as :class:`~helpers.models.hooks.Patch` with a ``(1, heads, 1, 1)`` head selector,
    storing only the patched heads.
    """

    name: str
    heads: Sequence[int]
    value: Tensor

    def __call__(self, pattern: Tensor, name: str) -> Tensor:
        if self.value.shape[-2:] != pattern.shape[-2:] or self.value.shape[0] != pattern.shape[0]:
            raise ValueError(f"patch value {tuple(self.value.shape)} does not fit pattern {tuple(pattern.shape)} at {name}")
        out = pattern.clone()
        out[:, list(self.heads)] = self.value.to(pattern.device, pattern.dtype)
        return out


@dataclass
class PatchingResult:
    """Clean, corrupted (view 2 unrelated) and patched (corrupted + clean patterns of ``heads``) errors.

    All three are scored against the clean pair's ground truth. ``gap_closed`` =
    (median corrupted - median patched) / (median corrupted - median clean): 1 means the patched heads
    alone restore the clean geometry, 0 that they do nothing.
    """

    head_set: str
    heads: list[tuple[int, int]]
    clean: np.ndarray
    corrupted: np.ndarray
    patched: np.ndarray
    valid: np.ndarray

    def _med(self, x: np.ndarray) -> float:
        return float(np.median(x[self.valid])) if self.valid.any() else float("nan")

    @property
    def median_clean(self) -> float:
        return self._med(self.clean)

    @property
    def median_corrupted(self) -> float:
        return self._med(self.corrupted)

    @property
    def median_patched(self) -> float:
        return self._med(self.patched)

    @property
    def gap_closed(self) -> float:
        gap = self.median_corrupted - self.median_clean
        return (self.median_corrupted - self.median_patched) / gap if gap > 0 else float("nan")

    def summary(self) -> dict:
        return {"head_set": self.head_set, "n_heads": len(self.heads), "median_clean": self.median_clean,
                "median_corrupted": self.median_corrupted, "median_patched": self.median_patched,
                "gap_closed": self.gap_closed, "n_valid": int(self.valid.sum())}


@torch.no_grad()
def patching_effects(model: HookedModel, samples: Sequence, head_sets: Mapping[str, HeadSet], *,
                     partners: Sequence[int] | None = None, batch_size: int = 8) -> list[PatchingResult]:
    """Patch the clean attention patterns of each head set into the corrupted run of each pair.

    For pair i: the clean run sees (view 1, view 2); the corrupted run (view 1, view 2 of pair
    ``partners[i]``, an unrelated scene, :func:`corrupt_partners`); the patched run is the corrupted
    run with the whole post-softmax pattern of every head of the set (at every cross-view site of its
    layer) replaced by the clean run's. The patterns carry *where* each token looks (the
    correspondences); the values still come from the unrelated view. All three are scored against
    pair i's ground truth. The clean and corrupted runs are shared by all sets (one traced clean run
    records every needed head), so each set costs one forward pass.

    Returns:
        one :class:`PatchingResult` per head set, in order.
    """
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else list(partners)
    device = next(model.parameters()).device
    sets = {n: [(int(a), int(b)) for a, b in hs] for n, hs in head_sets.items()}
    union = _group_heads([lh for hs in sets.values() for lh in hs])
    c_err, x_err, c_val, x_val = [], [], [], []
    p_err: dict[str, list] = {n: [] for n in sets}
    p_val: dict[str, list] = {n: [] for n in sets}
    for sl in _batches(len(samples), batch_size):
        batch = samples[sl]
        clean_views = views_from_samples(batch, device)
        # partner views may lie outside this batch: take them from the whole list
        bad_views = clean_views.clone()
        bad_views[:, 1] = views_from_samples([samples[partners[i]] for i in range(len(samples))[sl]], device)[:, 1]
        sites = [st for st in model.attention_sites(clean_views.shape[1], tuple(clean_views.shape[-2:]))
                 if st.layer in union]
        # keep only the needed heads' clean patterns (a full VGGT pattern is ~0.5 GB per layer)
        reduce = {st.name: (lambda x, n, h=union[st.layer]: x[:, h].detach().clone()) for st in sites}
        if sites:
            pred, trace = model.run_with_trace(clean_views, list(reduce), reduce=reduce)
        else:
            pred, trace = model(clean_views), {}
        e, v = pair_errors(pred, batch)
        c_err.append(e), c_val.append(v)
        e, v = pair_errors(model(bad_views), batch)
        x_err.append(e), x_val.append(v)
        for n, hs in sets.items():
            groups = _group_heads(hs)
            edits = []
            for st in sites:
                if st.layer in groups:
                    cols = [union[st.layer].index(h) for h in groups[st.layer]]
                    edits.append(HeadPatch(st.name, groups[st.layer], trace[st.name][:, cols]))
            with model.intervene(*edits):
                e, v = pair_errors(model(bad_views), batch)
            p_err[n].append(e), p_val[n].append(v)
    ce, xe, cv, xv = map(np.concatenate, (c_err, x_err, c_val, x_val))
    return [PatchingResult(n, sets[n], ce, xe, np.concatenate(p_err[n]), cv & xv & np.concatenate(p_val[n]))
            for n in sets]


def patching_effect(model: HookedModel, samples: Sequence, head_set: HeadSet, *, name: str = "",
                    partners: Sequence[int] | None = None, batch_size: int = 8) -> PatchingResult:
    """:func:`patching_effects` for one head set."""
    return patching_effects(model, samples, {name: head_set}, partners=partners, batch_size=batch_size)[0]


def format_patching(results: Sequence[PatchingResult], digits: int = 3) -> str:
    """A plain-text table: head set, size, median clean / corrupted / patched error, gap, gap closed."""
    lines = [f"{'head set':<28} {'heads':>5} {'clean':>7} {'corrupt':>8} {'patched':>8} {'gap px':>7} {'closed':>7}"]
    for r in results:
        lines.append(f"{r.head_set:<28} {len(r.heads):>5} {_fmt(r.median_clean, digits):>7} "
                     f"{_fmt(r.median_corrupted, digits):>8} {_fmt(r.median_patched, digits):>8} "
                     f"{_fmt(r.median_corrupted - r.median_clean, digits):>7} {_fmt(r.gap_closed, digits):>7}")
    return "\n".join(lines)


__all__ = ["LOCALITIES", "DIRECTIONS", "HEAD_SET_ORDER", "LOCALITY_TITLES", "locality_mask", "knockout_edits",
           "select_head_sets", "random_head_set", "random_head_draws", "views_from_samples", "correspondence_maps", "pair_errors",
           "CleanRun", "clean_run", "corrupted_run", "EffectTable", "knockout_effect", "knockout_grid", "format_effects",
           "plot_effects", "corrupt_partners", "corrupted_views", "HeadPatch", "PatchingResult", "patching_effect", "patching_effects",
           "format_patching", "show_localities"]


def show_localities(sample, patch_size: int, source_patch: int | None = None, direction: str = "12",
                    block_size: int = 5, axes=None):
    """Figure: one source patch and, on the target view, what each locality zeroes for it.

    ``source_patch`` defaults to the matched source patch with the most target patches nearest the
    image centre. Returns the figure.
    """
    import matplotlib.pyplot as plt

    src, dst = _src_dst(direction)
    corr = correspondence_maps([sample], patch_size, direction)[0]
    h, w = np.asarray(sample.images).shape[1:3]
    grid = (h // patch_size, w // patch_size)
    if source_patch is None:
        rc = np.stack(np.divmod(np.arange(corr.shape[0]), grid[1]), 1)
        dist = np.abs(rc - (np.array(grid) - 1) / 2).sum(1)
        matched = corr.any(1).numpy()
        if not matched.any():
            raise ValueError("this pair has no patch correspondences")
        source_patch = int(np.where(matched, dist, np.inf).argmin())
    if axes is None:
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    fig = axes[0].figure
    img = np.asarray(sample.images)
    r, c = divmod(source_patch, grid[1])
    axes[0].imshow(img[src])
    axes[0].add_patch(plt.Rectangle((c * patch_size - 0.5, r * patch_size - 0.5), patch_size, patch_size,
                                    fill=False, ec="red", lw=2))
    axes[0].set_title(f"view {src + 1}: source patch {source_patch}")
    for ax, loc in zip(axes[1:], ("image_map", "block", "patch")):
        m = locality_mask(corr, loc, grid, block_size)[source_patch].reshape(grid).float().numpy()
        ax.imshow(img[dst])
        up = np.kron(m, np.ones((patch_size, patch_size)))
        ax.imshow(np.ma.masked_where(up == 0, up), cmap="autumn", alpha=0.55, vmin=0, vmax=1)
        ax.set_title(f"view {dst + 1}: {LOCALITY_TITLES[loc]} ({int(m.sum())} keys)")
    for ax in axes:
        ax.set_xticks([]), ax.set_yticks([])
    fig.tight_layout()
    return fig
