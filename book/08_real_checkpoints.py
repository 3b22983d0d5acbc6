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
# # 8. Running the book on the real models
#
# Every chapter runs by default on the *model organism*, a small VGGT-shaped transformer trained on
# this book's synthetic scenes, so that a reader without a GPU sees real results. The study itself
# looks inside three published models: **VGGT** (1.26 B parameters), **DUSt3R** (ViT-L encoder, two
# ViT-B decoders) and **Depth Anything 3** (DA3). Their weights cannot be downloaded by the book
# (nothing is fetched from a model hub), but once you have a checkpoint file on disk, any chapter
# runs on it by changing two papermill parameters. This chapter says what to download, shows the
# error a missing file gives, lists the sizes and layer layouts of the real models, and runs a tiny
# VGGT through the same hook interface the chapters use.

# %% tags=["parameters"]
MODEL = "vggt"        # "vggt" | "dust3r" | "da3" (the organism needs no download)
CHECKPOINT = None     # local path to the real weights; None: a tiny VGGT with reproducible random weights
SCALE = "ci"          # "ci": the tiny demo; "full": the live run uses the full-resolution input
DEVICE = "cpu"
SEED = 0
SHARED = "../../shared"  # the project's shared folder (fixtures); optional

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from helpers.models import Knockout, load

torch.manual_seed(SEED)
np.random.seed(SEED)
torch.set_num_threads(2 if DEVICE == "cpu" else torch.get_num_threads())

# %% [markdown]
# ## 1. What to download, and where to put it
#
# | `MODEL` | file to download | from |
# | --- | --- | --- |
# | `vggt` | `model.pt` (or `model.safetensors`) | the Hugging Face model repository `facebook/VGGT-1B` |
# | `dust3r` | `DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth` (the study's model), `..._512_linear.pth`, `..._224_linear.pth` | the links in the DUSt3R GitHub README (naver/dust3r); also `naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt` on Hugging Face |
# | `da3` | `model.safetensors` | Hugging Face `depth-anything/DA3-SMALL`, `DA3-BASE`, `DA3-LARGE` or `DA3-GIANT` (the any-view models, which have a camera decoder) |
#
# Section 3 computes how large each model is (float32 checkpoints take 4 bytes per parameter).
# Put the file anywhere (for example `~/checkpoints/vggt/model.pt`) and pass its path. The book
# reads it locally with `torch.load(weights_only=True)` or safetensors, so no code in a checkpoint
# ever runs. Then re-run a chapter with papermill, here chapter 5 on a GPU at the study's scale:
#
# ```bash
# papermill book/05_attention_correspondence.ipynb out.ipynb \
#     -p MODEL vggt -p CHECKPOINT ~/checkpoints/vggt/model.pt -p DEVICE cuda -p SCALE full
# ```
#
# or, from Python, `helpers.models.load("vggt", checkpoint=path)`. The chapters need only the
# cameras and the hooks, so VGGT's depth and point heads are left out unless you ask for them,
# `load("vggt", checkpoint=path, dense_heads=True)` (then `Prediction.extras` holds `depth` and
# `world_points`); the tracking head is not implemented. For DA3 the preset (small, base, large,
# giant) is read off the file's tensor shapes; a `preset=` that does not fit the file is an error
# that names the one that does.

# %% [markdown]
# ## 2. The error a missing or wrong file gives
#
# A missing, truncated or wrong file stops the chapter at once with an error that names the file,
# what was expected, and where to download it. Here is the one for a path that does not exist:

# %%
missing = Path("checkpoints/vggt/model.pt")  # relative: the message shows the path as given
try:
    load("vggt", checkpoint=missing)
except FileNotFoundError as err:
    print(type(err).__name__ + ":", err)

# %% [markdown]
# ## 3. Sizes and layer layouts of the real models
#
# We can build the full-size architectures on PyTorch's `meta` device: their modules and
# parameter shapes exist but no memory is allocated, so counting parameters is instant even for a
# billion of them. What the study calls "layer *i*" differs between the models: for VGGT it is a
# frame-attention block followed by a global-attention block; for DUSt3R one block of each of the two
# decoders (each view's decoder cross-attends to the other view); for DA3 one block of its DINOv2
# backbone, where from `alt_start` on the odd blocks attend across views.

# %% tags=["nbval-check-output"]
import json

from helpers.models.vggt import PRESETS, VGGT

with torch.device("meta"):
    vggt_1b = VGGT(PRESETS["1b"])


def millions(module):
    return sum(p.numel() for p in module.parameters()) / 1e6


c = PRESETS["1b"]
tokens = 1 + c.num_register_tokens + (c.img_size // c.patch_size) ** 2
print(f"VGGT-1B, aggregator + camera head: {millions(vggt_1b):.0f} M parameters "
      f"({millions(vggt_1b) * 4 / 1e3:.1f} GB in float32)")
official = Path(SHARED) / "fixtures" / "vggt_1b_keys.json"
if official.is_file():  # the official model's key list, with its depth, point and track heads
    n_all = json.loads(official.read_text())["num_elements"]
    print(f"  the official checkpoint adds the depth and point heads (DPT; built with dense_heads=True) and "
          f"the track head (not implemented here): {n_all / 1e6:.0f} M parameters in all, "
          f"{n_all * 4 / 1e9:.1f} GB in float32")
print(f"  DINOv2 ViT-L/14 with registers (patch embed): {millions(vggt_1b.aggregator.patch_embed):.0f} M, "
      f"{len(vggt_1b.aggregator.patch_embed.blocks)} blocks")
print(f"  {c.depth} layers = frame block + global block, width {c.embed_dim}, {c.num_heads} heads of "
      f"{c.embed_dim // c.num_heads}: {millions(vggt_1b.aggregator) - millions(vggt_1b.aggregator.patch_embed):.0f} M")
print(f"  camera head: {c.camera_trunk_depth} trunk blocks of width {2 * c.embed_dim}, {c.camera_iterations} "
      f"refinement iterations: {millions(vggt_1b.camera_head):.0f} M")
print(f"  at {c.img_size} px: {tokens} tokens per view (camera, 4 registers, {tokens - 5} patches); "
      f"one global attention map of 2 views = {c.num_heads} x {2 * tokens}^2 floats = "
      f"{c.num_heads * (2 * tokens) ** 2 * 4 / 1e9:.2f} GB")

# %%
try:
    from helpers.models.da3 import DA3_PRESETS, build_da3_net
    for preset in DA3_PRESETS:
        net = build_da3_net(preset, device="meta")
        vit = net.backbone.pretrained
        glob = [i for i in range(len(vit.blocks)) if i >= vit.alt_start and i % 2 == 1]
        print(f"{preset:10s} {millions(net):6.0f} M: {len(vit.blocks)} blocks, width {vit.embed_dim}, "
              f"{vit.num_heads} heads; camera token and cross-view (global) blocks from block "
              f"{vit.alt_start}: {glob[0]}, {glob[1]}, ..., {glob[-1]}")
except ModuleNotFoundError as err:
    print(err)

# %%
fixtures = Path(SHARED) / "fixtures"
for name in ("dust3r_224_linear_keys.json", "dust3r_512_dpt_keys.json"):
    path = fixtures / name
    if not path.is_file():
        print(f"{path} is absent (the project's shared folder): skipping the DUSt3R key list")
        continue
    info = json.loads(path.read_text())
    keys = [e["key"] for e in info["keys"]]
    enc = len({k.split(".")[1] for k in keys if k.startswith("enc_blocks.")})
    dec = len({k.split(".")[1] for k in keys if k.startswith("dec_blocks.")})
    print(f"DUSt3R {name.split('_keys')[0][7:]}: {info['num_elements'] / 1e6:.0f} M parameters, "
          f"{enc} encoder blocks (shared by both views), 2 x {dec} decoder blocks")

# %% [markdown]
# ## 4. A tiny VGGT through the hook interface
#
# The full VGGT needs 4.5 GB for its weights alone, so the live run below uses the same code at a
# tiny configuration (2 layers, width 384, a ViT-S/14 patch embed): `load("vggt")` without a
# checkpoint builds it and fills it with the deterministic weight rule of the project's test
# fixtures (every tensor drawn from a normal distribution seeded by its name). With these weights
# our implementation reproduces the outputs of the official VGGT code, which the fixtures store;
# we check that here when the fixtures are present. **The weights are random**: what the maps
# below show is the machinery, not learned geometry. With `CHECKPOINT` set, the same cells run on
# the real model.

# %%
model = load(MODEL, checkpoint=CHECKPOINT).to(DEVICE)
fixture = fixtures / "vggt_tiny.npz"
if MODEL == "vggt" and CHECKPOINT is None and fixture.is_file():
    ref = np.load(fixture)
    views = torch.from_numpy(ref["images"]).to(DEVICE)  # (1, 2, 3, 56, 70), uniform noise
    with torch.no_grad():
        outputs, _ = model.aggregator(views)
    diff = max(float((o.cpu() - torch.from_numpy(ref[f"agg_out_{i}"])).abs().max()) for i, o in enumerate(outputs))
    print(f"max |ours - official| over both layers' outputs: {diff:.1e} (float32 tolerance: 1e-5)")
else:
    H = W = 518 if (SCALE == "full" or CHECKPOINT is not None) else 56
    yy, xx = torch.meshgrid(torch.linspace(0, 1, H), torch.linspace(0, 1, W), indexing="ij")
    image = torch.stack([xx, yy, 0.5 + 0.5 * torch.sin(12 * xx) * torch.cos(9 * yy)])
    views = torch.stack([image, image.roll(W // 10, dims=-1)])[None].to(DEVICE)  # view 2: shifted right
print(f"{type(model).__name__}: {model.num_layers} layers; input views {tuple(views.shape)}")

# %% [markdown]
# One call records the camera token of every view after every layer and the global attention of
# the last layer. The attention sites say where each view's patches sit on the token axis of a
# global block (camera token, 4 registers, then the patches of view 0, then the same for view 1).

# %%
sites = model.attention_sites(views.shape[1], tuple(views.shape[-2:]))
last = sites[-1]
pred, trace = model.run_with_trace(views, ["layers.*.hook_camera_token", last.name])
cams = trace.stack("layers.*.hook_camera_token")  # (layers, B, S, C)
cosine = torch.nn.functional.cosine_similarity(cams[:, 0, 0], cams[:, 0, 1], dim=-1)
print(f"camera tokens: {tuple(cams.shape)} (layers, batch, views, channels)")
print("cosine(view 0, view 1) per layer:", " ".join(f"{v:.3f}" for v in cosine.tolist()))
print("predicted intrinsics of view 1 (pixel-centre convention):\n", pred.intrinsics[0, 1].cpu().numpy().round(2))

# %%
pattern = trace[last.name]  # (B, heads, S*T, S*T)
rows, cols = last.grid
query = (rows // 2) * cols + cols // 2  # the centre patch of view 0
block = last.patch_block(pattern, 0, 1)[0, :, query]  # attention of that patch to view 1's patches
fig, axes = plt.subplots(1, min(4, block.shape[0]), figsize=(10, 2.6))
for h, ax in enumerate(np.atleast_1d(axes)):
    ax.imshow(block[h].reshape(rows, cols).cpu(), cmap="viridis")
    ax.set_title(f"head {h}")
    ax.set_xticks([]); ax.set_yticks([])
fig.suptitle(f"{last.name}: view-0 centre patch -> view-1 patches")
plt.show()

# %% [markdown]
# A knockout edits the same hook point: zero the post-softmax attention of some heads in every
# global block (no renormalisation, as the study does) and the predicted camera moves.

# %%
edits = [Knockout(s.name, heads=[0, 1, 2]) for s in sites]
with torch.no_grad():
    base = model(views).extras["pose_enc"]
    with model.intervene(*edits):
        knocked = model(views).extras["pose_enc"]
print(f"pose encoding change from knocking out heads 0-2 of all {len(sites)} global blocks: "
      f"{float((knocked - base).abs().max()):.2e}")

# %% [markdown]
# Memory at full size: attention maps are only materialised for the hook points someone asked for,
# and a reducer passed to `run_with_trace` runs inside the hook, so only its result is kept.
# `benchmarks/bench_vggt_full.py` scores all 24 global layers x 16 heads of the full VGGT on two
# 518 px views this way on a CPU, holding one layer's attention at a time.

# %% [markdown]
# ## 5. The whole path, architecture by architecture
#
# The chapters do four things to a model: run it on a pair and turn its cameras into a fundamental
# matrix (chapter 3), score its cross-view attention heads as correspondences (chapter 5), knock
# heads out and measure the damage (chapter 6), and compare against controls. Below, each of the
# three real architectures goes through exactly those calls at its tiny configuration, on one
# rendered pair per camera configuration at a size that is a multiple of its patch size. Without
# checkpoints the weights follow the fixtures' deterministic rule, so this is what a reader sees
# *before* downloading anything, and it is worth knowing what random weights look like, because a
# broken download or a wrong preset looks the same:
#
# * **VGGT** predicts fields of view through a ReLU; random weights often give a negative value,
#   the ReLU makes it 0, and the focal length $(H/2)/\tan(0)$ is infinite. Such cameras define no
#   fundamental matrix and the pair is *invalid* (not scored, and counted).
# * **DUSt3R** predicts point maps, not cameras; the wrapper recovers focal length and pose from
#   them (as the official global alignment does for two views). From random point maps that
#   recovery fails and the cameras come back as NaN, flagged invalid.
# * **DA3** predicts cameras directly; random weights give finite but absurd ones (focal lengths of
#   thousands to millions of pixels), so its Sampson errors are finite and enormous.
#
# The attention heads tell a subtler story: a random network with rotary position embeddings
# already prefers the key at the query's own image position, so on pairs with a small baseline a
# random head can beat the uniform chance level without matching anything. That is why chapter 5
# compares every head with the *same-position* guess, not only with chance.

# %%
import time

from helpers.experiments import attention as corr
from helpers.scoring import score_prediction
from helpers.data import views_from_samples
from helpers.data.synthetic import scenes
from helpers.tables import Table


def whole_path(name: str, checkpoint=None, configs=("small", "medium", "large")) -> list:
    """One model through the chapters' calls: cameras -> F -> Sampson, head accuracy, a knockout."""
    start = time.perf_counter()
    net = load(name, checkpoint=checkpoint).to(DEVICE)
    patch = net.patch_size
    size = patch * (8 if SCALE == "ci" and checkpoint is None else 37 if patch == 14 else 32)
    pairs = [scenes.render_pair("chair", 0, c, 50, size, seed=SEED) for c in configs]
    views = views_from_samples(pairs, DEVICE)
    with torch.no_grad():
        pred = net(views)
    scored = score_prediction(pred, pairs)
    errors, valid = scored.errors, scored.valid
    fx, fy = (float(v) for v in pred.intrinsics[0, 1, [0, 1], [0, 1]].cpu())  # view 2 of the first pair
    acc = corr.attention_accuracy(net, pairs)
    layer, head, best = acc.best()
    sites = net.attention_sites(2, (size, size))
    middle = sites[len(sites) // 2]
    with torch.no_grad(), net.intervene(Knockout(middle.name, heads=None)):  # every head of that layer
        knocked = net(views)
    # the largest change of any output (cameras and the extras: point maps, depth, pose encodings),
    # over the entries that are finite in both runs
    before = {"K": pred.intrinsics, "T": pred.extrinsics, **pred.extras}
    after = {"K": knocked.intrinsics, "T": knocked.extrinsics, **knocked.extras}
    shift = max(float(torch.where(torch.isfinite(a - b), (a - b).abs(), 0).max())
                for key, a in after.items() if torch.is_tensor(a) and a.is_floating_point()
                for b in [before[key]])
    median = float(np.median(errors[valid])) if valid.any() else float("nan")
    return [name, f"{sum(p.numel() for p in net.parameters()) / 1e6:.1f} M", f"{net.num_layers}", f"{size} px",
            f"{fx:.3g}, {fy:.3g}", f"{int(valid.sum())} of {len(pairs)}",
            "-" if not np.isfinite(median) else f"{median:.1f}",
            f"L{layer}H{head}: {best:.3f}", f"{float(acc.chance.mean()):.3f}",
            f"{float(acc.same_position.mean()):.3f}", f"{shift:.2e}", f"{time.perf_counter() - start:.1f} s"]


path_models = [MODEL] if CHECKPOINT is not None else ["vggt", "dust3r", "da3"]
rows = [whole_path(m, CHECKPOINT) for m in path_models]
Table(rows, ["model", "parameters", "layers", "input", "f_x, f_y of view 2 (px)", "valid cameras",
             "median Sampson (px)", "best head (all)", "chance", "same position", "knockout: max change",
             "time"], caption="the chapters' calls on each architecture (tiny configurations, rule weights)"
      if CHECKPOINT is None else f"the chapters' calls on {MODEL} ({CHECKPOINT})")

# %% [markdown]
# Read the table as a smoke test of the whole path, not as results: every call ran, the hooks found
# their attention sites, a knockout of every head of the middle cross-view layer moved the cameras
# (the last-but-one column: the largest change of any output entry that is finite in both runs), and
# the invalid cameras were flagged rather than scored. With a real checkpoint (`MODEL`,
# `CHECKPOINT`) the same cell runs at the model's working resolution on the same pairs, and the
# numbers become meaningful: a finite focal length near the renderer's ($f_x = 50/36 \cdot W$),
# valid cameras on every pair, Sampson errors of a few pixels, and, if the study is right, a best
# head well above both chance and the same-position guess.
