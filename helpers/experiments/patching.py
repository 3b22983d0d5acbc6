"""Activation patching on cross-view attention (chapters 6 and 10): runs with view 2 replaced by an
unrelated view, and the clean patterns of chosen heads pasted back into them.

* :func:`corrupt_partners`, :func:`corrupted_views`: the "corrupted" input of each pair (view 2 of the
  nearest pair from another scene); :func:`corrupted_run` scores it against the clean pair's truth
  (:mod:`helpers.scoring`): how much the cameras depend on view 2 at all.
* :class:`HeadPatch`: the edit, whole heads or some query rows of them (chapter 10's path patching).
* :func:`patching_effects` (one set: :func:`patching_effect`) -> :class:`PatchingResult`, and
  :func:`format_patching`: how much of the clean geometry each head set restores.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from helpers.data.pairs import views_from_samples
from helpers.experiments.knockout import HeadSet, format_value, group_heads
from helpers.models.hooks import HookedModel
from helpers.scoring import PairScores, score_prediction, score_run, score_runs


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


def corrupted_run(model: HookedModel, samples: Sequence, partners: Sequence[int] | None = None,
                  batch_size: int = 8) -> PairScores:
    """The unedited model on each pair with view 2 replaced by an unrelated view (:func:`corrupt_partners`),
    scored against the *original* pair's ground truth: how much the cameras depend on view 2 at all."""
    samples = list(samples)
    partners = corrupt_partners(samples) if partners is None else list(partners)
    views = corrupted_views(samples, partners)
    return score_run(model, samples, views=lambda sl: views[sl], batch_size=batch_size)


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
    sets = {n: [(int(a), int(b)) for a, b in hs] for n, hs in head_sets.items()}
    union = group_heads([lh for hs in sets.values() for lh in hs])
    clean: list[PairScores] = []

    def variants(sl, bad_views):
        clean_views = views_from_samples(samples[sl], bad_views.device)
        sites = [st for st in model.attention_sites(clean_views.shape[1], tuple(clean_views.shape[-2:]))
                 if st.layer in union]
        # keep only the needed heads' clean patterns (a full VGGT pattern is ~0.5 GB per layer)
        reduce = {st.name: (lambda x, n, h=union[st.layer]: x[:, h].detach().clone()) for st in sites}
        if sites:
            pred, trace = model.run_with_trace(clean_views, list(reduce), reduce=reduce)
        else:
            pred, trace = model(clean_views), {}
        clean.append(score_prediction(pred, samples[sl]))
        out: dict = {("corrupted",): []}
        for n, hs in sets.items():
            groups = group_heads(hs)
            out[("patched", n)] = [HeadPatch(st.name, groups[st.layer],
                                             trace[st.name][:, [union[st.layer].index(h) for h in groups[st.layer]]])
                                   for st in sites if st.layer in groups]
        return out

    runs = score_runs(model, samples, variants, views=lambda sl: corrupted_views(samples, partners, sl=sl),
                      batch_size=batch_size)
    c, x = PairScores.concat(clean), runs[("corrupted",)]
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


__all__ = ["corrupt_partners", "corrupted_views", "corrupted_run", "HeadPatch", "PatchingResult", "patching_effects",
           "patching_effect", "format_patching"]
