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
# # 3. Feed-forward models and the hook interface
#
# Chapters 1 and 2 built the classical side: a fundamental matrix from eight or more
# correspondences, and scenes whose every correspondence we know. This chapter meets the other
# side: **feed-forward reconstruction models**, transformers that take a few images and return the
# cameras (and a point map) in one forward pass, with no matching and no RANSAC in sight.
#
# Three real models are studied in the book (DUSt3R, VGGT, Depth Anything 3). None of them runs on a
# laptop CPU in the time a chapter has, and no weights can be downloaded here, so every chapter
# runs by default on a **model organism**: a VGGT with the same kind of pieces at a tiny size,
# trained on the book's synthetic scenes, whose weights ship with the book. This chapter
#
# 1. compares the four models (sizes, layer layouts);
# 2. shows how the organism was trained (its loss curves, read from the shipped log);
# 3. scores its cameras as the study scores a model: the Sampson error of the $F$ implied by the
#    predicted cameras, beside SIFT + RANSAC and beside a baseline that never looks at the images;
# 4. introduces the **hook interface** every later chapter uses to read and edit a model's
#    internals, and takes a first look at one attention map across the two views.
#
# Set `MODEL` and `CHECKPOINT` to run the same cells on a real model (chapter 0 says how).

# %% tags=["parameters"]
MODEL = "organism"      # "organism" | "vggt" | "dust3r" | "da3"
CHECKPOINT = None       # None: the shipped organism ("final"); a snapshot name ("step-500") or a local path
SCALE = "ci"            # "ci": the reduced test split (40 pairs); "full": the study's counts
DEVICE = "cpu"
SEED = 0

# %%
import numpy as np
import torch
import matplotlib.pyplot as plt

from helpers import scoring as ev
from helpers.data import views_from_samples
from helpers.experiments import cameras
from helpers.viz import scoring as plots
from helpers.models import Knockout, load
from helpers.models.organism import WEIGHTS_DIR, available_checkpoints

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(1 if DEVICE == "cpu" else torch.get_num_threads())

model = load(MODEL, CHECKPOINT).to(DEVICE)
meta = getattr(model, "checkpoint_meta", {})
loaded_from = getattr(model, "checkpoint_path", CHECKPOINT)
print(f"{MODEL} loaded: {getattr(loaded_from, 'name', loaded_from)}; trained steps: {meta.get('step', 'n/a')}")

# %% [markdown]
# ## Four feed-forward models
#
# All four are vision transformers that turn every image into a grid of **patch tokens** (one per
# 14 x 14 or 16 x 16 pixel patch) and let tokens of different views attend to each other:
#
# * **DUSt3R** encodes each view on its own (a ViT-L), then runs two *decoders*, one per view, whose
#   blocks alternate self-attention with **cross-attention** to the other view's tokens. It returns a
#   point map per view in view 1's frame; cameras are recovered from the point maps afterwards.
# * **VGGT** prepends a **camera token** and four register tokens to every view's patches (one set for
#   the reference view, another for all the others) and alternates **frame attention** (within a
#   view) with **global attention** (over all tokens of all views), 24 times. A camera head reads the
#   camera tokens and returns a *pose encoding* (translation, quaternion, fields of view).
# * **DA3** uses one DINOv2 ViT whose later odd blocks attend globally across views, and a camera
#   decoder on the camera token.
# * The **organism** is VGGT's recipe at a tiny size: a convolutional stem (with a learned absolute
#   position embedding, as DINOv2 gives VGGT) instead of DINOv2, eight layers of (frame block, global
#   block) built from VGGT's own block code, a camera token and registers per view, a small MLP
#   camera head that reads only the camera token (as VGGT's reads only its camera tokens), a
#   point-map head and a *track head* (below).
#
# The parameter counts below are computed from the model definitions in `helpers.models` (built on
# PyTorch's `meta` device: no memory, no weights).

# %% tags=["nbval-check-output"]
zoo = plots.model_summaries(model if MODEL == "organism" else None)
plots.format_models(zoo)

# %%
for r in zoo:
    print(f"{r['model']:>15}: {r['layout']}")

# %% [markdown]
# The organism is several hundred times smaller than VGGT, and its input is 96 pixels, not 518: a
# 12 x 12 grid of 8-pixel patches per view instead of 37 x 37. What it shares with VGGT is the
# *shape of the computation*: per-view camera tokens, alternating frame/global attention with 2D
# rotary position embeddings and q/k normalisation, and a camera read out of the camera token. That
# is what the study's questions are about (where does epipolar geometry become readable, which heads
# match patches, what breaks when they are knocked out), so the organism lets every chapter ask them
# on a CPU. Its answers are the organism's, not VGGT's; the book says where they differ.
#
# ## How the organism was trained
#
# A model can look right without having read the images. If every training pair turned the camera
# the same way, predicting "about 15 degrees to the left" for every small-baseline pair would score
# well; if the pairs turn both ways equally, predicting *no* rotation would. So the training data are
# built to leave no good image-blind answer, and the blind answers are measured beside the model:
#
# * **data** (`data_scripts/render_organism_data.py`): a fixed set of 10,000 pairs at 96 px, rendered
#   once. Half come from the book's scene generator (chapter 2, *training* instances only), half from
#   a faster ray caster of textured primitives (`helpers.data.synthetic.stream`). 15 % are stereo pairs;
#   the others orbit the scene by **any** angle from 3 to 120 degrees (not only the study's four bins),
#   **to the left or to the right** with equal probability, and view 1 is always the reference. Both
#   views have a 50 mm lens and the default lighting: varying focal length and light is left for a
#   later phase of training (chapter 7 shows what that costs).
# * **losses**, as VGGT's minus what we could not afford: L1 on the quaternion, Huber on the translation
#   and L1 on the fields of view of the pose encoding (world = view 1's camera, scale: view 1's points
#   have mean distance 1); L1 on both views' 3D points in view 1's frame (at 1/4 resolution); and a
#   **track** loss: VGGT is also trained to track points across views, and our stand-in gives each patch
#   a descriptor and asks (cross-entropy) the descriptor of each view-1 patch to be most similar to
#   the view-2 patch that shows the same surface point, and the reverse.
# * **a curriculum** over angle: the largest angle grows from 30 degrees to all angles over the first
#   fifth of training.
#
# One departure from VGGT's initialisation was needed. VGGT starts every residual branch scaled by
# 0.01 (LayerScale). In a network trained from scratch, that leaves the camera token almost the same
# for every input (its variation between pairs is about 2 % of its size at initialisation, against
# about 30 % at 1.0), so the camera head first learns the best blind answer and sits there: on 64
# fixed pairs, the camera loss did not move in 250 steps at 0.01, while at 1.0 the model left the
# blind answer after about 120 steps and memorised the poses (`data_scripts/diagnose_organism.py`,
# which also checks that every loss sends gradient to its head and to the trunk). The organism is
# trained with LayerScale 1.0. Even so, on the 10,000 pairs the validation rotation error stays at
# the blind answer for the first two thousand steps (the *plateau* of the curves below) before the
# model starts to read the images. The commands and the steps that led to this recipe are in
# `helpers/weights/README.md`; the log of the shipped run is `helpers/weights/organism_log.jsonl`.
# The dashed lines in the middle panel are the best image-blind rotation per configuration, fitted
# on the training set.

# %%
log_path = WEIGHTS_DIR / "organism_log.jsonl"
if MODEL == "organism" and log_path.exists():
    rows = plots.read_log(log_path)
    plots.plot_training(rows)
    plt.tight_layout()
    plt.show()
    last = [r for r in rows if "val_rot_med" in r][-1]
    bars = next((r for r in rows if "baseline_constant_small" in r), {})
    print(f"{rows[-1]['step']} steps of batch {meta.get('batch')}, {rows[-1].get('time', 0) / 60:.0f} min; "
          f"track-head hit rate {last['val_track_acc']:.2f}; last validation, median rotation error (deg):")
    for c in ev.CONFIGS:
        print(f"  {c:>6}: organism {last.get(f'val_rot_med_{c}', float('nan')):6.1f}   identity "
              f"{bars.get(f'baseline_identity_{c}', float('nan')):6.1f}   best constant "
              f"{bars.get(f'baseline_constant_{c}', float('nan')):6.1f}")
    print("shipped snapshots:", ", ".join(available_checkpoints()))
else:
    print("no training log for", MODEL)

# %% [markdown]
# ## Cameras, and the F they imply
#
# A model's two cameras $(K_1, [R_1|t_1])$, $(K_2, [R_2|t_2])$ fix a fundamental matrix
# (chapter 1): $F = K_2^{-\top} [t]_\times R\, K_1^{-1}$ with $(R, t)$ the pose of camera 2 relative to
# camera 1. The study scores a model by the **Sampson error** of that $F$ on the pair's ground-truth
# correspondences, in pixels: it is zero only if every true match lies on its epipolar line. It needs
# no scale (the organism's translation has its own), and it mixes rotation, translation direction and
# focal length into one number about the geometry of the *pair*.
#
# The test pairs are chapter 2's test split (instances the organism never saw) rendered at the
# organism's input size.

# %%
from helpers.data import synthetic_split

RES = int(getattr(getattr(model, "cfg", None), "image_size", 128))
test = synthetic_split("test", SCALE, resolution=RES)
train = synthetic_split("train", SCALE, resolution=RES)
print(f"{len(test)} test pairs and {len(train)} train pairs at {RES} px; configurations:",
      sorted({s.meta['config'] for s in test}))

# %% [markdown]
# Predicted against true cameras for one pair of each configuration, seen from above (view 1's
# x-z plane; arrows are optical axes; the predicted baseline is scaled to the true one):

# %%
cams = ev.predict_cameras(model, test, device=DEVICE)
picks = [next(i for i, s in enumerate(test) if s.meta["config"] == c) for c in ev.CONFIGS]
fig, axes = plt.subplots(2, 2, figsize=(10, 8.4))
for ax, i in zip(axes.flat, picks):
    e = ev.pose_errors(cams["extrinsics"][i:i + 1], test[i].extrinsics[None])
    plots.plot_cameras(ax, test[i].extrinsics, cams["extrinsics"][i],
                    title=f"{test[i].meta['config']} ({test[i].meta['category']}): "
                          f"R err {e['rot_err'][0]:.0f}°, t err {e['trans_err'][0]:.0f}°")
axes[0, 0].legend(fontsize=9)
plt.tight_layout()
plt.show()

# %% [markdown]
# And the epipolar lines: points in view 1 (left), their true matches in view 2, the lines of the
# true $F$ (dashed) and of the $F$ from the predicted cameras (solid, middle) or from the
# fixed-pose baseline (solid, right). A good prediction puts every solid line through its dot.

# %%
fig, axes = plt.subplots(2, 3, figsize=(12, 8.4))
base = ev.FixedPoseBaseline.fit(train)
for k, i in enumerate(picks[1:3]):
    F = ev.fundamental_or_nan(cams["intrinsics"][i, 0], cams["extrinsics"][i, 0],
                              cams["intrinsics"][i, 1], cams["extrinsics"][i, 1])
    plots.plot_epipolar(axes[k, [0, 2]], test[i], base.fundamental(), seed=SEED)  # view 1 is drawn twice, identically
    plots.plot_epipolar(axes[k, :2], test[i], F, seed=SEED)
    axes[k, 0].set_title(f"{test[i].meta['config']}: view 1")
    axes[k, 1].set_title(f"organism: Sampson {ev.sampson_rms(test[i].pts1, test[i].pts2, F):.2f} px")
    axes[k, 2].set_title(f"fixed pose: Sampson {ev.sampson_rms(test[i].pts1, test[i].pts2, base.fundamental()):.2f} px")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## The table: organism vs SIFT + RANSAC vs a blind baseline
#
# Three methods on the same test pairs, per camera configuration:
#
# * **organism**: $F$ from its predicted cameras; also its rotation error and the angle between the
#   predicted and true translation directions;
# * **SIFT + RANSAC**: chapter 1's classical pipeline (OpenCV SIFT, Lowe's ratio test, RANSAC with a
#   1 px threshold). At 128 px few keypoints survive, so it often finds no $F$ at all ("solved" counts
#   the pairs where it does; its errors are over those pairs only). A second row runs it on 4x
#   upsampled images (bicubic; points mapped back), which gives SIFT's detector more scales to
#   work with; the rows "SIFT-solved pairs" restrict the organism and the fixed pose to the pairs
#   where either SIFT run found an $F$;
# * **fixed pose**: *one* relative pose and *one* pair of intrinsics for every pair, chosen as the one
#   that minimises the median Sampson error over the train split. It never looks at the images.
#
# The last baseline matters. Our scenes always look at an object from similar distances, so one
# "typical" relative pose already puts the epipolar lines within a few pixels of the truth at this
# image size: an absolute error in pixels proves nothing by itself. A model has learned something
# about the *pair* only where it beats the fixed pose.

# %% tags=["nbval-check-output"]
res = cameras.evaluate(model, test, train, control=None, sift=True, device=DEVICE, heads=False)
res["table"]

# %% [markdown]
# Has the organism learned the geometry of a pair, or only the prior of its training set? We fix the
# bar before looking: in the small and medium configurations, the median rotation error and the
# median Sampson error of its $F$ must both be at most **half** those of the best image-blind pose
# for that configuration ("fixed pose per configuration": the best single pose fitted on the train
# pairs of that configuration, which knows everything but the images). A bar counts as met only if
# the *upper* end of the 95 % bootstrap interval of the organism's median is below it, so that a
# lucky draw of test pairs cannot pass it.

# %%
S = {(r["method"], r["config"]): r for r in res["summary"]}
for c in ("small", "medium"):
    o, f = S[("organism", c)], S[("fixed pose per configuration", c)]
    for key, unit, name in (("rot_err", "deg", "rotation error"), ("sampson", "px", "Sampson error")):
        bar = 0.5 * f[f"{key}_med"]
        met = o[f"{key}_med_hi"] <= bar
        print(f"{c:>6}, {name}: organism {o[f'{key}_med']:.2f} {unit} [{o[f'{key}_med_lo']:.2f}, "
              f"{o[f'{key}_med_hi']:.2f}] (n={o['n']}) vs blind {f[f'{key}_med']:.2f} {unit}: bar {bar:.2f} "
              f"{'met' if met else 'NOT met'}")

# %% [markdown]
# ## The hook interface
#
# Everything later chapters do to a model goes through one small interface
# (`helpers/models/hooks.py`, modelled on TransformerLens): identity modules called **hook points**
# sit at the activations we want to read or edit, each with a predictable name. The same names
# exist in every model of the book:
#
# | name | shape | what |
# |---|---|---|
# | `layers.{i}.hook_camera_token` | `(B, S, C)` | the camera token of every view after layer *i* |
# | `layers.{i}.hook_features` | `(B, S, P, C)` | the patch tokens of every view after layer *i* |
# | `<block>.attn.hook_pattern` | `(B, heads, N_q, N_k)` | post-softmax attention of one block |
#
# ("layer *i*" is one frame block followed by one global block, as in the study.) Here is the full
# list for the loaded model:

# %%
names = model.hook_names()
print(len(names), "hook points:")
print("\n".join(names[:8] + ["..."] + names[-3:]))
sites = model.attention_sites(2, (RES, RES))
s0 = sites[0]
print(f"\ncross-view attention sites: {len(sites)} (one per global block), e.g. {s0.name}: "
      f"{s0.tokens_per_view} tokens per view (camera, {s0.patch_start - 1} registers, {s0.grid[0]}x{s0.grid[1]} patches)")

# %% [markdown]
# Three operations use them:
#
# * `model.run_with_trace(views, names, reduce=None)` runs the model and records the activations at
#   `names` (names or patterns like `"layers.*.hook_camera_token"`). An attention pattern is computed
#   explicitly only where a hook asks for it (otherwise the fused kernel runs), and `reduce` is applied
#   inside the hook, so a chapter can score every head of full-size VGGT without storing one full map.
# * `with model.intervene(Knockout(name, heads, mask)):` zeroes chosen post-softmax attention entries
#   (without renormalising, as the study does) for chosen heads and query/key positions.
# * `with model.intervene(Patch(name, value, where)):` replaces an activation by another (e.g. one
#   cached from a different input).
#
# Tracing does not change the outputs, and knocking out every global attention head does:

# %% tags=["nbval-check-output"]
views = views_from_samples(test[picks[2]:picks[2] + 1]).to(DEVICE)
with torch.no_grad():
    plain = model(views)
traced, trace = model.run_with_trace(views, ["layers.*.hook_camera_token", s0.name])
print("trace:", {k: tuple(v.shape) for k, v in list(trace.items())[:3]}, "...")
change = (traced.extrinsics - plain.extrinsics).abs().max().item()
print("tracing changes the extrinsics by less than 1e-5:", change < 1e-5)
with torch.no_grad(), model.intervene(*[Knockout(s.name) for s in sites]):
    knocked = model(views)
e0 = ev.pose_errors(plain.extrinsics, test[picks[2]].extrinsics[None])["rot_err"][0]
e1 = ev.pose_errors(knocked.extrinsics, test[picks[2]].extrinsics[None])["rot_err"][0]
print(f"rotation error: {e0:.1f} deg as predicted, {e1:.1f} deg with all global attention knocked out")

# %% [markdown]
# ## A first look at attention across views
#
# In a global block every patch of view 1 attends to every token of both views. Chapter 5 asks
# whether some heads attend to *the patch of view 2 that shows the same 3D point*. Here is the
# study's test for one pair: for each view-1 patch with a visible match, is the view-2 patch with
# the highest attention one of the true matches? We show, for each layer, the best head's hit rate,
# against chance (a random view-2 patch) and against the *same-position guess* (the patch at the
# same grid position in view 2, which is right surprisingly often for small baselines), for the
# trained organism and for its untrained initial weights.

# %%
from helpers.experiments.attention import attention_accuracy
from helpers.models import untrained_twin

control = untrained_twin(model, MODEL, seed=0)[0].to(DEVICE)
acc = attention_accuracy(model, test, label="trained")
acc0 = attention_accuracy(control, test, label="untrained")

# %% tags=["nbval-check-output"]
h, h0 = cameras.head_summary(acc), cameras.head_summary(acc0)
print(cameras.format_heads({"heads_summary": h, "control_summary": h0}))
best = acc.per_layer("max")[:, 0].numpy()
best_d = acc.per_layer("max", "displaced")[:, 0].numpy()
best0 = acc0.per_layer("max")[:, 0].numpy()
for i, (a, d, a0) in enumerate(zip(best, best_d, best0)):
    print(f"layer {i}: best head {a:.3f} (displaced {d:.3f}); untrained {a0:.3f}; "
          f"chance {h['chance']:.3f} / displaced {h['disp_chance']:.3f}")

# %% [markdown]
# And one map: the best head of the trained model, one view-1 patch (the red square), and where in
# view 2 that head looks (brighter = more attention; the green squares are the true matches).

# %%
layer, head = h["best_disp_head"]
site = sites[layer]
sample = test[picks[2]]
_, tr = model.run_with_trace(views_from_samples([sample]).to(DEVICE), site.name)
block = site.patch_block(tr[site.name], 0, 1)[0, head]                 # (P1, P2)
from helpers.data import patch_correspondences
pm = patch_correspondences(sample, RES // site.grid[0], direction="12")
rows_with_match = np.flatnonzero(pm.any(1))
src = int(rows_with_match[len(rows_with_match) // 2])
ps = RES // site.grid[0]
gh, gw = site.grid
fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
axes[0].imshow(sample.images[0])
r, c = divmod(src, gw)
axes[0].add_patch(plt.Rectangle((c * ps - 0.5, r * ps - 0.5), ps, ps, fill=False, ec="red", lw=2))
axes[1].imshow(sample.images[1])
axes[1].imshow(block[src].reshape(gh, gw).numpy(), extent=(-0.5, RES - 0.5, RES - 0.5, -0.5), alpha=0.55, cmap="magma")
for j in np.flatnonzero(pm[src]):
    rj, cj = divmod(int(j), gw)
    axes[1].add_patch(plt.Rectangle((cj * ps - 0.5, rj * ps - 0.5), ps, ps, fill=False, ec="lime", lw=2))
axes[0].set_title(f"view 1, source patch {src}")
axes[1].set_title(f"view 2: layer {layer}, head {head} attention")
for ax in axes:
    ax.set(xticks=[], yticks=[])
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Geometry over training
#
# The shipped snapshots let later chapters watch the organism's geometry appear. For each, on the
# test pairs: the median rotation error per configuration, and the best global-attention head's
# hit rate on displaced matches (as a multiple of chance).

# %%
if MODEL == "organism":
    gt = np.stack([s.extrinsics for s in test])
    cfg_of = np.array([s.meta["config"] for s in test])
    steps, rot_by_cfg, disp = [], {c: [] for c in ev.CONFIGS}, []
    for name in available_checkpoints():
        m = load("organism", name).to(DEVICE)
        rot = ev.pose_errors(ev.predict_cameras(m, test, device=DEVICE)["extrinsics"], gt)["rot_err"]
        hs = cameras.head_summary(attention_accuracy(m, test))
        steps.append(max(1, m.checkpoint_meta.get("step") or 0))
        for c in rot_by_cfg:
            rot_by_cfg[c].append(float(np.median(rot[cfg_of == c])))
        disp.append(hs["best_disp_over_chance"])
        print(f"{name:>10} (step {m.checkpoint_meta.get('step')}): median rotation error "
              + ", ".join(f"{c} {rot_by_cfg[c][-1]:5.1f}" for c in rot_by_cfg)
              + f" deg; best displaced head {hs['best_disp_acc']:.3f} ({hs['best_disp_over_chance']:.1f}x chance)")
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for c, v in rot_by_cfg.items():
        axes[0].plot(steps, v, "o-", label=c)
    axes[0].set(xscale="log", yscale="log", xlabel="training step (init at 1)", ylabel="median rotation error (deg)",
                title="test rotation error over training")
    axes[0].legend(fontsize=9)
    axes[1].plot(steps, disp, "o-")
    axes[1].axhline(1, color="gray", ls=":")
    axes[1].set(xscale="log", xlabel="training step (init at 1)", ylabel="x chance",
                title="best head on displaced matches")
    plt.tight_layout()
    plt.show()

# %% [markdown]
# ## Where the organism stands
#
# The numbers of this run, in sentences (they are generated from the tables above, so they describe
# whatever checkpoint and test split the chapter ran on):

# %% tags=["nbval-check-output"]
def medians(method, key):
    return [S[(method, c)][f"{key}_med"] if (method, c) in S else float("nan") for c in ev.CONFIGS]


rot, rot_blind = medians("organism", "rot_err"), medians("fixed pose per configuration", "rot_err")
samp, samp_blind = medians("organism", "sampson"), medians("fixed pose per configuration", "sampson")
pnp = medians("organism, PnP from points", "rot_err")
fmt = lambda v: " / ".join(f"{x:.1f}" for x in v)  # noqa: E731
print(f"Relative pose: median rotation error {fmt(rot)} deg (stereo / small / medium / large; n = "
      f"{S[('organism', 'small')]['n']} pairs per configuration), against {fmt(rot_blind)} deg for the best "
      "blind pose per configuration.")
print(f"Epipolar geometry: median Sampson error of its F {fmt(samp)} px, against {fmt(samp_blind)} px for the "
      "blind pose.")
if np.isfinite(pnp).any():
    print(f"Pose from its point map by PnP (DUSt3R's way): median rotation error {fmt(pnp)} deg.")
print(f"Matching: the best head (layer {h['best_disp_head'][0]}, head {h['best_disp_head'][1]}) finds the exact "
      f"patch for {h['best_disp_acc']:.0%} of the view-1 patches whose match has moved, {h['best_disp_over_chance']:.0f}x "
      f"chance ({h['disp_chance']:.3f}); on all patches {h['best_acc']:.0%} against the same-position guess's "
      f"{h['same_position']:.0%}; the untrained network of the same shape reaches {h0['best_disp_over_chance']:.1f}x "
      "chance on moved patches.")
if MODEL == "organism" and log_path.exists():
    print(f"Training: {rows[-1]['step']} steps of {meta.get('batch')} pairs "
          f"({rows[-1]['step'] * (meta.get('batch') or 0):,} pair presentations) in "
          f"{rows[-1].get('time', 0) / 60:.0f} CPU-minutes.")

# %% [markdown]
# How to read them:
#
# * **It reads relative pose off the images** where its rotation error is a fraction of the blind
#   pose's. In stereo the blind answer (no rotation) is exact, so there the question is only how close
#   to it the organism stays. Far from SIFT-level precision on small baselines, and worse on large
#   ones, where less of the scene is seen twice.
# * **Its $F$** is judged against the blind pose by the bar above, decided on the interval's upper end.
#   At ci scale (ten test pairs per configuration) the intervals are wide; `SCALE="full"` narrows them.
# * It was trained with a 50 mm lens only, while the test split draws focal lengths from 24 to
#   100 mm: its fields of view are those of a 50 mm lens, which costs Sampson error on the other focal
#   lengths (chapter 7 measures it). `data_scripts/eval_organism.py --data own` scores it on pairs
#   like its training data (its own primitive scenes at 50 mm); `helpers/weights/README.md` records
#   that evaluation of the shipped checkpoint.
# * **Its attention matches patches**, far above chance and above the same-position guess, where the
#   untrained network does not: the phenomenon chapters 5 and 6 study.
# * The pose recovered from its point map by PnP is a second, independent read-out: the point head
#   has learned the geometry too.
#
# What it lacks, and what would help: many more steps and pairs (its validation error was still
# falling when training stopped), a match loss (every patch regressing where it lands in the other
# view, VGGT's track loss at patch resolution) which left the plateau earlier in a shorter run, and
# varied focal lengths and lighting. The same script runs on a GPU with `--device cuda`.
#
# For the later chapters this means: the organism has formed matching heads and a camera that reads
# the images, so the study's questions (where does the geometry become readable, what breaks when
# the matching heads are knocked out, which priors does it lean on) have something to find in it.
# Its answers are still the organism's, at 12 x 12 patches and 8 layers; run the chapters with
# `MODEL="vggt"` and a local checkpoint on a GPU to ask them of the model the study is about.

# %% [markdown]
# ## Exercises
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (how big is one attention map?).** A global block attends from every token of every
# view to every token of every view, in each head. Count VGGT's tokens from the table of the four
# models (its input size, patch size and heads) and its layout (one camera token and four register
# tokens per view): for **three** views of 518 x 518 pixels, give (tokens per view, tokens in one
# global block, entries of that block's attention maps summed over its heads). Try your formula on
# the organism first: the trace in the hook-interface section printed the shape of its map. (Then:
# at 4 bytes an entry, how much memory does storing one such block take, and why does
# `run_with_trace` apply `reduce` inside the hook?)

# %%
from helpers.exercises import (attention_size, check, multiple_choice, relative_rotation_error_deg,
                               same_position_rates)

answer = None   # (tokens_per_view, tokens, entries), three integers

# %%
check("Exercise 1", answer, attention_size(518, 14, registers=4, views=3, heads=16), rtol=0, atol=0.5,
      hint="count the camera token and the registers of every view; every head has its own map")

# %% tags=["hide-cell"]
def tokens(image_px, patch_px, registers, views, heads):
    per_view = 1 + registers + (image_px // patch_px) ** 2
    return per_view, views * per_view, heads * (views * per_view) ** 2


pattern_shape = tuple(trace[s0.name].shape)             # (1, heads, N_q, N_k) of the loaded model
assert tokens(RES, RES // s0.grid[0], s0.patch_start - 1, 2, pattern_shape[1])[:2] == \
    (s0.tokens_per_view, pattern_shape[-1])
answer = tokens(518, 14, 4, 3, 16)
assert check("Exercise 1", answer, attention_size(518, 14, registers=4, views=3, heads=16), rtol=0, atol=0.5)
print(f"one global block of VGGT on three views: {answer[2] * 4 / 1e9:.2f} GB of attention in float32")

# %% [markdown]
# **Exercise 2 (the rotation error).** The model's world frame is its view-1 camera, the ground
# truth's is the scene's, so the table compares the rotation of camera 2 *relative to* camera 1:
# $\mathbf R = \mathbf R_2\mathbf R_1^\top$ (from $\mathbf x_{cam} = \mathbf R\mathbf X + \mathbf
# t$). For the small-baseline pair `test[picks[1]]`, compute $\mathbf R$ for the predicted
# cameras (`cams["extrinsics"][picks[1]]`, `(2, 3, 4)`) and for the true ones
# (`test[picks[1]].extrinsics`), and the angle of the rotation between them,
# $\theta = \arccos\big((\operatorname{tr}(\mathbf R_{pred}^\top\mathbf R_{true}) - 1)/2\big)$, in
# degrees. (Why would comparing $\mathbf R_2$ alone be wrong?)

# %%
answer = None   # a number of degrees

# %%
check("Exercise 2", answer, relative_rotation_error_deg(cams["extrinsics"][picks[1]], test[picks[1]].extrinsics),
      rtol=1e-3, hint="clip the cosine to [-1, 1] before np.arccos, and use np.degrees")

# %% tags=["hide-cell"]
def relative_R(ext):
    ext = np.asarray(ext, dtype=float)
    return ext[1, :, :3] @ ext[0, :, :3].T


R_pred, R_true = relative_R(cams["extrinsics"][picks[1]]), relative_R(test[picks[1]].extrinsics)
answer = float(np.degrees(np.arccos(np.clip((np.trace(R_pred.T @ R_true) - 1) / 2, -1, 1))))
assert check("Exercise 2", answer, relative_rotation_error_deg(cams["extrinsics"][picks[1]], test[picks[1]].extrinsics),
             rtol=1e-3)
# R_2 alone also holds the orientation of the world frame, which the model does not know: the scene's
# frame and the model's (its view 1 camera) differ by an arbitrary rotation.

# %% [markdown]
# **Exercise 3 (the same-position guess).** For the four pairs of the camera figure
# (`test[i] for i in picks`: stereo, small, medium, large), what fraction of the view-1 patches
# with a match have one of their matches at the *same grid position* in view 2? Use
# `patch_correspondences(test[i], ps)` (bool, view-1 patches x view-2 patches, one grid) and give
# the four fractions in that order. Which configurations make the guess good? (This is why the
# study's matching heads are also scored on *displaced* matches only.)

# %%
answer = None   # [stereo, small, medium, large]

# %%
check("Exercise 3", answer, same_position_rates([patch_correspondences(test[i], ps) for i in picks]), rtol=1e-6,
      hint="the same grid position is the diagonal of the map; count only the rows that have a match")

# %% tags=["hide-cell"]
answer = []
for i in picks:
    m = patch_correspondences(test[i], ps)
    has_match = m.any(1)
    answer.append(float(np.diagonal(m)[has_match].mean()))
assert check("Exercise 3", answer, same_position_rates([patch_correspondences(test[i], ps) for i in picks]),
             rtol=1e-6)
print({test[i].meta["config"]: round(a, 3) for i, a in zip(picks, answer)})

# %% [markdown]
# **Exercise 4 (a blind answer that is exact).** In the training log above, both image-blind
# rotations (identity and best constant) score 0.0° on stereo pairs, and the reading of the results
# says the blind answer is exact there. Why? Answer with one letter.
#
# * (a) The cameras of a stereo pair share one orientation (camera 2 only moves along camera 1's
#   x axis), so the true relative rotation is the identity for every stereo pair, and "no rotation"
#   is right without looking at the images.
# * (b) The rotation error is not defined for a pure translation and is reported as zero.
# * (c) The blind baselines are fitted on the test pairs, so they cannot be wrong on them.
# * (d) A stereo pair has no translation, so every rotation explains its correspondences equally
#   well.
#
# (Then: the fixed pose's *Sampson* error on stereo pairs is not zero. What else does an $F$ need
# that one blind answer for every pair gets wrong? Look at the focal lengths of the test pairs.)

# %%
answer = None   # "a", "b", "c" or "d"

# %%
check("Exercise 4", answer, test=multiple_choice("3.4"),
      hint="write down R_2 R_1^T for two cameras that differ only by a translation")

# %% tags=["hide-cell"]
answer = "a"
assert check("Exercise 4", answer, test=multiple_choice("3.4"))
stereo = [s for s in test if s.meta["config"] == "stereo"]
turn = max(relative_rotation_error_deg(s.extrinsics, s.extrinsics[[0, 0]]) for s in stereo)
print(f"largest true rotation of a stereo test pair: {turn:.2g} deg; their focal lengths (mm): "
      f"{sorted({float(f) for s in stereo for f in np.ravel(s.meta['focal_mm'])})}")
# F = K2^-T [t]x R K1^-1 also needs the intrinsics: one pair of K for every pair cannot fit lenses
# from 24 to 100 mm, so the fixed pose's lines miss even where its rotation is exact.
