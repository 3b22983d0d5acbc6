"""The batch-last 8-point path (``helpers.geometry._batch_last``; large CPU batches, no gradients)
against a reference SVD solve and the LAPACK path, on well-conditioned and near-degenerate batches."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_geometry import plane_scene, random_scenes

from helpers import geometry as g
from helpers.geometry import _batch_last as BL
from helpers.geometry import solvers as S
from helpers.geometry._core import _apply_similarity, _epipolar_design, _hartley_normalisation

BATCH = max(BL._BATCH_LAST_MIN_BATCH, 300)  # large enough for eight_point to take the batch-last path


def reference_eight_point(p1, p2, w=None, normalize=True):
    """H&Z alg. 11.1 as written: the SVD of the (weighted) design matrix, an SVD for rank 2."""
    x1, x2 = torch.as_tensor(p1, dtype=torch.float64), torch.as_tensor(p2, dtype=torch.float64)
    w = None if w is None else torch.as_tensor(w, dtype=torch.float64)
    if normalize:
        T1, T2 = _hartley_normalisation(x1, w), _hartley_normalisation(x2, w)
        x1, x2 = _apply_similarity(T1, x1), _apply_similarity(T2, x2)
    A = _epipolar_design(x1, x2)
    if w is not None:
        A = A * w.sqrt()[..., None]
    f = torch.linalg.svd(A, full_matrices=False)[2][..., -1, :]
    F = g.rank2_projection(f.reshape(*A.shape[:-2], 3, 3))
    if normalize:
        F = T2.transpose(-1, -2) @ F @ T1
    return g.normalize_fundamental(F).numpy()


def up_to_sign(A, B):
    """Largest entry difference of unit-norm F's (batched), whichever sign fits each."""
    return np.minimum(np.abs(A - B).max((-2, -1)), np.abs(A + B).max((-2, -1)))


@pytest.fixture
def took_batch_last(monkeypatch):
    """Counts the calls of the batch-last path (so that a test knows which path it tested)."""
    calls = []
    inner = S._eight_point_batch_last

    def spy(*args):
        calls.append(args[0].shape)
        return inner(*args)

    monkeypatch.setattr(S, "_eight_point_batch_last", spy)
    return calls


def test_batch_last_matches_reference_svd(took_batch_last):
    K, T, X, p1, p2, F = random_scenes(BATCH, 40, seed=70, noise_px=0.5)
    Fe = g.eight_point(p1, p2)
    assert len(took_batch_last) == 1 and Fe.shape == (BATCH, 3, 3) and Fe.dtype == np.float64
    d = up_to_sign(Fe, reference_eight_point(p1, p2))
    assert np.median(d) < 1e-14 and d.max() < 1e-9, (np.median(d), d.max())  # measured 9e-17, 7e-11
    np.testing.assert_allclose(Fe, S._eight_point_lapack(torch.tensor(p1), torch.tensor(p2), None, True),
                               atol=1e-9)  # the same sign convention (normalize_fundamental)
    # noise-free, exactly 8 and 40 matches: the true F
    for n in (8, 40):
        K, T, X, q1, q2, Ft = random_scenes(BATCH, n, seed=71)
        assert up_to_sign(g.eight_point(q1, q2), Ft).max() < 1e-8


def test_batch_last_options(took_batch_last):
    K, T, X, p1, p2, F = random_scenes(BATCH, 30, seed=72, noise_px=1.0)
    w = np.random.default_rng(72).uniform(0, 1, (BATCH, 30))
    w[:, :5] = 0.0  # zero weight == leaving the match out
    d = up_to_sign(g.eight_point(p1, p2, weights=w), reference_eight_point(p1, p2, w))
    assert d.max() < 1e-9, d.max()  # measured 3e-11
    d = up_to_sign(g.eight_point(p1, p2, normalize=False), reference_eight_point(p1, p2, normalize=False))
    assert np.median(d) < 1e-11, np.median(d)  # measured 6e-14: unnormalised is badly conditioned
    # float32 in, float32 out (solved in float64); leading batch dimensions
    F32 = g.eight_point(torch.tensor(p1, dtype=torch.float32), torch.tensor(p2, dtype=torch.float32))
    assert F32.dtype == torch.float32
    d = up_to_sign(F32.double().numpy(), reference_eight_point(p1.astype(np.float32), p2.astype(np.float32)))
    assert d.max() < 1e-6, d.max()  # measured 3e-8
    Fb = g.eight_point(torch.tensor(p1).reshape(2, BATCH // 2, 30, 2), torch.tensor(p2).reshape(2, BATCH // 2, 30, 2))
    assert Fb.shape == (2, BATCH // 2, 3, 3)
    np.testing.assert_array_equal(Fb.reshape(BATCH, 3, 3).numpy(), g.eight_point(p1, p2))
    assert len(took_batch_last) == 5
    # homogeneous input (*, N, 3)
    h1, h2 = (np.concatenate([p, np.ones_like(p[..., :1])], -1) * 2.0 for p in (p1, p2))
    np.testing.assert_allclose(g.eight_point(h1, h2), g.eight_point(p1, p2), atol=1e-12)


def test_batch_last_threads_agree():
    K, T, X, p1, p2, F = random_scenes(2 * BL._PAIRS_PER_THREAD, 8, seed=73, noise_px=0.5)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = g.eight_point(p1, p2)
        torch.set_num_threads(2)  # the batch split across two Python threads
        two = g.eight_point(p1, p2)
    finally:
        torch.set_num_threads(threads)
    d = up_to_sign(one, two)  # the same solve per pair; BLAS sums in an order that depends on alignment
    assert np.median(d) < 1e-14 and d.max() < 1e-12, (np.median(d), d.max())  # measured 0, 3e-16


def test_batch_last_near_degenerate(took_batch_last):
    # coplanar scene points: a 3-dimensional null space (H&Z sec. 11.9). Inverse iteration does not
    # converge there; the eigh fallback returns some member of the family, which fits the matches.
    K, T, X, p1, p2, n, d = plane_scene(BATCH, 30, seed=74)
    Fe = g.eight_point(p1, p2)
    assert np.isfinite(Fe).all()
    assert g.sampson_distance(p1, p2, Fe, squared=False).max() < 1e-6
    np.testing.assert_allclose(np.linalg.norm(Fe, axis=(1, 2)), 1.0)
    # nearly planar (the plane's points plus a little depth noise): agrees with the reference
    K, T, X, p1, p2, n, d = plane_scene(BATCH, 30, seed=75, noise_px=0.05)
    q1, q2 = p1.copy(), p2.copy()
    q2[:, :6] += np.random.default_rng(75).normal(0, 2.0, (BATCH, 6, 2))  # six matches off the plane
    dd = up_to_sign(g.eight_point(q1, q2), reference_eight_point(q1, q2))
    assert np.median(dd) < 1e-12 and np.quantile(dd, 0.99) < 1e-8, (np.median(dd), dd.max())  # 8e-15, 7e-11
    # a point exactly at the centroid (zero distance) and repeated matches: finite, as the reference
    K, T, X, p1, p2, F = random_scenes(BATCH, 12, seed=76, noise_px=0.5)
    p1[:, -1] = p1[:, :-1].mean(1)  # the last point at the others' mean, i.e. at the centroid of all 12
    p2[:, 6:9], p1[:, 6:9] = p2[:, 3:6], p1[:, 3:6]
    dd = up_to_sign(g.eight_point(p1, p2), reference_eight_point(p1, p2))
    assert np.isfinite(dd).all() and np.median(dd) < 1e-13 and dd.max() < 1e-8, (np.median(dd), dd.max())
    assert len(took_batch_last) == 3


def test_rank2_batch_last_matches_svd():
    rng = np.random.default_rng(77)
    cases = [(1.0, 0.5), (1.0, 1e-3), (1.0, 0.0), (0.3, 0.1), (0.01, 1e-3), (0.01, 0.0099999),
             (0.5, 0.5), (1.0, 1.0)]  # (sigma2, sigma3) with sigma1 = 1: the last three nearly degenerate
    for s2, s3 in cases:
        U = np.linalg.qr(rng.normal(size=(200, 3, 3)))[0]
        V = np.linalg.qr(rng.normal(size=(200, 3, 3)))[0]
        F = U @ np.diag([1.0, s2, s3]) @ V.transpose(0, 2, 1)
        ours = BL._rank2_batch_last(np.ascontiguousarray(F.reshape(200, 9).T)).T.reshape(200, 3, 3)
        ref = g.rank2_projection(F)
        assert np.linalg.svd(ours, compute_uv=False)[:, 2].max() < 1e-14
        if s2 != s3:  # unique only when sigma2 > sigma3
            assert np.abs(ours - ref).max() < 1e-12, (s2, s3, np.abs(ours - ref).max())


def test_smallest_eigenvector_batch_last():
    rng = np.random.default_rng(78)
    Q = np.linalg.qr(rng.normal(size=(6, 9, 9)))[0]
    lam = np.sort(rng.uniform(1, 10, (6, 9)), axis=1)
    lam[:3, 0] = 1e-6  # well separated
    lam[3, 0] = 0.0  # exactly singular (noise-free 8 points)
    lam[4, :2] = 1e-3  # two equal smallest eigenvalues: any vector of their plane is an answer
    lam[5, 0] = 0.5 * lam[5, 1]  # slow convergence (ratio 0.5): left to the caller's fallback
    M = Q @ (lam[..., None] * Q.transpose(0, 2, 1))
    v, bad = BL._smallest_eigenvector_batch_last(M.transpose(1, 2, 0).copy())
    assert bad.tolist() == [5]
    for i in range(5):  # an eigenvector of the smallest eigenvalue
        np.testing.assert_allclose(M[i] @ v[:, i], lam[i, 0] * v[:, i], atol=1e-12)
    ref = np.linalg.eigh(M)[1][..., 0]
    for i in range(4):
        assert min(np.abs(v[:, i] - ref[i]).max(), np.abs(v[:, i] + ref[i]).max()) < 1e-9


def test_batch_last_errors_and_gradients():
    K, T, X, p1, p2, F = random_scenes(BATCH, 10, seed=79, noise_px=0.5)
    bad = p1.copy()
    bad[7, 3, 1] = np.nan
    with pytest.raises(ValueError, match="pts1 contains 1 NaN or inf"):
        g.eight_point(bad, p2)
    bad = p2.copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="pts2 contains 1 NaN or inf"):
        g.eight_point(p1, bad)
    with pytest.raises(ValueError, match="overflows float64"):  # finite points, infinite moments
        g.eight_point(p1 * 1e160, p2 * 1e160)
    with pytest.raises(ValueError, match="at least 8 matches, got 7"):
        g.eight_point(p1[:, :7], p2[:, :7])
    with pytest.raises(ValueError, match="weights must be non-negative"):
        g.eight_point(p1, p2, weights=-np.ones((BATCH, 10)))
    # points that require gradients take the (differentiable) LAPACK path, with the same result
    x1 = torch.tensor(p1, requires_grad=True)
    Fe = g.eight_point(x1, torch.tensor(p2))
    g.sampson_distance(x1.detach(), torch.tensor(p2), Fe).mean().backward()
    assert torch.isfinite(x1.grad).all() and x1.grad.abs().sum() > 0
    np.testing.assert_allclose(Fe.detach().numpy(), g.eight_point(p1, p2), atol=1e-9)
