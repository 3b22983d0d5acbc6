"""Figures of chapter 6's knockouts (:mod:`helpers.experiments.knockout`).

* :func:`plot_effects`: the study's bar figure, median Sampson error increase per locality and head set;
* :func:`plot_pair_scatter`: clean against knocked-out error per pair;
* :func:`show_localities`: one source patch and what each locality zeroes for it on the target view.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from helpers.data.pairs import DIRECTIONS, direction_views
from helpers.experiments.knockout import (HEAD_SET_ORDER, LOCALITIES, LOCALITY_TITLES, EffectTable,
                                          correspondence_maps, locality_mask)


def plot_effects(tables: Sequence[EffectTable], title: str = "", axes=None):
    """Bar plots like the study's figure: one panel per locality, bars per head set, one colour per
    direction; the whiskers are 95 % pair-bootstrap intervals of each median increase."""
    import matplotlib.pyplot as plt

    locs = [loc for loc in LOCALITIES if any(t.locality == loc for t in tables)]
    names = [n for n in HEAD_SET_ORDER if any(t.head_set == n for t in tables)]
    names += sorted({t.head_set for t in tables} - set(names))
    dirs = [d for d in DIRECTIONS if any(t.direction == d for t in tables)]
    if axes is None:  # two panels a row: legible in the book's column
        cols = min(2, len(locs))
        rows = -(-len(locs) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.6 * rows), squeeze=False)
        for ax in axes.flat[len(locs):]:
            ax.axis("off")
        axes = list(axes.flat)
    else:
        fig = axes[0].figure
    width = 0.8 / max(1, len(dirs))
    for ax, loc in zip(axes, locs):
        for k, d in enumerate(dirs):
            vals, lo, hi = [], [], []
            for n in names:
                t = next((t for t in tables if t.locality == loc and t.direction == d and t.head_set == n), None)
                vals.append(np.nan if t is None else t.median_delta)
                a, b = (np.nan, np.nan) if t is None else t.median_delta_interval()
                lo.append(vals[-1] - a)
                hi.append(b - vals[-1])
            x = np.arange(len(names)) + (k - (len(dirs) - 1) / 2) * width
            ax.bar(x, vals, width, label=f"{d[0]}->{d[1]}")
            ax.errorbar(x, vals, yerr=np.nan_to_num([lo, hi]), fmt="none", ecolor="k", elinewidth=0.8, capsize=2)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([n.replace(" (", "\n(") for n in names], rotation=45, ha="right", fontsize=9)
        ax.set_title(LOCALITY_TITLES[loc])
    for ax in axes[::2]:
        ax.set_ylabel("median Sampson error increase (px)")
    axes[0].legend(fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_pair_scatter(tables: Sequence[EffectTable], locality: str = "whole_head", direction: str | None = None,
                      ax=None):
    """Per pair: clean against knocked-out Sampson error (px, log axes), one colour per head set, for one
    locality (and direction: default the first). Points above the diagonal got worse."""
    import matplotlib.pyplot as plt

    chosen = [t for t in tables if t.locality == locality]
    if not chosen:
        raise ValueError(f"no knockout of locality {locality!r}; have {sorted({t.locality for t in tables})}")
    direction = direction or chosen[0].direction
    chosen = [t for t in chosen if t.direction == direction]
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.5))
    lo, hi = np.inf, 0.0
    for t in chosen:
        ok = t.both_valid
        ax.scatter(t.clean[ok], t.intervened[ok], s=14, alpha=0.75, label=f"{t.head_set} (n={int(ok.sum())})")
        if ok.any():
            lo, hi = min(lo, t.clean[ok].min(), t.intervened[ok].min()), max(hi, t.clean[ok].max(), t.intervened[ok].max())
    if np.isfinite(lo) and hi > 0:
        lim = (max(lo * 0.8, 1e-3), hi * 1.25)
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set(xscale="log", yscale="log", xlim=lim, ylim=lim)
    ax.set(xlabel="clean Sampson error (px)", ylabel="after the knockout (px)",
           title=f"{LOCALITY_TITLES[locality]} knockout, {direction[0]}->{direction[1]}, per pair")
    ax.legend(fontsize=9)
    return ax



def show_localities(sample, patch_size: int, source_patch: int | None = None, direction: str = "12",
                    block_size: int = 5, axes=None):
    """Figure: one source patch and, on the target view, what each locality zeroes for it.

    ``source_patch`` defaults to the matched source patch with the most target patches nearest the
    image centre. Returns the figure.
    """
    import matplotlib.pyplot as plt

    src, dst = direction_views(direction)
    corr = correspondence_maps([sample], patch_size, direction)[0]
    h, w = np.asarray(sample.images).shape[1:3]
    grid = (h // patch_size, w // patch_size)
    if source_patch is None:
        rc = np.stack(np.divmod(np.arange(corr.shape[0]), grid[1]), 1)
        dist = np.abs(rc - (np.array(grid) - 1) / 2).sum(1)
        matched = corr.any(1).numpy()
        if not matched.any():
            raise ValueError("this pair has no patch correspondences")
        source_patch = int(np.where(matched, dist, np.inf).argmin())
    if axes is None:
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    fig = axes[0].figure
    img = np.asarray(sample.images)
    r, c = divmod(source_patch, grid[1])
    axes[0].imshow(img[src])
    axes[0].add_patch(plt.Rectangle((c * patch_size - 0.5, r * patch_size - 0.5), patch_size, patch_size,
                                    fill=False, ec="red", lw=2))
    axes[0].set_title(f"view {src + 1}: source patch {source_patch}")
    for ax, loc in zip(axes[1:], ("image_map", "block", "patch")):
        m = locality_mask(corr, loc, grid, block_size)[source_patch].reshape(grid).float().numpy()
        ax.imshow(img[dst])
        up = np.kron(m, np.ones((patch_size, patch_size)))
        ax.imshow(np.ma.masked_where(up == 0, up), cmap="autumn", alpha=0.55, vmin=0, vmax=1)
        ax.set_title(f"view {dst + 1}: {LOCALITY_TITLES[loc]} ({int(m.sum())} keys)")
    for ax in axes:
        ax.set_xticks([]), ax.set_yticks([])
    fig.tight_layout()
    return fig
