"""helpers.geometry against OpenCV and numpy on the same inputs (random seeded scenes)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from helpers import geometry as g


def random_scenes(batch: int, n: int, seed: int = 0, noise_px: float = 0.0, focal_mm=None):
    """`batch` random two-camera scenes: cameras on a sphere of radius 3-5 looking at the unit cube,
    `n` points inside it. Returns numpy K (B,2,3,3), T (B,2,3,4), X (B,n,3), pts1, pts2 (B,n,2), F."""
    rng = np.random.default_rng(seed)
    W, H = 640, 480
    Ks, Ts = [], []
    for _ in range(batch):
        f = rng.uniform(24, 100, 2) if focal_mm is None else np.full(2, focal_mm)
        K = g.intrinsics_from_focal(f, W, H)
        d = rng.normal(size=(2, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        eye = d * rng.uniform(3, 5, (2, 1)) * f[:, None] / 40  # keep the cube in the image
        T = g.look_at(eye, rng.uniform(-0.1, 0.1, (2, 3)), np.array([0.0, 0.0, 1.0]))
        Ks.append(K)
        Ts.append(T)
    K, T = np.stack(Ks), np.stack(Ts)
    X = rng.uniform(-0.5, 0.5, (batch, n, 3))
    p1 = g.project(K[:, 0], T[:, 0], X)
    p2 = g.project(K[:, 1], T[:, 1], X)
    F = g.fundamental_from_cameras(K[:, 0], T[:, 0], K[:, 1], T[:, 1])
    if noise_px:
        p1 = p1 + rng.normal(0, noise_px, p1.shape)
        p2 = p2 + rng.normal(0, noise_px, p2.shape)
    return K, T, X, p1, p2, F


def same_up_to_scale(A, B):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.abs(A - B).max(), np.abs(A + B).max())


# --------------------------------------------------------------------------- cameras
def test_intrinsics_from_focal():
    K = g.intrinsics_from_focal(50.0, 640, 480)
    assert isinstance(K, np.ndarray) and K.dtype == np.float64  # plain numbers in -> numpy out
    Kt = g.intrinsics_from_focal(torch.tensor([50.0], dtype=torch.float32), 640, 480)
    assert isinstance(Kt, torch.Tensor) and Kt.shape == (1, 3, 3) and Kt.dtype == torch.float32
    np.testing.assert_allclose(K, [[50 / 36 * 640, 0, 319.5], [0, 50 / 36 * 640, 239.5], [0, 0, 1]])
    Kb = g.intrinsics_from_focal(np.array([24.0, 100.0]), 64, 32)
    assert isinstance(Kb, np.ndarray) and Kb.shape == (2, 3, 3)
    np.testing.assert_allclose(Kb[:, 0, 0], [24 / 36 * 64, 100 / 36 * 64])


def test_look_at_opencv_axes():
    eye = np.array([[0.0, -4.0, 0.0], [3.0, 1.0, 2.0]])
    T = g.look_at(eye, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    R, t = T[..., :3], T[..., 3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", R, eye) + t, 0, atol=1e-12)  # centre -> 0
    K = g.intrinsics_from_focal(35.0, 640, 480)
    # the target lands on the principal point, a point above it (world +z) lands higher (smaller y)
    pts = g.project(K, T, np.array([[[0.0, 0, 0], [0, 0, 0.3], [0.3, 0, 0]]] * 2))
    np.testing.assert_allclose(pts[:, 0], [[319.5, 239.5]] * 2, atol=1e-9)
    assert (pts[:, 1, 1] < 239.5).all()
    assert pts[0, 2, 0] > 319.5  # camera at -y looking at +y: world +x is to its right
    with pytest.raises(ValueError, match="parallel"):
        g.look_at(np.array([0.0, 0, 4]), np.zeros(3), np.array([0.0, 0, 1]))


def test_relative_pose_and_angles():
    K, T, X, p1, p2, F = random_scenes(4, 10)
    R, t = g.relative_pose(T[:, 0], T[:, 1])
    Xc1 = np.einsum("bij,bnj->bni", T[:, 0, :, :3], X) + T[:, 0, None, :, 3]
    Xc2 = np.einsum("bij,bnj->bni", T[:, 1, :, :3], X) + T[:, 1, None, :, 3]
    np.testing.assert_allclose(np.einsum("bij,bnj->bni", R, Xc1) + t[:, None], Xc2, atol=1e-12)
    # rotation angle against OpenCV's Rodrigues vector norm
    ang = g.rotation_angle_deg(T[:, 0, :, :3], T[:, 1, :, :3])
    ref = [np.degrees(np.linalg.norm(cv2.Rodrigues(r)[0])) for r in R]
    np.testing.assert_allclose(ang, ref, atol=1e-6)
    # two cameras looking at the origin from orthogonal directions: 90 degrees between optical axes
    T2 = g.look_at(np.array([[4.0, 0, 0], [0, 4.0, 0]]), np.zeros(3), np.array([0.0, 0, 1]))
    assert abs(float(g.camera_angle_deg(T2[0], T2[1])) - 90.0) < 1e-9


def test_skew_and_essential():
    rng = np.random.default_rng(1)
    v, w = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    np.testing.assert_allclose(np.einsum("bij,bj->bi", g.skew(v), w), np.cross(v, w), atol=1e-12)
    K, T, X, p1, p2, F = random_scenes(3, 10)
    R, t = g.relative_pose(T[:, 0], T[:, 1])
    E = g.essential_from_pose(R, t)
    s = np.linalg.svd(E, compute_uv=False)  # E has singular values (|t|, |t|, 0), H&Z result 9.19
    np.testing.assert_allclose(s[:, 0], s[:, 1], rtol=1e-10)
    assert (s[:, 2] < 1e-12 * s[:, 0]).all()


# --------------------------------------------------------------------------- F and its errors
def test_fundamental_from_cameras_zero_sampson_batched():
    K, T, X, p1, p2, F = random_scenes(16, 200, seed=2)
    assert F.shape == (16, 3, 3)
    d = g.sampson_distance(p1, p2, F, squared=False)
    assert d.shape == (16, 200) and d.max() < 1e-6
    assert np.abs(g.algebraic_error(p1, p2, F)).max() < 1e-8
    assert g.singular_value_ratio(F).max() < 1e-12
    # the same through torch, float32 batched: tensors in, tensors out
    Ft = g.fundamental_from_cameras(*(torch.from_numpy(a).float() for a in (K[:, 0], T[:, 0], K[:, 1], T[:, 1])))
    assert isinstance(Ft, torch.Tensor) and Ft.dtype == torch.float32
    d32 = g.sampson_distance(torch.from_numpy(p1).float(), torch.from_numpy(p2).float(), Ft, squared=False)
    assert float(d32.max()) < 0.05


def test_sampson_matches_opencv():
    K, T, X, p1, p2, F = random_scenes(3, 50, seed=3, noise_px=2.0)
    ours = g.sampson_distance(p1, p2, F)
    for b in range(3):
        ref = [cv2.sampsonDistance(np.r_[a, 1.0][:, None], np.r_[c, 1.0][:, None], F[b])
               for a, c in zip(p1[b], p2[b])]
        np.testing.assert_allclose(ours[b], ref, rtol=1e-9)  # OpenCV's is the squared form too
    np.testing.assert_allclose(g.sampson_distance(p1, p2, F, squared=False), np.sqrt(ours))
    # homogeneous input and any scale of F give the same value; the algebraic error scales with F
    h1 = np.concatenate([p1, np.ones_like(p1[..., :1])], -1)
    np.testing.assert_allclose(g.sampson_distance(h1, p2, 7.0 * F), ours, rtol=1e-9)
    np.testing.assert_allclose(g.algebraic_error(p1, p2, 7.0 * F), 7.0 * g.algebraic_error(p1, p2, F))


def test_epipolar_lines_and_symmetric_distance_match_opencv():
    K, T, X, p1, p2, F = random_scenes(1, 30, seed=4, noise_px=1.5)
    p1, p2, F = p1[0], p2[0], F[0]
    l2 = g.epipolar_lines(p1, F, which=1)
    l1 = g.epipolar_lines(p2, F, which=2)
    np.testing.assert_allclose(l2, cv2.computeCorrespondEpilines(p1.reshape(-1, 1, 2), 1, F).reshape(-1, 3), atol=1e-9)
    np.testing.assert_allclose(l1, cv2.computeCorrespondEpilines(p2.reshape(-1, 1, 2), 2, F).reshape(-1, 3), atol=1e-9)
    d2 = (l2[:, :2] * p2).sum(1) + l2[:, 2]  # signed point-line distances (lines have a^2+b^2 = 1)
    d1 = (l1[:, :2] * p1).sum(1) + l1[:, 2]
    np.testing.assert_allclose(g.symmetric_epipolar_distance(p1, p2, F), d1 ** 2 + d2 ** 2, rtol=1e-9)
    # Sampson lies between the smaller one-sided distance^2 / 2 and the symmetric one
    s = g.sampson_distance(p1, p2, F)
    assert (s <= d1 ** 2 + d2 ** 2 + 1e-12).all()
    with pytest.raises(ValueError, match="which"):
        g.epipolar_lines(p1, F, which=0)


def test_epipoles_lie_on_all_lines():
    K, T, X, p1, p2, F = random_scenes(1, 20, seed=5)
    e1, e2 = g.epipoles(F[0])
    np.testing.assert_allclose(g.epipolar_lines(p2[0], F[0], which=2) @ e1, 0, atol=1e-9)
    np.testing.assert_allclose(g.epipolar_lines(p1[0], F[0], which=1) @ e2, 0, atol=1e-9)
    # the epipole in image 2 is camera 1's centre projected into camera 2
    C1 = -T[0, 0, :, :3].T @ T[0, 0, :, 3]
    e2_px = g.project(K[0, 1], T[0, 1], C1[None])[0]
    np.testing.assert_allclose(e2[:2] / e2[2], e2_px, rtol=1e-7)


def test_rank2_projection_vs_numpy():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(10, 3, 3))
    P = g.rank2_projection(A)
    U, S, Vt = np.linalg.svd(A)
    S[:, 2] = 0
    np.testing.assert_allclose(P, U @ (S[:, :, None] * Vt), atol=1e-12)
    assert (g.singular_value_ratio(P) < 1e-14).all()
    s = np.linalg.svd(A, compute_uv=False)
    np.testing.assert_allclose(g.singular_value_ratio(A), s[:, 2] / s[:, 0])
    # Frobenius distance to the projection is the smallest singular value (Eckart-Young)
    np.testing.assert_allclose(np.linalg.norm(A - P, axis=(1, 2)), s[:, 2], rtol=1e-10)


def test_normalize_fundamental():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(4, 3, 3))
    N = g.normalize_fundamental(A)
    np.testing.assert_allclose(np.linalg.norm(N, axis=(1, 2)), 1.0)
    np.testing.assert_allclose(g.normalize_fundamental(-3.0 * A), N, atol=1e-15)
    assert (N.reshape(4, 9)[np.arange(4), np.abs(N.reshape(4, 9)).argmax(1)] > 0).all()


# --------------------------------------------------------------------------- 8-point
def test_eight_point_matches_opencv():
    K, T, X, p1, p2, F = random_scenes(6, 64, seed=8, noise_px=1.0)
    ours = g.eight_point(p1, p2)  # batched
    assert ours.shape == (6, 3, 3)
    for b in range(6):
        ref, _ = cv2.findFundamentalMat(p1[b], p2[b], cv2.FM_8POINT)
        assert same_up_to_scale(ours[b], ref) < 1e-6
        np.testing.assert_allclose(ours[b], g.normalize_fundamental(ref), atol=1e-6)
    # exactly 8 matches, noise-free: recovers the true F
    exact = g.eight_point(random_scenes(1, 8, seed=9)[3][0], random_scenes(1, 8, seed=9)[4][0])
    np.testing.assert_allclose(exact, random_scenes(1, 8, seed=9)[5][0], atol=1e-8)


def test_eight_point_unnormalised_is_worse_under_noise():
    K, T, X, p1, p2, F = random_scenes(32, 100, seed=10, noise_px=1.0)
    _, _, _, c1, c2, _ = random_scenes(32, 100, seed=10)  # noise-free points to evaluate on
    err = {}
    for norm in (True, False):
        Fe = g.eight_point(p1.astype(np.float32), p2.astype(np.float32), normalize=norm)
        err[norm] = np.median(g.sampson_distance(c1, c2, Fe, squared=False))
    assert err[True] < 1.0 and err[False] > 2 * err[True], err


def test_eight_point_weights():
    K, T, X, p1, p2, F = random_scenes(2, 60, seed=11, noise_px=0.5)
    rng = np.random.default_rng(11)
    bad = np.zeros((2, 60), bool)
    bad[:, :15] = True
    p2o = np.where(bad[..., None], rng.uniform(0, 640, p2.shape), p2)
    w = (~bad).astype(np.float64)
    Fw = g.eight_point(p1, p2o, weights=w)
    Fi = np.stack([g.eight_point(p1[b][~bad[b]], p2o[b][~bad[b]]) for b in range(2)])
    np.testing.assert_allclose(Fw, Fi, atol=1e-9)  # zero weight == leaving the match out
    with pytest.raises(ValueError, match="weights must have shape"):
        g.eight_point(p1, p2, weights=w[:, :10])


def test_eight_point_gradient():
    K, T, X, p1, p2, F = random_scenes(2, 12, seed=12, noise_px=0.5)
    x1 = torch.tensor(p1, requires_grad=True)
    x2 = torch.tensor(p2)
    w = torch.rand(2, 12, dtype=torch.float64, requires_grad=True)
    Fe = g.eight_point(x1, x2, weights=w)
    loss = g.sampson_distance(x1.detach(), x2, Fe).mean()
    loss.backward()
    assert torch.isfinite(x1.grad).all() and x1.grad.abs().sum() > 0
    assert torch.isfinite(w.grad).all() and w.grad.abs().sum() > 0
    # analytic gradient of F w.r.t. the weights agrees with finite differences
    torch.autograd.gradcheck(lambda ww: g.eight_point(x1.detach()[:1], x2[:1], weights=ww),
                             (w.detach()[:1].clone().requires_grad_(),), eps=1e-6, atol=1e-5)


# --------------------------------------------------------------------------- RANSAC
@pytest.mark.parametrize("outlier_ratio", [0.3, 0.5])
def test_ransac_vs_magsac_with_outliers(outlier_ratio):
    for seed in range(3):
        K, T, X, p1, p2, F = random_scenes(1, 300, seed=20 + seed, noise_px=0.5)
        p1, p2, F = p1[0], p2[0], F[0]
        rng = np.random.default_rng(seed)
        out = rng.random(300) < outlier_ratio
        p2 = np.where(out[:, None], rng.uniform([0, 0], [640, 480], p2.shape), p2)
        Fr, inl = g.ransac_fundamental(p1, p2, threshold=1.5, seed=seed)
        Fm, inm = cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, 1.5, 0.999, 10000)
        clean = ~out
        err_ours = np.median(g.sampson_distance(p1[clean], p2[clean], Fr, squared=False))
        err_cv = np.median(g.sampson_distance(p1[clean], p2[clean], Fm, squared=False))
        assert err_ours < 0.6 and err_ours < 2 * err_cv + 0.1, (err_ours, err_cv)
        recall = (inl & clean).sum() / clean.sum()
        precision = (inl & clean).sum() / inl.sum()
        assert recall > 0.9 and precision > 0.9, (recall, precision)


def test_ransac_is_seeded():
    K, T, X, p1, p2, F = random_scenes(1, 100, seed=30, noise_px=0.5)
    p2 = p2[0].copy()
    p2[:30] = np.random.default_rng(0).uniform(0, 480, (30, 2))
    a = g.ransac_fundamental(p1[0], p2, seed=3)
    b = g.ransac_fundamental(p1[0], p2, seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[1].dtype == bool and a[1].shape == (100,)
    # adaptive iteration count: few samples with few outliers, the cap with many
    clean = g.ransac_fundamental(p1[0], g.project(*(np.asarray(v) for v in (K[0, 1], T[0, 1])), X[0]),
                                 return_iterations=True)[2]
    capped = g.ransac_fundamental(p1[0], np.random.default_rng(1).uniform(0, 480, (100, 2)),
                                  max_iters=256, return_iterations=True)[2]
    assert clean <= 64 and capped == 256


# --------------------------------------------------------------------------- degenerate input
def test_degenerate_inputs_raise():
    K, T, X, p1, p2, F = random_scenes(1, 20, seed=40)
    K1, T1 = K[0, 0], T[0, 0]
    T2 = T1.copy()
    T2[:, :3] = cv2.Rodrigues(np.array([0.1, 0.2, 0.0]))[0] @ T1[:, :3]
    T2[:, 3] = T2[:, :3] @ (T1[:, :3].T @ T1[:, 3])  # same centre, other rotation
    with pytest.raises(ValueError, match="coincident camera centres"):
        g.fundamental_from_cameras(K1, T1, K1, T2)
    with pytest.raises(ValueError, match="at least 8 matches, got 7"):
        g.eight_point(p1[0, :7], p2[0, :7])
    with pytest.raises(ValueError, match="at least 8 matches, got 5"):
        g.ransac_fundamental(p1[0, :5], p2[0, :5])
    bad = p1[0].copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        g.eight_point(bad, p2[0])
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        g.ransac_fundamental(bad, p2[0])
    with pytest.raises(ValueError, match=r"same shape, got \(20, 2\) and \(19, 2\)"):
        g.sampson_distance(p1[0], p2[0, :19], F[0])
    with pytest.raises(ValueError, match=r"F must have shape \(\*, 3, 3\), got \(3, 4\)"):
        g.sampson_distance(p1[0], p2[0], T1)
    with pytest.raises(ValueError, match=r"pts1 must have shape"):
        g.algebraic_error(p1[0, :, :1], p2[0, :, :1], F[0])
    with pytest.raises(TypeError, match="got list"):
        g.rank2_projection([[1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_smallest_eigenvector_fast_path_and_fallback():
    rng = np.random.default_rng(13)
    Q = np.linalg.qr(rng.normal(size=(6, 9, 9)))[0]
    lam = np.sort(rng.uniform(1, 10, (6, 9)), axis=1)
    lam[:3, 0] = 1e-6          # well separated: the Cholesky inverse-iteration path
    lam[3, 0] = 0.0            # exactly singular (noise-free 8 points)
    lam[4, :2] = 1e-3          # two equal smallest eigenvalues: no unique answer, falls back to eigh
    M = torch.tensor(Q @ (lam[..., None] * Q.transpose(0, 2, 1)))
    v = g._smallest_eigenvector(M)
    np.testing.assert_allclose(v.norm(dim=-1).numpy(), 1.0, rtol=1e-12)
    Mv = (M @ v.unsqueeze(-1))[..., 0].numpy()
    np.testing.assert_allclose(Mv, lam[:, :1] * v.numpy(), atol=1e-9)  # an eigenvector of lambda_min
    ref = torch.linalg.eigh(M)[1][..., 0].numpy()
    for i in (0, 1, 2, 3, 5):
        assert min(np.abs(v[i].numpy() - ref[i]).max(), np.abs(v[i].numpy() + ref[i]).max()) < 1e-9


def test_numpy_and_torch_mixed():
    K, T, X, p1, p2, F = random_scenes(1, 10, seed=60, noise_px=1.0)
    d_np = g.sampson_distance(p1, p2, F)
    assert isinstance(d_np, np.ndarray) and d_np.dtype == np.float64
    d_mixed = g.sampson_distance(p1, p2, torch.tensor(F, dtype=torch.float32))  # numpy takes the tensor's dtype
    assert isinstance(d_mixed, torch.Tensor) and d_mixed.dtype == torch.float32
    np.testing.assert_allclose(d_mixed.numpy(), d_np, rtol=1e-3)
