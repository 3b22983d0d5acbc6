"""Attention knockout on cross-view attention (chapter 6; study sec. 4.3, app. D).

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

Every run is scored by :mod:`helpers.scoring` (:func:`~helpers.scoring.score_run`: the F from the
predicted cameras, mean root Sampson distance per pair, its failure rule); the figures are in
:mod:`helpers.viz.knockout`. Directions are :data:`helpers.data.pairs.DIRECTIONS`. Activation patching
(view 2 replaced by an unrelated view, clean patterns pasted back) is :mod:`helpers.experiments.patching`.

Public API
----------
``LOCALITIES``, ``LOCALITY_TITLES``, ``HEAD_SET_ORDER``, ``group_heads(head_set)``
``locality_mask(corr, locality, grid, block_size=5)`` -> bool ``(*, P_src, P_dst)``
``knockout_edits(sites, head_set, locality, direction, corr=None, block_size=5)`` -> ``list[Knockout]``
``select_head_sets(acc, n_heads, seed, n_spread=None, direction=None, subset="all", exclude_layers=())``
-> ``dict[name, list[(layer, head)]]``; ``random_head_set(acc, size, seed)``;
``random_head_draws(acc, n_draws=10, n_heads, seed)`` (many random baselines)
``correspondence_maps(samples, patch_size, direction)``
``clean_run(model, samples)`` -> :class:`CleanRun` (a :class:`helpers.scoring.PairScores`)
``knockout_effect(model, samples, head_set, locality, direction, clean=None)`` -> :class:`EffectTable`
``knockout_grid(model, samples, head_sets, ...)`` -> ``list[EffectTable]``; ``format_effects``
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
from helpers.data.pairs import DIRECTIONS, direction_views, patch_correspondences, views_from_samples
from helpers.models import patch_geometry
from helpers.models.hooks import AttentionSite, HookedModel, Knockout
from helpers.scoring import PairScores, score_run
from helpers.tables import Table

LOCALITIES = ("whole_head", "image_map", "block", "patch")
LOCALITY_TITLES = {"whole_head": "Whole heads", "image_map": "Image map", "block": "Block", "patch": "Patch"}
HEAD_SET_ORDER = ("random early", "matching (one layer)", "matching (spread)", "random late")

HeadSet = Sequence[tuple[int, int]]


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


def group_heads(head_set: HeadSet) -> dict[int, list[int]]:
    """``{layer: sorted distinct heads}`` of ``(layer, head)`` pairs, layers in increasing order."""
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
    src, dst = direction_views(direction)
    if locality not in LOCALITIES:
        raise ValueError(f"locality must be one of {LOCALITIES}; got {locality!r}")
    if locality != "whole_head" and corr is None:
        raise ValueError(f"locality {locality!r} needs the patch correspondence map `corr`")
    edits: list[Knockout] = []
    for layer, heads in group_heads(head_set).items():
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
# Running the model on pairs (scored by helpers.scoring)
# ----------------------------------------------------------------------------------------------


def correspondence_maps(samples: Sequence, patch_size: int, direction: str) -> Tensor:
    """bool ``(B, P_src, P_dst)``: :func:`helpers.data.patch_correspondences` of each sample."""
    return torch.stack([torch.as_tensor(np.asarray(patch_correspondences(s, patch_size, direction=direction)))
                        .bool() for s in samples])


@dataclass
class CleanRun(PairScores):
    """:class:`helpers.scoring.PairScores` of the unedited model on ``samples`` (computed once, shared by
    every knockout), with the patch correspondence maps of the pairs, filled lazily."""

    maps: dict = field(default_factory=dict)  # (patch_size, direction) -> bool (N, P_src, P_dst)

    def correspondence_maps(self, samples: Sequence, patch_size: int, direction: str) -> Tensor:
        """:func:`correspondence_maps` of all ``samples``, computed once per patch size and direction."""
        key = (int(patch_size), direction)
        if key not in self.maps:
            self.maps[key] = correspondence_maps(samples, patch_size, direction)
        return self.maps[key]


def clean_run(model: HookedModel, samples: Sequence, batch_size: int = 8) -> CleanRun:
    """Run the unedited model on ``samples`` and score its cameras (:func:`helpers.scoring.score_run`)."""
    return CleanRun(**vars(score_run(model, list(samples), batch_size=batch_size)))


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
    head_set = [(int(a), int(b)) for a, b in head_set]

    def edits_fn(sl, views):
        if not head_set:
            return []
        hw = tuple(views.shape[-2:])
        sites = model.attention_sites(views.shape[1], hw)
        corr = None
        if locality != "whole_head":
            corr = clean.correspondence_maps(samples, patch_geometry(model, hw)[0], direction)[sl]
        return knockout_edits(sites, head_set, locality, direction, corr, block_size)

    run = score_run(model, samples, edits_fn, batch_size=batch_size)
    return EffectTable(name, head_set, locality, direction, clean.errors, run.errors, clean.valid, run.valid,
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


def format_value(x: float, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits (``"nan"`` when not finite): the knockout and patching tables."""
    return f"{x:.{digits}g}" if np.isfinite(x) else "nan"


def format_effects(tables: Sequence[EffectTable], digits: int = 3, max_rows: int = 12) -> Table:
    """A table: locality, direction, head set, median clean / intervened / delta, failures (plain text
    as a ``str``, HTML in a notebook with the rows after ``max_rows`` folded)."""
    header = ["locality", "dir", "head set", "clean", "knocked", "delta", "fail"]
    rows = [[t.locality, t.direction, t.head_set, format_value(t.median_clean, digits),
             format_value(t.median_intervened, digits), format_value(t.median_delta, digits),
             f"{t.failures}/{len(t.clean)}"] for t in tables]
    lines = [f"{'locality':<11} {'dir':<4} {'head set':<22} {'clean':>7} {'knocked':>8} {'delta':>9} {'fail':>6}"]
    for t in tables:
        lines.append(f"{t.locality:<11} {t.direction:<4} {t.head_set:<22} {format_value(t.median_clean, digits):>7} "
                     f"{format_value(t.median_intervened, digits):>8} {format_value(t.median_delta, digits):>9} "
                     f"{t.failures:>3}/{len(t.clean):<2}")
    return Table(rows, header, max_rows=max_rows, text="\n".join(lines))


__all__ = ["LOCALITIES", "HEAD_SET_ORDER", "LOCALITY_TITLES", "group_heads", "locality_mask", "knockout_edits",
           "select_head_sets", "random_head_set", "random_head_draws", "correspondence_maps", "CleanRun", "clean_run",
           "EffectTable", "knockout_effect", "knockout_grid", "format_value", "format_effects"]
