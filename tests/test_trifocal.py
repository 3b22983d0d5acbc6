"""The trifocal tensor: transfer, F's from T, consistency and compatibility, OpenCV cross-check; the probe
loss on rendered triplets, probe training on a toy problem, and the chapter's claims on planted curves."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from helpers import geometry as geo
from helpers.experiments import probing as pr
from helpers.experiments import trifocal as tf

torch.set_num_threads(1)
H = W = 64


def _rot(aa: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(aa)
    k = aa / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def toy_triplet(seed: int = 0, m: int = 40):
    """Three cameras (view 0 not at the world origin) seeing random points: K (3, 3, 3), T (3, 3, 4), pts (3, m, 2)."""
    rng = np.random.default_rng(seed)
    Ks, Ts = [], []
    for v in range(3):
        f = rng.uniform(60, 90)
        Ks.append(np.array([[f, 0, (W - 1) / 2 + rng.normal(0, 2)], [0, f, (H - 1) / 2 + rng.normal(0, 2)], [0, 0, 1]]))
        R = _rot(rng.normal(0, 0.15, 3) + 1e-9)
        c = rng.normal(0, 0.6, 3) + np.array([0.0, 0, -0.2])
        Ts.append(np.hstack([R, (-R @ c)[:, None]]))
    X = np.stack([rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400), rng.uniform(4, 7, 400)], 1)
    pts = np.stack([geo.project(K, T, X) for K, T in zip(Ks, Ts)])
    ok = ((pts >= 0) & (pts <= W - 1)).all(-1).all(0)
    return np.stack(Ks), np.stack(Ts), pts[:, ok][:, :m], X[ok][:m]


def _cameras(K, T):
    return [torch.as_tensor(K[v] @ T[v]) for v in range(3)]


def _same_up_to_scale(A, B) -> float:
    a, b = torch.as_tensor(A).flatten(), torch.as_tensor(B).flatten()
    return float((a @ b).abs() / (a.norm() * b.norm()))


def test_transfer_is_exact_and_incidences_vanish():
    K, T, pts, _ = toy_triplet(0)
    P0, P1, P2 = _cameras(K, T)
    Tt = geo.trifocal_from_cameras(P0, P1, P2)
    F01 = geo.fundamental_from_cameras(K[0], T[0], K[1], T[1])
    x0, x1, x2 = (torch.as_tensor(p) for p in pts)
    err = geo.transfer_error(Tt, x0, x1, x2, F01)
    assert err.max() < 1e-6
    l1 = geo.perpendicular_lines(x0, x1, F01)
    l2 = geo.perpendicular_lines(x0, x2, geo.fundamental_from_cameras(K[0], T[0], K[2], T[2]))
    assert geo.point_line_line(Tt, x0, l1, l2).abs().max() < 1e-9
    assert geo.point_point_point(Tt, x0, x1, x2).abs().max() < 1e-9
    # a wrong third point breaks both the incidence and the transfer
    assert geo.point_point_point(Tt, x0, x1, x2 + 2.0).abs().amax((-1, -2)).min() > 1e-6
    assert geo.transfer_error(Tt, x0, x1, x2 + 2.0, F01).min() > 2.0


def test_transfer_matches_opencv_triangulation_and_projection():
    K, T, pts, _ = toy_triplet(1)
    P0, P1, P2 = (p.numpy() for p in _cameras(K, T))
    Xh = cv2.triangulatePoints(P0, P1, pts[0].T.astype(np.float64), pts[1].T.astype(np.float64))
    x2_cv = (P2 @ Xh)
    x2_cv = (x2_cv[:2] / x2_cv[2]).T
    Tt = geo.trifocal_from_cameras(P0, P1, P2)
    x2_t = geo.transfer_point(Tt, pts[0], pts[1], geo.fundamental_from_cameras(K[0], T[0], K[1], T[1]))
    x2_t = (x2_t[:, :2] / x2_t[:, 2:]).numpy()
    assert np.abs(x2_t - x2_cv).max() < 1e-6
    assert np.abs(x2_t - pts[2]).max() < 1e-6


def test_fundamentals_from_T_equal_those_from_cameras():
    K, T, pts, _ = toy_triplet(2)
    Fs = geo.fundamentals_from_trifocal(geo.trifocal_from_cameras(*_cameras(K, T)))
    for (i, j), F in Fs.items():
        assert _same_up_to_scale(F, geo.fundamental_from_cameras(K[i], T[i], K[j], T[j])) > 1 - 1e-10
        assert geo.sampson_distance(pts[i], pts[j], F, squared=False).max() < 1e-6
    # a pair's F does not fit another pair's points (the test can fail)
    assert geo.sampson_distance(pts[0], pts[2], Fs[(0, 1)], squared=False).median() > 0.5


def test_transfer_error_is_invariant_to_the_scale_of_T():
    K, T, pts, _ = toy_triplet(3)
    Tt = geo.trifocal_from_cameras(*_cameras(K, T))
    noisy = Tt + 1e-3 * torch.randn(3, 3, 3, dtype=torch.float64)      # a non-zero error to compare
    F01 = geo.fundamental_from_cameras(K[0], T[0], K[1], T[1])
    e = geo.transfer_error(noisy, pts[0], pts[1], pts[2], F01)
    assert e.mean() > 1e-3
    for c in (-3.7, 1e-4, 250.0):
        assert torch.allclose(geo.transfer_error(c * noisy, pts[0], pts[1], pts[2], F01), e, atol=1e-9)


def test_dehomogenize_by_hand():
    xh = torch.tensor([[[2.0, 4.0, 2.0], [-3.0, 6.0, -3.0]],          # (1, 2) and (1, -2), any scale or sign
                       [[3.0, 0.0, 4e-7], [3.0, 0.0, -4e-7]]],        # near infinity: |z| / |xh| < eps
                      dtype=torch.float64)
    x = geo.dehomogenize(xh)
    assert x.shape == (2, 2, 2)
    assert torch.allclose(x[0], torch.tensor([[1.0, 2.0], [1.0, -2.0]], dtype=torch.float64), rtol=0, atol=1e-12)
    # unit norm first (3 / |xh| = 1 up to 1e-14), then z replaced by eps = 1e-6 with its sign: x = +-1e6
    assert torch.allclose(x[1], torch.tensor([[1e6, 0.0], [-1e6, 0.0]], dtype=torch.float64), rtol=1e-12)
    assert torch.allclose(geo.dehomogenize(torch.tensor([0.0, 5.0, 0.0])), torch.tensor([0.0, 1e6]))  # z = 0: +eps
    assert torch.allclose(geo.dehomogenize(torch.tensor([3.0, 0.0, 4e-7], dtype=torch.float64), eps=1e-8),
                          torch.tensor([3.0 / 4e-7, 0.0], dtype=torch.float64), rtol=1e-12)      # beyond eps: x / z


def test_consistency_and_compatibility_pass_for_a_tensor_and_fail_when_perturbed():
    K, T, _, _ = toy_triplet(4)
    Tt = geo.trifocal_from_cameras(*_cameras(K, T))
    gt = {(i, j): geo.fundamental_from_cameras(K[i], T[i], K[j], T[j]) for i, j in tf.PAIRS}
    assert float(geo.trifocal_consistency(Tt)) < 1e-9
    assert geo.epipolar_compatibility(gt[(0, 1)], gt[(0, 2)], gt[(1, 2)]).max() < 1e-9
    Fs = geo.fundamentals_from_trifocal(Tt)
    assert geo.epipolar_compatibility(Fs[(0, 1)], Fs[(0, 2)], gt[(1, 2)]).max() < 1e-9
    bad = Tt + 0.02 * torch.randn(3, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert float(geo.trifocal_consistency(bad)) > 1e-3
    Fb = geo.fundamentals_from_trifocal(bad)
    assert geo.epipolar_compatibility(Fb[(0, 1)], Fb[(0, 2)], gt[(1, 2)]).max() > 1e-4
    # F's of another triplet's cameras are not compatible with this one's F12
    K2, T2, _, _ = toy_triplet(5)
    other = {(i, j): geo.fundamental_from_cameras(K2[i], T2[i], K2[j], T2[j]) for i, j in tf.PAIRS}
    assert geo.epipolar_compatibility(other[(0, 1)], other[(0, 2)], gt[(1, 2)]).max() > 1e-3


def test_normalised_coordinates_give_the_same_pixel_error():
    K, T, pts, _ = toy_triplet(6)
    Tt = geo.trifocal_from_cameras(*_cameras(K, T))
    noisy = Tt + 1e-3 * torch.randn(3, 3, 3, dtype=torch.float64)
    s = 2.0 / max(H, W)
    N = torch.tensor([[s, 0, -s * (W - 1) / 2], [0, s, -s * (H - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    F01 = torch.as_tensor(geo.fundamental_from_cameras(K[0], T[0], K[1], T[1]))
    Ninv = torch.linalg.inv(N)
    xn = [(torch.cat([torch.as_tensor(p), torch.ones(len(p), 1, dtype=torch.float64)], 1) @ N.T)[:, :2] for p in pts]
    e_px = geo.transfer_error(noisy, pts[0], pts[1], pts[2], F01)
    e_n = geo.transfer_error(geo.transform_trifocal(noisy, N, N, N), *xn, Ninv.T @ F01 @ Ninv) / s
    assert torch.allclose(e_px, e_n, rtol=1e-6, atol=1e-9)


def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="P2 must have shape"):
        geo.trifocal_from_cameras(torch.eye(3, 4), torch.eye(3), torch.eye(3, 4))
    with pytest.raises(ValueError, match="T must have shape"):
        geo.transfer_point(torch.zeros(3, 9), np.zeros((2, 2)), np.zeros((2, 2)), np.eye(3))


@pytest.fixture(scope="module")
def rendered():
    from helpers.data.synthetic.scenes import render_triplet

    return [render_triplet("mug", 0, "medium", "middle", resolution=40), render_triplet("chair", 1, "small", "left",
                                                                                       resolution=40)]


def test_targets_of_a_rendered_triplet_score_zero_for_the_true_tensor(rendered):
    pts, valid, count = tf.triplet_points(rendered, num_points=32, seed=0)
    assert (count > 32).all()
    fs = pr.FeatureSet(torch.zeros(2, 1, 3, 1), torch.zeros(2, 3, 2, 1, 2), torch.ones(2, 3, 1, dtype=torch.bool),
                       torch.stack([torch.stack([torch.as_tensor(geo.fundamental_from_cameras(
                           s.K[i], s.extrinsics[i], s.K[j], s.extrinsics[j])) for i, j in tf.PAIRS]) for s in rendered]),
                       torch.as_tensor(np.stack([s.K for s in rendered])),
                       torch.as_tensor(np.stack([s.extrinsics for s in rendered])),
                       torch.tensor([[40, 40], [40, 40]]), list(tf.PAIRS))
    tg = tf.make_triplet_targets(fs, pts, valid)
    d = tf._transfer_px(tg.T[None].double(), tf.TripletTargets(*(v.double() for v in tg.__dict__.values())))
    assert float(d[valid[None]].max()) < 1e-2             # px: float32 depth, exact geometry
    swapped = tg.T.flip(0)                                  # the other triplet's tensor is wrong here
    d2 = tf._transfer_px(swapped[None].double(), tf.TripletTargets(*(v.double() for v in tg.__dict__.values())))
    assert float(d2[valid[None]].median()) > 0.5


def _toy_targets(n: int, seed: int, m: int = 24):
    Ks, Ts, P_all = [], [], []
    pts = torch.zeros(n, 3, m, 2, dtype=torch.float64)
    for k in range(n):
        K, T, p, _ = toy_triplet(100 * seed + k, m)
        Ks.append(K); Ts.append(T)
        pts[k, :, :p.shape[1]] = torch.as_tensor(p)
    K, T = torch.as_tensor(np.stack(Ks)), torch.as_tensor(np.stack(Ts))
    F = torch.stack([torch.stack([geo.fundamental_from_cameras(K[:, i], T[:, i], K[:, j], T[:, j])
                                  for i, j in tf.PAIRS], 1)])[0]
    fs = pr.FeatureSet(torch.zeros(n, 1, 3, 1), torch.zeros(n, 3, 2, 1, 2), torch.ones(n, 3, 1, dtype=torch.bool),
                       F, K, T, torch.tensor([[H, W]] * n), list(tf.PAIRS))
    return tf.make_triplet_targets(fs, pts.float(), torch.ones(n, m, dtype=torch.bool))


def test_a_probe_on_informative_features_beats_noise_and_the_constant():
    tr, va = _toy_targets(256, 0, m=16), _toy_targets(48, 1, m=16)
    gen = torch.Generator().manual_seed(0)
    def feats(tg):      # probe 0 reads the true T_n, probe 1 noise (it can only memorise)
        return torch.stack([tg.T, torch.randn(len(tg), 27, generator=gen)])
    Tc = tf.fit_constant_T(tr, va, candidates=8, keep=2, steps=30, seed=0)
    trained = tf.train_trifocal_probes(feats(tr), tr, feats(va), va, kind="linear", epochs=20, lr=3e-2,
                                       batch_size=32, init_T=Tc, seed=0)
    res = tf.evaluate_trifocal_probes(trained, feats(va), va)
    const = tf.evaluate_trifocal_probes(tf.constant_tensor_probe(Tc), torch.zeros(1, len(va), 1), va)
    assert res["median"][0] < 0.75 * res["median"][1]
    assert res["median"][0] < 0.75 * const["median"][0]


def test_claims_on_planted_curves():
    rng = np.random.default_rng(0)
    n, L = 40, 8
    groups = [f"s{k // 4}" for k in range(n)]
    def curve(drop):      # per-triplet errors: 10 px before the drop layer, 2 px from it on
        base = np.where(np.arange(L)[:, None] < drop, 10.0, 2.0)
        return base + rng.uniform(0, 0.5, (L, n))
    const, twin = np.full(n, 10.0) + rng.uniform(0, 0.5, n), np.full((L, n), 10.0) + rng.uniform(0, 0.5, (L, n))
    same = tf.trifocal_claims(curve(3), const, twin, curve(3), const, twin, {"tri": 6, "pair": 6}, groups)
    assert {e.key: e.verdict for e in same}["ch12.same_layers"] == "reproduced"
    apart = tf.trifocal_claims(curve(2), const, twin, curve(6), const, twin, {"tri": 6, "pair": 6}, groups)
    assert {e.key: e.verdict for e in apart}["ch12.same_layers"] == "not reproduced"
    flat = tf.trifocal_claims(twin, const, twin, curve(3), const, twin, {"tri": 6, "pair": 6}, groups)
    v = {e.key: e.verdict for e in flat}
    assert v["ch12.readable"] != "reproduced" and v["ch12.same_layers"] == "inconclusive"
