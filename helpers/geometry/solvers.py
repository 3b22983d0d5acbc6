"""Estimating F from matches: the (weighted) normalised 8-point algorithm, RANSAC, the 7-point
algorithm and the planar degeneracy of the 8-point system (H&Z ch. 11).
"""

from __future__ import annotations

import concurrent.futures
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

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
    iteration, a closed-form rank-2 step): on 10k sets of 64 matches ~8x faster than a loop of
    ``cv2.findFundamentalMat(FM_8POINT)`` on one thread, ~11x on two (benchmarks/bench_geometry.py).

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
    if weights is None and _use_batch_last(x1, x2, None):
        return _eight_point_batch_last(x1, x2, None, normalize)  # checks finiteness on its way
    _check_finite(x1, "pts1")
    _check_finite(x2, "pts2")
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
        return _eight_point_batch_last(x1, x2, w, normalize)
    return _eight_point_lapack(x1, x2, w, normalize)


def _eight_point_lapack(x1: Tensor, x2: Tensor, w: Tensor | None, normalize: bool) -> Tensor:
    """The 8-point on checked ``(*, N, 2)`` points with batched LAPACK calls (Cholesky inverse
    iteration, 3 x 3 SVD): differentiable, and the faster path for small batches."""
    if normalize:
        T1, T2 = _hartley_normalisation(x1, w), _hartley_normalisation(x2, w)
        x1 = x1 * T1[..., 0:1, 0:1] + T1[..., :2, 2].unsqueeze(-2)  # T1 applied to (x, y, 1)
        x2 = x2 * T2[..., 0:1, 0:1] + T2[..., :2, 2].unsqueeze(-2)
    one = torch.ones_like(x1[..., :1])
    x1, x2 = torch.cat([x1, one], -1), torch.cat([x2, one], -1)
    # Row of A for f = F flattened row-major: x2^T F x1 = sum_ij x2_i x1_j F_ij (H&Z eq. 11.3),
    # i.e. (u2 u1, u2 v1, u2, v2 u1, v2 v1, v2, u1, v1, 1).
    A = (x2.unsqueeze(-1) * x1.unsqueeze(-2)).flatten(-2)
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


# ----------------------------------------------------------------------------------------------
# Large batches on the CPU: the same steps with the batch as the last dimension, in numpy.
#
# Per pair the work is tiny (moments of 2 x N coordinates, the smallest eigenvector of a 9 x 9
# matrix, the rank-2 step of a 3 x 3), so batched LAPACK calls spend their time in per-matrix
# overhead (Cholesky + 6 solves ~1.5 us per pair, a 3 x 3 SVD ~2 us, eigh ~6 us) and the (B, N, 9)
# design matrix in memory traffic. Here A^T A is assembled from the 6 x 6 cross moments of each
# image's quadratic monomials (one small GEMM per pair; the design matrix is never formed), and
# every small matrix is stored batch-last, ``(rows, cols, B)``, so that each step of an L D L^T
# factorisation, of a triangular solve and of the closed-form rank-2 projection is one elementwise
# op over all B pairs. numpy rather than torch: on these shapes its per-op overhead is ~3x lower,
# its transposing copy, sqrt and batched small GEMM (OpenBLAS) are 1.5-2.5x faster, and it releases
# the GIL, so that the batch can be split across ``torch.get_num_threads()`` threads. All in
# float64 (what the agreement with OpenCV needs), no autograd: points or weights that require
# gradients take the LAPACK path.

_BATCH_LAST_MIN_BATCH = 256  # below ~150 pairs its fixed cost (~400 small ops) exceeds the LAPACK path's
_MOMENT_CHUNK = 512  # pairs per pass of the moment computation: its buffers stay in cache
_PAIRS_PER_THREAD = 2048  # a thread's share must outweigh the fixed cost (~2 ms on one core)
# The monomials of one image's centred points (u, v) are (u^2, uv, v^2, u, v, 1): the power of the
# scale each carries (index into (s^2, s, 1)), and which of them is x_i x_k for x = (u, v, 1).
_MONOMIAL_POWER = (0, 0, 0, 1, 1, 2)
_MONOMIAL_OF = ((0, 1, 3), (1, 2, 4), (3, 4, 5))
# A^T A [3 i + j, 3 k + l] = sum_n x2_i x1_j x2_k x1_l = C[mono(i, k), mono(j, l)], C the 6 x 6
# cross moments sum_n m2_a m1_c of the two images' monomials, flattened row-major
_ATA_FROM_MOMENTS = np.array([_MONOMIAL_OF[i][k] * 6 + _MONOMIAL_OF[j][l]
                              for i in range(3) for j in range(3) for k in range(3) for l in range(3)])


def _use_batch_last(x1: Tensor, x2: Tensor, w: Tensor | None) -> bool:
    tensors = [t for t in (x1, x2, w) if t is not None]
    batch = x1.numel() // max(x1.shape[-1] * x1.shape[-2], 1)
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    on_cpu = all(t.device.type == "cpu" for t in tensors)
    return batch >= _BATCH_LAST_MIN_BATCH and on_cpu and not needs_grad


class _NotFinite(ValueError):
    """NaN or inf in the moments: from NaN / inf points, or (finite points) from an overflow."""


def _eight_point_batch_last(x1: Tensor, x2: Tensor, w: Tensor | None, normalize: bool) -> Tensor:
    """:func:`eight_point` on checked ``(*, N, 2)`` CPU points, batch-last (see above); raises on
    NaN / inf points. Agrees with :func:`_eight_point_lapack` to rounding
    (tests/test_geometry_solvers.py). With ``torch.get_num_threads() > 1`` the batch is split across
    up to as many threads (at least ``_PAIRS_PER_THREAD`` pairs each)."""
    shape, dtype, n = x1.shape[:-2], x1.dtype, x1.shape[-2]
    p1, p2 = (t.detach().reshape(-1, n, 2).double().numpy() for t in (x1, x2))
    wn = None if w is None else w.detach().reshape(-1, n).double().numpy()
    B = p1.shape[0]
    threads = max(min(torch.get_num_threads(), B // _PAIRS_PER_THREAD), 1)
    bounds = np.linspace(0, B, threads + 1).astype(int)

    def part(k: int) -> np.ndarray:
        a, b = bounds[k], bounds[k + 1]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # NaN / inf: raised below
            return _eight_point_batch_last_flat(p1[a:b], p2[a:b], None if wn is None else wn[a:b], normalize)

    try:
        if threads == 1:
            F = part(0)
        else:
            with concurrent.futures.ThreadPoolExecutor(threads) as pool:
                F = np.concatenate(list(pool.map(part, range(threads))), axis=1)
    except _NotFinite:
        _check_finite(x1, "pts1")
        _check_finite(x2, "pts2")
        raise ValueError("the 8-point system overflows float64: the points are too large") from None
    return torch.from_numpy(np.ascontiguousarray(F.T)).reshape(*shape, 3, 3).to(dtype)


def _eight_point_batch_last_flat(x1: np.ndarray, x2: np.ndarray, w: np.ndarray | None,
                                 normalize: bool) -> np.ndarray:
    """The batch-last path on ``(B, N, 2)`` float64 points: unit-norm F ``(9, B)``, row-major."""
    moments, scale, centroid = _monomial_moments(x1, x2, w, normalize)  # (36, B), (2, B), (2, 2, B)
    if not math.isfinite(moments.sum()):  # NaN and inf reach the moments: look at the points only then
        raise _NotFinite
    M = moments[_ATA_FROM_MOMENTS].reshape(9, 9, -1)  # A^T W A of the normalised points
    f, bad = _smallest_eigenvector_batch_last(M)
    if len(bad):  # factorisation failed or slow convergence (nearly equal smallest eigenvalues)
        Mb = torch.from_numpy(moments[:, bad][_ATA_FROM_MOMENTS].reshape(9, 9, -1).transpose(2, 0, 1))
        f[:, bad] = torch.linalg.eigh(Mb)[1][..., :, 0].T.numpy()
    F = _rank2_batch_last(f).reshape(3, 3, -1)
    if normalize:  # F = T2^T F T1 with T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]
        t = -scale[:, None] * centroid  # (image, xy, B)
        F[:, 2] += F[:, 0] * t[0, 0] + F[:, 1] * t[0, 1]
        F[:, :2] *= scale[0]
        F[2] += F[0] * t[1, 0] + F[1] * t[1, 1]
        F[:2] *= scale[1]
    return _normalize_fundamental_batch_last(F.reshape(9, -1))


def _normalize_fundamental_batch_last(F: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """:func:`normalize_fundamental` of ``F (9, B)``: unit Frobenius norm, the first of the
    largest-magnitude entries positive."""
    a = np.abs(F)
    top = a.max(0)
    value = F[8]
    for k in range(7, -1, -1):  # downwards, so that the first of equal magnitudes wins
        value = np.where(a[k] == top, F[k], value)
    return F * (np.where(value < 0, -1.0, 1.0) / np.maximum(np.sqrt((F * F).sum(0)), eps))


def _monomial_moments(x1: np.ndarray, x2: np.ndarray, w: np.ndarray | None, normalize: bool
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cross moments ``C (36, B)``: ``C[6 a + c] = sum_n w_n m2_a m1_c`` over the monomials
    ``m = (u^2, uv, v^2, u, v, 1)`` of each image's Hartley-normalised points (raw points when not
    ``normalize``), and each image's normalisation: scale ``(2, B)`` and centroid ``(2, xy, B)``.

    Computed in chunks of pairs (buffers that stay in cache), laid out ``(monomial, pair, point)``
    so that every op is contiguous, from the centred points; the scale is applied to C afterwards
    (exact: the monomials of ``s p`` are ``s^degree`` times those of ``p``).
    """
    B, N = x1.shape[:2]
    wsum = None if w is None else np.maximum(w.sum(-1), 1e-12)
    C = np.empty((6, 6, B))
    centroid = np.zeros((2, 2, B))
    dist = np.empty((2, B))  # sums of (weighted) distances to the centroid
    m = max(min(B, _MOMENT_CHUNK), 1)
    Q = np.empty((2, 5, m, N))  # (image, monomial but 1, pair, point)
    r = np.empty((2, m, N))
    ones = np.ones(N)
    for a in range(0, B, m):
        b = min(B, a + m)
        q, rk = Q[:, :, : b - a], r[:, : b - a]
        wk = None if w is None else w[a:b]
        for i, x in enumerate((x1[a:b], x2[a:b])):
            uv = q[i, 3:5]
            np.copyto(uv, x.transpose(2, 0, 1))  # copy, then centre: 5 % faster than at once
            if normalize:
                c = uv @ ones / N if wk is None else (uv * wk) @ ones / wsum[a:b]
                centroid[i, :, a:b] = c
                uv -= c[..., None]
        np.multiply(q[:, 3:4], q[:, 3:5], out=q[:, 0:2])  # u^2, uv of both images
        np.multiply(q[:, 4], q[:, 4], out=q[:, 2])  # v^2
        if normalize:
            np.sqrt(np.add(q[:, 0], q[:, 2], out=rk), out=rk)
            np.matmul(rk if wk is None else rk * wk, ones, out=dist[:, a:b])
        # the monomial 1 by sums: a 5 x 5 GEMM per pair and two GEMVs beat a 6 x 6 GEMM
        q2 = q[1] if wk is None else q[1] * wk
        np.matmul(q2.transpose(1, 0, 2), q[0].transpose(1, 2, 0), out=C[:5, :5, a:b].transpose(2, 0, 1))
        np.matmul(q2, ones, out=C[:5, 5, a:b])
        np.matmul(q[0] if wk is None else q[0] * wk, ones, out=C[5, :5, a:b])
        C[5, 5, a:b] = N if wk is None else wk.sum(-1)
    C = C.reshape(36, B)
    if not normalize:
        return C, np.ones((2, B)), centroid
    scale = math.sqrt(2.0) / np.maximum(dist / (N if w is None else wsum), 1e-12)
    power = np.stack([scale * scale, scale, np.ones_like(scale)], 1)[:, _MONOMIAL_POWER]  # (2, 6, B)
    C *= (power[1][:, None] * power[0][None]).reshape(36, B)
    return C, scale, centroid


def _smallest_eigenvector_batch_last(M: np.ndarray, tol: float = 1e-13, iters: int = 5,
                                     more_iters: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit eigenvector ``(n, B)`` of the smallest eigenvalue of each symmetric PSD ``M (n, n, B)``
    (overwritten), and the indices ``(k,)`` where it did not converge (for a fallback).

    As :func:`_smallest_eigenvector`: inverse iteration with ``M + 1e-13 tr(M) I`` factorised once
    (here ``L D L^T``, unit-lower L), converged when ``|M v - (v^T M v) v| <= tol tr(M)``. After
    ``iters`` solves the pairs that have not converged (~1 % of noisy 64-point sets) continue on their
    own for up to ``more_iters`` more; those still left (~0.3 %) are for the caller's eigh (~6 us per
    matrix, while a solve on a handful of pairs costs ~0.1 ms of op overhead).
    """
    n, B = M.shape[0], M.shape[-1]
    diag = np.einsum("iib->bi", M)  # (B, n) view
    scale = np.maximum(diag.sum(-1), 1e-300)  # trace >= lambda_max
    shift = 1e-13 * scale
    diag += shift[:, None]
    inv_pivot, ok = _ldl_batch_last(M)
    # start: L^-T y for a generic y, i.e. M^-1 (L D y): half a step from the generic vector L D y
    v = np.repeat((np.ones(n) / math.sqrt(n) + 1e-3 * np.arange(n))[:, None], B, axis=1)
    _substitute(_triangular_views(M), _vector_views(v), np.empty((n - 1, B)), forward=False)
    v /= np.sqrt((v * v).sum(0))
    v, done = _inverse_iteration(M, inv_pivot, v, shift, scale, tol, iters)
    done &= ok  # a failed factorisation goes to the fallback
    pending = np.flatnonzero(~done & ok)
    if len(pending):  # iterate on copies of theirs alone
        Lp, dp, vp, shp, scp = M[..., pending], inv_pivot[:, pending], v[:, pending], shift[pending], scale[pending]
        for k in range(more_iters):
            vp, donep = _inverse_iteration(Lp, dp, vp, shp, scp, tol, 1)
            v[:, pending] = vp
            done[pending] = donep
            if k + 1 == more_iters or donep.all():
                break
            keep = ~donep
            pending, Lp, dp, vp, shp, scp = (pending[keep], Lp[..., keep], dp[:, keep], vp[:, keep],
                                             shp[keep], scp[keep])
    return v, np.flatnonzero(~done)


def _inverse_iteration(L: np.ndarray, inv_pivot: np.ndarray, v: np.ndarray, shift: np.ndarray,
                       scale: np.ndarray, tol: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` solves ``v <- (L D L^T)^-1 v`` (``L D L^T = M + shift I`` from
    :func:`_ldl_batch_last`), then ``v / |v|`` and whether ``|M v - (v^T M v) v| <= tol scale``."""
    factor = _triangular_views(L)
    buffers = (v.copy(), np.empty_like(v))
    views = tuple(_vector_views(b) for b in buffers)
    tmp = np.empty((v.shape[0] - 1, v.shape[1]))
    for k in range(steps):
        prev, v = buffers[k % 2], buffers[(k + 1) % 2]
        np.copyto(v, prev)
        _substitute(factor, views[(k + 1) % 2], tmp, forward=True)
        v *= inv_pivot
        _substitute(factor, views[(k + 1) % 2], tmp, forward=False)
    norm = np.sqrt((v * v).sum(0))
    v /= norm
    Mv = prev / norm - shift * v  # (M + shift) v = prev / norm: M v without a matrix product
    Mv -= (v * Mv).sum(0) * v
    return v, (Mv * Mv).sum(0) <= (tol * scale) ** 2


def _ldl_batch_last(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-place ``A = L D L^T`` of ``A (n, n, B)`` (no pivoting): the strict lower triangle becomes
    the unit-lower L, the diagonal D (the upper triangle is left alone). Returns ``1 / D (n, B)`` and
    whether each A was positive definite ``(B,)`` (elsewhere the result is garbage)."""
    n, B = A.shape[0], A.shape[-1]
    inv_pivot = np.empty((n, B))
    tmp = np.empty((n - 1, B))
    for j in range(n):
        np.divide(1.0, A[j, j], out=inv_pivot[j])
        col = A[j + 1:, j]
        unit = col * inv_pivot[j]
        for i in range(j + 1, n):  # row i of the trailing lower triangle (half the work of the block)
            t = np.multiply(col[: i - j], unit[i - j - 1], out=tmp[: i - j])
            np.subtract(A[i, j + 1:i + 1], t, out=A[i, j + 1:i + 1])
        col[...] = unit
    return inv_pivot, (np.einsum("iib->bi", A) > 0).all(-1)


# Triangular solves on (n, B) vectors, two ops per row. The views are made once (slicing costs a
# good part of an op on a row).
def _triangular_views(L: np.ndarray) -> tuple:
    n = L.shape[0]
    return [L[i + 1:, i] for i in range(n)], [L[i, :i] for i in range(n)]


def _vector_views(b: np.ndarray) -> tuple:
    n = b.shape[0]
    return list(b), [b[i + 1:] for i in range(n)], [b[:i] for i in range(n)]


def _substitute(factor: tuple, b: tuple, tmp: np.ndarray, forward: bool) -> None:
    """``b <- L^-1 b`` (forward) or ``b <- L^-T b`` in place, L unit-lower (views from the two
    functions above; ``tmp (n - 1, B)`` scratch)."""
    below, left = factor
    rows, tails, heads = b
    n = len(rows)
    if forward:
        for i in range(n - 1):
            t = np.multiply(below[i], rows[i], out=tmp[: n - 1 - i])
            np.subtract(tails[i], t, out=tails[i])
    else:
        for i in range(n - 1, 0, -1):
            t = np.multiply(left[i], rows[i], out=tmp[:i])
            np.subtract(heads[i], t, out=heads[i])


def _rank2_batch_last(F: np.ndarray, gap_rtol: float = 1e-3) -> np.ndarray:
    """Closest rank-2 matrices (:func:`rank2_projection`) of ``F (9, B)`` (row-major, batch-last).

    ``F - (F v) v^T`` with ``v`` the right singular vector of the smallest singular value: the
    eigenvector of the smallest eigenvalue ``l3`` of ``S = F^T F``, found in closed form (Smith's
    trigonometric solution of the characteristic cubic, then the largest column of the adjugate of
    ``S - l3 I``). Squaring F costs accuracy when the two smallest eigenvalues are close
    (``l2 - l3 < gap_rtol l1``): those take the SVD.
    """
    f = F.reshape(3, 3, -1)
    S = np.einsum("ijb,ikb->jkb", f, f)  # F^T F (3, 3, B)
    s00, s01, s02, s11, s12, s22 = S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2]
    q = (s00 + s11 + s22) / 3
    a, b, c = s00 - q, s11 - q, s22 - q
    p = np.sqrt((a * a + b * b + c * c + 2 * (s01 * s01 + s02 * s02 + s12 * s12)) / 6)
    det = a * (b * c - s12 * s12) - s01 * (s01 * c - s12 * s02) + s02 * (s01 * s12 - b * s02)
    phi = np.arccos(np.clip(det / (2 * np.maximum(p, 1e-300) ** 3), -1.0, 1.0)) / 3
    l1 = q + 2 * p * np.cos(phi)
    l3 = q + 2 * p * np.cos(phi + 2 * math.pi / 3)
    gap = 2 * math.sqrt(3.0) * p * np.sin(phi)  # l2 - l3
    # v: the column of adj(S - l3 I) = (l1 - l3)(l2 - l3) v v^T with the largest diagonal entry
    r00, r11, r22 = s00 - l3, s11 - l3, s22 - l3
    a00, a11, a22 = r11 * r22 - s12 * s12, r00 * r22 - s02 * s02, r00 * r11 - s01 * s01
    a01, a02, a12 = s02 * s12 - s01 * r22, s01 * s12 - s02 * r11, s01 * s02 - r00 * s12
    first = (a00 >= a11) & (a00 >= a22)
    second = ~first & (a11 >= a22)
    v = np.stack([np.where(first, a00, np.where(second, a01, a02)),
                  np.where(first, a01, np.where(second, a11, a12)),
                  np.where(first, a02, np.where(second, a12, a22))])
    v /= np.maximum(np.sqrt((v * v).sum(0)), 1e-300)
    out = f - (f * v).sum(1)[:, None] * v  # F - (F v) v^T
    bad = np.flatnonzero(~(gap >= gap_rtol * l1))  # also NaN
    if len(bad):
        out[..., bad] = rank2_projection(torch.from_numpy(f[..., bad].transpose(2, 0, 1))).numpy().transpose(1, 2, 0)
    return out.reshape(9, -1)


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


