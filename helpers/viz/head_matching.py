"""Figures of chapter 11's heads-as-matchers results (:mod:`helpers.experiments.head_matching`).

Each takes the results computed there (a :class:`~helpers.experiments.head_matching.HeadMatching`,
per-pair rows, comparisons) and draws them; no computation of its own.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from helpers.experiments.head_matching import HeadMatching

__all__ = ["CONFIG_COLOURS", "plot_pre_post", "plot_mutual", "plot_pairs_scatter", "plot_differences", "plot_matches"]

CONFIG_COLOURS = {"stereo": "C0", "small": "C1", "medium": "C2", "large": "C3"}


def plot_pre_post(ax, hm: HeadMatching, neighbourhood: bool = False, direction: int = 0):
    """Per layer, the best head's soft accuracy from the scores (softmax over the other view) and from the
    model's pattern (whole-row softmax), with the argmax accuracy (identical for both) and chance."""
    sfx = "3" if neighbourhood else ""
    for metric, style, lab in ((f"soft_pre{sfx}", "-o", "pre-softmax scores (softmax over view 2)"),
                               (f"soft_post{sfx}", "-s", "post-softmax pattern (whole row)"),
                               ("argmax_post", ":^", "argmax hit rate (pre = post)")):
        ax.plot(hm.layers, hm.per_layer(metric)[:, direction].numpy(), style, ms=4, label=lab)
    chance = float(hm.chance(f"soft_post{sfx}")[direction])
    ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance ({chance:.3f})")
    ax.set_xlabel("layer")
    ax.set_ylabel("mass on the true patch" + (" or its 3x3 neighbours" if neighbourhood else "") + "\n(best head)")
    ax.set_ylim(0, 1)
    return ax


def plot_mutual(axes, hm: HeadMatching, direction: int = 0):
    """Left: per layer, the best head's mutual fraction with its chance. Right: every head's accuracy over
    its mutual matches against over all its matches (colour: the mutual fraction)."""
    ax = axes[0]
    ax.plot(hm.layers, hm.per_layer("mutual_fraction")[:, direction].numpy(), "-o", ms=4, label="best head")
    ax.plot(hm.layers, hm.per_layer("mutual_fraction", "mean")[:, direction].numpy(), "--s", ms=3, label="mean head")
    ch = float(hm.chance("mutual_fraction")[direction])
    ax.axhline(ch, color="k", ls=":", lw=1, label=f"chance 1/P ({ch:.4f})")
    ax.set_xlabel("layer")
    ax.set_ylabel("fraction of sources that are mutual")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=9)
    ax = axes[1]
    a = hm.rate("argmax_post")[..., direction].flatten().numpy()
    mu = hm.rate("mutual_accuracy")[..., direction].flatten().numpy()
    fr = hm.rate("mutual_fraction")[..., direction].flatten().numpy()
    sc = ax.scatter(a, mu, c=fr, cmap="viridis", s=25, vmin=0)
    ax.plot([0, 1], [0, 1], color="gray", lw=1, ls="--")
    ax.axhline(float(hm.chance("mutual_accuracy")[direction]), color="k", ls=":", lw=1)
    ax.set_xlabel("accuracy, all argmax matches")
    ax.set_ylabel("accuracy, mutual matches only")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.figure.colorbar(sc, ax=ax, fraction=0.046, pad=0.04).set_label("mutual fraction")
    return axes


def plot_pairs_scatter(ax, rows_a: Sequence[dict], rows_b: Sequence[dict], key: str = "sampson",
                       floor: float = 0.01):
    """Per pair, method a's error (y) against b's (x), log axes, coloured by camera configuration;
    failures (no F) drawn at the top / right edge as crosses."""
    a = np.array([r[key] for r in rows_a], float)
    b = np.array([r[key] for r in rows_b], float)
    hi = float(np.nanmax(np.concatenate([a, b, [1.0]]))) * 2
    for cfg, col in CONFIG_COLOURS.items():
        sel = np.array([r["config"] == cfg for r in rows_a])
        if not sel.any():
            continue
        x, y = np.clip(b[sel], floor, None), np.clip(a[sel], floor, None)
        fail = ~np.isfinite(x) | ~np.isfinite(y)
        ax.scatter(x[~fail], y[~fail], s=18, color=col, label=cfg)
        ax.scatter(np.where(np.isfinite(x), x, hi)[fail], np.where(np.isfinite(y), y, hi)[fail], s=30,
                   color=col, marker="x")
    ax.plot([floor, hi], [floor, hi], color="gray", ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{rows_b[0]['method']}: {key} error")
    ax.set_ylabel(f"{rows_a[0]['method']}: {key} error")
    ax.legend(fontsize=9, title="below the diagonal: y is better", title_fontsize=9)
    return ax


def plot_differences(ax, comparisons: dict[str, dict], unit: str = "px"):
    """Paired median differences (matcher - baseline) with their bootstrap intervals, one bar per comparison."""
    labels = list(comparisons)
    d = np.array([comparisons[k]["diff"] for k in labels])
    lo = np.array([comparisons[k]["lo"] for k in labels])
    hi = np.array([comparisons[k]["hi"] for k in labels])
    y = np.arange(len(labels))
    ax.barh(y, d, color=["C2" if h < 0 else "C3" if l > 0 else "C7" for l, h in zip(lo, hi)])
    ax.errorbar(d, y, xerr=[d - lo, hi - d], fmt="none", ecolor="k", capsize=3)
    ax.axvline(0, color="k", lw=1)
    ax.set_yticks(y, [f"{k}\n(n={comparisons[k]['n']})" for k in labels], fontsize=9)
    ax.set_xlabel(f"paired median difference ({unit}); < 0: the attention matcher is better")
    return ax


def plot_matches(axes, sample, pts1: np.ndarray, pts2: np.ndarray, correct: np.ndarray | None = None,
                 patch_size: int | None = None, max_lines: int = 60, seed: int = 0):
    """The two views side by side on ``axes[0]`` with match lines (green: a true patch match, red: not)."""
    ax = axes if not isinstance(axes, (list, tuple, np.ndarray)) else np.atleast_1d(axes)[0]
    im1, im2 = np.asarray(sample.images[0]), np.asarray(sample.images[1])
    w = im1.shape[1]
    ax.imshow(np.concatenate([im1, im2], 1))
    idx = np.arange(len(pts1))
    if len(idx) > max_lines:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_lines, replace=False))
    for k in idx:
        ok = True if correct is None else bool(correct[k])
        ax.plot([pts1[k, 0], pts2[k, 0] + w], [pts1[k, 1], pts2[k, 1]], color="lime" if ok else "red", lw=0.8)
    if patch_size:
        for x in range(0, 2 * w + 1, patch_size):
            ax.axvline(x - 0.5, color="w", lw=0.2, alpha=0.5)
        for yv in range(0, im1.shape[0] + 1, patch_size):
            ax.axhline(yv - 0.5, color="w", lw=0.2, alpha=0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    return ax
