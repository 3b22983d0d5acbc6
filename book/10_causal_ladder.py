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
# # 10. A causal ladder
#
# Chapter 6 asked one causal question of the matching heads chapter 5 found: does zeroing them
# hurt the geometry more than zeroing random heads? Zeroing is only the crudest of the edits one can
# make to a network. Each edit answers a slightly different question and each can mislead in its
# own way, so this chapter climbs a ladder of them, on the same heads and the same pairs, from the
# bluntest to the most targeted:
#
# 1. **zero-knockout**: the head's attention set to zero (chapter 6);
# 2. **mean- and resample-ablation**: the head's attention replaced by an *ordinary* pattern, its
#    mean over the pairs, or its pattern on a pair of another scene;
# 3. **activation patching** in both directions, clean into corrupted and corrupted into clean, for
#    the head sets and for every layer;
# 4. **path patching**: the same patch, with the camera token's later attention held fixed, to
#    separate the routes by which the heads reach the cameras;
# 5. **global-to-frame conversion**: a whole global attention layer turned into frame attention,
#    to ask which layers must see both views at all.
#
# Every rung is measured the same way. Each pair is run *clean* (its two views) and *corrupted*
# (view 2 replaced by a view of an unrelated scene, scored against the true pair's ground truth,
# as in chapter 6). The gap between the two mean errors is "what view 2 is worth". A rung that
# edits the clean run is reported as the **share of that gap it opens**; a rung that edits the
# corrupted run as the **share it closes**. Zero means no effect, one the whole gap. The errors
# are chapter 6's (mean root Sampson distance of the pair's true correspondences under the F of
# the predicted cameras, px) and the rotation error of the predicted relative pose (degrees).

# %% tags=["parameters"]
MODEL = "organism"
CHECKPOINT = None
SCALE = "ci"
DEVICE = "cpu"
SEED = 0
DATA = None             # a folder in the book's pair format (data_scripts/make_synthetic); None renders here

# %%
import time

import numpy as np
import torch

from helpers import claims, verdicts
from helpers.experiments import ladder, ladder_paths
from helpers.experiments import knockout as ko
from helpers.experiments.attention import attention_accuracy
from helpers.viz import ladder as ladder_plots
from helpers.data.synthetic.study import study_pairs
from helpers.models import load, model_resolution

T0 = time.time()
if DEVICE == "cpu" and MODEL == "organism":
    torch.set_num_threads(1)  # a small model: in a Jupyter kernel one thread is the fastest
torch.manual_seed(SEED)
np.random.seed(SEED)
model = load(MODEL, CHECKPOINT).to(DEVICE)
BATCH = 20 if MODEL == "organism" else 2
N_RANDOM = 2 if SCALE == "ci" else 4        # random head sets of the matching set's size
N_BOOT = 1000 if SCALE == "ci" else 2000

pairs = study_pairs(SCALE, resolution=model_resolution(model), root=DATA, seed=SEED)
groups = verdicts.scene_groups([p.meta for p in pairs])
print(f"{MODEL}: {len(pairs)} test pairs from {len(set(groups))} scenes, images {pairs[0].images.shape[1:3]}")

# %% [markdown]
# ## The heads and the baseline
#
# The heads are chapter 6's: chapter 5's argmax-correspondence accuracy on these pairs, the
# one-layer and the spread matching sets (leaving out the last layer, whose patch rows cannot reach
# the cameras), joined into one **matching** set. The controls are random sets of the same size,
# drawn uniformly (seeded) over all heads of all layers, as chapter 6 draws them. A random set may
# share a head with the matching set; that makes the comparison conservative (it can only make the
# random sets look more like the matching one).

# %% tags=["nbval-check-output"]
acc = attention_accuracy(model, pairs, batch_size=BATCH, label=MODEL)
n_heads = max(2, min(4, acc.acc.shape[1] - 1))
exclude = (max(acc.layers),) if MODEL in ("organism", "vggt", "da3") else ()
sets6 = ko.select_head_sets(acc, n_heads=n_heads, seed=SEED, exclude_layers=exclude)
matching = sorted({h for name, hs in sets6.items() if name.startswith("matching") for h in hs})
head_sets = {"matching": matching}
for k in range(N_RANDOM):
    head_sets[f"random {k + 1}"] = ko.random_head_set(acc, len(matching), seed=SEED + k)
RANDOMS = [n for n in head_sets if n.startswith("random")]
for name, hs in head_sets.items():
    shared = sorted(set(hs) & set(matching)) if name != "matching" else []
    print(f"{name:<9} {hs}" + (f"  (shares {shared} with the matching set)" if shared else ""))

base = ladder.baseline(model, pairs, batch_size=BATCH)
ok = base.clean.valid & base.corrupted.valid
for metric in ladder.METRICS:
    c, x = base.clean.metric(metric)[ok].mean(), base.corrupted.metric(metric)[ok].mean()
    print(f"mean {metric} error: clean {c:.3g}, view 2 unrelated {x:.3g} {ladder.METRIC_UNITS[metric]} "
          f"(gap {x - c:.3g}), n={int(ok.sum())}")

# %% [markdown]
# If the gap were small, the cameras would barely depend on view 2 and every share below would be a
# ratio of two small numbers; the printed gap says how far to trust them.
#
# ## Rungs 1-3 on the head sets
#
# * **Zero-knockout** removes the head's contribution entirely. It shows *necessity* at best, and
#   only of the head's whole output: a zeroed head writes nothing, a state no input ever produces,
#   so a large effect can be the network failing off its training distribution rather than a
#   mechanism losing a part.
# * **Mean-ablation** replaces each head's pattern by its average over the run's clean pairs (a
#   mean of attention distributions is again one, each row sums to 1). The head keeps attending
#   with its typical, pair-independent routing: what is lost is exactly the pair-specific part, the
#   correspondences. **Resample-ablation** uses the head's pattern on the partner pair of another
#   scene: a real pattern the head produced, but for the wrong images. Both edits stay nearer the
#   training distribution than zeros; they still cannot tell *what* of the pattern matters.
# * **Patching corrupted -> clean** pastes the corrupted run's patterns into the clean run: another
#   damage test, with "wrong" patterns the model produced itself. **Patching clean -> corrupted**
#   is the converse, chapter 6's patching: in the corrupted run, do the clean patterns of these
#   heads bring the geometry back? That is *sufficiency* given the rest of the corrupted run, a
#   different claim from necessity; note that the values the patched heads mix still come from the
#   unrelated view.
#
# Every rung is applied to whole heads of the global attention (every query row, both views).

# %% tags=["nbval-check-output"]
results = ladder.run_ladder(model, pairs, head_sets, base, batch_size=BATCH)
ladder.format_ladder(results, n_boot=N_BOOT, seed=SEED)

# %%
fig = ladder_plots.plot_ladder(results, "matching", RANDOMS, n_boot=N_BOOT, seed=SEED)

# %% [markdown]
# The bars are the share of the gap (mean root Sampson error) with 95 % bootstrap intervals over
# pairs. The rule for each rung is fixed here, before reading the bars: the matching set's edit
# moves the per-pair error further (up for the damage rungs, down for clean -> corrupted) than the
# random sets' edits do (their mean per pair), by a paired mean difference whose 95 % interval lies
# above zero. Pairs of one scene are not independent, so these intervals resample whole scenes;
# Holm's correction runs over the rungs.

# %% tags=["nbval-check-output"]
ev = ladder.matching_vs_random_claims(results, "matching", RANDOMS, groups=groups, seed=SEED)
claims.format_table([{"chapter": "10", **e.as_dict()} for e in ev], max_rows=8)

# %% [markdown]
# ## Rung 3 per layer
#
# The same two patches with every head of one global layer at once, layer by layer. A layer whose
# clean patterns close much of the gap carries, in where its tokens look, what the cameras need; a
# layer whose corrupted patterns open much of it cannot be done without. The two need not agree:
# late layers can look "right" only because the tokens they read were already computed from the
# right inputs.

# %% tags=["nbval-check-output"]
per_layer = ladder.layer_patching(model, pairs, base, batch_size=BATCH)
ladder.format_ladder(per_layer, n_boot=N_BOOT, seed=SEED)

# %%
fig = ladder_plots.plot_layer_patching(per_layer, n_boot=N_BOOT, seed=SEED)

# %% [markdown]
# ## Rung 4: path patching to the camera token
#
# The cameras are read from each view's camera token after the last layer. A clean pattern pasted
# into a matching head at layer $\ell$ can reach that token by two kinds of route: the camera token
# itself reads differently at layer $\ell$ (its own query row in the patched head), or the patch and
# register tokens read differently, change, and the camera token picks the change up in a later
# layer, either because it now attends elsewhere or because what it attends to now holds other
# content. We patch, always in the corrupted run and always the matching heads' clean patterns:
#
# * **all rows**: every query row (= plain patching, the previous section);
# * **all rows, camera frozen**: the same, but in every other attention pattern from the first
#   sender layer on (each later layer's frame attention and the global attention's other heads) the
#   camera tokens' query rows are held at their corrupted values. The camera token keeps looking
#   where it looked in the corrupted run; changes reach it only through the content of the tokens
#   it reads;
# * **tokens only, camera frozen**: only the patch and register tokens' rows of the matching heads
#   are patched, and every camera-token row (the matching heads' own included) is frozen: the route
#   *via the patch tokens' content* alone;
# * **camera rows only**: only the camera tokens' own rows of the matching heads are patched, nothing
#   frozen: the route through the camera token's own attention at the sender layer (and whatever
#   spreads from the camera token afterwards).
#
# What it cannot show: freezing attention rows fixes where a token looks, not what it reads. The
# "frozen" runs still let the sender's change flow through the values and MLPs of every token, so
# they separate *re-routing* from *content*, not one set of tokens from the others. And each path
# is still an edit of a corrupted run, a sufficiency test.

# %% tags=["nbval-check-output"]
PATHS = (("all", False), ("all", True), ("tokens", True), ("camera", False))
PATH_SETS = list(head_sets)[:2] if SCALE == "ci" else list(head_sets)   # ci: the matching set and one random set
paths = [r for name in PATH_SETS
         for r in ladder_paths.path_patching_variants(model, pairs, head_sets[name], base, PATHS, label=name, batch_size=BATCH)]
ladder.format_ladder(paths, n_boot=N_BOOT, seed=SEED)

# %%
fig = ladder_plots.plot_ladder(paths, "matching", PATH_SETS[1:], n_boot=N_BOOT, seed=SEED)
fig.axes[0].set_title("path patching: share of the gap closed", fontsize=10);

# %% [markdown]
# ## Rung 5: which layers must be global?
#
# The bluntest question about geometry: where must the views see each other at all? We convert one
# global attention layer into frame attention: every probability of a query on a key of the *other*
# view is zeroed and each row renormalised over its own view's keys. Because a softmax restricted to
# a subset of keys is the full softmax renormalised over that subset, this *is* frame attention with
# the global block's own weights (tested in `tests/test_ladder.py`); unlike knockout it leaves every
# row a proper distribution. We convert each layer alone, and cumulatively the first $k$ layers.
#
# What it can show: if converting a layer barely changes the cameras, the model does not need
# cross-view information *there* (given all other layers); if converting the first $k$ layers
# leaves the cameras intact, all cross-view communication that matters happens later. What it
# cannot: a converted layer still runs its global weights on inputs they were never trained on,
# frame-only, so a large effect can partly be distribution shift; and one-at-a-time conversion
# misses redundancy between layers (the cumulative curve exposes some of it).

# %% tags=["nbval-check-output"]
sweep = ladder_paths.conversion_sweep(model, pairs, base, batch_size=BATCH)
curves = {m: sweep.curves(m, N_BOOT, SEED) for m in ladder.METRICS}
print(f"{'layer':>5} {'one layer: F share':>22} {'rot share':>10} {'layers 0..i: F share':>24} {'rot share':>10}")
for i, layer in enumerate(sweep.layers):
    s, c = curves["sampson"], curves["rotation"]
    print(f"{layer:>5} {s['single'][i, 0]:>7.2f} [{s['single'][i, 1]:.2f}, {s['single'][i, 2]:.2f}] "
          f"{c['single'][i, 0]:>10.2f} {s['cumulative'][i, 0]:>9.2f} [{s['cumulative'][i, 1]:.2f}, "
          f"{s['cumulative'][i, 2]:.2f}] {c['cumulative'][i, 0]:>10.2f}")

# %%
fig = ladder_plots.plot_conversion(sweep, n_boot=N_BOOT, seed=SEED)

# %% [markdown]
# ## What the ladder says
#
# The sentences below are generated from the numbers above.

# %% tags=["nbval-check-output"]
def share(rows, rung, label, metric="sampson"):
    r = next(r for r in rows if r.rung == rung and r.label == label)
    lo, hi = r.interval(metric, N_BOOT, SEED)
    return r.share(metric), lo, hi, r.n


def say(v):
    return f"{v[0]:.2f} [{v[1]:.2f}, {v[2]:.2f}] (n={v[3]})"


for e in ev:
    rung = e.key.removeprefix("ladder-")
    m = share(results, rung, "matching")
    rnd = np.mean([share(results, rung, n)[0] for n in RANDOMS])
    print(f"- {rung}: matching heads {say(m)} of the gap vs {rnd:.2f} for random sets: {e.verdict}")
p_all, p_frz, p_tok, p_cam = (share(paths, ladder_paths.path_rung(r, f), "matching") for r, f in PATHS)
print(f"- path patching, matching heads: all rows close {say(p_all)}; with the camera token's later attention "
      f"frozen {say(p_frz)}; patch-token rows only, camera frozen {say(p_tok)}; camera rows only {say(p_cam)}")
best_c = max(per_layer, key=lambda r: r.share() if r.rung == "clean->corrupted" else -np.inf)
best_x = max(per_layer, key=lambda r: r.share() if r.rung == "corrupted->clean" else -np.inf)
print(f"- per layer: the clean patterns of {best_c.label} close the most ({best_c.share():.2f}); the corrupted "
      f"patterns of {best_x.label} open the most ({best_x.share():.2f})")
single = curves["sampson"]["single"]
needed = [layer for i, layer in enumerate(sweep.layers) if single[i, 1] > 0.1]
cum = curves["sampson"]["cumulative"]
prefix = next((i for i in range(len(sweep.layers)) if not cum[i, 2] < 0.1), len(sweep.layers))
print(f"- conversion: layers whose conversion alone opens more than 10 % of the gap (interval above 0.1): "
      f"{needed or 'none'}; converting layers 0..k keeps the whole interval below 10 % "
      + (f"up to k = {sweep.layers[prefix - 1]}" if prefix else "for no k (not even layer 0 alone)"))
print(f"- with every global layer converted the views never meet: {cum[-1, 0]:.2f} of the gap, "
      + ("less than an unrelated view 2 costs (no second view is better than a wrong one)" if cum[-1, 0] < 1
         else "as much as an unrelated view 2 costs"))
zero = share(results, "zero", "matching")
if zero[0] > 1:
    print(f"- zeroing the matching heads opens {zero[0]:.2f} of the gap: worse than an unrelated view 2, "
          "a sign of the off-distribution damage zeros do; the mean/resample rungs are the fairer measure")

# %%
print(f"(this chapter ran in {time.time() - T0:.0f} s)")

# %% [markdown]
# How to read the ladder. Agreement across rungs is the point: if the matching heads matter under
# zeros only, the effect is probably the network breaking off-distribution; if they matter under
# mean- and resample-ablation too, it is the pair-specific routing that matters; if their clean
# patterns also restore the geometry, that routing is sufficient as well as necessary, given the
# rest of the run. Random sets of the same size are the yardstick at every rung; where they move
# the error as much, the heads chosen for matching are not special for the cameras, whatever their
# matching accuracy. The path and conversion rungs are descriptive: they locate *where* the
# cross-view information that the cameras use flows, which the verdicts above do not.
#
# ## Exercises and further questions
#
# 1. Mean-ablation over a batch of one pair changes nothing (test it: `ladder.ablation(model,
#    pairs[:1], matching, "mean", ladder.baseline(model, pairs[:1]))`). Why, and what does that say
#    about how many pairs the mean needs before the ablation means anything?
# 2. Convert every layer *except* one (`ladder_paths.conversion_edits(sites, [...])` with
#    `model.intervene`): is one global layer enough for the cameras?
# 3. Path-patch the per-layer sets instead of the matching heads: in which layers does the camera
#    token's own row carry the effect?
