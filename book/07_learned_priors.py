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
RESULTS = "../build/results"  # where chapters 4-7 record their verdicts on the study's claims

# %%
import matplotlib.pyplot as plt
import numpy as np
import torch

from helpers import claims, priors
from helpers.assets import SYMMETRIC, UNIQUE
from helpers.models import load
from helpers.scenes import CONFIGS, FOCALS_MM, LIGHTINGS, render_pair

torch.manual_seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())  # one thread: faster on shared cores
model = load(MODEL, CHECKPOINT).to(DEVICE)
size = RESOLUTION or getattr(getattr(model, "cfg", None), "image_size", None) or 224
patch = model.patch_size
size = size // patch * patch
print(f"{MODEL}: {size} px images, patch {patch} px, {model.num_layers} layers")

full = SCALE == "full"
scenes_occlusion = [(c, i) for c in UNIQUE for i in ((15, 16, 17, 18) if full else (17,))]  # 40 at full scale
scenes_light = [(c, 17) for c in (UNIQUE if full else UNIQUE[::3])]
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
heads_clean, heads_occ = [], []
for s, o in zip(clean, occlusions):
    hits = priors.matched_heads(model, s, o.sources, o.targets, DEVICE)  # (layers, heads, n)
    heads_clean.append(hits.sum((0, 1)))
    heads_occ.append(priors.matched_heads(model, o.sample, o.sources, o.targets, DEVICE).sum((0, 1)))
heads_clean, heads_occ = np.concatenate(heads_clean), np.concatenate(heads_occ)
print(f"matching heads per occluded patch (of {hits.shape[0]} layers x {hits.shape[1]} heads = "
      f"{hits.shape[0] * hits.shape[1]}):")
print(f"  clean    mean {heads_clean.mean():.2f}")
print(f"  occluded mean {heads_occ.mean():.2f}  ({heads_occ.mean() / max(heads_clean.mean(), 1e-9):.0%} of clean)")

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
variants = [v for v in LIGHTINGS if v != "three_point"]
lighting_results = {}
for v in ["three_point"] + variants:
    for mode in (("sym",) if v == "three_point" else ("asym", "sym")):
        light = ("three_point", v) if mode == "asym" else (v, v)
        pairs = [render_pair(c, i, "medium", 50, size, lighting=light, seed=SEED) for c, i in scenes_light]
        lighting_results[(v, mode)] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE,
                                                             matcher=matcher, device=DEVICE)
methods = list(next(iter(lighting_results.values())))
print(f"{'lighting':18s}" + "".join(f"{m:>22s}" for m in methods))
print(f"{'':18s}" + "".join(f"{'fail   median px':>22s}" for _ in methods))
for (v, mode), res in lighting_results.items():
    row = "".join(f"{res[m]['failure_rate']:>12.0%}{res[m]['median_px']:>10.2f}" for m in methods)
    print(f"{v + ' (' + mode + ')':18s}{row}")

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
for ax, mode in zip(axes, ("asym", "sym")):
    keys = [("three_point", "sym")] + [(v, mode) for v in variants]
    x = np.arange(len(keys))
    for k, m in enumerate(methods):
        ax.bar(x + (k - (len(methods) - 1) / 2) * 0.25, [lighting_results[key][m]["failure_rate"] for key in keys],
               0.25, label=m)
    ax.set_xticks(x, ["normal"] + variants, rotation=30)
    ax.set_title(f"{'one view' if mode == 'asym' else 'both views'} relit")
axes[0].set_ylabel("failure rate"); axes[0].legend()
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
rep_configs = ("small", "medium") if not full else tuple(c for c in CONFIGS if c != "stereo")
rep_results = {}
for label, light in (("ambiguous + shadow", "three_point"), ("ambiguous", "top")):
    pairs = [render_pair(c, 0, cfg, 50, size, lighting=light, seed=SEED, copies=5)
             for c in SYMMETRIC for cfg in rep_configs]
    rep_results[label] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE, matcher=matcher,
                                                device=DEVICE)
    table(rep_results[label], f"{label} ({len(pairs)} pairs)")

# %%
example_rep = render_pair(SYMMETRIC[0], 0, "medium", 50, size, lighting="three_point", seed=SEED, copies=5)
example_amb = render_pair(SYMMETRIC[0], 0, "medium", 50, size, lighting="top", seed=SEED, copies=5)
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
focals = FOCALS_MM if full else (35, 50, 85)
focal_results = {}
for cfg in CONFIGS:
    for f in focals:
        pairs = [render_pair(c, i, cfg, f, size, seed=SEED) for c, i in scenes_light]
        focal_results[(cfg, f)] = priors.compare_methods(model, pairs, sift_upsample=SIFT_UPSAMPLE,
                                                         matcher=matcher, device=DEVICE)
print(f"{'config':8s}{'focal':>6s}" + "".join(f"{m:>22s}" for m in methods))
for (cfg, f), res in focal_results.items():
    row = "".join(f"{res[m]['failure_rate']:>12.0%}{res[m]['median_px']:>10.2f}" for m in methods)
    print(f"{cfg:8s}{f:>6d}{row}")

# %%
fig, axes = plt.subplots(1, len(CONFIGS), figsize=(13, 3.2), sharey=True)
for ax, cfg in zip(axes, CONFIGS):
    for m in methods:
        ax.plot(focals, [focal_results[(cfg, f)][m]["failure_rate"] for f in focals], "o-", label=m)
    ax.set_title(cfg); ax.set_xlabel("focal length (mm)")
axes[0].set_ylabel("failure rate"); axes[0].legend()
plt.tight_layout(); plt.show()

# %% [markdown]
# ## What reproduces
#
# The study's claims for VGGT, next to what this run measured on the model above. The verdicts
# are computed from the numbers of this run, by the rules printed with them; at `SCALE="ci"`
# they rest on a handful of pairs, so read them as a demonstration of the experiment, not as a
# replication.

# %%
def failure(res, name):
    return res[name]["failure_rate"]


verdicts = []
m_clean, m_occ = occ_clean["model"], occ_occluded["model"]
model_delta = m_occ["median_all_valid_px"] - m_clean["median_all_valid_px"]
sift_delta = occ_occluded["sift_ransac"]["median_all_valid_px"] - occ_clean["sift_ransac"]["median_all_valid_px"]
verdicts.append(("occlusion: the model degrades less than SIFT + RANSAC",
                 f"model {model_delta:+.2f} px vs SIFT {sift_delta:+.2f} px",
                 bool(np.isfinite(model_delta) and (not np.isfinite(sift_delta) or model_delta < sift_delta))))
verdicts.append(("occlusion: matching heads drop but stay above zero (study: ~50% kept)",
                 f"{heads_occ.mean():.2f} of {heads_clean.mean():.2f} per patch",
                 bool(0 < heads_occ.mean() < heads_clean.mean())))
asym_fail = np.mean([failure(lighting_results[(v, "asym")], "model") for v in variants])
sym_fail = np.mean([failure(lighting_results[(v, "sym")], "model") for v in variants])
verdicts.append(("lighting: the model fails more when only one view is relit",
                 f"failure {asym_fail:.0%} (one view) vs {sym_fail:.0%} (both)", bool(asym_fail > sym_fail)))
sift_light = np.mean([failure(lighting_results[(v, m)], "sift_ransac") for v in variants for m in ("asym", "sym")])
model_light = np.mean([failure(lighting_results[(v, m)], "model") for v in variants for m in ("asym", "sym")])
verdicts.append(("lighting: the model fails less often than SIFT + RANSAC",
                 f"{model_light:.0%} vs {sift_light:.0%}", bool(model_light < sift_light)))
shadow, amb = rep_results["ambiguous + shadow"], rep_results["ambiguous"]
verdicts.append(("repetition: shadows help the model more than the classical pipeline",
                 f"model {failure(shadow, 'model'):.0%} vs SIFT {failure(shadow, 'sift_ransac'):.0%} failures",
                 bool(failure(shadow, "model") < failure(shadow, "sift_ransac"))))
verdicts.append(("repetition: every method fails on the fully ambiguous scenes",
                 "failures " + ", ".join(f"{m} {failure(amb, m):.0%}" for m in amb),
                 bool(min(failure(amb, m) for m in amb) >= 0.5)))
model_focal = np.mean([failure(r, "model") for r in focal_results.values()])
sift_focal = np.mean([failure(r, "sift_ransac") for r in focal_results.values()])
verdicts.append(("focal length: the model fails less often than SIFT + RANSAC across focal lengths",
                 f"{model_focal:.0%} vs {sift_focal:.0%}", bool(model_focal < sift_focal)))
if MODEL != "vggt":
    verdicts.append(("the claims above as made for VGGT itself", "needs MODEL='vggt' and a local checkpoint", None))
claims.record("07", verdicts, RESULTS, MODEL, SCALE)
for claim, number, ok in verdicts:
    print(f"[{claims.verdict(ok)}] {claim}: {number}")

# %% [markdown]
# ## The study's claims, chapter by chapter
#
# Chapters 4–7 each record their verdicts when they run; the table collects those of this build
# (a chapter that has not run in this build is missing from it).

# %%
records = claims.collect(RESULTS)
display(claims.format_table(records))  # IPython's display: the table as HTML in the book
missing = sorted({"04", "05", "06", "07"} - {r["chapter"] for r in records})
if missing:
    print("\nnot run in this build:", ", ".join(f"chapter {m}" for m in missing))

# %% [markdown]
# The organism is small, trained on a few thousand synthetic pairs at low resolution without
# colour augmentation or DINOv2 pre-training: the study attributes VGGT's robustness to exactly
# the data and pre-training the organism lacks, so a "not reproduced" here is information about
# the organism, not evidence against the study. Run this chapter with `MODEL="vggt"` and a local
# checkpoint (`SCALE="full"`, a GPU) to test the claims on the model they are about.
