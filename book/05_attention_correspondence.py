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
# # 5. Attention as correspondence
#
# Chapter 4 found *where* the epipolar geometry of a pair becomes readable from a model's
# representation: a probe on the camera token recovers the fundamental matrix only after a certain
# layer. This chapter asks *how* the model gets there. Classical two-view geometry starts from
# point correspondences (chapter 1: eight of them fix $F$). A transformer that sees two views can
# find correspondences with its attention: in a global (VGGT, DA3, the organism) or cross
# (DUSt3R) attention layer, every patch token of view 1 forms a query, every patch token of view 2
# a key, and the softmax of their dot products says where each patch of view 1 "looks" in view 2.
# If some head puts its highest attention on the patch that shows the same 3D point, that head
# is matching.
#
# We follow the study's section 4.2 and appendix C:
#
# 1. **QK matching accuracy** of every layer and head, forward (view 1 → view 2) and reverse
#    (view 2 → view 1), on the small synthetic test split at 50 mm, against chance, the
#    *same-position guess* and a *random-weights* copy of the model;
# 2. **feature-similarity matching**: are the matches still in the patch features after the layer?
# 3. **semantic matching**: does the model match *the same part* of two *different* objects?
#
# All scores are computed inside the attention hook, one layer at a time
# (`helpers.experiments.attention`), so the same cells run on full-size VGGT on a GPU.

# %% tags=["parameters"]
MODEL = "organism"      # "organism" | "vggt" | "dust3r" | "da3"
CHECKPOINT = None       # None: the shipped organism; a local path for the real models
SCALE = "ci"            # "ci" (minutes on a laptop) | "full" (the study's scale)
DEVICE = "cpu"
SEED = 0
DATA = None             # a pair-format folder: make_synthetic.py's splits or real pairs (convert_*.py); None renders here
SPAIR = None            # the extracted SPair-71k folder (optional; see helpers.data.real.spair)
RESULTS = "../build/results"  # where chapters 4-7 record their verdicts on the study's claims

# %%
from pathlib import Path

import numpy as np
import torch
import matplotlib.pyplot as plt
from IPython.display import display

from helpers.experiments import attention as C
from helpers.viz import attention as VA
from helpers.viz.explorers import attention_explorer
from helpers.data import views_from_samples
from helpers.data.pairs import DIRECTIONS, direction_views
from helpers.data.synthetic.semantic import synthetic_semantic_pairs
from helpers.data.synthetic.study import study_pairs
from helpers.data.real.folders import angle_bin_label, angle_bin_order, correspondence_kinds, data_kind, load_pairs
from helpers.models import load, load_or_untrained, model_resolution, untrained_twin
from helpers.scoring import CONFIGS

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())

# %% [markdown]
# ## The model and its random-weights twin
#
# Every score below is compared with the same architecture *before training* (or re-initialised):
# a random network also attends somewhere, and because its patch tokens carry their position
# (rotary embeddings) and their colour, it can already favour "the same place" or "the same
# colour". Only what the trained model does *beyond* its random twin is learned matching.

# %%
model, note = load_or_untrained(MODEL, CHECKPOINT)
model = model.to(DEVICE)
if note:
    print(note)


control, control_note = untrained_twin(model, MODEL, CHECKPOINT, seed=SEED + 1)
control = control.to(DEVICE)
print("random-weights control:", control_note)
RES = model_resolution(model)  # the model's nominal input size (organism 96, VGGT 518, ...)
sites = model.attention_sites(2, (RES, RES))
print(f"{MODEL}: {model.num_layers} layers, {len(sites)} cross-view attention sites, "
      f"{RES}x{RES} px input, patch {model.patch_size} -> {sites[0].grid[0]}x{sites[0].grid[1]} patches per view")

# %% [markdown]
# ## The data
#
# As in the study: the small test split (one scene from each of five categories, instances never
# seen in training), every camera configuration (stereo, small, medium and large angular
# baselines), a 50 mm lens. For each pair, chapter 2's dense, visibility-checked correspondences
# give the **patch-level map**: `map[i, j]` is True when patch `i` of the source view contains a
# point whose match falls in patch `j` of the target view. Discretisation often splits one
# patch's points over two to four target patches; occluded and off-object patches have none.
#
# The same cells run on **real pairs** when `DATA` points at a folder of them (e.g. written by
# `data_scripts/convert_middlebury.py`). Their ground-truth correspondences come from what the
# dataset has: a disparity or depth map gives dense ones (the motorcycle pair), and a set with
# neither (the Middlebury temple ring) gives *SIFT matches verified by the ground-truth F* (kept
# where their Sampson distance is below 1 px): sparse, but every one is consistent with the
# calibrated cameras. Real pairs are grouped by the study's angle bins (the angle between the optical
# axes, upper edges 15°, 30°, ..., 120°) instead of the synthetic camera configurations; the cell
# below prints which kind of correspondence the run scores against.

# %%
DATA_KIND = data_kind(DATA)   # "synthetic" (rendered, or make_synthetic.py's folder) or "pairs" (real)
if DATA_KIND == "synthetic":
    pairs = study_pairs(SCALE, resolution=RES, root=DATA, seed=SEED)
else:  # real pairs: at ci scale a few per scene and angle bin (the study's bins)
    pairs = load_pairs(DATA, per_bin=3 if SCALE == "ci" else None, seed=SEED, size=RES)
    print(f"real pairs from {DATA}; ground-truth correspondences: {'; '.join(correspondence_kinds(pairs))}")
    print("skipped on real data: the split by synthetic camera configuration (replaced by the study's angle "
          "bins) and the 50 mm lens (each set has its own calibration); the semantic matching below uses the "
          "synthetic instance pairs (or SPAIR) whatever DATA is")
grid = sites[0].grid
maps = [C.patch_maps_for(p, model.patch_size, grid) for p in pairs]
n_src = sum(int(m["12"].any(-1).sum()) for m in maps)
n_tgt = np.mean([float(m["12"].sum(-1)[m["12"].any(-1)].float().mean()) for m in maps])
print(f"{len(pairs)} pairs ({', '.join(sorted({p.meta['category'] for p in pairs}))}); "
      f"{n_src} view-1 patches with a match, {n_tgt:.2f} valid target patches each on average")

# %% [markdown]
# ## The hit rule, on a map we built by hand
#
# For a source patch $i$ with valid targets $\mathcal{T}_i$ and attention row $a_i$ over the
# $P$ target patches, the head *hits* when $\arg\max_j a_{ij} \in \mathcal{T}_i$: the study
# counts a hit "if any of the correct positions receive the maximum attention". Patches without
# a valid target are not scored. A head that picks a target uniformly at random hits with
# probability $|\mathcal{T}_i| / P$, so the **chance level** of a set of sources is the mean of
# $|\mathcal{T}_i| / P$ (just $1/P$ when every source has one target). Three sources, five targets:

# %% tags=["nbval-check-output"]
toy_map = torch.tensor([[0, 0, 1, 0, 0],    # one valid target: patch 2
                        [1, 0, 0, 1, 0],    # two valid targets: patches 0 and 3
                        [0, 0, 0, 0, 0]],   # no visible match: not scored
                       dtype=torch.bool)
toy_attn = torch.tensor([[[.1, .1, .6, .1, .1],   # argmax 2: hit
                          [.1, .1, .1, .5, .2],   # argmax 3: hit (any valid target counts)
                          [.9, .0, .0, .0, .1]]])  # not scored
print("hits:", C.qk_hits(toy_attn, toy_map).item(), "of", C.num_sources(toy_map).item(),
      "scored sources; chance level:", round(C.chance_level(toy_map), 3), "= mean(1/5, 2/5)")

# %% [markdown]
# Two baselines keep us honest. Neighbouring views of one object overlap, so many patches match
# a patch *at the same grid position*; the **same-position guess** (target = the source's own
# position) scores that for free. The **displaced subset** keeps only sources whose matches are
# all at least two patches away from their own position: there the same-position guess scores 0,
# and only a head that follows the scene's geometry can hit.
#
# ## Every head of every layer

# %% tags=["nbval-check-output"]
acc = C.attention_accuracy(model, pairs, label=MODEL)
acc_rnd = C.attention_accuracy(control, pairs, label="random weights")
print(acc.summary(k=6))
print()
print(acc_rnd.summary(k=3))

# %% [markdown]
# The heatmaps are the study's figure 4 for our model: rows are layers, columns heads, colour the
# argmax hit rate; the top row is forward (1→2), the bottom row reverse (2→1), the model on the
# left and its random-weights twin on the right, all four on one colour scale (the white line on the
# colour bar marks chance). First every source patch, then only the displaced ones.

# %%
vmax = float(torch.nan_to_num(torch.stack([acc.acc, acc_rnd.acc, acc.disp_acc, acc_rnd.disp_acc]), nan=0).max())
for subset in ("all", "displaced"):
    fig, axes = plt.subplots(2, 2, figsize=(9, 7.5), constrained_layout=True)
    for row, d in enumerate(("12", "21")):
        im = VA.plot_head_heatmap(axes[row, 0], acc, d, subset=subset, vmax=vmax, colorbar=False)
        VA.plot_head_heatmap(axes[row, 1], acc_rnd, d, subset=subset, vmax=vmax, colorbar=False)
    bar = fig.colorbar(im, ax=axes, fraction=0.04, pad=0.02, label="argmax hit rate")
    bar.ax.axhline(float((acc.chance if subset == "all" else acc.disp_chance).mean()), color="w", lw=1.5)
    fig.suptitle("every source patch" if subset == "all" else "displaced source patches only")
    plt.show()

# %% [markdown]
# Per layer, the best head tells us where matching happens; the dashed lines are the baselines
# every head must beat. On the displaced subset (right) the same-position guess is zero by
# construction, so there the gap to chance is the learned matching.

# %%
fig, axes = plt.subplots(1, 4, figsize=(15, 3.4), constrained_layout=True)
both = {MODEL: acc, "random weights": acc_rnd}
for ax, (d, subset) in zip(axes, [("12", "all"), ("21", "all"), ("12", "displaced"), ("21", "displaced")]):
    VA.plot_layer_curves(ax, both, d, subset)
axes[0].legend(fontsize=9)
plt.show()

# %% [markdown]
# The study averages over its camera configurations. Split by configuration: as the angular
# baseline grows (small, medium, large), fewer patches keep their grid position (the
# same-position column), and a head has to *find* the match; the stereo pairs shift the whole
# image sideways instead.

# %% tags=["nbval-check-output"]
if DATA_KIND == "synthetic":
    stratum, strata = "config", {c: [p for p in pairs if p.meta.get("config") == c] for c in CONFIGS}
else:  # real pairs: the study's angle bins (deg between the optical axes)
    labels = sorted({angle_bin_label(p.meta["angle_deg"]) for p in pairs}, key=angle_bin_order)
    stratum, strata = "angle", {b: [p for p in pairs if angle_bin_label(p.meta["angle_deg"]) == b] for b in labels}
print(f"{stratum:>8} {'pairs':>5} {'sources':>7} {'chance':>7} {'same pos':>8} {'best head':>9} {'(l, h)':>8} {'random':>7}")
for config, sub in strata.items():
    if not sub:
        continue
    a, ar = C.attention_accuracy(model, sub), C.attention_accuracy(control, sub)
    (l, h), = a.top(1)
    print(f"{config:>8} {len(sub):>5} {int(a.counts.sum()):>7} {float(a.chance.mean()):7.3f} "
          f"{float(a.same_position.mean()):8.3f} {float(a.acc.nanmean(-1).max()):9.3f} {str((l, h)):>8} "
          f"{float(ar.acc.nanmean(-1).max()):7.3f}")

# %% [markdown]
# ## Where the matching heads are, and whether they precede the probing transition
#
# The study finds VGGT's matching heads in its middle layers (roughly 10-16 of 24), *just
# before* the layers where the probe's Sampson error drops sharply (13-14), and DUSt3R's already
# in its first decoder blocks. Chapter 4 measures the probing transition of this model with
# `helpers.experiments.probing.transition_layer`; we place the matching heads on the same layer axis here.

# %% tags=["nbval-check-output"]
L = model.num_layers
best_layer, best_head, best_score = acc.best()          # heads ranked by their mean over F and R
from helpers.claims import middle_layers

third = "middle" if best_layer in middle_layers(L) else "early" if best_layer < min(middle_layers(L)) else "late"
print(f"top heads (layer, head): {acc.top(5)}")
print(f"best head: layer {best_layer}, head {best_head} of layers 0..{L - 1} ({third} layers; middle = "
      f"{min(middle_layers(L))}-{max(middle_layers(L))}, relative depth 0.25-0.75)")
for subset, chance in (("all", acc.chance.mean()), ("displaced", acc.disp_chance.mean())):
    ratio = acc.layer_scores(subset) / chance
    print(f"best head per layer, {subset} sources, x chance:",
          " ".join(f"{l}:{r:.1f}" for l, r in zip(acc.layers, ratio.tolist())))

# %% [markdown]
# The organism also has an explicit matching output, the descriptors of its tracking head
# (trained with a correspondence loss, like VGGT's track head). The same hit rule on its scores
# says how well the *model as a whole* matches, an upper reference for what its heads could show:

# %% tags=["nbval-check-output"]
track = {}
if hasattr(model, "track_logits"):
    views = views_from_samples(pairs).to(DEVICE)
    for m_, label in ((model, MODEL), (control, "random weights")):
        with torch.no_grad():
            pred = m_(views)
        r = track[label] = C.score_accuracy({d: m_.track_logits(pred, *direction_views(d)) for d in DIRECTIONS},
                                            pairs, model.patch_size, grid)
        print(f"track head, {label}: F {float(r['acc'][0]):.3f} R {float(r['acc'][1]):.3f}; displaced "
              f"F {float(r['disp_acc'][0]):.3f} R {float(r['disp_acc'][1]):.3f} (chance {float(r['chance'].mean()):.3f})")
else:
    print(f"{MODEL} has no tracking head in this book's wrapper")

# %% [markdown]
# ## Forward and reverse
#
# VGGT and DA3 attend *globally*: one attention matrix holds both directions, and the study finds
# their matching heads symmetric, the same heads matching 1→2 and 2→1. DUSt3R's two decoders
# are asymmetric (decoder 1 attends from view 1 to view 2, decoder 2 the other way) and so are its
# heads, with the reverse direction stronger. Each point below is one head.

# %% tags=["nbval-check-output"]
fig, ax = plt.subplots(figsize=(4, 4))
for r, marker in ((acc_rnd, "x"), (acc, "o")):
    ax.scatter(r.acc[..., 0].flatten(), r.acc[..., 1].flatten(), marker=marker, s=14, label=r.label)
lim = float(torch.nan_to_num(torch.stack([acc.acc, acc_rnd.acc]), nan=0).max()) * 1.05 + 1e-3
ax.plot([0, lim], [0, lim], "k:", lw=1)
ax.axvline(float(acc.chance[0]), color="gray", lw=0.8, ls="--")
ax.axhline(float(acc.chance[1]), color="gray", lw=0.8, ls="--", label="chance")
ax.set_xlabel("forward accuracy (1→2)")
ax.set_ylabel("reverse accuracy (2→1)")
ax.legend(fontsize=9)
plt.show()
print(f"forward/reverse correlation over heads: {acc.symmetry():.3f} (random weights {acc_rnd.symmetry():.3f})")
print(f"best forward head {acc.top(1, '12')[0]}, best reverse head {acc.top(1, '21')[0]}")

# %% [markdown]
# ## Looking at one patch
#
# Numbers hide what a head does. Below, a source patch in view 1 (red box) and, for the best
# heads of the best layer, the attention over view 2: white boxes are the ground-truth target
# patches, the red box each head's argmax. Under the figure, an explorer that also works in the
# HTML book lets you pick any layer, head and source patch.

# %%
layer = best_layer
heads_here = [h for (l, h) in acc.top(len(acc.heads) * len(acc.layers)) if l == layer][:4]
sample = next((p for p in pairs if p.meta.get("config") == "medium"), pairs[0])
attn = C.patch_attention(model, sample, layer)
sample_maps = C.patch_maps_for(sample, model.patch_size, grid)
src = C.example_source_patch(sample, model.patch_size, grid, attn, heads_here[0], maps=sample_maps)
VA.plot_patch_attention(sample, attn, src, heads_here, model.patch_size, "12", layer, targets=sample_maps)
plt.show()

# %% [markdown]
# The explorer holds the forward attention (view 1 → view 2) of every layer and head for this pair.
# Pick a head in the table (coloured by its forward accuracy on the whole test split, the left
# heatmaps above), then click a patch in view 1: the overlay is that head's attention over view 2,
# white boxes the ground-truth targets, the cyan box the argmax, and the dashed line the epipolar
# line of the patch centre, near which the true match must lie. A matching head puts its argmax on a
# white box, on the line; compare the best heads with the weakest ones of the table. In a live
# JupyterLab session a second widget follows, which also shows the reverse direction.

# %%
P = grid[0] * grid[1]
if len(acc.layers) * len(acc.heads) * P * P <= 2_000_000:  # what a page can carry (~1.3 bytes each)
    attn_all = np.stack([C.patch_attention(model, sample, l)["12"].numpy() for l in acc.layers])
    display(attention_explorer(sample.images[0], sample.images[1], attn_all, grid, model.patch_size,
                               acc.layers, acc.heads, sample_maps["12"].numpy(),
                               F=sample.F, scores=acc.acc[..., 0].numpy(), score_label="forward QK accuracy",
                               selected=(layer, heads_here[0]), widget_id="attention-explorer-05"))
else:
    print(f"{len(acc.layers)} layers x {len(acc.heads)} heads x {P} x {P} attention weights are too many to "
          "embed in the page: in JupyterLab, use the widget below")
if VA.is_interactive():
    display(VA.attention_explorer(model, sample))

# %% [markdown]
# ## Feature-similarity matching
#
# Attention weights can mislead (Chefer et al. 2021): a head may point at the right patch without
# the layer's output keeping that information. The study therefore also matches the patch
# *features* after each layer (`layers.{i}.hook_features`): the cosine nearest neighbour of each
# view-1 patch among the view-2 patches is a hit when it lies within 3 patches of a true match.
# We measure "within 3 patches" with the **Chebyshev** distance on the patch grid (a 7x7 block
# around each target). On VGGT's 37x37 grid that block is 3.6% of the image; on a small grid it is
# most of the image, and neighbouring views overlap, so "the same position" is often within 3
# patches of the match. We therefore print the chance level and the same-position guess beside
# the study's rule, and add a stricter one: radius 1 on the displaced subset, where the
# same-position guess cannot hit.

# %% tags=["nbval-check-output"]
RULES = {"radius 3, all sources (the study)": (3, "all"), "radius 1, displaced sources": (1, "displaced")}


def feature_scores(m, samples, label):
    return {r: C.feature_accuracy(m, samples, radius=r, label=label) for r in (3, 1)}


def report_features(tr, rnd, what=""):
    for name, (r, subset) in RULES.items():
        f, fr = tr[r], rnd[r]
        a, ar = (f.acc, fr.acc) if subset == "all" else (f.disp_acc, fr.disp_acc)
        chance = (f.chance if subset == "all" else f.disp_chance).mean()
        same = f" same-position guess {float(f.same_position.mean()):.3f};" if subset == "all" else ""
        print(f"{what}{name}: chance {float(chance):.3f};{same} per layer "
              + " ".join(f"{l}:{v:.2f}" for l, v in zip(f.layers, a.mean(-1).tolist()))
              + f"; random weights best {float(ar.mean(-1).max()):.3f}")


feat, feat_rnd = feature_scores(model, pairs, MODEL), feature_scores(control, pairs, "random weights")
report_features(feat, feat_rnd)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.4), constrained_layout=True)
for ax, (name, (r, subset)) in zip(axes, RULES.items()):
    VA.plot_feature_curves(ax, {MODEL: feat[r], "random": feat_rnd[r]}, f"feature NN, {name}", subset)
axes[0].legend(fontsize=9, ncol=2)
plt.show()

# %% [markdown]
# ## Semantic matching
#
# The study notices that VGGT's *early* layers match semantically similar parts (a chair leg in one
# view to *a* chair leg in the other), and measures it on SPair-71k: keypoints annotated on two
# different instances of a category, scored with the feature rule. SPair-71k is not shipped; with
# `SPAIR` pointing at it, the same cells run on its test split. By default we build semantic pairs
# by construction on the synthetic assets: two instances of one category, the same part defined
# by the same bounding-box coordinates in the canonical object frame (snapped to each surface),
# rendered from cameras 30-90° apart and kept where visible in both
# (`helpers.data.synthetic.semantic.synthetic_semantic_pairs`).

# %%
n_sem = 2 if SCALE == "ci" else 10
sem = synthetic_semantic_pairs(pairs_per_category=n_sem, size=RES, seed=SEED)
if SPAIR is not None:
    from helpers.data.real.spair import load_spair
    sem = load_spair(SPAIR, "test", size=RES, limit=None if SCALE == "full" else 50)
print(f"{len(sem)} semantic pairs, {sum(len(p.kps1) for p in sem)} keypoint pairs")
fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
rng = np.random.default_rng(SEED)
for k, p in enumerate(sem[:2]):
    sel = rng.choice(len(p.kps1), size=min(10, len(p.kps1)), replace=False)
    for v in range(2):
        ax = axes[2 * k + v]
        ax.imshow(p.images[v])
        kp = (p.kps1, p.kps2)[v][sel]
        ax.scatter(kp[:, 0], kp[:, 1], c=np.arange(len(sel)), cmap="tab10", s=18)
        ax.set_title(f"{p.meta['category']}, instance {v + 1}", fontsize=9)
        ax.axis("off")
plt.show()

# %% tags=["nbval-check-output"]
sem_feat, sem_rnd = feature_scores(model, sem, MODEL), feature_scores(control, sem, "random weights")
report_features(sem_feat, sem_rnd, "semantic, ")
sem_qk = C.attention_accuracy(model, sem, label=MODEL)
sem_qk_rnd = C.attention_accuracy(control, sem, label="random weights")
print(f"semantic QK: best head {sem_qk.top(1)[0]} at {float(sem_qk.acc.nanmean(-1).max()):.3f} "
      f"(chance {float(sem_qk.chance.mean()):.3f}, same-position {float(sem_qk.same_position.mean()):.3f}); "
      f"displaced {float(sem_qk.disp_acc.nanmean(-1).max()):.3f} (chance {float(sem_qk.disp_chance.mean()):.3f}); "
      f"random weights {float(sem_qk_rnd.acc.nanmean(-1).max()):.3f} / displaced {float(sem_qk_rnd.disp_acc.nanmean(-1).max()):.3f}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(15, 3.4), constrained_layout=True)
for ax, (name, (r, subset)) in zip(axes, RULES.items()):
    VA.plot_feature_curves(ax, {MODEL: sem_feat[r], "random": sem_rnd[r]}, f"semantic: {name}", subset)
VA.plot_layer_curves(axes[2], {MODEL: sem_qk, "random weights": sem_qk_rnd}, "12", "displaced")
axes[2].set_title("semantic: best QK head per layer (F, displaced)", fontsize=9)
axes[0].legend(fontsize=9, ncol=2)
axes[2].legend(fontsize=9)
plt.show()

# %% [markdown]
# ## What reproduces
#
# Before the verdicts, what differs from the study's setting. The organism sees small images as
# a coarse grid of patches (printed at the top; VGGT: 37x37 at 518 px), so one patch is a large
# piece of the image, a random guess is right a few percent of the time, and a 3-patch radius
# covers most of the image. It has far fewer layers and heads than VGGT (24 layers x 16 heads)
# and was trained on a CPU, on synthetic pairs only. At `SCALE = "ci"` the test split has a few
# hundred scored patches per direction (`acc.counts`), so differences of a few points between
# heads are within the noise.
#
# The study's findings, and ours on this model, as numbers (point estimates on the pairs the heads
# were chosen on; the claims in the next cell decide, with intervals, on held-out pairs):

# %% tags=["nbval-check-output"]
best = acc.layer_scores()
best_rnd = acc_rnd.layer_scores()
disp_best = acc.layer_scores("displaced")
disp_rnd = acc_rnd.layer_scores("displaced")
print(f"1. Matching heads exist: best head {float(best.max()):.3f} vs chance {float(acc.chance.mean()):.3f} "
      f"({float(best.max() / acc.chance.mean()):.1f}x), random weights {float(best_rnd.max()):.3f}, "
      f"same-position guess {float(acc.same_position.mean()):.3f}; on displaced matches "
      f"{float(disp_best.max()):.3f} vs chance {float(acc.disp_chance.mean()):.3f} "
      f"({float(disp_best.max() / acc.disp_chance.mean()):.1f}x; random weights {float(disp_rnd.max()):.3f}); "
      "the best of many heads, on the pairs it was chosen on: the claims below score held-out pairs.")
print(f"2. Where: the best head is in layer {best_layer} of 0..{L - 1} ({third} layers). "
      "Study: VGGT layers ~10-16 of 24 (middle), DA3 middle layers, DUSt3R from the first decoder block.")
print(f"3. Best head minus the same-position guess: {float(best.max()) - float(acc.same_position.mean()):+.3f} "
      f"({float(best.max()):.3f} vs {float(acc.same_position.mean()):.3f}; decided on held-out pairs below).")
print(f"4. Symmetry: forward/reverse correlation over heads {acc.symmetry():.2f} "
      "(study: VGGT and DA3 symmetric, DUSt3R asymmetric with the reverse stronger).")
fb = feat[1].disp_acc.mean(-1)
print(f"5. Features (radius 1, displaced): best layer {feat[1].best_layer(subset='displaced')} at {float(fb.max()):.3f}, "
      f"chance {float(feat[1].disp_chance.mean()):.3f}, random weights {float(feat_rnd[1].disp_acc.mean(-1).max()):.3f} "
      "(study: VGGT's feature matching grows after the QK matching appears and peaks at the end).")
sb = sem_feat[1].disp_acc.mean(-1)
print(f"6. Semantic (radius 1, displaced): best layer {sem_feat[1].best_layer(subset='displaced')} at {float(sb.max()):.3f} "
      f"(first layer {float(sb[0]):.3f}, last {float(sb[-1]):.3f}; chance {float(sem_feat[1].disp_chance.mean()):.3f}, "
      f"random weights {float(sem_rnd[1].disp_acc.mean(-1).max()):.3f}); study: VGGT's semantic matching "
      "is strongest early and falls once geometric matching appears.")
if track:
    t = track[MODEL]
    ta = float(t["acc"].mean())
    print(f"7. Model-level matching, the track head: {ta:.3f} (displaced {float(t['disp_acc'].mean()):.3f}, "
          f"random weights {float(track['random weights']['acc'].mean()):.3f}) vs the best attention head "
          f"{float(best.max()):.3f}: " + ("the output matches better than any single head (the matching may be "
                                           "spread over heads, or built by the MLPs after them)."
                                           if ta > float(best.max()) else "a single head matches as well as the output."))

# %% [markdown]
# ## The claims, decided by rules fixed in advance
#
# The rules are written once, in `helpers.verdicts.attention_claims`. The best of {layers x heads} heads is the maximum of many noisy rates, so it is chosen on one half
# of the scenes and scored on the other (held-out) half; the intervals resample held-out pairs.
# A head "exists" when its held-out hit rate on displaced sources is more than twice chance, and it
# must also beat the random-weights twin's best head chosen the same way, pair by pair. Its layer is
# located on bootstrap resamples of all pairs; "middle" is relative depth 0.25-0.75
# (`claims.MIDDLE`, the same in every chapter). Symmetry must exceed what the random twin already
# shows, since the architecture alone correlates the two directions.

# %% tags=["nbval-check-output"]
from helpers import claims, verdicts

CKPT_TAG = claims.checkpoint_tag(getattr(model, "checkpoint_path", CHECKPOINT))
if min(int(acc.disp_counts.min()), len(pairs)) < 2:
    # the claims test heads on displaced sources of held-out pairs: without them there is nothing to score
    ev = []
    print(f"claims skipped on {Path(DATA).name if DATA else 'these pairs'}: {len(pairs)} pairs with "
          f"{int(acc.disp_counts.min())} displaced source patches (rectified stereo with small disparities "
          "keeps every match within 2 patches of its own position); the head tables above still hold")
else:
    ev = verdicts.attention_claims(acc, acc_rnd, verdicts.scene_groups([p.meta for p in pairs]), L, MODEL, seed=SEED)
    claims.record("05", ev, RESULTS, MODEL, CKPT_TAG, Path(DATA).name if DATA else "synthetic", SCALE)
claims.format_table([{"chapter": "05", **e.as_dict()} for e in ev]) if ev else None

# %% [markdown]
# Chapter 6 knocks these heads out: `helpers.experiments.knockout.select_head_sets(acc)` takes this chapter's
# table and returns the matching heads (one layer, or spread) and random early / late sets of
# the same size.
#
# ## Exercises
#
# **Exercise 1 (chance and the displaced subset).** For the first pair's patch map `m1 = maps[0]["12"]`
# (bool, view-1 patches x view-2 patches, on the `grid` printed at the top), give three numbers: how
# many view-1 patches have at least one valid target; the chance level of the argmax rule over them
# (a uniformly random target hits source $i$ with probability $|\mathcal T_i| / P$); and how many are
# *displaced* (every valid target at least 2 patches from the source's own position, Chebyshev
# distance on the grid).

# %%
from helpers.exercises import check, held_out_gap, patch_map_statistics, symmetry_of

m1 = maps[0]["12"]
answer = None   # (sources with a target, chance level, displaced sources)

# %%
check("Exercise 1", answer, patch_map_statistics(m1, grid), rtol=1e-6,
      hint="m1.any(1) marks the sources; the Chebyshev distance of patches (r, c) and (r', c') is "
           "max(|r - r'|, |c - c'|)")

# %% tags=["hide-cell"]
M = np.asarray(m1, bool)
has = M.any(1)
rows, cols = np.divmod(np.arange(M.shape[0]), grid[1])
cheb = np.maximum(np.abs(rows[:, None] - rows[None]), np.abs(cols[:, None] - cols[None]))
far = np.where(M, cheb, np.inf).min(1) >= 2
answer = (int(has.sum()), float((M.sum(1)[has] / M.shape[1]).mean()), int((has & far).sum()))
assert check("Exercise 1", answer, patch_map_statistics(m1, grid), rtol=1e-6)

# %% [markdown]
# **Exercise 2 (symmetry by hand).** `acc.acc` is a `(layers, heads, 2)` table of forward (1→2) and
# reverse (2→1) accuracy. Compute the Pearson correlation of the two over all (layer, head) cells
# where both are defined, without `acc.symmetry()`, and say why the random-weights twin's correlation
# is the number to compare it with.

# %%
answer = None   # a float

# %%
check("Exercise 2", answer, symmetry_of(acc.acc.numpy()), rtol=1e-6,
      hint="flatten the two directions, keep the finite cells, np.corrcoef")

# %% tags=["hide-cell"]
f, r = acc.acc[..., 0].numpy().ravel(), acc.acc[..., 1].numpy().ravel()
ok = np.isfinite(f) & np.isfinite(r)
answer = float(np.corrcoef(f[ok], r[ok])[0, 1])
assert check("Exercise 2", answer, symmetry_of(acc.acc.numpy()), rtol=1e-6)
# Global attention computes both directions from one attention matrix, and a head whose queries
# and keys follow position at all does so both ways: even untrained weights correlate them.

# %% [markdown]
# **Exercise 3 (the winner's curse).** The best of many heads looks better on the pairs it was chosen
# on than on new pairs. Choose the best displaced head (1→2) on the even-numbered pairs and report its
# accuracy there and on the odd-numbered pairs: `(on the choosing pairs, on the held-out pairs)`.
# (`acc.subset_pairs(idx)` recomputes the table over a subset of pairs.)

# %%
even, odd = list(range(0, len(pairs), 2)), list(range(1, len(pairs), 2))
answer = None   # (accuracy on the even pairs, accuracy on the odd pairs)

# %%
check("Exercise 3", answer, held_out_gap(acc, even, odd), rtol=1e-6,
      hint="acc.subset_pairs(even).top(1, '12', 'displaced') gives the head; .value(layer, head, '12', "
           "'displaced') its accuracy")

# %% tags=["hide-cell"]
(l3, h3), = acc.subset_pairs(even).top(1, "12", "displaced")
answer = (acc.subset_pairs(even).value(l3, h3, "12", "displaced"), acc.subset_pairs(odd).value(l3, h3, "12", "displaced"))
assert check("Exercise 3", answer, held_out_gap(acc, even, odd), rtol=1e-6)
# The claims of this chapter therefore choose heads on some scenes and score them on others.

# %% [markdown]
# ### Further questions
#
# 1. Re-run with `SCALE = "full"` (five pairs per configuration). Which numbers move more than
#    their sampling noise? (Hint: `acc.counts` is the number of scored sources.)
# 2. The study counts a hit when *any* of several valid targets gets the maximum. Write the
#    stricter rule "the argmax is the target holding most of the source patch's matched points"
#    and compare the heatmaps.
# 3. Change the feature rule to `metric="euclidean"`. On which grid sizes does the choice matter?
