"""Learned priors under input perturbations (the study's section 5 and appendix E; chapter 7).

The perturbations:

* :func:`occlude` masks, in view 2, the patches that hold the matches of randomly chosen view-1
  patches, with their 3x3 patch neighbourhoods, in white (the study's occlusion experiment).
* lighting variants, repetition scenes and focal lengths are rendered by :mod:`helpers.data.synthetic.scenes`
  (``render_pair(..., lighting=(name1, name2), copies=k, focal_mm=f)``).

The methods compared on every perturbation, each scored the same way (:func:`summarize`): the
model (F from its predicted cameras), SIFT + 8-point + RANSAC, SIFT + USAC MAGSAC (OpenCV), and
LoFTR (kornia) when its weights are present locally. A **failure** is an invalid output or a
Sampson error above 10 px, as the study defines it; the median error is taken over successes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from helpers import stats

FAILURE_PX = 10.0  # the study's failure threshold on the Sampson error, at its 518 px images
STUDY_WIDTH_PX = 518


def failure_threshold_px(width: int) -> float:
    """The study's 10 px failure threshold scaled to an image ``width`` px wide (the same fraction of
    the image: 10 px at 518 px is ~1.9 px at 96 px)."""
    if width <= 0:
        raise ValueError(f"image width must be positive, got {width}")
    return FAILURE_PX * width / STUDY_WIDTH_PX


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
    from helpers.data import patch_correspondences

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
    from helpers.data import views_from_samples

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

def mean_root_sampson(F: np.ndarray, sample) -> float:
    """Mean root Sampson distance (px) of ``F`` on the pair's ground-truth correspondences:
    :func:`helpers.scoring.sampson_rms`, the per-pair score every chapter uses."""
    from helpers.scoring import sampson_rms

    return sampson_rms(sample.pts1, sample.pts2, F)


@torch.no_grad()
def model_errors(model, samples: Sequence, batch_size: int = 8, device="cpu") -> tuple[np.ndarray, np.ndarray]:
    """Sampson error (px) of the F from the model's predicted cameras, and validity, per pair."""
    from helpers.data import views_from_samples
    from helpers.experiments.knockout import pair_errors

    errors, valid = [], []
    for start in range(0, len(samples), batch_size):
        chunk = samples[start:start + batch_size]
        pred = model(views_from_samples(chunk, device))
        e, v = pair_errors(pred, chunk)
        errors.append(e)
        valid.append(v)
    return np.concatenate(errors), np.concatenate(valid)


BASELINES = ("sift_ransac", "sift_magsac")


def baseline_errors(samples: Sequence, method: str = "sift_ransac", upsample: int = 1,
                    threshold_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SIFT matches then F by OpenCV: ``"sift_ransac"`` (8-point inside RANSAC) or ``"sift_magsac"``.

    The classical baseline of chapter 3 (:func:`helpers.scoring.sift_rows`) as arrays.
    upsample: SIFT runs on images enlarged by this factor (points scaled back), since it finds
        few keypoints in the small images the organism uses; 1 = the images as the model sees them.
    Returns ``(errors (N,), valid (N,))``; no F (too few matches, RANSAC failure) is invalid.
    """
    from helpers.scoring import sift_rows

    cv_method = {"sift_ransac": "ransac", "sift_magsac": "magsac"}
    if method not in cv_method:
        raise ValueError(f"unknown baseline {method!r}; choose one of {BASELINES}")
    rows = sift_rows(samples, method=cv_method[method], threshold=threshold_px, upsample=upsample)
    errors = np.array([r["sampson"] for r in rows], float).reshape(len(samples))
    return errors, np.isfinite(errors)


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


def matcher_errors(samples: Sequence, matcher: LoFTRMatcher, threshold_px: float = 1.0):
    """Errors and validity of LoFTR matches + MAGSAC, scored as :func:`baseline_errors`."""
    from helpers.geometry.matching import estimate_fundamental

    errors = np.full(len(samples), np.nan)
    valid = np.zeros(len(samples), bool)
    for i, s in enumerate(samples):
        pts1, pts2 = matcher.match(s.images[0], s.images[1])
        if len(pts1) < 8:
            continue
        F, _ = estimate_fundamental(pts1, pts2, method="magsac", threshold=threshold_px)
        if F is not None and np.all(np.isfinite(F)):
            errors[i] = mean_root_sampson(F, s)
            valid[i] = np.isfinite(errors[i])
    return errors, valid


def summarize(errors: np.ndarray, valid: np.ndarray, threshold_px: float = FAILURE_PX) -> dict:
    """Median error over successes and the failure rate (invalid or error > ``threshold_px``)."""
    errors, valid = np.asarray(errors, float), np.asarray(valid, bool)
    success = valid & (errors <= threshold_px)
    return dict(n=int(len(errors)),
                failure_rate=float(1.0 - success.mean()) if len(errors) else float("nan"),
                median_px=float(np.median(errors[success])) if success.any() else float("nan"),
                median_all_valid_px=float(np.median(errors[valid])) if valid.any() else float("nan"))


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


def compare_methods(model, samples: Sequence, *, sift_upsample: int = 1, matcher: LoFTRMatcher | None = None,
                    device="cpu", threshold_px: float | None = None) -> dict[str, dict]:
    """Every method on the same pairs: ``{method: summarize(...) | {"errors", "valid", "failed"}}``.

    ``failed (N,)`` bool: invalid, or Sampson error above ``threshold_px`` (default: the study's 10 px
    scaled to the pairs' image width, :func:`failure_threshold_px`).
    """
    samples = list(samples)
    if threshold_px is None:
        threshold_px = failure_threshold_px(np.asarray(samples[0].images).shape[2])
    results = {"model": model_errors(model, samples, device=device)}
    for method in BASELINES:
        results[method] = baseline_errors(samples, method, upsample=sift_upsample)
    if matcher is not None:
        results["loftr_magsac"] = matcher_errors(samples, matcher)
    return {name: dict(summarize(e, v, threshold_px), errors=e, valid=v, failed=~(v & (e <= threshold_px)),
                       threshold_px=threshold_px) for name, (e, v) in results.items()}
