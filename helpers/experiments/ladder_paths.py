"""The finest rungs of chapter 10's ladder (:mod:`helpers.experiments.ladder`): path patching from
sender heads to the camera token, and global attention turned into frame attention.

* :func:`path_patching` (several variants sharing their traces: :func:`path_patching_variants`;
  what it traces and edits: :func:`path_patching_plan`): the clean patterns of the sender heads in
  the corrupted run, in some query rows only (:data:`SENDER_ROWS`), with the camera tokens' later
  attention frozen or not; edits are :class:`helpers.experiments.patching.HeadPatch` of query rows.
* :class:`FrameConversion`, :func:`conversion_edits`, :func:`conversion_sweep` -> :class:`ConversionSweep`:
  a global layer converted to frame attention, one at a time and cumulatively.

Scored, as every rung, by :func:`helpers.experiments.patching.scored_runs` against a
:class:`helpers.experiments.ladder.Baseline` (:class:`helpers.experiments.ladder.RungResult`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from helpers.experiments.knockout import HeadSet, group_heads
from helpers.experiments.ladder import Baseline, RungResult, global_sites, num_heads, site_heads
from helpers.experiments.patching import EditsFn, HeadPatch, keep_heads, scored_run, scored_runs
from helpers.models.hooks import AttentionSite, HookedModel

SENDER_ROWS = ("all", "camera", "tokens")


# ----------------------------------------------------------------------------------------------
# Path patching
# ----------------------------------------------------------------------------------------------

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
    sites = global_sites(model, samples)
    pairs = site_heads(sites, heads)
    by_layer = {s.layer: s for s in sites}
    cam = camera_rows(sites[0])
    n_tok = len(sites[0].query_views) * sites[0].tokens_per_view
    rows = {"all": list(range(n_tok)), "camera": cam, "tokens": [r for r in range(n_tok) if r not in cam]}[sender_rows]
    rows_t = torch.as_tensor(rows)
    # the traces keep whole sender heads and every head's camera rows, whatever the variant, so that
    # several variants on the same heads share them (path_patching_variants)
    sources: dict = {"clean": {site.name: keep_heads(hs) for site, hs in pairs}}
    frozen: list[tuple[str, list[int] | None, list[int]]] = []   # (hook, heads or None = all, rows)
    if freeze_camera_rows and heads:
        first = min(layer for layer, _ in heads)
        n_heads = num_heads(model, samples, sites[0])
        sender = group_heads(heads)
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
        edits = [HeadPatch(site.name, hs, traces["clean"][site.name][:, :, rows_t], rows=rows) for site, hs in pairs]
        edits += [HeadPatch(name, hs, traces["corrupted"][name] if hs is None else traces["corrupted"][name][:, hs],
                            rows=r) for name, hs, r in frozen]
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
    runs = scored_runs(model, samples, base.partners, "corrupted", sources,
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
    sites = global_sites(model, samples)
    layers = sorted({s.layer for s in sites})

    def run(ls: Sequence[int], rung: str) -> RungResult:
        edits = conversion_edits(sites, ls)
        scores = scored_run(model, samples, base.partners, "clean", None, lambda sl, tr, v: edits, batch_size)
        return RungResult(rung, f"layer{'s 0-' if rung == 'frame (cumulative)' else ' '}{ls[-1]}", [], "damage",
                          base, scores)

    single = [run([layer], "frame (single)") for layer in layers]
    first = RungResult("frame (cumulative)", f"layers 0-{layers[0]}", [], "damage", base, single[0].intervened)
    cumulative = [first] + [run(layers[:k + 1], "frame (cumulative)") for k in range(1, len(layers))]
    return ConversionSweep(layers, single, cumulative)


__all__ = ["SENDER_ROWS", "camera_rows", "frame_pattern_names", "path_patching_plan", "path_patching",
           "path_patching_variants", "path_rung", "FrameConversion", "conversion_edits", "ConversionSweep",
           "conversion_sweep"]
