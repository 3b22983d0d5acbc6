# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: tags,-all
#     notebook_metadata_filter: kernelspec,jupytext
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3 (book)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 7. Learned priors under perturbation
#
# Chapters 4–6 looked for geometry *inside* the model. This chapter looks from the outside: we
# change the input in controlled ways and compare how the model and the classical pipeline
# degrade. A method that computes epipolar geometry from local matches should fail when the
# matches are missing or ambiguous; a method that leans on priors learned from data may keep
# answering — sometimes correctly (it uses context a matcher ignores), sometimes by hallucinating.
#
# The study (its section 5 and appendix E) does this for VGGT with four perturbations:
#
# 1. **occlusion**: white patches hide the matches of chosen patches in view 2;
# 2. **lighting**: darker, brighter, top-lit, neon, rainbow and warm light on one view or both;
# 3. **repetition and symmetry**: several identical symmetric objects on a circle, with shadows
#    that break the symmetry or with a light that keeps it;
# 4. **focal length**: 24–100 mm on a 36 mm sensor, across the four camera configurations.
#
# Every experiment is scored the same way for every method: the root Sampson error (pixels) of
# the method's fundamental matrix on the ground-truth correspondences, a **failure** being an
# invalid output or an error above 10 px (the study's rule), the median taken over successes.
#
# With `DATA` pointing at a folder of real pairs (`data_scripts/convert_middlebury.py`, ...), the
# occlusion experiment runs on those pairs, scored against their own ground truth (the calibration's
# $F$; the hidden patches come from their ground-truth correspondences). The other three need
# *controls* that only a renderer gives (the same scene relit, repeated or refocused while its
# geometry stays fixed), so on real data the chapter skips them and says so, and the claims, whose
# rules judge the four experiments together, are not decided.

# %% tags=["parameters"]
MODEL = "organism"      # organism | vggt | dust3r | da3
CHECKPOINT = None       # local weights (None: the organism's shipped checkpoint)
SCALE = "ci"            # "ci": a few scenes per experiment; "full": the study's counts
DEVICE = "cpu"
SEED = 0
RESOLUTION = None       # None: the model's own training resolution
SIFT_UPSAMPLE = 2       # SIFT runs on images enlarged by this factor (the organism's images are small)
LOFTR_WEIGHTS = None    # path to kornia's loftr_outdoor.ckpt to add a learned matcher
N_OCCLUDED = 4          # view-1 patches whose matches are hidden per pair (the study shows four)
DATA = None             # a folder of real pairs (data_scripts/convert_*.py): the occlusion experiment runs on them
RESULTS = "../build/results"  # where chapters 4-7 record their verdicts on the study's claims
COMMITTED = "../results"       # the full-scale results committed with the book (data_scripts/run_study.py)

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from helpers import claims
from helpers.experiments import priors
from helpers.data.real.folders import correspondence_kinds, data_kind, load_pairs
from helpers.data.synthetic.assets import SYMMETRIC, UNIQUE
from helpers.models import load
from helpers.data.synthetic.scenes import CONFIGS, FOCALS_MM, LIGHTINGS, REPETITION_INSTANCES, TEST, TEST_LARGE, render_pair

torch.manual_seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())  # one thread: faster on shared cores
model = load(MODEL, CHECKPOINT).to(DEVICE)
size = RESOLUTION or getattr(getattr(model, "cfg", None), "image_size", None) or 224
patch = model.patch_size
size = size // patch * patch
print(f"{MODEL}: {size} px images, patch {patch} px, {model.num_layers} layers")

full = SCALE == "full"
REAL = data_kind(DATA) == "pairs"   # real pairs: only the occlusion experiment, which needs no renderer
DATASET = Path(DATA).name if REAL else "synthetic"
SKIP = ("skipped on real pairs ({}): this experiment needs rendered controls (the same scene relit, repeated "
        "or refocused with its ground truth unchanged), which a real dataset cannot provide")
if DATA is not None and not REAL:
    print(f"DATA={DATA} holds synthetic splits: this chapter renders its own perturbed pairs (fixed configurations)")
# held-out instances only (helpers.data.synthetic.scenes.SPLIT_INSTANCES): never trained on, never used to choose a checkpoint
scenes_occlusion = [(c, i) for c in UNIQUE for i in (TEST_LARGE if full else TEST[:1])]  # 40 at full scale
scenes_light = [(c, TEST[0]) for c in (UNIQUE if full else UNIQUE[::3])]
matcher = None
if LOFTR_WEIGHTS:
    matcher = priors.LoFTRMatcher(LOFTR_WEIGHTS, DEVICE)
else:
    print("LoFTR is skipped: set LOFTR_WEIGHTS to a local loftr_outdoor.ckpt (kornia's LoFTR weights) "
          "to add a learned matcher to every comparison.")


def table(results: dict[str, dict], title: str) -> None:
    print(title)
    print(f"  {'method':14s} {'n':>4s} {'failure':>8s} {'median px':>10s}")
    for name, r in results.items():
        print(f"  {name:14s} {r['n']:4d} {r['failure_rate']:8.0%} {r['median_px']:10.2f}")


# %% [markdown]
# ## 1. Occlusion
#
# For each test pair (small viewpoint change, 10–25°, 50 mm) we pick view-1 patches with known
# correspondences on the object, find the view-2 patches that hold their matches, and paint those
# and their 3×3 patch neighbourhoods white. Nothing of what the patch looked like in view 2 is
# left; a matcher can only fail there, and a model that still "finds" the correspondence must be
# inferring it from context.

# %%
rng = np.random.default_rng(SEED)
if REAL:  # real pairs at the model's size, a few per scene and angle bin at ci scale
    clean = load_pairs(DATA, per_bin=None if full else 2, seed=SEED, size=size)
    print(f"{len(clean)} real pairs from {DATASET}; correspondences: {'; '.join(correspondence_kinds(clean))}")
else:
    clean = [render_pair(c, i, "small", 50, size, seed=SEED) for c, i in scenes_occlusion]
occlusions = [priors.occlude(s, patch, N_OCCLUDED, rng) for s in clean]
occluded = [o.sample for o in occlusions]

example = occlusions[0]
fig, axes = plt.subplots(1, 3, figsize=(10, 3.4))
axes[0].imshow(clean[0].images[0]); axes[0].set_title("view 1 (chosen patches)")
g1 = size // patch
for p in example.sources:
    r, c = divmod(int(p), g1)
    axes[0].add_patch(plt.Rectangle((c * patch - 0.5, r * patch - 0.5), patch, patch, fill=False, ec="lime", lw=2))
axes[1].imshow(clean[0].images[1]); axes[1].set_title("view 2, clean")
axes[2].imshow(example.sample.images[1]); axes[2].set_title("view 2, matches occluded")
for ax in axes:
    ax.set_axis_off()
plt.tight_layout(); plt.show()

# %% tags=["nbval-check-output"]
occ_clean = priors.compare_methods(model, clean, sift_upsample=SIFT_UPSAMPLE, matcher=matcher, device=DEVICE)
occ_occluded = priors.compare_methods(model, occluded, sift_upsample=SIFT_UPSAMPLE, matcher=matcher, device=DEVICE)
table(occ_clean, f"clean pairs ({len(clean)})")
table(occ_occluded, "occluded pairs")
print("\nchange of the median Sampson error (occluded - clean), px:")
for name in occ_clean:
    both = occ_clean[name]["valid"] & occ_occluded[name]["valid"]
    delta = np.median(occ_occluded[name]["errors"][both] - occ_clean[name]["errors"][both]) if both.any() else np.nan
    print(f"  {name:14s} {delta:+.2f}  (pairs valid in both: {both.sum()})")

# %% [markdown]
# The second half of the study's occlusion experiment looks inside: for every occluded source
# patch, in how many of the model's layer × head attention maps does the argmax still land on one
# of its (now white) matches? The clean pair gives the reference count.

# %% tags=["nbval-check-output"]
heads_clean, heads_occ, heads_chance, heads_pair = [], [], [], []
for k, (s, o) in enumerate(zip(clean, occlusions)):
    hits = priors.matched_heads(model, s, o.sources, o.targets, DEVICE)  # (layers, heads, n)
    heads_clean.append(hits.sum((0, 1)))
    heads_occ.append(priors.matched_heads(model, o.sample, o.sources, o.targets, DEVICE).sum((0, 1)))
    # a head whose argmax is uniform over view 2 hits a source with |targets| / P2: the chance count
    heads_chance.append(hits.shape[0] * hits.shape[1] * o.targets.sum(1) / o.targets.shape[1])
    heads_pair.append(np.full(len(o.sources), k))
heads_clean, heads_occ, heads_chance, heads_pair = map(np.concatenate, (heads_clean, heads_occ, heads_chance,
                                                                       heads_pair))
print(f"matching heads per occluded patch (of {hits.shape[0]} layers x {hits.shape[1]} heads = "
      f"{hits.shape[0] * hits.shape[1]}):")
print(f"  clean    mean {heads_clean.mean():.2f}")
print(f"  occluded mean {heads_occ.mean():.2f}  ({heads_occ.mean() / max(heads_clean.mean(), 1e-9):.0%} of clean)")
print(f"  chance   mean {heads_chance.mean():.2f}  (heads whose argmax is uniform over view 2)")

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
names = list(occ_clean)
x = np.arange(len(names))
axes[0].bar(x - 0.2, [occ_clean[n]["median_all_valid_px"] for n in names], 0.4, label="clean")
axes[0].bar(x + 0.2, [occ_occluded[n]["median_all_valid_px"] for n in names], 0.4, label="occluded")
axes[0].set_xticks(x, names); axes[0].set_ylabel("median Sampson error (px)"); axes[0].legend()
axes[0].set_title("geometry under occlusion")
axes[1].bar([0, 1], [heads_clean.mean(), heads_occ.mean()], color=["tab:green", "tab:red"])
axes[1].set_xticks([0, 1], ["clean", "occluded"]); axes[1].set_ylabel("matching heads per patch")
axes[1].set_title("correspondence heads on occluded patches")
plt.tight_layout(); plt.show()

# %% [markdown]
# ## 2. Lighting and colour
#
# The standard three-point light is replaced, on one view (*asymmetric*) or on both
# (*symmetric*), by a darker or brighter version, a single light from the top (which removes
# most shadows), neon or rainbow coloured lights, or a warm colour temperature. The cameras do
# not move, so the ground truth is unchanged. The study uses medium viewpoint changes (45–75°).

# %% tags=["nbval-check-output"]
if not REAL:
    variants = [v for v in LIGHTINGS if v != "three_point"]
    lighting_results = {}
    for v in ["three_point"] + variants:
        for mode in (("sym",) if v == "three_point" else ("asym", "sym")):
            light = ("three_point", v) if mode == "asym" else (v, v)
            pairs = [render_pair(c, i, "medium", 50, size, lighting=light, seed=SEED) for c, i in scenes_light]
            lighting_results[(v, mode)] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE,
                                                                 matcher=matcher, device=DEVICE)
    methods = list(next(iter(lighting_results.values())))

    def failure_cells(res, methods):
        """One table row: failure rate and median error of each method."""
        return "".join(f"{res[m]['failure_rate']:>12.0%}{res[m]['median_px']:>10.2f}" for m in methods)

    print(f"{'lighting':18s}" + "".join(f"{m:>22s}" for m in methods))
    print(f"{'':18s}" + "".join(f"{'fail   median px':>22s}" for _ in methods))
    for (v, mode), res in lighting_results.items():
        row = failure_cells(res, methods)
        print(f"{v + ' (' + mode + ')':18s}{row}")
else:
    print(SKIP.format("lighting"))

# %%
if not REAL:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    for ax, mode in zip(axes, ("asym", "sym")):
        keys = [("three_point", "sym")] + [(v, mode) for v in variants]
        x = np.arange(len(keys))
        for k, m in enumerate(methods):
            res = [lighting_results[key][m] for key in keys]
            xs = x + (k - (len(methods) - 1) / 2) * 0.25
            ax.bar(xs, [r["failure_rate"] for r in res], 0.25, label=m)
            ax.errorbar(xs, [r["failure_rate"] for r in res], yerr=priors.failure_whiskers(res), fmt="none",
                        ecolor="k", elinewidth=0.8, capsize=2)
        ax.set_xticks(x, ["normal"] + variants, rotation=30)
        ax.set_title(f"{'one view' if mode == 'asym' else 'both views'} relit (n = {res[0]['n']} pairs each)")
    axes[0].set_ylabel("failure rate (95% Clopper-Pearson)"); axes[0].legend()
    plt.tight_layout(); plt.show()

# %% [markdown]
# ## 3. Repetition and symmetry
#
# Five copies of one symmetric object (bottle, bowl, jar, basket, vase) stand on a circle on a
# plain floor. Under the three-point light their shadows fall differently across the circle and
# break the symmetry (*ambiguous + shadow*); under a single light from the top there is nothing
# to tell the copies apart (*ambiguous*): the relative pose is then under-determined for any
# method, and failing is the right answer.

# %% tags=["nbval-check-output"]
if not REAL:
    rep_configs = ("small", "medium") if not full else tuple(c for c in CONFIGS if c != "stereo")
    rep_results = {}
    for label, light in (("ambiguous + shadow", "three_point"), ("ambiguous", "top")):
        pairs = [render_pair(c, REPETITION_INSTANCES[0], cfg, 50, size, lighting=light, seed=SEED, copies=5)
                 for c in SYMMETRIC for cfg in rep_configs]
        rep_results[label] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE, matcher=matcher,
                                                    device=DEVICE)
        table(rep_results[label], f"{label} ({len(pairs)} pairs)")
else:
    print(SKIP.format("repetition and symmetry"))

# %%
if not REAL:
    example_rep = render_pair(SYMMETRIC[0], REPETITION_INSTANCES[0], "medium", 50, size, lighting="three_point", seed=SEED, copies=5)
    example_amb = render_pair(SYMMETRIC[0], REPETITION_INSTANCES[0], "medium", 50, size, lighting="top", seed=SEED, copies=5)
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    for ax, img, title in zip(axes, [*example_rep.images, *example_amb.images],
                              ["shadow: view 1", "shadow: view 2", "top light: view 1", "top light: view 2"]):
        ax.imshow(img); ax.set_title(title); ax.set_axis_off()
    plt.tight_layout(); plt.show()

# %% [markdown]
# ## 4. Focal length
#
# Longer lenses zoom in: fewer, larger features and less perspective. The study compares 35, 50
# and 85 mm (of its 24–100 mm range) across the four camera configurations.

# %% tags=["nbval-check-output"]
if not REAL:
    focals = FOCALS_MM if full else (35, 50, 85)
    focal_results = {}
    for cfg in CONFIGS:
        for f in focals:
            pairs = [render_pair(c, i, cfg, f, size, seed=SEED) for c, i in scenes_light]
            focal_results[(cfg, f)] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE,
                                                             matcher=matcher, device=DEVICE)
    print(f"{'config':8s}{'focal':>6s}" + "".join(f"{m:>22s}" for m in methods))
    for (cfg, f), res in focal_results.items():
        row = failure_cells(res, methods)
        print(f"{cfg:8s}{f:>6d}{row}")
else:
    print(SKIP.format("focal length"))

# %%
if not REAL:
    fig, axes = plt.subplots(1, len(CONFIGS), figsize=(13, 3.2), sharey=True)
    for ax, cfg in zip(axes, CONFIGS):
        for m in methods:
            res = [focal_results[(cfg, f)][m] for f in focals]
            ax.errorbar(focals, [r["failure_rate"] for r in res], yerr=priors.failure_whiskers(res), fmt="o-",
                        capsize=2, label=m)
        ax.set_title(f"{cfg} (n = {res[0]['n']} per focal length)"); ax.set_xlabel("focal length (mm)")
    axes[0].set_ylabel("failure rate (95% Clopper-Pearson)"); axes[0].legend()
    plt.tight_layout(); plt.show()

# %% [markdown]
# ## What reproduces
#
# The study's claims for VGGT, as `helpers.claims.Claim`s with rules fixed before the run (written
# once, in `helpers.verdicts.priors_claims`), on the pairs of this run. Failure is the study's 10 px Sampson threshold scaled to the image width
# (10 px at 518 px; `helpers.scoring.failure_threshold_px`). Comparisons between methods are paired: the same
# pairs, per-pair failures or error changes; intervals resample pairs; Holm's correction over the
# chapter's claims. One control gates everything: a comparison of how the model and SIFT *fail*
# means little for a model that fails most clean pairs anyway, so every claim presupposes that the
# model solves most clean pairs (failure rate below one half, with its interval).

# %% tags=["nbval-check-output"]
from helpers import verdicts

thr = occ_clean["model"]["threshold_px"]


def failed(results, keys, name):
    return np.concatenate([results[k][name]["failed"] for k in keys])


def change(name):
    """Per-pair change of the Sampson error, occluded - clean (NaN unless valid in both)."""
    ok = occ_clean[name]["valid"] & occ_occluded[name]["valid"]
    return np.where(ok, occ_occluded[name]["errors"] - occ_clean[name]["errors"], np.nan)


per_pair_mean = lambda v: np.bincount(heads_pair, v, len(clean)) / np.maximum(np.bincount(heads_pair, minlength=len(clean)), 1)  # noqa: E731
pairwise = ("model", "sift_ransac")
if REAL:
    ev = []
    print(f"claims skipped on {DATASET}: the chapter's rules judge the four experiments together (lighting, "
          "repetition and focal length need rendered controls); the occlusion comparison above is the result")
else:
    ev = verdicts.priors_claims(
        thr, clean_failed=occ_clean["model"]["failed"], occlusion_change={m: change(m) for m in pairwise},
        heads_occluded=per_pair_mean(heads_occ), heads_chance=per_pair_mean(heads_chance),
        lighting_failed={mode: {m: failed(lighting_results, [(v, mode) for v in variants], m) for m in pairwise}
                         for mode in ("asym", "sym")},
        shadow_failed={m: rep_results["ambiguous + shadow"][m]["failed"] for m in pairwise},
        ambiguous_failed={m: r["failed"] for m, r in rep_results["ambiguous"].items()},
        focal_failed={m: failed(focal_results, list(focal_results), m) for m in pairwise}, seed=SEED)
CKPT_TAG = claims.checkpoint_tag(getattr(model, "checkpoint_path", CHECKPOINT))
if ev:
    claims.record("07", ev, RESULTS, MODEL, CKPT_TAG, DATASET, SCALE, extra={"failure_threshold_px": thr})
claims.format_table([{"chapter": "07", **e.as_dict()} for e in ev]) if ev else None

# %% [markdown]
# ## The study's claims, chapter by chapter
#
# Chapters 4–7 each record their verdicts when they run; the table collects those of this build
# (a chapter that has not run in this build is missing from it).

# %%
records = claims.collect(RESULTS, MODEL, CKPT_TAG, DATASET)   # the claims of this model on this dataset
book = claims.book_verdicts(records)          # Holm over every claim of the book that ran
display(claims.format_table(book))  # IPython's display: the table as HTML in the book
counts = {v: sum(r["verdict"] == v for r in book) for v in claims.VERDICTS}
print(f"{len(book)} claims on {MODEL} ({CKPT_TAG}), Holm-corrected over the book: "
      + ", ".join(f"{n} {v}" for v, n in counts.items()))
missing = sorted({"04", "05", "06", "07"} - {r["chapter"] for r in records})
if missing:
    print("not run in this build:", ", ".join(f"chapter {m}" for m in missing))

# %% [markdown]
# The same claims at the study's scale (`SCALE="full"`), for the same weights, as committed with the
# book (`data_scripts/run_study.py` writes them, with the commit, seed and wall time of the run that
# made them; a test checks they belong to the shipped checkpoint). A model or checkpoint with no
# committed run shows nothing here.

# %%
committed = claims.collect(COMMITTED, MODEL, CKPT_TAG, "synthetic")
if REAL and committed:
    print(f"the committed full-scale results below are on the synthetic data, not on {DATASET}")
if committed:
    full = claims.book_verdicts(committed)
    prov = committed[0].get("provenance", {})
    display(claims.format_table(full))
    print(f"{len(full)} claims at SCALE={committed[0]['scale']}, commit {str(prov.get('commit', '?'))[:10]}, "
          f"Holm over the book: " + ", ".join(f"{sum(r['verdict'] == v for r in full)} {v}" for v in claims.VERDICTS))
else:
    print(f"no committed full-scale results for {MODEL} ({CKPT_TAG})")

# %% [markdown]
# How to read the table. Each verdict comes from the rule printed in its chapter, decided before
# the run; here all of them are corrected together (Holm), so a claim that passed on its own in its
# chapter can turn inconclusive in the family: with some thirty claims, each must be that much
# stronger. *Inconclusive* is the honest verdict for most claims at `SCALE="ci"`, which rests on a
# few dozen pairs: the intervals are wide. A claim that presupposes a control (the cameras use view 2;
# the model solves most clean pairs) is inconclusive when the control fails, because then the
# comparison cannot show what the study claims.
#
# The organism is small, trained on synthetic pairs at low resolution without colour augmentation
# or DINOv2 pre-training: the study attributes VGGT's robustness to exactly the data and
# pre-training the organism lacks, so a "not reproduced" here is information about the organism,
# not evidence against the study. Run this chapter with `MODEL="vggt"` and a local checkpoint
# (`SCALE="full"`, a GPU) to test the claims on the model they are about.

# %% [markdown]
# ## Exercises
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (a threshold that scales).** The study calls a pair failed when its Sampson error
# exceeds 10 px on VGGT's images, 518 px wide. This chapter keeps the same *fraction of the image*:
# give the threshold in pixels for this chapter's images (`size` px wide) and for images 1024 px
# wide. (Why would an unscaled 10 px be wrong for the organism's images?)

# %%
from helpers.exercises import chance_head_hits, check, failure_rate_interval, scaled_threshold_px

answer = None   # (threshold at `size` px, threshold at 1024 px), in px

# %%
check("Exercise 1", answer, [scaled_threshold_px(w) for w in (size, 1024)], rtol=1e-6,
      hint="the threshold is proportional to the width")

# %% tags=["hide-cell"]
answer = tuple(10 * w / 518 for w in (size, 1024))
assert check("Exercise 1", answer, [scaled_threshold_px(w) for w in (size, 1024)], rtol=1e-6)
assert np.isclose(answer[0], thr)          # the threshold the chapter's claims used
# On a 96 px image, 10 px is a tenth of the width: a constant F, which scores a few pixels on such
# images (chapter 4), would pass on most pairs.

# %% [markdown]
# **Exercise 2 (matching heads by chance).** A head counts as matching an occluded source patch
# when its argmax over view 2 lands on one of the patch's true target patches. Suppose every head's
# argmax fell on a uniformly random view-2 patch, independently of the other heads. For VGGT's
# 24 x 16 global heads, a 37 x 37 patch grid and a source patch with 2 target patches, how many
# heads would match on average, and with what probability would at least one match? Give
# (expected heads, probability). (The chapter's `heads_chance` is the same expectation for the
# model of this run.)

# %%
answer = None   # (expected number of heads, probability of at least one)

# %%
check("Exercise 2", answer, chance_head_hits(24 * 16, 2, 37 * 37), rtol=1e-4,
      hint="one head hits with probability p = targets / patches; none of n heads hits with (1 - p)^n")

# %% tags=["hide-cell"]
p_hit = 2 / 37 ** 2
answer = (24 * 16 * p_hit, 1 - (1 - p_hit) ** (24 * 16))
assert check("Exercise 2", answer, chance_head_hits(24 * 16, 2, 37 * 37), rtol=1e-4)
# Under pure chance, almost every other source patch would have "a matching head": a count of matching
# heads means something only next to its chance count, which is why the chapter prints both.

# %% [markdown]
# **Exercise 3 (how sure is a failure rate?).** A failure rate from a few dozen pairs is a coarse number.
# With `helpers.stats.binomial_interval` (the exact Clopper-Pearson interval), give the 95 %
# interval of the model's failure rate on the clean occlusion pairs
# (`occ_clean["model"]["failed"]`, one bool per pair), and the smallest number of pairs that, all
# solved, would put the interval's upper end below 10 %. Give (lo, hi, n). Does this run's interval
# pass the chapter's gate, an upper end below one half?

# %%
answer = None   # (lo, hi, n)

# %%
check("Exercise 3", answer, failure_rate_interval(occ_clean["model"]["failed"]), rtol=1e-4,
      hint="binomial_interval(k, n) takes the number of failures and of pairs; try n = 1, 2, ... with k = 0")

# %% tags=["hide-cell"]
from helpers.stats import binomial_interval

f_clean = np.asarray(occ_clean["model"]["failed"], dtype=bool)
lo, hi = binomial_interval(int(f_clean.sum()), len(f_clean))
n_pairs = 1
while binomial_interval(0, n_pairs)[1] >= 0.1:
    n_pairs += 1
answer = (lo, hi, n_pairs)
assert check("Exercise 3", answer, failure_rate_interval(occ_clean["model"]["failed"]), rtol=1e-4)
print(f"{int(f_clean.sum())} of {len(f_clean)} failed: 95% interval [{lo:.2f}, {hi:.2f}]; "
      f"{n_pairs} solved pairs bring the upper end below 0.1; gate passed: {hi < 0.5}")
# With no failure the upper end is 1 - 0.025^(1/n), about 3.7 / n: a rate is known to a few per cent
# only after a hundred pairs.
