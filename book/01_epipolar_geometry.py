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
# # 1. Epipolar geometry
#
# Every experiment in this book asks one question of a transformer: does it know the *epipolar
# geometry* of the two views it is given? This chapter builds that yardstick from scratch. We
# project a small 3D scene into two cameras, derive the essential and fundamental matrices, see
# why a fundamental matrix has rank 2, compare the algebraic error with the Sampson distance the
# study reports (its section 3.1), and estimate $F$ from matches with the normalised 8-point
# algorithm and RANSAC, first on synthetic matches with known noise and outliers, then on SIFT
# matches of two real image pairs with calibrated cameras. Finally we go back from $\mathbf F$ to
# cameras and points: the relative pose hidden in $\mathbf E$, triangulation, the 7-point solver,
# the planar scenes where $\mathbf F$ is not determined, rectification and bundle adjustment.
#
# The code the chapter teaches lives in `helpers.geometry` (torch, batched, tested against
# OpenCV in `tests/test_geometry.py`); the classical baseline that later chapters compare the
# models against (SIFT + RANSAC, MAGSAC++) is `helpers.geometry.matching`. The equations follow Hartley
# & Zisserman, *Multiple View Geometry in Computer Vision* (2nd ed., "H&Z").

# %% tags=["parameters"]
SCALE = "ci"                      # "ci": the reduced scale the book is built at; "full": more trials
SEED = 0
SHARED_DATA = "../../shared/data"  # holds middlebury_temple_sparse_ring/ (optional)

# %%
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np
import torch

from helpers import geometry as G
from helpers.geometry import matching
from helpers.data.real import middlebury
from helpers.data.real import motorcycle
from helpers.exercises import check, essential_solution_index, triangulation_test
from helpers.viz.explorers import epipolar_explorer

torch.manual_seed(SEED)
torch.set_num_threads(1)
rng = np.random.default_rng(SEED)
TRIALS = {"ci": 24, "full": 200}[SCALE]          # random scenes per noise level / outlier ratio
W, H = 640, 480


def draw_lines(ax, lines, color, xlim=(-0.5, W - 0.5), ylim=(-0.5, H - 0.5), **kw):
    """Draw lines a x + b y + c = 0 across the box xlim x ylim (default: a W x H image whose pixel
    centres are at integers)."""
    for a, b, c in np.atleast_2d(lines):
        if abs(b) > abs(a):
            xs = np.array(xlim)
            ax.plot(xs, -(a * xs + c) / b, color=color, **kw)
        else:
            ys = np.array(ylim)
            ax.plot(-(b * ys + c) / a, ys, color=color, **kw)


def image_axes(ax, title, w=W, h=H):
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)  # y down, as in the image
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)

# %% [markdown]
# ## 1.1 A scene and two cameras
#
# A pinhole camera maps a 3D point $\mathbf X$ to the pixel $\mathbf x \sim \mathbf K[\mathbf R
# \mid \mathbf t]\mathbf X$ (H&Z eq. 6.8). $[\mathbf R\mid\mathbf t]$ is *camera-from-world*:
# $\mathbf x_{cam} = \mathbf R\mathbf X + \mathbf t$, with OpenCV axes (x right, y down, z
# forward). $\mathbf K$ holds the focal length in pixels and the principal point; the book
# derives it from a focal length in millimetres on a 36 mm wide sensor, as the study's synthetic
# data does: $f_x = f_y = f_{mm} / 36 \cdot W$, principal point at the image centre
# $((W-1)/2, (H-1)/2)$ because the centre of the top-left pixel is $(0, 0)$.
#
# Our scene: a wireframe cube, a sphere and a patch of floor, seen by two 35 mm cameras placed at
# azimuths 35° apart around it, both aimed at one point near the cube; the angle between their
# optical axes (printed under the figure) is a little smaller, because the cameras also differ in height.

# %%
def toy_scene(rng):
    t = np.linspace(-0.5, 0.5, 15)
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (0, 1)])
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if np.abs(corners[i] - corners[j]).sum() == 1]
    cube = np.concatenate([corners[i] + (t[:, None] + 0.5) * (corners[j] - corners[i]) for i, j in edges])
    u = rng.normal(size=(250, 3))
    sphere = 0.35 * u / np.linalg.norm(u, axis=1, keepdims=True) + [1.1, 0.4, 0.35]
    gx, gy = np.meshgrid(np.linspace(-1.5, 1.5, 13), np.linspace(-1.5, 1.5, 13))
    floor = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    X = np.concatenate([cube - [0.3, 0, 0], sphere, floor])
    part = np.repeat([0, 1, 2], [len(cube), len(sphere), len(floor)])
    return X, part


X, part = toy_scene(rng)
K = G.intrinsics_from_focal(35.0, W, H)
target = np.array([0.2, 0.1, 0.35])
eye1 = 5.0 * np.array([np.cos(np.radians(-100)), np.sin(np.radians(-100)), 0.45])
eye2 = 5.0 * np.array([np.cos(np.radians(-65)), np.sin(np.radians(-65)), 0.55])
T1, T2 = G.look_at(eye1, target), G.look_at(eye2, target)   # (3, 4) camera-from-world, z up
x1, z1 = G.project(K, T1, X, return_depth=True)
x2, z2 = G.project(K, T2, X, return_depth=True)

fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
colors = np.array(["tab:blue", "tab:orange", "0.6"])[part]
axes[0].scatter(X[:, 0], X[:, 1], s=3, c=colors)
for eye, name in ((eye1, "camera 1"), (eye2, "camera 2")):
    axes[0].plot(*eye[:2], "k^")
    axes[0].annotate(name, eye[:2], textcoords="offset points", xytext=(5, -10))
    axes[0].plot(*np.stack([eye[:2], target[:2]]).T, "k:", lw=0.8)
axes[0].set_aspect("equal")
axes[0].set_title("the scene from above (world x, y)", fontsize=10)
for ax, x, z, name in ((axes[1], x1, z1, "view 1"), (axes[2], x2, z2, "view 2")):
    ax.scatter(x[:, 0], x[:, 1], s=3, c=colors)
    image_axes(ax, f"{name} (pixels)")
plt.tight_layout()
plt.show()
print(f"K =\n{np.round(K, 1)}\nangle between the optical axes: {float(G.camera_angle_deg(T1, T2)):.1f} deg; "
      f"all points in front of both cameras: {bool((z1 > 0).all() and (z2 > 0).all())}")

# %% [markdown]
# ## 1.2 The epipolar constraint: E and F
#
# Put camera 1 at the origin. The relative pose $\mathbf x_{cam2} = \mathbf R\,\mathbf x_{cam1} +
# \mathbf t$ (`G.relative_pose`) moves camera-1 coordinates into camera 2. The ray through a pixel
# $\mathbf x_1$, the baseline $\mathbf t$ and the ray through its match $\mathbf x_2$ lie in one
# plane, the *epipolar plane*. Written with normalised coordinates $\hat{\mathbf x} = \mathbf
# K^{-1}\mathbf x$ this coplanarity is
#
# $$\hat{\mathbf x}_2^\top \mathbf E\, \hat{\mathbf x}_1 = 0,\qquad \mathbf E = [\mathbf t]_\times
# \mathbf R \quad\text{(H\&Z eq. 9.8)},$$
#
# where $[\mathbf t]_\times$ (`G.skew`) is the matrix of the cross product with $\mathbf t$.
# In pixels it becomes $\mathbf x_2^\top \mathbf F\,\mathbf x_1 = 0$ with the *fundamental
# matrix* $\mathbf F = \mathbf K_2^{-\top}\mathbf E\,\mathbf K_1^{-1}$ (H&Z eq. 9.12). In the
# book's convention $\mathbf F$ maps a point of view 1 to a line in view 2: $\boldsymbol\ell_2 =
# \mathbf F\mathbf x_1$ is the *epipolar line* on which the match must lie, and $\boldsymbol\ell_1
# = \mathbf F^\top\mathbf x_2$ the line in view 1. $\mathbf F$ is only defined up to scale;
# `G.normalize_fundamental` scales it to unit Frobenius norm with a fixed sign.

# %%
R, t = G.relative_pose(T1, T2)
E = G.essential_from_pose(R, t)
F = G.fundamental_from_cameras(K, T1, K, T2)   # = normalize(K^-T E K^-1)
alg = G.algebraic_error(x1, x2, F)

# %% [markdown]
# Every projected pair satisfies the constraint to rounding error, and the singular values of
# $\mathbf E$ are $(|\mathbf t|, |\mathbf t|, 0)$ (H&Z result 9.19):

# %% tags=["nbval-check-output"]
print(f"|t| = {np.linalg.norm(t):.4f}; singular values of E: {np.round(np.linalg.svd(E, compute_uv=False), 4)}")
print(f"max |x2^T F x1| over {len(X)} projected points: {np.abs(alg).max():.1e}")

# %% [markdown]
# Lines drawn from six points of view 1 pass exactly through their matches in view 2, and vice
# versa. All epipolar lines of a view meet in one point, the *epipole*: the image of the other
# camera's centre (here outside the image, to the side the other camera stands on).

# %%
pick = rng.choice(np.flatnonzero(part < 2), 6, replace=False)
e1, e2 = G.epipoles(F)                      # F e1 = 0, F^T e2 = 0
fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
palette = plt.cm.tab10(np.arange(6))
for ax, pts_here, pts_other, which, e, name in (
        (axes[0], x1, x2, 2, e1, "view 1: lines F^T x2 from view 2"),
        (axes[1], x2, x1, 1, e2, "view 2: lines F x1 from view 1")):
    ax.scatter(pts_here[:, 0], pts_here[:, 1], s=2, c="0.75")
    lines = G.epipolar_lines(pts_other[pick], F, which=which)
    for c, line, p in zip(palette, lines, pts_here[pick]):
        draw_lines(ax, line, c, lw=1)
        ax.plot(*p, "o", color=c, ms=6, mec="k")
    image_axes(ax, name)
plt.tight_layout()
plt.show()
print(f"epipole in view 1: ({e1[0] / e1[2]:.0f}, {e1[1] / e1[2]:.0f}) px, "
      f"in view 2: ({e2[0] / e2[2]:.0f}, {e2[1] / e2[2]:.0f}) px")

# %% [markdown]
# ## 1.3 Rank 2, the epipoles and the singular-value ratio
#
# $[\mathbf t]_\times$ has rank 2 ($[\mathbf t]_\times\mathbf t = 0$), so $\mathbf E$ and
# $\mathbf F$ have rank 2 as well: $\mathbf F\mathbf e_1 = 0$ for the epipole $\mathbf e_1$, and
# every line $\mathbf F^\top\mathbf x_2$ passes through it. An $\mathbf F$ estimated from noisy
# data (or read out of a network by a probe) generally has rank 3; then there is no common point
# and the lines of different points cross in different places. The fix used by every 8-point
# implementation is to replace $\hat{\mathbf F} = \mathbf U\operatorname{diag}(\sigma_1, \sigma_2,
# \sigma_3)\mathbf V^\top$ by $\mathbf U\operatorname{diag}(\sigma_1,\sigma_2, 0)\mathbf V^\top$, the
# closest rank-2 matrix in Frobenius norm (`G.rank2_projection`). The ratio $\sigma_3/\sigma_1$
# (`G.singular_value_ratio`) measures how far a matrix is from rank 2; the study calls values
# below $10^{-3}$ acceptable and tracks this ratio over the layers of the models (chapter 4).
#
# Below, a perturbed $\hat{\mathbf F}$ (10 % relative noise on every entry) and its rank-2
# projection, with the epipolar lines in view 2 of six points spread over view 1. The image is the
# grey box; the epipole lies far to its left. The 15 pairwise intersections of the lines (×)
# scatter for $\hat{\mathbf F}$ and collapse onto one point, the epipole, for its projection.

# %%
F_noisy = F * (1 + 0.1 * rng.normal(size=(3, 3)))
F_proj = G.rank2_projection(F_noisy)
spread = np.array([[x, y] for x in (40, 320, 600) for y in (40, 440)], float)   # 6 points in view 1


def intersections(lines):
    P = np.array([np.cross(a, b) for i, a in enumerate(lines) for b in lines[i + 1:]])
    return P[:, :2] / P[:, 2:]


fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
for ax, Fm, name in ((axes[0], F_noisy, "perturbed F (rank 3)"), (axes[1], F_proj, "rank-2 projection")):
    lines = G.epipolar_lines(spread, Fm, which=1)
    P = intersections(lines)
    box = (P[:, 0].min() - 400, W + 100, P[:, 1].min() - 400, max(P[:, 1].max(), H) + 400)
    for c, line in zip(palette, lines):
        draw_lines(ax, line, c, xlim=box[:2], ylim=box[2:], lw=1)
    ax.add_patch(plt.Rectangle((0, 0), W, H, color="0.85", zorder=0))
    ax.plot(P[:, 0], P[:, 1], "kx", ms=7)
    ax.set(xlim=box[:2], ylim=(box[3], box[2]), aspect="equal")
    ax.set_title(f"{name}\nstd of the 15 intersections: {P.std(0).max():.1f} px", fontsize=10)
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
for name, Fm in (("true F", F), ("perturbed F", F_noisy), ("its rank-2 projection", F_proj)):
    print(f"{name:22s} sigma3/sigma1 = {float(G.singular_value_ratio(Fm)):.1e}   "
          f"median Sampson on the scene = {np.median(G.sampson_distance(x1, x2, Fm, squared=False)):.2f} px")

# The ratio in pixel units depends on the units: K^T F K is F for coordinates in focal lengths
print(f"sigma3/sigma1 of the perturbed F for coordinates in focal lengths (K^T F K): "
      f"{float(G.singular_value_ratio(K.T @ F_noisy @ K)):.1e}")

# %% [markdown]
# The projection enforces the *structure* of a fundamental matrix, but it does not make a bad
# estimate good: the Sampson error of the projection is of the same order as that of the
# perturbed matrix. This is why the study reports both numbers. Note also how small
# $\sigma_3/\sigma_1$ is for a matrix that is visibly not rank 2: in pixel units the entries of
# $\mathbf F = \mathbf K_2^{-\top}\mathbf E\mathbf K_1^{-1}$ span several orders of magnitude
# (powers of the focal length), and so do its singular values; the same matrix written for
# coordinates in focal lengths ($\mathbf K^\top\mathbf F\mathbf K$) has a much larger ratio. A
# threshold on $\sigma_3/\sigma_1$ such as the study's $10^{-3}$ is therefore only meaningful for
# matrices in the same units and image sizes, which holds within each of its experiments.
#
# ## 1.4 Algebraic error vs Sampson distance
#
# How wrong is a match $(\mathbf x_1, \mathbf x_2)$ under an $\mathbf F$? The *algebraic error*
# $e_{alg} = \mathbf x_2^\top\mathbf F\mathbf x_1$ is zero for a perfect match, but it has no
# unit: multiply $\mathbf F$ by 10 and it grows tenfold; measure in half-resolution pixels and it
# changes again, differently for every point. What we would like is the *geometric* error: the
# smallest displacement of the two points that makes them satisfy the constraint exactly (H&Z
# sec. 12.5; OpenCV computes it, `cv2.correctMatches`). The *Sampson distance* is its first-order
# approximation (H&Z eq. 11.9) and needs no iteration; the study defines it as
#
# $$d_{Sampson} = \frac{(\mathbf x_2^\top\mathbf F\mathbf x_1)^2}{\|(\mathbf F\mathbf
# x_1)_{1:2}\|^2 + \|(\mathbf F^\top\mathbf x_2)_{1:2}\|^2}\quad[\text{px}^2].$$
#
# The denominator is the squared gradient of $e_{alg}$ with respect to the four pixel coordinates,
# so dividing by it turns "how far from zero" into "how many pixels away": the result does not
# change with the scale of $\mathbf F$ and is measured in (squared) pixels. The book reports its
# root.
#
# We test this on many random two-camera scenes (random cameras on a sphere looking at a unit
# cube, focal lengths 24-100 mm; `random_scenes` below, reused in the next sections): every point
# of view 2 is moved by 0 to 3 px in a random direction, and for each match we compute the
# algebraic error (with the unit-norm $\mathbf F$), the root Sampson distance and the exact
# geometric error.

# %%
def random_scenes(n_scenes, n_points, rng):
    """Projections (n_scenes, n_points, 2) of random points into random camera pairs, and their F."""
    f = rng.uniform(24, 100, (n_scenes, 2))
    Ks = G.intrinsics_from_focal(f, W, H)
    d = rng.normal(size=(n_scenes, 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    Ts = G.look_at(d * rng.uniform(3, 5, (n_scenes, 2, 1)) * f[..., None] / 40, np.zeros(3))
    Xs = rng.uniform(-0.5, 0.5, (n_scenes, n_points, 3))
    return (G.project(Ks[:, 0], Ts[:, 0], Xs), G.project(Ks[:, 1], Ts[:, 1], Xs),
            G.fundamental_from_cameras(Ks[:, 0], Ts[:, 0], Ks[:, 1], Ts[:, 1]))


s1, s2, Fs = random_scenes(12, 100, rng)
direction = rng.normal(size=s2.shape)
s2n = s2 + rng.uniform(0, 3, s2.shape[:2] + (1,)) * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
gold = np.zeros(s1.shape[:2])
for i in range(len(s1)):
    c1, c2 = cv2.correctMatches(Fs[i], s1[i:i + 1], s2n[i:i + 1])   # optimal correction (H&Z alg. 12.1)
    gold[i] = np.sqrt(((c1[0] - s1[i]) ** 2).sum(1) + ((c2[0] - s2n[i]) ** 2).sum(1))
samp = G.sampson_distance(s1, s2n, Fs, squared=False)                # (12, 100) in one call
alg = np.abs(G.algebraic_error(s1, s2n, Fs))

fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
scene_colour = np.repeat(np.arange(len(s1)), s1.shape[1])
axes[0].scatter(gold.ravel(), alg.ravel(), s=4, c=scene_colour, cmap="tab20")
axes[0].set(yscale="log", xlabel="geometric error (px)", ylabel="|x2^T F x1|  (F with unit norm)",
            title="algebraic error (colour = scene)")
axes[1].scatter(gold.ravel(), samp.ravel(), s=4, c=scene_colour, cmap="tab20")
axes[1].plot([0, gold.max()], [0, gold.max()], "k--", lw=0.8, label="y = x")
axes[1].set(xlabel="geometric error (px)", ylabel="root Sampson distance (px)",
            title="Sampson distance: the geometric error to first order")
axes[1].legend()
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
ratio = np.median(alg / gold, axis=1)
print(f"algebraic error per px of geometric error, median per scene: {ratio.min():.1e} to {ratio.max():.1e} "
      f"(a factor {ratio.max() / ratio.min():.0f} between scenes)")
print(f"root Sampson vs geometric error: correlation {np.corrcoef(gold.ravel(), samp.ravel())[0, 1]:.4f}, "
      f"max |difference| {np.abs(samp - gold).max():.1e} px")
print(f"F x 10: algebraic error x {np.median(np.abs(G.algebraic_error(s1, s2n, 10 * Fs)) / alg):.1f}, "
      f"Sampson x {np.median(G.sampson_distance(s1, s2n, 10 * Fs, squared=False) / samp):.1f}")

# %% [markdown]
# The same pixel error gives algebraic errors that differ by about an order of magnitude from one
# camera pair to the next (and, less, across one image), so an algebraic error cannot be compared
# between pairs or read in pixels; the Sampson distance lies on the diagonal. Why is it smaller
# than the shift we applied? Only the component of the shift *across* the epipolar line violates
# the constraint (a match may slide along its line), and the correction is shared between the two
# images. The study's "Sampson error below 1-2 pixels for well-calibrated systems" is about this
# root value.
#
# ## 1.5 The normalised 8-point algorithm
#
# Each match gives one linear equation in the nine entries of $\mathbf F$: writing $\mathbf x_1
# = (u_1, v_1, 1)$, $\mathbf x_2 = (u_2, v_2, 1)$,
#
# $$(u_2u_1,\ u_2v_1,\ u_2,\ v_2u_1,\ v_2v_1,\ v_2,\ u_1,\ v_1,\ 1)\cdot\mathbf f = 0
# \quad\text{(H\&Z eq. 11.3)}.$$
#
# Eight matches fix $\mathbf f$ up to scale; with more, $\mathbf f$ is the right singular vector of
# the stacked rows $\mathbf A$ with the smallest singular value (least squares with $|\mathbf f|
# = 1$), then projected to rank 2. In pixels the columns of $\mathbf A$ differ by five orders of
# magnitude ($u_2u_1\sim10^5$, the last column is 1), and noise in the big entries swamps the
# small ones. Hartley's remedy (1997, H&Z alg. 11.1): first move each image's points so that their
# centroid is the origin and their mean distance to it is $\sqrt2$ (similarities $\mathbf T_1$,
# $\mathbf T_2$), solve there, then undo it, $\mathbf F = \mathbf T_2^\top\hat{\mathbf F}\mathbf
# T_1$. `G.eight_point` does this batched over many point sets at once (and differentiably, which
# chapter 4's probes use); `normalize=False` skips the normalisation.
#
# We estimate $\mathbf F$ from 100 matches with Gaussian pixel noise on random scenes and measure the error as the median
# root Sampson distance of the *noise-free* matches under the estimate.

# %%
NOISE = [0.0, 0.25, 0.5, 1.0, 2.0, 4.0]
q1, q2, Fq = random_scenes(TRIALS, 100, rng)
err_8pt = {True: [], False: []}
for sigma in NOISE:
    n1 = q1 + rng.normal(0, sigma, q1.shape)
    n2 = q2 + rng.normal(0, sigma, q2.shape)
    for norm in (True, False):
        Fe = G.eight_point(n1, n2, normalize=norm)                         # one batched call
        err_8pt[norm].append(np.median(G.sampson_distance(q1, q2, Fe, squared=False), axis=1))
Fcv = np.stack([cv2.findFundamentalMat(a, b, cv2.FM_8POINT)[0] for a, b in zip(n1, n2)])

fig, ax = plt.subplots(figsize=(6, 3.8))
for norm, name in ((True, "normalised 8-point"), (False, "unnormalised 8-point")):
    e = np.array(err_8pt[norm])
    ax.plot(NOISE[1:], np.median(e, 1)[1:], "o-", label=name)
    ax.fill_between(NOISE[1:], np.quantile(e, 0.25, 1)[1:], np.quantile(e, 0.75, 1)[1:], alpha=0.2)
ax.set(xscale="log", yscale="log", xticks=NOISE[1:], xticklabels=[str(v) for v in NOISE[1:]],
       xlabel="pixel noise sigma (px)",
       ylabel="error of F: median Sampson of true matches (px)",
       title=f"8-point under noise ({TRIALS} scenes x 100 matches; median, quartiles)")
ax.xaxis.set_minor_locator(plt.NullLocator())
ax.legend()
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
print("noise (px)    " + "  ".join(f"{s:6.2f}" for s in NOISE))
for norm, name in ((True, "normalised  "), (False, "unnormalised")):
    print(f"{name}  " + "  ".join(f"{v:6.3f}" for v in np.median(np.array(err_8pt[norm]), 1)))
print(f"our normalised 8-point vs cv2.findFundamentalMat(FM_8POINT) at sigma = {NOISE[-1]} px: max "
      f"|difference| of the unit-norm F = {np.abs(G.normalize_fundamental(Fcv) - G.eight_point(n1, n2)).max():.1e}")

# %% [markdown]
# Without noise both variants are exact. With noise the unnormalised estimate is several times worse at every level: the normalisation
# is not a detail. OpenCV's `FM_8POINT` normalises too and gives the same matrix as ours (to the
# printed difference of the unit-norm matrices).
#
# ## 1.6 RANSAC: matching with outliers
#
# Real matchers return some matches that are simply wrong, and a single wrong match far from its
# epipolar line can ruin a least-squares fit. RANSAC (Fischler & Bolles 1981; H&Z alg. 4.4 and
# 11.4) repeats: draw a *minimal set* of 8 matches at random, fit $\mathbf F$ to them, count the
# matches whose Sampson distance is below a threshold (the *inliers*), and keep the $\mathbf F$
# with most inliers. If a fraction $w$ of the matches are inliers, a sample is all-inlier with
# probability $w^8$, so to find one with confidence $p$ one needs
#
# $$k = \frac{\log(1-p)}{\log(1-w^8)}\ \text{samples (H\&Z eq. 4.18)}.$$
#
# $w$ is unknown, so `G.ransac_fundamental` updates $k$ from the best inlier ratio found so far
# (the *adaptive* iteration count), and finally refits $\mathbf F$ with the 8-point algorithm on
# all inliers. The samples are drawn by a seeded generator, 64 at a time, and solved as one batch.

# %% tags=["nbval-check-output"]
for w in (0.9, 0.7, 0.5, 0.4, 0.3):
    print(f"inlier ratio {w:.1f}: {np.log(1 - 0.999) / np.log(1 - w ** 8):9.0f} samples for 99.9 % confidence")

# %% [markdown]
# We replace a growing fraction of 200 noisy matches (0.5 px noise) by random pairs of pixels and
# compare the plain 8-point on all matches, our RANSAC (Sampson threshold 1 px), and OpenCV's
# MAGSAC++ (`cv2.USAC_MAGSAC`, a modern robust estimator that weighs matches instead of a hard
# threshold).

# %%
OUTLIERS = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
n_ransac = max(TRIALS // 4, 4)
r1, r2, Fr = random_scenes(n_ransac, 200, rng)
res = {k: np.zeros((len(OUTLIERS), n_ransac)) for k in ("8-point", "RANSAC (ours)", "MAGSAC++ (OpenCV)")}
found = np.zeros((len(OUTLIERS), n_ransac, 3))   # recall, precision of our inliers, samples drawn
for i, ratio in enumerate(OUTLIERS):
    for j in range(n_ransac):
        a = r1[j] + rng.normal(0, 0.5, r1[j].shape)
        b = r2[j] + rng.normal(0, 0.5, r2[j].shape)
        bad = rng.random(len(a)) < ratio
        b[bad] = rng.uniform([0, 0], [W, H], (bad.sum(), 2))
        F8 = G.eight_point(a, b)
        Fo, inl, n_samples = G.ransac_fundamental(a, b, threshold=1.0, seed=SEED + j, return_iterations=True)
        Fm, _ = matching.estimate_fundamental(a, b, method="magsac", threshold=1.0, seed=SEED + j)
        for k, Fe in zip(res, (F8, Fo, Fm)):
            res[k][i, j] = np.median(G.sampson_distance(r1[j], r2[j], Fe, squared=False))
        found[i, j] = (inl & ~bad).sum() / (~bad).sum(), (inl & ~bad).sum() / max(inl.sum(), 1), n_samples

fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
for k, v in res.items():
    axes[0].plot(OUTLIERS, np.median(v, 1), "o-", label=k)
axes[0].set(yscale="log", xlabel="fraction of outliers", ylabel="median Sampson of true matches (px)",
            title=f"F under outliers ({n_ransac} scenes x 200 matches, 0.5 px noise)")
axes[0].legend()
axes[1].plot(OUTLIERS, found[..., 0].mean(1), "o-", label="recall: true matches kept")
axes[1].plot(OUTLIERS, found[..., 1].mean(1), "s-", label="precision: kept matches that are true")
axes[1].set(ylim=(0.0, 1.02), xlabel="fraction of outliers", title="inliers found by our RANSAC")
axes[1].legend()
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
print("outliers          " + "  ".join(f"{r:5.1f}" for r in OUTLIERS))
for k, v in res.items():
    print(f"{k:18s}" + "  ".join(f"{m:5.2f}" if m < 100 else f"{m:5.0f}" for m in np.median(v, 1)))
print(f"{'inlier recall':18s}" + "  ".join(f"{m:5.2f}" for m in found[..., 0].mean(1)))
print(f"{'samples drawn':18s}" + "  ".join(f"{m:5.0f}" for m in np.median(found[..., 2], 1)))

# %% [markdown]
# A few outliers are enough to make the plain 8-point estimate useless; RANSAC and MAGSAC++ stay
# near the noise level up to high outlier ratios. A 1 px threshold under 0.5 px noise keeps most
# but not all true matches (those whose noise happens to push them across the threshold). Where
# our RANSAC breaks down, look at the sample counts: the last row is the median number of samples
# it drew (in batches of 64, so never fewer than 64). It grows with the outlier ratio faster than
# the table above predicts from the true inlier ratio, because the ratio RANSAC can use is that of
# its best model so far, and a model fitted to 8 noisy matches has fewer inliers than the true F
# (LO-RANSAC, Chum et al. 2003, refits during the search for this reason). At the high outlier ratios
# it reaches the default cap `max_iters=2000`, and at 60 % it stops before it is likely to have
# drawn a clean sample. MAGSAC++ is allowed 10,000 iterations here and scores models by a
# likelihood over all residuals rather than an inlier count, which makes a slightly
# contaminated sample still useful. (Try `max_iters=20000`.)
#
# ## 1.7 Real pairs: SIFT + RANSAC against calibrated ground truth
#
# The classical pipeline on real photographs: SIFT keypoints matched with Lowe's ratio test
# (`matching.sift_matches`), then $\mathbf F$ from RANSAC. Both real pairs come with calibrated
# cameras, hence a ground-truth $\mathbf F$. Measuring the median Sampson distance of the RANSAC
# inliers under the *ground-truth* $\mathbf F$ tells us two things at once: whether the
# calibration is as good as claimed, and how good the matches are. Later chapters use this pipeline
# (`matching.estimate_fundamental`) as the classical baseline the models are compared with.
#
# **Motorcycle** (Middlebury 2014, shipped with scikit-image): a *rectified* stereo pair, so both
# cameras have the same orientation, the right one is shifted 193 mm along x, and every epipolar
# line is an image row. The right camera's principal point is shifted by `doffs` = 31 px, which
# changes $\mathbf K_2$ but not $\mathbf F$ (a shift along the rows maps rows to rows).

# %%
def real_pair_report(images, F_gt, name):
    p1, p2 = matching.sift_matches(images[0], images[1])
    rows = []
    for label, (Fe, inl) in (("RANSAC (ours)", G.ransac_fundamental(p1, p2, threshold=1.0, seed=SEED)),
                             ("RANSAC (OpenCV)", matching.estimate_fundamental(p1, p2, "ransac", 1.0)),
                             ("MAGSAC++ (OpenCV)", matching.estimate_fundamental(p1, p2, "magsac", 1.0))):
        rows.append((label, Fe, inl, np.median(G.sampson_distance(p1[inl], p2[inl], F_gt, squared=False)),
                     np.median(G.sampson_distance(p1[inl], p2[inl], Fe, squared=False))))
    print(f"{name}: {len(p1)} SIFT matches after the ratio test")
    for label, Fe, inl, med_gt, med_own in rows:
        print(f"  {label:18s} {inl.sum():4d} inliers; median Sampson under ground-truth F {med_gt:.3f} px, "
              f"under its own F {med_own:.3f} px")
    return p1, p2, rows[0][1], rows[0][2]


def show_pair(images, p1, p2, F_gt, F_est, inl, n=8, seed=0):
    idx = np.random.default_rng(seed).choice(np.flatnonzero(inl), n, replace=False)
    h, w = images.shape[1:3]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2 * h / w * 1.3))
    for ax, img, pts_other, pts_here, which, name in ((axes[0], images[0], p2, p1, 2, "view 1"),
                                                      (axes[1], images[1], p1, p2, 1, "view 2")):
        ax.imshow(img)
        for c, i in zip(plt.cm.tab10(np.arange(n)), idx):
            for Fm, style in ((F_gt, "-"), (F_est, "--")):
                draw_lines(ax, G.epipolar_lines(pts_other[i:i + 1], Fm, which=which), c,
                           (-0.5, w - 0.5), (-0.5, h - 0.5), ls=style, lw=1)
            ax.plot(*pts_here[i], "o", color=c, mec="w", ms=5)
        image_axes(ax, f"{name}: ground-truth (solid) and estimated (dashed) epipolar lines", w, h)
    plt.tight_layout()
    plt.show()


moto = motorcycle.load_motorcycle()

# %% tags=["nbval-check-output"]
print("ground-truth F (unit norm):\n", np.round(moto["F"], 4))
m1, m2, moto_F, moto_inl = real_pair_report(moto["images"], moto["F"], "motorcycle")

# %%
show_pair(moto["images"], m1, m2, moto["F"], moto_F, moto_inl, seed=SEED)

# %% [markdown]
# The ground-truth lines are rows and the RANSAC lines nearly coincide with them over the matched
# region. The inliers are within a fraction of a pixel of the ground-truth epipolar lines: the
# calibration and SIFT's sub-pixel localisation are both good to well under a pixel.
#
# Eight lines are a small sample. Click anywhere in the left image below: the point $\mathbf x$ is
# marked and its epipolar line $\mathbf F \mathbf x$ is drawn in the right image, for the ground-truth
# $\mathbf F$ (solid) and our RANSAC estimate (dashed); the text under the images gives how far the
# estimated line passes from the middle of the ground-truth one. Try points far from the matched
# region too, near the image corners.

# %%
epipolar_explorer(moto["images"][0], moto["images"][1], moto["F"], moto_F, labels=("ground truth", "RANSAC (ours)"),
                  title="Motorcycle: click a point in the left view", widget_id="epipolar-explorer-motorcycle",
                  embed_width=370)  # embedded at half resolution; the lines are computed at full

# %% [markdown]
# **Temple** (Middlebury multi-view, templeSparseRing; Seitz et al. 2006): 16 views on a ring
# around a plaster temple, each with $\mathbf P = \mathbf K[\mathbf R\mid\mathbf t]$ in the
# book's convention (`middlebury.read_middlebury_par`). This pair is *not* rectified: the
# epipolar lines converge.

# %%
TEMPLE = Path(SHARED_DATA) / "middlebury_temple_sparse_ring"
HAVE_TEMPLE = (TEMPLE / "templeSR_par.txt").is_file()
if not HAVE_TEMPLE:
    print(f"{TEMPLE} not found: the temple part of this section is skipped. To run it, "
          f"{middlebury.DOWNLOAD_HINT}, and set SHARED_DATA to the folder that holds it as "
          "middlebury_temple_sparse_ring/.")

# %% tags=["nbval-check-output"]
if HAVE_TEMPLE:
    temple = middlebury.load_middlebury_pair(TEMPLE, "templeSR0012.png", "templeSR0013.png")
    print(f"{temple['meta']['names']}: {temple['meta']['angle_deg']:.1f} deg between the optical axes")
    t1, t2, temple_F, temple_inl = real_pair_report(temple["images"], temple["F"], "temple 0012-0013")
    print("ground-truth epipoles (px): " + ", ".join(f"view {i + 1} ({e[0] / e[2]:.0f}, {e[1] / e[2]:.0f})"
                                                    for i, e in enumerate(G.epipoles(temple["F"]))))

# %%
if HAVE_TEMPLE:
    show_pair(temple["images"], t1, t2, temple["F"], temple_F, temple_inl, seed=SEED)

# %% [markdown]
# Estimated and ground-truth lines agree where the matches are (on the temple) and drift apart slightly away from them: an $\mathbf
# F$ fitted to matches is best constrained where the matches lie.

# %% [markdown]
# Which pairs of the ring are neighbours? Not consecutive files: some views were taken from the
# mirrored gantry position and stored rotated by 180° (the data's README), so file order is not
# ring order, and some consecutive files are far apart (printed below). SIFT is invariant to the
# in-plane rotation itself; what defeats it is the wide baseline of those pairs.
# `middlebury.ring_neighbours` orders the views by the azimuth of their camera centres instead (and
# drops `templeSR0011`, whose camera centre is that of `templeSR0001`: two views from one centre
# have no epipolar geometry, and `G.fundamental_from_cameras` refuses them). At `SCALE = "ci"` we
# run SIFT + RANSAC on the first eight neighbour pairs; `"full"` runs all of them and the
# consecutive-file pairs as well.

# %% tags=["nbval-check-output"]
def median_on_pair(a, b):
    s = middlebury.load_middlebury_pair(TEMPLE, a, b)
    p1, p2 = matching.sift_matches(*s["images"])
    Fe, inl = matching.estimate_fundamental(p1, p2, "ransac", 1.0)
    med = np.median(G.sampson_distance(p1[inl], p2[inl], s["F"], squared=False)) if Fe is not None else np.nan
    return s["meta"]["angle_deg"], (0 if inl is None else inl.sum()), med


if HAVE_TEMPLE:
    ring = middlebury.ring_neighbours(TEMPLE)
    names = list(middlebury.read_middlebury_par(TEMPLE))
    by_file = [(names[i], names[i + 1]) for i in range(len(names) - 1)]
    cams = middlebury.read_middlebury_par(TEMPLE)
    ext = {n: np.concatenate([R, t[:, None]], 1) for n, (_, R, t) in cams.items()}
    angles = [float(G.camera_angle_deg(ext[a], ext[b])) for a, b in by_file]
    print("angles between consecutive files (deg): " + " ".join(f"{a:.0f}" for a in angles))
    groups = [("ring neighbours", ring if SCALE == "full" else ring[:8])]
    if SCALE == "full":
        groups.append(("consecutive files", by_file))
    for title, pairs in groups:
        print(title)
        for a, b in pairs:
            ang, n, med = median_on_pair(a, b)
            print(f"  {a[8:12]}-{b[8:12]}  angle {ang:5.1f} deg  {n:4d} inliers  median Sampson "
                  f"under ground-truth F {med:7.3f} px")

# %% [markdown]
# ## 1.8 From F back to cameras and points
#
# So far we went from cameras to $\mathbf F$, and from matches to an estimate of $\mathbf F$. A
# reconstruction pipeline needs the way back: from $\mathbf F$ (with the intrinsics: $\mathbf E$)
# to the relative pose of the cameras, from the pose and the matches to 3D points, and finally
# all cameras and points refined together. The feed-forward models of later chapters skip this
# path and predict cameras and depth directly; it is what they replace, and what their predictions
# are scored against. We walk it on the toy scene of section 1.1, and pick up on the way what a
# practical pipeline needs as well: the 7-point minimal solver, the planar scenes where $\mathbf
# F$ is not determined, and rectification for dense stereo.
#
# ### 1.8.1 From E to (R, t): four solutions and the cheirality test
#
# With known intrinsics the essential matrix follows from $\mathbf F$: $\mathbf E = \mathbf
# K_2^\top\mathbf F\mathbf K_1$ (H&Z eq. 9.12). Since $\mathbf E = [\mathbf t]_\times\mathbf R$
# with a rotation $\mathbf R$, its singular values are $(s, s, 0)$ (H&Z result 9.18), and up to
# scale $\mathbf E = \mathbf U\operatorname{diag}(1, 1, 0)\mathbf V^\top$. With
#
# $$\mathbf W = \begin{pmatrix}0 & -1 & 0\\ 1 & 0 & 0\\ 0 & 0 & 1\end{pmatrix},\qquad
# \mathbf R \in \{\mathbf U\mathbf W\mathbf V^\top,\ \mathbf U\mathbf W^\top\mathbf V^\top\},\qquad
# \mathbf t = \pm\mathbf u_3 \quad\text{(H\&Z result 9.19)},$$
#
# where $\mathbf u_3$ is the last column of $\mathbf U$ (the null vector of $\mathbf E^\top$:
# $[\mathbf t]_\times$ kills $\mathbf t$), there are exactly four poses with $[\mathbf
# t]_\times\mathbf R \sim \mathbf E$ (`G.decompose_essential`). Two things are lost for good:
# the sign of $\mathbf E$ and its scale, so $|\mathbf t| = 1$ and the reconstruction is in units
# of the baseline. The four poses differ geometrically (H&Z fig. 9.12): flipping $\mathbf t$ puts
# camera 2 on the other side of camera 1, and swapping $\mathbf W$ for $\mathbf W^\top$ turns
# camera 2 by 180° about the baseline. A point triangulated with the right pose lies in front of
# both cameras; with each of the three others it lies behind at least one of them. The *cheirality
# test* (H&Z sec. 9.6.3) triangulates the matches under each pose and keeps the one that puts most
# of them at positive depth in both cameras (`G.pose_from_essential`, as `cv2.recoverPose`).
#
# We estimate $\mathbf F$ with the normalised 8-point algorithm from the scene's matches with
# 0.5 px of noise, form $\mathbf E$, and draw the four candidates from above, in camera 1's
# frame (x right, z forward; triangulation is the subject of the next section).

# %%
def calibrated(x):
    """Normalised coordinates K^-1 x of pixels x (N, 2) for the chapter's K (both views)."""
    xh = np.c_[x, np.ones(len(x))] @ np.linalg.inv(K).T
    return xh[:, :2] / xh[:, 2:]


rng_pose = np.random.default_rng(SEED + 81)
y1 = x1 + rng_pose.normal(0, 0.5, x1.shape)             # the scene's matches with 0.5 px noise
y2 = x2 + rng_pose.normal(0, 0.5, x2.shape)
E_hat = K.T @ G.eight_point(y1, y2) @ K                  # E = K2^T F K1
Rs, ts = G.decompose_essential(E_hat)                    # the four poses: (4, 3, 3), (4, 3)

fig, axes = plt.subplots(2, 2, figsize=(9.5, 9.5), sharex=True, sharey=True)
for i, ax in enumerate(axes.flat):
    Xc = G.triangulate_points(np.eye(3, 4), np.c_[Rs[i], ts[i]], calibrated(y1), calibrated(y2))
    front = (Xc[:, 2] > 0) & ((Xc @ Rs[i].T + ts[i])[:, 2] > 0)
    ax.scatter(Xc[~front, 0], Xc[~front, 2], s=3, c="tab:red", label="behind a camera")
    ax.scatter(Xc[front, 0], Xc[front, 2], s=3, c="tab:green", label="in front of both")
    C2 = -Rs[i].T @ ts[i]
    side = 1 if C2[0] > 0 else -1                         # labels on the outer sides of the two cameras
    for name, centre, axis, out in (("cam 1", np.zeros(3), np.array([0, 0, 1.0]), -side), ("cam 2", C2, Rs[i][2], side)):
        ax.plot(centre[0], centre[2], "k^", ms=8)         # the centre and the optical axis
        ax.annotate("", centre[[0, 2]] + 0.7 * axis[[0, 2]], centre[[0, 2]], arrowprops=dict(arrowstyle="->"))
        ax.annotate(name, centre[[0, 2]], textcoords="offset points", xytext=(6 * out, -12),
                    ha="left" if out > 0 else "right", fontsize=9)
    rot = ["U W V^\\top", "U W^\\top V^\\top"][i % 2]
    ax.set(xlim=(-3.5, 3.5), ylim=(-3.5, 3.5), aspect="equal")
    ax.set_title(f"solution {i}: $R = {rot}$, $t = {'+-'[i // 2]}u_3$\n"
                 f"{front.sum()} of {len(front)} points in front of both", fontsize=10)
for ax in axes[1]:
    ax.set_xlabel("x of camera 1")
for ax in axes[:, 0]:
    ax.set_ylabel("z of camera 1 (forward)")
axes[0, 0].legend(loc="lower left")
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
R_est, t_est, n_front = G.pose_from_essential(E_hat, y1, y2, K, K)
t_dir = t / np.linalg.norm(t)
print(f"cheirality keeps the pose with {n_front} of {len(y1)} points in front of both cameras")
print(f"rotation error {float(G.rotation_angle_deg(R_est, R)):.3g} deg, translation direction error "
      f"{np.degrees(np.arccos(np.clip(t_est @ t_dir, -1, 1))):.3g} deg; "
      f"|t| = {np.linalg.norm(t_est):.3g} (true baseline {np.linalg.norm(t):.3g} scene units)")

# %% [markdown]
# Only one of the four configurations has the scene in front of both cameras; with the others the
# points come out behind camera 1, behind camera 2 or both (the twisted pairs also smear them
# into long streaks). Note what the test *cannot* do: the recovered baseline has length 1 and the
# true length is lost, so a two-view reconstruction is only defined up to scale. The translation
# direction comes out less accurate than the rotation: a small sideways error of $\mathbf t$
# together with a small rotation about the perpendicular axis moves the image points in nearly the
# same way as the true pose does (more so the narrower the field of view), so the matches constrain
# that combination only weakly.
#
# ### 1.8.2 Triangulation
#
# Given two camera matrices $\mathbf P_1, \mathbf P_2$ (`G.projection_matrix`: $\mathbf P =
# \mathbf K[\mathbf R\mid\mathbf t]$) and a match, find the 3D point. The projection $\mathbf x
# \sim \mathbf P\mathbf X$ says that $\mathbf x$ and $\mathbf P\mathbf X$ are parallel, $\mathbf x
# \times \mathbf P\mathbf X = 0$; of the three rows of that cross product two are independent.
# With $\mathbf p^{i\top}$ the rows of $\mathbf P$ and $\mathbf x = (x, y, 1)$:
#
# $$\begin{pmatrix} x_1\mathbf p_1^{3\top} - \mathbf p_1^{1\top}\\ y_1\mathbf p_1^{3\top} -
# \mathbf p_1^{2\top}\\ x_2\mathbf p_2^{3\top} - \mathbf p_2^{1\top}\\ y_2\mathbf p_2^{3\top} -
# \mathbf p_2^{2\top}\end{pmatrix}\mathbf X = \mathbf A\mathbf X = 0\quad\text{(H\&Z sec. 12.2)}.$$
#
# The homogeneous $\mathbf X$ (4 entries) is the right singular vector of the $4\times4$ matrix
# $\mathbf A$ with the smallest singular value (`G.triangulate_points`, batched over matches, like
# `cv2.triangulatePoints`). Noise-free matches give $\mathbf A\mathbf X = 0$ exactly; noisy rays
# do not meet, and the DLT minimises an algebraic residual rather than a distance in pixels (H&Z
# sec. 12.3 gives the optimal two-view method; bundle adjustment, section 1.8.6, refines anyway).
# We measure the result by its *reprojection error*, the distance between a point's projection and
# the pixel it was triangulated from. Four measured coordinates determine three unknowns, one
# degree of freedom is left over per match: only the noise across the epipolar lines shows up in
# the reprojection error, so we expect about $\sigma/\sqrt2$ per observation, less than the noise
# itself.

# %% tags=["nbval-check-output"]
P1, P2 = G.projection_matrix(K, T1), G.projection_matrix(K, T2)
X_exact = G.triangulate_points(P1, P2, x1, x2)
X_tri = G.triangulate_points(P1, P2, y1, y2)            # the noisy matches of 1.8.1
reproj = np.concatenate([np.linalg.norm(G.project(K, T1, X_tri) - y1, axis=1),
                         np.linalg.norm(G.project(K, T2, X_tri) - y2, axis=1)])
print(f"noise-free matches: every point recovered to 1e-9: {bool(np.abs(X_exact - X).max() < 1e-9)}")
print(f"0.5 px noise: RMS reprojection error {np.sqrt((reproj ** 2).mean()):.3g} px "
      f"(sigma / sqrt 2 = {0.5 / np.sqrt(2):.3g} px), median 3D error {np.median(np.linalg.norm(X_tri - X, axis=1)):.3g}")

# %% [markdown]
# How does a pixel of noise turn into depth? For two parallel cameras a baseline $b$ apart the
# depth is $Z = fb/d$ with the disparity $d$ (section 1.8.5), so a disparity error $\delta d$
# gives $\delta Z \approx Z^2\,\delta d/(fb)$: the error grows with the square of the distance and
# with the inverse of the baseline. With noise $\sigma$ on each coordinate of both images $\delta
# d$ has standard deviation $\sqrt2\sigma$, and the median of $|\delta Z|$ is $0.674\sqrt2\,
# Z^2\sigma/(fb)$. We move camera 2 around the scene's target, from 1° to 64° away from camera
# 1 (same distance, same height), and triangulate the whole scene under 0.5 px noise.

# %%
ANGLES = [1, 2, 4, 8, 16, 32, 64]
rng_tri = np.random.default_rng(SEED + 82)
depth_err, baselines = [], []
for a in ANGLES:
    eye_b = 5.0 * np.array([np.cos(np.radians(-100 + a)), np.sin(np.radians(-100 + a)), 0.45])
    Tb = G.look_at(eye_b, target)                         # camera 1 is at azimuth -100 deg
    errs = []
    for _ in range(4):                                    # 4 noise draws
        u1 = x1 + rng_tri.normal(0, 0.5, x1.shape)
        u2 = G.project(K, Tb, X) + rng_tri.normal(0, 0.5, x1.shape)
        Xb = G.triangulate_points(P1, G.projection_matrix(K, Tb), u1, u2)
        errs.append(np.abs((Xb @ T1[:, :3].T + T1[:, 3])[:, 2] - z1))   # depth in camera 1
    depth_err.append(np.median(errs))
    baselines.append(np.linalg.norm(eye_b - eye1))
depth_err, baselines = np.array(depth_err), np.array(baselines)
rule = 0.674 * np.sqrt(2) * np.median(z1) ** 2 * 0.5 / (K[0, 0] * baselines)

fig, ax = plt.subplots(figsize=(5.8, 3.6))
ax.plot(ANGLES, depth_err, "o-", label="measured (median over the scene)")
ax.plot(ANGLES, rule, "k--", lw=1, label=r"parallel stereo: $0.674\sqrt{2}\,Z^2\sigma/(fb)$")
ax.set(xscale="log", yscale="log", xticks=ANGLES, xticklabels=[str(a) for a in ANGLES],
       xlabel="angle between the cameras around the scene (deg)", ylabel="depth error (scene units)",
       title="triangulated depth under 0.5 px noise")
ax.xaxis.set_minor_locator(plt.NullLocator())
ax.legend()
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
print("angle (deg)            " + "  ".join(f"{a:6d}" for a in ANGLES))
print("depth error / depth (%)" + "  ".join(f"{100 * e / np.median(z1):6.2f}" for e in depth_err))

# %% [markdown]
# The error falls as one over the baseline, and the parallel-stereo rule predicts it well for
# small angles. At wide angles the cameras converge and the rule no longer describes them: there
# the noise of camera 1 moves a point mostly sideways along its image rather than in depth, and
# the measured error falls a little below the rule.
# At 1° between the views the depth is only known to a few percent of its value. This is the
# practical meaning of the study's binning of pairs by angle: a narrow pair has an $\mathbf F$
# (the epipolar lines are well defined) but little depth information.
#
# ### 1.8.3 The 7-point algorithm
#
# $\mathbf F$ has nine entries but only seven degrees of freedom: one is lost to the scale, one to
# the constraint $\det\mathbf F = 0$. So seven matches should do, and they do (H&Z sec. 11.1.2).
# Their $7\times 9$ system $\mathbf A\mathbf f = 0$ has a two-dimensional null space, spanned by
# the last two right singular vectors $\mathbf F_1, \mathbf F_2$; every matrix $\alpha\mathbf F_1
# + (1-\alpha)\mathbf F_2$ satisfies the seven epipolar constraints, and the rank-2 condition
#
# $$\det\bigl(\alpha\mathbf F_1 + (1-\alpha)\mathbf F_2\bigr) = 0$$
#
# is a cubic in $\alpha$. A real cubic has one or three real roots, so seven matches give one or
# three fundamental matrices, each exactly of rank 2 (no projection needed). `G.seven_point`
# returns them (NaN-padded to three, with their count). To picture the cubic we go around the
# pencil once, $\mathbf F(\varphi) = \cos\varphi\,\mathbf F_1 + \sin\varphi\,\mathbf F_2$ for
# $\varphi\in[0°, 180°)$ (the same matrices, $\alpha = \cos\varphi / (\cos\varphi +
# \sin\varphi)$), with the system written in coordinates $\mathbf K^{-1}\mathbf x$, where its
# entries are of similar size. We draw 7 + 1 matches from the sphere (points in general position:
# seven points of which six are coplanar would leave a whole family of solutions, section 1.8.4)
# until the three solutions are well apart, and let the 8th match choose.

# %%
def null_pencil(a, b):
    """F1, F2: the null space of the 7 x 9 system (H&Z eq. 11.3) of matches a, b in coordinates K^-1 x."""
    A7 = np.stack([np.outer(np.r_[q, 1], np.r_[p, 1]).ravel() for p, q in zip(calibrated(a), calibrated(b))])
    Vt = np.linalg.svd(A7)[2]
    return Vt[7].reshape(3, 3), Vt[8].reshape(3, 3)


def pencil_angle(Fs, F1, F2):
    """phi in [0, pi) with K^T F K ~ cos(phi) F1 + sin(phi) F2, for each F of Fs."""
    En = [K.T @ Fi @ K for Fi in Fs]
    return np.mod(np.arctan2([np.sum(e * F2) for e in En], [np.sum(e * F1) for e in En]), np.pi)


rng7 = np.random.default_rng(SEED + 83)
on_sphere = np.flatnonzero(part == 1)
for trial in range(500):
    idx = rng7.choice(on_sphere, 8, replace=False)
    F7, n_sol = G.seven_point(x1[idx[:7]], x2[idx[:7]])
    if n_sol == 3:
        F1, F2 = null_pencil(x1[idx[:7]], x2[idx[:7]])
        phis = pencil_angle(F7, F1, F2)
        if np.diff(np.sort(np.r_[phis, phis.min() + np.pi])).min() > np.radians(30):
            break
off_line = G.sampson_distance(x1[idx[7:]], x2[idx[7:]], F7, squared=False)[:, 0]   # the 8th match


def px(v):
    """A distance in px for printing: values at rounding level as '< 1e-6'."""
    return "< 1e-6" if v < 1e-6 else f"{v:.3g}"


phi = np.linspace(0, np.pi, 721)
det = np.linalg.det(np.cos(phi)[:, None, None] * F1 + np.sin(phi)[:, None, None] * F2)
fig, ax = plt.subplots(figsize=(9.5, 3.4))
ax.plot(np.degrees(phi), det / np.abs(det).max(), "k-", lw=1)
ax.axhline(0, color="0.6", lw=0.8)
for i, (p, d) in enumerate(zip(phis, off_line)):
    ax.plot(np.degrees(p), 0, "o", ms=8, label=f"solution {i}: 8th match {px(d)} px from its line")
ax.set(xlim=(0, 180), xlabel="phi (deg)", ylabel="det F(phi), scaled",
       title=r"the 7-point cubic along $F(\varphi) = \cos\varphi\,F_1 + \sin\varphi\,F_2$")
ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1))
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
print(f"sample {trial}: {n_sol} real solutions, all of rank 2 (sigma3/sigma1 < 1e-12): "
      f"{bool((G.singular_value_ratio(F7) < 1e-12).all())}")
for i, Fi in enumerate(F7):
    print(f"  solution {i}: 8th match {px(off_line[i])} px from its line, median over the scene "
          f"{px(np.median(G.sampson_distance(x1, x2, Fi, squared=False)))} px")
samples = np.stack([rng7.choice(on_sphere, 7, replace=False) for _ in range(300)])
print(f"three real solutions in {int((G.seven_point(x1[samples], x2[samples])[1] == 3).sum())} "
      "of 300 random 7-samples of the sphere")
for n_min in (8, 7):
    print(f"{n_min}-point RANSAC, 50 % inliers, 99 % confidence: "
          f"{np.ceil(np.log(1 - 0.99) / np.log(1 - 0.5 ** n_min)):.0f} samples")

# %% [markdown]
# Three real solutions are common, and only one of them is the epipolar geometry of the scene:
# all three fit the seven matches exactly, the other two fit the rest of the scene roughly or not
# at all, and one more match tells them apart. RANSAC with the 7-point solver scores every real
# solution of a sample against all matches, so the choice costs nothing extra. What it buys is in
# the last two lines: a sample of seven is all-inlier with probability $w^7$ instead of $w^8$,
# which halves the number of samples at 50 % inliers, and the gap widens as $w$ falls (exercise
# 2). `cv2.findFundamentalMat` offers the 7-point solver as `FM_7POINT`; its RANSAC (`FM_RANSAC`)
# uses it for the samples.
#
# ### 1.8.4 Homographies and the planar degeneracy
#
# Points on a plane are special. Write the plane in camera-1 coordinates as $\mathbf n^\top\mathbf
# X + d = 0$. For a point on it $-\mathbf n^\top\mathbf X/d = 1$, so its coordinates in camera 2
# are $\mathbf R\mathbf X + \mathbf t = (\mathbf R - \mathbf t\mathbf n^\top/d)\mathbf X$, a
# linear map of $\mathbf X$, and in pixels
#
# $$\mathbf x_2 \sim \mathbf H\mathbf x_1,\qquad \mathbf H = \mathbf K_2\bigl(\mathbf R -
# \mathbf t\mathbf n^\top/d\bigr)\mathbf K_1^{-1}\quad\text{(H\&Z result 13.1)}:$$
#
# the images of a plane are related by a *homography* (`G.homography_from_plane`), a $3\times3$
# matrix up to scale, 8 degrees of freedom. Each match gives two linear equations in its entries,
# so four matches determine it; `G.homography_dlt` solves the normalised DLT (H&Z alg. 4.2) for
# any number. The floor of our scene is the world plane $z = 0$; in camera-1 coordinates its
# normal is $\mathbf n = \mathbf R_1\mathbf e_z$ and $d = -\mathbf n^\top\mathbf t_1$.

# %% tags=["nbval-check-output"]
floor = part == 2
n_floor = T1[:, :3] @ np.array([0.0, 0.0, 1.0])      # the floor's normal in camera-1 coordinates
d_floor = -n_floor @ T1[:, 3]                        # n . X_cam1 + d = 0 on the floor
H_plane = G.homography_from_plane(K, T1, K, T2, n_floor, d_floor)
H_fit = G.homography_dlt(x1[floor], x2[floor])


def transfer(Hm, a):
    """Pixels a (N, 2) mapped by the homography Hm."""
    y = np.c_[a, np.ones(len(a))] @ Hm.T
    return y[:, :2] / y[:, 2:]


with np.printoptions(precision=4, suppress=True):
    print(f"H from the cameras (H[2, 2] = 1):\n{np.round(H_plane, 4) + 0.0}")
print(f"H fitted to the {floor.sum()} floor matches is the same: {np.allclose(H_fit, H_plane, atol=1e-9)}")
print(f"floor points mapped by H: largest error {px(np.abs(transfer(H_plane, x1[floor]) - x2[floor]).max())} px; "
      f"points off the floor: median {np.median(np.linalg.norm(transfer(H_plane, x1[~floor]) - x2[~floor], axis=1)):.3g} px")

# %% [markdown]
# The floor is mapped exactly, the cube and the sphere are not: their distance from the plane
# shows up as *parallax*, a shift towards or away from the epipole. Without that parallax the
# epipolar geometry is lost. If every match satisfies $\mathbf x_2 = \mathbf H\mathbf x_1$, then
# for any vector $\mathbf v$
#
# $$\mathbf x_2^\top\bigl(\mathbf H^{-\top}[\mathbf v]_\times\bigr)\mathbf x_1 = (\mathbf
# H^{-1}\mathbf x_2)^\top[\mathbf v]_\times\mathbf x_1 = \mathbf x_1^\top[\mathbf v]_\times\mathbf
# x_1 = 0,$$
#
# so every $\mathbf F = \mathbf H^{-\top}[\mathbf v]_\times$ fits: a three-dimensional linear family
# (the true one has $\mathbf v = \mathbf e_1$, the epipole). The 8-point system of coplanar matches
# has a three-dimensional null space instead of a one-dimensional one (H&Z sec. 11.9), and whatever
# $\mathbf F$ the algorithm returns is an arbitrary member. `G.fundamental_nullity` counts the
# singular values of the (normalised) system that vanish:

# %%
nul_all, sv_all = G.fundamental_nullity(x1, x2)
nul_floor, sv_floor = G.fundamental_nullity(x1[floor], x2[floor])
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.semilogy(np.arange(1, 10), np.maximum(sv_all, 1e-18), "o-", label=f"whole scene: nullity {nul_all}")
ax.semilogy(np.arange(1, 10), np.maximum(sv_floor, 1e-18), "s-", label=f"floor only: nullity {nul_floor}")
ax.set(xlabel="i", ylabel=r"$\sigma_i / \sigma_1$", ylim=(1e-18, 3),
       title="singular values of the 8-point system (noise-free matches)")
ax.legend(loc="lower left")
plt.tight_layout()
plt.show()

rng_h = np.random.default_rng(SEED + 84)
candidates = [("true F", F), ("H^-T [e1]x", np.linalg.inv(H_plane).T @ G.skew(G.epipoles(F)[0]))]
candidates += [(f"H^-T [v]x, random v ({k})", np.linalg.inv(H_plane).T @ G.skew(rng_h.normal(size=3))) for k in (1, 2)]
candidates += [("8-point on the floor", G.eight_point(x1[floor], x2[floor]))]
print(f"{'median Sampson (px)':28s} {'floor':>8s} {'cube, sphere':>13s}")
for name, Fm in candidates:
    print(f"{name:28s} {px(np.median(G.sampson_distance(x1[floor], x2[floor], Fm, squared=False))):>8s} "
          f"{px(np.median(G.sampson_distance(x1[~floor], x2[~floor], Fm, squared=False))):>13s}")

# %% [markdown]
# Every member of the family fits the floor perfectly, and only the true one fits the rest; the
# 8-point estimate from the floor alone is one member picked by rounding errors. The same happens
# when the cameras share a centre (a pure rotation: every point is related by the homography
# $\mathbf K_2\mathbf R\mathbf K_1^{-1}$, and there is no baseline to triangulate with). Real
# pipelines therefore fit a homography next to $\mathbf F$ and compare. COLMAP estimates $\mathbf
# E$, $\mathbf F$ and $\mathbf H$ with RANSAC for every pair, and labels the pair planar or
# panoramic when $\mathbf H$ explains nearly as many matches as the epipolar geometry (more than
# 80 % of its inliers by default); such pairs are not used to start a reconstruction. ORB-SLAM's
# initialisation (Mur-Artal et al. 2015) computes both models in parallel, scores each by its
# transfer errors, and when the homography's share of the score is large recovers the motion from
# $\mathbf H$ instead of $\mathbf F$. On the scene's noisy matches (0.5 px, section 1.8.1), with
# our RANSAC for $\mathbf F$ (Sampson distance below 1 px) and OpenCV's for $\mathbf H$ (transfer
# error below 2 px):

# %% tags=["nbval-check-output"]
for name, m in (("whole scene", np.ones(len(X), bool)), ("floor only", floor)):
    _, inl_F = G.ransac_fundamental(y1[m], y2[m], threshold=1.0, seed=SEED)
    _, inl_H = cv2.findHomography(y1[m], y2[m], cv2.RANSAC, 2.0)
    ratio = inl_H.sum() / inl_F.sum()
    print(f"{name:12s} F inliers {inl_F.sum():4d}, H inliers {int(inl_H.sum()):4d}: ratio {ratio:.2f} -> "
          f"{'planar or panoramic' if ratio > 0.8 else 'general epipolar geometry'}")

# %% [markdown]
# ### 1.8.5 Rectification
#
# A dense stereo matcher looks for the match of *every* pixel. The epipolar constraint already
# reduces the search from the whole image to a line; *rectification* makes that line an image row,
# the same row in both images, so the search is a 1D scan along contiguous memory and the match is
# described by one number, the disparity $d = x_1 - x_2$. The motorcycle pair of section 1.7 came
# rectified. For calibrated cameras (`G.rectify_calibrated`, Bouguet's method as
# `cv2.stereoRectify`) both cameras are turned about their centres, without moving them, until
# they look the same way and their x axes point along the baseline: each image is then warped by
# the homography $\mathbf K_{new}\mathbf R_{rect}\mathbf K^{-1}$ of a pure rotation. Two cameras
# with the same orientation and a baseline along x have $\mathbf t = (t_x, 0, 0)$, so $\mathbf F
# \sim [\mathbf t]_\times$ has the form $\begin{pmatrix}0&0&0\\0&0&-1\\0&1&0\end{pmatrix}$ and
# $\mathbf x_2^\top\mathbf F\mathbf x_1 = y_1 - y_2 = 0$ (H&Z sec. 11.12 treats the uncalibrated
# case). We let each rectified image keep its own principal point (`zero_disparity=False`), so
# both stay centred on the scene; the disparity then has an offset, the difference of the
# principal points, as the motorcycle pair's `doffs`.

# %%
R1_rect, R2_rect, P1_rect, P2_rect = G.rectify_calibrated(K, K, R, t, (W, H), zero_disparity=False)


def to_rectified(x, R_rect, P_rect):
    """Pixels x (N, 2) of an original view to its rectified view: K_new R_rect K^-1."""
    y = np.c_[x, np.ones(len(x))] @ (P_rect[:, :3] @ R_rect @ np.linalg.inv(K)).T
    return y[:, :2] / y[:, 2:]


r1, r2 = to_rectified(x1, R1_rect, P1_rect), to_rectified(x2, R2_rect, P2_rect)
rows = np.argsort(x1[:, 1])[np.linspace(10, len(X) - 10, 6).astype(int)]   # six matches spread over view 1
F_rect = G.fundamental_from_cameras(P1_rect[:, :3], np.eye(3, 4), P2_rect[:, :3], np.c_[np.eye(3), R2_rect @ t])
fig, axes = plt.subplots(2, 2, figsize=(12, 7.6))
for row, (a, b, Fm, tag) in enumerate(((x1, x2, F, "original"), (r1, r2, F_rect, "rectified"))):
    for ax, here, other, which, name in ((axes[row, 0], a, b, 2, "view 1"), (axes[row, 1], b, a, 1, "view 2")):
        ax.scatter(here[:, 0], here[:, 1], s=2, c="0.75")
        for c, line, p in zip(palette, G.epipolar_lines(other[rows], Fm, which=which), here[rows]):
            draw_lines(ax, line, c, lw=1)
            ax.plot(*p, "o", color=c, ms=6, mec="k")
        image_axes(ax, f"{tag} {name}: epipolar lines of six matches")
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
disparity = r1[:, 0] - r2[:, 0] - (P1_rect[0, 2] - P2_rect[0, 2])     # minus the principal-point offset
Z_rect = ((X @ T1[:, :3].T + T1[:, 3]) @ R1_rect.T)[:, 2]             # depth in the rectified camera 1
print(f"cameras turned by {float(G.rotation_angle_deg(np.eye(3), R1_rect)):.3g} and "
      f"{float(G.rotation_angle_deg(np.eye(3), R2_rect)):.3g} deg; rectified F (unit norm):\n{np.round(F_rect, 4) + 0.0}")
print(f"largest |y1 - y2|: {np.abs(x1[:, 1] - x2[:, 1]).max():.3g} px before, "
      f"{px(np.abs(r1[:, 1] - r2[:, 1]).max())} px after")
print(f"disparities from {disparity.min():.3g} to {disparity.max():.3g} px (a search over "
      f"{disparity.max() - disparity.min():.3g} px of one row); depth = f b / d holds: "
      f"{np.allclose(-P2_rect[0, 3] / disparity, Z_rect)}")

# %% [markdown]
# After rectification the six lines are rows and each match lies on the row of its partner. A
# matcher needs to try only the disparities in a known range (set by the nearest and farthest
# depth of the scene) on one row, instead of a 2D neighbourhood, and the depth
# follows from the disparity as $Z = fb/d$, with $fb$ read from $\mathbf P_2$ (its entry
# $(0, 3)$ is $-fb$). The price: the warped images are resampled, and for strongly converging
# cameras (or an epipole inside the image) the rectified images become very distorted; the
# polar rectification of Pollefeys et al. (1999) is the general answer.
#
# ### 1.8.6 Bundle adjustment
#
# The pipeline so far gives an initial reconstruction: poses from $\mathbf E$ (or from registering
# more views), points by triangulation. Each piece minimised its own algebraic error, one pair at
# a time. *Bundle adjustment* (H&Z sec. 18.1) refines all cameras and points together by
# minimising the reprojection error over every observation $(c, p)$ of point $p$ in camera $c$,
#
# $$\min_{\{\mathbf R_c, \mathbf t_c\},\{\mathbf X_p\}}\ \sum_{(c, p)}\bigl\|\mathbf x_{cp} -
# \pi\bigl(\mathbf K_c(\mathbf R_c\mathbf X_p + \mathbf t_c)\bigr)\bigr\|^2,$$
#
# which is the maximum-likelihood estimate under Gaussian pixel noise. It is a non-linear least
# squares problem with a very sparse Jacobian: a residual depends on one camera and one point
# only (H&Z sec. A6.3). `G.bundle_adjust` hands it to `scipy.optimize.least_squares` with that
# sparsity pattern. One more thing must be fixed: moving, rotating or scaling the whole scene
# changes no reprojection, so the optimum is only defined up to a similarity, 7 degrees of freedom
# (the *gauge*). `G.bundle_adjust` holds the first camera fixed (6) and the distance between the
# first two camera centres (1).
#
# We add two cameras to the toy pair (four in all, at azimuths from -140° to -30°), observe every
# point in every camera with 0.5 px noise, and start from a perturbed guess: cameras 2 to 4 turned
# by a random rotation (1° standard deviation about each axis) and moved by 0.1 along each axis
# (camera 2 keeping its distance to camera 1, the scale), and the points triangulated from the
# first two perturbed cameras.

# %%
rng_ba = np.random.default_rng(SEED + 86)
eyes = [eye1, eye2] + [5.0 * np.array([np.cos(np.radians(a)), np.sin(np.radians(a)), z])
                       for a, z in ((-30, 0.5), (-140, 0.6))]
T_true = np.stack([G.look_at(e, target) for e in eyes])                 # (4, 3, 4)
proj_true = np.stack([G.project(K, Tc, X) for Tc in T_true])            # (4, N, 2)
uv = proj_true + rng_ba.normal(0, 0.5, proj_true.shape)                 # every point seen by every camera
cam_idx, pt_idx = np.indices(uv.shape[:2]).reshape(2, -1)               # observation m: camera, point

T_init = T_true.copy()                                                  # camera 1 stays exact: the gauge
for c in (1, 2, 3):
    Rc = cv2.Rodrigues(np.radians(1.0) * rng_ba.normal(size=3))[0] @ T_true[c, :, :3]
    Cc = eyes[c] + 0.1 * rng_ba.normal(size=3)
    if c == 1:   # keep the distance between the first two centres: it fixes the scale
        Cc = eye1 + np.linalg.norm(eye2 - eye1) * (Cc - eye1) / np.linalg.norm(Cc - eye1)
    T_init[c] = np.c_[Rc, -Rc @ Cc]
X_init = G.triangulate_points(G.projection_matrix(K, T_init[0]), G.projection_matrix(K, T_init[1]), uv[0], uv[1])
T_ba, X_ba, rms_before, rms_after = G.bundle_adjust(K, T_init, X_init, (cam_idx, pt_idx, uv.reshape(-1, 2)))


def reprojection_errors(Ts, Xs):
    """Distance (px) of every observation from its point's projection, (4 N,)."""
    return np.linalg.norm(np.stack([G.project(K, Tc, Xs) for Tc in Ts]) - uv, axis=-1).ravel()


bins = np.logspace(-2, 2, 41)
fig, ax = plt.subplots(figsize=(6.5, 3.6))
for Ts, Xs, label, style in ((T_init, X_init, f"initial guess (RMS {rms_before:.3g} px)", "-"),
                              (T_ba, X_ba, f"after bundle adjustment (RMS {rms_after:.3g} px)", "-"),
                              (T_true, X, "true cameras and points", "--")):
    ax.hist(reprojection_errors(Ts, Xs), bins, histtype="step", lw=1.5 if style == "-" else 1, ls=style,
            color=None if style == "-" else "k", label=label)
ax.set(xscale="log", xlabel="reprojection error of an observation (px)", ylabel="observations",
       title=f"{len(T_true)} cameras, {len(X)} points, 0.5 px noise")
ax.legend(loc="upper left")
plt.tight_layout()
plt.show()

# %% tags=["nbval-check-output"]
def pose_errors(Ts):
    """Rotation error (deg) and centre error (scene units) of each camera."""
    C_est = -np.einsum("cji,cj->ci", Ts[:, :, :3], Ts[:, :, 3])
    return G.rotation_angle_deg(Ts[:, :, :3], T_true[:, :, :3]), np.linalg.norm(C_est - np.array(eyes), axis=1)


n_res, n_par = uv.size, 3 * len(X) + 5 + 6 * (len(T_true) - 2)   # camera 2: rotation + direction
print(f"RMS reprojection error: {rms_before:.3g} px before, {rms_after:.3g} px after; at the truth "
      f"{np.sqrt((reprojection_errors(T_true, X) ** 2).mean()):.3g} px; expected at the optimum "
      f"sqrt(2 (1 - {n_par}/{n_res})) sigma = {np.sqrt(2 * (1 - n_par / n_res)) * 0.5:.3g} px")
print(f"{'':28s}" + "".join(f"{f'camera {c + 1}':>10s}" for c in range(len(T_true))))
for name, (Ts, Xs) in (("before", (T_init, X_init)), ("after", (T_ba, X_ba))):
    rot, cen = pose_errors(Ts)
    rms_cam = np.sqrt((reprojection_errors(Ts, Xs).reshape(len(Ts), -1) ** 2).mean(1))
    for label, vals in (("RMS (px)", rms_cam), ("rotation error (deg)", rot), ("centre error", cen)):
        vals = np.where(vals < 1e-5, 0.0, vals)       # camera 1 is held fixed: its errors are rounding
        print(f"{name:6s} {label:21s}" + "".join(f"{v:10.3g}" for v in vals))
    print(f"{name:6s} {'median point error':21s}{np.median(np.linalg.norm(Xs - X, axis=1)):10.3g}")

# %% [markdown]
# The initial guess is off by several pixels even in the first two cameras (the points were
# triangulated with the perturbed camera 2) and by much more in the other two: the clusters of the
# histogram. After the adjustment the residuals sit at the noise level, and *below* the residuals
# of the true cameras and points: with $n_{par} = 3N + 17$ free parameters ($N$ points; camera 2
# has 3 + 2, cameras 3 and 4 have 6 each) the fit absorbs part of the noise, and what remains has
# $2M - n_{par}$ of the $2M$ degrees of freedom of the noise ($M$ observations), as the expected RMS
# says. The rotation and centre errors shrink by large factors; what is left is the uncertainty
# that 0.5 px of noise leaves, not a failure to converge. Bundle adjustment is the
# last stage of every structure-from-motion pipeline (COLMAP runs it after every few registered
# images); the camera poses that the study takes as ground truth for MipNeRF360 are such a COLMAP
# reconstruction.

# %% [markdown]
# ## Exercises
#
# Each exercise has a cell for your answer, a cell that checks it, and a hidden solution cell.
#
# **Exercise 1 (epipoles).** The epipole $\mathbf e_2$ is the image of camera 1's centre in view 2.
# Compute it in pixels, `(x, y)`, for the two cameras of section 1.1 (`K`, `T1`, `T2`) *without*
# using `F`: find camera 1's centre in world coordinates from $\mathbf x_{cam} = \mathbf R\mathbf
# X + \mathbf t$ and project it with `G.project`.

# %%
answer = None   # np.array([x, y])

# %%
check("Exercise 1", answer, e2[:2] / e2[2], rtol=1e-6, hint="the centre C solves R C + t = 0")

# %% tags=["hide-cell"]
C1 = -T1[:, :3].T @ T1[:, 3]
answer = G.project(K, T2, C1[None])[0]
assert check("Exercise 1", answer, e2[:2] / e2[2], rtol=1e-6)

# %% [markdown]
# **Exercise 2 (how many samples?).** A matcher returns 1000 matches of which 40 % are wrong. How
# many RANSAC samples of 8 matches are needed to draw at least one all-inlier sample with
# probability 99 %? How many would a 7-point solver need (give both, as integers, rounded up)?

# %%
answer = None   # (k_8point, k_7point)

# %%
check("Exercise 2", answer, [np.ceil(np.log(0.01) / np.log(1 - 0.6 ** s)) for s in (8, 7)], rtol=0, atol=0.5,
      hint="the probability that one sample is all-inlier is w^s")

# %% tags=["hide-cell"]
answer = tuple(int(np.ceil(np.log(1 - 0.99) / np.log(1 - 0.6 ** s))) for s in (8, 7))
assert check("Exercise 2", answer, [np.ceil(np.log(0.01) / np.log(1 - 0.6 ** s)) for s in (8, 7)], rtol=0, atol=0.5)

# %% [markdown]
# **Exercise 3 (F of resized images).** Both images of section 1.1 are downsampled by 2 with
# `cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)`. Give the fundamental matrix of the
# small images (any scale). Careful with the pixel convention: the centre of the top-left pixel
# is $(0, 0)$ in both images, so a pixel coordinate does not simply halve. The check projects the
# scene into the small images and asks for a Sampson distance below $10^{-6}$ px.

# %%
answer = None   # (3, 3) array


# %%
def f_small_test(Fs):
    Fs = np.asarray(Fs, float)
    if Fs.shape != (3, 3):
        return f"expected a (3, 3) array, got shape {Fs.shape}"
    s = np.diag([0.5, 0.5, 1.0])
    s[:2, 2] = -0.25                   # x_small = (x + 0.5) / 2 - 0.5
    d = G.sampson_distance(x1 @ s[:2, :2].T + s[:2, 2], x2 @ s[:2, :2].T + s[:2, 2], Fs, squared=False)
    return True if d.max() < 1e-6 else f"max Sampson distance {d.max():.2g} px on the small images"


check("Exercise 3", answer, test=f_small_test, hint="x_small = S x with S = [[1/2, 0, -1/4], [0, 1/2, -1/4], [0, 0, 1]]; "
      "then F_small = S^-T F S^-1")

# %% tags=["hide-cell"]
S = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1]])
answer = np.linalg.inv(S).T @ F @ np.linalg.inv(S)
assert check("Exercise 3", answer, test=f_small_test)

# %% [markdown]
# **Exercise 4 (Hartley normalisation).** Write the similarity $\mathbf T$ (3 × 3) that moves the
# view-1 points of the scene `x1` to centroid 0 and mean distance $\sqrt 2$ from it, as the
# normalised 8-point algorithm does. (Then try: how much bigger is the condition number of the
# design matrix $\mathbf A$ in pixels than after normalisation?)

# %%
answer = None   # (3, 3) array

# %%
check("Exercise 4", answer, test=lambda T: (lambda y: bool(np.allclose(y.mean(0), 0, atol=1e-9) and
      np.isclose(np.linalg.norm(y, axis=1).mean(), np.sqrt(2)) and np.allclose(np.asarray(T)[2], [0, 0, 1])))(
      x1 @ np.asarray(T)[:2, :2].T + np.asarray(T)[:2, 2]), hint="T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]")

# %% tags=["hide-cell"]
c = x1.mean(0)
s = np.sqrt(2) / np.linalg.norm(x1 - c, axis=1).mean()
answer = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]])
assert check("Exercise 4", answer, test=lambda T: (lambda y: bool(np.allclose(y.mean(0), 0, atol=1e-9) and
      np.isclose(np.linalg.norm(y, axis=1).mean(), np.sqrt(2)) and np.allclose(np.asarray(T)[2], [0, 0, 1])))(
      x1 @ np.asarray(T)[:2, :2].T + np.asarray(T)[:2, 2]))

# %% [markdown]
# **Exercise 5 (which of the four?).** `G.decompose_essential(E)` splits the exact $\mathbf E$ of
# section 1.2 into four poses `Rs_ex, ts_ex`. Which one (an index 0-3) is the pose of the camera
# pair? Decide with the cheirality test of section 1.8.1 on the matches `x1, x2`, not by comparing
# with `R` and `t`. (Then: why need the index not be that of the figure in section 1.8.1, which
# decomposed an estimate of the same $\mathbf E$?)

# %%
Rs_ex, ts_ex = G.decompose_essential(E)
answer = None   # an index 0, 1, 2 or 3

# %%
check("Exercise 5", answer, essential_solution_index(E, x1, x2, K, K), rtol=0, atol=0,
      hint="triangulate with [I | 0] and [R_i | t_i] in coordinates K^-1 x, and count the points with "
      "positive depth in both cameras")

# %% tags=["hide-cell"]
counts = []
for Ri, ti in zip(Rs_ex, ts_ex):
    Xc = G.triangulate_points(np.eye(3, 4), np.c_[Ri, ti], calibrated(x1), calibrated(x2))
    counts.append(int(((Xc[:, 2] > 0) & ((Xc @ Ri.T + ti)[:, 2] > 0)).sum()))
answer = int(np.argmax(counts))
assert check("Exercise 5", answer, essential_solution_index(E, x1, x2, K, K), rtol=0, atol=0)
# The order of the four depends on the signs the SVD gives U and V, which can change with any change
# of E (E and -E are the same essential matrix): the index means nothing before the test.

# %% [markdown]
# **Exercise 6 (triangulation by hand).** Triangulate the noisy match `y1[7], y2[7]` of section
# 1.8.1 with the camera matrices `P1, P2` of section 1.8.2: build the $4\times4$ matrix
# $\mathbf A$ of section 1.8.2 (its rows in that order), solve $\mathbf A\mathbf X = 0$ with
# `np.linalg.svd`, and give the point in world coordinates.

# %%
answer = None   # np.array([X, Y, Z])

# %%
check("Exercise 6", answer, test=triangulation_test(P1, P2, y1[7], y2[7]),
      hint="X is the last row of Vt, divided by its 4th entry")

# %% tags=["hide-cell"]
(u, v), (u2, v2) = y1[7], y2[7]
A_dlt = np.stack([u * P1[2] - P1[0], v * P1[2] - P1[1], u2 * P2[2] - P2[0], v2 * P2[2] - P2[1]])
X_h = np.linalg.svd(A_dlt)[2][-1]
answer = X_h[:3] / X_h[3]
assert check("Exercise 6", answer, test=triangulation_test(P1, P2, y1[7], y2[7]))

# %% [markdown]
# **Exercise 7 (the homography of another plane).** The top face of the cube lies in the world
# plane $z = 1$. Give the homography that maps its image in view 1 to its image in view 2 (any
# scale), computed from the cameras (`K`, `T1`, `T2`), not fitted to the matches. The check maps
# the face's points with it.

# %%
answer = None   # (3, 3) array


# %%
top = (part == 0) & np.isclose(X[:, 2], 1.0)      # the points of the cube's top face


def top_face_test(Hm):
    Hm = np.asarray(Hm, float)
    if Hm.shape != (3, 3):
        return f"expected a (3, 3) array, got shape {Hm.shape}"
    err = np.linalg.norm(transfer(Hm, x1[top]) - x2[top], axis=1).max()
    return True if err < 1e-6 else f"the face's points land up to {err:.3g} px from their matches"


check("Exercise 7", answer, test=top_face_test,
      hint="write the plane n_w^T X_world - 1 = 0 in camera-1 coordinates, X_world = R1^T (X_cam1 - t1), "
      "then use G.homography_from_plane")

# %% tags=["hide-cell"]
n_top = T1[:, :3] @ np.array([0.0, 0.0, 1.0])
answer = G.homography_from_plane(K, T1, K, T2, n_top, -n_top @ T1[:, 3] - 1.0)
assert check("Exercise 7", answer, test=top_face_test)

# %% [markdown]
# ## Summary
#
# * $\mathbf x_2^\top\mathbf F\mathbf x_1 = 0$ with $\mathbf F = \mathbf K_2^{-\top}[\mathbf
#   t]_\times\mathbf R\,\mathbf K_1^{-1}$; $\mathbf F$ has rank 2, its null vectors are the
#   epipoles, and $\sigma_3/\sigma_1$ says how far an estimate is from that structure.
# * The Sampson distance is the geometric error to first order, in pixels, independent of the
#   scale of $\mathbf F$; the algebraic error is not. All later chapters report root Sampson
#   distances of ground-truth correspondences under a predicted $\mathbf F$.
# * The normalised 8-point algorithm inside RANSAC, on SIFT matches, recovers the epipolar geometry
#   of real calibrated pairs to a fraction of a pixel. That is the classical pipeline the models are
#   measured against in chapters 3 and 7.
# * From $\mathbf F$ back to cameras and points (section 1.8): $\mathbf E = \mathbf
#   K_2^\top\mathbf F\mathbf K_1$ splits into four poses, and the cheirality test keeps the one
#   with the points in front of both cameras; the baseline's length is lost. The linear (DLT)
#   triangulation is exact without noise, and its depth error grows as one over the baseline. Seven
#   matches give one or three $\mathbf F$ and halve RANSAC's samples at 50 % inliers. Coplanar
#   points are related by a homography and leave a three-dimensional family of $\mathbf F$, which
#   is why pipelines test $\mathbf H$ against $\mathbf F$. Rectification turns epipolar lines
#   into rows for 1D stereo search, and bundle adjustment refines all cameras and points to the
#   noise level, up to a 7-DoF gauge.
