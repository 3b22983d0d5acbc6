"""A causal ladder of interventions on attention heads (chapter 10), from the crudest edit to the finest.

Every rung edits post-softmax attention patterns through the hook interface
(:mod:`helpers.models.hooks`) and scores the predicted cameras of each pair with chapter 6's metric
(:func:`helpers.experiments.knockout.pair_errors`: mean root Sampson distance, px) and the relative rotation
error (deg). Each pair is run three ways that every rung shares (:class:`Baseline`):

* **clean**: (view 1, view 2);
* **corrupted**: (view 1, view 2 of an unrelated scene, :func:`helpers.experiments.knockout.corrupt_partners`),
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
                      (:func:`path_patching`)
frame conversion      a global layer turned into frame attention (:class:`FrameConversion`)  damage
====================  ====================================================================  ========

Public API
----------
``Scores``, ``Baseline``, ``baseline(model, samples)``, ``RungResult`` (``share``, ``interval``, ``summary``)
``ablation(model, samples, heads, method, base)`` (``method`` in :data:`ABLATIONS`)
``patching(model, samples, heads, direction, base)``, ``layer_patching(model, samples, base)``
``RowPatch``, ``path_patching(model, samples, heads, base, sender_rows, freeze_camera_rows)``
``FrameConversion``, ``conversion_edits``, ``ConversionSweep``, ``conversion_sweep(model, samples, base)``
``run_ladder(model, samples, head_sets, base)``, ``matching_vs_random_claims``, ``format_ladder``
``plot_ladder``, ``plot_layer_patching``, ``plot_conversion``
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from helpers import claims, stats
from helpers.data.pairs import views_from_samples
from helpers.scoring import pose_errors
from helpers.experiments.knockout import HeadPatch, HeadSet, _batches, _group_heads, corrupt_partners, knockout_edits, pair_errors
from helpers.models.hooks import AttentionSite, HookedModel
from helpers.tables import Table

ABLATIONS = ("zero", "mean", "resample")
PATCH_DIRECTIONS = ("clean->corrupted", "corrupted->clean")
SENDER_ROWS = ("all", "camera", "tokens")
METRICS = ("sampson", "rotation")
METRIC_UNITS = {"sampson": "px", "rotation": "deg"}
LADDER_RUNGS = ("zero", "mean", "resample", "corrupted->clean", "clean->corrupted")


# ----------------------------------------------------------------------------------------------
# Scores and the shared clean / corrupted runs
# ----------------------------------------------------------------------------------------------

@dataclass
class Scores:
    """Per-pair errors of one run: ``sampson`` (px) and ``rotation`` (deg) ``(N,)``, ``valid (N,)`` bool."""

    sampson: np.ndarray
    rotation: np.ndarray
    valid: np.ndarray

    def metric(self, name: str) -> np.ndarray:
        if name not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}; got {name!r}")
        return self.sampson if name == "sampson" else self.rotation

    @staticmethod
    def concat(parts: Sequence["Scores"]) -> "Scores":
        return Scores(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("sampson", "rotation", "valid")))


def _score(pred, batch: Sequence) -> Scores:
    samp, valid = pair_errors(pred, batch)
    gt = np.stack([np.asarray(s.extrinsics, dtype=np.float64) for s in batch])
    rot = pose_errors(pred.extrinsics, gt)["rot_err"]
    valid = valid & np.isfinite(rot)
    return Scores(samp, np.where(valid, rot, np.nan), valid)


def _views(samples: Sequence, sl: slice, kind: str, partners: Sequence[int], device) -> Tensor:
    """Views of one batch: ``"clean"`` (the pair), ``"corrupted"`` (view 2 of the partner pair) or
    ``"partner"`` (the whole partner pair)."""
    idx = range(len(samples))[sl]
    own = views_from_samples([samples[i] for i in idx], device)
    if kind == "clean":
        return own
    other = views_from_samples([samples[partners[i]] for i in idx], device)
    if kind == "partner":
        return other
    if kind == "corrupted":
        own = own.clone()
        own[:, 1] = other[:, 1]
        return own
    raise ValueError(f"view kind must be 'clean', 'corrupted' or 'partner'; got {kind!r}")


EditsFn = Callable[[slice, Mapping[str, dict], Tensor], list]
VariantsFn = Callable[[slice, Mapping[str, dict], Tensor], Mapping[str, list]]


@torch.no_grad()
def _scored_runs(model: HookedModel, samples: Sequence, partners: Sequence[int], target: str,
                 sources: Mapping[str, Mapping[str, Callable]] | None, variants_fn: VariantsFn,
                 batch_size: int = 8) -> dict[str, Scores]:
    """Run the ``target`` views of every batch once per variant of ``variants_fn(batch slice, traces,
    views) -> {variant: edits}``, where ``traces[kind][hook name]`` holds what ``sources[kind][hook
    name]`` (a reducer) kept from an unedited run of the ``kind`` views of the same batch; the traces
    are computed once per batch and shared by the variants."""
    device = next(model.parameters()).device
    parts: dict[str, list[Scores]] = {}
    for sl in _batches(len(samples), batch_size):
        traces = {}
        for kind, reducers in (sources or {}).items():
            if reducers:
                _, traces[kind] = model.run_with_trace(_views(samples, sl, kind, partners, device), list(reducers),
                                                       reduce=dict(reducers))
        views = _views(samples, sl, target, partners, device)
        for key, edits in variants_fn(sl, traces, views).items():
            with model.intervene(*edits):
                pred = model(views)
            parts.setdefault(key, []).append(_score(pred, samples[sl]))
    return {k: Scores.concat(v) for k, v in parts.items()}


def _scored_run(model: HookedModel, samples: Sequence, partners: Sequence[int], target: str,
                sources: Mapping[str, Mapping[str, Callable]] | None = None, edits_fn: EditsFn | None = None,
                batch_size: int = 8) -> Scores:
    """:func:`_scored_runs` with one variant, ``edits_fn(batch slice, traces, views) -> edits``."""
    fn = (lambda sl, tr, v: {"": edits_fn(sl, tr, v) if edits_fn is not None else []})
    return _scored_runs(model, samples, partners, target, sources, fn, batch_size)[""]


@dataclass
class Baseline:
    """The clean and corrupted runs every rung is measured against, and the partner of each pair."""

    clean: Scores
    corrupted: Scores
    partners: list[int]
    configs: list[str] = field(default_factory=list)

    def gap(self, metric: str = "sampson") -> float:
        """Mean corrupted - mean clean error over the pairs valid in both runs."""
        ok = self.clean.valid & self.corrupted.valid
        return float(self.corrupted.metric(metric)[ok].mean() - self.clean.metric(metric)[ok].mean())


def baseline(model: HookedModel, samples: Sequence, partners: Sequence[int] | None = None,
             batch_size: int = 8) -> Baseline:
    """Clean and corrupted (view 2 from :func:`~helpers.experiments.knockout.corrupt_partners`) scores of ``samples``."""
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else [int(p) for p in partners]
    if len(partners) != len(samples):
        raise ValueError(f"{len(partners)} partners for {len(samples)} pairs: give one partner index per pair")
    clean = _scored_run(model, samples, partners, "clean", batch_size=batch_size)
    corrupted = _scored_run(model, samples, partners, "corrupted", batch_size=batch_size)
    configs = [str((getattr(s, "meta", {}) or {}).get("config", "?")) for s in samples]
    return Baseline(clean, corrupted, partners, configs)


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
    intervened: Scores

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

def _sites(model: HookedModel, samples: Sequence) -> list[AttentionSite]:
    hw = tuple(np.asarray(samples[0].images).shape[1:3])
    return model.attention_sites(2, hw)


def _site_heads(sites: Sequence[AttentionSite], heads: HeadSet) -> list[tuple[AttentionSite, list[int]]]:
    """``[(site, head indices)]`` for every layer of ``heads`` (one site per layer: global attention)."""
    out = []
    for layer, hs in _group_heads(heads).items():
        layer_sites = [s for s in sites if s.layer == layer]
        if len(layer_sites) != 1:
            raise ValueError(f"layer {layer} has {len(layer_sites)} cross-view sites; the ladder needs exactly one "
                             "global attention per layer (the organism, VGGT, DA3)")
        out.append((layer_sites[0], hs))
    return out


def _keep_heads(hs: Sequence[int]) -> Callable[[Tensor, str], Tensor]:
    return lambda x, name: x[:, list(hs)].detach().clone()


def _head_patches(pairs: Sequence[tuple[AttentionSite, list[int]]], trace: Mapping[str, Tensor]) -> list[HeadPatch]:
    return [HeadPatch(site.name, hs, trace[site.name]) for site, hs in pairs]


def mean_patterns(model: HookedModel, samples: Sequence, heads: HeadSet, batch_size: int = 8) -> dict[str, Tensor]:
    """``{hook name: (len(heads of the layer), Nq, Nk)}``: each head's pattern averaged over the clean
    runs of all ``samples`` (rows still sum to 1: a mean of distributions is a distribution)."""
    samples = list(samples)
    device = next(model.parameters()).device
    pairs = _site_heads(_sites(model, samples), heads)
    sums: dict[str, Tensor] = {}
    for sl in _batches(len(samples), batch_size):
        reduce = {site.name: (lambda x, n, hs=hs: x[:, hs].sum(0).detach()) for site, hs in pairs}
        _, tr = model.run_with_trace(_views(samples, sl, "clean", [], device), list(reduce), reduce=reduce)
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
    sites = _sites(model, samples)
    sets = {name: [(int(a), int(b)) for a, b in hs] for name, hs in head_sets.items()}
    union = _site_heads(sites, [lh for hs in sets.values() for lh in hs])     # [(site, heads)] of all sets
    cols = {name: [(site, hs, [dict(union)[site].index(h) for h in hs]) for site, hs in _site_heads(sites, heads)]
            for name, heads in sets.items()}
    if rung in PATCH_DIRECTIONS:
        source, target = rung.split("->")
    else:
        source, target = ("partner" if rung == "resample" else None), "clean"
    sources = {source: {site.name: _keep_heads(hs) for site, hs in union}} if source else {}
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

    runs = _scored_runs(model, samples, base.partners, target, sources, variants, batch_size)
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
    sites = _sites(model, samples)
    n_heads = _num_heads(model, samples, sites[0])
    layers = sorted({s.layer for s in sites}) if layers is None else list(layers)
    pairs = {layer: _site_heads(sites, [(layer, h) for h in range(n_heads)]) for layer in layers}
    out = []
    for d in directions:
        if d not in PATCH_DIRECTIONS:
            raise ValueError(f"direction must be one of {PATCH_DIRECTIONS}; got {d!r}")
        source, target = d.split("->")
        sources = {source: {site.name: (lambda x, n: x.detach().clone()) for p in pairs.values() for site, _ in p}}
        runs = _scored_runs(model, samples, base.partners, target, sources,
                            lambda sl, tr, v: {layer: _head_patches(p, tr[source]) for layer, p in pairs.items()},
                            batch_size)
        kind = "restore" if target == "corrupted" else "damage"
        out += [RungResult(d, f"layer {layer}", [(layer, h) for h in range(n_heads)], kind, base, runs[layer])
                for layer in layers]
    return out


def _num_heads(model: HookedModel, samples: Sequence, site: AttentionSite) -> int:
    _, tr = model.run_with_trace(views_from_samples(samples[:1], next(model.parameters()).device), site.name,
                                 reduce=lambda x, n: x.shape[1])
    return int(tr[site.name])


# ----------------------------------------------------------------------------------------------
# Path patching
# ----------------------------------------------------------------------------------------------

@dataclass
class RowPatch:
    """Replace query ``rows`` of ``heads`` at hook ``name`` by ``value (B, len(heads), len(rows), Nk)``.

    ``heads=None`` means every head (then ``value`` has all of them). Rows not listed are untouched.
    """

    name: str
    heads: Sequence[int] | None
    rows: Sequence[int]
    value: Tensor

    def __call__(self, pattern: Tensor, name: str) -> Tensor:
        heads = list(range(pattern.shape[1])) if self.heads is None else list(self.heads)
        want = (pattern.shape[0], len(heads), len(self.rows), pattern.shape[-1])
        if tuple(self.value.shape) != want:
            raise ValueError(f"row patch value {tuple(self.value.shape)} does not fit {want} at {name} "
                             f"(pattern {tuple(pattern.shape)})")
        out = pattern.clone()
        rows = torch.as_tensor(list(self.rows), device=pattern.device)
        value = self.value.to(pattern.device, pattern.dtype)
        for k, h in enumerate(heads):
            out[:, h, rows] = value[:, k]
        return out


def camera_rows(site: AttentionSite) -> list[int]:
    """Query rows of the camera tokens (the first token of every query view) at a global site."""
    return [i * site.tokens_per_view for i in range(len(site.query_views))]


def frame_pattern_names(model: HookedModel, layer: int) -> list[str]:
    """The frame-attention pattern hook of ``layer`` (camera-token models: ``aggregator.frame_blocks``)."""
    name = f"aggregator.frame_blocks.{layer}.attn.hook_pattern"
    if name not in model.hook_names():
        raise ValueError(f"{type(model).__name__} has no {name}: path patching needs a camera-token model with "
                         "alternating frame / global blocks (the organism, VGGT)")
    return [name]


def path_patching_plan(model: HookedModel, samples: Sequence, heads: HeadSet, *, sender_rows: str = "all",
                       freeze_camera_rows: bool = False) -> tuple[dict, EditsFn]:
    """What :func:`path_patching` traces and edits: ``(sources, edits_fn)`` for one run of the
    corrupted views (``sources["clean"]`` / ``sources["corrupted"]``: hook name -> reducer of the
    unedited clean / corrupted run; ``edits_fn(slice, traces, views)`` -> the edits)."""
    if sender_rows not in SENDER_ROWS:
        raise ValueError(f"sender_rows must be one of {SENDER_ROWS}; got {sender_rows!r}")
    heads = [(int(a), int(b)) for a, b in heads]
    sites = _sites(model, samples)
    pairs = _site_heads(sites, heads)
    by_layer = {s.layer: s for s in sites}
    cam = camera_rows(sites[0])
    n_tok = len(sites[0].query_views) * sites[0].tokens_per_view
    rows = {"all": list(range(n_tok)), "camera": cam, "tokens": [r for r in range(n_tok) if r not in cam]}[sender_rows]
    rows_t = torch.as_tensor(rows)
    # the traces keep whole sender heads and every head's camera rows, whatever the variant, so that
    # several variants on the same heads share them (path_patching_variants)
    sources: dict = {"clean": {site.name: _keep_heads(hs) for site, hs in pairs}}
    frozen: list[tuple[str, list[int] | None, list[int]]] = []   # (hook, heads or None = all, rows)
    if freeze_camera_rows and heads:
        first = min(layer for layer, _ in heads)
        n_heads = _num_heads(model, samples, sites[0])
        sender = _group_heads(heads)
        for layer in sorted(by_layer):
            if layer > first:
                frozen += [(name, None, [0]) for name in frame_pattern_names(model, layer)]
            if layer >= first:
                # the senders' own camera rows are frozen too unless they are part of the sent rows
                keep = [] if sender_rows == "tokens" else sender.get(layer, [])
                others = [h for h in range(n_heads) if h not in keep]
                if others:
                    frozen.append((by_layer[layer].name, others, cam))
        sources["corrupted"] = {name: (lambda x, n, r=r: x[:, :, r].detach().clone()) for name, _, r in frozen}

    def edits_fn(sl, traces, views):
        edits = [RowPatch(site.name, hs, rows, traces["clean"][site.name][:, :, rows_t]) for site, hs in pairs]
        edits += [RowPatch(name, hs, r, traces["corrupted"][name] if hs is None else traces["corrupted"][name][:, hs])
                  for name, hs, r in frozen]
        return edits

    return sources, edits_fn


def path_patching(model: HookedModel, samples: Sequence, heads: HeadSet, base: Baseline, *,
                  sender_rows: str = "all", freeze_camera_rows: bool = False, label: str = "",
                  batch_size: int = 8) -> RungResult:
    """Path patching from the sender ``heads`` to the camera token, in the corrupted run.

    The path, precisely:

    * **sender**: the global-attention patterns of ``heads``, taken from the clean run, in the query
      rows ``sender_rows``: ``"all"``, ``"camera"`` (only the camera tokens' rows: what the camera token
      of each view reads at the sender's layer) or ``"tokens"`` (every row but the camera tokens':
      what the patch and register tokens read);
    * **receivers frozen** (``freeze_camera_rows``): in every attention pattern from the first sender
      layer on -- the frame block of each later layer and the global blocks at and after it -- the
      camera tokens' query rows are set to their values in the corrupted run, except the rows the
      sender itself sends. The camera token then looks where it looked in the corrupted run and can
      be reached only through the *content* of the tokens it reads (their values), not by re-routing
      its attention.

    ``sender_rows="all"`` without freezing is plain activation patching (:func:`patching`,
    ``"clean->corrupted"``), through another code path (tested equal). Reported as the share of the
    gap closed.
    """
    return path_patching_variants(model, samples, heads, base, [(sender_rows, freeze_camera_rows)], label=label,
                                  batch_size=batch_size)[0]


def path_rung(sender_rows: str, freeze_camera_rows: bool) -> str:
    """The rung name of one path-patching variant, e.g. ``"path (tokens rows, camera frozen)"``."""
    return f"path ({sender_rows} rows{', camera frozen' if freeze_camera_rows else ''})"


def path_patching_variants(model: HookedModel, samples: Sequence, heads: HeadSet, base: Baseline,
                           variants: Sequence[tuple[str, bool]], *, label: str = "",
                           batch_size: int = 8) -> list[RungResult]:
    """:func:`path_patching` for several ``(sender_rows, freeze_camera_rows)`` variants on the same
    heads, sharing the traced clean and corrupted runs of each batch."""
    samples = list(samples)
    heads = [(int(a), int(b)) for a, b in heads]
    plans = [path_patching_plan(model, samples, heads, sender_rows=r, freeze_camera_rows=f) for r, f in variants]
    sources: dict = {}
    for src, _ in plans:   # same hook -> the same reducer in every plan (see path_patching_plan)
        for kind, reducers in src.items():
            sources.setdefault(kind, {}).update(reducers)
    runs = _scored_runs(model, samples, base.partners, "corrupted", sources,
                        lambda sl, tr, v: {k: (fn(sl, tr, v) if heads else []) for k, (_, fn) in enumerate(plans)},
                        batch_size)
    return [RungResult(path_rung(*v), label, heads, "restore", base, runs[k]) for k, v in enumerate(variants)]


# ----------------------------------------------------------------------------------------------
# Global -> frame conversion
# ----------------------------------------------------------------------------------------------

@dataclass
class FrameConversion:
    """Turn a global attention pattern into frame attention: zero every probability of a query on a key
    of another view and renormalise each row over its own view's keys.

    Because softmax restricted to a subset of keys is the full softmax renormalised over that subset,
    this equals frame attention computed with the global block's own weights (tested).
    ``tokens_per_view``: the site's token count per view; ``heads=None`` converts every head.
    """

    name: str
    tokens_per_view: int
    heads: Sequence[int] | None = None

    def __call__(self, pattern: Tensor, name: str) -> Tensor:
        n = pattern.shape[-1]
        if n % self.tokens_per_view or pattern.shape[-2] != n:
            raise ValueError(f"frame conversion at {name}: pattern {tuple(pattern.shape)} is not a square global "
                             f"pattern of views with {self.tokens_per_view} tokens each")
        view = torch.arange(n, device=pattern.device) // self.tokens_per_view
        same = (view[:, None] == view[None, :]).to(pattern.dtype)          # (N, N) block diagonal
        local = pattern * same
        local = local / local.sum(-1, keepdim=True).clamp_min(torch.finfo(pattern.dtype).tiny)
        if self.heads is None:
            return local
        out = pattern.clone()
        out[:, list(self.heads)] = local[:, list(self.heads)]
        return out


def conversion_edits(sites: Sequence[AttentionSite], layers: Sequence[int]) -> list[FrameConversion]:
    """One :class:`FrameConversion` per global site of ``layers`` (an empty list: no edit)."""
    missing = sorted(set(layers) - {s.layer for s in sites})
    if missing:
        raise ValueError(f"layers {missing} have no global attention site; layers: {sorted({s.layer for s in sites})}")
    return [FrameConversion(s.name, s.tokens_per_view) for s in sites if s.layer in set(layers)]


@dataclass
class ConversionSweep:
    """Frame conversion one layer at a time (``single[i]``: layer i only) and cumulatively from the
    first layer (``cumulative[k]``: layers 0..k)."""

    layers: list[int]
    single: list[RungResult]
    cumulative: list[RungResult]

    def curves(self, metric: str = "sampson", n_boot: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
        """``{"single" | "cumulative": (L, 3)}`` share of the gap opened with its interval, per layer."""
        return {k: np.array([[r.share(metric), *r.interval(metric, n_boot, seed)] for r in getattr(self, k)])
                for k in ("single", "cumulative")}


def conversion_sweep(model: HookedModel, samples: Sequence, base: Baseline, *, batch_size: int = 8) -> ConversionSweep:
    """Score the clean pairs with each global layer converted to frame attention, alone and cumulatively."""
    samples = list(samples)
    sites = _sites(model, samples)
    layers = sorted({s.layer for s in sites})

    def run(ls: Sequence[int], rung: str) -> RungResult:
        edits = conversion_edits(sites, ls)
        scores = _scored_run(model, samples, base.partners, "clean", None, lambda sl, tr, v: edits, batch_size)
        return RungResult(rung, f"layer{'s 0-' if rung == 'frame (cumulative)' else ' '}{ls[-1]}", [], "damage",
                          base, scores)

    single = [run([layer], "frame (single)") for layer in layers]
    first = RungResult("frame (cumulative)", f"layers 0-{layers[0]}", [], "damage", base, single[0].intervened)
    cumulative = [first] + [run(layers[:k + 1], "frame (cumulative)") for k in range(1, len(layers))]
    return ConversionSweep(layers, single, cumulative)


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


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}" if np.isfinite(x) else "nan"


def format_ladder(results: Sequence[RungResult], metric: str = "sampson", groups=None, seed: int = 0,
                  n_boot: int = 2000, max_rows: int = 16) -> Table:
    """A table: rung, head set, heads, mean intervened error, share of the gap [95 % interval], n."""
    header = ["rung", "head set", "heads", f"mean ({METRIC_UNITS[metric]})", "share of gap", "95% interval", "n"]
    rows = []
    for r in results:
        lo, hi = r.interval(metric, n_boot, seed, groups)
        rows.append([r.rung, r.label, str(len(r.heads)), _fmt(r.mean(metric)), _fmt(r.share(metric)),
                     f"[{_fmt(lo)}, {_fmt(hi)}]", str(r.n)])
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    text = "\n".join("  ".join(str(x).ljust(w) for x, w in zip(row, widths)) for row in [header, *rows])
    return Table(rows, header, max_rows=max_rows, text=text)


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------

def _bars(ax, rows: Sequence[RungResult], x: np.ndarray, width: float, metric: str, n_boot: int, seed: int,
          groups, **kw):
    vals = np.array([r.share(metric) for r in rows])
    ci = np.array([r.interval(metric, n_boot, seed, groups) for r in rows]).reshape(-1, 2)
    err = np.abs(np.stack([vals - ci[:, 0], ci[:, 1] - vals]))
    ax.bar(x, vals, width, yerr=np.nan_to_num(err), capsize=2, **kw)


def plot_ladder(results: Sequence[RungResult], matching: str, randoms: Sequence[str], metric: str = "sampson",
                n_boot: int = 1000, seed: int = 0, groups=None, ax=None):
    """Share of the gap per rung, the matching set beside each random set, with 95 % intervals."""
    import matplotlib.pyplot as plt

    rungs = list(dict.fromkeys(r.rung for r in results))
    labels = [matching, *randoms]
    if ax is None:
        _, ax = plt.subplots(figsize=(1.3 * len(rungs) + 2.5, 3.4))
    width = 0.8 / len(labels)
    colors = ["C3"] + ["0.45", "0.6", "0.75", "0.85"][:len(randoms)]
    for k, lab in enumerate(labels):
        rows = [next(r for r in results if r.rung == g and r.label == lab) for g in rungs]
        _bars(ax, rows, np.arange(len(rungs)) + (k - (len(labels) - 1) / 2) * width, width, metric, n_boot, seed,
              groups, color=colors[k % len(colors)], label=lab)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(rungs)))
    ax.set_xticklabels([g.replace("->", "\n-> ") for g in rungs], fontsize=9)
    ax.set_ylabel("share of the clean-corrupted gap")
    ax.set_title("damage: share opened; clean->corrupted: share closed", fontsize=10)
    ax.legend(fontsize=8, ncol=2)
    ax.figure.tight_layout()
    return ax.figure


def plot_layer_patching(results: Sequence[RungResult], metric: str = "sampson", n_boot: int = 1000, seed: int = 0,
                        groups=None, ax=None):
    """Per-layer patching bars: share of the gap closed (clean->corrupted) and opened (corrupted->clean)."""
    import matplotlib.pyplot as plt

    dirs = [d for d in PATCH_DIRECTIONS if any(r.rung == d for r in results)]
    labels = list(dict.fromkeys(r.label for r in results))
    if ax is None:
        _, ax = plt.subplots(figsize=(0.6 * len(labels) + 2.5, 3.2))
    width = 0.8 / len(dirs)
    for k, d in enumerate(dirs):
        rows = [next(r for r in results if r.rung == d and r.label == lab) for lab in labels]
        name = "clean -> corrupted: share closed" if d == "clean->corrupted" else "corrupted -> clean: share opened"
        _bars(ax, rows, np.arange(len(labels)) + (k - (len(dirs) - 1) / 2) * width, width, metric, n_boot, seed,
              groups, color=f"C{k}", label=name)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(labels)))
    ax.set_xticklabels([lab.replace("layer ", "") for lab in labels])
    ax.set_xlabel("layer (all heads of its global attention)")
    ax.set_ylabel("share of the gap")
    ax.legend(fontsize=8)
    ax.figure.tight_layout()
    return ax.figure


def plot_conversion(sweep: ConversionSweep, metrics: Sequence[str] = METRICS, n_boot: int = 1000, seed: int = 0,
                    axes=None):
    """Mean error with each global layer converted to frame attention, alone and cumulatively,
    against the clean and corrupted means; bands are 95 % intervals of the share, mapped back."""
    import matplotlib.pyplot as plt
    import matplotlib.ticker as mticker

    if axes is None:
        _, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.3), squeeze=False)
        axes = axes[0]
    base = sweep.single[0].base
    ok = base.clean.valid & base.corrupted.valid
    for ax, metric in zip(axes, metrics):
        c, x = base.clean.metric(metric)[ok].mean(), base.corrupted.metric(metric)[ok].mean()
        for k, (name, rows) in enumerate((("one layer", sweep.single), ("layers 0..i", sweep.cumulative))):
            means = [r.mean(metric) for r in rows]
            ci = np.array([r.interval(metric, n_boot, seed) for r in rows])
            ax.plot(sweep.layers, means, "o-", color=f"C{k}", label=name)
            ax.fill_between(sweep.layers, c + ci[:, 0] * (x - c), c + ci[:, 1] * (x - c), color=f"C{k}", alpha=0.2)
        ax.axhline(c, color="k", ls="--", lw=0.8, label="clean")
        ax.axhline(x, color="0.5", ls=":", lw=1.0, label="view 2 unrelated")
        ax.set_xlabel("global layer converted to frame attention")
        ax.set_ylabel(f"mean {'root Sampson error' if metric == 'sampson' else 'rotation error'} "
                      f"({METRIC_UNITS[metric]})")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(mticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(mticker.FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(mticker.NullFormatter())
    axes[0].legend(fontsize=8)
    axes[0].figure.tight_layout()
    return axes[0].figure


__all__ = ["ABLATIONS", "PATCH_DIRECTIONS", "SENDER_ROWS", "METRICS", "LADDER_RUNGS", "Scores", "Baseline",
           "baseline", "RungResult", "mean_patterns", "rung_runs", "ablation", "patching", "layer_patching",
           "RowPatch", "camera_rows", "frame_pattern_names", "path_patching_plan", "path_patching",
           "path_patching_variants", "path_rung", "FrameConversion", "conversion_edits", "ConversionSweep",
           "conversion_sweep", "run_ladder", "matching_vs_random_claims", "format_ladder", "plot_ladder",
           "plot_layer_patching", "plot_conversion"]
