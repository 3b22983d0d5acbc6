"""Figures of chapter 10's ladder (:mod:`helpers.experiments.ladder`, :mod:`helpers.experiments.ladder_paths`).

* :func:`plot_ladder`: share of the clean-corrupted gap per rung, matching vs random head sets;
* :func:`plot_layer_patching`: the same per layer, both patching directions;
* :func:`plot_conversion`: the global -> frame conversion sweep against the clean and corrupted means.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from helpers.experiments.ladder import METRIC_UNITS, METRICS, PATCH_DIRECTIONS, RungResult
from helpers.experiments.ladder_paths import ConversionSweep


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
