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
# # Do feed-forward 3D reconstruction models compute geometry?
#
# Give DUSt3R, VGGT or Depth Anything 3 (DA3) two photographs of a scene and, in one forward pass
# of a transformer, they return both cameras and a dense 3D point cloud. A classical
# structure-from-motion pipeline needs several stages for the same answer: detect features, match
# them, estimate the epipolar geometry with the 8-point algorithm inside RANSAC, recover the
# poses, triangulate, refine. The question of this book, and of the study it reproduces
# (Bratulić, Mittal, Brox and Rupprecht, *On Geometric Understanding and Learned Priors in
# Feed-forward 3D Reconstruction Models*), is what happens inside the transformer:
#
# * does it compute something like the classical pipeline — correspondences, then epipolar
#   geometry — in its intermediate layers, or
# * does it mostly recall priors learned from its training data?
#
# The study answers with four kinds of experiment, and so does this book, one chapter each:
# **probing** intermediate representations for the fundamental matrix, reading the **attention
# maps as correspondences**, **knocking out** the attention heads that match, and **perturbing the
# input** (occlusion, lighting, symmetry, focal length) to see where learned priors take over
# (chapters 4-7). Chapter 8 runs the same code on the real models. Chapters 9-12 go beyond the
# study, with experiments its models cannot offer or it left for future work: how the geometry
# appears over the organism's training run, a ladder of causal interventions on the matching
# heads, the heads read as a matcher and compared with SIFT, and probing for the trifocal tensor
# of three views. On the way the book teaches the multi-view geometry the experiments need.

# %% tags=["parameters"]
SCALE = "ci"          # "ci": the reduced scale the book is built at; "full": the study's scale
MODEL = "organism"    # organism | vggt | dust3r | da3
CHECKPOINT = None     # local path to real weights (None: the organism's shipped checkpoint)
SEED = 0

# %% [markdown]
# ## Two ways to get cameras from images
#
# The figure contrasts the two pipelines. On the left each box is an algorithm you can write down
# and test (chapter 1 writes them down); on the right there is one learned function. The
# experiments of this book look for the left-hand boxes *inside* the right-hand one.

# %% tags=["hide-input"]
import matplotlib.pyplot as plt
from matplotlib.patches import FancyBboxPatch


def draw_pipeline(ax, x, boxes, colour, title):
    ax.text(x, 0.97, title, ha="center", va="top", fontsize=12, weight="bold")
    ys = [0.83 - i * (0.72 / max(len(boxes) - 1, 1)) for i in range(len(boxes))]
    for i, (label, y) in enumerate(zip(boxes, ys)):
        ax.add_patch(FancyBboxPatch((x - 0.2, y - 0.045), 0.4, 0.09, boxstyle="round,pad=0.01",
                                    facecolor=colour, edgecolor="black", linewidth=0.8))
        ax.text(x, y, label, ha="center", va="center", fontsize=9)
        if i + 1 < len(boxes):
            ax.annotate("", xy=(x, ys[i + 1] + 0.05), xytext=(x, y - 0.05),
                        arrowprops=dict(arrowstyle="->", lw=1.2))


fig, ax = plt.subplots(figsize=(9, 4.8))
ax.set_axis_off()
draw_pipeline(ax, 0.25, ["two images", "SIFT keypoints + descriptors", "matches (ratio test)",
                         "F by 8-point inside RANSAC", "E = K2ᵀ F K1 → R, t", "triangulated points"],
              "#cfe2f3", "classical pipeline")
draw_pipeline(ax, 0.75, ["two images", "patch tokens + camera token",
                         "alternating frame / global attention\n(correspondences here?)",
                         "camera token → pose (epipolar geometry here?)", "cameras + point maps"],
              "#fde2c8", "feed-forward transformer")
ax.text(0.5, 0.45, "?", fontsize=40, ha="center", va="center", color="#888888")
plt.show()

# %% [markdown]
# ## The models
#
# | model | input | backbone | where views meet | what it outputs |
# |---|---|---|---|---|
# | **DUSt3R** (Wang et al., CVPR 2024) | an image pair | CroCo ViT encoder, shared by both views | 12 blocks of two *asymmetric* decoders with cross-attention | a point map per view in view 1's frame + confidence; cameras by post-processing (focal from the point map, pose by PnP) |
# | **VGGT** (Wang et al., CVPR 2025) | any number of views | DINOv2 ViT-L/14 with registers | 24 alternating frame-wise and *global* self-attention blocks | cameras from a camera token per view, depth, point maps, tracks |
# | **DA3** (Depth Anything 3, 2025) | any number of views | DINOv2-style ViT (small to giant) | global attention from the middle of the backbone on | depth and ray maps; cameras from a camera token; can take poses as input |
#
# None of them is trained to output a fundamental matrix. That is what makes it a good probe: if
# a small network can read F off an intermediate layer, the model has built the epipolar geometry
# on its own.
#
# ## The embedded default: a model organism
#
# The real checkpoints are gigabytes and need a GPU to run at the study's scale, and this book is
# built on machines that cannot download them. So every chapter runs by default on a **model
# organism**: a small transformer in VGGT's shape (patch embedding, a camera token and register
# tokens per view, alternating frame and global attention, a camera head), trained in this
# repository on the synthetic scenes of chapter 2 on a CPU, with its checkpoint shipped in the
# repository (chapter 3 shows how it was trained and how good it is). Its phenomena are real and
# computed when the chapter runs, but they are the organism's: where it disagrees with what the
# study reports for VGGT, DA3 or DUSt3R, the chapter says so. Chapter 3 measures how well it
# learned, against answers that never look at the images: its cameras read relative pose off the
# pair, far better than any blind guess, and some of its attention heads match patches across the
# views; but it is a small network trained for a few CPU-hours, and the experiment chapters say with
# their numbers where its answers differ from the study's.
#
# ## Running a chapter
#
# Every chapter is a notebook (`book/NN_name.ipynb`, paired with the `book/NN_name.py` you can read
# in a diff) whose first code cell holds its **parameters**. The README's first command executes
# them all at `SCALE="ci"` and builds this HTML book; to run one chapter yourself, open it in
# JupyterLab, or execute it with papermill from the repository's root (`--cwd book` makes the
# chapter's relative paths resolve as they do in the book) and change parameters on the command line:
#
# ```bash
# papermill book/04_probing.ipynb build/04_full.ipynb --cwd book -p SCALE full
# papermill book/05_attention_correspondence.ipynb build/05_vggt.ipynb --cwd book \
#     -p MODEL vggt -p CHECKPOINT ~/weights/vggt/model.pt -p DEVICE cuda -p SCALE full
# ```
#
# ## Switching to a real checkpoint or dataset
#
# Nothing is downloaded for you. Download the weights yourself and pass the local path as
# `CHECKPOINT`:
#
# * **VGGT**: `model.pt` of the `facebook/VGGT-1B` model on the Hugging Face hub (about 5 GB).
# * **DUSt3R**: `DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth` (or the 224 / 512 linear variants) from
#   the naver/dust3r project's checkpoint list.
# * **DA3**: the `depth-anything-3` package is installed without its dependencies
#   (see `environment-nodeps.txt`); its weights (e.g. DA3-SMALL, DA3-LARGE) come from the
#   `depth-anything` organisation on the Hugging Face hub.
#
# A missing, truncated or wrong file stops with an error that names the file, what was expected
# and where to get it. The real datasets (DTU with MVSNet depth, ETH3D high-res, MipNeRF360) are
# converted into the book's pair format by the scripts in `data_scripts/`; their `--help` says
# what to download and where to put it, and the chapters read them through their `DATA` parameter.
#
# What exists in this copy of the book is computed below, not asserted: which model
# implementations import, which chapters are present, and whether the small real datasets used by
# the tests sit next to the repository.

# %%
import importlib.util
from pathlib import Path

import helpers
import helpers.models

book_dir = Path(helpers.__file__).resolve().parents[1] / "book"  # works from any working directory
rows = []
for name in helpers.models.MODELS:
    module = f"helpers.models.{name}"
    rows.append((name, "implemented" if importlib.util.find_spec(module) else "not built yet"))
print("models behind helpers.models.load():")
for name, status in rows:
    print(f"  {name:9s} {status}")
print("\nchapters in this copy:")
for chapter in sorted(book_dir.glob("[0-9][0-9]_*.py")):
    print("  ", chapter.stem)
shared = (book_dir / "../../shared/data").resolve()
print("\nsmall real datasets next to the repository:", "present" if shared.is_dir() else
      f"absent (only the project's CI machines have {shared})")

# %% [markdown]
# ## How to read the book
#
# Chapters 1 and 2 are background a multi-view geometry course can use on their own: epipolar
# geometry with exercises (1), and the synthetic scenes and real datasets with their ground truth
# (2). Chapter 3 introduces the models and the hook interface through which every later chapter
# reads and edits activations. Chapters 4–7 are the study's experiments: probing for the
# fundamental matrix (4), attention as correspondence (5), attention knockout (6), and learned
# priors under perturbation (7). Each of them ends with a plain statement of what reproduces of
# the study's claims on the model it ran on.
#
# Conventions hold throughout: pixel coordinates put the centre of the top-left pixel at (0, 0),
# cameras use OpenCV axes (x right, y down, z forward) and camera-from-world extrinsics
# $[R \mid t]$, and the fundamental matrix maps points of view 1 to epipolar lines of view 2,
# $x_2^\top F x_1 = 0$.
