"""The normalised 8-point algorithm for large batches on the CPU: the steps of
:func:`helpers.geometry.eight_point` with the batch as the last dimension, in numpy.

Per pair the work is tiny (moments of 2 x N coordinates, the smallest eigenvector of a 9 x 9
matrix, the rank-2 step of a 3 x 3), so batched LAPACK calls spend their time in per-matrix
overhead (Cholesky + 6 solves ~1.5 us per pair, a 3 x 3 SVD ~2 us, eigh ~6 us) and the (B, N, 9)
design matrix in memory traffic. Here A^T A is assembled from the 6 x 6 cross moments of each
image's quadratic monomials (one small GEMM per pair; the design matrix is never formed), and
every small matrix is stored batch-last, ``(rows, cols, B)``, so that each step of an L D L^T
factorisation, of a triangular solve and of the closed-form rank-2 projection is one elementwise
op over all B pairs. numpy rather than torch: on these shapes its per-op overhead is ~3x lower,
its transposing copy, sqrt and batched small GEMM (OpenBLAS) are 1.5-2.5x faster, and it releases
the GIL, so that the batch can be split across ``torch.get_num_threads()`` threads. All in
float64 (what the agreement with OpenCV needs), no autograd: points or weights that require
gradients take the LAPACK path.

Used by :func:`helpers.geometry.solvers.eight_point` (which checks shapes and weights; the points'
finiteness is checked here, from the moments, so that valid input costs no extra pass); tested against
its LAPACK path and a reference SVD solve in tests/test_geometry_solvers.py.
"""

from __future__ import annotations

import concurrent.futures
import math

import numpy as np
import torch
from torch import Tensor

from helpers.geometry._core import _check_finite
from helpers.geometry.epipolar import normalize_fundamental, rank2_projection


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
    NaN / inf points. Agrees with ``solvers._eight_point_lapack`` to rounding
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
    return normalize_fundamental(torch.from_numpy(np.ascontiguousarray(F.T)).reshape(*shape, 3, 3)).to(dtype)


def _eight_point_batch_last_flat(x1: np.ndarray, x2: np.ndarray, w: np.ndarray | None,
                                 normalize: bool) -> np.ndarray:
    """The batch-last path on ``(B, N, 2)`` float64 points: F ``(9, B)``, row-major, not yet normalised."""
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
    return F.reshape(9, -1)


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


def _smallest_eigenvector_batch_last(M: np.ndarray, tol: float = 1e-13, iters: int = 5
                                     ) -> tuple[np.ndarray, np.ndarray]:
    """Unit eigenvector ``(n, B)`` of the smallest eigenvalue of each symmetric PSD ``M (n, n, B)``
    (overwritten), and the indices ``(k,)`` where it did not converge (for a fallback).

    As ``solvers._smallest_eigenvector``: inverse iteration with ``M + 1e-13 tr(M) I`` factorised once
    (here ``L D L^T``, unit-lower L), converged when ``|M v - (v^T M v) v| <= tol tr(M)``. After
    ``iters`` solves the pairs that have not converged (~1 % of noisy 64-point sets) continue on their
    own for one more; those still left (~0.3 %) are for the caller's eigh (~6 us per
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
    if len(pending):  # one more solve, on copies of theirs alone
        v[:, pending], done[pending] = _inverse_iteration(M[..., pending], inv_pivot[:, pending], v[:, pending],
                                                          shift[pending], scale[pending], tol, 1)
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
    cos = np.cos(np.arccos(np.clip(det / (2 * np.maximum(p, 1e-300) ** 3), -1.0, 1.0)) / 3)
    sin = np.sqrt(np.maximum(1.0 - cos * cos, 0.0))  # the angle is in [0, pi / 3]; np.sin is slow
    l1 = q + 2 * p * cos
    l3 = q - p * (cos + math.sqrt(3.0) * sin)  # q + 2 p cos(angle + 2 pi / 3)
    gap = 2 * math.sqrt(3.0) * p * sin  # l2 - l3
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
