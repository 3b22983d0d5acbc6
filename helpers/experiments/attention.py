"""Attention as correspondence (chapter 5; the study's section 4.2 and appendix C).

Three ways to ask whether a two-view transformer matches patches across views:

* **QK (attention) matching** -- :func:`qk_hits`, :func:`correspondence_reducer`,
  :func:`attention_accuracy`. For every source patch of view 1 that has a visible ground-truth
  match, take the view-2 patch that receives the highest post-softmax attention; it is a *hit* if
  it is *any* of the view-2 patches containing the match (discretisation can split one patch's
  points over several target patches; the patch-level map of :func:`helpers.data.patch_correspondences`).
  Forward is view 1 -> view 2 (``"12"``), reverse view 2 -> view 1 (``"21"``). The score is computed
  inside the attention hook, one layer at a time, so full-size VGGT (a ~0.5 GB pattern per layer for
  two 518 px views) never holds more than one layer's attention.
* **Feature-similarity matching** -- :func:`feature_accuracy`: the cosine nearest neighbour of each
  patch feature (``layers.{i}.hook_features``) among the other view's patches is a hit if it lies
  within ``radius = 3`` patches of a ground-truth match. Distance on the patch grid is
  **Chebyshev** (``max(|drow|, |dcol|)``, a 7x7 block around each target) by default;
  ``metric="euclidean"`` uses ``sqrt(drow^2 + dcol^2) <= radius`` instead.
* **Semantic matching** -- the same rules on keypoint pairs between two *instances* of a
  category (:class:`SemanticPair`): SPair-71k through :mod:`helpers.data.real.spair`, or synthetic
  pairs built here by :func:`synthetic_semantic_pairs`.

Chance levels are exact: a uniformly random target patch hits source ``i`` with probability
``n_i / P_dst``, where ``n_i`` is the number of valid targets (``1 / P_dst`` for a single target;
for the feature rule ``n_i`` counts the patches within the radius of any target); the chance level
of a set of sources is the mean of these. :func:`random_weights_like` gives the random-weights
control (the same architecture, re-initialised).

Directions, shapes and the "displaced" subset
---------------------------------------------
``patch_map`` is bool ``(*, P_src, P_dst)``: ``patch_map[i, j]`` is True when source patch ``i``
contains a point whose match falls in target patch ``j``. Both views share the patch grid
``(rows, cols)`` (row-major, as :class:`helpers.models.hooks.AttentionSite`). A source patch is
*displaced* when every valid target is at least ``displaced_min = 2`` patches (Chebyshev) from the
source's own grid position: there the trivial "same patch position" guess (also reported, as a
baseline) cannot hit, so a head that scores there really follows the geometry.
"""

from __future__ import annotations

import copy
import math
import os
import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from helpers.data.pairs import views_from_samples
from helpers.models import random_weights_like  # noqa: F401  (the random-weights control; lives with the models)

#: direction name -> (source view, target view)
DIRECTIONS: dict[str, tuple[int, int]] = {"12": (0, 1), "21": (1, 0)}
DIRECTION_LABELS = {"12": "F (1→2)", "21": "R (2→1)"}


# ----------------------------------------------------------------------------------------------
# patch-grid geometry
# ----------------------------------------------------------------------------------------------

def grid_coords(grid: tuple[int, int], device=None) -> Tensor:
    """``(rows * cols, 2)`` long: (row, col) of every patch, row-major."""
    rows, cols = grid
    r, c = torch.meshgrid(torch.arange(rows, device=device), torch.arange(cols, device=device),
                          indexing="ij")
    return torch.stack([r.reshape(-1), c.reshape(-1)], dim=-1)


def grid_distance(grid: tuple[int, int], metric: str = "chebyshev", device=None) -> Tensor:
    """``(P, P)`` float distance between patch positions on ``grid`` ("chebyshev" or "euclidean")."""
    xy = grid_coords(grid, device).float()
    d = xy[:, None, :] - xy[None, :, :]
    if metric == "chebyshev":
        return d.abs().amax(-1)
    if metric == "euclidean":
        return d.norm(dim=-1)
    raise ValueError(f"metric must be 'chebyshev' or 'euclidean'; got {metric!r}")


def dilate_patch_map(patch_map: Tensor, grid: tuple[int, int], radius: float,
                     metric: str = "chebyshev") -> Tensor:
    """Targets within ``radius`` of any valid target: bool ``(*, P_src, P_dst)``.

    ``radius = 0`` returns the map itself. The feature-matching rule "nearest neighbour within 3
    patches of the match" is the argmax-hit rule of :func:`qk_hits` on ``dilate_patch_map(m, grid, 3)``.
    """
    patch_map = patch_map.bool()
    if radius <= 0:
        return patch_map
    near = (grid_distance(grid, metric, patch_map.device) <= radius + 1e-6).float()  # (P_dst, P_dst)
    return (patch_map.float() @ near) > 0


def displaced_sources(patch_map: Tensor, grid: tuple[int, int], min_distance: int = 2) -> Tensor:
    """Bool ``(*, P_src)``: sources with a valid target whose every target is ``>= min_distance``
    patches (Chebyshev) from the source's own position. Needs the same grid in both views."""
    p_src, p_dst = patch_map.shape[-2:]
    if p_src != p_dst or p_src != grid[0] * grid[1]:
        raise ValueError(f"displaced_sources needs one grid {grid} for both views; got a map of "
                         f"{p_src} x {p_dst} patches")
    dist = grid_distance(grid, "chebyshev", patch_map.device)
    masked = torch.where(patch_map.bool(), dist, torch.full_like(dist, math.inf))
    return (masked.amin(-1) >= min_distance) & patch_map.bool().any(-1)


# ----------------------------------------------------------------------------------------------
# the hit rule, chance, baselines
# ----------------------------------------------------------------------------------------------

def _align(block: Tensor, patch_map: Tensor) -> Tensor:
    """Broadcast ``patch_map (*, P_src, P_dst)`` against ``block (*, heads, P_src, P_dst)``."""
    if block.shape[-2:] != patch_map.shape[-2:]:
        raise ValueError(f"attention block {tuple(block.shape)} and patch map "
                         f"{tuple(patch_map.shape)} disagree on (P_src, P_dst)")
    if patch_map.dim() == block.dim() - 1:
        patch_map = patch_map.unsqueeze(-3)  # head axis
    elif patch_map.dim() != block.dim():
        raise ValueError(f"patch map {tuple(patch_map.shape)} must be (P_src, P_dst) or have the "
                         f"leading dims of block {tuple(block.shape)} without its head axis")
    if patch_map.dim() == 3 and block.dim() == 4:
        patch_map = patch_map.unsqueeze(0)
    return patch_map.bool()


def qk_hits(block: Tensor, patch_map: Tensor, sources: Tensor | None = None) -> Tensor:
    """Hit counts of the argmax rule per head.

    Args:
        block: attention (or similarity) ``(B, heads, P_src, P_dst)`` or ``(heads, P_src, P_dst)``:
            row ``i`` is how source patch ``i`` attends over the target view's patches (e.g.
            :meth:`AttentionSite.patch_block`).
        patch_map: bool ``(B, P_src, P_dst)`` or ``(P_src, P_dst)`` (shared by the batch): the
            valid target patches of each source patch.
        sources: optional bool ``(B, P_src)`` / ``(P_src,)`` restricting the sources scored
            (e.g. :func:`displaced_sources`).

    Returns:
        long ``(B, heads)`` (or ``(heads,)``): over the source patches with >= 1 valid target (and
        in ``sources``), how many send their highest attention to *any* valid target. Ties go to the
        lowest target index (``torch.argmax``). Divide by :func:`num_sources` for the accuracy.
    """
    m = _align(block, patch_map)
    best = block.argmax(dim=-1)  # (..., heads, P_src)
    m = m.expand(*best.shape, m.shape[-1])
    hit = m.gather(-1, best.unsqueeze(-1)).squeeze(-1)  # (..., heads, P_src)
    valid = m.any(-1)
    if sources is not None:
        s = sources.bool()
        valid = valid & (s.unsqueeze(-2) if s.dim() == m.dim() - 2 else s)
    return (hit & valid).sum(-1)


def num_sources(patch_map: Tensor, sources: Tensor | None = None) -> Tensor:
    """Number of source patches with >= 1 valid target: long ``(B,)`` or ``()``."""
    valid = patch_map.bool().any(-1)
    if sources is not None:
        valid = valid & sources.bool()
    return valid.sum(-1)


def expected_random_hits(patch_map: Tensor, sources: Tensor | None = None) -> Tensor:
    """Expected hits of a uniformly random target patch: ``sum_i n_i / P_dst`` over valid sources.

    ``n_i`` = number of valid targets of source ``i``; with one target each this is
    ``num_sources / P_dst``. Float ``(B,)`` or ``()``.
    """
    m = patch_map.bool()
    n = m.sum(-1).float()
    if sources is not None:
        n = n * sources.bool()
    return n.sum(-1) / m.shape[-1]


def chance_level(patch_map: Tensor, sources: Tensor | None = None) -> float:
    """Chance accuracy of the argmax rule: mean over valid sources of ``n_i / P_dst``.

    ``1 / P_dst`` when each source has exactly one valid target; pass a dilated map
    (:func:`dilate_patch_map`) for the feature rule's chance.
    """
    total = num_sources(patch_map, sources).sum().item()
    return float(expected_random_hits(patch_map, sources).sum().item() / total) if total else math.nan


def same_position_hits(patch_map: Tensor, sources: Tensor | None = None) -> Tensor:
    """Hits of the trivial guess "target = the source's own patch index" (same grid): ``(B,)``."""
    m = patch_map.bool()
    eye = torch.eye(m.shape[-1], dtype=torch.bool, device=m.device)
    hit = (m & eye).any(-1)
    if sources is not None:
        hit = hit & sources.bool()
    return hit.sum(-1)


# ----------------------------------------------------------------------------------------------
# reducers: scores computed inside the hooks
# ----------------------------------------------------------------------------------------------

def correspondence_reducer(sites: Sequence, patch_maps: Mapping[str, Tensor],
                           displaced_min: int = 2) -> Callable[[Tensor, str], dict]:
    """A ``reduce`` for :meth:`HookedModel.run_with_trace` that scores attention inside the hook.

    Args:
        sites: :class:`~helpers.models.hooks.AttentionSite` list (``model.attention_sites(2, hw)``).
        patch_maps: ``{"12": bool (B, P1, P2), "21": bool (B, P2, P1)}``; a missing direction is skipped.
        displaced_min: the displaced subset's distance (patches, Chebyshev).

    Returns:
        ``reduce(pattern, name)`` -> ``{direction: {"hits": long (B, heads), "disp_hits": long (B, heads)}}``
        for every direction the site ``name`` covers (VGGT's global attention covers both, DUSt3R's
        decoder-1 cross attention only ``"12"``). Only these counts survive the hook.
    """
    by_name = {s.name: s for s in sites}
    disp = {}
    for d, m in patch_maps.items():
        grid = sites[0].grid
        disp[d] = displaced_sources(m, grid, displaced_min)

    def reduce(pattern: Tensor, name: str) -> dict:
        site = by_name[name]
        out = {}
        for d, (src, dst) in DIRECTIONS.items():
            if d not in patch_maps or not site.covers(src, dst):
                continue
            block = site.patch_block(pattern, src, dst)  # a view: (B, heads, P, P)
            m = patch_maps[d].to(block.device)
            out[d] = {"hits": qk_hits(block, m).cpu(),
                      "disp_hits": qk_hits(block, m, disp[d].to(block.device)).cpu()}
        return out

    return reduce


def feature_reducer(patch_maps: Mapping[str, Tensor], grid: tuple[int, int], radius: float = 3,
                    metric: str = "chebyshev", displaced_min: int = 2) -> Callable[[Tensor, str], dict]:
    """A ``reduce`` for ``layers.{i}.hook_features`` ``(B, S, P, C)``: cosine-NN hits per direction.

    Returns ``reduce(features, name)`` -> ``{direction: {"hits": long (B,), "disp_hits": long (B,)}}``:
    sources whose most similar patch of the other view lies within ``radius`` patches (``metric``)
    of a valid target, over all sources / the displaced ones.
    """
    near = {d: dilate_patch_map(m, grid, radius, metric) for d, m in patch_maps.items()}
    disp = {d: displaced_sources(m, grid, displaced_min) for d, m in patch_maps.items()}

    def reduce(features: Tensor, name: str) -> dict:
        f = torch.nn.functional.normalize(features.float(), dim=-1)
        out = {}
        for d, (src, dst) in DIRECTIONS.items():
            if d not in near:
                continue
            sim = f[:, src] @ f[:, dst].transpose(-1, -2)  # (B, P_src, P_dst)
            m = near[d].to(sim.device)
            out[d] = {"hits": qk_hits(sim.unsqueeze(1), m).squeeze(1).cpu(),
                      "disp_hits": qk_hits(sim.unsqueeze(1), m, disp[d].to(sim.device)).squeeze(1).cpu()}
        return out

    return reduce


# ----------------------------------------------------------------------------------------------
# data -> model inputs and patch maps
# ----------------------------------------------------------------------------------------------

@dataclass
class SemanticPair:
    """Two images of *different instances* of one category with matching keypoints.

    images: ``(2, H, W, 3)`` uint8; kps1, kps2: ``(N, 2)`` float32 pixel ``(x, y)`` (OpenCV:
    the centre of the top-left pixel is (0, 0)), row ``k`` of each is the same semantic part.
    """

    images: np.ndarray
    kps1: np.ndarray
    kps2: np.ndarray
    meta: dict = field(default_factory=dict)


def keypoint_patch_map(kps_src: np.ndarray, kps_dst: np.ndarray, patch_size: int,
                       grid: tuple[int, int]) -> Tensor:
    """Bool ``(P, P)``: the patch of each source keypoint -> the patch of its partner.

    Keypoints outside the image are dropped. A pixel centre ``x`` lies in patch column
    ``floor((x + 0.5) / patch_size)``.
    """
    rows, cols = grid
    out = torch.zeros(rows * cols, rows * cols, dtype=torch.bool)

    def idx(k):
        c = np.floor((np.asarray(k, np.float64)[:, 0] + 0.5) / patch_size).astype(int)
        r = np.floor((np.asarray(k, np.float64)[:, 1] + 0.5) / patch_size).astype(int)
        ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
        return r * cols + c, ok

    i, ok1 = idx(kps_src)
    j, ok2 = idx(kps_dst)
    ok = ok1 & ok2
    out[torch.from_numpy(i[ok]), torch.from_numpy(j[ok])] = True
    return out


def patch_maps_for(sample, patch_size: int, grid: tuple[int, int]) -> dict[str, Tensor]:
    """``{"12": (P, P), "21": (P, P)}`` bool for a PairSample (dense GT) or a SemanticPair."""
    if isinstance(sample, SemanticPair) or hasattr(sample, "kps1"):
        m = keypoint_patch_map(sample.kps1, sample.kps2, patch_size, grid)
        return {"12": m, "21": keypoint_patch_map(sample.kps2, sample.kps1, patch_size, grid)}
    try:
        from helpers.data import patch_correspondences
    except ImportError:  # older layouts export it from the pairs module only
        from helpers.data.pairs import patch_correspondences

    return {d: torch.as_tensor(np.asarray(patch_correspondences(sample, patch_size, direction=d)),
                               dtype=torch.bool) for d in DIRECTIONS}


def _batches(samples: Sequence, batch_size: int) -> Iterable[list]:
    """Consecutive batches of samples with the same image size."""
    batch: list = []
    for s in samples:
        if batch and (len(batch) == batch_size or np.shape(s.images) != np.shape(batch[0].images)):
            yield batch
            batch = []
        batch.append(s)
    if batch:
        yield batch


def _geometry(model, hw: tuple[int, int], patch_size: int | None):
    sites = model.attention_sites(2, hw)
    if not sites:
        raise ValueError(f"{type(model).__name__} lists no cross-view attention sites")
    grid = sites[0].grid
    if patch_size is None:
        patch_size = getattr(model, "patch_size", None) or hw[0] // grid[0]
    if (hw[0] // patch_size, hw[1] // patch_size) != tuple(grid):
        raise ValueError(f"images {hw[0]}x{hw[1]} with patch size {patch_size} give a "
                         f"{hw[0] // patch_size}x{hw[1] // patch_size} grid, but the model's attention "
                         f"grid is {grid}: render or resize the pairs to the model's input size")
    return sites, grid, patch_size


# ----------------------------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------------------------

@dataclass
class HeadAccuracy:
    """Argmax-attention correspondence accuracy per layer, head and direction.

    acc, disp_acc: float ``(layers, heads, 2)`` (last axis: ``directions`` = ("12", "21")), all
        sources / the displaced subset; NaN where no site covers that direction.
    hits, disp_hits: long, same shape. counts, disp_counts: long ``(2,)``: scored source patches.
    chance, disp_chance: float ``(2,)``: exact expected accuracy of a uniformly random target.
    same_position: float ``(2,)``: accuracy of guessing the source's own patch position
        (0 on the displaced subset by construction).
    layers: the model's layer index of each row; heads: head indices.
    """

    acc: Tensor
    disp_acc: Tensor
    hits: Tensor
    disp_hits: Tensor
    counts: Tensor
    disp_counts: Tensor
    chance: Tensor
    disp_chance: Tensor
    same_position: Tensor
    layers: tuple[int, ...]
    heads: tuple[int, ...]
    directions: tuple[str, ...] = ("12", "21")
    label: str = ""
    num_pairs: int = 0
    per_pair: dict | None = None  # the same tallies per pair (see :meth:`subset_pairs`); None if not kept

    def subset_pairs(self, idx) -> "HeadAccuracy":
        """The table over a subset of the pairs (indices, repeats allowed: a bootstrap resample), from
        the per-pair tallies ``per_pair`` (``hits``/``disp_hits`` ``(N, layers, heads, 2)``,
        ``counts``/``disp_counts``/``same``/``expected``/``disp_expected`` ``(N, 2)``)."""
        if self.per_pair is None:
            raise ValueError("this HeadAccuracy has no per-pair tallies: recompute it with attention_accuracy")
        idx = torch.as_tensor(idx, dtype=torch.long)
        pp = {k: v[idx].sum(0) for k, v in self.per_pair.items()}
        covered = torch.isfinite(self.acc)
        nan = torch.tensor(math.nan)
        c, dc = pp["counts"].clamp(min=1), pp["disp_counts"].clamp(min=1)
        return dataclasses.replace(
            self, acc=torch.where(covered, pp["hits"] / c, nan).float(),
            disp_acc=torch.where(covered, pp["disp_hits"] / dc, nan).float(), hits=pp["hits"],
            disp_hits=pp["disp_hits"], counts=pp["counts"], disp_counts=pp["disp_counts"],
            chance=(pp["expected"] / c).float(), disp_chance=(pp["disp_expected"] / dc).float(),
            same_position=(pp["same"] / c).float(), num_pairs=len(idx),
            per_pair={k: v[idx] for k, v in self.per_pair.items()})

    def pair_hits(self, layer: int, head: int, direction: str = "12", subset: str = "all") -> tuple[Tensor, Tensor]:
        """Per-pair hits and scored sources ``(N,)``, ``(N,)`` of one head (for intervals over pairs)."""
        if self.per_pair is None:
            raise ValueError("this HeadAccuracy has no per-pair tallies: recompute it with attention_accuracy")
        i, h, k = self.layers.index(layer), self.heads.index(head), self.directions.index(direction)
        hits = self.per_pair["hits" if subset == "all" else "disp_hits"][:, i, h, k]
        return hits, self.per_pair["counts" if subset == "all" else "disp_counts"][:, k]

    def _table(self, subset: str) -> Tensor:
        if subset not in ("all", "displaced"):
            raise ValueError(f"subset must be 'all' or 'displaced'; got {subset!r}")
        return self.acc if subset == "all" else self.disp_acc

    def _scores(self, direction: str, subset: str) -> Tensor:
        t = self._table(subset)
        if direction in ("mean", "both"):
            return t.nanmean(-1)
        if direction == "min":
            return torch.nan_to_num(t, nan=-1.0).amin(-1)
        return t[..., self.directions.index(direction)]

    def top(self, k: int = 5, direction: str = "mean", subset: str = "all") -> list[tuple[int, int]]:
        """The ``k`` best ``(layer, head)`` pairs (model layer index, head index), best first.

        direction: "12", "21", "mean" (of both directions) or "min" (worst direction).
        """
        s = torch.nan_to_num(self._scores(direction, subset), nan=-1.0)
        order = torch.argsort(s.flatten(), descending=True, stable=True)[:k]
        return [(self.layers[i // len(self.heads)], self.heads[i % len(self.heads)])
                for i in order.tolist()]

    def value(self, layer: int, head: int, direction: str = "12", subset: str = "all") -> float:
        """Accuracy of one head; direction "12", "21", "mean" or "min"."""
        return float(self._scores(direction, subset)[self.layers.index(layer), self.heads.index(head)])

    def per_layer(self, reduce: str = "max", subset: str = "all") -> Tensor:
        """``(layers, 2)``: the best ("max") or average ("mean") head of each layer."""
        t = self._table(subset)
        return t.amax(1) if reduce == "max" else t.nanmean(1)

    def layer_scores(self, subset: str = "all", direction: str = "mean") -> Tensor:
        """``(layers,)``: the best head of each layer, heads ranked as in :meth:`top`."""
        return torch.nan_to_num(self._scores(direction, subset), nan=-1.0).amax(1)

    def best(self, subset: str = "all", direction: str = "mean") -> tuple[int, int, float]:
        """``(layer, head, score)`` of the best head (score as :meth:`top` ranks it)."""
        (layer, head), = self.top(1, direction, subset)
        return layer, head, self.value(layer, head, direction, subset)

    def symmetry(self, subset: str = "all") -> float:
        """Pearson correlation of forward and reverse accuracy over all (layer, head) cells."""
        t = self._table(subset)
        a, b = t[..., 0].flatten(), t[..., 1].flatten()
        ok = torch.isfinite(a) & torch.isfinite(b)
        if ok.sum() < 2:
            return math.nan
        return float(torch.corrcoef(torch.stack([a[ok], b[ok]]))[0, 1])

    def heatmap(self, ax, direction: str = "12", subset: str = "all", vmax: float | None = None,
                cmap: str = "viridis", colorbar: bool = True):
        """Draw the layer x head accuracy map (rows: layers, as the study) on ``ax``; returns the image."""
        t = self._scores(direction, subset).numpy()
        d = self.directions.index(direction) if direction in self.directions else 0
        chance = float((self.chance if subset == "all" else self.disp_chance)[d])
        im = ax.imshow(t, aspect="auto", cmap=cmap, vmin=0.0,
                       vmax=vmax if vmax is not None else max(float(np.nanmax(t)), 1e-6),
                       interpolation="nearest")
        ax.set_xlabel("head")
        ax.set_ylabel("layer")
        step = max(1, len(self.layers) // 12)
        ax.set_yticks(range(0, len(self.layers), step), [str(x) for x in self.layers[::step]])
        hstep = max(1, len(self.heads) // 16)
        ax.set_xticks(range(0, len(self.heads), hstep), [str(x) for x in self.heads[::hstep]])
        name = DIRECTION_LABELS.get(direction, direction)
        sub = "" if subset == "all" else ", displaced"
        ax.set_title(f"{self.label + ': ' if self.label else ''}{name}{sub}\nchance {chance:.3f}",
                     fontsize=9)
        if colorbar:
            cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
            cb.ax.axhline(chance, color="w", lw=1.5)
            cb.set_label("argmax hit rate")
        return im

    def save(self, path) -> None:
        """Write the table to ``path`` (``torch.save`` of a plain dict of tensors and tuples)."""
        torch.save({k: getattr(self, k) for k in self.__dataclass_fields__}, path)

    @classmethod
    def load(cls, path) -> "HeadAccuracy":
        return cls(**torch.load(path, weights_only=False))

    def summary(self, k: int = 5, direction: str = "mean", subset: str = "all") -> str:
        """Text table of the top ``k`` heads with both directions and the chance levels."""
        lines = [f"{self.label or 'model'}: {self.num_pairs} pairs, scored sources "
                 f"F {int(self.counts[0])} / R {int(self.counts[1])} "
                 f"(displaced F {int(self.disp_counts[0])} / R {int(self.disp_counts[1])})",
                 f"chance F {float(self.chance[0]):.4f} R {float(self.chance[1]):.4f}; "
                 f"displaced chance F {float(self.disp_chance[0]):.4f} R {float(self.disp_chance[1]):.4f}; "
                 f"same-position guess F {float(self.same_position[0]):.3f} R {float(self.same_position[1]):.3f}",
                 f"{'layer':>5} {'head':>4} {'acc F':>7} {'acc R':>7} {'disp F':>7} {'disp R':>7} {'x chance':>8}"]
        for layer, head in self.top(k, direction, subset):
            i, h = self.layers.index(layer), self.heads.index(head)
            a, dsp = self.acc[i, h], self.disp_acc[i, h]
            ratio = float(torch.nanmean(a / self.chance))
            lines.append(f"{layer:>5} {head:>4} {float(a[0]):7.3f} {float(a[1]):7.3f} "
                         f"{float(dsp[0]):7.3f} {float(dsp[1]):7.3f} {ratio:8.1f}")
        return "\n".join(lines)


@dataclass
class FeatureAccuracy:
    """Cosine nearest-neighbour matching of ``layers.{i}.hook_features`` per layer and direction.

    acc: float ``(layers, 2)``; hits long ``(layers, 2)``; counts long ``(2,)``; chance float
    ``(2,)`` (exact, for the dilated map); same_position float ``(2,)``: the trivial guess "the
    source's own position" under the same radius rule; disp_acc / disp_counts / disp_chance: the
    same on the displaced subset (matches >= 2 patches from the source's position); radius and
    metric of the hit rule.
    """

    acc: Tensor
    hits: Tensor
    counts: Tensor
    chance: Tensor
    layers: tuple[int, ...]
    radius: float
    metric: str
    same_position: Tensor | None = None
    disp_acc: Tensor | None = None
    disp_counts: Tensor | None = None
    disp_chance: Tensor | None = None
    directions: tuple[str, ...] = ("12", "21")
    label: str = ""
    num_pairs: int = 0

    def best_layer(self, direction: str = "mean", subset: str = "all") -> int:
        t = self.acc if subset == "all" else self.disp_acc
        s = t.mean(-1) if direction == "mean" else t[:, self.directions.index(direction)]
        return self.layers[int(torch.nan_to_num(s, nan=-1).argmax())]


# ----------------------------------------------------------------------------------------------
# the measurements
# ----------------------------------------------------------------------------------------------

def _model_device(model) -> torch.device:
    try:
        return next(model.parameters()).device
    except StopIteration:
        return torch.device("cpu")


def attention_accuracy(model, samples: Sequence, patch_size: int | None = None, batch_size: int = 4,
                       displaced_min: int = 2, label: str = "", progress: bool = False) -> HeadAccuracy:
    """Argmax-attention correspondence accuracy of every cross-view head of ``model``.

    Args:
        model: a :class:`~helpers.models.hooks.HookedModel` (its ``attention_sites`` are scored).
        samples: PairSamples (dense GT, :func:`helpers.data.patch_correspondences`) or
            :class:`SemanticPair` s, at the model's input resolution.
        patch_size: pixels per patch; default ``model.patch_size`` or image height / grid rows.
        batch_size: pairs per forward pass.
        displaced_min: distance (patches) of the displaced subset.

    Returns:
        :class:`HeadAccuracy`, pooled over all scored source patches of all pairs (micro average).
    """
    samples = list(samples)
    if not samples:
        raise ValueError("attention_accuracy needs at least one pair")
    device = _model_device(model)
    acc_hits: dict[tuple[int, str], Tensor] = {}
    acc_disp: dict[tuple[int, str], Tensor] = {}
    counts = torch.zeros(2, dtype=torch.long)
    dcounts = torch.zeros(2, dtype=torch.long)
    exp = torch.zeros(2, dtype=torch.float64)
    dexp = torch.zeros(2, dtype=torch.float64)
    same = torch.zeros(2, dtype=torch.long)
    per_pair: dict[str, list] = {k: [] for k in ("counts", "disp_counts", "same", "expected", "disp_expected")}
    pair_hits: dict[tuple[int, str], list] = {}
    pair_disp: dict[tuple[int, str], list] = {}
    batches = list(_batches(samples, batch_size))
    if progress:
        from tqdm.auto import tqdm
        batches = tqdm(batches, desc="attention accuracy")
    for batch in batches:
        views = views_from_samples(batch).to(device)
        hw = tuple(views.shape[-2:])
        sites, grid, ps = _geometry(model, hw, patch_size)
        maps = [patch_maps_for(s, ps, grid) for s in batch]
        pm = {d: torch.stack([m[d] for m in maps]) for d in DIRECTIONS}
        tally = {k: [] for k in per_pair}
        for k, d in enumerate(DIRECTIONS):
            disp = displaced_sources(pm[d], grid, displaced_min)
            tally["counts"].append(num_sources(pm[d]).long())
            tally["disp_counts"].append(num_sources(pm[d], disp).long())
            tally["expected"].append(expected_random_hits(pm[d]).double())
            tally["disp_expected"].append(expected_random_hits(pm[d], disp).double())
            tally["same"].append(same_position_hits(pm[d]).long())
            counts[k] += tally["counts"][-1].sum()
            dcounts[k] += tally["disp_counts"][-1].sum()
            exp[k] += tally["expected"][-1].sum()
            dexp[k] += tally["disp_expected"][-1].sum()
            same[k] += tally["same"][-1].sum()
        for key, v in tally.items():
            per_pair[key].append(torch.stack([x.reshape(len(batch)) for x in v], -1))  # (B, 2)
        reduce = correspondence_reducer(sites, {d: m.to(device) for d, m in pm.items()}, displaced_min)
        _, trace = model.run_with_trace(views, [s.name for s in sites], reduce=reduce)
        owner: dict[tuple[int, str], str] = {}
        for site in sites:
            for d, r in trace[site.name].items():
                key = (site.layer, d)
                if owner.setdefault(key, site.name) != site.name:
                    raise ValueError(f"two attention sites of layer {site.layer} cover direction {d}: "
                                     f"{owner[key]} and {site.name}; score them separately")
                acc_hits[key] = acc_hits.get(key, 0) + r["hits"].sum(0)
                acc_disp[key] = acc_disp.get(key, 0) + r["disp_hits"].sum(0)
                pair_hits.setdefault(key, []).append(r["hits"].reshape(len(batch), -1).cpu())
                pair_disp.setdefault(key, []).append(r["disp_hits"].reshape(len(batch), -1).cpu())
    layers = tuple(sorted({layer for layer, _ in acc_hits}))
    num_heads = max(v.numel() for v in acc_hits.values())
    hits = torch.zeros(len(layers), num_heads, 2, dtype=torch.long)
    disp_hits = torch.zeros_like(hits)
    covered = torch.zeros(len(layers), 1, 2, dtype=torch.bool)
    for (layer, d), v in acc_hits.items():
        i, k = layers.index(layer), list(DIRECTIONS).index(d)
        hits[i, : v.numel(), k] = v
        disp_hits[i, : v.numel(), k] = acc_disp[(layer, d)]
        covered[i, 0, k] = True
    nan = torch.tensor(math.nan)
    acc = torch.where(covered, hits / counts.clamp(min=1), nan)
    disp_acc = torch.where(covered, disp_hits / dcounts.clamp(min=1), nan)
    pp = {k: torch.cat(v) for k, v in per_pair.items()}
    for name, src in (("hits", pair_hits), ("disp_hits", pair_disp)):
        t = torch.zeros(len(samples), len(layers), num_heads, 2, dtype=torch.long)
        for (layer, d), v in src.items():
            v = torch.cat(v)
            t[:, layers.index(layer), : v.shape[1], list(DIRECTIONS).index(d)] = v
        pp[name] = t
    return HeadAccuracy(acc=acc.float(), disp_acc=disp_acc.float(), hits=hits, disp_hits=disp_hits,
                        counts=counts, disp_counts=dcounts,
                        chance=(exp / counts.clamp(min=1)).float(),
                        disp_chance=(dexp / dcounts.clamp(min=1)).float(),
                        same_position=(same / counts.clamp(min=1)).float(),
                        layers=layers, heads=tuple(range(num_heads)), label=label,
                        num_pairs=len(samples), per_pair=pp)


def feature_accuracy(model, samples: Sequence, radius: float = 3, metric: str = "chebyshev",
                     patch_size: int | None = None, batch_size: int = 4, label: str = "",
                     hook: str = "layers.*.hook_features") -> FeatureAccuracy:
    """Cosine nearest-neighbour matching of patch features per layer (see the module docstring).

    A source patch with a valid target is a hit when the most cosine-similar patch of the other
    view lies within ``radius`` patches (``metric``: "chebyshev" (default) or "euclidean") of any
    valid target. Works on PairSamples (geometric) and :class:`SemanticPair` s (semantic).
    """
    samples = list(samples)
    device = _model_device(model)
    hits: dict[str, Tensor] = {}
    counts = torch.zeros(2, dtype=torch.long)
    exp = torch.zeros(2, dtype=torch.float64)
    same = torch.zeros(2, dtype=torch.long)
    dhits: dict[str, Tensor] = {}
    dcounts = torch.zeros(2, dtype=torch.long)
    dexp = torch.zeros(2, dtype=torch.float64)
    for batch in _batches(samples, batch_size):
        views = views_from_samples(batch).to(device)
        _, grid, ps = _geometry(model, tuple(views.shape[-2:]), patch_size)
        maps = [patch_maps_for(s, ps, grid) for s in batch]
        pm = {d: torch.stack([m[d] for m in maps]) for d in DIRECTIONS}
        for k, d in enumerate(DIRECTIONS):
            counts[k] += num_sources(pm[d]).sum()
            near = dilate_patch_map(pm[d], grid, radius, metric)
            exp[k] += expected_random_hits(near).sum().double()
            same[k] += same_position_hits(near & pm[d].any(-1, keepdim=True)).sum()
            disp = displaced_sources(pm[d], grid)
            dcounts[k] += num_sources(pm[d], disp).sum()
            dexp[k] += expected_random_hits(near, disp).sum().double()
        reduce = feature_reducer({d: m.to(device) for d, m in pm.items()}, grid, radius, metric)
        _, trace = model.run_with_trace(views, hook, reduce=reduce)
        for name, r in trace.items():
            hits[name] = hits.get(name, 0) + torch.stack([r[d]["hits"].sum() for d in DIRECTIONS])
            dhits[name] = dhits.get(name, 0) + torch.stack([r[d]["disp_hits"].sum() for d in DIRECTIONS])
    names = sorted(hits, key=lambda n: [int(p) if p.isdigit() else p for p in n.split(".")])
    layers = tuple(int(next(p for p in n.split(".") if p.isdigit())) for n in names)
    h = torch.stack([hits[n] for n in names])
    return FeatureAccuracy(acc=(h / counts.clamp(min=1)).float(), hits=h, counts=counts,
                           chance=(exp / counts.clamp(min=1)).float(), layers=layers,
                           radius=radius, metric=metric, same_position=(same / counts.clamp(min=1)).float(),
                           disp_acc=(torch.stack([dhits[n] for n in names]) / dcounts.clamp(min=1)).float(),
                           disp_counts=dcounts, disp_chance=(dexp / dcounts.clamp(min=1)).float(),
                           label=label, num_pairs=len(samples))


# ----------------------------------------------------------------------------------------------
# semantic keypoints by construction on the synthetic assets
# ----------------------------------------------------------------------------------------------

def _instance_mesh(category: str, instance: int):
    import trimesh

    from helpers.data.synthetic.assets import instance_seed, make_asset

    parts = make_asset(category, instance_seed(category, instance))
    return parts, trimesh.util.concatenate([p.mesh for p in parts])


def synthetic_semantic_pairs(categories: Sequence[str] = ("chair", "car", "mug", "airplane", "bench"),
                             pairs_per_category: int = 2, size: int = 128, focal_mm: float = 50.0,
                             distance: float = 3.0, elevation_deg: tuple[float, float] = (15.0, 35.0),
                             view_change_deg: tuple[float, float] = (30.0, 90.0),
                             num_points: int = 3000, snap_tol: float = 0.05, first_instance: int = 100,
                             lighting: str = "three_point", seed: int = 0) -> list[SemanticPair]:
    """Semantic keypoint pairs between two *instances* of one synthetic category, by construction.

    The procedural assets (:mod:`helpers.data.synthetic.assets`) expose no part labels, so "the same part" is
    defined geometrically in the canonical asset frame (z up, resting on z = 0, bounding sphere of
    radius 1): a point ``X_a`` on instance A's surface, with bounding-box coordinates
    ``u = (X_a - lo_a) / (hi_a - lo_a)``, corresponds to the point of instance B's surface nearest to
    ``lo_b + u (hi_b - lo_b)``; pairs whose snap distance exceeds ``snap_tol`` (in units of the
    bounding-sphere radius) are dropped, so a chair leg maps to a chair leg, not to the seat.
    Both instances stand at the origin; A is rendered from a camera at ``distance``, elevation in
    ``elevation_deg`` and random azimuth, B from the same camera turned about the vertical axis by
    an angle in ``view_change_deg`` (``(0, 0)``: the very same camera). The keypoints are the
    projections of the surface points visible (depth test) in both renders.

    Instances ``first_instance, first_instance + 1, ...`` (seeds via :func:`helpers.data.synthetic.assets.instance_seed`),
    far from the indices a training split uses. Returns pairs at ``size x size`` pixels.
    """
    from scipy.spatial import cKDTree

    from helpers.geometry import intrinsics_from_focal, look_at
    from helpers.data.synthetic.render import Scene, render_view

    rng = np.random.default_rng(seed)
    K = np.asarray(intrinsics_from_focal(focal_mm, size, size), np.float64).reshape(3, 3)
    out = []
    for category in categories:
        for k in range(pairs_per_category):
            ia, ib = first_instance + 2 * k, first_instance + 2 * k + 1
            (pa, ma), (pb, mb) = _instance_mesh(category, ia), _instance_mesh(category, ib)
            az = rng.uniform(0, 2 * np.pi)
            el = np.radians(rng.uniform(*elevation_deg))
            dz = np.radians(rng.uniform(*view_change_deg)) * rng.choice([-1, 1])
            target = np.array([0.0, 0.0, 0.5 * (ma.bounds[1, 2] + mb.bounds[1, 2]) / 2])
            renders, Ts = [], []
            for parts, a in ((pa, az), (pb, az + dz)):
                eye = target + distance * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
                T = np.asarray(look_at(eye, target), np.float64).reshape(3, 4)
                scene = Scene()
                for p in parts:
                    scene.add(p)
                renders.append(render_view(scene, K, T, size, size, lighting=lighting))
                Ts.append(T)
            xa, _ = _sample_surface(ma, num_points, rng)
            lo_a, hi_a, lo_b, hi_b = ma.bounds[0], ma.bounds[1], mb.bounds[0], mb.bounds[1]
            u = (xa - lo_a) / np.maximum(hi_a - lo_a, 1e-9)
            dense_b, _ = _sample_surface(mb, 20 * num_points, rng)
            dist, idx = cKDTree(dense_b).query(lo_b + u * (hi_b - lo_b))
            keep = dist < snap_tol
            xa, xb = xa[keep], dense_b[idx[keep]]
            ka, va = _visible_projection(xa, K, Ts[0], renders[0]["depth"])
            kb, vb = _visible_projection(xb, K, Ts[1], renders[1]["depth"])
            ok = va & vb
            meta = {"dataset": "synthetic-semantic", "category": category, "instances": (ia, ib),
                    "view_change_deg": float(np.degrees(abs(dz))), "focal_mm": focal_mm}
            out.append(SemanticPair(np.stack([renders[0]["rgb"], renders[1]["rgb"]]),
                                    ka[ok].astype(np.float32), kb[ok].astype(np.float32), meta))
    return out


def _sample_surface(mesh, n: int, rng: np.random.Generator):
    """``n`` points uniformly on the surface (area-weighted), seeded by ``rng``."""
    tri = np.asarray(mesh.triangles)
    area = np.asarray(mesh.area_faces)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random((2, n, 1))
    s = np.sqrt(r1)
    pts = tri[f, 0] * (1 - s) + tri[f, 1] * (s * (1 - r2)) + tri[f, 2] * (s * r2)
    return pts, f


def _visible_projection(X: np.ndarray, K: np.ndarray, T: np.ndarray, depth: np.ndarray,
                        rel_tol: float = 0.01):
    """Pixel ``(x, y)`` of world points and whether each is unoccluded (its z matches the depth map)."""
    xc = X @ T[:, :3].T + T[:, 3]
    z = xc[:, 2]
    uv = (xc @ K.T)[:, :2] / np.maximum(z[:, None], 1e-9)
    h, w = depth.shape
    col, row = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    vis = np.zeros(len(X), bool)
    d = depth[row[inside], col[inside]]
    vis[inside] = np.isfinite(d) & (np.abs(d - z[inside]) < rel_tol * z[inside] + 1e-3)
    return uv, vis


# ----------------------------------------------------------------------------------------------
# looking at one patch: static figure and the interactive explorer
# ----------------------------------------------------------------------------------------------

def patch_attention(model, sample, layer: int, patch_size: int | None = None) -> dict[str, Tensor]:
    """The cross-view patch attention of one layer for one pair: ``{"12": (heads, P, P), "21": ...}``.

    Traced with a reducer, so only this layer's patch blocks are kept.
    """
    views = views_from_samples([sample]).to(_model_device(model))
    sites, _, _ = _geometry(model, tuple(views.shape[-2:]), patch_size)
    sites = [s for s in sites if s.layer == layer]
    if not sites:
        raise ValueError(f"no cross-view attention site at layer {layer}")

    def reduce(pattern: Tensor, name: str) -> dict:
        site = next(s for s in sites if s.name == name)
        return {d: site.patch_block(pattern, *sd)[0].float().cpu()
                for d, sd in DIRECTIONS.items() if site.covers(*sd)}

    _, trace = model.run_with_trace(views, [s.name for s in sites], reduce=reduce)
    out: dict[str, Tensor] = {}
    for r in trace.values():
        out.update(r)
    return out


def plot_patch_attention(sample, attn: Mapping[str, Tensor], source: tuple[int, int], heads: Sequence[int],
                         patch_size: int, direction: str = "12", layer: int | None = None,
                         axes=None, fig_width: float = 11.0):
    """Static figure: the source patch in its view, then each head's attention over the other view.

    attn: :func:`patch_attention` output; source: ``(row, col)`` of the source patch; heads: which
    heads to draw. Ground-truth target patches are outlined in white, each head's argmax in red.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    src, dst = DIRECTIONS[direction]
    img_src, img_dst = np.asarray(sample.images[src]), np.asarray(sample.images[dst])
    h, w = img_dst.shape[:2]
    grid = (h // patch_size, w // patch_size)
    i = source[0] * grid[1] + source[1]
    grid_hw = (img_src.shape[0] // patch_size, img_src.shape[1] // patch_size)
    targets = patch_maps_for(sample, patch_size, grid_hw)[direction][i]
    if axes is None:
        fig, axes = plt.subplots(1, 1 + len(heads), figsize=(fig_width, fig_width / (1 + len(heads)) + 0.6))
    axes = np.atleast_1d(axes)

    def box(ax, j, color, lw=1.5):
        r, c = divmod(int(j), grid[1])
        ax.add_patch(Rectangle((c * patch_size - 0.5, r * patch_size - 0.5), patch_size, patch_size,
                               fill=False, ec=color, lw=lw))

    axes[0].imshow(img_src)
    box(axes[0], i, "red", 2)
    axes[0].set_title(f"view {src + 1}: patch ({source[0]}, {source[1]})", fontsize=9)
    for ax, hd in zip(axes[1:], heads):
        a = attn[direction][hd, i].reshape(grid).numpy()
        ax.imshow(img_dst)
        ax.imshow(np.kron(a, np.ones((patch_size, patch_size))), cmap="magma", alpha=0.6,
                  extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        for j in torch.nonzero(targets).flatten().tolist():
            box(ax, j, "white", 1)
        box(ax, int(a.argmax()), "red", 1.5)
        hit = bool(targets[int(a.argmax())])
        ax.set_title(f"view {dst + 1}{'' if layer is None else f', layer {layer}'}, head {hd}"
                     f"\nmax {a.max():.2f} ({'hit' if hit else 'miss'})", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    return axes


def is_interactive() -> bool:
    """True in a live Jupyter session with ipywidgets (not under papermill/nbclient or a script).

    Jupyter Server starts kernels with ``JPY_SESSION_NAME`` set; papermill and nbclient do not.
    ``BOOK_INTERACTIVE=1`` / ``0`` overrides.
    """
    flag = os.environ.get("BOOK_INTERACTIVE")
    if flag is not None:
        return flag not in ("0", "", "false", "False")
    try:
        import ipywidgets  # noqa: F401
        from IPython import get_ipython
    except ImportError:
        return False
    ip = get_ipython()
    return ip is not None and "IPKernelApp" in ip.config and "JPY_SESSION_NAME" in os.environ


def attention_explorer(model, sample, layers: Sequence[int] | None = None, patch_size: int | None = None):
    """An ipywidgets panel: pick a view-1 patch (row/col sliders), a layer, a head and a direction;
    see that head's attention over the other view. Layers are traced on demand and cached.

    Returns the widget (display it), or None when ipywidgets is missing.
    """
    try:
        import ipywidgets as W
    except ImportError:
        return None
    import matplotlib.pyplot as plt

    views = views_from_samples([sample])
    sites, grid, ps = _geometry(model, tuple(views.shape[-2:]), patch_size)
    layers = list(layers) if layers is not None else sorted({s.layer for s in sites})
    cache: dict[int, dict] = {}
    heads = None
    first = patch_attention(model, sample, layers[0], ps)
    cache[layers[0]] = first
    heads = next(iter(first.values())).shape[0]
    layer_w = W.SelectionSlider(options=layers, value=layers[len(layers) // 2], description="layer")
    head_w = W.IntSlider(0, 0, heads - 1, description="head")
    row_w = W.IntSlider(grid[0] // 2, 0, grid[0] - 1, description="patch row")
    col_w = W.IntSlider(grid[1] // 2, 0, grid[1] - 1, description="patch col")
    dir_w = W.Dropdown(options=[("forward 1→2", "12"), ("reverse 2→1", "21")], value="12",
                       description="direction")
    out = W.Output()

    def draw(*_):
        layer = layer_w.value
        if layer not in cache:
            cache[layer] = patch_attention(model, sample, layer, ps)
        with out:
            out.clear_output(wait=True)
            fig, axes = plt.subplots(1, 2, figsize=(8, 4.2))
            plot_patch_attention(sample, cache[layer], (row_w.value, col_w.value), [head_w.value], ps,
                                 dir_w.value, layer, axes=axes)
            plt.show()

    for w in (layer_w, head_w, row_w, col_w, dir_w):
        w.observe(draw, names="value")
    draw()
    return W.VBox([W.HBox([layer_w, head_w, dir_w]), W.HBox([row_w, col_w]), out])



# ----------------------------------------------------------------------------------------------
# the chapter's data and plots
# ----------------------------------------------------------------------------------------------

def study_pairs(scale: str = "ci", resolution: int = 128, root=None, focal_mm: float = 50.0,
                split: str = "test_small", seed: int = 0) -> list:
    """The study's pairs for sec. 4.2: the small test split (5 scenes of 5 categories), every
    camera configuration, at ``focal_mm`` = 50 mm, rendered at the model's ``resolution``.

    ``root``: a folder to read the split from, or to cache it to (``data_scripts/make_synthetic``
    layout, through :func:`helpers.data.synthetic_split`); that split's focal lengths (drawn
    per pair from 24-100 mm) are kept, not replaced by 50 mm.
    """
    if root is not None:
        from helpers.data import synthetic_split

        return list(synthetic_split(split, scale=scale, root=root, resolution=resolution, seed=seed))
    from helpers.data.synthetic.scenes import render_pair, split_specs

    out = []
    for spec in split_specs(split, scale, seed=seed, resolution=resolution):
        spec = {k: v for k, v in spec.items() if k != "pair_id"}
        spec["focal_mm"] = focal_mm
        out.append(render_pair(**spec))
    return out


def plot_layer_curves(ax, results: Mapping[str, HeadAccuracy], direction: str = "12",
                      subset: str = "all", reduce: str = "max", baselines: bool = True):
    """Best (or mean) head per layer for each model in ``results``, with chance and the
    same-position guess of the first result as dashed lines."""
    k = ("12", "21").index(direction)
    first = None
    for label, r in results.items():
        first = first or r
        y = r.per_layer(reduce, subset)[:, k].numpy()
        ax.plot(r.layers, y, marker="o", ms=3, label=label)
    if baselines and first is not None:
        chance = float((first.chance if subset == "all" else first.disp_chance)[k])
        ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance ({chance:.3f})")
        if subset == "all":
            sp = float(first.same_position[k])
            ax.axhline(sp, color="gray", ls="--", lw=1, label=f"same-position guess ({sp:.3f})")
    ax.set_xlabel("layer")
    ax.set_ylabel(f"{'best' if reduce == 'max' else 'mean'} head accuracy")
    ax.set_title(f"{DIRECTION_LABELS[direction]}{'' if subset == 'all' else ', displaced'}", fontsize=9)
    ax.set_ylim(bottom=0)
    return ax


def plot_feature_curves(ax, results: Mapping[str, FeatureAccuracy], title: str = "",
                        subset: str = "all"):
    """Per-layer feature-NN accuracy (solid forward, dashed reverse), chance and same-position lines."""
    first = None
    for n, (label, r) in enumerate(results.items()):
        first = first or r
        color = f"C{n}"
        t = r.acc if subset == "all" else r.disp_acc
        ax.plot(r.layers, t[:, 0].numpy(), color=color, marker="o", ms=3, label=f"{label} F")
        ax.plot(r.layers, t[:, 1].numpy(), color=color, ls="--", marker="s", ms=3, label=f"{label} R")
    if first is not None:
        chance = float((first.chance if subset == "all" else first.disp_chance).mean())
        ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance ({chance:.3f})")
        if first.same_position is not None and subset == "all":
            sp = float(first.same_position.mean())
            ax.axhline(sp, color="gray", ls="--", lw=1, label=f"same-position guess ({sp:.3f})")
    ax.set_xlabel("layer")
    ax.set_ylabel(f"NN within {first.radius:g} patches" if first else "accuracy")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=9)
    return ax


def model_resolution(model, default: int = 224) -> int:
    """The square input size a chapter renders its pairs at: ``model.image_size`` (the hook
    interface's default resolution), else the config's nominal training size (``image_size`` /
    ``img_size``, first entry of a tuple), rounded down to a patch multiple."""
    cfg = getattr(model, "cfg", None) or getattr(model, "config", None)
    size = (getattr(model, "image_size", 0) or getattr(cfg, "image_size", None)
            or getattr(cfg, "img_size", None) or default)
    size = int(size[0] if isinstance(size, (tuple, list)) else size)
    p = int(getattr(model, "patch_size", 1) or 1)
    return max(p, size // p * p)


def example_source_patch(sample, patch_size: int, grid: tuple[int, int], attn: Mapping[str, Tensor] | None = None,
                         head: int | None = None, direction: str = "12") -> tuple[int, int]:
    """A telling source patch ``(row, col)`` for :func:`plot_patch_attention`.

    Preference, in order: a valid source, displaced (matches >= 2 patches away), on the object
    (``sample.ids >= 2`` on most of its pixels, when the pair has ids), where ``head`` of ``attn``
    hits; ties go to the patch most covered by the object, then the lowest index.
    """
    m = patch_maps_for(sample, patch_size, grid)[direction]
    valid = m.any(-1)
    score = valid.float() * 8 + displaced_sources(m, grid).float() * 4
    ids = getattr(sample, "ids", None)
    cover = torch.zeros(len(valid))
    if ids is not None:
        src = DIRECTIONS[direction][0]
        obj = torch.from_numpy(np.asarray(ids[src]) >= 2).float()
        rows, cols = grid
        cover = obj[: rows * patch_size, : cols * patch_size].reshape(rows, patch_size, cols, patch_size)
        cover = cover.mean((1, 3)).flatten()
        score = score + (cover > 0.5).float() * 2
    if attn is not None and head is not None:
        best = attn[direction][head].argmax(-1)
        score = score + m[torch.arange(len(best)), best].float()
    score = score + cover * 0.5
    i = int(torch.argmax(score))  # first maximum
    return divmod(i, grid[1])


def score_accuracy(scores: Mapping[str, Tensor], samples: Sequence, patch_size: int,
                   grid: tuple[int, int], displaced_min: int = 2) -> dict[str, Tensor]:
    """The argmax hit rule on any ``{direction: (B, P_src, P_dst)}`` score matrices of ``samples``
    (e.g. the organism's track head, ``model.track_logits(pred, 0, 1)``).

    Returns ``{"acc": (2,), "disp_acc": (2,), "chance": (2,), "disp_chance": (2,)}`` (F, R).
    """
    out = {k: torch.full((2,), math.nan) for k in ("acc", "disp_acc", "chance", "disp_chance")}
    for k, d in enumerate(DIRECTIONS):
        if d not in scores:
            continue
        pm = torch.stack([patch_maps_for(s, patch_size, grid)[d] for s in samples])
        disp = displaced_sources(pm, grid, displaced_min)
        sc = scores[d].detach().float().cpu().unsqueeze(1)
        out["acc"][k] = qk_hits(sc, pm).sum() / num_sources(pm).sum().clamp(min=1)
        out["disp_acc"][k] = qk_hits(sc, pm, disp).sum() / num_sources(pm, disp).sum().clamp(min=1)
        out["chance"][k] = chance_level(pm)
        out["disp_chance"][k] = chance_level(pm, disp)
    return out
