"""Estimating F from matches: the (weighted) normalised 8-point algorithm, RANSAC, the 7-point
algorithm and the planar degeneracy of the 8-point system (H&Z ch. 11).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from helpers.geometry._batch_last import _eight_point_batch_last, _use_batch_last
from helpers.geometry._core import (
    _apply_similarity, _check_finite, _check_matches, _check_pair, _check_tensor, _epipolar_design,
    _euclidean, _hartley_normalisation, _right_singular, to_numpy, _to_torch, numpy_io,
)
from helpers.geometry.epipolar import normalize_fundamental, rank2_projection, sampson_distance


def eight_point(pts1, pts2, weights=None, normalize: bool = True) -> Any:
    """(Weighted) normalised 8-point algorithm (H&Z alg. 11.1), batched and differentiable.

    1. If ``normalize``, move each image's points to centroid 0 and mean distance sqrt(2)
       (Hartley 1997; without it the linear system is badly conditioned in pixel units).
    2. Each match gives one row of ``A f = 0`` from ``x2^T F x1 = 0`` (H&Z eq. 11.3); ``f`` is the
       right singular vector of ``diag(sqrt(w)) A`` with the smallest singular value, i.e. the
       eigenvector of ``A^T diag(w) A`` with the smallest eigenvalue (solved in float64).
    3. Project to rank 2 (:func:`rank2_projection`), undo the normalisation, ``F = T2^T F T1``.

    Gradients flow to points and weights through the eigen-decomposition (defined when the two
    smallest eigenvalues differ, i.e. for non-degenerate point sets).

    Two implementations of the same steps, which agree to rounding: batched LAPACK calls (small
    batches, inputs that require gradients, other devices), and for 256 or more point sets on the
    CPU without gradients a batch-last one (A^T A from moments, an elementwise L D L^T inverse
    iteration, a closed-form rank-2 step): on 10k sets of 64 matches 8-10x faster than a loop of
    ``cv2.findFundamentalMat(FM_8POINT)`` on one thread, up to ~12x on two (benchmarks/bench_geometry.py).

    Args:
        pts1, pts2: ``(*, N, 2)`` pixels, ``N >= 8``; weights: ``(*, N)`` non-negative or None.
        normalize: Hartley normalisation (True) or the unnormalised 8-point (False).
    Returns:
        F ``(*, 3, 3)`` with unit Frobenius norm, sign fixed (:func:`normalize_fundamental`).
    Raises:
        ValueError: fewer than 8 matches, NaN/inf, mismatched shapes.
    """
    is_np = any(isinstance(a, np.ndarray) for a in (pts1, pts2, weights))
    if is_np:
        pts1, pts2, weights = _to_torch(pts1), _to_torch(pts2), _to_torch(weights)
    F = _eight_point(pts1, pts2, weights, normalize)
    return to_numpy(F) if is_np else F


def _smallest_eigenvector(M: Tensor, iters: int = 6, tol: float = 1e-13) -> Tensor:
    """Unit eigenvector of the smallest eigenvalue of symmetric PSD ``M (*, n, n)`` (float64).

    Fast path: shifted inverse iteration with one Cholesky factorisation per matrix (batched
    LAPACK ``eigh`` costs ~20 us per 9 x 9 matrix on a CPU, the Cholesky path ~3 us). Matrices
    whose factorisation fails or whose residual ``|M v - (v^T M v) v|`` stays above ``tol`` times
    the largest eigenvalue (slow convergence: nearly equal smallest eigenvalues) fall back to
    ``torch.linalg.eigh``. Differentiable either way.
    """
    n = M.shape[-1]
    flat = M.reshape(-1, n, n)
    scale = flat.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-300)  # trace >= lambda_max
    shift = (1e-13 * scale)[:, None, None] * torch.eye(n, dtype=M.dtype, device=M.device)
    L, info = torch.linalg.cholesky_ex(flat + shift)
    ok = info == 0
    v = torch.ones(flat.shape[0], n, 1, dtype=M.dtype, device=M.device) / math.sqrt(n)
    v = v + 1e-3 * torch.arange(n, dtype=M.dtype, device=M.device)[None, :, None]  # generic start
    Lsafe = torch.where(ok[:, None, None], L, torch.eye(n, dtype=M.dtype, device=M.device))
    for _ in range(iters):
        v = torch.cholesky_solve(v, Lsafe)
        v = v / v.norm(dim=-2, keepdim=True).clamp_min(1e-300)
    Mv = flat @ v
    resid = (Mv - (v * Mv).sum(-2, keepdim=True) * v).norm(dim=(-2, -1))
    ok = ok & (resid <= tol * scale)
    v = v[..., 0]
    if not bool(ok.all()):
        bad = (~ok).nonzero()[:, 0]
        vb = torch.linalg.eigh(flat[bad])[1][..., :, 0]
        v = v.index_put((bad,), vb)
    return v.reshape(M.shape[:-1])


def _eight_point(pts1, pts2, weights, normalize: bool) -> Tensor:
    x1, x2 = _euclidean(pts1, "pts1"), _euclidean(pts2, "pts2")
    if x1.shape != x2.shape:
        raise ValueError(f"pts1 and pts2 must have the same shape, got {tuple(pts1.shape)} and "
                         f"{tuple(pts2.shape)}")
    if x1.shape[-2] < 8:
        raise ValueError(f"the 8-point algorithm needs at least 8 matches, got {x1.shape[-2]}")
    if weights is None:
        w = None
    else:
        w = _check_tensor(weights, "weights").to(x1.dtype)
        if w.shape != x1.shape[:-1]:
            raise ValueError(f"weights must have shape {tuple(x1.shape[:-1])} (*, N), got {tuple(w.shape)}")
        _check_finite(w, "weights")
        if (w < 0).any():
            raise ValueError("weights must be non-negative")
    if _use_batch_last(x1, x2, w):
        return _eight_point_batch_last(x1, x2, w, normalize)  # checks the points' finiteness on its way
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
    return _eight_point_lapack(x1, x2, w, normalize)


def _eight_point_lapack(x1: Tensor, x2: Tensor, w: Tensor | None, normalize: bool) -> Tensor:
    """The 8-point on checked ``(*, N, 2)`` points with batched LAPACK calls (Cholesky inverse
    iteration, 3 x 3 SVD): differentiable, and the faster path for small batches."""
    if normalize:
        T1, T2 = _hartley_normalisation(x1, w), _hartley_normalisation(x2, w)
        x1, x2 = _apply_similarity(T1, x1), _apply_similarity(T2, x2)
    A = _epipolar_design(x1, x2)  # rows (u2 u1, u2 v1, u2, v2 u1, v2 v1, v2, u1, v1, 1)
    # f = eigenvector of the smallest eigenvalue of A^T W A (9 x 9; the right singular vector of
    # sqrt(W) A), computed in float64 whatever the input dtype, as OpenCV does: much faster than
    # batched SVDs of the (N, 9) matrices.
    Ad = A.double()
    if w is None:
        M = Ad.transpose(-1, -2) @ Ad
    else:
        M = (Ad * w.double().clamp_min(0).unsqueeze(-1)).transpose(-1, -2) @ Ad
    f = _smallest_eigenvector(M).to(A.dtype)
    F = rank2_projection(f.reshape(*A.shape[:-2], 3, 3))
    if normalize:
        F = T2.transpose(-1, -2) @ F @ T1
    return normalize_fundamental(F)


def ransac_fundamental(pts1, pts2, threshold: float = 1.0, confidence: float = 0.999,
                       max_iters: int = 2000, batch_size: int = 64, seed: int | None = 0,
                       generator: torch.Generator | None = None, return_iterations: bool = False):
    """RANSAC for F with the normalised 8-point algorithm as its minimal solver (H&Z alg. 11.4).

    Repeat: draw 8 matches at random, fit F to them, count as inliers the matches whose Sampson
    distance (root, px) is below ``threshold``, keep the F with most inliers. After each round the
    number of rounds still needed is updated from the best inlier ratio ``w`` (H&Z eq. 4.18):
    ``k = log(1 - confidence) / log(1 - w^8)``. Finally F is refit on all inliers (8-point), the
    inliers are recounted with it, and it is refit once more.

    Hypotheses are drawn ``batch_size`` at a time and solved as one batch. The batches are small,
    so the loop runs on one torch thread (restored afterwards): intra-op threads only add
    synchronisation there, which costs 10x on a busy machine.

    Args:
        pts1, pts2: ``(N, 2)`` pixels, ``N >= 8``; threshold: inlier Sampson distance in px.
        seed: seeds a fresh ``torch.Generator`` (ignored if ``generator`` is given).
    Returns:
        F ``(3, 3)`` (unit norm), inliers ``(N,)`` bool, and with ``return_iterations`` the number
        of minimal samples drawn. numpy in -> numpy out.
    """
    is_np = isinstance(pts1, np.ndarray) or isinstance(pts2, np.ndarray)
    if is_np:
        pts1, pts2 = _to_torch(pts1), _to_torch(pts2)
    x1, x2 = _check_pair(pts1, pts2)
    if x1.dim() != 2:
        raise ValueError(f"ransac_fundamental takes one pair of point sets (N, 2), got {tuple(pts1.shape)}")
    n = x1.shape[0]
    if n < 8:
        raise ValueError(f"RANSAC for F needs at least 8 matches, got {n}")
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if max_iters < 1 or batch_size < 1:
        raise ValueError(f"max_iters and batch_size must be >= 1, got {max_iters} and {batch_size}")
    x1 = (x1[:, :2] / x1[:, 2:]).detach()
    x2 = (x2[:, :2] / x2[:, 2:]).detach()
    if generator is None:
        generator = torch.Generator(device="cpu")
        generator.manual_seed(0 if seed is None else seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        F, inl, iters = _ransac_loop(x1, x2, float(threshold) ** 2, confidence, max_iters, batch_size,
                                     generator)
    finally:
        torch.set_num_threads(threads)
    out = (F, inl, iters) if return_iterations else (F, inl)
    return to_numpy(out) if is_np else out


def _ransac_loop(x1: Tensor, x2: Tensor, thr2: float, confidence: float, max_iters: int,
                 batch_size: int, generator: torch.Generator) -> tuple[Tensor, Tensor, int]:
    n = x1.shape[0]
    best_count, best_F = -1, None
    needed, it = max_iters, 0
    while it < min(needed, max_iters):
        b = min(batch_size, max_iters - it)
        idx = torch.rand(b, n, generator=generator).argsort(dim=1)[:, :8].to(x1.device)
        Fs = _eight_point(x1[idx], x2[idx], None, True)  # (b, 3, 3)
        d = sampson_distance(x1.expand(b, n, 2), x2.expand(b, n, 2), Fs)  # (b, n)
        counts = (d < thr2).sum(1)
        k = int(counts.argmax())
        if int(counts[k]) > best_count:
            best_count, best_F = int(counts[k]), Fs[k]
            w = best_count / n
            if w >= 1.0:
                needed = 0
            elif w > 0:
                needed = math.ceil(math.log(1 - confidence) / math.log(max(1 - w ** 8, 1e-300)))
        it += b
    F = best_F
    for _ in range(2):  # refit on inliers, recount, refit
        inl = sampson_distance(x1, x2, F) < thr2
        if int(inl.sum()) < 8:
            break
        F = _eight_point(x1[inl], x2[inl], None, True)
    return F, sampson_distance(x1, x2, F) < thr2, it


def _cofactor(M: Tensor) -> Tensor:
    """Cofactor matrix of ``(*, 3, 3)``: its rows are cross products of the rows of M."""
    r0, r1, r2 = M.unbind(-2)
    return torch.stack([torch.linalg.cross(r1, r2, dim=-1), torch.linalg.cross(r2, r0, dim=-1),
                        torch.linalg.cross(r0, r1, dim=-1)], dim=-2)


@numpy_io
def seven_point(pts1, pts2, rtol: float = 1e-9, imag_tol: float = 1e-8) -> tuple[Tensor, Tensor]:
    """The 7-point algorithm: the 1 or 3 fundamental matrices through 7 matches (H&Z sec. 11.1.2).

    1. Hartley-normalise both point sets (as :func:`eight_point`) and build the ``7 x 9`` system
       ``A f = 0`` (H&Z eq. 11.3). Its null space is 2-dimensional, spanned by ``F1, F2`` (the two
       last right singular vectors of A), so ``F = a F1 + b F2``.
    2. ``det(a F1 + b F2) = 0`` (rank 2) is a homogeneous cubic in ``(a, b)``, H&Z's
       ``det(a F1 + (1 - a) F2) = 0`` up to the parametrisation:
       ``det F1 a^3 + tr(adj(F1) F2) a^2 b + tr(adj(F2) F1) a b^2 + det F2 b^3``. It has 1 or 3
       real roots (ratios ``a / b``, solved as the eigenvalues of the companion matrix, in the
       variable whose leading coefficient is larger, then polished by Newton steps); a root is real
       when its imaginary part is below ``imag_tol`` times ``max(1, |root|)``.
    3. Each root gives one F; undo the normalisation, ``F = T2^T F T1``.

    Return type: the solutions are stacked in a fixed-size tensor padded with NaN, plus their count
    (OpenCV instead stacks them as a ``(3 k, 3)`` array). With more than 7 matches the two smallest
    right singular vectors are used (a least-squares null space).

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels, ``N >= 7`` (exactly 7 for the minimal solver).
        rtol: the system is degenerate when its 7th singular value is below ``rtol`` times its first.
    Returns:
        F ``(*, 3, 3, 3)``: ``F[..., i, :, :]`` for ``i < count`` are the solutions (unit Frobenius
        norm, sign fixed by :func:`normalize_fundamental`, in no particular order), the rest NaN;
        count ``(*,)`` int64, 1 or 3.
    Raises:
        ValueError: fewer than 7 matches, NaN/inf, mismatched shapes, or a degenerate sample: the
            rank of the 7-point system is below 7 (coplanar scene points or a pure rotation, where
            every ``F = H^-T [v]_x`` fits, or repeated / collinear points), so F is not determined.
    """
    x1, x2 = _check_matches(pts1, pts2, 7, "the 7-point algorithm")
    dtype = x1.dtype
    x1, x2 = x1.double(), x2.double()  # the cubic's roots need float64 whatever the input dtype
    T1, T2 = _hartley_normalisation(x1, None), _hartley_normalisation(x2, None)
    A = _epipolar_design(_apply_similarity(T1, x1), _apply_similarity(T2, x2))
    S, Vh = _right_singular(A)
    if (S[..., 6] <= rtol * S[..., 0]).any():
        ratio = float((S[..., 6] / S[..., 0]).min())
        raise ValueError(f"degenerate 7-point sample: the 7-point system has rank < 7 (sigma7 / sigma1 "
                         f"= {ratio:.2g} <= {rtol:g}); coplanar scene points (or a pure rotation) fit a "
                         "3-parameter family of F, so F is not determined. Use points off the plane "
                         "or estimate a homography (homography_dlt)")
    F1, F2 = Vh[..., 7, :].unflatten(-1, (3, 3)), Vh[..., 8, :].unflatten(-1, (3, 3))
    d3, d0 = torch.linalg.det(F1), torch.linalg.det(F2)
    d2, d1 = (_cofactor(F1) * F2).sum((-1, -2)), (_cofactor(F2) * F1).sum((-1, -2))
    # h(a, b) = d3 a^3 + d2 a^2 b + d1 a b^2 + d0 b^3; solve for a/b (F = z F1 + F2) when |d3| >= |d0|,
    # else for b/a (F = F1 + z F2): the leading coefficient is then the larger one.
    in_a = d3.abs() >= d0.abs()
    c = torch.where(in_a.unsqueeze(-1), torch.stack([d3, d2, d1, d0], -1), torch.stack([d0, d1, d2, d3], -1))
    b = c[..., 1:] / c[..., :1]  # monic z^3 + b0 z^2 + b1 z + b2
    comp = torch.zeros(*b.shape[:-1], 3, 3, dtype=b.dtype, device=b.device)
    comp[..., 0, :] = -b
    comp[..., 1, 0] = 1.0
    comp[..., 2, 1] = 1.0
    z = torch.linalg.eigvals(comp)  # (*, 3) complex
    real = z.imag.abs() <= imag_tol * z.abs().clamp_min(1.0)
    zr = z.real
    for _ in range(2):  # Newton polish of the (real parts of the) roots
        p = ((zr + b[..., :1]) * zr + b[..., 1:2]) * zr + b[..., 2:]
        dp = (3 * zr + 2 * b[..., :1]) * zr + b[..., 1:2]
        zr = torch.where(dp.abs() > 0, zr - p / torch.where(dp == 0, torch.ones_like(dp), dp), zr)
    order = torch.sort((~real).to(torch.int8), dim=-1, stable=True).indices  # real roots first
    zr, real = zr.gather(-1, order), real.gather(-1, order)
    zz = zr[..., None, None]
    F = torch.where(in_a[..., None, None, None], zz * F1.unsqueeze(-3) + F2.unsqueeze(-3),
                    F1.unsqueeze(-3) + zz * F2.unsqueeze(-3))  # (*, 3, 3, 3)
    F = normalize_fundamental(T2.transpose(-1, -2).unsqueeze(-3) @ F @ T1.unsqueeze(-3))
    F = torch.where(real[..., None, None], F, torch.full_like(F, float("nan")))
    return F.to(dtype), real.sum(-1)


@numpy_io
def fundamental_nullity(pts1, pts2, rtol: float = 1e-8) -> tuple[Tensor, Tensor]:
    """How many F fit the matches: the null space of the (Hartley-normalised) 8-point system.

    For matches in general position ``A f = 0`` (H&Z eq. 11.3) has a 1-dimensional null space: F is
    determined up to scale. When all scene points lie on a plane (or the cameras share a centre),
    ``x2 = H x1`` for a homography H and every ``F = H^-T [v]_x`` (any v) fits: the null space has
    dimension >= 3 and the 8-point algorithm returns an arbitrary member of it (H&Z sec. 11.9).

    Args:
        pts1, pts2: ``(*, N, 2|3)`` pixels, ``N >= 8``; rtol: threshold on ``sigma_i / sigma_1``.
    Returns:
        nullity ``(*,)`` int64: the number of singular values ``<= rtol * sigma_1`` (1 for general
        noise-free matches, >= 3 for coplanar ones; noise makes them small but not zero, so
        look at the values), and s ``(*, 9)`` float64: the singular values divided by the largest,
        descending (with N = 8 the 9th is 0 by construction).
    """
    x1, x2 = _check_matches(pts1, pts2, 8, "fundamental_nullity")
    x1, x2 = x1.double(), x2.double()
    T1, T2 = _hartley_normalisation(x1, None), _hartley_normalisation(x2, None)
    S, _ = _right_singular(_epipolar_design(_apply_similarity(T1, x1), _apply_similarity(T2, x2)))
    s = S / S[..., :1].clamp_min(torch.finfo(S.dtype).tiny)
    return (s <= rtol).sum(-1), s


