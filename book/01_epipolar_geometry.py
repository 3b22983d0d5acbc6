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
# matches of two real image pairs with calibrated cameras.
#
# The code the chapter teaches lives in `helpers.geometry` (torch, batched, tested against
# OpenCV in `tests/test_geometry.py`); the classical baseline that later chapters compare the
# models against (SIFT + RANSAC, MAGSAC++) is `helpers.matching`. The equations follow Hartley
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
from helpers import matching
from helpers.datasets import middlebury, motorcycle
from helpers.exercises import check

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
