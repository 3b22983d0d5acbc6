"""Learned priors under input perturbations (the study's section 5 and appendix E; chapter 7).

The perturbations:

* :func:`occlude` masks, in view 2, the patches that hold the matches of randomly chosen view-1
  patches, with their 3x3 patch neighbourhoods, in white (the study's occlusion experiment).
* lighting variants, repetition scenes and focal lengths are rendered by :mod:`helpers.data.synthetic.scenes`
  (``render_pair(..., lighting=(name1, name2), copies=k, focal_mm=f)``).

The methods compared on every perturbation (:func:`compare_methods`), each scored the same way by
:mod:`helpers.scoring` (a :class:`~helpers.scoring.PairScores` per method): the model (F from its
predicted cameras, :func:`~helpers.scoring.score_run`), SIFT + 8-point + RANSAC and SIFT + USAC MAGSAC
(OpenCV, :func:`~helpers.scoring.sift_rows`), and LoFTR (kornia, :class:`LoFTRMatcher`, through
:func:`~helpers.scoring.matcher_rows`) when its weights are present locally. A **failure** is an invalid
output or a Sampson error above 10 px at 518 px, as the study defines it
(:func:`helpers.scoring.failure_summary`); the median error is taken over successes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

from helpers import stats
from helpers.data.pairs import patch_correspondences, views_from_samples
from helpers.scoring import (PairScores, failure_summary, failure_threshold_px, matcher_rows, score_run,
                             sift_rows)

BASELINES = {"sift_ransac": "ransac", "sift_magsac": "magsac"}  # name -> OpenCV method of the SIFT baseline


# ----------------------------------------------------------------------------------------------
# occlusion
# ----------------------------------------------------------------------------------------------

@dataclass
class Occlusion:
    """An occluded copy of a pair and what was hidden.

    sample: the pair with view 2 partly painted white (cameras and ground truth unchanged).
    sources: ``(n,)`` view-1 patch indices whose matches were hidden.
    targets: bool ``(n, P2)``: the view-2 patches holding each source's matches.
    masked: bool ``(P2,)``: every view-2 patch painted (targets and their neighbourhoods).
    """

    sample: object
    sources: np.ndarray
    targets: np.ndarray
    masked: np.ndarray


def occlude(sample, patch_size: int, n_patches: int, rng: np.random.Generator, neighbourhood: int = 1,
            colour: int = 255, on_object: bool = True) -> Occlusion:
    """Hide the view-2 matches of ``n_patches`` random view-1 patches (and a (2k+1)^2 neighbourhood).

    Args:
        sample: a :class:`~helpers.data.PairSample`.
        patch_size: the model's patch size in pixels; the grid is row-major over (H // p, W // p).
        n_patches: how many view-1 patches with known correspondences to pick.
        rng: numpy generator (seeded by the caller).
        neighbourhood: k; 1 gives the study's 3x3 patch neighbourhoods.
        on_object: prefer source patches whose pixels see an object rather than the floor
            (``sample.ids`` > 1 where the renderer provides ids).
    """
    corr = np.asarray(patch_correspondences(sample, patch_size, "12"))
    candidates = np.flatnonzero(corr.any(1))
    if on_object and getattr(sample, "ids", None) is not None:
        ids = np.asarray(sample.ids[0])
        h, w = ids.shape[0] // patch_size, ids.shape[1] // patch_size
        obj = (ids[: h * patch_size, : w * patch_size] > 1).reshape(h, patch_size, w, patch_size).mean((1, 3))
        on = candidates[obj.reshape(-1)[candidates] > 0.5]
        candidates = on if len(on) >= n_patches else candidates
    if len(candidates) == 0:
        raise ValueError(f"pair {sample.meta.get('pair_id', '?')} has no patch with a known correspondence "
                         "to occlude: choose a pair with overlap")
    sources = np.sort(rng.choice(candidates, size=min(n_patches, len(candidates)), replace=False))
    targets = corr[sources]
    H2, W2 = sample.images[1].shape[:2]
    g2 = (H2 // patch_size, W2 // patch_size)
    grid = targets.any(0).reshape(g2)
    masked = grid.copy()
    for dy in range(-neighbourhood, neighbourhood + 1):
        for dx in range(-neighbourhood, neighbourhood + 1):
            shifted = np.zeros_like(grid)
            ys = slice(max(dy, 0), g2[0] + min(dy, 0))
            yd = slice(max(-dy, 0), g2[0] + min(-dy, 0))
            xs = slice(max(dx, 0), g2[1] + min(dx, 0))
            xd = slice(max(-dx, 0), g2[1] + min(-dx, 0))
            shifted[yd, xd] = grid[ys, xs]
            masked |= shifted
    images = np.array(sample.images, copy=True)
    pixel_mask = np.repeat(np.repeat(masked, patch_size, 0), patch_size, 1)
    images[1, : pixel_mask.shape[0], : pixel_mask.shape[1]][pixel_mask] = colour
    meta = dict(sample.meta, occluded_patches=int(masked.sum()))
    return Occlusion(replace(sample, images=images, meta=meta), sources, targets, masked.reshape(-1))


@torch.no_grad()
def matched_heads(model, sample, sources: np.ndarray, targets: np.ndarray, device="cpu") -> np.ndarray:
    """For each source patch: in which (layer, head) does its argmax attention land on a match?

    Forward direction (view-1 queries, view-2 keys) of every cross-view attention site, reduced
    inside the hook so only a ``(heads, n)`` bool survives per layer.

    Returns:
        bool ``(layers, heads, n)``; sum over the first two axes for "number of matching heads".
    """
    views = views_from_samples([sample], device)
    sites = [s for s in model.attention_sites(2, tuple(views.shape[-2:])) if s.covers(0, 1)]
    src = torch.as_tensor(sources, device=device)
    tgt = torch.as_tensor(targets, device=device)  # (n, P2)

    def reducer_for(site):
        def reduce(pattern, name):
            block = site.patch_block(pattern, 0, 1)[0]  # (heads, P1, P2)
            best = block[:, src].argmax(-1)  # (heads, n)
            return tgt.gather(1, best.T).T.cpu()  # (heads, n)
        return reduce

    _, trace = model.run_with_trace(views, [s.name for s in sites],
                                    reduce={s.name: reducer_for(s) for s in sites})
    return torch.stack([trace[s.name] for s in sites]).numpy()


# ----------------------------------------------------------------------------------------------
# methods, scored the same way
# ----------------------------------------------------------------------------------------------

class LoFTRMatcher:
    """LoFTR (kornia) loaded from a local checkpoint; kornia's own download is never used."""

    def __init__(self, weights: str | Path, device="cpu") -> None:
        from kornia.feature import LoFTR

        path = Path(weights).expanduser()
        if not path.is_file():
            raise FileNotFoundError(
                f"LoFTR weights not found at {path}. Download the outdoor LoFTR checkpoint that kornia "
                "uses (loftr_outdoor.ckpt, linked from kornia's LoFTR documentation) and pass its path.")
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state)
        self.net = LoFTR(pretrained=None)
        self.net.load_state_dict(state)
        self.net.eval().to(device)
        self.device = device

    @torch.no_grad()
    def match(self, img1: np.ndarray, img2: np.ndarray, min_confidence: float = 0.5):
        gray = [torch.from_numpy(np.asarray(im, np.float32).mean(-1) / 255.0)[None, None].to(self.device)
                for im in (img1, img2)]
        out = self.net({"image0": gray[0], "image1": gray[1]})
        keep = out["confidence"] >= min_confidence
        return out["keypoints0"][keep].cpu().numpy(), out["keypoints1"][keep].cpu().numpy()


def failure_whiskers(results: Sequence[dict], level: float = 0.95) -> np.ndarray:
    """``(2, len(results))`` distances below / above each result's failure rate to its Clopper-Pearson
    interval (matplotlib's ``yerr``), from the per-pair ``failed`` flags of :func:`compare_methods`."""
    out = np.zeros((2, len(results)))
    for j, r in enumerate(results):
        k, n = int(np.sum(r["failed"])), int(len(r["failed"]))
        if n:
            lo, hi = stats.binomial_interval(k, n, level)
            out[:, j] = (k / n - lo, hi - k / n)
    return out


def failure_table(scores: Mapping[str, PairScores], threshold_px: float) -> dict[str, dict]:
    """``{method: failure_summary(...) | {"errors", "valid", "threshold_px"}}`` of each method's scores
    (:func:`helpers.scoring.failure_summary`: ``failed (N,)`` invalid or above ``threshold_px``)."""
    return {name: dict(failure_summary(s.errors, s.valid, threshold_px), errors=s.errors, valid=s.valid,
                       threshold_px=threshold_px) for name, s in scores.items()}


def compare_methods(model, samples: Sequence, *, sift_upsample: int = 1, matcher: LoFTRMatcher | None = None,
                    device="cpu", threshold_px: float | None = None) -> dict[str, dict]:
    """Every method on the same pairs: :func:`failure_table` of the model, :data:`BASELINES` (SIFT on
    images ``sift_upsample`` times enlarged, since it finds few keypoints in the organism's small
    images) and, with a ``matcher``, LoFTR + MAGSAC.

    ``threshold_px``: default the study's 10 px scaled to the pairs' image width
    (:func:`helpers.scoring.failure_threshold_px`).
    """
    samples = list(samples)
    if threshold_px is None:
        threshold_px = failure_threshold_px(np.asarray(samples[0].images).shape[2])
    scores = {"model": score_run(model, samples, device=device)}
    for name, method in BASELINES.items():
        scores[name] = PairScores.from_rows(sift_rows(samples, method=method, upsample=sift_upsample))
    if matcher is not None:
        scores["loftr_magsac"] = PairScores.from_rows(matcher_rows(samples, matcher.match, "magsac",
                                                                   label="LoFTR+MAGSAC"))
    return failure_table(scores, threshold_px)
