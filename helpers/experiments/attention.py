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
  category (:class:`helpers.data.semantic.SemanticPair`): SPair-71k through
  :mod:`helpers.data.real.spair`, or synthetic pairs (:mod:`helpers.data.synthetic.semantic`).

Chance levels are exact: a uniformly random target patch hits source ``i`` with probability
``n_i / P_dst``, where ``n_i`` is the number of valid targets (``1 / P_dst`` for a single target;
for the feature rule ``n_i`` counts the patches within the radius of any target); the chance level
of a set of sources is the mean of these. :func:`helpers.models.random_weights_like` gives the
random-weights control (the same architecture, re-initialised).

Directions, shapes and the "displaced" subset
---------------------------------------------
``patch_map`` is bool ``(*, P_src, P_dst)``: ``patch_map[i, j]`` is True when source patch ``i``
contains a point whose match falls in target patch ``j``. Both views share the patch grid
``(rows, cols)`` (row-major, as :class:`helpers.models.hooks.AttentionSite`). A source patch is
*displaced* when every valid target is at least ``displaced_min = 2`` patches (Chebyshev) from the
source's own grid position: there the trivial "same patch position" guess (also reported, as a
baseline) cannot hit, so a head that scores there really follows the geometry.

Results are data (:class:`~helpers.experiments.attention_results.HeadAccuracy`,
:class:`~helpers.experiments.attention_results.FeatureAccuracy`); their figures and the
interactive explorer are in :mod:`helpers.viz.attention`.
"""

from __future__ import annotations

import itertools
import math
from typing import Callable, Iterator, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from helpers.data.pairs import DIRECTIONS, batch_slices, direction_views, patch_correspondences, views_from_samples
from helpers.data.semantic import SemanticPair, keypoint_patch_map
from helpers.experiments.attention_results import FeatureAccuracy, HeadAccuracy
from helpers.models import model_device, patch_geometry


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
        for d in DIRECTIONS:
            src, dst = direction_views(d)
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
        for d in DIRECTIONS:
            if d not in near:
                continue
            src, dst = direction_views(d)
            sim = f[:, src] @ f[:, dst].transpose(-1, -2)  # (B, P_src, P_dst)
            m = near[d].to(sim.device)
            out[d] = {"hits": qk_hits(sim.unsqueeze(1), m).squeeze(1).cpu(),
                      "disp_hits": qk_hits(sim.unsqueeze(1), m, disp[d].to(sim.device)).squeeze(1).cpu()}
        return out

    return reduce


# ----------------------------------------------------------------------------------------------
# data -> model inputs and patch maps
# ----------------------------------------------------------------------------------------------

def patch_maps_for(sample, patch_size: int, grid: tuple[int, int],
                   directions: Sequence[str] = DIRECTIONS) -> dict[str, Tensor]:
    """``{"12": (P, P), "21": (P, P)}`` bool for a PairSample (dense GT) or a SemanticPair (only the
    ``directions`` asked for)."""
    if isinstance(sample, SemanticPair) or hasattr(sample, "kps1"):
        kps = {"12": (sample.kps1, sample.kps2), "21": (sample.kps2, sample.kps1)}
        return {d: keypoint_patch_map(*kps[d], patch_size, grid) for d in directions}
    return {d: torch.as_tensor(np.asarray(patch_correspondences(sample, patch_size, direction=d)),
                               dtype=torch.bool) for d in directions}


def sample_batches(samples: Sequence, batch_size: int) -> Iterator[list]:
    """Consecutive batches of at most ``batch_size`` samples, each of one image size (a batch ends
    early where the size changes, so every batch stacks into one model input)."""
    for _, run in itertools.groupby(samples, key=lambda s: np.shape(s.images)):
        run = list(run)
        for sl in batch_slices(len(run), batch_size):
            yield run[sl]


# ----------------------------------------------------------------------------------------------
# the measurements
# ----------------------------------------------------------------------------------------------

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
    device = model_device(model)
    per_pair: dict[str, list] = {k: [] for k in ("counts", "disp_counts", "same", "expected", "disp_expected")}
    pair_hits: dict[tuple[int, str], list] = {}
    pair_disp: dict[tuple[int, str], list] = {}
    batches = list(sample_batches(samples, batch_size))
    if progress:
        from tqdm.auto import tqdm
        batches = tqdm(batches, desc="attention accuracy")
    for batch in batches:
        views = views_from_samples(batch).to(device)
        hw = tuple(views.shape[-2:])
        ps, grid = patch_geometry(model, hw, patch_size)
        sites = model.attention_sites(2, hw)
        maps = [patch_maps_for(s, ps, grid) for s in batch]
        pm = {d: torch.stack([m[d] for m in maps]) for d in DIRECTIONS}
        tally = {k: [] for k in per_pair}
        for d in DIRECTIONS:
            disp = displaced_sources(pm[d], grid, displaced_min)
            tally["counts"].append(num_sources(pm[d]).long())
            tally["disp_counts"].append(num_sources(pm[d], disp).long())
            tally["expected"].append(expected_random_hits(pm[d]).double())
            tally["disp_expected"].append(expected_random_hits(pm[d], disp).double())
            tally["same"].append(same_position_hits(pm[d]).long())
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
                pair_hits.setdefault(key, []).append(r["hits"].reshape(len(batch), -1).cpu())
                pair_disp.setdefault(key, []).append(r["disp_hits"].reshape(len(batch), -1).cpu())
    layers = tuple(sorted({layer for layer, _ in pair_hits}))
    num_heads = max(v[0].shape[1] for v in pair_hits.values())
    covered = torch.zeros(len(layers), 1, 2, dtype=torch.bool)
    pp = {k: torch.cat(v) for k, v in per_pair.items()}
    for name, src in (("hits", pair_hits), ("disp_hits", pair_disp)):
        t = torch.zeros(len(samples), len(layers), num_heads, 2, dtype=torch.long)
        for (layer, d), v in src.items():
            v = torch.cat(v)
            t[:, layers.index(layer), : v.shape[1], DIRECTIONS.index(d)] = v
            covered[layers.index(layer), 0, DIRECTIONS.index(d)] = True
        pp[name] = t
    return HeadAccuracy.from_per_pair(pp, covered, layers, tuple(range(num_heads)), label=label)


def feature_accuracy(model, samples: Sequence, radius: float = 3, metric: str = "chebyshev",
                     patch_size: int | None = None, batch_size: int = 4, label: str = "",
                     hook: str = "layers.*.hook_features") -> FeatureAccuracy:
    """Cosine nearest-neighbour matching of patch features per layer (see the module docstring).

    A source patch with a valid target is a hit when the most cosine-similar patch of the other
    view lies within ``radius`` patches (``metric``: "chebyshev" (default) or "euclidean") of any
    valid target. Works on PairSamples (geometric) and :class:`SemanticPair` s (semantic).
    """
    samples = list(samples)
    device = model_device(model)
    hits: dict[str, Tensor] = {}
    counts = torch.zeros(2, dtype=torch.long)
    exp = torch.zeros(2, dtype=torch.float64)
    same = torch.zeros(2, dtype=torch.long)
    dhits: dict[str, Tensor] = {}
    dcounts = torch.zeros(2, dtype=torch.long)
    dexp = torch.zeros(2, dtype=torch.float64)
    for batch in sample_batches(samples, batch_size):
        views = views_from_samples(batch).to(device)
        ps, grid = patch_geometry(model, tuple(views.shape[-2:]), patch_size)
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
# one layer's patch attention, one telling source patch, any score matrices
# ----------------------------------------------------------------------------------------------

def patch_attention(model, sample, layer: int, patch_size: int | None = None) -> dict[str, Tensor]:
    """The cross-view patch attention of one layer for one pair: ``{"12": (heads, P, P), "21": ...}``.

    Traced with a reducer, so only this layer's patch blocks are kept.
    """
    views = views_from_samples([sample]).to(model_device(model))
    hw = tuple(views.shape[-2:])
    patch_geometry(model, hw, patch_size)  # the pair must be at the model's input size
    sites = [s for s in model.attention_sites(2, hw) if s.layer == layer]
    if not sites:
        raise ValueError(f"no cross-view attention site at layer {layer}")

    def reduce(pattern: Tensor, name: str) -> dict:
        site = next(s for s in sites if s.name == name)
        return {d: site.patch_block(pattern, *direction_views(d))[0].float().cpu()
                for d in DIRECTIONS if site.covers(*direction_views(d))}

    _, trace = model.run_with_trace(views, [s.name for s in sites], reduce=reduce)
    out: dict[str, Tensor] = {}
    for r in trace.values():
        out.update(r)
    return out


def example_source_patch(sample, patch_size: int, grid: tuple[int, int], attn: Mapping[str, Tensor] | None = None,
                         head: int | None = None, direction: str = "12",
                         maps: Mapping[str, Tensor] | None = None) -> tuple[int, int]:
    """A telling source patch ``(row, col)`` for :func:`helpers.viz.attention.plot_patch_attention`
    (``maps``: the sample's :func:`patch_maps_for`, if the caller has them).

    Preference, in order: a valid source, displaced (matches >= 2 patches away), on the object
    (``sample.ids >= 2`` on most of its pixels, when the pair has ids), where ``head`` of ``attn``
    hits; ties go to the patch most covered by the object, then the lowest index.
    """
    m = (maps if maps is not None else patch_maps_for(sample, patch_size, grid, (direction,)))[direction]
    valid = m.any(-1)
    score = valid.float() * 8 + displaced_sources(m, grid).float() * 4
    ids = getattr(sample, "ids", None)
    cover = torch.zeros(len(valid))
    if ids is not None:
        src = direction_views(direction)[0]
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
    wanted = [d for d in DIRECTIONS if d in scores]
    maps = [patch_maps_for(s, patch_size, grid, wanted) for s in samples]  # each sample's maps built once
    for k, d in enumerate(DIRECTIONS):
        if d not in scores:
            continue
        pm = torch.stack([m[d] for m in maps])
        disp = displaced_sources(pm, grid, displaced_min)
        sc = scores[d].detach().float().cpu().unsqueeze(1)
        out["acc"][k] = qk_hits(sc, pm).sum() / num_sources(pm).sum().clamp(min=1)
        out["disp_acc"][k] = qk_hits(sc, pm, disp).sum() / num_sources(pm, disp).sum().clamp(min=1)
        out["chance"][k] = chance_level(pm)
        out["disp_chance"][k] = chance_level(pm, disp)
    return out
