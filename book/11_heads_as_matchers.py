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
# # 11. Heads as matchers: pre- vs post-softmax, reciprocity, and SIFT
#
# Chapter 5 scored every cross-view attention head by one rule: for a patch of view 1, the view-2
# patch with the highest post-softmax attention is a *hit* when it shows the same surface point.
# Some heads of the organism hit far above chance. This chapter takes those heads seriously as
# *matchers* and asks three questions a matching engineer would ask of any correspondence score:
#
# 1. **Before or after the softmax?** A head computes raw scores $s_{ij} = q_i \cdot k_j / \sqrt{d}$
#    and turns each query row into probabilities $p_{ij} = e^{s_{ij}} / Z_i$. Does it matter which
#    of the two we read? (For the argmax: no, and we show exactly why. For everything softer: yes.)
# 2. **Are the matches reciprocal?** A classical matcher keeps a match only when it is *mutual*:
#    $i$'s best partner is $j$ and $j$'s best partner is $i$. How many of a head's matches are, and
#    are the mutual ones more often right?
# 3. **Is a head a good matcher?** We read the best heads' attention as a correspondence cost
#    volume, take its mutual nearest patches as point matches, fit $F$ by RANSAC, and compare the
#    result with SIFT + ratio test + RANSAC on the same pairs.
#
# The reusable code is in `helpers.experiments.head_matching`; every statistic is reduced inside the attention
# hooks, so the same cells run on VGGT or DUSt3R on a GPU.

# %% tags=["parameters"]
MODEL = "organism"      # "organism" | "vggt" | "dust3r" (DA3 has no pre-softmax hook: dual softmax is skipped)
CHECKPOINT = None       # None: the shipped organism; a snapshot name or a local checkpoint path
SCALE = "ci"            # "ci" (a minute on a laptop) | "full" (the study's scale)
DEVICE = "cpu"
SEED = 0
DATA = None             # a folder written by data_scripts/make_synthetic; None renders the pairs here
SPLIT = "test_small"    # the evaluation split (chapter 5's); heads are chosen on "val", never on it
TOP_K = 3               # heads averaged into the multi-head cost volume
SIFT_UPSAMPLE = 2       # SIFT runs on images enlarged by this factor (as chapter 7)
SIFT_RENDER = 4         # also SIFT on the same pairs rendered at this multiple of the model's resolution (0: skip)

# %%
import numpy as np
import torch
import matplotlib.pyplot as plt

from helpers.experiments import attention as C
from helpers.experiments import head_matching as HM
from helpers.viz import head_matching as VHM
from helpers.data.synthetic.study import study_pairs
from helpers.claims import Claim, Exceeds
from helpers.data import views_from_samples
from helpers.models import load, model_resolution
from helpers.tables import Table

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())

model = load(MODEL, CHECKPOINT).to(DEVICE).eval()
RES = model_resolution(model)
pairs = study_pairs(SCALE, resolution=RES, root=DATA, split=SPLIT, seed=SEED)
selection = study_pairs(SCALE, resolution=RES, root=DATA, split="val", seed=SEED)
sites = model.attention_sites(2, (RES, RES))
GRID, PS = sites[0].grid, model.patch_size
print(f"{MODEL}: {len(sites)} cross-view attention layers, {RES}x{RES} px input, {PS} px patches -> "
      f"{GRID[0]}x{GRID[1]} = {GRID[0] * GRID[1]} patches per view")
print(f"{len(pairs)} evaluation pairs ({SPLIT}), {len(selection)} head-selection pairs (val)")

# %% [markdown]
# ## 1. Pre- vs post-softmax
#
# Every attention block now has two hook points: `attn.hook_scores` sees the raw scores
# $s = q k^\top / \sqrt{d}$ before the softmax, `attn.hook_pattern` the probabilities after it.
# First we check, on one pair and one layer, that they are what they claim: the softmax of the
# scores *is* the pattern.

# %% tags=["nbval-check-output"]
site = sites[model.num_layers // 2]
base = site.name.rsplit(".", 1)[0]
_, trace = model.run_with_trace(views_from_samples(pairs[:1]).to(DEVICE), [f"{base}.hook_scores", site.name])
scores, pattern = trace[f"{base}.hook_scores"], trace[site.name]
print(f"{base}: scores {tuple(scores.shape)}; max |softmax(scores) - pattern| = "
      f"{float((scores.softmax(-1) - pattern).abs().max()):.1e}")
s12, p12 = site.patch_block(scores, 0, 1), site.patch_block(pattern, 0, 1)
print("row argmax over view 2's patches, scores vs pattern: identical in",
      f"{float((s12.argmax(-1) == p12.argmax(-1)).float().mean()):.0%} of rows;",
      f"column argmax (over view 1's patches): identical in {float((s12.argmax(-2) == p12.argmax(-2)).float().mean()):.0%}")

# %% [markdown]
# Why the rows agree and the columns do not: within row $i$, $p_{ij} = e^{s_{ij}} / Z_i$ is an
# increasing function of $s_{ij}$ with one constant $Z_i$ for the whole row, so the order of the
# entries, hence the argmax over *any* subset of the row (here: view 2's patches), is the same.
# Chapter 5's accuracy therefore cannot tell the scores from the pattern. Three things can:
#
# * **soft measures**: how much attention lands on the true patch. The pattern spreads each row
#   over *every* token (view 1's own patches, the camera and register tokens, view 2), so
#   $p_{ij} = m_i \cdot \mathrm{softmax}_{j \in \text{view 2}}(s_{ij})$, where $m_i$ is the row's
#   mass on view 2. Reading the scores as a matcher over view 2 gives the second factor alone.
#   We measure both on the true patches and on their 3x3 neighbourhood.
# * **column operations**: $Z_i$ cancels along a row but not down a column, so a dual softmax
#   $\mathrm{softmax}_j(s) \cdot \mathrm{softmax}_i(s)$ of the scores and the row- and column-
#   normalised pattern rank the entries differently.
# * **the whole row**: the argmax over all keys can leave view 2's patches altogether; a stricter
#   rule ("the head's single favourite token is the true patch") scores those rows as misses, but
#   again identically for scores and pattern.

# %% tags=["nbval-check-output"]
hm = HM.head_matching(model, pairs, label=MODEL)
assert torch.allclose(hm.rate("agree"), torch.ones(()).double()), "argmax differs pre/post softmax"
print(f"restricted argmax identical pre and post softmax in every row of every head "
      f"({int(hm.consts['sources'].sum())} scored rows x {len(hm.layers) * len(hm.heads)} heads)")
cols = [("argmax_post", "argmax"), ("full_row", "full-row argmax"), ("inside", "row argmax in view 2"),
        ("row_mass", "mass on view 2"), ("soft_pre", "soft pre"), ("soft_post", "soft post"),
        ("soft_pre3", "soft pre 3x3"), ("soft_post3", "soft post 3x3"), ("dual_pre", "dual pre"),
        ("dual_post", "dual post")]
best = {l: hm.rate("argmax_post")[i].mean(-1).argmax().item() for i, l in enumerate(hm.layers)}
rows = []
for i, l in enumerate(hm.layers):
    h = best[l]
    rows.append([l, h] + [f"{float(hm.rate(m)[i, h].mean()):.3f}" for m, _ in cols])
print("best head of each layer (by argmax accuracy), mean of both directions:")
print(Table(rows, ["layer", "head"] + [c for _, c in cols]))
print(f"chance: argmax / soft {float(hm.chance('soft_post').mean()):.3f}, soft 3x3 {float(hm.chance('soft_post3').mean()):.3f}")

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
VHM.plot_pre_post(axes[0], hm, neighbourhood=False)
VHM.plot_pre_post(axes[1], hm, neighbourhood=True)
axes[0].set_title("mass on the true patch (view 1 → 2)", fontsize=9)
axes[1].set_title("mass on the true patch or its 3x3 neighbours", fontsize=9)
axes[1].legend(fontsize=9, loc="upper left")
plt.show()

# %%
L_BEST, H_BEST = hm.top(1)[0]
i_best = hm.layers.index(L_BEST)
soft_pre_b, soft_post_b = hm.value("soft_pre", L_BEST, H_BEST), hm.value("soft_post", L_BEST, H_BEST)
mass_b = hm.value("row_mass", L_BEST, H_BEST)
dual_gain = float((hm.rate("dual_pre") - hm.rate("argmax_post")).mean(-1).max())
dual_pp = float((hm.rate("dual_pre") - hm.rate("dual_post")).abs().max())
print(f"best head: layer {L_BEST}, head {H_BEST}. Forward: argmax {hm.value('argmax_post', L_BEST, H_BEST):.3f}; "
      f"soft pre {soft_pre_b:.3f} vs post {soft_post_b:.3f} (its rows keep {mass_b:.0%} of their mass for view 2); "
      f"full-row argmax {hm.value('full_row', L_BEST, H_BEST):.3f}")
print(f"dual softmax vs plain argmax: largest gain of any head {dual_gain:+.3f}; "
      f"largest |dual pre - dual post| {dual_pp:.3f}")

# %% [markdown]
# The argmax curve is one curve: pre and post cannot differ there, and the assertion above checked
# it on every scored row. The soft curves differ by the factor $m_i$: read as probabilities over
# view 2, the scores of the best head put the mass printed above on the true patch, the model's own
# pattern (which also attends within view 1 and to the special tokens) correspondingly less. So a
# "soft accuracy" depends on which of the two is read, and the study's rule sidesteps the question
# by using the argmax. The dual softmax, which needs the raw scores, changes the argmax accuracy
# by the amounts printed above; column normalisation can only help where several view-1 patches
# compete for one view-2 patch.
#
# ## 2. Reciprocity
#
# A view-1 patch $i$ is **mutual** when the view-2 patch $j$ it picks (its argmax, forward) picks
# $i$ back (its argmax, reverse). For a head that chose its argmaxes at random, independently in
# the two directions, $j$'s choice is $i$ with probability $1/P$ whatever $j$ is: the chance mutual
# fraction is $1/P$ ($P$ patches per view, printed below), and a mutual match is then correct with the
# ordinary chance level. Mutual matches are only worth keeping if they are *more often correct*
# than the rest.

# %% tags=["nbval-check-output"]
chance_frac = float(hm.chance("mutual_fraction")[0])
chance_acc = float(hm.chance("mutual_accuracy")[0])
print(f"chance: mutual fraction {chance_frac:.4f} (1/{GRID[0] * GRID[1]}), accuracy of mutual matches {chance_acc:.4f}")
rows = []
for l, h in hm.top(6):
    a, alo, ahi = hm.interval("argmax_post", l, h, "12", seed=SEED)
    f, flo, fhi = hm.interval("mutual_fraction", l, h, "12", seed=SEED)
    m, mlo, mhi = hm.interval("mutual_accuracy", l, h, "12", seed=SEED)
    rows.append([l, h, f"{a:.3f} [{alo:.3f}, {ahi:.3f}]", f"{f:.3f} [{flo:.3f}, {fhi:.3f}]",
                 f"{m:.3f} [{mlo:.3f}, {mhi:.3f}]"])
print(f"top heads, view 1 -> 2, 95% bootstrap intervals over n={hm.num_pairs} pairs:")
print(Table(rows, ["layer", "head", "accuracy (all)", "mutual fraction", "accuracy (mutual)"]))

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
VHM.plot_mutual(axes, hm)
axes[0].set_title("how many matches are mutual (view 1 → 2)", fontsize=9)
axes[1].set_title("are mutual matches more often right? (every head)", fontsize=9)
plt.show()

# %%
acc_all = hm.rate("argmax_post")[..., 0].flatten()
acc_mut = hm.rate("mutual_accuracy")[..., 0].flatten()
strong = acc_all > 5 * float(hm.chance("argmax_post")[0])
lift = (acc_mut - acc_all)[strong]
print(f"{int(strong.sum())} heads above 5x chance: mutual matches are more accurate than all matches in "
      f"{int((lift > 0).sum())} of them (median lift {float(lift.median()) if len(lift) else float('nan'):+.3f}); "
      f"best head: {hm.value('mutual_fraction', L_BEST, H_BEST):.0%} of its sources mutual "
      f"({hm.value('mutual_fraction', L_BEST, H_BEST) / chance_frac:.0f}x chance), "
      f"accuracy {hm.value('argmax_post', L_BEST, H_BEST):.3f} -> {hm.value('mutual_accuracy', L_BEST, H_BEST):.3f} among them")

# %% [markdown]
# The right panel is a classical matcher's precision-recall trade: the mutual check keeps a fraction
# of a head's matches (left panel, against its chance level), and it pays off where the kept ones
# are more often correct (points above the diagonal; the line above counts those heads). Mutual
# matches of the best heads are what we feed to a robust estimator next.
#
# ## 3. A head as a matcher, against SIFT
#
# The matcher: choose heads on the **validation** split (never on the pairs we score), average
# their view 1 → 2 patterns into one cost volume $C_{12}$ and their view 2 → 1 patterns into
# $C_{21}$, keep the mutual nearest patches, place each match at the two patch centres, and fit
# $F$ with OpenCV's RANSAC (inlier threshold half a patch, fixed in advance: that is the size of the
# quantisation error of a patch-centre match). We score $F$ as every chapter does: the mean root
# Sampson distance of the pair's dense ground-truth correspondences, plus the rotation error of the
# pose $E = K_2^\top F K_1$ gives with the true intrinsics. The baselines on the same pairs:
#
# * **SIFT** + Lowe's ratio test + RANSAC (1 px), on the images and on enlarged ones (bicubic, by
#   `SIFT_UPSAMPLE`, keypoints mapped back: the renders are small for SIFT's detector), and on the
#   same pairs *rendered* at `SIFT_RENDER` times the resolution (same cameras; keypoints mapped back to
#   the model's pixels, so every error is in the same units): SIFT with the detail a real camera gives;
# * **true patch matches**: one ground-truth patch match per view-1 patch, placed at patch centres
#   exactly like the head's matches. A matcher on this patch grid should not be expected to do
#   better than this on average; its error is the price of the patch grid alone.

# %% tags=["nbval-check-output"]
hm_sel = HM.head_matching(model, selection)
heads_1, heads_k = hm_sel.top(1), hm_sel.top(TOP_K)
print(f"chosen on val: best head {heads_1[0]}, top {TOP_K}: {heads_k}")
methods = {}
for label, heads in ((f"head {heads_1[0]}", heads_1), (f"top-{TOP_K} heads", heads_k)):
    c12, c21 = HM.cost_volumes(model, pairs, heads)
    methods[label] = HM.volume_rows(pairs, c12, c21, GRID, PS, label)
methods["true patch matches"] = HM.oracle_rows(pairs, PS, GRID)
methods["SIFT"] = HM.sift_rows(pairs)
methods[f"SIFT {SIFT_UPSAMPLE}x"] = HM.sift_rows(pairs, upsample=SIFT_UPSAMPLE)
HIRES = f"SIFT on {SIFT_RENDER}x renders"
if SIFT_RENDER > 1 and DATA is None:  # a dataset on disk cannot be re-rendered
    hires = study_pairs(SCALE, resolution=SIFT_RENDER * RES, split=SPLIT, seed=SEED)
    methods[HIRES] = HM.sift_rows(pairs, hires=hires)
rows = []
for label, r in methods.items():
    s = np.array([x["sampson"] for x in r])
    rot = np.array([x["rot_err"] for x in r])
    corr = np.array([x["correct"] for x in r])
    rows.append([label, f"{np.mean([x['matches'] for x in r]):.0f}",
                 "-" if np.isnan(corr).all() else f"{np.nanmean(corr):.2f}",
                 f"{int(np.isfinite(s).sum())}/{len(r)}", f"{np.nanmedian(s):.2f}", f"{np.nanmedian(rot):.1f}"])
print(Table(rows, ["method", "matches / pair", "true patch matches", "F found", "median Sampson (px)",
                   "median rotation error (deg)"]))

# %%
MATCHER = f"top-{TOP_K} heads"
BASE = f"SIFT {SIFT_UPSAMPLE}x"
scenes = [p.meta.get("scene_id", k) for k, p in enumerate(pairs)]
nonstereo = [k for k, p in enumerate(pairs) if p.meta.get("config") != "stereo"]
comparisons = {}
for a, b in ((MATCHER, BASE), (f"head {heads_1[0]}", BASE), (MATCHER, "SIFT"), (MATCHER, "true patch matches")):
    comparisons[f"{a} - {b}"] = HM.compare(methods[a], methods[b], seed=SEED)
comparisons[f"{MATCHER} - {BASE}, no stereo"] = HM.compare([methods[MATCHER][k] for k in nonstereo],
                                                            [methods[BASE][k] for k in nonstereo], seed=SEED)
if HIRES in methods:
    comparisons[f"{MATCHER} - {HIRES}, no stereo"] = HM.compare([methods[MATCHER][k] for k in nonstereo],
                                                                 [methods[HIRES][k] for k in nonstereo], seed=SEED)
comparisons[f"{MATCHER} - {BASE}, rotation (deg)"] = HM.compare(methods[MATCHER], methods[BASE], key="rot_err", seed=SEED)
for name, c in comparisons.items():
    print(f"{name}: paired median difference {c['diff']:+.2f} [{c['lo']:+.2f}, {c['hi']:+.2f}] over n={c['n']} pairs "
          f"where both found F (a lower in {c['wins_a']:.0%}); no F: {c['fail_a']} vs {c['fail_b']} of {c['pairs']}")

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), constrained_layout=True)
VHM.plot_pairs_scatter(axes[0], methods[MATCHER], methods[BASE])
axes[0].set_title("Sampson error per pair (x: no F; below 0.01 px drawn at 0.01)", fontsize=9)
VHM.plot_differences(axes[1], {k: v for k, v in comparisons.items() if "rotation" not in k})
axes[1].set_title("paired median differences, 95% bootstrap intervals over pairs", fontsize=9)
plt.show()

# %% [markdown]
# Two things in these numbers are properties of the *patch grid*, not of the heads, and must be
# said before any verdict. First, the **stereo** pairs: their epipolar lines are the image rows, a
# patch-centre match in the same row satisfies $y_2 = y_1$ exactly, and so a patch matcher fits
# the stereo $F$ perfectly however coarse its cells (the zeros in the scatter plot). That is why
# the comparison is repeated without the stereo pairs. Second, the **cost of the cells**: the
# true patch matches, which no patch-level matcher can beat on average, already have the error
# printed below, and it grows with the cell size.

# %% tags=["nbval-check-output"]
cells = [c for c in (PS // 2, PS, 2 * PS) if c >= 2 and RES // c >= 3]
floor = {c: np.nanmedian([r["sampson"] for k, r in enumerate(HM.oracle_rows(pairs, c)) if k in nonstereo])
         for c in cells}
print("true patch matches at patch centres, median Sampson error on non-stereo pairs: " +
      ", ".join(f"{c} px cells {v:.2f} px" for c, v in floor.items()))
print(f"for comparison, {BASE} on the same pairs: "
      f"{np.nanmedian([methods[BASE][k]['sampson'] for k in nonstereo]):.2f} px; "
      f"{MATCHER}: {np.nanmedian([methods[MATCHER][k]['sampson'] for k in nonstereo]):.2f} px")

# %% [markdown]
# ### One pair, drawn
#
# The matches of the multi-head volume on one pair with a real viewpoint change: green lines join
# true patch matches, red ones do not; the faint grid is the model's patch grid, to which every
# match is snapped.

# %%
k_ex = next((k for k in nonstereo if pairs[k].meta.get("config") == "small"), nonstereo[0] if nonstereo else 0)
c12, c21 = HM.cost_volumes(model, pairs[k_ex:k_ex + 1], heads_k)
p1, p2, mp = HM.match_points(c12[0], c21[0], GRID, PS)
true_map = C.patch_maps_for(pairs[k_ex], PS, GRID)["12"]
ok = true_map[mp[:, 0], mp[:, 1]].numpy() if len(mp) else np.zeros(0, bool)
fig, ax = plt.subplots(figsize=(9, 4.6), constrained_layout=True)
VHM.plot_matches(ax, pairs[k_ex], p1, p2, ok, patch_size=PS)
r_ex = methods[MATCHER][k_ex]
ax.set_title(f"{MATCHER}: {len(p1)} mutual matches, {ok.mean() if len(ok) else float('nan'):.0%} true patch matches; "
             f"Sampson {r_ex['sampson']:.2f} px (SIFT {SIFT_UPSAMPLE}x: {methods[BASE][k_ex]['sampson']:.2f} px); "
             f"{pairs[k_ex].meta.get('category')}, {pairs[k_ex].meta.get('config')}", fontsize=9)
plt.show()

# %% [markdown]
# ## Does a head's attention, used as a matcher, beat SIFT?
#
# The rule, fixed in advance: the multi-head attention matcher has a lower median Sampson error
# than SIFT on enlarged images (the stronger SIFT) on the non-stereo pairs where both find an $F$;
# 95% bootstrap interval of the paired median difference entirely below zero, resampling whole
# scenes (the pairs of one scene are not independent). Pairs where a method finds no $F$ are
# reported beside it, not hidden. (The claim is the book's own, not the study's; "reproduced" here
# means the rule passed.)
#
# Read the verdict with its handicap in mind: the baseline SIFT sees the same small renders the
# model sees, enlarged bicubically, and the book's synthetic surfaces are smooth, with little of the
# texture SIFT's detector needs. The run on higher-resolution renders (printed below) shows how much
# of SIFT's trouble is the resolution and how much the scenes. Either way the comparison is about
# *these* images, not a claim that attention heads beat SIFT on photographs.

# %% tags=["nbval-check-output"]
claim = Claim("heads-vs-sift", "attention heads used as a matcher give a lower Sampson error than SIFT",
              "(beyond the study)", "paired median Sampson error (px), non-stereo pairs",
              f"SIFT {SIFT_UPSAMPLE}x + ratio test + RANSAC on the same pairs", Exceeds(lower_is_better=True, unit=" px"))
a_err = [methods[MATCHER][k]["sampson"] for k in nonstereo]
b_err = [methods[BASE][k]["sampson"] for k in nonstereo]
if len(nonstereo) >= 2:
    ev = claim.test(a_err, b_err, groups=[scenes[k] for k in nonstereo], seed=SEED, label_a=MATCHER, label_b=BASE)
else:
    ev = claim.not_testable("fewer than two non-stereo pairs")
print(f"verdict: {ev.verdict} -- {ev.number}" + (f" ({ev.note})" if ev.note else ""))
c_ns = comparisons[f"{MATCHER} - {BASE}, no stereo"]
print(f"failures (no F): {MATCHER} {c_ns['fail_a']}/{c_ns['pairs']}, {BASE} {c_ns['fail_b']}/{c_ns['pairs']}")
c_hr = comparisons.get(f"{MATCHER} - {HIRES}, no stereo")
if c_hr is not None:
    print(f"against {HIRES} (non-stereo): paired median difference {c_hr['diff']:+.2f} px "
          f"[{c_hr['lo']:+.2f}, {c_hr['hi']:+.2f}], n={c_hr['n']}; no F: {c_hr['fail_a']} vs {c_hr['fail_b']} of {c_hr['pairs']}")

# %% [markdown]
# ## Summary

# %%
c_all = comparisons[f"{MATCHER} - {BASE}"]
c_rot = comparisons[f"{MATCHER} - {BASE}, rotation (deg)"]
better = "lower than" if c_ns["hi"] < 0 else "higher than" if c_ns["lo"] > 0 else "not distinguishable from"
print(f"""* Pre vs post softmax: the argmax over the other view's patches was identical in every scored row of every head,
  so chapter 5's accuracy is the same read either way. The soft measures differ: the best head (layer {L_BEST}, head {H_BEST})
  puts {soft_pre_b:.3f} of its view-2 probability on the true patch, but only {soft_post_b:.3f} of its whole row, since it
  keeps {mass_b:.0%} of its attention for view 2. The dual softmax (raw scores needed) moves the argmax accuracy
  by at most {dual_gain:+.3f}.
* Reciprocity: {hm.value('mutual_fraction', L_BEST, H_BEST):.0%} of the best head's view-1 patches are mutual matches
  ({hm.value('mutual_fraction', L_BEST, H_BEST) / chance_frac:.0f}x the chance level 1/{GRID[0] * GRID[1]}), and they are right
  {hm.value('mutual_accuracy', L_BEST, H_BEST):.0%} of the time against {hm.value('argmax_post', L_BEST, H_BEST):.0%} for all its matches.
* As a matcher, the top-{TOP_K} heads' mutual patch matches give an F whose median Sampson error is {better} SIFT {SIFT_UPSAMPLE}x's
  on the non-stereo pairs: paired median difference {c_ns['diff']:+.2f} px [{c_ns['lo']:+.2f}, {c_ns['hi']:+.2f}], n={c_ns['n']}
  (all pairs: {c_all['diff']:+.2f} [{c_all['lo']:+.2f}, {c_all['hi']:+.2f}], n={c_all['n']}; rotation error {c_rot['diff']:+.1f} deg
  [{c_rot['lo']:+.1f}, {c_rot['hi']:+.1f}]); verdict: {ev.verdict}. No F: heads {c_all['fail_a']}, SIFT {c_all['fail_b']} of {c_all['pairs']} pairs.""" +
      ("" if c_hr is None else f"""
  SIFT on {SIFT_RENDER}x renders does not change the picture qualitatively: difference {c_hr['diff']:+.2f} px
  [{c_hr['lo']:+.2f}, {c_hr['hi']:+.2f}], n={c_hr['n']} (no F on {c_hr['fail_b']} of {c_hr['pairs']})."""
       if c_hr['hi'] < 0 else f"""
  But SIFT on {SIFT_RENDER}x renders is a different matter: difference {c_hr['diff']:+.2f} px
  [{c_hr['lo']:+.2f}, {c_hr['hi']:+.2f}], n={c_hr['n']}: with the detail of a larger image, SIFT is not beaten.""") + f"""
* The patch grid is coarse: true patch matches at {PS} px cells already cost {floor.get(PS, float('nan')):.2f} px (median, non-stereo),
  and on stereo pairs the grid fits F exactly for free. A patch-level head matcher should not be expected to go
  below the first number without sub-patch refinement; the floor grows with the cell (the 2x cells above), so at
  VGGT's 14 px cells it is higher still.""")
