"""Figures of chapter 5's attention-as-correspondence results, and its live explorer.

Every function draws results computed by :mod:`helpers.experiments.attention` (no measurement of
its own, except that the live explorer traces the layer a reader picks):

* :func:`plot_head_heatmap` -- the layer x head accuracy map of a :class:`HeadAccuracy` (study, fig. 4);
* :func:`plot_layer_curves` / :func:`plot_feature_curves` -- best head per layer / feature-NN
  accuracy per layer, with the chance and same-position baselines;
* :func:`plot_patch_attention` -- one source patch and each head's attention over the other view;
* :func:`attention_explorer` -- the same as an ipywidgets panel in a live kernel
  (:func:`is_interactive` says whether there is one); the static-HTML explorer that works without
  a kernel is :func:`helpers.viz.explorers.attention_explorer`.
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.patches import Rectangle
from torch import Tensor

from helpers.data.pairs import DIRECTION_LABELS, DIRECTIONS, direction_views
from helpers.experiments.attention import patch_attention, patch_maps_for
from helpers.experiments.attention_results import FeatureAccuracy, HeadAccuracy
from helpers.models import patch_geometry

__all__ = ["plot_head_heatmap", "plot_layer_curves", "plot_feature_curves", "plot_patch_attention",
           "is_interactive", "attention_explorer"]


def plot_head_heatmap(ax, acc: HeadAccuracy, direction: str = "12", subset: str = "all", vmax: float | None = None,
                      cmap: str = "viridis", colorbar: bool = True):
    """Draw ``acc``'s layer x head accuracy map (rows: layers, as the study) on ``ax``; returns the image.

    direction: "12", "21", "mean" or "min" (:meth:`HeadAccuracy.scores`); the white line on the colour
    bar marks chance."""
    t = acc.scores(direction, subset).numpy()
    d = acc.directions.index(direction) if direction in acc.directions else 0
    chance = float((acc.chance if subset == "all" else acc.disp_chance)[d])
    im = ax.imshow(t, aspect="auto", cmap=cmap, vmin=0.0,
                   vmax=vmax if vmax is not None else max(float(np.nanmax(t)), 1e-6),
                   interpolation="nearest")
    ax.set_xlabel("head")
    ax.set_ylabel("layer")
    step = max(1, len(acc.layers) // 12)
    ax.set_yticks(range(0, len(acc.layers), step), [str(x) for x in acc.layers[::step]])
    hstep = max(1, len(acc.heads) // 16)
    ax.set_xticks(range(0, len(acc.heads), hstep), [str(x) for x in acc.heads[::hstep]])
    name = DIRECTION_LABELS.get(direction, direction)
    sub = "" if subset == "all" else ", displaced"
    ax.set_title(f"{acc.label + ': ' if acc.label else ''}{name}{sub}\nchance {chance:.3f}",
                 fontsize=9)
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.ax.axhline(chance, color="w", lw=1.5)
        cb.set_label("argmax hit rate")
    return im


def plot_layer_curves(ax, results: Mapping[str, HeadAccuracy], direction: str = "12",
                      subset: str = "all", reduce: str = "max", baselines: bool = True):
    """Best (or mean) head per layer for each model in ``results``, with chance and the
    same-position guess of the first result as dashed lines."""
    k = DIRECTIONS.index(direction)
    first = None
    for label, r in results.items():
        first = first or r
        y = r.per_layer(reduce, subset)[:, k].numpy()
        ax.plot(r.layers, y, marker="o", ms=3, label=label)
    if baselines and first is not None:
        chance = float((first.chance if subset == "all" else first.disp_chance)[k])
        ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance ({chance:.3f})")
        if subset == "all":
            sp = float(first.same_position[k])
            ax.axhline(sp, color="gray", ls="--", lw=1, label=f"same-position guess ({sp:.3f})")
    ax.set_xlabel("layer")
    ax.set_ylabel(f"{'best' if reduce == 'max' else 'mean'} head accuracy")
    ax.set_title(f"{DIRECTION_LABELS[direction]}{'' if subset == 'all' else ', displaced'}", fontsize=9)
    ax.set_ylim(bottom=0)
    return ax


def plot_feature_curves(ax, results: Mapping[str, FeatureAccuracy], title: str = "",
                        subset: str = "all"):
    """Per-layer feature-NN accuracy (solid forward, dashed reverse), chance and same-position lines."""
    first = None
    for n, (label, r) in enumerate(results.items()):
        first = first or r
        color = f"C{n}"
        t = r.acc if subset == "all" else r.disp_acc
        ax.plot(r.layers, t[:, 0].numpy(), color=color, marker="o", ms=3, label=f"{label} F")
        ax.plot(r.layers, t[:, 1].numpy(), color=color, ls="--", marker="s", ms=3, label=f"{label} R")
    if first is not None:
        chance = float((first.chance if subset == "all" else first.disp_chance).mean())
        ax.axhline(chance, color="k", ls=":", lw=1, label=f"chance ({chance:.3f})")
        if first.same_position is not None and subset == "all":
            sp = float(first.same_position.mean())
            ax.axhline(sp, color="gray", ls="--", lw=1, label=f"same-position guess ({sp:.3f})")
    ax.set_xlabel("layer")
    ax.set_ylabel(f"NN within {first.radius:g} patches" if first else "accuracy")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=9)
    return ax


def plot_patch_attention(sample, attn: Mapping[str, Tensor], source: tuple[int, int], heads: Sequence[int],
                         patch_size: int, direction: str = "12", layer: int | None = None,
                         axes=None, fig_width: float = 11.0, targets: Mapping[str, Tensor] | None = None):
    """Static figure: the source patch in its view, then each head's attention over the other view.

    attn: :func:`helpers.experiments.attention.patch_attention` output; source: ``(row, col)`` of the source patch; heads: which
    heads to draw. Ground-truth target patches are outlined in white, each head's argmax in red.
    targets: the pair's ``{direction: (P, P)}`` bool patch maps
    (:func:`helpers.experiments.attention.patch_maps_for`); default: computed here (pass them when
    drawing the same pair many times).
    """
    src, dst = direction_views(direction)
    img_src, img_dst = np.asarray(sample.images[src]), np.asarray(sample.images[dst])
    h, w = img_dst.shape[:2]
    grid = (h // patch_size, w // patch_size)
    i = source[0] * grid[1] + source[1]
    if targets is None:
        grid_hw = (img_src.shape[0] // patch_size, img_src.shape[1] // patch_size)
        targets = patch_maps_for(sample, patch_size, grid_hw)
    targets = targets[direction][i]
    if axes is None:
        fig, axes = plt.subplots(1, 1 + len(heads), figsize=(fig_width, fig_width / (1 + len(heads)) + 0.6))
    axes = np.atleast_1d(axes)

    def box(ax, j, color, lw=1.5):
        r, c = divmod(int(j), grid[1])
        ax.add_patch(Rectangle((c * patch_size - 0.5, r * patch_size - 0.5), patch_size, patch_size,
                               fill=False, ec=color, lw=lw))

    axes[0].imshow(img_src)
    box(axes[0], i, "red", 2)
    axes[0].set_title(f"view {src + 1}: patch ({source[0]}, {source[1]})", fontsize=9)
    for ax, hd in zip(axes[1:], heads):
        a = attn[direction][hd, i].reshape(grid).numpy()
        ax.imshow(img_dst)
        ax.imshow(np.kron(a, np.ones((patch_size, patch_size))), cmap="magma", alpha=0.6,
                  extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        for j in torch.nonzero(targets).flatten().tolist():
            box(ax, j, "white", 1)
        box(ax, int(a.argmax()), "red", 1.5)
        hit = bool(targets[int(a.argmax())])
        ax.set_title(f"view {dst + 1}{'' if layer is None else f', layer {layer}'}, head {hd}"
                     f"\nmax {a.max():.2f} ({'hit' if hit else 'miss'})", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    return axes


def is_interactive() -> bool:
    """True in a live Jupyter session with ipywidgets (not under papermill/nbclient or a script).

    Jupyter Server starts kernels with ``JPY_SESSION_NAME`` set; papermill and nbclient do not.
    ``BOOK_INTERACTIVE=1`` / ``0`` overrides.
    """
    flag = os.environ.get("BOOK_INTERACTIVE")
    if flag is not None:
        return flag not in ("0", "", "false", "False")
    try:
        import ipywidgets  # noqa: F401  (optional: only its presence is asked)
        from IPython import get_ipython
    except ImportError:
        return False
    ip = get_ipython()
    return ip is not None and "IPKernelApp" in ip.config and "JPY_SESSION_NAME" in os.environ


def attention_explorer(model, sample, layers: Sequence[int] | None = None, patch_size: int | None = None):
    """A live ipywidgets panel (needs a kernel; :func:`helpers.viz.explorers.attention_explorer` is the
    static-HTML one): pick a view-1 patch (row/col sliders), a layer, a head and a direction;
    see that head's attention over the other view. Layers are traced on demand and cached.

    Returns the widget (display it), or None when ipywidgets is missing.
    """
    try:
        import ipywidgets as W
    except ImportError:
        return None

    hw = tuple(np.shape(sample.images)[1:3])
    ps, grid = patch_geometry(model, hw, patch_size)
    layers = list(layers) if layers is not None else sorted({s.layer for s in model.attention_sites(2, hw)})
    maps = patch_maps_for(sample, ps, grid)  # ground truth of this pair: computed once, not per slider move
    initial = layers[len(layers) // 2]
    cache = {initial: patch_attention(model, sample, initial, ps)}
    heads = next(iter(cache[initial].values())).shape[0]
    layer_w = W.SelectionSlider(options=layers, value=initial, description="layer")
    head_w = W.IntSlider(0, 0, heads - 1, description="head")
    row_w = W.IntSlider(grid[0] // 2, 0, grid[0] - 1, description="patch row")
    col_w = W.IntSlider(grid[1] // 2, 0, grid[1] - 1, description="patch col")
    dir_w = W.Dropdown(options=[("forward 1→2", "12"), ("reverse 2→1", "21")], value="12",
                       description="direction")
    out = W.Output()

    def draw(*_):
        layer = layer_w.value
        if layer not in cache:
            cache[layer] = patch_attention(model, sample, layer, ps)
        with out:
            out.clear_output(wait=True)
            fig, axes = plt.subplots(1, 2, figsize=(8, 4.2))
            plot_patch_attention(sample, cache[layer], (row_w.value, col_w.value), [head_w.value], ps,
                                 dir_w.value, layer, axes=axes, targets=maps)
            plt.show()

    for w in (layer_w, head_w, row_w, col_w, dir_w):
        w.observe(draw, names="value")
    draw()
    return W.VBox([W.HBox([layer_w, head_w, dir_w]), W.HBox([row_w, col_w]), out])
