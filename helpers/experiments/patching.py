"""Activation patching on cross-view attention (chapters 6 and 10): runs with view 2 replaced by an
unrelated view, and the clean patterns of chosen heads pasted back into them.

* :func:`corrupt_partners`, :func:`corrupted_views`: the "corrupted" input of each pair (view 2 of the
  nearest pair from another scene); :func:`corrupted_run` scores it against the clean pair's truth
  (:mod:`helpers.scoring`): how much the cameras depend on view 2 at all.
* :func:`scored_runs` (one variant: :func:`scored_run`; views: :func:`batch_views`; a reducer:
  :func:`keep_heads`): trace the unedited clean / corrupted / partner run of each batch, then score
  edited runs of it; every patching here and in chapter 10's ladder runs on it.
* :class:`HeadPatch`: the edit, whole heads or some query rows of them (chapter 10's path patching).
* :func:`patching_effects` (one set: :func:`patching_effect`) -> :class:`PatchingResult`, and
  :func:`format_patching`: how much of the clean geometry each head set restores.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from helpers.data.pairs import views_from_samples
from helpers.experiments.knockout import HeadSet, format_value, group_heads
from helpers.models import model_device
from helpers.models.hooks import HookedModel
from helpers.scoring import PairScores, score_prediction, score_runs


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


def corrupted_views(samples: Sequence, partners: Sequence[int], device="cpu", sl: slice = slice(None)) -> Tensor:
    """Views of the pairs ``samples[sl]`` with view 2 replaced by view 2 of each one's partner pair
    (``partners[i]``, an index into ``samples``: an unrelated view)."""
    idx = range(len(samples))[sl]
    out = views_from_samples([samples[i] for i in idx], device)
    out[:, 1] = views_from_samples([samples[partners[i]] for i in idx], device)[:, 1]
    return out


def batch_views(samples: Sequence, sl: slice, kind: str, partners: Sequence[int], device) -> Tensor:
    """Views of one batch: ``"clean"`` (the pair), ``"corrupted"`` (view 2 of the partner pair,
    :func:`corrupted_views`) or ``"partner"`` (the whole partner pair)."""
    idx = range(len(samples))[sl]
    if kind == "clean":
        return views_from_samples([samples[i] for i in idx], device)
    if kind == "partner":
        return views_from_samples([samples[partners[i]] for i in idx], device)
    if kind == "corrupted":
        return corrupted_views(samples, partners, device, sl)
    raise ValueError(f"view kind must be 'clean', 'corrupted' or 'partner'; got {kind!r}")


EditsFn = Callable[[slice, Mapping[str, dict], Tensor], list]
VariantsFn = Callable[[slice, Mapping[str, dict], Tensor], Mapping[object, list]]


def scored_runs(model: HookedModel, samples: Sequence, partners: Sequence[int], target: str,
                sources: Mapping[str, Mapping[str, Callable]] | None, variants_fn: VariantsFn,
                batch_size: int = 8, *, scored: Sequence[str] = ()) -> dict[object, PairScores]:
    """:func:`helpers.scoring.score_runs` of the ``target`` views of every batch, once per variant of
    ``variants_fn(batch slice, traces, views) -> {variant: edits}``, where ``traces[kind][hook name]``
    holds what ``sources[kind][hook name]`` (a reducer) kept from an unedited run of the ``kind`` views
    (:func:`batch_views`) of the same batch; the traces are computed once per batch and shared by the
    variants. The source runs of the kinds in ``scored`` are scored too, under the key ``("traced", kind)``
    (untraced where that kind has no reducer)."""
    samples = list(samples)
    device = model_device(model)
    traced: dict[str, list[PairScores]] = {kind: [] for kind in scored}

    def variants(sl, views):
        traces = {}
        for kind, reducers in (sources or {}).items():
            if reducers:
                pred, traces[kind] = model.run_with_trace(batch_views(samples, sl, kind, partners, device),
                                                          list(reducers), reduce=dict(reducers))
            elif kind in traced:
                pred, traces[kind] = model(batch_views(samples, sl, kind, partners, device)), {}
            if kind in traced:
                traced[kind].append(score_prediction(pred, samples[sl]))
        return variants_fn(sl, traces, views)

    runs = score_runs(model, samples, variants, views=lambda sl: batch_views(samples, sl, target, partners, device),
                      batch_size=batch_size)
    return {**runs, **{("traced", kind): PairScores.concat(parts) for kind, parts in traced.items()}}


def scored_run(model: HookedModel, samples: Sequence, partners: Sequence[int], target: str,
               sources: Mapping[str, Mapping[str, Callable]] | None = None, edits_fn: EditsFn | None = None,
               batch_size: int = 8) -> PairScores:
    """:func:`scored_runs` with one variant, ``edits_fn(batch slice, traces, views) -> edits``."""
    fn = (lambda sl, tr, v: {"": edits_fn(sl, tr, v) if edits_fn is not None else []})
    return scored_runs(model, samples, partners, target, sources, fn, batch_size)[""]


def keep_heads(hs: Sequence[int]) -> Callable[[Tensor, str], Tensor]:
    """A reducer keeping the patterns of heads ``hs`` (a copy) of a traced run."""
    return lambda x, name: x[:, list(hs)].detach().clone()


def corrupted_run(model: HookedModel, samples: Sequence, partners: Sequence[int] | None = None,
                  batch_size: int = 8) -> PairScores:
    """The unedited model on each pair with view 2 replaced by an unrelated view (:func:`corrupt_partners`),
    scored against the *original* pair's ground truth: how much the cameras depend on view 2 at all."""
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else list(partners)
    return scored_run(model, samples, partners, "corrupted", batch_size=batch_size)


@dataclass
class HeadPatch:
    """Replace the pattern of ``heads`` (None: every head) at hook ``name`` by ``value``, in the query
    ``rows`` (None: every row): ``value (B, len(heads), len(rows) or Nq, Nk)``.

    With ``rows=None`` the same edit as :class:`~helpers.models.hooks.Patch` with a ``(1, heads, 1, 1)``
    head selector, but storing only the patched heads (a full VGGT pattern is ~0.5 GB per layer, and
    ``Patch`` needs a value of the pattern's whole shape). Rows not listed are untouched.
    """

    name: str
    heads: Sequence[int] | None
    value: Tensor
    rows: Sequence[int] | None = None

    def __call__(self, pattern: Tensor, name: str) -> Tensor:
        heads = list(range(pattern.shape[1])) if self.heads is None else list(self.heads)
        out = pattern.clone()
        if self.rows is None:
            if self.value.shape[-2:] != pattern.shape[-2:] or self.value.shape[0] != pattern.shape[0]:
                raise ValueError(f"patch value {tuple(self.value.shape)} does not fit pattern {tuple(pattern.shape)} "
                                 f"at {name}")
            out[:, heads] = self.value.to(pattern.device, pattern.dtype)
            return out
        want = (pattern.shape[0], len(heads), len(self.rows), pattern.shape[-1])
        if tuple(self.value.shape) != want:
            raise ValueError(f"row patch value {tuple(self.value.shape)} does not fit {want} at {name} "
                             f"(pattern {tuple(pattern.shape)})")
        rows = torch.as_tensor(list(self.rows), device=pattern.device)
        value = self.value.to(pattern.device, pattern.dtype)
        for k, h in enumerate(heads):
            out[:, h, rows] = value[:, k]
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
                     partners: Sequence[int] | None = None, corrupted: PairScores | None = None,
                     batch_size: int = 8) -> list[PatchingResult]:
    """Patch the clean attention patterns of each head set into the corrupted run of each pair.

    For pair i: the clean run sees (view 1, view 2); the corrupted run (view 1, view 2 of pair
    ``partners[i]``, an unrelated scene, :func:`corrupt_partners`); the patched run is the corrupted
    run with the whole post-softmax pattern of every head of the set (at every cross-view site of its
    layer) replaced by the clean run's. The patterns carry *where* each token looks (the
    correspondences); the values still come from the unrelated view. All three are scored against
    pair i's ground truth. The clean and corrupted runs are shared by all sets (one traced clean run
    records every needed head, and is the clean score), so each set costs one forward pass.
    ``corrupted``: a :func:`corrupted_run` of the same samples, partners and ``batch_size``, reused
    instead of running it again.

    Returns:
        one :class:`PatchingResult` per head set, in order.
    """
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else list(partners)
    if corrupted is not None and len(corrupted.errors) != len(samples):
        raise ValueError(f"corrupted run has {len(corrupted.errors)} pairs, samples {len(samples)}")
    sets = {n: [(int(a), int(b)) for a, b in hs] for n, hs in head_sets.items()}
    union = group_heads([lh for hs in sets.values() for lh in hs])
    hw = tuple(np.asarray(samples[0].images).shape[1:3])
    sites = [st for st in model.attention_sites(2, hw) if st.layer in union]
    # keep only the needed heads' clean patterns (a full VGGT pattern is ~0.5 GB per layer)
    sources = {"clean": {st.name: keep_heads(union[st.layer]) for st in sites}}
    cols = {n: [(st.name, groups[st.layer], [union[st.layer].index(h) for h in groups[st.layer]])
                for st in sites if st.layer in groups] for n, groups in ((n, group_heads(hs)) for n, hs in sets.items())}

    def variants(sl, traces, views):
        out: dict = {} if corrupted is not None else {("corrupted",): []}
        for n in sets:
            out[("patched", n)] = [HeadPatch(name, hs, traces["clean"][name][:, c]) for name, hs, c in cols[n]]
        return out

    runs = scored_runs(model, samples, partners, "corrupted", sources, variants, batch_size, scored=("clean",))
    c = runs[("traced", "clean")]
    x = runs[("corrupted",)] if corrupted is None else corrupted
    return [PatchingResult(n, sets[n], c.errors, x.errors, runs[("patched", n)].errors,
                           c.valid & x.valid & runs[("patched", n)].valid) for n in sets]


def patching_effect(model: HookedModel, samples: Sequence, head_set: HeadSet, *, name: str = "",
                    partners: Sequence[int] | None = None, batch_size: int = 8) -> PatchingResult:
    """:func:`patching_effects` for one head set."""
    return patching_effects(model, samples, {name: head_set}, partners=partners, batch_size=batch_size)[0]


def format_patching(results: Sequence[PatchingResult], digits: int = 3) -> str:
    """A plain-text table: head set, size, median clean / corrupted / patched error, gap, gap closed."""
    lines = [f"{'head set':<28} {'heads':>5} {'clean':>7} {'corrupt':>8} {'patched':>8} {'gap px':>7} {'closed':>7}"]
    for r in results:
        lines.append(f"{r.head_set:<28} {len(r.heads):>5} {format_value(r.median_clean, digits):>7} "
                     f"{format_value(r.median_corrupted, digits):>8} {format_value(r.median_patched, digits):>8} "
                     f"{format_value(r.median_corrupted - r.median_clean, digits):>7} "
                     f"{format_value(r.gap_closed, digits):>7}")
    return "\n".join(lines)


__all__ = ["corrupt_partners", "corrupted_views", "batch_views", "scored_runs", "scored_run", "keep_heads",
           "corrupted_run", "HeadPatch", "PatchingResult", "patching_effects", "patching_effect", "format_patching"]
