# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: tags,-all
#     formats: ipynb,py:percent
#     notebook_metadata_filter: kernelspec,jupytext
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 4. Probing for the fundamental matrix
#
# Does a feed-forward reconstruction model *compute* two-view geometry on its way to the cameras
# it outputs, and if so, **where**? The study (its section 4.1 and appendix B) answers with
# *probes*. A probe is a small network trained, with the model frozen, to read one quantity out of
# one layer's representation. Here the quantity is the fundamental matrix $F$ of the input pair
# (chapter 1), which no model is ever trained to output. If a probe on layer $i$ predicts an $F$
# that puts ground-truth correspondences on their epipolar lines for pairs it never saw, the
# information that fixes the epipolar geometry is present at layer $i$; if it fails at layer
# $i-1$, the model built it in between.
#
# What is probed is the study's choice per architecture: the **camera token of the second view**
# after each layer for VGGT, DA3 and our organism (the world frame is view 0's camera, so view 1's
# token is where the relative pose must live), and the **patch-averaged features after each
# decoder block** for DUSt3R. The probe is a two-layer MLP (hidden width 512) or a linear map; its
# 9 outputs are read as $F$ (normalised to unit Frobenius norm, since $F$ is only defined up to
# scale) and it is trained on the **squared Sampson distance** of the ground-truth correspondences,
# with Adam (lr $10^{-4}$, step decay ×0.5 every 10 epochs), 30 epochs, early stopping on a
# validation split, and reported on the test split as the root Sampson error in pixels. No rank-2
# constraint is imposed, so whether the predicted $F$ is (close to) rank 2 is a second, free check.
#
# **Why controls matter.** A probe's error means little on its own. An MLP with 512 hidden units is
# a capable learner: it can map *anything* that varies across pairs (image brightness, the object's
# category) to whatever $F$ fits best on average. And the Sampson distance can be gamed: a single
# constant $3\times3$ matrix, fitted once for all pairs, already scores a few pixels, because the
# camera configurations of a dataset are alike and a near-degenerate $F$ (epipoles far away, lines
# through the image centre) is "roughly right" everywhere. So every curve in this chapter is drawn
# next to four controls the study does not show:
#
# * the **best constant F** (fitted with the same loss): what a probe that ignores its input can do;
# * **shuffled labels**: the same probe trained with the pairs' features and targets mismatched;
# * **random weights**: the same probe on the same architecture before training;
# * a **pose-constrained probe** that predicts a rotation and a translation direction and builds
#   $F = K_2^{-\top}[t]_\times R K_1^{-1}$ with the known intrinsics: it cannot game the metric with
#   a degenerate $F$, and its errors are in degrees.
#
# Everything is in `helpers.experiments.probing`; the heavy full-scale feature caching and probe training are
# `data_scripts/cache_features.py` and `data_scripts/train_probes.py`, whose output this chapter
# reads when `FEATURES` points at it.

# %% tags=["parameters"]
MODEL = "organism"      # "organism" | "vggt" | "dust3r" | "da3"
CHECKPOINT = None       # None: the shipped organism; a local path for the real models
SCALE = "ci"            # "ci" (about a minute on a laptop) | "full" (the study's scale)
DEVICE = "cpu"
SEED = 0
FEATURES = None         # a folder written by data_scripts/cache_features.py (ROOT/{train,val,test}, ...)
EPOCHS = None           # None: the study's 30
PROBE_SEEDS = 3         # probe training runs (initial weights, batch order) the claims are decided over
DATA = None             # a pair-format folder: make_synthetic.py's splits or real pairs (convert_*.py); None renders here
RESULTS = "../build/results"  # where chapters 4-7 record their verdicts on the study's claims

# %%
import numpy as np
import torch
import matplotlib.pyplot as plt
from pathlib import Path

from helpers.experiments import probing as P
from helpers.data import synthetic_split, synthetic_triplets
from helpers.data.real.folders import angle_bin_label, angle_bin_order, correspondence_kinds, data_kind, load_pairs
from helpers.models import load, load_or_untrained, model_resolution, untrained_twin

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())

EPOCHS = P.STUDY["epochs"] if EPOCHS is None else EPOCHS
DATA_KIND = "features" if FEATURES else data_kind(DATA)   # "synthetic" (rendered or make_synthetic.py's) or "pairs" (real)
BATCH = 32 if SCALE == "full" else 8     # the study gives none; ci has 40 training pairs
print(f"{EPOCHS} epochs, batch {BATCH}, lr {P.STUDY['lr']}, StepLR({P.STUDY['step_size']}, "
      f"{P.STUDY['gamma']}), MLP hidden {P.STUDY['hidden']}")

# %% [markdown]
# ## The model and its random-weights twin

# %%
features_root = Path(FEATURES) if FEATURES else None
if features_root is None:
    model, note = load_or_untrained(MODEL, CHECKPOINT)
    model = model.to(DEVICE)
    twin = untrained_twin(model, MODEL, seed=SEED + 1)[0].to(DEVICE)
    if note:
        print(note)
    if P.weights_fingerprint(model) == P.weights_fingerprint(twin):
        print("WARNING: the loaded weights equal the untrained snapshot: every curve below is a control")
    RES = model_resolution(model)       # the model's nominal input size (organism 96, VGGT 518, ...)
    print(f"{MODEL}: {model.num_layers} layers; probing {P.hook_kind(model)} at {RES} px")

# %% [markdown]
# ## Features and targets
#
# For each pair we keep one vector per layer and view (`helpers.experiments.probing.extract_layer_features`
# reads the standard hooks `layers.{i}.hook_camera_token`, or averages `layers.{i}.hook_features`
# for DUSt3R) and, as targets, 256 ground-truth correspondences subsampled from chapter 2's dense
# visibility-checked ones, plus $K$, the cameras and the ground-truth $F$. At `SCALE="ci"` the
# splits have one instance per category (40 pairs each); at full scale the study's 15/2/2.
#
# With `DATA` pointing at a folder of **real pairs** (`data_scripts/convert_middlebury.py`,
# `convert_dtu.py`, ...), the targets are the real pairs' ground-truth $F$ (from the calibration)
# and their ground-truth correspondences, whatever kind the dataset has (dense from depth or
# disparity, or SIFT matches verified by the ground-truth $F$). A folder with `train/` and `val/`
# subfolders trains the probes on its own pairs; a folder of one scene (a few views, as the
# sample data) would leak that scene between splits, so there the probes are trained on the
# synthetic training and validation splits and *tested on the real pairs*: a test of whether what
# the probe reads out of the camera token transfers to real images.

# %%
if features_root is not None:
    feats = {s: P.load_features(features_root / s) for s in ("train", "val", "test")}
    rand_dir = features_root / "random"
    rand = {s: P.load_features(rand_dir / s) for s in ("train", "val", "test")} if rand_dir.is_dir() else None
    print(f"read features of {feats['train'].info.get('model')} from {features_root}")
else:
    real = {}
    if DATA_KIND == "pairs":
        subs = {s: Path(DATA) / s for s in ("train", "val", "test") if (Path(DATA) / s).is_dir()}
        real = subs if {"train", "val"} <= set(subs) else {"test": Path(DATA)}
        for split in ("train", "val", "test"):
            print(f"{split}: {'real pairs from ' + str(real[split]) if split in real else 'synthetic (rendered)'}")
    feats, rand = {}, {}
    for split in ("train", "val", "test"):
        if split in real:   # at ci scale a few pairs per scene and angle bin (the study's bins)
            samples = load_pairs(real[split], per_bin=4 if SCALE == "ci" else None, seed=SEED, size=RES)
            print(f"{split}: {len(samples)} real pairs; ground-truth F from the calibration; correspondences: "
                  + "; ".join(correspondence_kinds(samples)))
        else:
            samples = synthetic_split(split, SCALE, root=DATA if DATA_KIND == "synthetic" else None,
                                      resolution=RES, seed=SEED)
        feats[split] = P.FeatureSet.from_samples(model, samples, num_points=256, seed=SEED, device=DEVICE)
        rand[split] = feats[split].with_model(twin, samples, device=DEVICE)   # the same targets, the twin's features
L = feats["train"].num_layers
print({s: len(f) for s, f in feats.items()}, "pairs;", L, "layers;",
      tuple(feats["train"].feats.shape[2:]), "(views, channels) per layer")

# %% [markdown]
# ## The loss, checked on the ground truth
#
# The probe predicts $F_n$ in *normalised* coordinates ($x_n = (x - c)\,s$ with the image centre
# $c$ and $s = 2/\max(H, W)$, Hartley's conditioning), but the loss and every reported number are
# the Sampson distance **in pixels** of $F = N^\top F_n N$. The ground-truth $F$ must score zero
# (on real pairs: the small residual of real matches, e.g. below 1 px for SIFT matches verified by
# it), and the best single constant $F$ is the first baseline.

# %% tags=["nbval-check-output"]
tg = {s: P.make_targets(f) for s, f in feats.items()}
Fn_gt = tg["test"].Nm.transpose(-1, -2).inverse() @ tg["test"].F_px @ tg["test"].Nm.inverse()
d = P.sampson_px(Fn_gt / Fn_gt.flatten(1).norm(dim=1)[:, None, None], tg["test"].x1, tg["test"].x2, tg["test"].s)
per_pair = (d.sqrt() * tg["test"].w).sum(1) / tg["test"].w.sum(1)
if DATA_KIND == "pairs":  # real matches are not exact: SIFT matches keep their (verified, < 1 px) residual
    print(f"{len(per_pair)} real test pairs; ground-truth F on their correspondences: median "
          f"{float(per_pair.median()):.3f} px, max {float(per_pair.max()):.3f} px")
else:
    print(f"{len(per_pair)} test pairs; ground-truth F scores below 1e-3 px on all: {bool(per_pair.max() < 1e-3)}")
Fc, _ = P.fit_constant_F(tg["train"], tg["val"], seed=SEED)
const = P.evaluate_probes(P.constant_probe(Fc), torch.zeros(1, len(tg["test"]), 1), tg["test"])
print(f"best constant F (fitted on train): test median {const['median'][0]:.2f} px, "
      f"mean {const['mean'][0]:.2f} px")

# %% [markdown]
# A constant matrix scores a few pixels on these images. That is the floor a probe must beat
# before its curve says anything about the model.
#
# ## All layers' probes in one pass
#
# `helpers.experiments.probing.train_probes` stacks the weights of all probes on a leading axis and applies
# them with one batched matrix product, so the 3L MLP probes below (the model's layers, the
# shuffled-label control and the random-weights control) train together; Adam updates every
# parameter element-wise, so this is exactly the computation of training each probe alone (a test
# checks it; `benchmarks/bench_probing.py` measures the speed-up). Two choices of ours the study
# does not state: inputs are standardised with the training split's statistics, and every probe
# starts at the best constant $F$ (its output bias; last-layer weights ×0.1), so it only has to
# learn what the features add. A small term pins the scale of the raw output, which the
# scale-free loss does not see.

# %%
results = P.run_probes(feats["train"], feats["val"], feats["test"], epochs=EPOCHS, batch_size=BATCH,
                       random_weights=None if not rand else (rand["train"], rand["val"], rand["test"]),
                       seed=SEED, device=DEVICE)
names = [n for n in ("mlp", "linear", "mlp_1epoch", "shuffled", "random_weights", "pose") if n in results]
print("layer " + " ".join(f"{n:>14s}" for n in names) + "   (median root Sampson, px, test split)")
for layer in range(L):
    print(f"{layer:5d} " + " ".join(f"{float(results[n]['median'][layer]):14.2f}" for n in names))
print(f"constant F: {float(results['constant']['median'][0]):.2f} px")

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
x = np.arange(L)
style = {"mlp": ("C0", "-", "MLP probe"), "linear": ("C1", "-", "linear probe"),
         "mlp_1epoch": ("C0", ":", "MLP, 1 epoch"), "shuffled": ("C3", "--", "shuffled labels"),
         "random_weights": ("C7", "--", "random weights"), "pose": ("C2", "-.", "pose-constrained")}
for stat, ax in zip(("median", "mean"), axes):
    for n in names:
        c, ls, lab = style[n]
        ax.plot(x, results[n][stat].numpy(), color=c, ls=ls, marker="o", ms=3, label=lab)
    ax.axhline(float(results["constant"][stat][0]), color="k", lw=1, ls=":", label="best constant F")
    ax.set(xlabel="layer", ylabel=f"{stat} root Sampson error (px)", title=f"{MODEL}: {stat} over test pairs")
axes[0].legend(fontsize=9)
plt.tight_layout()
plt.show()

# %% [markdown]
# ## The transition layer
#
# The study reads its curves as "a sudden improvement within a few layers": for VGGT and DA3 at
# layers 12-14 of 24, for DUSt3R already in the first decoder blocks. We locate the layer where
# the median error drops most from the previous layer, and ask whether the drop is larger than
# what the controls show.

# %%
mlp = results["mlp"]["median"]
t_layer = P.transition_layer(mlp)
drop = float(mlp[t_layer - 1] - mlp[t_layer]) if t_layer > 0 else 0.0
best_layer = int(results["mlp"]["val_loss"].argmin())   # chosen on validation, not on test
ctrl_best = min(float(results["constant"]["median"][0]),
                *(float(results[n]["median"].min()) for n in ("shuffled", "random_weights") if n in results))
print(f"transition layer {t_layer} of {L} (drop {drop:.2f} px); best layer on validation {best_layer}: "
      f"{float(mlp[best_layer]):.2f} px; best control {ctrl_best:.2f} px")

# %% [markdown]
# On real pairs the test error is also broken down by the study's angle bins (the angle between the
# two optical axes, upper edges 15°, 30°, ..., 120°): wider baselines move the epipoles and make a
# constant $F$ a worse guess. (Synthetic runs are split by camera configuration in chapter 5.)

# %%
test_meta = feats["test"].meta
if DATA_KIND == "pairs" and test_meta:
    bins = np.array([angle_bin_label(m.get("angle_deg", 0.0)) for m in test_meta])
    err_b, err_c = results["mlp"]["error"][best_layer].numpy(), results["constant"]["error"][0].numpy()
    print(f"{'angle bin':>12} {'pairs':>5} {'MLP, layer ' + str(best_layer):>13} {'constant F':>10}   (median root Sampson, px)")
    for b in sorted(set(bins), key=angle_bin_order):
        sel = bins == b
        print(f"{b:>12} {int(sel.sum()):>5} {float(np.median(err_b[sel])):13.2f} {float(np.median(err_c[sel])):10.2f}")

# %% [markdown]
# ## Is the predicted F rank 2?
#
# A fundamental matrix has rank 2: its smallest singular value is zero. The probe is not told so;
# if the representation really encodes epipolar geometry, the probe's $F$ should come out close
# to rank 2 anyway. The study reports $\sigma_3/\sigma_1$ reaching its minimum, about
# $2.5\times10^{-4}$, in the same layers as the error drop. We show the median over test pairs,
# in normalised coordinates (where a random $3\times3$ matrix has a ratio of order 0.1) and for the
# pixel-space $F$ (where the coordinate scaling alone makes the ratio small: the study does not say
# which it used). The pose-constrained probe is rank 2 by construction.

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for n in ("mlp", "linear", "shuffled", "random_weights"):
    if n in results:
        c, ls, lab = style[n]
        ax.semilogy(x, results[n]["sv_ratio"].median(1).values.numpy(), color=c, ls=ls, marker="o", ms=3, label=lab)
        if n == "mlp":
            ax.semilogy(x, results[n]["sv_ratio_px"].median(1).values.numpy(), color=c, ls=":",
                        label="MLP, pixel-space F")
ax.set(xlabel="layer", ylabel="median σ3/σ1", title="rank-2 check of the predicted F")
ax.legend(fontsize=9)
plt.show()
sv = results["mlp"]["sv_ratio"].median(1).values
print(f"MLP σ3/σ1 (normalised coords): min {float(sv.min()):.2e} at layer {int(sv.argmin())}; "
      f"pixel-space min {float(results['mlp']['sv_ratio_px'].median(1).values.min()):.2e}")

# %% [markdown]
# ## What the pose-constrained probe implies
#
# The constrained probe predicts a rotation (6D representation) and a translation direction and
# builds $F$ from them with the known $K$; it starts from the best *constant* pose, which is its
# control. An epipolar geometry fixes $R$ only up to the "twisted pair" and $t$ only up to sign,
# so the errors below take the nearer of the two. Compare the pixel errors with the degrees: a
# constant pose tens of degrees off still scores a few pixels at these image sizes.

# %%
pose, cpose = results["pose"], results["constant_pose"]
print(f"best constant pose: {float(cpose['median'][0]):6.2f} px, rotation "
      f"{float(cpose['rot_err'].median()):6.1f}°, translation direction {float(cpose['trans_err'].median()):5.1f}°")
for layer in range(L):
    print(f"layer {layer:2d}: {float(pose['median'][layer]):6.2f} px, rotation "
          f"{float(pose['rot_err'][layer].median()):6.1f}°, translation direction "
          f"{float(pose['trans_err'][layer].median()):5.1f}°")

# %% [markdown]
# ## Triplets: every pair of three views
#
# With three views, the token of view $j$ sees the other two; we probe the $F$ of each of the
# three pairs (0,1), (0,2) and (1,2) per layer (for a pair without the reference view, the probe
# reads both views' tokens). The study found comparable performance for all pairs. At ci scale we
# train on the training split's triplets and split the validation triplets into validation and
# test halves, to keep the run short.

# %%
tri_root = features_root / "triplets" if features_root is not None else None
if DATA_KIND == "pairs":
    tri = None
    print("triplets skipped: DATA holds pairs of real views, and the triplet experiment needs three views of a "
          "scene with ground truth for all three pairs (the synthetic triplets)")
elif tri_root is not None and tri_root.is_dir():
    tri = {s: P.load_features(tri_root / s) for s in ("train", "val", "test")}
elif features_root is None:
    tri_tr = P.FeatureSet.from_samples(model, synthetic_triplets("train", SCALE, resolution=RES, seed=SEED),
                                       num_points=128, seed=SEED, device=DEVICE)
    tri_va = P.FeatureSet.from_samples(model, synthetic_triplets("val", SCALE, resolution=RES, seed=SEED),
                                       num_points=128, seed=SEED, device=DEVICE)
    half = len(tri_va) // 2
    tri = {"train": tri_tr, "val": tri_va.subset(range(0, len(tri_va), 2)),
           "test": tri_va.subset(range(1, len(tri_va), 2))}
else:
    tri = None
if tri is not None:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    tri_res = {}
    for q, (i, j) in enumerate(tri["train"].pairs):
        r = P.run_probes(tri["train"], tri["val"], tri["test"], pair=q, variants=("mlp",), epochs=EPOCHS,
                         batch_size=BATCH, seed=SEED, device=DEVICE)
        tri_res[(i, j)] = r
        ax.plot(np.arange(L), r["mlp"]["median"].numpy(), marker="o", ms=3, label=f"F of views ({i},{j})")
        ax.axhline(float(r["constant"]["median"][0]), color=f"C{q}", ls=":", lw=1)
    ax.set(xlabel="layer", ylabel="median root Sampson (px)", title="triplets (dotted: constant F)")
    ax.legend(fontsize=9)
    plt.show()
    for (i, j), r in tri_res.items():
        print(f"pair ({i},{j}): best layer {int(r['mlp']['median'].argmin())}, "
              f"{float(r['mlp']['median'].min()):.2f} px (constant F {float(r['constant']['median'][0]):.2f} px)")

# %% [markdown]
# ## The study's numbers beside ours
#
# | | study (VGGT, DA3) | study (DUSt3R) | ours (this run) |
# |---|---|---|---|
# | where F becomes readable | layers 12-14 of 24, sudden drop | early decoder blocks | printed below |
# | trend after it | refined to the last layer | slight divergence at the end | printed below |
# | min σ3/σ1 | ≈ 2.5e-4, at the drop | — | printed below |
# | MLP vs linear | same trend, MLP lower and smoother | same | printed below |
# | 1 epoch | same trend, higher error | same | printed below |
# | controls | not reported | not reported | constant F, shuffled, random weights |

# %% [markdown]
# The measurements behind that table, as numbers only; whether each one reproduces the study is
# decided in the next section, by rules fixed before the run (a point estimate alone decides nothing).

# %%
def measurements():
    lin = results["linear"]["median"]
    one = results["mlp_1epoch"]["median"]
    err = results["mlp"]["error"][best_layer]
    d_c, lo_c, hi_c = P.paired_bootstrap(err, results["constant"]["error"][0], seed=SEED)
    lines = [
        f"model: {MODEL} ({feats['train'].info.get('checkpoint', CHECKPOINT) if features_root else CHECKPOINT or 'shipped'}), "
        f"{L} layers, {len(feats['train'])} training pairs, {EPOCHS} epochs, {len(err)} test pairs",
        f"MLP: {float(mlp[0]):.2f} px at layer 0, {float(mlp.min()):.2f} px at best; layer {best_layer} "
        f"(best on validation) {float(mlp[best_layer]):.2f} px; "
        f"largest drop at layer {t_layer} ({t_layer / max(L - 1, 1):.0%} of the depth; the study: 12-14 of 24, ~50-60%)",
        f"best probe minus best control: {float(mlp.min()) - ctrl_best:+.2f} px (medians); best layer minus "
        f"constant F on the same test pairs: {d_c:+.2f} px (95% pair-bootstrap interval {lo_c:+.2f} to {hi_c:+.2f})",
        *([f"same layer, trained minus random weights: "
            + "{:+.2f} px (95% interval {:+.2f} to {:+.2f})".format(
                *P.paired_bootstrap(err, results["random_weights"]["error"][best_layer], seed=SEED))]
          if "random_weights" in results else []),
        f"best layer, MLP minus linear probe: {float(mlp.min()) - float(lin.min()):+.2f} px (the study: MLP lower)",
        f"best layer, 1-epoch minus 30-epoch MLP: {float(one.min()) - float(mlp.min()):+.2f} px (the study: 1 epoch higher)",
        f"σ3/σ1 min {float(sv.min()):.1e} at layer {int(sv.argmin())}, {abs(int(sv.argmin()) - t_layer)} "
        f"layer(s) from the drop (the study: ≈2.5e-4, at the drop)",
    ]
    return lines


for line in measurements():
    print("-", line)

# %% [markdown]
# ## The claims, decided by rules fixed in advance
#
# Each claim of the study this chapter can test is a `helpers.claims.Claim` (written once, in
# `helpers.verdicts`): the statistic, what it is compared with, and a rule fixed before the run. Differences are **paired** (the same test
# pairs for both sides) and their 95 % intervals come from a bootstrap that resamples whole
# *scenes* (a scene's pairs share its object, so they are not independent). A claim is
# *reproduced* only when its interval lies on the claimed side and its p-value survives Holm's
# correction over the chapter's claims; *not reproduced* when the interval lies on the other side;
# *inconclusive* otherwise. "Middle layers" means relative depth 0.25-0.75 in every chapter
# (`claims.MIDDLE`). A location claim (where the drop is, where the rank-2 minimum is) presupposes
# that there is something to locate, so it is inconclusive unless the probe beats its controls.

# %% [markdown]
# A probe's curve also depends on its own training run (initial weights, batch order), not only on
# the pairs. So the claims are decided over `PROBE_SEEDS` runs of the MLP, linear and 1-epoch
# probes on the same features: the per-pair errors are averaged over the runs, the location of the
# drop is bootstrapped over pairs *and* runs, and a difference is supported only when every run
# puts it on the claimed side.

# %% tags=["nbval-check-output"]
from helpers import claims, verdicts

more_runs = P.run_probe_seeds(feats["train"], feats["val"], feats["test"],
                              seeds=[SEED + k for k in range(1, PROBE_SEEDS)], epochs=EPOCHS, batch_size=BATCH,
                              random_weights=None if not rand else (rand["train"], rand["val"], rand["test"]),
                              variants=("mlp", "linear", "mlp_1epoch"), device=DEVICE) if PROBE_SEEDS > 1 else []
print(f"{1 + len(more_runs)} probe runs; best MLP layer (on validation) per run:",
      [best_layer] + [int(r["mlp"]["val_loss"].argmin()) for r in more_runs])
ev = verdicts.probing_claims(**P.claim_inputs([results] + more_runs), groups=verdicts.scene_groups(feats["test"].meta),
                             model=MODEL, seed=SEED)
CKPT_TAG = (claims.checkpoint_tag(getattr(model, "checkpoint_path", CHECKPOINT)) if features_root is None
            else feats["train"].info.get("checkpoint_sha", "features-" + features_root.name))
claims.record("04", ev, RESULTS, MODEL, CKPT_TAG, Path(DATA).name if DATA else "synthetic", SCALE)
if DATA_KIND == "pairs":
    print(f"claims decided on {len(feats['test'])} real test pairs of {len(set(verdicts.scene_groups(feats['test'].meta)))} "
          f"scene(s) from {Path(DATA).name}, probes trained on {'real' if 'train' in real else 'synthetic'} pairs")
claims.format_table([{"chapter": "04", **e.as_dict()} for e in ev])

# %% [markdown]
# The curve behind those claims: the MLP probe's median error per layer for each training run
# (thin lines), and the 95 % bootstrap band (whole scenes resampled) of their per-pair mean, beside
# the best constant $F$ on the same pairs.

# %%
from helpers import stats

runs = [results] + more_runs
per_pair = np.stack([r["mlp"]["error"].numpy() for r in runs]).mean(0)   # (L, N): mean over the runs
groups = verdicts.scene_groups(feats["test"].meta)
band = np.array([stats.percentile_interval(stats.bootstrap(
    lambda idx, e=per_pair[layer]: np.nanmedian(e[idx], axis=1), per_pair.shape[1], n_boot=1000, seed=SEED,
    groups=groups)) for layer in range(L)])
fig, ax = plt.subplots(figsize=(6.5, 3.8))
for k, r in enumerate(runs):
    ax.plot(range(L), r["mlp"]["median"].numpy(), color="tab:blue", lw=0.8, alpha=0.6,
            label="one probe run" if k == 0 else None)
ax.fill_between(range(L), band[:, 0], band[:, 1], color="tab:blue", alpha=0.2,
                label=f"95% band of the mean over {len(runs)} runs ({len(set(groups))} scenes)")
ax.axhline(float(np.median(results["constant"]["error"][0].numpy())), color="k", ls="--", lw=1, label="best constant F")
ax.set(xlabel="layer", ylabel="median root Sampson (px)", title=f"{MODEL}: MLP probe per layer, test split")
ax.legend(fontsize=9)
plt.tight_layout()
plt.show()

# %% [markdown]
# **What reproduces and what does not.** The table above is the summary of this run; read it with
# the scale in mind. At `SCALE="ci"` the probes see 40 training pairs and are scored on 40 test pairs
# from a handful of scenes, so the intervals are wide and a location claim (which layer) is rarely
# decided: the ci run shows the *machinery*, the controls and the size of the uncertainty, and the
# full-scale run below is the one that can decide. The study's claim is about large models trained on millions of images and probes trained
# on thousands of pairs; the claim we can test with the organism is weaker: whether a tiny
# VGGT-shaped model trained on our synthetic scenes also carries its relative pose in the second
# camera token from some layer on. The controls change how the study's curves should be read: a
# probe's error must be compared with the constant-$F$ floor (a few pixels at these image sizes),
# not with zero, and the random-weights curve shows how much of any "emergence" a probe finds in an
# untrained network of the same shape. Run `data_scripts/cache_features.py` and
# `data_scripts/train_probes.py` at `--scale full`, then this chapter with `FEATURES=` that folder,
# for the full-scale numbers; on VGGT, DA3 or DUSt3R with `MODEL`/`CHECKPOINT` on a GPU.
#
# The full-scale run, on any machine (shards can run in parallel, anywhere; each resumes):
#
# ```bash
# for split in train val test; do
#   for i in 0 1 2 3; do
#     python data_scripts/cache_features.py --model organism --split $split --scale full \
#         --out features/organism/$split --shard $i/4 &
#     python data_scripts/cache_features.py --model organism --random-weights --split $split \
#         --scale full --out features/organism/random/$split --shard $i/4 &
#   done; wait
#   python data_scripts/cache_features.py --model organism --triplets --split $split --scale full \
#       --out features/organism/triplets/$split
# done
# python data_scripts/train_probes.py --features features/organism --out features/organism/report.json
# ```
#
# then this chapter with `-p FEATURES features/organism -p SCALE full`. For VGGT add
# `--model vggt --checkpoint PATH --resolution 518 --device cuda --fp16`.
#
# On real data, point `DATA` at converted pairs. The sample data in `../shared/data` (the
# Middlebury temple ring, 16 views of one object) and scikit-image's motorcycle pair have too few
# scenes to train a probe without leaking a scene between splits, so on them the probes are trained
# on synthetic pairs and tested on the real ones (the section "Features and targets"), and the
# triplet experiment is skipped. A converted DTU split (`convert_dtu.py --split train`, `val`,
# `test` into one folder) trains and tests on real pairs, as the study.

# %% [markdown]
# ## Exercises
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (a pixel error from a normalised F).** Probes and the constant $F$ live in
# normalised coordinates; their scores are in pixels. Score the best constant $F$ (`Fc`) on the
# first test pair by hand: write the $3\times3$ matrix $\mathbf N$ with $\mathbf x_n = \mathbf
# N\mathbf x$ ($x_n = (x - c)\,s$, $c = ((W-1)/2, (H-1)/2)$, $s = 2/\max(H, W)$), move `Fc` to
# pixels ($\mathbf x_{2n}^\top\mathbf F_n\mathbf x_{1n} = \mathbf x_2^\top(\mathbf N^\top\mathbf
# F_n\mathbf N)\mathbf x_1$), and give the mean over the pair's correspondences `x1_px, x2_px` of
# the root Sampson distance in pixels (chapter 1's formula, or `G.sampson_distance(...,
# squared=False)`).

# %%
from helpers import geometry as G
from helpers.exercises import (check, largest_drop_layer, mean_root_sampson_normalised, multiple_choice,
                               pixel_singular_value_ratio)

hw = tuple(int(v) for v in feats["test"].image_hw[0])           # (H, W) of the first test pair
ok = np.asarray(feats["test"].valid[0, 0], dtype=bool)
x1_px, x2_px = (np.asarray(feats["test"].pts[0, 0, v], dtype=float)[ok] for v in (0, 1))  # pixels
Fc_np = Fc.detach().double().cpu().numpy()
answer = None   # a number of pixels

# %%
check("Exercise 1", answer, mean_root_sampson_normalised(Fc_np, x1_px, x2_px, hw), rtol=1e-3,
      hint="the third column of N is (-s cx, -s cy, 1); F_px = N^T Fc N")

# %% tags=["hide-cell"]
H, W = hw
s = 2 / max(H, W)
N = np.array([[s, 0, -s * (W - 1) / 2], [0, s, -s * (H - 1) / 2], [0, 0, 1]])
answer = float(G.sampson_distance(x1_px, x2_px, N.T @ Fc_np @ N, squared=False).mean())
assert check("Exercise 1", answer, mean_root_sampson_normalised(Fc_np, x1_px, x2_px, hw), rtol=1e-3)
print(f"{answer:.3f} px; the chapter's float32 evaluation of the same pair: {float(const['error'][0, 0]):.3f} px")

# %% [markdown]
# **Exercise 2 (rank 2 in pixels).** The rank-2 figure shows $\sigma_3/\sigma_1$ of the pixel-space
# $F$ far below that of the normalised one. Take $\mathbf F_n = \mathbf I$, which is as far from
# rank 2 as a matrix gets ($\sigma_3/\sigma_1 = 1$), and compute $\sigma_3/\sigma_1$ of its
# pixel-space matrix $\mathbf N^\top\mathbf I\,\mathbf N$ for this chapter's images (`hw`). What does
# that say about a rank-2 check made in pixel coordinates?

# %%
answer = None   # a number

# %%
check("Exercise 2", answer, pixel_singular_value_ratio(np.eye(3), hw), rtol=1e-3,
      hint="np.linalg.svd(..., compute_uv=False) returns the singular values, largest first")

# %% tags=["hide-cell"]
H, W = hw
s = 2 / max(H, W)
N = np.array([[s, 0, -s * (W - 1) / 2], [0, s, -s * (H - 1) / 2], [0, 0, 1]])   # as in exercise 1
sv_px = np.linalg.svd(N.T @ np.eye(3) @ N, compute_uv=False)
answer = float(sv_px[-1] / sv_px[0])
assert check("Exercise 2", answer, pixel_singular_value_ratio(np.eye(3), hw), rtol=1e-3)
# N scales two coordinates by s ~ 1/W and leaves the third: its own singular values spread over a factor
# ~W, and N^T N over ~W^2. Any F_n looks "nearly rank 2" in pixels, so only the normalised ratio tests rank.

# %% [markdown]
# **Exercise 3 (a transition in a control).** The transition rule (the layer where the median error
# drops most from the previous layer) always returns a layer, even for a curve with nothing to find.
# Apply it by hand (numpy, not `P.transition_layer`) to the shuffled-label control,
# `results["shuffled"]["median"]`, and give that layer. How large is its drop next to the MLP's?
# This is why a location claim in this chapter presupposes that the probe beats its controls.

# %%
answer = None   # a layer index

# %%
check("Exercise 3", answer, largest_drop_layer(results["shuffled"]["median"]), rtol=0, atol=0,
      hint="the drop at layer l >= 1 is e[l-1] - e[l]; layer 0 has none")

# %% tags=["hide-cell"]
e_shuffled = results["shuffled"]["median"].numpy()
answer = int(np.argmax(e_shuffled[:-1] - e_shuffled[1:])) + 1
assert check("Exercise 3", answer, largest_drop_layer(results["shuffled"]["median"]), rtol=0, atol=0)
print(f"shuffled labels: largest drop at layer {answer}, "
      f"{float(e_shuffled[answer - 1] - e_shuffled[answer]):.2f} px; MLP: layer {t_layer}, {drop:.2f} px")

# %% [markdown]
# **Exercise 4 (why a constant scores a few pixels).** The best constant $F$, one matrix for
# every pair, scores a median of a few pixels on the test pairs. Why? Answer with one letter.
#
# * (a) The Sampson distance is bounded by the image size, so no $F$ can score much worse.
# * (b) The pairs' camera configurations are alike (cameras at similar distances turning about an
#   object), so one $F$ whose epipolar lines pass near every pair's points is roughly right for all
#   of them; and on images this small a few pixels is already a sizeable fraction of the width.
# * (c) The constant $F$ is fitted on the test pairs.
# * (d) The constant $F$ has rank 2, which makes its Sampson distance small.
#
# (Then: which control of this chapter cannot play that trick, and in what unit does it report?)

# %%
answer = None   # "a", "b", "c" or "d"

# %%
check("Exercise 4", answer, test=multiple_choice("4.4"),
      hint="the constant is fitted on the training split; what do the pairs have in common?")

# %% tags=["hide-cell"]
answer = "b"
assert check("Exercise 4", answer, test=multiple_choice("4.4"))
# The pose-constrained probe builds F from a rotation and a translation direction with the known K:
# it cannot output a degenerate F, and its errors are also in degrees (the best constant pose is tens of
# degrees off while scoring a few pixels).
