"""A causal ladder of interventions on attention heads (chapter 10), from the crudest edit to the finest.

Every rung edits post-softmax attention patterns through the hook interface
(:mod:`helpers.models.hooks`) and scores the predicted cameras of each pair with chapter 6's metric
(:func:`helpers.experiments.patching.scored_runs`: mean root Sampson distance, px, and the relative rotation error, deg,
in a :class:`helpers.scoring.PairScores`). Each pair is run three ways that every rung shares (:class:`Baseline`):

* **clean**: (view 1, view 2);
* **corrupted**: (view 1, view 2 of an unrelated scene, :func:`helpers.experiments.patching.corrupt_partners`),
  scored against the clean pair's ground truth;
* the **intervened** run of the rung.

Effects are reported as a share of the clean-corrupted gap of the mean error over pairs
(:meth:`RungResult.share`): for a *damaging* rung (an edit of the clean run)
``(intervened - clean) / (corrupted - clean)`` -- how much of "losing view 2" the edit reproduces; for
a *restoring* rung (an edit of the corrupted run) ``(corrupted - intervened) / (corrupted - clean)`` --
how much of the clean geometry the edit brings back. Both are 0 for no effect and 1 for the whole gap.

The rungs
---------
====================  ====================================================================  ========
rung                  edit                                                                  kind
====================  ====================================================================  ========
``zero``              chapter 6's whole-head knockout (:func:`helpers.experiments.knockout.knockout_edits`)  damage
``mean``              each head's pattern replaced by its mean over the clean pairs of the run  damage
``resample``          each head's pattern taken from the clean run of the partner pair      damage
``corrupted->clean``  the corrupted run's patterns pasted into the clean run                damage
``clean->corrupted``  the clean run's patterns pasted into the corrupted run                restore
path patching         clean patterns of the sender heads in the corrupted run, some query   restore
                      rows only, with the camera tokens' later attention frozen or not
                      (:func:`helpers.experiments.ladder_paths.path_patching`)
frame conversion      a global layer turned into frame attention                            damage
                      (:class:`helpers.experiments.ladder_paths.FrameConversion`)
====================  ====================================================================  ========

Public API
----------
``Baseline``, ``baseline(model, samples)``, ``RungResult`` (``share``, ``interval``, ``summary``)
``ablation(model, samples, heads, method, base)`` (``method`` in :data:`ABLATIONS`)
``patching(model, samples, heads, direction, base)``, ``layer_patching(model, samples, base)``
``run_ladder(model, samples, head_sets, base)``, ``matching_vs_random_claims``, ``format_ladder``
``global_sites``, ``site_heads``, ``num_heads``: the pieces :mod:`helpers.experiments.ladder_paths` (path
patching, frame conversion) builds on, with :func:`helpers.experiments.patching.scored_runs` (the traced
source runs and the scored variants every rung shares). Figures: :mod:`helpers.viz.ladder`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from torch import Tensor

from helpers import claims, stats
from helpers.data.pairs import batch_slices, views_from_samples
from helpers.experiments.knockout import HeadSet, format_value, group_heads, knockout_edits
from helpers.experiments.patching import HeadPatch, batch_views, corrupt_partners, keep_heads, scored_run, scored_runs
from helpers.models import model_device
from helpers.models.hooks import AttentionSite, HookedModel
from helpers.scoring import PairScores
from helpers.tables import Table

ABLATIONS = ("zero", "mean", "resample")
PATCH_DIRECTIONS = ("clean->corrupted", "corrupted->clean")
METRICS = ("sampson", "rotation")
METRIC_UNITS = {"sampson": "px", "rotation": "deg"}
LADDER_RUNGS = ("zero", "mean", "resample", "corrupted->clean", "clean->corrupted")


# ----------------------------------------------------------------------------------------------
# The shared clean / corrupted runs
# ----------------------------------------------------------------------------------------------

@dataclass
class Baseline:
    """The clean and corrupted runs every rung is measured against, and the partner of each pair."""

    clean: PairScores
    corrupted: PairScores
    partners: list[int]


def baseline(model: HookedModel, samples: Sequence, partners: Sequence[int] | None = None,
             batch_size: int = 8) -> Baseline:
    """Clean and corrupted (view 2 from :func:`~helpers.experiments.patching.corrupt_partners`) scores of
    ``samples``."""
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else [int(p) for p in partners]
    if len(partners) != len(samples):
        raise ValueError(f"{len(partners)} partners for {len(samples)} pairs: give one partner index per pair")
    clean = scored_run(model, samples, partners, "clean", batch_size=batch_size)
    corrupted = scored_run(model, samples, partners, "corrupted", batch_size=batch_size)
    return Baseline(clean, corrupted, partners)



@dataclass
class RungResult:
    """One rung on one head set (or layer): per-pair scores of the intervened run beside the baseline.

    ``kind``: ``"damage"`` (an edit of the clean run) or ``"restore"`` (an edit of the corrupted run).
    """

    rung: str
    label: str
    heads: list[tuple[int, int]]
    kind: str
    base: Baseline
    intervened: PairScores

    @property
    def valid(self) -> np.ndarray:
        """Pairs valid in the clean, corrupted and intervened runs (the pairs every statistic uses)."""
        return self.base.clean.valid & self.base.corrupted.valid & self.intervened.valid

    @property
    def n(self) -> int:
        return int(self.valid.sum())

    def _arrays(self, metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ok = self.valid
        return (self.base.clean.metric(metric)[ok], self.base.corrupted.metric(metric)[ok],
                self.intervened.metric(metric)[ok])

    @staticmethod
    def _share(kind: str, c: np.ndarray, x: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Share of the gap of means along the last axis (arrays ``(..., n)``)."""
        mc, mx, mi = c.mean(-1), x.mean(-1), i.mean(-1)
        gap = mx - mc
        num = mi - mc if kind == "damage" else mx - mi
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(np.abs(gap) > 1e-12, num / gap, np.nan)

    def share(self, metric: str = "sampson") -> float:
        """Share of the clean-corrupted gap of the mean error that the rung opens (damage) or closes (restore)."""
        if not self.n:
            return float("nan")
        return float(self._share(self.kind, *self._arrays(metric)))

    def mean(self, metric: str = "sampson") -> float:
        """Mean error of the intervened run over :attr:`valid` pairs."""
        return float(self._arrays(metric)[2].mean()) if self.n else float("nan")

    def replicates(self, metric: str = "sampson", n_boot: int = 2000, seed: int = 0, groups=None) -> np.ndarray:
        """Bootstrap replicates of :meth:`share` (pairs, or ``groups`` clusters, resampled with all
        three of their errors together)."""
        c, x, i = self._arrays(metric)
        g = None if groups is None else np.asarray(groups)[self.valid]
        return stats.bootstrap(lambda idx: self._share(self.kind, c[idx], x[idx], i[idx]), len(c), n_boot, seed, g)

    def interval(self, metric: str = "sampson", n_boot: int = 2000, seed: int = 0, groups=None,
                 level: float = 0.95) -> tuple[float, float]:
        """Percentile interval of :meth:`share` (bootstrap over pairs unless ``groups`` is given)."""
        if self.n < 2:
            return float("nan"), float("nan")
        return stats.percentile_interval(self.replicates(metric, n_boot, seed, groups), level)

    def summary(self, metric: str = "sampson", n_boot: int = 2000, seed: int = 0, groups=None) -> dict:
        lo, hi = self.interval(metric, n_boot, seed, groups)
        return {"rung": self.rung, "label": self.label, "n_heads": len(self.heads), "kind": self.kind,
                "metric": metric, "share": self.share(metric), "lo": lo, "hi": hi, "n": self.n,
                "mean_intervened": self.mean(metric)}


# ----------------------------------------------------------------------------------------------
# Edits
# ----------------------------------------------------------------------------------------------

def global_sites(model: HookedModel, samples: Sequence) -> list[AttentionSite]:
    """The cross-view attention sites of ``model`` on pairs of ``samples``' image size."""
    hw = tuple(np.asarray(samples[0].images).shape[1:3])
    return model.attention_sites(2, hw)


def site_heads(sites: Sequence[AttentionSite], heads: HeadSet) -> list[tuple[AttentionSite, list[int]]]:
    """``[(site, head indices)]`` for every layer of ``heads`` (one site per layer: global attention)."""
    out = []
    for layer, hs in group_heads(heads).items():
        layer_sites = [s for s in sites if s.layer == layer]
        if len(layer_sites) != 1:
            raise ValueError(f"layer {layer} has {len(layer_sites)} cross-view sites; the ladder needs exactly one "
                             "global attention per layer (the organism, VGGT, DA3)")
        out.append((layer_sites[0], hs))
    return out


def _head_patches(pairs: Sequence[tuple[AttentionSite, list[int]]], trace: Mapping[str, Tensor]) -> list[HeadPatch]:
    return [HeadPatch(site.name, hs, trace[site.name]) for site, hs in pairs]


def mean_patterns(model: HookedModel, samples: Sequence, heads: HeadSet, batch_size: int = 8) -> dict[str, Tensor]:
    """``{hook name: (len(heads of the layer), Nq, Nk)}``: each head's pattern averaged over the clean
    runs of all ``samples`` (rows still sum to 1: a mean of distributions is a distribution)."""
    samples = list(samples)
    device = model_device(model)
    pairs = site_heads(global_sites(model, samples), heads)
    sums: dict[str, Tensor] = {}
    for sl in batch_slices(len(samples), batch_size):
        reduce = {site.name: (lambda x, n, hs=hs: x[:, hs].sum(0).detach()) for site, hs in pairs}
        _, tr = model.run_with_trace(batch_views(samples, sl, "clean", [], device), list(reduce), reduce=reduce)
        for k, v in tr.items():
            sums[k] = v if k not in sums else sums[k] + v
    return {k: v / len(samples) for k, v in sums.items()}


def rung_runs(model: HookedModel, samples: Sequence, head_sets: Mapping[str, HeadSet], rung: str, base: Baseline, *,
              batch_size: int = 8) -> list[RungResult]:
    """One rung of :data:`LADDER_RUNGS` on several head sets (``label`` = the set's name), sharing the
    traced source run of each batch (one trace of the union of the sets' heads, then one forward
    pass per set). See :func:`ablation` and :func:`patching` for what each rung does."""
    if rung not in LADDER_RUNGS:
        raise ValueError(f"rung must be one of {LADDER_RUNGS}; got {rung!r}")
    samples = list(samples)
    sites = global_sites(model, samples)
    sets = {name: [(int(a), int(b)) for a, b in hs] for name, hs in head_sets.items()}
    union = site_heads(sites, [lh for hs in sets.values() for lh in hs])     # [(site, heads)] of all sets
    cols = {name: [(site, hs, [dict(union)[site].index(h) for h in hs]) for site, hs in site_heads(sites, heads)]
            for name, heads in sets.items()}
    if rung in PATCH_DIRECTIONS:
        source, target = rung.split("->")
    else:
        source, target = ("partner" if rung == "resample" else None), "clean"
    sources = {source: {site.name: keep_heads(hs) for site, hs in union}} if source else {}
    means = mean_patterns(model, samples, [(site.layer, h) for site, hs in union for h in hs], batch_size) \
        if rung == "mean" and union else {}

    def variants(sl, traces, views):
        out = {}
        for name, heads in sets.items():
            if rung == "zero":
                out[name] = knockout_edits(sites, heads, "whole_head", "12")
            elif rung == "mean":
                b = views.shape[0]
                out[name] = [HeadPatch(site.name, hs, means[site.name][c].expand(b, *means[site.name][c].shape))
                             for site, hs, c in cols[name]]
            else:
                out[name] = [HeadPatch(site.name, hs, traces[source][site.name][:, c]) for site, hs, c in cols[name]]
        return out

    runs = scored_runs(model, samples, base.partners, target, sources, variants, batch_size)
    kind = "restore" if target == "corrupted" else "damage"
    return [RungResult(rung, name, sets[name], kind, base, runs[name]) for name in sets]


def ablation(model: HookedModel, samples: Sequence, heads: HeadSet, method: str, base: Baseline, *,
             label: str = "", batch_size: int = 8) -> RungResult:
    """Ablate the whole pattern of ``heads`` in the clean run: ``"zero"`` (chapter 6's knockout edit,
    :func:`helpers.experiments.knockout.knockout_edits` at ``whole_head``: probabilities set to 0), ``"mean"`` (each
    head's mean pattern over the clean pairs of the run, :func:`mean_patterns`) or ``"resample"`` (the
    head's clean pattern on the partner pair, ``base.partners``)."""
    if method not in ABLATIONS:
        raise ValueError(f"method must be one of {ABLATIONS}; got {method!r}")
    return rung_runs(model, samples, {label: heads}, method, base, batch_size=batch_size)[0]


def patching(model: HookedModel, samples: Sequence, heads: HeadSet, direction: str, base: Baseline, *,
             label: str = "", batch_size: int = 8) -> RungResult:
    """Activation patching of whole head patterns between the clean and the corrupted run of each pair.

    ``"clean->corrupted"``: the corrupted run with the clean patterns of ``heads`` (restores; the
    chapter 6 patching); ``"corrupted->clean"``: the clean run with the corrupted patterns (damages).
    """
    if direction not in PATCH_DIRECTIONS:
        raise ValueError(f"direction must be one of {PATCH_DIRECTIONS}; got {direction!r}")
    return rung_runs(model, samples, {label: heads}, direction, base, batch_size=batch_size)[0]


def layer_patching(model: HookedModel, samples: Sequence, base: Baseline, layers: Sequence[int] | None = None, *,
                   directions: Sequence[str] = PATCH_DIRECTIONS, batch_size: int = 8) -> list[RungResult]:
    """:func:`patching` of all heads of one global layer at a time, for each direction.

    The source run of each batch is traced once for all ``layers`` (memory: batch x layers x heads x
    N^2 floats; for a full-size model pass a few ``layers`` at a time and a small ``batch_size``).
    """
    samples = list(samples)
    sites = global_sites(model, samples)
    n_heads = num_heads(model, samples, sites[0])
    layers = sorted({s.layer for s in sites}) if layers is None else list(layers)
    pairs = {layer: site_heads(sites, [(layer, h) for h in range(n_heads)]) for layer in layers}
    out = []
    for d in directions:
        if d not in PATCH_DIRECTIONS:
            raise ValueError(f"direction must be one of {PATCH_DIRECTIONS}; got {d!r}")
        source, target = d.split("->")
        sources = {source: {site.name: (lambda x, n: x.detach().clone()) for p in pairs.values() for site, _ in p}}
        runs = scored_runs(model, samples, base.partners, target, sources,
                            lambda sl, tr, v: {layer: _head_patches(p, tr[source]) for layer, p in pairs.items()},
                            batch_size)
        kind = "restore" if target == "corrupted" else "damage"
        out += [RungResult(d, f"layer {layer}", [(layer, h) for h in range(n_heads)], kind, base, runs[layer])
                for layer in layers]
    return out


def num_heads(model: HookedModel, samples: Sequence, site: AttentionSite) -> int:
    """The number of heads of ``site`` (read from one traced run)."""
    _, tr = model.run_with_trace(views_from_samples(samples[:1], model_device(model)), site.name,
                                 reduce=lambda x, n: x.shape[1])
    return int(tr[site.name])



# ----------------------------------------------------------------------------------------------
# The ladder on head sets, claims, tables
# ----------------------------------------------------------------------------------------------

def run_ladder(model: HookedModel, samples: Sequence, head_sets: Mapping[str, HeadSet], base: Baseline, *,
               rungs: Sequence[str] = LADDER_RUNGS, batch_size: int = 8) -> list[RungResult]:
    """Every rung of ``rungs`` (:data:`LADDER_RUNGS`) on every head set (:func:`rung_runs`)."""
    return [r for rung in rungs for r in rung_runs(model, samples, head_sets, rung, base, batch_size=batch_size)]


def matching_vs_random_claims(results: Sequence[RungResult], matching: str, randoms: Sequence[str], *,
                              groups=None, seed: int = 0, metric: str = "sampson") -> list[claims.Evidence]:
    """One claim per rung, rule fixed in advance: the matching set's intervention moves the error more
    than the random sets' (their per-pair mean), paired mean difference of per-pair errors, margin 0,
    95 % bootstrap interval (``groups``: scene clusters). Damage rungs: matching error higher;
    restoring rungs: matching error lower. Holm-adjusted over the rungs (:func:`helpers.claims.decide`)."""
    ev = []
    for rung in dict.fromkeys(r.rung for r in results):
        m = next((r for r in results if r.rung == rung and r.label == matching), None)
        rs = [r for r in results if r.rung == rung and r.label in randoms]
        if m is None or not rs:
            continue
        restore = m.kind == "restore"
        a = np.where(m.valid, m.intervened.metric(metric), np.nan)
        b = np.nanmean(np.stack([np.where(r.valid, r.intervened.metric(metric), np.nan) for r in rs]), 0)
        verb = "restores more of the clean geometry" if restore else "hurts more"
        claim = claims.Claim(
            key=f"ladder-{rung}", text=f"{rung}: the matching heads' edit {verb} than random heads'",
            study="(beyond the study: chapter 6's knockout claim on every rung)",
            statistic=f"per-pair {metric} error, matching vs random sets (mean over {len(rs)} sets)",
            against="random head sets of the same size",
            rule=claims.Exceeds(0.0, "mean", lower_is_better=restore, unit=f" {METRIC_UNITS[metric]}"))
        ev.append(claim.test(a, b, groups=groups, seed=seed, label_a=matching, label_b="random"))
    return claims.decide(ev)


def format_ladder(results: Sequence[RungResult], metric: str = "sampson", groups=None, seed: int = 0,
                  n_boot: int = 2000, max_rows: int = 16) -> Table:
    """A table: rung, head set, heads, mean intervened error, share of the gap [95 % interval], n."""
    header = ["rung", "head set", "heads", f"mean ({METRIC_UNITS[metric]})", "share of gap", "95% interval", "n"]
    rows = []
    for r in results:
        lo, hi = r.interval(metric, n_boot, seed, groups)
        rows.append([r.rung, r.label, str(len(r.heads)), format_value(r.mean(metric)), format_value(r.share(metric)),
                     f"[{format_value(lo)}, {format_value(hi)}]", str(r.n)])
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    text = "\n".join("  ".join(str(x).ljust(w) for x, w in zip(row, widths)) for row in [header, *rows])
    return Table(rows, header, max_rows=max_rows, text=text)


__all__ = ["ABLATIONS", "PATCH_DIRECTIONS", "METRICS", "METRIC_UNITS", "LADDER_RUNGS", "Baseline", "baseline",
           "RungResult", "global_sites", "site_heads", "num_heads", "mean_patterns", "rung_runs", "ablation", "patching", "layer_patching", "run_ladder",
           "matching_vs_random_claims", "format_ladder"]
