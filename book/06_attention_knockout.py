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
# # 6. Attention knockout: do the matching heads cause the geometry?
#
# Chapter 4 found the fundamental matrix becoming readable from the camera token in the middle
# layers; chapter 5 found attention heads in the same layers whose argmax lands on the true
# correspondence. Both are **correlational**: a probe shows that information *is there*, an
# accuracy table shows that a head *looks* at the right place. Neither shows that the model *uses*
# it. A head could match patches perfectly while the camera head ignores its output.
#
# To ask a causal question we change the computation and watch the output. This chapter does it
# two ways (the study's section 4.3 and appendix D, then one step beyond):
#
# * **Knockout** (ablation): set some post-softmax attention probabilities of chosen layer-head
#   pairs to zero, without renormalising, and measure how much worse the epipolar geometry of the
#   predicted cameras gets. If removing the matching heads' cross-view attention breaks the
#   geometry while removing as many random heads does not, those heads are *necessary*.
# * **Activation patching**: corrupt the input (replace view 2 by an unrelated view) and paste the
#   matching heads' clean attention patterns into the corrupted run. If the geometry comes back,
#   the patterns carry information that is *sufficient* (given everything else in the corrupted
#   run) to restore it.
#
# Necessity and sufficiency are different claims, and both are weaker than "the model computes
# geometry by matching": a knocked-out head may also carry other signals, and off-distribution
# edits (zeros that no training input ever produced) can break a network for reasons that have
# nothing to do with the mechanism. That is why every intervention is compared against the same
# intervention on random heads.

# %% tags=["parameters"]
MODEL = "organism"
CHECKPOINT = None
SCALE = "ci"
DEVICE = "cpu"
SEED = 0
DATA = None             # a pair-format folder: make_synthetic.py's splits or real pairs (data_scripts/convert_*.py); None renders here
RESULTS = "../build/results"  # where chapters 4-7 record their verdicts on the study's claims

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from helpers.experiments import knockout as ko
from helpers.experiments import patching
from helpers.viz import knockout as ko_plots
from helpers.experiments.attention import attention_accuracy
from helpers.data.real.folders import angle_bin_label, correspondence_kinds, data_kind, load_pairs
from helpers.data.synthetic.study import study_pairs
from helpers.models import load, model_resolution

if DEVICE == "cpu" and MODEL == "organism":
    torch.set_num_threads(1)  # a small model: in a Jupyter kernel one thread is the fastest (3x here)
torch.manual_seed(SEED)
np.random.seed(SEED)
model = load(MODEL, CHECKPOINT).to(DEVICE)
BATCH = 20 if MODEL == "organism" else 2  # pairs per forward pass (full-size models hold big masks)

# The study's setting: its test set of 5 categories ("test_small"), every camera configuration, at
# a 50 mm focal length, rendered here (seconds at SCALE="ci": one pair per scene and configuration;
# "full": five, as the study), or read from DATA (that split's own focal lengths). Real pairs
# (DATA from `data_scripts/convert_*.py`) are grouped by the study's angle bins instead of the
# synthetic configurations, and scored against their own ground-truth correspondences.
RES = model_resolution(model)  # the model's nominal input size (organism 96, VGGT 518, ...)
DATA_KIND = data_kind(DATA)   # "synthetic" (rendered, or make_synthetic.py's folder) or "pairs" (real)
if DATA_KIND == "synthetic":
    pairs = study_pairs(SCALE, resolution=RES, root=DATA, seed=SEED)
else:  # real pairs: at ci scale a few per scene and angle bin
    pairs = load_pairs(DATA, per_bin=3 if SCALE == "ci" else None, seed=SEED, size=RES)
    for p in pairs:  # the angle bin stands in for the configuration in every per-configuration table
        p.meta["config"] = angle_bin_label(p.meta.get("angle_deg", p.angle_deg))
        p.meta.setdefault("scene_id", p.meta.get("scene", p.meta.get("category")))
    print(f"real pairs from {DATA}; ground-truth correspondences: {'; '.join(correspondence_kinds(pairs))}")
    print("on real data the configurations below are the study's angle bins and each set keeps its own "
          "calibration (no 50 mm lens)")
configs = sorted({p.meta["config"] for p in pairs})
counts = ", ".join(f"{c}: {sum(p.meta['config'] == c for p in pairs)}" for c in configs)
n_scenes = len({p.meta["scene_id"] for p in pairs})
lens = " at 50 mm" if DATA_KIND == "synthetic" else ""
print(f"{MODEL}: {len(pairs)} test pairs{lens} ({counts}) from {n_scenes} scenes, "
      f"images {pairs[0].images.shape[1:3]}")

# %% [markdown]
# ## Four localities of knockout
#
# Every cross-view attention map of a pair has a block where view-1 patches (queries) attend to
# view-2 patches (keys). With the ground-truth patch correspondences of chapter 2 we can say which
# entries of that block are "the correspondence" and knock out more or less around it. From the
# least to the most local:
#
# 1. **Whole heads**: the entire attention of the head is zeroed (for the global attention of the
#    organism, VGGT and DA3 this removes the head's whole output; for DUSt3R its cross-attention).
# 2. **Image map**: for each view-1 patch *that has a correspondence*, all of its attention to
#    view-2 patches is zeroed. The patch can still attend to its own view, so for these patches a
#    global layer becomes a frame-local one. (The study: "for a given layer-head combination and
#    correspondence mapping ... for a patch x in image 1 (source), we set all patches in image 2
#    (target) to 0". Source patches without a match, and the camera and register tokens, are left
#    alone.)
# 3. **Block**: only the corresponding view-2 patch and its neighbours, a 5x5 block around it.
#    (The appendix says "its 5 neighbouring patches ... forming a 5x5 block"; we use the 5x5 block.)
# 4. **Patch**: only the direct correspondences.
#
# Each is applied in both directions: 1->2 edits view-1 queries, 2->1 view-2 queries. The figure
# shows, for one source patch, the keys each locality removes.

# %%
site = model.attention_sites(2, tuple(np.asarray(pairs[0].images).shape[1:3]))[0]
patch_size = np.asarray(pairs[0].images).shape[1] // site.grid[0]
fig = ko_plots.show_localities(pairs[0], patch_size)

# %% [markdown]
# ## Which heads?
#
# We score every global-attention head with chapter 5's argmax-correspondence accuracy on these
# pairs and build the study's two kinds of effective intervention and its two baselines:
#
# * **matching (one layer)**: several of the best heads of the single best layer;
# * **matching (spread)**: fewer heads, the best head of each of the best layers;
# * **random early / random late**: as many random heads as the one-layer set, drawn (seeded)
#   from the first / last third of the layers (leaving out the matching heads and the model's best
#   heads overall). One random set is a single draw, and a single draw can be lucky or unlucky, so
#   we draw ten (five early, five late) and judge the matching sets against all of them.
#
# One structural fact to keep in mind: the cameras are read from the camera token after the last
# layer. An edit in the last layer that only touches the rows of *patch* queries (image map, block,
# patch) changes patch tokens that nothing downstream reads for the cameras, so its effect on the
# Sampson error is zero by construction; only earlier layers can pass it on. For the camera-token
# models (the organism, VGGT, DA3) the matching sets are therefore chosen among the other layers.
# (The study never meets this: VGGT's and DA3's matching heads sit in the middle layers. DUSt3R's
# cameras come from its point maps, which every layer's patch tokens feed.)

# %% tags=["nbval-check-output"]
acc = attention_accuracy(model, pairs, batch_size=BATCH, label=MODEL)
n_layers, n_heads_per_layer = acc.acc.shape[:2]
n_heads = max(2, min(4, n_heads_per_layer - 1))  # the study knocks out 4 of VGGT's 16 heads per layer
# camera-token models read the cameras from the camera token: leave out their last layer (see above)
last = max(acc.layers)
exclude = (last,) if MODEL in ("organism", "vggt", "da3") else ()
head_sets = ko.select_head_sets(acc, n_heads=n_heads, seed=SEED, exclude_layers=exclude)
# one random set is one draw: ten (five early, five late; the first two are the sets above) give the
# random-head effect as a distribution, against which the matching sets are judged below
draws = ko.random_head_draws(acc, 10, n_heads=n_heads, seed=SEED, exclude_layers=exclude)
print(f"chance {float(acc.chance.mean()):.3f}; best heads (layer, head, accuracy 1->2 / 2->1):")
for layer, head in acc.top(5):
    i = acc.layers.index(layer)
    print(f"  ({layer}, {head}): {float(acc.acc[i, head, 0]):.3f} / {float(acc.acc[i, head, 1]):.3f}")
for name, heads in head_sets.items():
    print(f"{name:<22} {heads}")
if exclude and max(acc.top(1)[0][0], 0) == last:
    print(f"(the best-matching head is in the last layer, {last}, which the matching sets leave out)")

# %% [markdown]
# ## The clean model
#
# The metric is the study's: the fundamental matrix implied by the model's *predicted* cameras,
# $F = K_2^{-\top} [t]_\times R K_1^{-1}$, scored by the (root) Sampson distance on the pair's
# ground-truth correspondences (mean over its correspondences, in pixels). A pair whose cameras are
# invalid (non-finite, or DUSt3R's pose recovery failing) is a failure.
#
# One control first: a knockout can only show a causal role of cross-view attention if the cameras
# depend on the second view at all. Replacing view 2 by a view of an unrelated scene (and scoring
# against the true pair's correspondences) measures that dependence; a model that predicts a
# typical pose regardless of the image (a prior) gains nothing from matching and loses nothing
# from knockout.

# %% tags=["nbval-check-output"]
clean = ko.clean_run(model, pairs, batch_size=BATCH)
print(f"clean median Sampson error {clean.median:.3g} px over {int(clean.valid.sum())} valid of {len(pairs)} pairs")
for c in configs:
    sel = clean.valid & np.array([x == c for x in clean.configs])
    print(f"  {c:<8} {np.median(clean.errors[sel]) if sel.any() else float('nan'):.3g} px ({int(sel.sum())} pairs)")
if not clean.valid.any():
    print(f"no valid cameras at all: is {CHECKPOINT or 'the shipped checkpoint'} trained? Every number below is NaN")
corrupt = patching.corrupted_run(model, pairs, batch_size=BATCH)
print(f"with view 2 replaced by an unrelated view: {corrupt.median:.3g} px "
      f"({corrupt.median - clean.median:+.3g} px): how much the cameras depend on what view 2 shows")

# %% [markdown]
# ## Knockout
#
# Every head set x locality x direction, against the same clean run. `delta` is the median over
# pairs of (knocked-out error - clean error); `fail` counts pairs whose cameras are invalid after
# the knockout, out of all pairs (medians are over pairs valid in both runs, as the study reports
# DUSt3R, 72% of whose whole-head and image-map knockouts gave invalid cameras).

# %% tags=["nbval-check-output"]
tables = ko.knockout_grid(model, pairs, head_sets, clean=clean, batch_size=BATCH)
extra = {n: hs for n, hs in draws.items() if n not in head_sets}  # the draws beyond the two above
# (view 1 -> view 2 edits only, to keep the run short: the draws' spread, not their mean, is what they add)
draw_tables = ko.knockout_grid(model, pairs, extra, directions=("12",), clean=clean, batch_size=BATCH)
ko.format_effects(tables)

# %% [markdown]
# The ten random draws, per locality (view 1 -> view 2 edits): the spread of their median changes is
# how much "random heads" vary, the yardstick for the matching sets' rows above.

# %% tags=["nbval-check-output"]
every_draw = [t for t in tables if t.head_set in draws and t.direction == "12"] + draw_tables
for loc in ko.LOCALITIES:
    deltas = [t.median_delta for t in every_draw if t.locality == loc]
    print(f"{ko.LOCALITY_TITLES[loc]:<12} {len(deltas)} random draws (1->2): median change "
          f"{np.nanmin(deltas):+.3g} to {np.nanmax(deltas):+.3g} px")

# %% [markdown]
# A positive control for the metric: the same localities applied to *every* head of every layer.
# If even this barely moves the error, the cameras do not depend on cross-view patch attention in
# that direction, and the head-set comparison above cannot show anything there. (View 1 is the
# reference: its camera is fixed, so whatever matters must reach view 2's camera token.)

# %% tags=["nbval-check-output"]
every = [(layer, h) for layer in acc.layers for h in acc.heads]
all_heads = {}
for loc, d in (("image_map", "12"), ("image_map", "21"), ("patch", "21")):
    t = all_heads[loc, d] = ko.knockout_effect(model, pairs, every, loc, d, clean=clean, name="all heads",
                                               batch_size=BATCH)
    print(f"all {len(every)} heads, {ko.LOCALITY_TITLES[loc]:<9} {d[0]}->{d[1]}: median change "
          f"{t.median_delta:+.3g} px, {t.failures}/{len(pairs)} invalid")

# %%
fig = ko_plots.plot_effects(tables, title=f"{MODEL}: median Sampson error increase under knockout")

# %% [markdown]
# The whiskers are 95 % bootstrap intervals over the pairs. A median hides how the pairs move; per
# pair, the whole-head knockout (every point is one pair, the dashed line is "no change"):

# %%
ko_plots.plot_pair_scatter(tables, "whole_head", "12")
plt.tight_layout()
plt.show()

# %% [markdown]
# The medians pool the four camera configurations. Per configuration, for the one-layer matching
# set (view 1 -> view 2):

# %% tags=["nbval-check-output"]
print(f"{'locality':<12}" + "".join(f"{c:>10}" for c in configs))
for t in tables:
    if t.head_set == "matching (one layer)" and t.direction == "12":
        per = t.per_config()
        print(f"{ko.LOCALITY_TITLES[t.locality]:<12}" + "".join(f"{per.get(c, float('nan')):>+10.3g}" for c in configs))

# %% [markdown]
# ## What reproduces
#
# The study's claims, each a `helpers.claims.Claim` with its rule fixed before the run (written once,
# in `helpers.verdicts.knockout_claims`), tested on
# per-pair errors (paired: the same pairs on both sides; a pair's two directions are averaged;
# intervals resample whole scenes; Holm's correction over the chapter's claims):
#
# 0. two controls first: the cameras depend on view 2 (an unrelated view 2 costs more than 10 % of the
#    clean median error), and knocking out *every* head's image maps hurts (more than 5 %). Without
#    them no knockout can show anything, so the claims below presuppose both;
# 1. knocking out the one-layer matching set hurts more than as many random early/late heads, by more
#    than 5 % of the clean median error, at each locality; the spread set is tested separately at the
#    whole-head locality. The random baseline is the mean of the ten draws, and the matching set must
#    also beat the *worst* draw by that margin (one unlucky draw may not decide it);
# 2. whole heads and image maps hurt more than the finer block and patch knockouts;
# 3. random early / late knockouts barely matter (their effect below 10 % of the clean error);
# 4. (DUSt3R) whole-head / image-map knockouts mostly give invalid cameras.
#
# For VGGT and DA3 the study's "even patch-level knockout still hurts" is claim 1 at the patch locality.

# %% tags=["nbval-check-output"]
from helpers import claims, verdicts


def per_pair(names, loc):
    """Per-pair error after knocking out ``names`` at ``loc``, averaged over head sets and the two
    directions (NaN where the cameras are invalid)."""
    rows = [np.where(t.valid_intervened, t.intervened, np.nan) for t in tables if t.head_set in names and t.locality == loc]
    return np.nanmean(np.stack(rows), 0)


kinds = {"matching (one layer)": [n for n in head_sets if n.startswith("matching (one")],
         "matching (spread)": [n for n in head_sets if n.startswith("matching (spread")],
         "random": [n for n in head_sets if n.startswith("random")]}
errors = {(k, loc): per_pair(names, loc) for k, names in kinds.items() if names for loc in ko.LOCALITIES}
all_tables = tables + draw_tables


def draw_errors(name, loc):
    """Per-pair error after knocking out random draw ``name`` at ``loc`` (view 1 -> view 2)."""
    t = next(t for t in all_tables if t.head_set == name and t.locality == loc and t.direction == "12")
    return np.where(t.valid_intervened, t.intervened, np.nan)


random_draws = {loc: np.stack([draw_errors(n, loc) for n in draws]) for loc in ko.LOCALITIES}
every_ko = all_heads["image_map", "21"]
coarse_fail = [t for t in tables if t.head_set.startswith("matching") and t.locality in ("whole_head", "image_map")]
ev = verdicts.knockout_claims(
    errors, clean=np.where(clean.valid, clean.errors, np.nan),
    corrupted=np.where(corrupt.valid, corrupt.errors, np.nan),
    all_heads=np.where(every_ko.valid_intervened, every_ko.intervened, np.nan),
    groups=verdicts.scene_groups([p.meta for p in pairs]),
    failures=(sum(t.failures for t in coarse_fail), sum(len(t.clean) for t in coarse_fail)), model=MODEL, seed=SEED,
    random_draws=random_draws)
CKPT_TAG = claims.checkpoint_tag(getattr(model, "checkpoint_path", CHECKPOINT))
claims.record("06", ev, RESULTS, MODEL, CKPT_TAG, Path(DATA).name if DATA else "synthetic", SCALE)
claims.format_table([{"chapter": "06", **e.as_dict()} for e in ev])

# %% [markdown]
# How to read this. First the control: if an unrelated view 2 hardly changes the error, the
# model's cameras are mostly a learned prior (a typical relative pose for the scene), and no
# knockout of cross-view attention can hurt them much, whatever the heads compute.
#
# The locality lines are the causal statement: the same edit on heads chosen for their matching
# accuracy does much more damage than on as many random heads. "Coarse vs fine" is what one expects
# if the heads carry more than the correspondence itself: the whole-head knockout removes everything the
# head does, the image map removes all cross-view information of the matched patches, while after a
# block or patch knockout the head can still read the neighbours of the match, which in a smooth
# scene are nearly as informative. The study reads its own patch-level result the same way: "even
# when exact patch-to-patch correspondences in the QK space are removed, nearby patches still provide
# sufficient signals for the model to partially recover geometric information".
#
# When the control says the cameras do use view 2 but the matching heads are "not reproduced", the
# cross-view information reaches the cameras some other way, and the knockout tells us so; that is
# the point of a causal test. For a small model the usual suspects are: (i) redundancy, many heads
# with weak matching instead of a few strong ones, so removing three changes little (chapter 5's
# accuracies, a few times chance, say how weak they are); (ii) the camera token reading view 2's
# camera and register tokens, which no locality but the whole head touches; (iii) each view's
# camera token reading its *own* view's patches and inferring the pose from appearance (where the
# object sits, how it is turned: a canonical-object prior that needs no matching at all; the
# all-heads control above tells how much cross-view patch attention matters in total); (iv) a prior
# that gets most pairs roughly right, so the median moves little even when some pairs break (look
# at the per-configuration table). Where the organism disagrees with the study, the book says so; the
# study's own claim is tested with `MODEL="vggt"` or `"da3"` and `SCALE="full"` on a GPU.

# %% [markdown]
# ## Beyond knockout: activation patching
#
# Knockout asks whether the heads are necessary. Patching asks the converse. For each test pair we
# run three forward passes:
#
# * **clean**: (view 1, view 2);
# * **corrupted**: (view 1, view 2 of an unrelated scene), scored against the *clean* pair's ground
#   truth, so the error is large: the model now sees no correspondences;
# * **patched**: the corrupted run, but the post-softmax attention of the chosen heads replaced by
#   their clean patterns. The patterns say *where* each token looks (which view-2 positions hold its
#   match); the values they mix are still those of the unrelated view.
#
# The fraction of the clean-vs-corrupted gap the patch closes,
# (corrupted - patched) / (corrupted - clean) on the medians, measures how much of the clean
# geometry the heads' routing alone restores. Random heads of the same size are the baseline.

# %% tags=["nbval-check-output"]
patch_sets = {f"patch {n}": hs for n, hs in head_sets.items() if n.startswith("matching")}
patch_sets["all matching heads"] = sorted({h for n, hs in head_sets.items() if n.startswith("matching") for h in hs})
for k in range(3):
    patch_sets[f"random ({len(patch_sets['all matching heads'])} heads, seed {SEED + k})"] = \
        ko.random_head_set(acc, len(patch_sets["all matching heads"]), seed=SEED + k)
results = patching.patching_effects(model, pairs, patch_sets, corrupted=corrupt, batch_size=BATCH)
print(patching.format_patching(results))
gap = results[0].median_corrupted - results[0].median_clean
if not gap > 0.05 * results[0].median_clean:
    print(f"the corrupted pairs are only {gap:.3g} px worse than the clean ones: the gap is too small "
          "for the fraction closed to mean much")

# %% [markdown]
# If the matching heads' patterns close a clearly larger part of the gap than random heads' do, the
# correspondence routing is not only necessary but carries geometry on its own. A small fraction for
# both says something different and also useful: the geometry is not in where the heads look alone
# but also in what they read there (the values), which the unrelated view has destroyed. Patching
# the heads' *outputs* instead of their patterns would test that; the hook interface exposes the
# patterns, so we patch those.
#
# ## Summary
#
# * Knockout is a causal test of necessity, patching one of sufficiency; both need a random-head
#   baseline, because zeroing attention is an off-distribution edit that can hurt any network.
# * The lines printed under "What reproduces" say which of the study's claims hold for this model.
#
# ## Exercises
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (knockout masks by hand).** On a toy 4 x 4 grid of patches (numbered row-major),
# `toy_corr[i, j]` says that source patch $i$ has a match in target patch $j$. Build, as
# `(16, 16)` bool arrays, the mask of entries the **image-map** knockout zeroes and the mask of a
# **block** knockout with 3 x 3 blocks (the chapter's blocks are 5 x 5). Source patch 3 has no
# match: what do both masks do to its row, and why? (Then compare with `ko.locality_mask`.)

# %%
from helpers.exercises import check, knockout_masks_test, paired_and_unpaired_medians, removed_attention

toy_grid = (4, 4)
toy_corr = np.zeros((16, 16), bool)
toy_corr[0, 5] = True
toy_corr[6, [6, 7]] = True            # source 6's matches fall in two target patches
toy_corr[15, 15] = True
answer = None   # (image_map, block): two (16, 16) bool arrays

# %%
check("Exercise 1", answer, test=knockout_masks_test(toy_corr, toy_grid, block_size=3),
      hint="a block is the 3 x 3 neighbourhood of each matched target patch on the grid, clipped at its edges")

# %% tags=["hide-cell"]
rows, cols = toy_grid
image_map = np.repeat(toy_corr.any(1, keepdims=True), rows * cols, axis=1)
block = np.zeros_like(toy_corr)
for i, j in zip(*np.nonzero(toy_corr)):
    r, c = divmod(int(j), cols)
    for rr in range(max(r - 1, 0), min(r + 2, rows)):
        for cc in range(max(c - 1, 0), min(c + 2, cols)):
            block[i, rr * cols + cc] = True
answer = (image_map, block)
assert check("Exercise 1", answer, test=knockout_masks_test(toy_corr, toy_grid, block_size=3))
assert (block == ko.locality_mask(torch.as_tensor(toy_corr), "block", toy_grid, 3).numpy()).all()
# Row 3 stays all False: a source patch without a match has no correspondence to remove, so every
# locality leaves its attention alone, as in the study's definition.

# %% [markdown]
# **Exercise 2 (how much attention does a knockout remove?).** Knockout zeroes post-softmax
# attention without renormalising, so a knocked-out row sums to less than 1. `block_b` is the
# view-1-to-view-2 block of the best matching head's attention on the first pair (rows: view-1
# patches as queries; columns: view-2 patches as keys; a full row of the map, over all tokens of
# both views, sums to 1), and `corr_b` the pair's correspondence map. Over the view-1 patches that
# have a match, what is the mean attention that the image-map knockout removes from a row, and the
# mean that the patch knockout removes? Give (image map, patch). What does the gap between them
# suggest about the patch rows of the knockout table?

# %%
from helpers.data import views_from_samples

layer_b, head_b = acc.top(1)[0]                              # the best matching head
hw_b = tuple(np.asarray(pairs[0].images).shape[1:3])
site_b = next(s for s in model.attention_sites(2, hw_b) if s.layer == layer_b)
_, tr_b = model.run_with_trace(views_from_samples(pairs[:1]).to(DEVICE), site_b.name)
block_b = site_b.patch_block(tr_b[site_b.name], 0, 1)[0, head_b].detach().cpu().numpy()   # (P1, P2)
corr_b = ko.correspondence_maps(pairs[:1], patch_size, "12")[0].numpy()                     # (P1, P2) bool
answer = None   # (image_map, patch): two fractions of a row's attention

# %%
check("Exercise 2", answer, removed_attention(block_b, corr_b), rtol=1e-4,
      hint="sum each source row of block_b over the keys each locality zeroes, then average over the matched rows")

# %% tags=["hide-cell"]
matched = corr_b.any(1)
answer = (float(block_b[matched].sum(1).mean()), float((block_b * corr_b)[matched].sum(1).mean()))
assert check("Exercise 2", answer, removed_attention(block_b, corr_b), rtol=1e-4)
print(f"layer {layer_b}, head {head_b}: image map removes {answer[0]:.3f}, patch {answer[1]:.3f} of a matched row")
# The patch knockout removes only the attention on the exact matches; the rest of the row still reads
# view 2, the matches' neighbours included, which in a smooth scene carry nearly the same information.

# %% [markdown]
# **Exercise 3 (a paired difference).** The tables report `delta`, the median over pairs of
# (knocked-out error - clean error), not the difference of the two medians. For the knockout of
# every head's image maps from view 2 to view 1 (`t_all` below: `t_all.clean` and
# `t_all.intervened` are per-pair errors in px), over the pairs valid in both runs
# (`t_all.both_valid`), give both: (median of the differences, difference of the medians). Why do
# the claims use the paired statistic?

# %%
t_all = all_heads["image_map", "21"]
answer = None   # (median of the differences, difference of the medians), px

# %%
check("Exercise 3", answer, paired_and_unpaired_medians(t_all.clean, t_all.intervened, t_all.both_valid),
      rtol=1e-6, hint="np.median(b - a) and np.median(b) - np.median(a), on the valid pairs only")

# %% tags=["hide-cell"]
ok_b = t_all.both_valid
answer = (float(np.median(t_all.intervened[ok_b] - t_all.clean[ok_b])),
          float(np.median(t_all.intervened[ok_b]) - np.median(t_all.clean[ok_b])))
assert check("Exercise 3", answer, paired_and_unpaired_medians(t_all.clean, t_all.intervened, t_all.both_valid),
             rtol=1e-6)
# The pairs differ much more in difficulty (a stereo pair against a large-baseline one) than a knockout
# changes any one of them; the paired difference cancels that spread, so small effects show, and its
# bootstrap resamples pairs with both of their errors together.

# %% [markdown]
# ### Further questions
#
# 1. Re-run with `n_heads=1` in `select_head_sets`: is a single matching head already necessary?
#    And with every head of the best layer?
# 2. Knock out both directions at once (pass the edits of `knockout_edits(..., "12", ...)` and
#    `"21"` together to `model.intervene`): is the damage the sum of the two?
# 3. Replace the unrelated view by a copy of view 1: what does patching restore now?
