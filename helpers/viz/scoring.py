"""Chapter 3's descriptive pieces: the model zoo, training logs, cameras and epipolar lines.

* :func:`model_summaries` / :func:`format_models`: sizes and layer layouts of VGGT-1B, DUSt3R, DA3 and
  the organism (built on the ``meta`` device: no memory, no weights).
* :func:`read_log` / :func:`plot_training`: the organism's training log (``data_scripts/train_organism.py``).
* :func:`plot_cameras`: ground-truth vs predicted cameras from above; :func:`plot_epipolar`: epipolar
  lines of the true and a predicted F (:mod:`helpers.scoring`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from helpers.geometry import to_numpy
from helpers.models import da3, dust3r, vggt
from helpers.scoring import CONFIGS, relative_pose
from helpers.tables import Table


def model_summaries(organism=None) -> list[dict]:
    """Sizes and layer layouts of VGGT-1B, DUSt3R (512 DPT), DA3 (small, large) and the organism.

    Parameters are counted on models built on the ``meta`` device (no memory, no weights): the
    parts implemented in ``helpers.models`` (VGGT: aggregator + camera head; the official
    checkpoint's dense and track heads add ~0.13 B). A model whose code is unavailable is skipped.
    """
    rows = []
    try:
        with torch.device("meta"):
            m = vggt.VGGT(vggt.PRESETS["1b"])
        c = vggt.PRESETS["1b"]
        rows.append({"model": "VGGT-1B", "params_M": sum(p.numel() for p in m.parameters()) / 1e6,
                     "layers": c.depth, "width": c.embed_dim, "heads": c.num_heads, "patch": c.patch_size,
                     "input": c.img_size, "layout": f"DINOv2 ViT-L encoder, then {c.depth} x (frame block + "
                     "global block); camera token + 4 registers per view; camera head (4-block trunk, 4 iterations)"})
    except Exception as err:  # pragma: no cover - optional
        rows.append({"model": "VGGT-1B", "layout": f"unavailable ({err})"})
    try:
        cfg = dust3r.CONFIGS["DUSt3R_ViTLarge_BaseDecoder_512_dpt"]
        with torch.device("meta"):
            m = dust3r.DUSt3R(cfg)
        rows.append({"model": "DUSt3R 512 DPT", "params_M": sum(p.numel() for p in m.parameters()) / 1e6,
                     "layers": cfg.dec_depth, "width": cfg.dec_embed_dim, "heads": cfg.dec_num_heads,
                     "patch": cfg.patch_size, "input": cfg.img_size[0],
                     "layout": f"shared ViT-L encoder ({cfg.enc_depth} blocks), two decoders of {cfg.dec_depth} "
                     "blocks (self-attention + cross-attention to the other view); point maps, no camera token"})
    except Exception as err:  # pragma: no cover
        rows.append({"model": "DUSt3R 512 DPT", "layout": f"unavailable ({err})"})
    for preset in ("da3-small", "da3-large"):
        try:
            net = da3.build_da3_net(preset, device="meta")
            vit = net.backbone.pretrained
            n = len(vit.blocks)
            rows.append({"model": preset.upper(), "params_M": sum(p.numel() for p in net.parameters()) / 1e6,
                         "layers": n, "width": vit.embed_dim, "heads": vit.blocks[0].attn.num_heads,
                         "patch": 14, "input": 504,
                         "layout": f"one DINOv2 ViT; from block {vit.alt_start} on, odd blocks attend across "
                         "views (global), even ones within a view; camera decoder on the camera token"})
        except Exception as err:  # pragma: no cover
            rows.append({"model": preset.upper(), "layout": f"unavailable ({type(err).__name__})"})
    if organism is not None:
        c = organism.cfg
        rows.append({"model": "organism", "params_M": organism.num_parameters() / 1e6, "layers": c.depth,
                     "width": c.dim, "heads": c.num_heads, "patch": c.patch_size, "input": c.image_size,
                     "layout": f"conv stem, then {c.depth} x (frame block + global block) (VGGT's blocks); "
                     f"camera token + {c.num_register_tokens} registers per view; MLP camera head, "
                     "point and track heads"})
    return rows


def format_models(rows: list[dict]) -> Table:
    body = [[r["model"], f"{r['params_M']:.4g}" if "params_M" in r else "-", r.get("layers", "-"),
             r.get("width", "-"), r.get("heads", "-"), r.get("patch", "-"), r.get("input", "-")] for r in rows]
    return Table(body, ["model", "params (M)", "layers", "width", "heads", "patch", "input px"])


def read_log(path) -> list[dict]:
    """Rows of a training log written by ``data_scripts/train_organism.py`` (jsonl), one per step.

    A resumed run re-logs the steps after its last checkpoint; the later row of a step wins.
    """
    rows = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            rows[r["step"]] = r
    return [rows[k] for k in sorted(rows)]


def plot_training(rows: list[dict], axes=None):
    """Training losses (smoothed) and validation metrics against the step."""
    import matplotlib.pyplot as plt
    import matplotlib.ticker as mticker

    if axes is None:  # losses across the top, the two validation curves below: legible in one column
        fig = plt.figure(figsize=(10, 7.5))
        grid = fig.add_gridspec(2, 2)
        axes = [fig.add_subplot(grid[0, :]), fig.add_subplot(grid[1, 0]), fig.add_subplot(grid[1, 1])]
    train = [r for r in rows if "loss" in r]
    steps = np.array([r["step"] for r in train])

    def smooth(v, k=5):
        v = np.asarray(v, float)
        return np.convolve(v, np.ones(k) / k, mode="valid") if len(v) > k else v

    for key, label in (("quat", "rotation (quaternion L1)"), ("trans", "translation (Huber)"),
                       ("points0", "point map, view 1"), ("points1", "point map, view 2"),
                       ("track", "track (cross-entropy)")):
        v = smooth([r[key] for r in train])
        axes[0].plot(steps[len(steps) - len(v):], v, label=label)
    axes[0].set(xlabel="step", ylabel="training loss", yscale="log", title="training losses")
    axes[0].legend(fontsize=9)
    val = [r for r in rows if "val_rot_med" in r]
    vs = [r["step"] for r in val]
    bars = next((r for r in rows if any(k.startswith("baseline_") for k in r)), {})
    for k, c in enumerate(CONFIGS):
        key = f"val_rot_med_{c}"
        if val and key in val[0]:
            line, = axes[1].plot(vs, [r.get(key, np.nan) for r in val], "o-", ms=3, label=f"{c}")
            if f"baseline_constant_{c}" in bars and c != "stereo":
                axes[1].axhline(bars[f"baseline_constant_{c}"], ls="--", lw=1, color=line.get_color())
    axes[1].set(xlabel="step", ylabel="median rotation error (deg)", yscale="log",
                title="validation rotation error\n(dashed: best constant per configuration)")
    axes[1].legend(fontsize=9)
    if val:
        axes[2].plot(vs, [r["val_track_acc"] for r in val], "o-", ms=3)
    axes[2].set(xlabel="step", ylabel="exact patch hit rate", title="validation track-head accuracy")
    if len(steps) and steps.max() > 20 * max(1, steps.min()):
        for ax in axes:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(mticker.NullFormatter())   # decade labels only
    return axes


def _centres_and_axes(ext: np.ndarray):
    R, t = ext[..., :3], ext[..., 3]
    C = -(np.swapaxes(R, -1, -2) @ t[..., None])[..., 0]
    return C, R[..., 2, :]


def plot_cameras(ax, ext_gt, ext_pred, title: str = "", scale_to_gt: bool = True):
    """Top view (x-z plane of view 1's camera) of both cameras, ground truth vs predicted.

    Both in view 1's frame; the prediction's baseline is rescaled to the ground truth's (the
    organism's translation has its own scale), which leaves its direction and the rotation as predicted.
    """
    gt = np.stack([_rel(ext_gt, i) for i in range(2)])
    pr = np.stack([_rel(ext_pred, i) for i in range(2)])
    cg, zg = _centres_and_axes(gt)
    cp, zp = _centres_and_axes(pr)
    if scale_to_gt and np.linalg.norm(cp[1]) > 1e-9:
        cp = cp * np.linalg.norm(cg[1]) / np.linalg.norm(cp[1])
    L = 0.4 * max(np.linalg.norm(cg[1]), 1e-3)
    for c, z, col, lab in ((cg, zg, "k", "ground truth"), (cp, zp, "tab:red", "predicted")):
        ax.plot(c[:, 0], c[:, 2], "o", color=col, label=lab)
        for i in range(2):
            ax.annotate("", xy=(c[i, 0] + L * z[i, 0], c[i, 2] + L * z[i, 2]), xytext=(c[i, 0], c[i, 2]),
                        arrowprops=dict(arrowstyle="->", color=col))
            ax.text(c[i, 0], c[i, 2], f" {i + 1}", color=col, fontsize=9)
    pts = np.concatenate([cg, cp, cg + L * zg, cp + L * zp])[:, [0, 2]]
    mid, half = (pts.max(0) + pts.min(0)) / 2, (pts.max(0) - pts.min(0)).max() / 2 * 1.15 + 1e-3
    ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half), aspect="equal",
           xlabel="x (view-1 camera)", ylabel="z (forward)", title=title)


def _rel(ext, i):
    ext = np.asarray(to_numpy(ext), np.float64)
    R, t = relative_pose(ext[0], ext[i])
    return np.concatenate([R, t[:, None]], 1)


def plot_epipolar(axes, sample, F_pred, n: int = 8, seed: int = 0):
    """View 1 with ``n`` ground-truth points; view 2 with their true matches, the epipolar lines of
    the true F (dashed) and of the predicted F (solid)."""
    rng = np.random.default_rng(seed)
    pts1, pts2 = np.asarray(sample.pts1), np.asarray(sample.pts2)
    idx = rng.choice(len(pts1), size=min(n, len(pts1)), replace=False)
    F_gt = np.asarray(sample.F, np.float64)  # the pair's ground-truth F (x2^T F x1 = 0)
    h, w = sample.images.shape[1:3]
    axes[0].imshow(sample.images[0])
    axes[1].imshow(sample.images[1])
    colors = [f"C{i % 10}" for i in range(len(idx))]
    xs = np.array([-0.5, w - 0.5])
    for c, i in zip(colors, idx):
        axes[0].plot(*pts1[i], "o", color=c, ms=5)
        axes[1].plot(*pts2[i], "o", color=c, ms=5)
        x1 = np.array([*pts1[i], 1.0])
        for F, style in ((F_gt, "--"), (F_pred, "-")):
            if F is None or not np.isfinite(F).all():
                continue
            a, b, cc = F @ x1
            if abs(b) > 1e-12:
                axes[1].plot(xs, -(a * xs + cc) / b, style, color=c, lw=1)
    for ax in axes:
        ax.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5), xticks=[], yticks=[])
