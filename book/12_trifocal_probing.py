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
# # 12. Three views: trifocal probing
#
# Chapter 4 asked where a model's camera tokens come to hold the epipolar geometry of a *pair*.
# With three views there is more to hold. The fundamental matrix of views 1 and 2 says on which
# *line* of view 2 a point of view 1 must lie; knowing where the point sits in views 1 **and** 2
# fixes the 3D point, and with it the exact *point* it projects to in view 3. The object that
# does this for three views is the **trifocal tensor** $\mathcal T$ (Hartley & Zisserman,
# chapter 15): 27 numbers, defined up to scale, that depend on the three cameras only. The study
# ends by noting that multi-view representations "may also encode trifocal or multifocal
# tensors" and leaves probing them for future work. This chapter does it on the organism, which
# takes any number of views: we teach the tensor, check it against triangulation with OpenCV,
# and then probe every layer's camera tokens of a triplet for it, with a loss in pixels. The
# question is whether the three-view information appears in the **same layers** as the two-view
# one.

# %% tags=["parameters"]
MODEL = "organism"      # a camera-token model: "organism" | "vggt" | "da3"
CHECKPOINT = None       # None: the shipped organism; a local path for the real models
SCALE = "ci"            # "ci" (under a minute) | "medium" (every third full-scale triplet) | "full"
DEVICE = "cpu"
SEED = 0
DATA = None             # a folder of make_synthetic.py's triplet splits; None renders here
EPOCHS = None           # None: the study's 30
RESULTS = None          # a folder to record this chapter's claims in (None: not recorded)

# %%
import numpy as np
import torch
import matplotlib.pyplot as plt
import cv2

from helpers import geometry as G
from helpers.experiments import probing as P
from helpers.experiments import trifocal as TF
from helpers import claims, verdicts
from helpers.data import synthetic_triplets
from helpers.data.synthetic.splits import render_triplet_spec
from helpers.models import load_or_untrained, model_resolution, untrained_twin
from helpers.data.synthetic.scenes import triplet_specs

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())
EPOCHS = P.STUDY["epochs"] if EPOCHS is None else EPOCHS
BATCH = 8 if SCALE == "ci" else 32
if SCALE not in ("ci", "medium", "full"):
    raise ValueError(f"SCALE must be 'ci', 'medium' or 'full'; got {SCALE!r}")

# %% [markdown]
# ## The trifocal tensor of three cameras
#
# Move the world so that the first camera is $\mathbf P = [\mathbf I \mid \mathbf 0]$ (a projective
# change of coordinates, which does not change the images) and write the other two as
# $\mathbf P' = [\mathbf A \mid \mathbf a_4]$, $\mathbf P'' = [\mathbf B \mid \mathbf b_4]$. The
# tensor is three $3\times3$ matrices (H&Z eq. 15.1)
#
# $$\mathbf T_i = \mathbf a_i \mathbf b_4^\top - \mathbf a_4 \mathbf b_i^\top, \qquad i = 1, 2, 3,$$
#
# where $\mathbf a_i, \mathbf b_i$ are the columns of $\mathbf A, \mathbf B$ (and $\mathbf a_4 =
# \mathbf e'$, $\mathbf b_4 = \mathbf e''$ are the epipoles, the images of the first camera's
# centre). In index notation $T_i^{jk}$: $i$ belongs to view 1, $j$ to view 2, $k$ to view 3. It
# ties points $\mathbf x \leftrightarrow \mathbf x' \leftrightarrow \mathbf x''$ and lines
# $\mathbf l'$ through $\mathbf x'$, $\mathbf l''$ through $\mathbf x''$ together (H&Z table 15.1):
#
# * point-line-line: $x^i l'_j l''_k T_i^{jk} = 0$;
# * point-point-point: $[\mathbf x']_\times \big(\sum_i x^i \mathbf T_i\big) [\mathbf x'']_\times = \mathbf 0_{3\times3}$;
# * **point transfer**: $x''^k = x^i l'_j T_i^{jk}$ for any line $\mathbf l'$ through $\mathbf x'$
#   other than the epipolar line of $\mathbf x$; the best-conditioned choice is the line through
#   $\mathbf x'$ perpendicular to the epipolar line $\mathbf F_{21}\mathbf x$ (H&Z sec. 15.3).
#
# `helpers.geometry.trifocal` writes each of these out. We render one triplet, build $\mathcal T$ from its
# three cameras and transfer its ground-truth correspondences (points of view 0 that are seen,
# unoccluded, in views 1 and 2) into view 2. Point transfer is what triangulating the point from
# views 0 and 1 and projecting it into view 2 gives, so OpenCV's `cv2.triangulatePoints` followed
# by the projection is the cross-check (OpenCV has no trifocal tensor).

# %%
demo = render_triplet_spec(triplet_specs("test", "ci", seed=SEED, resolution=96)[1])
Ps = G.projection_matrix(torch.as_tensor(demo.K), torch.as_tensor(demo.extrinsics))       # (3, 3, 4)
T_demo = G.trifocal_from_cameras(Ps[0], Ps[1], Ps[2])                                       # (3, 3, 3)
x0, x1, x2 = (torch.as_tensor(p, dtype=torch.float64) for p in TF.triplet_correspondences(demo))
F01 = torch.as_tensor(G.fundamental_from_cameras(demo.K[0], demo.extrinsics[0], demo.K[1], demo.extrinsics[1]))
moved = G.transfer_point(T_demo, x0, x1, F01)
moved = moved[:, :2] / moved[:, 2:]
Xh = cv2.triangulatePoints(Ps[0].numpy(), Ps[1].numpy(), x0.numpy().T, x1.numpy().T)
x2_cv = Ps[2].numpy() @ Xh
x2_cv = (x2_cv[:2] / x2_cv[2]).T

# %% tags=["nbval-check-output"]
print(f"triplet {demo.meta['triplet_id']}: {len(x0)} correspondences seen in all three views")
print(f"T: shape {tuple(T_demo.shape)}, unit norm {float(T_demo.norm()):.3f}")
print(f"transfer into view 2 vs the true points: max {float((moved - x2).norm(dim=1).max()):.1e} px")
print(f"transfer vs OpenCV triangulation + projection: max {np.abs(moved.numpy() - x2_cv).max():.1e} px")
ppp = G.point_point_point(T_demo, x0, x1, x2).abs().amax((-1, -2))
print(f"point-point-point residual: max {float(ppp.max()):.1e} (true triples), "
      f"median {float(G.point_point_point(T_demo, x0, x1, x2.roll(1, 0)).abs().amax((-1, -2)).median()):.1e} "
      f"(view 2 points shuffled)")

# %% [markdown]
# Both routes agree with the rendered correspondences far below a pixel (the correspondences come
# from float32 depth maps, so not to machine precision), and a shuffled third point breaks the
# point-point-point incidence by orders of magnitude.
#
# ## The three fundamental matrices inside $\mathcal T$
#
# $\mathcal T$ contains the epipolar geometry of every pair (H&Z algorithm 15.1). The epipoles
# $\mathbf e'$ and $\mathbf e''$ are the common null vectors of the left and right null vectors of
# the $\mathbf T_i$; then $\mathbf F_{21} = [\mathbf e']_\times[\mathbf T_1, \mathbf T_2, \mathbf
# T_3]\mathbf e''$ and $\mathbf F_{31} = [\mathbf e'']_\times[\mathbf T_1^\top, \mathbf T_2^\top,
# \mathbf T_3^\top]\mathbf e'$, and the canonical cameras $\mathbf P'$, $\mathbf P''$ come back
# too, which give $\mathbf F_{32}$. A $3\times3\times3$ array has 26 degrees of freedom up to
# scale, a trifocal tensor only 18 (three cameras, 33, less the 15 of a projective frame), so most
# arrays are **not** trifocal tensors: `trifocal_consistency` measures the angle between an array
# and the tensor of the cameras recovered from it (0 for a true tensor). Three fundamental
# matrices, for their part, belong to one camera triple only if they are **compatible** (H&Z sec.
# 15.4): the images of each camera centre in the other two views are corresponding points,
# $\mathbf e_{jk}^\top \mathbf F_{ij}\,\mathbf e_{ik} = 0$ for each camera $k$. We check both on the
# true tensor and on a copy perturbed by 2 % of its norm.

# %% tags=["nbval-check-output"]
gt_F = {(i, j): torch.as_tensor(G.fundamental_from_cameras(demo.K[i], demo.extrinsics[i], demo.K[j], demo.extrinsics[j]))
        for i, j in TF.PAIRS}
bad_T = T_demo + 0.02 * torch.randn(3, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(SEED))
pts = {0: x0, 1: x1, 2: x2}
for name, T_ in (("true T", T_demo), ("perturbed T", bad_T)):
    Fs = G.fundamentals_from_trifocal(T_)
    fit = ", ".join(f"F{i}{j} {float(G.sampson_distance(pts[i], pts[j], Fs[(i, j)], squared=False).mean()):.1e} px"
                    for i, j in TF.PAIRS)
    comp = G.epipolar_compatibility(Fs[(0, 1)], Fs[(0, 2)], gt_F[(1, 2)]).max()
    print(f"{name:12s} consistency {float(G.trifocal_consistency(T_)):.1e}; Sampson of its F's: {fit}; "
          f"compatibility of its F01, F02 with the true F12 {float(comp):.1e}")
print(f"true F's: compatibility {float(G.epipolar_compatibility(gt_F[(0, 1)], gt_F[(0, 2)], gt_F[(1, 2)]).max()):.1e}")

# %% [markdown]
# The F's recovered from the true tensor put the correspondences on their epipolar lines, and
# they are compatible with the F of the third pair; a 2 % perturbation makes the array
# inconsistent, its F's pixels off and incompatible with the true $\mathbf F_{12}$. (The three F's
# recovered from one array are always compatible with *each other*: they are the F's of the
# cameras recovered from it. What a perturbation breaks is the array's own consistency.)
#
# ## Triplets, camera tokens, targets
#
# The triplets are chapter 2's: a reference view 0 and two views on an arc that spans 10-25°,
# 45-75° or 90-140°, with the reference in the middle, on the left or on the right. We run each
# triplet through the organism (and its untrained twin, the snapshot its training started from)
# with $S = 3$ views and keep every layer's three camera tokens. The targets are the triplet's
# correspondences seen in all three views (up to 128, subsampled with a seed) and, for the pairwise
# probes, chapter 4's targets of the pair (0, 1) on the same triplets. Images are in normalised
# coordinates as in chapter 4; the tensor is moved with them ($T'^{jk}_i = (H_1^{-1})^r_i H_2^j{}_s
# H_3^k{}_t T^{st}_r$).

# %%
model, note = load_or_untrained(MODEL, CHECKPOINT)
model = model.to(DEVICE)
twin = untrained_twin(model, MODEL, seed=SEED + 1)[0].to(DEVICE)
if note:
    print(note)
RES = model_resolution(model)


def triplets(split):
    if SCALE == "medium":        # every third triplet of the full-scale split
        return [render_triplet_spec(s) for s in triplet_specs(split, "full", seed=SEED, resolution=RES)[::3]]
    return synthetic_triplets(split, SCALE, root=DATA, resolution=RES, seed=SEED)


data = {}
for split in ("train", "val", "test"):
    samples = triplets(split)
    pts_, valid_, count_ = TF.triplet_points(samples, num_points=128, seed=SEED)
    keep = torch.nonzero(count_ >= 16).flatten()          # a triplet needs correspondences to score
    fs_all = P.FeatureSet.from_samples(model, samples, num_points=128, seed=SEED, device=DEVICE)
    fs, fs_twin = fs_all.subset(keep), fs_all.with_model(twin, samples, device=DEVICE).subset(keep)
    data[split] = dict(fs=fs, twin=fs_twin, tg=TF.make_triplet_targets(fs, pts_[keep], valid_[keep]),
                       dropped=len(samples) - len(keep), count=count_[keep])
    if split == "test":
        test_images = [samples[i].images for i in keep.tolist()]      # for the figure of point transfer
    del samples
L = data["train"]["fs"].num_layers
groups = verdicts.scene_groups(data["test"]["fs"].meta)

# %% tags=["nbval-check-output"]
for split, d in data.items():
    print(f"{split}: {len(d['fs'])} triplets from {len(set(verdicts.scene_groups(d['fs'].meta)))} scenes "
          f"({d['dropped']} dropped: fewer than 16 correspondences in all three views); median "
          f"{int(d['count'].median())} correspondences per triplet")
print(f"{MODEL} at {RES} px: {L} layers, camera tokens {tuple(data['train']['fs'].feats.shape[2:])} (views, channels)")

# %% [markdown]
# ## The probes and their loss in pixels
#
# The trifocal probe reads the three camera tokens of one layer, concatenated, and outputs 27
# numbers, read as $\mathcal T$ in normalised coordinates. Its loss is the **transfer error**: each
# correspondence's points in views 0 and 1 are transferred through the predicted tensor (with the
# line through $\mathbf x'$ perpendicular to the true epipolar line: the line is part of the
# measurement, not of the prediction) and compared with the true point in view 2, in pixels. The
# error is invariant to the tensor's scale and sign, so no normalisation is needed in the loss. A
# poor tensor sends some points to infinity (when the transferred point's third coordinate
# vanishes), so the training loss is a pseudo-Huber penalty of the error clamped at the image
# size, and a triplet's reported error is the mean over its correspondences of the transfer error
# capped at the image size.
#
# Everything else is chapter 4's recipe, in `helpers.experiments.trifocal.train_trifocal_probes`: a two-layer
# MLP (hidden 512) per layer, all layers trained at once, Adam with StepLR (×0.5 every 10
# epochs), early stopping on the validation split, inputs standardised, and every probe starting
# at the best constant tensor (fitted with the same loss, from the true tensors of training
# triplets), with the study's learning rate $10^{-4}$. The baselines are chapter 4's: the same probe on the untrained twin's tokens, and the best
# constant. Next to it we train chapter 4's pairwise probe of $\mathbf F_{01}$ on the **same
# triplets** (its input is view 1's token, as in chapter 4), with its own twin and constant, and
# the same probe reading all three tokens (the trifocal probe's input).

# %%
tr, va, te = data["train"], data["val"], data["test"]
X = {s: P.probe_inputs(d["fs"], 0, "all") for s, d in data.items()}          # (L, N, 3C)
Xr = {s: P.probe_inputs(d["twin"], 0, "all") for s, d in data.items()}
T_const = TF.fit_constant_T(tr["tg"], va["tg"], seed=SEED)
tri_const = TF.evaluate_trifocal_probes(TF.constant_tensor_probe(T_const), torch.zeros(1, len(te["tg"]), 1), te["tg"])
trained = TF.train_trifocal_probes(torch.cat([X["train"], Xr["train"]]), tr["tg"], torch.cat([X["val"], Xr["val"]]),
                                   va["tg"], epochs=EPOCHS, lr=P.STUDY["lr"], batch_size=BATCH, init_T=T_const, seed=SEED,
                                   device=DEVICE)
pair_t = {ij: P.make_targets(te["fs"], q) for q, ij in enumerate(te["fs"].pairs)}
res = TF.evaluate_trifocal_probes(trained, torch.cat([X["test"], Xr["test"]]), te["tg"], pair_t)
tri = {k: (v[:L] if k != "F_error" else {ij: e[:L] for ij, e in v.items()}) for k, v in res.items()}
tri_twin = {k: (v[L:] if k != "F_error" else {ij: e[L:] for ij, e in v.items()}) for k, v in res.items()}
best_tri = int(trained.history["val"][:, :L].min(0).values.argmin())     # chosen on validation
pair = P.run_probes(tr["fs"], va["fs"], te["fs"], pair=0, variants=("mlp",), epochs=EPOCHS, batch_size=BATCH,
                    random_weights=(tr["twin"], va["twin"], te["twin"]), seed=SEED, device=DEVICE)
pair_all = P.run_probes(tr["fs"], va["fs"], te["fs"], pair=0, inputs="all", variants=("mlp",), epochs=EPOCHS,
                        batch_size=BATCH, seed=SEED, device=DEVICE)
best_pair = int(pair["mlp"]["val_loss"].argmin())
print(f"{EPOCHS} epochs, batch {BATCH}, lr {P.STUDY['lr']:g} for both probes; "
      f"{trained.seconds:.1f} s for the {2 * L} trifocal probes")

# %% tags=["nbval-check-output"]
print("layer  trifocal  twin   (median transfer error, px) | F01: probe  twin  all tokens (median root Sampson, px)")
for layer in range(L):
    print(f"{layer:5d} {float(tri['median'][layer]):9.2f} {float(tri_twin['median'][layer]):6.2f}"
          f"{'':27s}| {float(pair['mlp']['median'][layer]):10.2f} {float(pair['random_weights']['median'][layer]):5.2f}"
          f" {float(pair_all['mlp']['median'][layer]):6.2f}")
print(f"best constant tensor {float(tri_const['median'][0]):.2f} px; best constant F01 "
      f"{float(pair['constant']['median'][0]):.2f} px; layers chosen on validation: trifocal {best_tri}, F01 {best_pair}")

# %% [markdown]
# ## Where each appears
#
# The two probes report different quantities (a transfer error in view 2, a distance to an
# epipolar line in view 1), so we compare the *shapes* of their curves: the share of the best
# constant's error that the probe removes at each layer, $1 - e_\ell / e_{\text{const}}$ (0: no
# better than ignoring the image; 1: exact). The bands are 95 % bootstrap intervals of the median
# over test triplets, resampling whole scenes (a scene's three triplets share its object).

# %%
def share(err, const):
    return 1 - np.asarray(err) / float(np.median(np.asarray(const)))


curves = {"trifocal probe": (tri["error"].numpy(), tri_const["error"][0].numpy(), "C0", "-"),
          "trifocal, random weights": (tri_twin["error"].numpy(), tri_const["error"][0].numpy(), "C0", ":"),
          "F01 probe (view 1 token)": (pair["mlp"]["error"].numpy(), pair["constant"]["error"][0].numpy(), "C3", "-"),
          "F01 probe (all three tokens)": (pair_all["mlp"]["error"].numpy(), pair["constant"]["error"][0].numpy(), "C1", "-."),
          "F01, random weights": (pair["random_weights"]["error"].numpy(), pair["constant"]["error"][0].numpy(), "C3", ":")}
fig, axes = plt.subplots(1, 2, figsize=(13, 4))
xs = np.arange(L)
for lab, (err, const, c, ls) in curves.items():
    med = np.median(err, axis=1)
    band = TF.layer_bands(err, groups, seed=SEED, n_boot=500)
    axes[1].plot(xs, share(med, const), color=c, ls=ls, marker="o", ms=3, label=lab)
    axes[1].fill_between(xs, share(band[:, 1], const), share(band[:, 0], const), color=c, alpha=0.12)
    if lab.startswith("trifocal"):
        axes[0].plot(xs, med, color=c, ls=ls, marker="o", ms=3, label=lab)
        axes[0].fill_between(xs, band[:, 0], band[:, 1], color=c, alpha=0.15)
axes[0].axhline(float(tri_const["median"][0]), color="k", ls=":", lw=1, label="best constant tensor")
axes[0].set(xlabel="layer", ylabel="median transfer error (px)", title="trifocal probe, test triplets")
axes[1].axhline(0, color="k", lw=0.8)
axes[1].set(xlabel="layer", ylabel="share of the constant's error removed", title="trifocal vs pairwise")
axes[0].legend(fontsize=9)
axes[1].legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0))
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Is the probed tensor a trifocal tensor, and what are its F's worth?
#
# The probe is free to output any 27 numbers, and the transfer loss only looks at contractions of
# the tensor with one point and one line at a time. Two free checks, as chapter 4's rank-2 check
# of the probed F: how consistent the predicted array is (0 for a true tensor; the true tensors of
# the test triplets are shown for scale), and how good the fundamental matrices recovered from it
# (H&Z algorithm 15.1) are on each pair's correspondences, next to chapter 4's direct F01 probe.

# %% tags=["nbval-check-output"]
print("layer  consistency   F01 from T   F02 from T   F12 from T   (median; F's: root Sampson px)")
for layer in range(L):
    print(f"{layer:5d} {float(tri['consistency'][layer].median()):12.2e} "
          + " ".join(f"{float(tri['F_error'][ij][layer].median()):12.2f}" for ij in TF.PAIRS))
gt_cons = G.trifocal_consistency(te["tg"].T.double().reshape(-1, 3, 3, 3))
print(f"true tensors: consistency median {float(gt_cons.median()):.1e}; constant tensor: "
      f"{float(G.trifocal_consistency(T_const.double().reshape(3, 3, 3))):.2e}; direct F01 probe at its best layer: "
      f"{float(pair['mlp']['median'][best_pair]):.2f} px")

# %% [markdown]
# ## An example of point transfer
#
# One test triplet, a few of its correspondences: the points in views 0 and 1 (with the line
# $\mathbf l'$ through each point of view 1 that the transfer uses), and in view 2 the true point,
# where the true tensor sends it, and where the probed tensor (at the layer chosen on validation)
# and the best constant tensor send it.

# %%
k = int(np.argsort(tri["error"][best_tri].numpy())[len(te["tg"]) // 2])       # a median triplet
tg = te["tg"]
Ninv = torch.linalg.inv(tg.Nm[k].double())
to_px = lambda Tn: G.transform_trifocal(Tn.double().reshape(3, 3, 3), Ninv, Ninv, Ninv)
ok = tg.w[k] > 0
xp = [(torch.cat([tg.x0[k], tg.x1[k]], -1).double().reshape(-1, 2, 3)[:, v, :] @ Ninv.T)[:, :2] for v in (0, 1)]
xp.append((torch.cat([tg.x2[k].double(), torch.ones(len(tg.x2[k]), 1, dtype=torch.float64)], -1) @ Ninv.T)[:, :2])
xp = [p[ok][:: max(1, int(ok.sum()) // 6)][:6] for p in xp]
F01k = te["fs"].F[k, 0].double()
img = test_images[k]
fig, axes = plt.subplots(1, 3, figsize=(11, 3.9))
for v, ax in enumerate(axes):
    ax.imshow(img[v])
    ax.set_axis_off()
    ax.set_title(f"view {v}")
cols = [f"C{c}" for c in range(len(xp[0]))]
axes[0].scatter(xp[0][:, 0], xp[0][:, 1], c=cols, s=30, edgecolors="w")
axes[1].scatter(xp[1][:, 0], xp[1][:, 1], c=cols, s=30, edgecolors="w")
lines = G.perpendicular_lines(xp[0], xp[1], F01k)
W_img = img.shape[2]
for c, (a, b, cc) in zip(cols, lines.numpy()):
    if abs(b) > 1e-9:
        axes[1].plot([0, W_img - 1], [-(cc) / b, -(a * (W_img - 1) + cc) / b], color=c, lw=0.8)
handles = []
for lab, Tn, mk in (("true T", tg.T[k], "x"), (f"probe, layer {best_tri}", tri["tensor"][best_tri, k], "+"),
                    ("constant T", T_const, "^")):
    h = G.transfer_point(to_px(Tn), xp[0], xp[1], F01k)
    h = (h[:, :2] / h[:, 2:]).numpy()
    axes[2].scatter(h[:, 0], h[:, 1], c=cols, marker=mk, s=45 if mk != "^" else 20)
    handles.append(plt.Line2D([], [], color="0.3", marker=mk, ls="", label=lab))
axes[2].scatter(xp[2][:, 0], xp[2][:, 1], facecolors="none", edgecolors=cols, s=90)
handles.append(plt.Line2D([], [], color="0.3", marker="o", mfc="none", ls="", ms=9, label="true point"))
for ax in axes:
    ax.set_xlim(-0.5, W_img - 0.5)
    ax.set_ylim(img.shape[1] - 0.5, -0.5)
fig.legend(handles=handles, fontsize=9, loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.02))
plt.tight_layout(rect=(0, 0.07, 1, 1))
plt.show()
print(f"triplet {te['fs'].meta[k].get('triplet_id')}: transfer error {float(tri['error'][best_tri, k]):.2f} px "
      f"(probe, layer {best_tri}), {float(tri_const['error'][0, k]):.2f} px (constant)")

# %% [markdown]
# ## The answer, with its uncertainty
#
# The rule is fixed before looking: locate the largest drop of each median-error curve (chapter
# 4's transition rule) on the sample and on the same scene resamples for both curves, and call the
# layers "the same" when they are within one layer of each other in at least 95 % of the resamples
# (`claims.Near(1)`), "not the same" when they are so in at most 5 %. A location means something
# only if there is something to locate, so the claim presupposes that both probes beat their
# constant and their random-weights twin at their validation-chosen layer.

# %% tags=["nbval-check-output"]
ev = TF.trifocal_claims(tri["error"].numpy(), tri_const["error"][0].numpy(), tri_twin["error"].numpy(),
                        pair["mlp"]["error"].numpy(), pair["constant"]["error"][0].numpy(),
                        pair["random_weights"]["error"].numpy(), {"tri": best_tri, "pair": best_pair}, groups, seed=SEED)
if RESULTS:
    claims.record("12", ev, RESULTS, MODEL, claims.checkpoint_tag(getattr(model, "checkpoint_path", CHECKPOINT)),
                  "synthetic-triplets", SCALE)
claims.format_table([{"chapter": "12", **e.as_dict()} for e in ev])

# %%
v = {e.key: e for e in ev}
med = lambda a: float(np.median(np.asarray(a)))        # the claims' medians (numpy: mean of the middle two)
drop_tri = int(verdicts.drop_at(np.median(tri["error"].numpy(), 1)[None])[0])
drop_pair = int(verdicts.drop_at(np.median(pair["mlp"]["error"].numpy(), 1)[None])[0])
same = v["ch12.same_layers"]
answer = {"reproduced": "yes: the three-view information appears in the same layers as the two-view one",
          "not reproduced": "no: the three-view information appears in other layers than the two-view one",
          "inconclusive": "this run cannot tell"}.get(same.verdict, same.verdict)
print(f"- the trifocal probe's error drops most at layer {drop_tri}, the pairwise F01 probe's at layer {drop_pair} "
      f"(of 0..{L - 1}); difference {same.statistic:+.0f}, 95% interval {same.lo:+.0f} to {same.hi:+.0f} over "
      f"scene resamples, n = {same.n} test triplets from {len(set(groups))} scenes")
print(f"- trifocal probe at layer {best_tri}: {med(tri['error'][best_tri]):.2f} px vs constant "
      f"{med(tri_const['error'][0]):.2f} px and twin {med(tri_twin['error'][best_tri]):.2f} px "
      f"({v['ch12.readable'].verdict} / {v['ch12.learned'].verdict})")
print(f"- F01 probe at layer {best_pair}: {med(pair['mlp']['error'][best_pair]):.2f} px vs constant "
      f"{med(pair['constant']['error'][0]):.2f} px and twin {med(pair['random_weights']['error'][best_pair]):.2f} px "
      f"({v['ch12.pair_readable'].verdict} / {v['ch12.pair_learned'].verdict})")
print(f"- F's recovered from the probed tensor at layer {best_tri}: "
      + ", ".join(f"F{i}{j} {med(tri['F_error'][(i, j)][best_tri]):.2f} px" for i, j in TF.PAIRS)
      + f" (direct F01 probe {med(pair['mlp']['error'][best_pair]):.2f} px); its consistency "
      f"{med(tri['consistency'][best_tri]):.2f} (0 for a true tensor, {float(G.trifocal_consistency(T_const.double().reshape(3, 3, 3))):.2f} for the constant)")
s_tri, s_pair, s_all = (share(med(e[0]), c) for e, c in ((tri["error"], tri_const["error"][0]),
                        (pair["mlp"]["error"], pair["constant"]["error"][0]), (pair_all["mlp"]["error"], pair["constant"]["error"][0])))
print(f"- already at layer 0 the trifocal probe removes {s_tri:.0%} of the constant's error, the F01 probe on view 1's "
      f"token {s_pair:.0%} and the F01 probe on all three tokens {s_all:.0%}: "
      + ("reading all three tokens gives the F01 probe an early start too, so part of what the trifocal probe reads "
         "before the drop sits in the other views' tokens and is not specific to three views" if s_all - s_pair > 0.1
         else "reading all three tokens does not give the F01 probe such an early start"))
f01_T = med(tri["F_error"][(0, 1)][best_tri])
print(f"- the F01 recovered from the probed tensor ({f01_T:.2f} px) is "
      + ("worse than the best constant F01" if f01_T > med(pair["constant"]["error"][0]) else "better than the constant F01")
      + f" ({med(pair['constant']['error'][0]):.2f} px): the probe learned to transfer points, not a consistent tensor")
print(f"- answer ({SCALE} scale, {same.verdict}{'; ' + same.note if same.note else ''}): {answer}")

# %% [markdown]
# **Reading the answer.** The summary above is computed from this run. At `SCALE="ci"` the splits
# have one scene per category (the counts are printed with the features), so the intervals are
# wide and a location claim is rarely decided: the ci run shows the machinery and the size of the
# uncertainty. `SCALE="medium"` (every third triplet of the full splits) and `"full"` (the study's
# splits) are the runs that can decide. Two caveats hold at any scale. The two probes read
# different inputs in chapter 4's convention (the F01 probe view 1's token, the trifocal probe all
# three), which is why the same F01 probe on all three tokens is drawn too. And the transfer loss
# constrains the tensor only through its contractions with a point and a line, so a probe can
# transfer points well with an array that is far from a true trifocal tensor: the consistency
# column and the F's recovered from the probed tensor say how much of the tensor's structure the
# probe found beyond point transfer. A constraint that would close that gap, predicting the three
# cameras and building the tensor from them (as chapter 4's pose-constrained probe builds F), is
# not tried here.
