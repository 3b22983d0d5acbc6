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
# # 2. Scenes and datasets: geometry you can trust
#
# Every experiment in this book compares what a model does with what the geometry says it should
# do. For that we need pairs of images whose geometry we know *exactly*: both cameras, the depth
# of every pixel, which pixel of view 2 shows the surface point behind each pixel of view 1, and
# whether that point is visible there at all. Real datasets give part of this (COLMAP poses and a
# few thousand matched points, or depth maps from a multi-view stereo method); a synthetic scene
# gives all of it, to floating-point precision, and lets us change one thing at a time — the
# angle between the cameras, the focal length, the lighting, the symmetry of the scene.
#
# The study renders ShapeNet objects in Blender (its sec. 3.3 and appendix A). Neither is
# available on the machines this book is built on, so we build the same dataset from scratch:
#
# * a **ray caster** (trimesh meshes, Intel Embree through `embreex`): RGB with Lambertian
#   shading, procedural textures and cast shadows, plus depth, normals and object ids;
# * **procedural assets** standing in for ShapeNet's categories: ten *unique* ones with a
#   distinctive, asymmetric shape and texture, five *symmetric* surfaces of revolution;
# * the study's **camera configurations, focal lengths, lighting variants, repetition scenes and
#   splits**;
# * **ground truth** for both directions of every pair, and **loaders** that bring real datasets
#   (COLMAP models, Middlebury, DTU) into the same pair format.

# %% tags=["parameters"]
SCALE = "ci"                       # "ci": a handful of pairs per split; "full": the study's counts
SEED = 0
SHARED_DATA = "../../shared/data"  # small real datasets (Middlebury temple, a COLMAP model)
DATA_ROOT = None                   # a folder written by data_scripts/make_synthetic.py (None: render)

# %%
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from helpers.data.synthetic import assets
from helpers.data.synthetic import render
from helpers.data.synthetic import scenes
from helpers.data import (ANGLE_BINS, load_colmap, load_middlebury, pair_angle_histogram,
                              patch_correspondences, synthetic_split)
from helpers import geometry
from helpers.data.pairs import dense_correspondences

RES = 160  # gallery resolution (px)


def show_row(images, titles, size=2.3, per_row=4):
    """A gallery, at most ``per_row`` images across, so thumbnails stay legible in the column."""
    cols = min(per_row, len(images))
    rows = -(-len(images) // cols)
    size = max(size, 2.3)
    fig, axs = plt.subplots(rows, cols, figsize=(size * cols, size * 1.05 * rows), squeeze=False)
    for ax in axs.flat:
        ax.axis("off")
    for ax, im, t in zip(axs.flat, images, titles):
        ax.imshow(im)
        ax.set_title(t, fontsize=9)
    plt.tight_layout()
    plt.show()

# %% [markdown]
# ## 2.1 A ray caster in a page
#
# A camera with intrinsics $\mathbf K$ and pose $[\mathbf R\mid\mathbf t]$ (camera-from-world,
# OpenCV axes, as in chapter 1) sees, through the centre of pixel $(x, y)$, the ray
#
# $$\mathbf X(s) = \mathbf C + s\,\mathbf R^\top\mathbf K^{-1}(x, y, 1)^\top,\qquad
# \mathbf C = -\mathbf R^\top\mathbf t .$$
#
# Because the direction's third camera coordinate is 1, the ray parameter $s$ of the first hit *is*
# the z-depth of the surface point: exactly the depth that lifts a pixel back to 3D,
# $\mathbf X = \mathbf R^\top(s\,\mathbf K^{-1}\tilde{\mathbf x} - \mathbf t)$. Embree finds the
# first triangle on each ray (about 10 ms for 224 x 224 rays on one core) and returns the
# barycentric coordinates of the hit, with which we interpolate the vertex normals (smooth
# shading) and the point in the object's own frame, where its texture lives. The colour is
# Lambertian,
#
# $$\mathbf c = \boldsymbol\rho(\mathbf p)\odot\Big(\mathbf a + \sum_k \mathbf l_k\,
# \max(0, \mathbf n^\top\boldsymbol\omega_k)\,v_k\Big),$$
#
# with albedo $\boldsymbol\rho$, ambient light $\mathbf a$, and for each directional light of
# colour $\mathbf l_k$ and direction $\boldsymbol\omega_k$ a visibility $v_k\in\{0,1\}$ from a
# *shadow ray* cast from the surface point towards the light. Everything the renderer knows
# comes out with the image:

# %%
spec, (T1, _), light_az = scenes.pair_cameras("chair", 0, "small", SEED)
scene, K224 = scenes.build_scene(spec), scenes.intrinsics(35, 224, 224)
t0 = time.perf_counter()
for _ in range(5):
    render.render_view(scene, K224, T1, 224, 224, render.lighting_preset("three_point", light_az))
print(f"one 224 x 224 view with shadows: {(time.perf_counter() - t0) / 5 * 1000:.0f} ms "
      f"({scene.num_faces} triangles)")

# %%
pair = scenes.render_pair("chair", 0, "small", 35, RES, seed=SEED)
fig, axs = plt.subplots(1, 4, figsize=(11, 2.9))
axs[0].imshow(pair.images[0]); axs[0].set_title("RGB")
d = np.where(np.isfinite(pair.depth[0]), pair.depth[0], np.nan)
im = axs[1].imshow(d, cmap="viridis"); axs[1].set_title("z-depth"); plt.colorbar(im, ax=axs[1], fraction=0.046)
axs[2].imshow(0.5 + 0.5 * pair.normals[0].astype(float)); axs[2].set_title("normals (world)")
axs[3].imshow(pair.ids[0], cmap="tab10", vmin=0, vmax=9); axs[3].set_title("ids: 0 sky, 1 floor, 2 object")
for ax in axs:
    ax.axis("off")
plt.tight_layout(); plt.show()

# %% [markdown]
# ## 2.2 Objects: unique and symmetric categories
#
# The study picks two kinds of ShapeNet object. *Unique* ones (bag, bed, car, chair, ...) have a
# distinctive shape and texture, so every surface point looks different from every other: a
# correspondence is well defined by appearance. *Symmetric* ones (bottle, bowl, jar, vase,
# basket) are surfaces of revolution with a plain material: turn them about their axis and they
# look the same, so appearance alone cannot tell which point is which. Our stand-ins are built
# from trimesh primitives; a seed draws the proportions, colours, patterns and optional parts of
# each instance. A real mesh (a ShapeNet `model_normalized.obj`) can replace any of them through
# `helpers.data.synthetic.assets.load_mesh_asset`.

# %%
for group in (assets.UNIQUE[:5], assets.UNIQUE[5:], assets.SYMMETRIC):
    ims = [scenes.render_pair(c, 0, "small", 40, RES, seed=SEED).images[0] for c in group]
    show_row(ims, group)

# %% [markdown]
# Instances of one category differ (four chairs, seeds of the training split):

# %%
show_row([scenes.render_pair("chair", i, "small", 40, RES, seed=SEED).images[0] for i in range(4)],
         [f"chair {i}" for i in range(4)])

# %% [markdown]
# ## 2.3 Camera configurations
#
# The difficulty of a pair depends most on how far apart the cameras are. Following the study, a
# pair is in one of four configurations, named by the angle between the two optical axes:
#
# | configuration | camera 2 |
# |---|---|
# | stereo | camera 1 moved along its own x axis: parallel image planes, horizontal baseline, 0° |
# | small | 10–25° |
# | medium | 45–75° |
# | large | 90–120° |
#
# Camera 1 looks at the object from 3.6–4.4 object radii away, 10–40° above the floor; camera 2
# is rotated about the object by the configuration's angle (staying 5–75° above the floor), to the
# left or to the right with equal probability: a model that has not read the images cannot know
# which way the camera turned, so no single relative rotation is a good blind guess. Five pairs are
# drawn per scene and configuration (at full scale).

# %%
ims, titles = [], []
for config in scenes.CONFIGS:
    p = scenes.render_pair("car", 1, config, 35, RES, seed=SEED)
    ims += [p.images[0], p.images[1]]
    titles += [f"{config}: view 1", f"view 2 ({p.meta['angle_deg']:.0f}°)"]
show_row(ims[:4], titles[:4]); show_row(ims[4:], titles[4:])

# %% [markdown]
# Triplets add a third camera. The reference (view 0, in the middle column below) sits in the
# *middle* of the arc, at its *left* end or at its *right* end; the arc spans 10–25°, 45–75° or
# 90–140° (`scenes.TRIPLET_CONFIGS`: the large arc reaches further than the large pair bin, 90–120°,
# as in the study). Chapter 4 uses them to test whether a probe's two-view geometry is consistent across
# the three pairs of a triplet.

# %%
for position in scenes.TRIPLET_POSITIONS:
    t = scenes.render_triplet("bench", 0, "medium", position, 35, 120, seed=SEED)
    a1, a2 = t.meta["angles_deg"]
    show_row([t.images[1], t.images[0], t.images[2]],
             [f"view 1 ({a1:.0f}° from ref)", f"reference, {position}", f"view 2 ({a2:.0f}° from ref)"], size=2.0)

# %% [markdown]
# ## 2.4 Focal length
#
# The focal length in millimetres on a 36 mm wide sensor sets the focal length in pixels,
# $f_x = f_{mm}/36\cdot W$. The study renders 24, 35, 40, 50, 70, 85 and 100 mm from the same
# distance, so a longer lens *zooms in*: the object fills more of the image and perspective
# flattens (the epipolar lines of a long-lens pair are nearly parallel).

# %%
spec, (T1, _), light_az = scenes.pair_cameras("airplane", 0, "small", SEED)
ims = [scenes.render_views(spec, [T1], f, 120, "three_point", light_az)[0][0] for f in scenes.FOCALS_MM]
show_row(ims, [f"{f} mm" for f in scenes.FOCALS_MM], size=1.7)

# %% [markdown]
# ## 2.5 Lighting
#
# Lights are fixed in the world, so a scene is photometrically consistent from every view —
# unless we decide otherwise. The standard setup is the three-point studio light: a key light
# that casts the shadows, a weaker fill from the other side and a rim light from behind. The
# study's robustness experiment (its appendix, "Lighting and color variations") replaces it by a
# darker, brighter or top-lit version, or by coloured light (neon, rainbow, warm), either in both
# views or in one view only — the second breaks the assumption, behind every matcher, that a
# surface point looks the same in both images.

# %%
spec, (T1, T2), light_az = scenes.pair_cameras("mug", 0, "medium", SEED)
ims = [scenes.render_views(spec, [T1], 40, 120, name, light_az)[0][0] for name in render.LIGHTINGS]
show_row(ims, list(render.LIGHTINGS), size=1.7)
one = scenes.render_pair("mug", 0, "medium", 40, 120, ("three_point", "neon"), seed=SEED)
show_row(list(one.images), ["view 1: three_point", "view 2: neon (one view only)"], size=2.2)

# %% [markdown]
# ## 2.6 Repetition and symmetry
#
# The hardest scenes of the study's appendix place several copies of one symmetric object on a
# circle. With five copies, turning the whole scene by 72° about the vertical maps it onto
# itself. Under light from straight above (rotationally symmetric too) and on a plain floor,
# *nothing* distinguishes a camera from the same camera turned by 72°: the images are identical,
# and no method — classical or learned — can tell the two poses apart. A three-point light
# breaks the symmetry only through shading and the direction of the shadows. We check this by
# rendering both poses under both lights:

# %% tags=["nbval-check-output"]
rep = scenes.SceneSpec("vase", 0, copies=5, yaw_deg=10.0, floor_pattern="plain")
T_rep = geometry.look_at((4.6, 1.6, 2.4), rep.target)
a = np.radians(72)
Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
T_turned = np.concatenate([T_rep[:, :3] @ Rz.T, T_rep[:, 3:]], 1)   # the camera turned by 72 deg
rows = {}
for light in ("top", "three_point"):
    ims = scenes.render_views(rep, [T_rep, T_turned], 35, RES, light, 30.0)[0]
    rows[light] = ims
    diff = np.abs(ims[0].astype(int) - ims[1]).max()
    print(f"{light:12s} lighting: largest pixel difference between the two poses = {diff}")

# %%
show_row([rows["top"][0], rows["top"][1], rows["three_point"][0], rows["three_point"][1]],
         ["top light, pose A", "top light, pose A + 72°", "three-point, pose A", "three-point, A + 72°"])

# %% [markdown]
# The `repetition` split renders such scenes (five copies of each symmetric category) under both
# lights, "ambiguous" and "ambiguous + shadow" in the study's words.
#
# ## 2.7 Ground truth: correspondences, visibility, F
#
# For pixel $\mathbf x_1$ of view 1 with depth $z_1$ the surface point is
# $\mathbf X = \mathbf R_1^\top(z_1\mathbf K_1^{-1}\tilde{\mathbf x}_1 - \mathbf t_1)$, and its
# image in view 2 is $\tilde{\mathbf x}_2 \sim \mathbf K_2(\mathbf R_2\mathbf X + \mathbf t_2)$.
# That is a *correspondence* only if view 2 actually sees $\mathbf X$: the point must land inside
# the image, in front of the camera, and nothing may be in front of it. The last condition is a
# depth test: the point's depth in view 2, $z_2$, must not exceed view 2's rendered depth at
# that pixel (by more than 1%). Points that fail it are *occluded*; they are left out of the
# correspondences, and they are exactly where a model has to guess instead of match. (A point
# whose surface faces away from camera 2 is dropped as well: the renderer's normals make that
# test free.)
#
# Below, a repetition scene at a medium angle: green lines join a sample of correspondences,
# red marks view-1 pixels whose point is hidden in view 2.

# %% tags=["nbval-check-output"]
occ_pair = scenes.render_pair("jar", 0, "medium", 35, RES, seed=2, copies=5)
K, T, D = occ_pair.K, occ_pair.extrinsics, occ_pair.depth
pts1, pts2, occluded = dense_correspondences(D[0], K[0], T[0], D[1], K[1], T[1],
                                             normals1=occ_pair.normals[0].astype(float), return_occluded=True)
print(f"view-1 pixels on a surface: {np.isfinite(D[0]).sum()}, visible in view 2: {len(pts1)}, "
      f"occluded in view 2: {len(occluded)}")

# %%
def draw_matches(sample, occluded=None, n=40, seed=0):
    H, W = sample.images.shape[1:3]
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ax.imshow(np.concatenate([sample.images[0], sample.images[1]], 1))
    if occluded is not None:
        ax.scatter(occluded[:, 0], occluded[:, 1], s=1, c="red", alpha=0.35, label="occluded in view 2")
    obj = sample.ids[0][sample.pts1[:, 1].astype(int), sample.pts1[:, 0].astype(int)] >= 2
    idx = np.random.default_rng(seed).choice(np.nonzero(obj)[0], n, replace=False)
    for i in idx:
        (x1, y1), (x2, y2) = sample.pts1[i], sample.pts2[i]
        ax.plot([x1, x2 + W], [y1, y2], "-", color="lime", lw=0.7)
        ax.plot([x1, x2 + W], [y1, y2], "o", color="lime", ms=2)
    ax.set_axis_off()
    ax.legend(loc="lower left", fontsize=9)
    plt.show()


draw_matches(occ_pair, occluded)

# %% [markdown]
# The fundamental matrix follows from the cameras (chapter 1):
# $\mathbf F = \mathbf K_2^{-\top}[\mathbf t]_\times\mathbf R\,\mathbf K_1^{-1}$ with the relative
# pose $\mathbf R = \mathbf R_2\mathbf R_1^\top$, $\mathbf t = \mathbf t_2 - \mathbf R\mathbf t_1$,
# and $\mathbf x_2^\top\mathbf F\mathbf x_1 = 0$ for every correspondence. For the reverse
# direction (view 2 to view 1) $\mathbf F_{21} = \mathbf F^\top$, and the correspondences are
# computed afresh from view 2's own pixels and depth. If the renderer, the depth convention and
# the pixel-centre convention all agree, the Sampson distance of the ground-truth
# correspondences under the ground-truth F is zero up to float32 rounding:

# %% tags=["nbval-check-output"]
errors = {}
for name, s in (("view 1 -> 2", occ_pair), ("view 2 -> 1", occ_pair.swapped())):
    errors[name] = s.sampson()
    print(f"{name}: {len(errors[name])} correspondences, all Sampson distances < 1e-3 px: "
          f"{bool(errors[name].max() < 1e-3)}")

# %% [markdown]
# (The exact values depend on the CPU's floating-point path, so they are printed apart:)

# %%
for name, e in errors.items():
    print(f"{name}: Sampson distance median {np.median(e):.1e} px, max {e.max():.1e} px")

# %% [markdown]
# The transformer models of the next chapters do not see pixels but *patches* (8 px for
# the organism at 96 px, 14 for VGGT, 16 for DUSt3R). Chapters 5–7 therefore need correspondences at the
# patch level: `patch_correspondences(sample, patch_size)` is a boolean matrix whose entry
# $(i, j)$ says that patch $i$ of view 1 contains a point whose match falls in patch $j$ of view 2.
# One source patch usually maps to a few target patches, because its pixels spread over the
# discretisation of view 2 — and to many when it straddles a depth discontinuity (an object's
# edge in front of the far floor), whose two sides move apart in the other view:

# %% tags=["nbval-check-output"]
ps = 16
P = patch_correspondences(occ_pair, ps)
g = RES // ps
fanout = P.sum(1)[P.any(1)]
print(f"patch grid {g} x {g}: {P.any(1).sum()} of {g * g} view-1 patches have a visible match; "
      f"target patches per source patch: median {np.median(fanout):.0f}, max {fanout.max()}")

# %%
on_object = np.nonzero(P.any(1) & (occ_pair.ids[0][ps // 2::ps, ps // 2::ps].ravel() >= 2))[0]
src = int(on_object[np.argsort(P.sum(1)[on_object], kind="stable")[len(on_object) // 2]])  # a typical one
fig, axs = plt.subplots(1, 2, figsize=(6, 3))
for ax, im, cells, col in ((axs[0], occ_pair.images[0], [src], "yellow"),
                           (axs[1], occ_pair.images[1], np.nonzero(P[src])[0], "lime")):
    ax.imshow(im)
    for c in cells:
        r, q = divmod(int(c), g)
        ax.add_patch(plt.Rectangle((q * ps - 0.5, r * ps - 0.5), ps, ps, fill=False, ec=col, lw=1.5))
    ax.axis("off")
axs[0].set_title("a patch of view 1"); axs[1].set_title("its patches in view 2")
plt.tight_layout(); plt.show()

# %% [markdown]
# ## 2.8 The splits
#
# The study's splits (appendix A): 15 training, 2 validation and 2 test instances of each of the
# 10 unique categories for the probing experiments; a *small* test split (5 instances, one each of
# bed, cap, car, chair and jar) and a *large* one (40 instances) for the later chapters; the
# symmetric objects alone; and the repetition scenes. Our objects are generated, so every split
# gets instances of its own (`scenes.SPLIT_INSTANCES`): no evaluation split shares a scene with the
# training split (which the organism trains on, symmetric categories included), with the
# validation split (which chooses checkpoints and stops probes early) or with another evaluation
# split; a test checks it. Each scene is rendered
# in the four configurations, five pairs each, with a focal length drawn from the seven above.
# At `SCALE="ci"` every split keeps one instance per category and one pair per configuration, at
# 112 px (a size both the 8 px and the 14 px patches divide), so that the whole book runs on a
# laptop; `"full"` is the study's size (224 px by default; `resolution` sets any size).

# %% tags=["nbval-check-output"]
print(f"{'split':12s} {'ci pairs':>9s} {'full pairs':>11s}")
for sp in scenes.SPLITS:
    print(f"{sp:12s} {len(scenes.split_specs(sp, 'ci')):9d} {len(scenes.split_specs(sp, 'full')):11d}")

# %%
t0 = time.perf_counter()
test = synthetic_split("test", SCALE, root=DATA_ROOT, seed=SEED)
print(f"rendered the {SCALE} test split: {len(test)} pairs of {test[0].images.shape[1]} px "
      f"in {time.perf_counter() - t0:.1f} s")

# %% [markdown]
# The angles between the cameras of a split come from the camera sampling alone, so we can
# count them without rendering. The four configurations show up as four clusters (stereo at
# 0°):

# %% tags=["nbval-check-output"]
angles = np.concatenate([scenes.split_angles(sp, SCALE, SEED) for sp in ("train", "val", "test")])
print("pairs per angle bin (upper edge, deg):",
      dict(zip(ANGLE_BINS, pair_angle_histogram(angles[angles > 0]).tolist())), "+ stereo:", int((angles == 0).sum()))

# %%
fig, ax = plt.subplots(figsize=(6, 2.6))
ax.hist(angles, bins=np.arange(0, 126, 3), color="tab:blue")
ax.set_xlabel("angle between the optical axes (deg)"); ax.set_ylabel("pairs")
ax.set_title(f"synthetic train + val + test, scale {SCALE}")
plt.tight_layout(); plt.show()

# %% [markdown]
# ## 2.9 Real data in the same format
#
# Real datasets come with less ground truth. The study uses three: **DTU** (object-centric, 49
# fixed camera positions; dense correspondences from MVSNet depth maps), **ETH3D** (high-res,
# indoor and outdoor; poses and sparse correspondences from its COLMAP calibration) and
# **MipNeRF360** (unbounded scenes reconstructed with COLMAP). Since DTU and MipNeRF360 have many
# images per scene, the study bins all pairs by their angle (bins up to 15°, 30°, ..., 120°) and
# samples 75 (DTU) or 100 (MipNeRF360) pairs per bin and scene; ETH3D keeps all pairs.
# `helpers.data` loads a COLMAP model (`load_colmap`), a Middlebury `_par.txt` set
# (`load_middlebury`) and a DTU scan (`load_dtu`) into the same `PairSample`; the
# `data_scripts/convert_{dtu,eth3d,mipnerf360}.py` programs convert a downloaded dataset (their
# `--help` says what to download). Two small real sets sit next to the repository: the
# Middlebury *templeSparseRing* (16 views on a ring) and a 4-image COLMAP model.

# %% tags=["nbval-check-output"]
shared = Path(SHARED_DATA)
temple_dir, colmap_dir = shared / "middlebury_temple_sparse_ring", shared / "colmap_maupertuis/reconstruction"
HAVE_REAL = temple_dir.is_dir() and colmap_dir.is_dir()
if not HAVE_REAL:
    print(f"{shared} is absent: this section needs the Middlebury templeSparseRing "
          "(vision.middlebury.edu/mview/data, templeSparseRing.zip) and a COLMAP text model; "
          "put them under SHARED_DATA or set the parameter. Skipping the real-data part.")
else:
    temple = load_middlebury(temple_dir)
    pairs = temple.sample_pairs()                       # every pair up to 120 deg
    t_angles = [temple.pair(i, j, load_images=False).angle_deg for i, j in pairs]
    print(f"temple: {len(temple)} views, {len(pairs)} pairs up to 120 deg; per bin:",
          dict(zip(ANGLE_BINS, pair_angle_histogram(t_angles).tolist())))
    maup = load_colmap(colmap_dir)
    for i, j in maup.sample_pairs():
        p = maup.pair(i, j)
        print(f"COLMAP {p.meta['names'][0]}-{p.meta['names'][1]}: {p.meta['angle_deg']:5.1f} deg, "
              f"{len(p.pts1)} shared points, median Sampson {np.median(p.sampson()):.2f} px")

# %% [markdown]
# Real ground truth is not exact: the COLMAP model's own points sit 0.2–0.3 px from their epipolar
# lines (reprojection noise of the reconstruction), against 1e-5 px for the rendered pairs. The
# temple's angle histogram, with only 16 views, is far from uniform — which is why the study
# samples per bin.

# %%
if HAVE_REAL:
    fig, axs = plt.subplots(1, 2, figsize=(10, 2.8))
    axs[0].hist(t_angles, bins=np.arange(0, 126, 7.5), color="tab:orange")
    axs[0].set_title("Middlebury temple: all pairs"); axs[0].set_xlabel("angle (deg)")
    i, j = min(pairs, key=lambda ij: abs(temple.pair(*ij, load_images=False).angle_deg - 45))
    tp = temple.pair(i, j)
    xs = np.array([[200.0, 150.0], [320.0, 240.0], [420.0, 330.0]])
    lines = np.c_[xs, np.ones(3)] @ tp.F.T.astype(float)       # epipolar lines in view 2
    axs[1].imshow(np.concatenate([tp.images[0], tp.images[1]], 1))
    W = tp.images.shape[2]
    for (x, y), (a, b, c), col in zip(xs, lines, ("red", "lime", "cyan")):
        axs[1].plot(x, y, "o", color=col)
        u = np.array([0, W - 1.0])
        axs[1].plot(u + W, -(a * u + c) / b, color=col, lw=1)
    axs[1].set_xlim(0, 2 * W); axs[1].set_ylim(tp.images.shape[1], 0); axs[1].axis("off")
    axs[1].set_title(f"GT epipolar lines, {tp.meta['angle_deg']:.0f}° pair")
    plt.tight_layout(); plt.show()

# %% [markdown]
# ## Where this dataset differs from the study's
#
# * **Assets**: procedural meshes, not ShapeNet models, rendered by our ray caster, not Blender
#   (no global illumination, no anti-aliasing). `scenes.use_shapenet(root)` renders real
#   ShapeNetCore meshes through the same pipeline for a user who has them.
# * **Categories**: the study lists bag, basket, bathtub, bed, bench, bottle, bowl, cap, car,
#   chair, earphone and jar, and uses 10 unique ones for probing without naming all of them; ours
#   are airplane, bag, bathtub, bed, bench, cap, car, chair, earphone and mug, and the symmetric
#   basket, bottle, bowl, jar and vase. Like the study, the small test split includes the jar.
# * **The small and large test splits**: "5 instances from 5 categories" is read as one held-out
#   instance of each of bed, cap, car, chair and jar; the study's large split pools its validation
#   and test instances, ours takes 4 further held-out instances per category, since our validation
#   split is used for model selection.
# * **Triplet spans** are the angle between the outermost cameras of the arc; the study does not
#   say which angle its 10–25°, 45–75° and 90–140° refer to.
# * **Floor**: our objects stand on a textured floor disc, which receives their shadows (the
#   study's renders show shadows too) and carries correspondences of its own; `ids` tells floor
#   (1) from object (2 and up) pixels for experiments that want object points only.
#
# ## Summary and exercises
#
# We now have pairs with complete, exact ground truth in any configuration, focal length,
# lighting and degree of symmetry, at any resolution, in seconds; and real pairs in the same
# format. `synthetic_split(split, SCALE)` is what the following chapters call.
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (stereo F).** For a `stereo` pair (same $\mathbf K$, same $\mathbf R$, camera 2
# moved along camera 1's x axis) most entries of $\mathbf F$ are zero. Which ones are *not*?
# Give the list of `(row, column)` indices (0-based) of the non-zero entries, reasoning from
# $\mathbf F = \mathbf K^{-\top}[\mathbf t]_\times\mathbf R\mathbf K^{-1}$ with
# $\mathbf R = \mathbf I$, $\mathbf t \propto (1, 0, 0)$. What does that say about the epipolar
# line of a pixel $(x, y)$?

# %%
from helpers.exercises import check

stereo = scenes.render_pair("bed", 0, "stereo", 50, 112, seed=SEED)
answer = None   # e.g. [(0, 1), (2, 2)]

# %%
nonzero = {(int(i), int(j)) for i, j in np.argwhere(np.abs(stereo.F) > 1e-4 * np.abs(stereo.F).max())}
check("Exercise 1", answer, test=lambda a: {tuple(x) for x in a} == nonzero or "not right yet",
      hint="[t]x for t = (1, 0, 0) has two non-zero entries; K^-T and K^-1 leave them in place")

# %% tags=["hide-cell"]
answer = [(1, 2), (2, 1)]   # F ~ [[0, 0, 0], [0, 0, -1], [0, 1, 0]]: x2^T F x1 = y1 - y2, so y2 = y1
assert check("Exercise 1", answer, test=lambda a: {tuple(x) for x in a} == nonzero or "not right yet")
print(np.round(stereo.F / np.abs(stereo.F).max(), 3) + 0.0)

# %% [markdown]
# **Exercise 2 (the depth-test tolerance).** `dense_correspondences` keeps a point when its depth
# in view 2 is at most `(1 + rel_tol)` times view 2's rendered depth at the nearest pixel, with
# `rel_tol=0.01`. How many correspondences of the repetition pair `occ_pair` of section 2.7 are
# lost with `rel_tol=0`? (Where are they? On surfaces seen at grazing angles, where the nearest
# pixel's depth is slightly in front of the point.)

# %%
answer = None   # an integer

# %%
def _lost(tol):
    return len(pts1) - len(dense_correspondences(D[0], K[0], T[0], D[1], K[1], T[1],
                                                 normals1=occ_pair.normals[0].astype(float), rel_tol=tol)[0])


check("Exercise 2", answer, _lost(0.0), rtol=0, atol=0.5, hint="call dense_correspondences with rel_tol=0")

# %% tags=["hide-cell"]
answer = len(pts1) - len(dense_correspondences(D[0], K[0], T[0], D[1], K[1], T[1],
                                               normals1=occ_pair.normals[0].astype(float), rel_tol=0.0)[0])
assert check("Exercise 2", answer, _lost(0.0), rtol=0, atol=0.5)

# %% [markdown]
# **Exercise 3 (four copies).** Build the repetition scene of section 2.6 with `copies=4` and
# render it under top light from `T_rep` and from `T_rep` turned by 90° about the vertical. What is the
# largest pixel difference between the two images? (And why is the floor a 60-sided polygon?)

# %%
answer = None   # an integer

# %%
def _turned_difference(copies, deg):
    spec4 = scenes.SceneSpec("vase", 0, copies=copies, yaw_deg=10.0, floor_pattern="plain")
    c, s_ = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    Rz = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    T_b = np.concatenate([T_rep[:, :3] @ Rz.T, T_rep[:, 3:]], 1)
    ims = scenes.render_views(spec4, [T_rep, T_b], 35, 96, "top", 30.0)[0].astype(int)
    return int(np.abs(ims[0] - ims[1]).max())


check("Exercise 3", answer, _turned_difference(4, 90), rtol=0, atol=0.5,
      hint="scenes.render_views(scenes.SceneSpec('vase', 0, copies=4, ...), [T_rep, T_b], 35, 96, 'top', 30.0)")

# %% tags=["hide-cell"]
answer = _turned_difference(4, 90)   # 0: a quarter turn maps the scene onto itself; 60 = 3 * 4 * 5
assert check("Exercise 3", answer, _turned_difference(4, 90), rtol=0, atol=0.5)
print("a 45 deg turn instead:", _turned_difference(4, 45))
