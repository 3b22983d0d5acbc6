"""Heads as matchers (chapter 11): pre- vs post-softmax scores, reciprocity, and a head used as a matcher.

Chapter 5 (:mod:`helpers.experiments.attention`) scores a cross-view head by the argmax of its post-softmax
pattern over the other view's patches. This module asks three further questions, results as data
(their figures: :mod:`helpers.viz.head_matching`):

* **Pre vs post softmax** -- :func:`head_matching` reads, for every cross-view head, both the raw scores
  ``s = q k^T / sqrt(Dh)`` (``attn.hook_scores``) and the pattern ``p = softmax(s)`` over the *whole* row
  (``attn.hook_pattern``). Within one query row restricted to the other view's patches the argmax is the
  same (softmax is monotonic per row; ``agree`` counts it and is 1 up to exact ties), so the chapter-5
  accuracy cannot tell them apart. They differ in

  - soft measures: the model's own pattern puts mass ``p_ij`` on the true patch, out of a row that also
    attends to its own view and the special tokens, while the scores read as a matcher over the other
    view give ``softmax_j(s_ij)`` (the pattern renormalised over that view): ``soft_post = m_i * soft_pre``
    with ``m_i`` the row's mass on the other view (``row_mass``); also over the 3x3 neighbourhood of the
    true patches (``*3``);
  - column operations: the dual softmax ``softmax_j(s) * softmax_i(s)`` of the scores vs the row- and
    column-normalised pattern (``dual_pre`` / ``dual_post``): ``p_ij = exp(s_ij) / Z_i`` carries a
    per-row constant that cancels along a row but not down a column;
  - the full row: the argmax over *all* keys may leave the other view's patches (``inside`` is the
    fraction that do not; ``full_row`` the hits of that stricter rule -- the same pre and post, again).

* **Reciprocity** -- a source patch ``i`` of view 1 is *mutual* when the view-2 patch ``j`` it points at
  points back at it (``argmax_i' a21[j, i'] = i``); ``mutual_fraction`` and ``mutual_accuracy`` (hits
  among the mutual ones). Chance (:func:`mutual_chance`): independent uniform argmaxes are mutual with
  probability ``1 / P_src``, and a mutual match is then correct with the ordinary chance level.

* **A head as a matcher** -- :func:`cost_volumes` averages the chosen heads' patterns (or scores) into
  one view1->view2 and one view2->view1 volume; :func:`mutual_nearest` keeps the mutual patch matches,
  :func:`patch_centres` turns them into points (the centre of each patch: a patch-level matcher is
  quantised to the patch grid), and :func:`helpers.scoring.match_scores` fits F by RANSAC (OpenCV, as
  :mod:`helpers.geometry.matching`) and scores it by the Sampson error against the dense ground truth and the
  rotation error of the pose it implies. :func:`sift_rows` is SIFT + ratio test + RANSAC scored the same way.

Shapes: a *block* is ``(..., P_src, P_dst)`` (row i: source patch i over the target view's patches);
a *patch map* is the bool block of ground-truth matches (:func:`helpers.experiments.attention.patch_maps_for`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from helpers import scoring, stats
from helpers.data.pairs import DIRECTIONS, direction_views, pixel_to_patch, views_from_samples
from helpers.experiments.attention import chance_level, dilate_patch_map, patch_maps_for, sample_batches
from helpers.models import model_device, patch_geometry

#: metric -> (numerator tally, denominator tally) of :class:`HeadMatching`
METRICS: dict[str, tuple[str, str]] = {
    "argmax_post": ("hits_post", "sources"), "argmax_pre": ("hits_pre", "sources"),
    "agree": ("agree", "sources"), "inside": ("inside", "sources"), "full_row": ("full_hits", "sources"),
    "row_mass": ("row_mass", "sources"),
    "soft_post": ("soft_post", "sources"), "soft_pre": ("soft_pre", "sources"),
    "soft_post3": ("soft_post3", "sources"), "soft_pre3": ("soft_pre3", "sources"),
    "dual_post": ("dual_post", "sources"), "dual_pre": ("dual_pre", "sources"),
    "mutual_fraction": ("mutual", "sources"), "mutual_accuracy": ("mutual_hits", "mutual"),
}
#: chance of each metric under uniform attention / uniformly random argmaxes: (numerator, denominator)
CHANCE: dict[str, tuple[str, str]] = {
    "argmax_post": ("expected", "sources"), "argmax_pre": ("expected", "sources"),
    "full_row": ("expected", "sources"), "soft_post": ("expected", "sources"), "soft_pre": ("expected", "sources"),
    "soft_post3": ("expected3", "sources"), "soft_pre3": ("expected3", "sources"),
    "dual_post": ("expected", "sources"), "dual_pre": ("expected", "sources"),
    "mutual_fraction": ("mutual_expected", "sources"), "mutual_accuracy": ("expected", "sources"),
}


# ----------------------------------------------------------------------------------------------
# the rules on blocks (no model)
# ----------------------------------------------------------------------------------------------

def hits_at(argmax: Tensor, patch_map: Tensor) -> Tensor:
    """Bool ``(..., P_src)``: is target ``argmax[..., i]`` a valid target of source ``i``?

    argmax: long ``(..., P_src)``; patch_map: bool ``(..., P_src, P_dst)``, broadcast against it.
    """
    m = patch_map.bool().expand(*argmax.shape, patch_map.shape[-1])
    return m.gather(-1, argmax.unsqueeze(-1)).squeeze(-1)


def target_mass(prob: Tensor, patch_map: Tensor) -> Tensor:
    """``(..., P_src)``: the probability mass row ``i`` of ``prob (..., P_src, P_dst)`` puts on its valid targets."""
    return (prob * patch_map.to(prob.dtype)).sum(-1)


def dual_softmax(scores: Tensor) -> Tensor:
    """``softmax_j(s) * softmax_i(s)`` of a scores block ``(..., P_src, P_dst)`` (the dual softmax of LoFTR)."""
    return scores.softmax(-1) * scores.softmax(-2)


def dual_normalise(pattern: Tensor, eps: float = 1e-30) -> Tensor:
    """The pattern block normalised along its rows times along its columns: ``(p / sum_j p) (p / sum_i p)``."""
    return pattern / pattern.sum(-1, keepdim=True).clamp_min(eps) * (pattern / pattern.sum(-2, keepdim=True).clamp_min(eps))


def mutual_mask(arg12: Tensor, arg21: Tensor) -> Tensor:
    """Bool ``(..., P1)``: source ``i`` of view 1 and its target ``j = arg12[i]`` point at each other.

    arg12: long ``(..., P1)`` indices into view 2; arg21: long ``(..., P2)`` indices into view 1.
    """
    back = arg21.gather(-1, arg12)
    return back == torch.arange(arg12.shape[-1], device=arg12.device)


def mutual_chance(patch_map: Tensor) -> tuple[float, float]:
    """Chance of the mutual rule for independent, uniformly random argmaxes in both directions.

    Source ``i``'s target ``j`` is uniform over ``P_dst``, and ``j``'s own argmax is ``i`` with probability
    ``1 / P_src`` whatever ``j`` is; so a source is mutual with probability ``1 / P_src``, and a mutual
    match is correct with probability ``n_i / P_dst``, the ordinary chance level. Returns
    ``(mutual fraction, accuracy among mutual matches)`` over the valid sources of ``patch_map (..., P_src, P_dst)``.
    """
    return 1.0 / patch_map.shape[-2], chance_level(patch_map)


# ----------------------------------------------------------------------------------------------
# tracing: every statistic is reduced inside the hooks
# ----------------------------------------------------------------------------------------------

def _direction_stats(scores: Tensor | None, pattern: Tensor, site, src: int, dst: int, m: Tensor,
                     near: Tensor) -> dict[str, Tensor]:
    """Per-source statistics ``(B, heads, P_src)`` of one site and direction (see the module docstring)."""
    q, k = site.patch_tokens("query", src), site.patch_tokens("key", dst)
    rows = pattern[..., q, :].float()                       # (B, H, P_src, N_key): whole rows
    post = rows[..., k]                                     # (B, H, P_src, P_dst)
    pre = post.clamp_min(1e-30).log() if scores is None else scores.float()
    m = m[:, None]
    near = near[:, None]
    arg_post, arg_pre = post.argmax(-1), pre.argmax(-1)
    full = rows.argmax(-1) - k.start
    inside = (full >= 0) & (full < post.shape[-1])
    restricted = pre.softmax(-1)
    out = {"arg": arg_post, "hits_post": hits_at(arg_post, m), "hits_pre": hits_at(arg_pre, m),
           "agree": arg_post == arg_pre, "inside": inside,
           "full_hits": inside & hits_at(full.clamp(0, post.shape[-1] - 1), m),
           "row_mass": post.sum(-1),
           "soft_post": target_mass(post, m), "soft_pre": target_mass(restricted, m),
           "soft_post3": target_mass(post, near), "soft_pre3": target_mass(restricted, near),
           "dual_post": hits_at(dual_normalise(post).argmax(-1), m)}
    dual = torch.full_like(out["row_mass"], math.nan) if scores is None else hits_at(dual_softmax(pre).argmax(-1), m)
    out["dual_pre"] = dual
    return out


@dataclass
class HeadMatching:
    """Per-pair tallies of every cross-view head's matching statistics.

    tallies: ``{name: float (N, layers, heads, 2)}`` sums over each pair's valid source patches (last axis:
        directions "12", "21"); consts: ``{"sources", "expected", "expected3", "mutual_expected": float (N, 2)}``
        (valid sources; expected hits of a uniform target; the same for the 3x3 neighbourhood; expected
        mutual sources). A metric of :data:`METRICS` is a ratio of sums over pairs.
    """

    tallies: dict[str, Tensor]
    consts: dict[str, Tensor]
    layers: tuple[int, ...]
    heads: tuple[int, ...]
    grid: tuple[int, int]
    patch_size: int
    has_scores: bool
    label: str = ""
    directions: tuple[str, ...] = ("12", "21")
    meta: dict = field(default_factory=dict)

    @property
    def num_pairs(self) -> int:
        return int(self.consts["sources"].shape[0])

    def _sum(self, name: str, idx) -> Tensor:
        t = self.tallies[name] if name in self.tallies else self.consts[name][:, None, None, :]
        t = t if idx is None else t[torch.as_tensor(idx, dtype=torch.long)]
        return t.sum(0).expand(len(self.layers), len(self.heads), 2)

    def rate(self, metric: str, pairs=None) -> Tensor:
        """``(layers, heads, 2)``: the metric pooled over ``pairs`` (indices, repeats allowed; default all)."""
        num, den = METRICS[metric]
        return self._sum(num, pairs) / self._sum(den, pairs).clamp_min(1e-12)

    def chance(self, metric: str) -> Tensor:
        """``(2,)``: the metric's chance level (uniform attention / random argmaxes), per direction."""
        num, den = CHANCE[metric]
        return self.consts[num].sum(0) / self.consts[den].sum(0).clamp_min(1e-12)

    def per_layer(self, metric: str, reduce: str = "max") -> Tensor:
        """``(layers, 2)``: the best ("max") or mean head of each layer."""
        r = self.rate(metric)
        return r.amax(1) if reduce == "max" else r.mean(1)

    def top(self, k: int = 3, metric: str = "argmax_post") -> list[tuple[int, int]]:
        """The ``k`` best ``(layer, head)`` by the metric's mean over both directions, best first."""
        s = torch.nan_to_num(self.rate(metric).mean(-1), nan=-1.0).flatten()
        order = torch.argsort(s, descending=True, stable=True)[:k]
        return [(self.layers[i // len(self.heads)], self.heads[i % len(self.heads)]) for i in order.tolist()]

    def value(self, metric: str, layer: int, head: int, direction: str = "12") -> float:
        return float(self.rate(metric)[self.layers.index(layer), self.heads.index(head),
                                       self.directions.index(direction)])

    def interval(self, metric: str, layer: int, head: int, direction: str = "12", n_boot: int = 2000,
                 seed: int = 0, level: float = 0.95) -> tuple[float, float, float]:
        """``(value, lo, hi)``: the metric of one head and its bootstrap interval over pairs."""
        i, h, d = self.layers.index(layer), self.heads.index(head), self.directions.index(direction)
        num, den = METRICS[metric]
        a = self._per_pair(num)[:, i, h, d].numpy()
        b = self._per_pair(den)[:, i, h, d].numpy()
        reps = stats.bootstrap(lambda idx: a[idx].sum(1) / np.maximum(b[idx].sum(1), 1e-12), len(a), n_boot, seed)
        lo, hi = stats.percentile_interval(reps, level)
        return float(a.sum() / max(b.sum(), 1e-12)), lo, hi

    def _per_pair(self, name: str) -> Tensor:
        t = self.tallies[name] if name in self.tallies else self.consts[name][:, None, None, :]
        return t.double().expand(self.num_pairs, len(self.layers), len(self.heads), 2)


@torch.no_grad()
def head_matching(model, samples: Sequence, batch_size: int = 4, label: str = "",
                  neighbourhood: int = 1) -> HeadMatching:
    """Pre- and post-softmax matching statistics and reciprocity of every cross-view head of ``model``.

    Args:
        model: a :class:`~helpers.models.hooks.HookedModel`; its ``attention_sites(2, hw)`` are read
            through ``<site>.hook_pattern`` and, where the block has one, ``<site>.hook_scores``
            (without it -- DA3 -- the pre-softmax row measures are computed from ``log p``, which differs
            from the scores by a per-row constant, and the dual softmax of the scores is NaN).
        samples: PairSamples at the model's input size.
        neighbourhood: Chebyshev radius (patches) of the soft "near the true patch" mass (1: 3x3).

    Returns:
        :class:`HeadMatching` (per-pair tallies; metrics are ratios of sums over pairs).
    """
    samples = list(samples)
    if not samples:
        raise ValueError("head_matching needs at least one pair")
    device = model_device(model)
    names = set(model.hook_names())
    per_pair: dict[tuple[int, str, str], list[Tensor]] = {}
    consts: dict[str, list[Tensor]] = {k: [] for k in ("sources", "expected", "expected3", "mutual_expected")}
    has_scores = True
    grid = ps = None
    for batch in sample_batches(samples, batch_size):
        views = views_from_samples(batch).to(device)
        hw = tuple(views.shape[-2:])
        ps, grid = patch_geometry(model, hw)
        sites = model.attention_sites(2, hw)
        maps = [patch_maps_for(s, ps, grid) for s in batch]
        pm = {d: torch.stack([m[d] for m in maps]).to(device) for d in DIRECTIONS}
        near = {d: dilate_patch_map(m, grid, neighbourhood) for d, m in pm.items()}
        valid = {d: m.any(-1) for d, m in pm.items()}
        consts["sources"].append(torch.stack([valid[d].sum(-1) for d in DIRECTIONS], -1).double().cpu())
        for key, mp in (("expected", pm), ("expected3", near)):
            consts[key].append(torch.stack([(mp[d].sum(-1).double() * valid[d]).sum(-1) / mp[d].shape[-1]
                                            for d in DIRECTIONS], -1).cpu())
        consts["mutual_expected"].append(torch.stack([valid[d].sum(-1).double() / pm[d].shape[-2]
                                                      for d in DIRECTIONS], -1).cpu())
        cache: dict[str, Tensor] = {}
        per_site: dict[tuple[int, str], dict[str, Tensor]] = {}
        fns = {}
        for site in sites:
            base = site.name.rsplit(".", 1)[0]
            covered = [(d, direction_views(d)) for d in DIRECTIONS if site.covers(*direction_views(d))]
            if f"{base}.hook_scores" in names:
                def keep_scores(x, n, base=base):
                    cache[base] = x
                fns[f"{base}.hook_scores"] = keep_scores
            else:
                has_scores = False

            def on_pattern(x, n, site=site, base=base, covered=covered):
                scores = cache.pop(base, None)
                for d, (src, dst) in covered:
                    q, k = site.patch_tokens("query", src), site.patch_tokens("key", dst)
                    block = None if scores is None else scores[..., q, k]
                    per_site[(site.layer, d)] = _direction_stats(block, x, site, src, dst, pm[d], near[d])
            fns[site.name] = on_pattern
        with model.hooks(fns):
            model(views)
        for (layer, d), st in per_site.items():
            ok = valid[d][:, None]
            other = per_site.get((layer, "21" if d == "12" else "12"))
            if other is not None:
                mutual = mutual_mask(st["arg"], other["arg"]) & ok
                st["mutual"], st["mutual_hits"] = mutual, mutual & st["hits_post"]
            for name, v in st.items():
                if name != "arg":
                    per_pair.setdefault((layer, d, name), []).append((v.double() * ok).sum(-1).cpu())
    layers = tuple(sorted({layer for layer, _, _ in per_pair}))
    num_heads = max(torch.cat(v).shape[1] for v in per_pair.values())
    n = len(samples)
    tallies: dict[str, Tensor] = {}
    for (layer, d, name), v in per_pair.items():
        t = tallies.setdefault(name, torch.full((n, len(layers), num_heads, 2), math.nan, dtype=torch.float64))
        v = torch.cat(v)
        t[:, layers.index(layer), : v.shape[1], DIRECTIONS.index(d)] = v
    return HeadMatching(tallies=tallies, consts={k: torch.cat(v) for k, v in consts.items()}, layers=layers,
                        heads=tuple(range(num_heads)), grid=tuple(grid), patch_size=int(ps), has_scores=has_scores,
                        label=label)


# ----------------------------------------------------------------------------------------------
# heads as a matcher: cost volume -> mutual patch matches -> F
# ----------------------------------------------------------------------------------------------

@torch.no_grad()
def cost_volumes(model, samples: Sequence, heads: Sequence[tuple[int, int]], source: str = "pattern",
                 batch_size: int = 4) -> tuple[Tensor, Tensor]:
    """The mean over ``heads`` (``(layer, head)``) of their cross-view blocks, per pair.

    source: ``"pattern"`` (post-softmax, the model's own attention) or ``"scores"`` (pre-softmax logits).
    Returns ``(C12 (N, P1, P2), C21 (N, P2, P1))`` float32 on the CPU.
    """
    if source not in ("pattern", "scores"):
        raise ValueError(f"source must be 'pattern' or 'scores'; got {source!r}")
    heads = [(int(l), int(h)) for l, h in heads]
    if not heads:
        raise ValueError("cost_volumes needs at least one (layer, head)")
    device = model_device(model)
    out12, out21 = [], []
    for batch in sample_batches(list(samples), batch_size):
        views = views_from_samples(batch).to(device)
        hw = tuple(views.shape[-2:])
        patch_geometry(model, hw)  # the pairs must be at the model's input size
        sites = model.attention_sites(2, hw)
        acc = {d: 0.0 for d in DIRECTIONS}
        fns = {}
        for site in sites:
            chosen = [h for l, h in heads if l == site.layer]
            if not chosen:
                continue
            name = site.name if source == "pattern" else site.name.rsplit(".", 1)[0] + ".hook_scores"

            def reduce(x, n, site=site, chosen=chosen):
                for d in DIRECTIONS:
                    src, dst = direction_views(d)
                    if site.covers(src, dst):
                        acc[d] = acc[d] + site.patch_block(x, src, dst)[:, chosen].float().sum(1)
            fns[name] = reduce
        if not fns:
            raise ValueError(f"none of the heads {heads} is at a cross-view attention site of this model")
        with model.hooks(fns):
            model(views)
        out12.append(acc["12"].cpu() / len(heads))
        out21.append(acc["21"].cpu() / len(heads))
    return torch.cat(out12), torch.cat(out21)


def mutual_nearest(c12: Tensor, c21: Tensor) -> Tensor:
    """Long ``(M, 2)`` patch pairs ``(i, j)``: ``j = argmax c12[i]`` and ``i = argmax c21[j]``.

    c12: ``(P1, P2)`` view-1 sources over view-2 targets; c21: ``(P2, P1)`` (the reverse direction's
    block; pass ``c12.T`` for a single symmetric volume).
    """
    if c12.dim() != 2 or c21.shape != c12.shape[::-1]:
        raise ValueError(f"mutual_nearest needs c12 (P1, P2) and c21 (P2, P1); got {tuple(c12.shape)}, "
                         f"{tuple(c21.shape)}")
    arg12 = c12.argmax(-1)
    keep = mutual_mask(arg12, c21.argmax(-1))
    i = torch.nonzero(keep).flatten()
    return torch.stack([i, arg12[i]], -1)


def patch_centres(index: Tensor | np.ndarray, grid: tuple[int, int], patch_size: int) -> np.ndarray:
    """``(M, 2)`` float64 pixel ``(x, y)`` of patch centres (OpenCV pixel centres: ``c * p + (p - 1) / 2``)."""
    r, c = np.divmod(np.asarray(index, dtype=np.int64), grid[1])
    half = (patch_size - 1) / 2.0
    return np.stack([c * patch_size + half, r * patch_size + half], -1).astype(np.float64)


def match_points(c12: Tensor, c21: Tensor, grid: tuple[int, int], patch_size: int) -> tuple[np.ndarray, np.ndarray, Tensor]:
    """Mutual patch matches of one pair as point matches: ``(pts1 (M, 2), pts2 (M, 2), pairs (M, 2))``."""
    pairs = mutual_nearest(c12, c21)
    return patch_centres(pairs[:, 0], grid, patch_size), patch_centres(pairs[:, 1], grid, patch_size), pairs


def volume_rows(samples: Sequence, c12: Tensor, c21: Tensor, grid: tuple[int, int], patch_size: int,
                label: str, threshold: float | None = None, seed: int = 0) -> list[dict]:
    """Per pair: mutual-nearest patch matches of the volumes -> patch centres -> F by RANSAC -> scores.

    threshold: RANSAC's inlier distance (px); default ``patch_size / 2``, the size of the quantisation
    error of a patch-centre match. Each row also has ``correct``: the fraction of the patch matches that
    are ground-truth patch matches (``patch_maps_for``).
    """
    thr = patch_size / 2.0 if threshold is None else float(threshold)
    rows = []
    for k, s in enumerate(samples):
        p1, p2, pairs = match_points(c12[k], c21[k], grid, patch_size)
        m = patch_maps_for(s, patch_size, grid, ("12",))["12"]
        correct = float(m[pairs[:, 0], pairs[:, 1]].float().mean()) if len(pairs) else math.nan
        rows.append({"method": label, "config": scoring.pair_config(s), "correct": correct,
                     **scoring.match_scores(s, p1, p2, "ransac", thr, seed, pose=True)})
    return rows


def oracle_patch_matches(pts1: np.ndarray, pts2: np.ndarray, grid: tuple[int, int], patch_size: int) -> Tensor:
    """A perfect patch matcher: long ``(M, 2)`` patch pairs ``(i, j)``, one per view-1 patch with a match.

    ``j`` is the view-2 patch holding the match of the view-1 point nearest the centre of patch ``i``
    (from dense ground truth ``pts1, pts2 (N, 2)``). Its F error is what patch-centre quantisation alone costs.
    """
    p1, p2 = np.asarray(pts1, np.float64), np.asarray(pts2, np.float64)
    i, j = pixel_to_patch(p1, patch_size, grid), pixel_to_patch(p2, patch_size, grid)
    ok = (i >= 0) & (j >= 0)                      # both points inside the patch grid
    i, j = i[ok], j[ok]
    dist = np.abs(p1[ok] - patch_centres(i, grid, patch_size)).sum(1)
    order = np.lexsort((dist, i))                 # by patch, nearest to its centre first
    first = np.unique(i[order], return_index=True)[1]
    return torch.as_tensor(np.stack([i[order][first], j[order][first]], -1), dtype=torch.long).reshape(-1, 2)


def oracle_rows(samples: Sequence, patch_size: int, grid: tuple[int, int] | None = None,
                threshold: float | None = None, seed: int = 0) -> list[dict]:
    """:func:`oracle_patch_matches` -> patch centres -> RANSAC F, scored as :func:`volume_rows`.

    grid: default the image size over ``patch_size``; a smaller ``patch_size`` shows what a finer grid buys.
    """
    thr = patch_size / 2.0 if threshold is None else float(threshold)
    rows = []
    for s in samples:
        h, w = s.image_size(0)
        g = grid or (h // patch_size, w // patch_size)
        pairs = oracle_patch_matches(s.pts1, s.pts2, g, patch_size)
        p1, p2 = patch_centres(pairs[:, 0], g, patch_size), patch_centres(pairs[:, 1], g, patch_size)
        rows.append({"method": f"true patch matches ({patch_size} px cells)", "config": scoring.pair_config(s),
                     "correct": 1.0, **scoring.match_scores(s, p1, p2, "ransac", thr, seed, pose=True)})
    return rows


def sift_rows(samples: Sequence, upsample: int = 1, threshold: float = 1.0, ratio: float = 0.8,
              seed: int = 0, hires: Sequence | None = None) -> list[dict]:
    """SIFT + Lowe's ratio test + RANSAC per pair (:func:`helpers.scoring.sift_rows`), scored as
    :func:`volume_rows` (with the rotation error of the pose from its F, and ``correct`` NaN).

    upsample: SIFT runs on images enlarged this many times (small renders give it few keypoints); the
        keypoints are mapped back to the original pixels (``x = (x_big + 0.5) / u - 0.5``).
    hires: the same pairs rendered at a higher resolution (same cameras, K scaled with the image, as
        :func:`helpers.data.synthetic.scenes.render_pair` does): SIFT runs on those images instead, its keypoints are
        mapped back the same way, and F is scored on ``samples``' ground truth.
    """
    rows = scoring.sift_rows(samples, "ransac", threshold, upsample, ratio=ratio, seed=seed, hires=hires,
                             label="SIFT", pose=True, keypoint_dtype=np.float64)
    return [{"method": r["method"], "config": r["config"], "correct": math.nan, **r} for r in rows]


def compare(rows_a: Sequence[dict], rows_b: Sequence[dict], key: str = "sampson", n_boot: int = 2000,
            seed: int = 0, groups: Sequence | None = None) -> dict:
    """Method a vs b on the same pairs: paired median difference of ``key`` (a - b; negative: a is better)
    with its bootstrap interval over the pairs where both found an F (``groups``: one label per pair, e.g.
    the scene, to resample whole scenes), and each method's failures.

    Returns ``{"diff", "lo", "hi", "n" (pairs in the difference), "median_a", "median_b", "wins_a" (share
    of those pairs where a is lower), "fail_a", "fail_b", "fail_a_ci", "fail_b_ci", "pairs"}``.
    """
    a = np.array([r[key] for r in rows_a], float)
    b = np.array([r[key] for r in rows_b], float)
    both = np.isfinite(a) & np.isfinite(b)
    out = {"pairs": len(a), "n": int(both.sum()), "fail_a": int((~np.isfinite(a)).sum()),
           "fail_b": int((~np.isfinite(b)).sum())}
    out["fail_a_ci"] = stats.binomial_interval(out["fail_a"], len(a))
    out["fail_b_ci"] = stats.binomial_interval(out["fail_b"], len(b))
    if out["n"] >= 2:
        d, lo, hi, _ = stats.paired_difference(a, b, "median", n_boot, seed, groups)
        out.update(diff=d, lo=lo, hi=hi, median_a=float(np.median(a[both])), median_b=float(np.median(b[both])),
                   wins_a=float((a[both] < b[both]).mean()))
    else:
        out.update(diff=math.nan, lo=math.nan, hi=math.nan, median_a=math.nan, median_b=math.nan, wins_a=math.nan)
    return out
