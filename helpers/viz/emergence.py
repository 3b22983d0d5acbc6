"""Chapter 9's figures: the measurements of :mod:`helpers.experiments.emergence` drawn on matplotlib axes
(nothing is measured here).

``plot_probe_heatmap(ax, records, constant_median)``: median probe error per snapshot and layer;
``plot_series(ax, series, onset)``: a quantity over steps with its 95% band, threshold and onset;
``plot_clears(ax, series, steps)``: which quantity is beyond its threshold at which snapshot;
``plot_onsets(ax, onsets, steps)``: the order of events.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.colors import ListedColormap, TwoSlopeNorm

from helpers.experiments.emergence import Onset, Series, SnapshotRecord

__all__ = ["plot_probe_heatmap", "plot_series", "plot_clears", "plot_onsets"]


def plot_probe_heatmap(ax, records: Sequence[SnapshotRecord], constant_median: float):
    """Median probe error per (snapshot, layer): one row per snapshot in step order (the snapshots are
    log-spaced, so the rows are a log-spaced steps axis), blue below the constant F, red above."""
    med = np.array([np.median(r.probe_err, 1) for r in records])            # (S, L)
    span = max(float(np.abs(med - constant_median).max()), 1e-6)
    norm = TwoSlopeNorm(vcenter=constant_median, vmin=constant_median - span, vmax=constant_median + span)
    im = ax.imshow(med, cmap="RdBu_r", norm=norm, aspect="auto", origin="lower", interpolation="nearest")
    ax.set_yticks(range(len(records)), [f"{r.name} ({r.step})" if r.name != f"step-{r.step}" else str(r.step)
                                        for r in records])
    ax.set(xlabel="layer", ylabel="snapshot (training step)",
           title=f"F probe: median test error (px); white = constant F ({constant_median:.2f})")
    ax.figure.colorbar(im, ax=ax, label="px")
    return im


def plot_series(ax, s: Series, onset_: Onset | None = None, color: str = "C0", label: str | None = None):
    """A series over steps (log axis, init at 1) with its 95% band, threshold and onset."""
    steps = np.maximum(s.steps, 1)
    iv = s.interval()
    ax.fill_between(steps, iv[:, 0], iv[:, 1], color=color, alpha=0.2, lw=0)
    ax.plot(steps, s.value, "o-", color=color, label=label or s.label)
    ax.axhline(s.threshold, color=color, ls=":", lw=1)
    if onset_ is not None and onset_.index is not None:
        ax.axvline(max(onset_.step, 1), color=color, ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("training step (init at 1)")


def plot_clears(ax, series_: Sequence[Series], all_steps: Sequence[int]):
    """Quantity x snapshot grid: below the threshold (white), beyond it on the full sample (light) or
    with the whole 95% interval beyond it (dark); grey where a quantity was not measured."""
    grid = np.full((len(series_), len(all_steps)), np.nan)
    for y, s in enumerate(series_):
        level = s.beyond(s.value).astype(float) + s.clears()
        for st, v in zip(s.steps, level):
            grid[y, list(all_steps).index(int(st))] = v
    cmap = ListedColormap(["white", "#9ecae1", "#08519c"])
    cmap.set_bad("0.85")
    ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=-0.5, vmax=2.5, aspect="auto", interpolation="nearest")
    ax.set_xticks(range(len(all_steps)), [str(s) for s in all_steps], rotation=45, fontsize=9)
    ax.set_yticks(range(len(series_)), [s.name for s in series_])
    ax.set_xticks(np.arange(len(all_steps) + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(len(series_) + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="0.6", lw=0.5)
    ax.tick_params(which="minor", length=0)
    ax.set(xlabel="training step", title="beyond the threshold: light = estimate, dark = whole interval")


def plot_onsets(ax, onsets: Sequence[Onset], all_steps: Sequence[int]):
    """The order of events: each quantity's onset (dot) and its 95% resampling interval (bar)."""
    top = max(all_steps) * 1.6
    for y, o in enumerate(onsets):
        lo = max(o.lo_step, 1) if np.isfinite(o.lo_step) else top
        hi = max(o.hi_step, 1) if np.isfinite(o.hi_step) else top
        ax.plot([lo, hi], [y, y], lw=6, alpha=0.35, color=f"C{y}", solid_capstyle="butt")
        if o.step is not None:
            ax.plot(max(o.step, 1), y, "o", color=f"C{y}", ms=8)
        else:
            ax.text(top, y, " none", va="center", fontsize=9)
    for st in all_steps:
        ax.axvline(max(st, 1), color="0.85", lw=0.8, zorder=0)
    ax.axvline(top, color="0.5", lw=0.8, ls=":")
    ax.set(xscale="log", yticks=range(len(onsets)), yticklabels=[o.name for o in onsets],
           xlabel="training step (init at 1; dotted: after the last snapshot)", title="order of events")
    ax.set_ylim(-0.6, len(onsets) - 0.4)
