"""helpers.geometry against OpenCV and numpy on the same inputs (random seeded scenes)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from helpers import geometry as g
from helpers.geometry import solvers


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
    v = solvers._smallest_eigenvector(M)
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


# --------------------------------------------------------------------------- more two-view geometry
def plane_scene(batch: int, n: int, seed: int = 0, noise_px: float = 0.0):
    """`random_scenes` cameras looking at `n` points on a plane through the cube, tilted at random
    about the bisector of the two viewing directions (so neither camera sees it edge-on). Returns numpy
    K, T, X, pts1, pts2 as random_scenes, and the plane n^T X + d = 0 in camera-1 coordinates."""
    K, T, _, _, _, _ = random_scenes(batch, 1, seed=seed)
    rng = np.random.default_rng(seed + 1000)
    C = centres(T)  # (B, 2, 3); normals near the bisector of the two viewing directions
    view = C / np.linalg.norm(C, axis=-1, keepdims=True)
    nw = view.sum(1) + 0.3 * rng.normal(size=(batch, 3))
    nw /= np.linalg.norm(nw, axis=1, keepdims=True)
    a = rng.uniform(-0.1, 0.1, (batch, 3))
    basis = np.stack([np.linalg.svd(v[None])[2][1:] for v in nw])  # (B, 2, 3) spans the plane
    X = a[:, None] + np.einsum("bnk,bkj->bnj", rng.uniform(-0.5, 0.5, (batch, n, 2)), basis)
    p1, p2 = g.project(K[:, 0], T[:, 0], X), g.project(K[:, 1], T[:, 1], X)
    R1, t1 = T[:, 0, :, :3], T[:, 0, :, 3]
    n_cam = np.einsum("bij,bj->bi", R1, nw)  # world plane nw^T X - nw^T a = 0, moved to camera 1
    d_cam = -(nw * a).sum(1) - (n_cam * t1).sum(1)
    if noise_px:
        p1 = p1 + rng.normal(0, noise_px, p1.shape)
        p2 = p2 + rng.normal(0, noise_px, p2.shape)
    return K, T, X, p1, p2, n_cam, d_cam


def as_float32(*arrays):
    """OpenCV's findFundamentalMat / findHomography work on float32 points: give both sides those."""
    return tuple(a.astype(np.float32).astype(np.float64) for a in arrays)


def transfer(H, pts):
    q = np.einsum("...ij,...nj->...ni", H, np.concatenate([pts, np.ones_like(pts[..., :1])], -1))
    return q[..., :2] / q[..., 2:]


def test_decompose_essential_matches_opencv():
    K, T, X, p1, p2, F = random_scenes(8, 1, seed=50)
    R, t = g.relative_pose(T[:, 0], T[:, 1])
    E = g.essential_from_pose(R, t)
    Rs, ts = g.decompose_essential(E)
    assert Rs.shape == (8, 4, 3, 3) and ts.shape == (8, 4, 3)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ts, axis=-1), 1.0, atol=1e-12)
    worst = 0.0
    for b in range(8):
        R1, R2, tc = cv2.decomposeEssentialMat(E[b])
        ref = [(Rr, s * tc[:, 0]) for Rr in (R1, R2) for s in (1, -1)]
        hits = set()
        for k in range(4):  # every one of ours is one of OpenCV's, and all four are found
            d = [max(np.abs(Rs[b, k] - Rr).max(), np.abs(ts[b, k] - tr).max()) for Rr, tr in ref]
            hits.add(int(np.argmin(d)))
            worst = max(worst, min(d))
            assert same_up_to_scale(g.skew(ts[b, k]) @ Rs[b, k], E[b]) < 1e-12  # E ~ [t]_x R
        assert hits == {0, 1, 2, 3}
        # the true pose is one of the four
        assert min(np.abs(Rs[b, k] - R[b]).max() + np.abs(ts[b, k] - t[b] / np.linalg.norm(t[b])).max()
                   for k in range(4)) < 1e-12
    assert worst < 1e-12, worst
    Rt, tt = g.decompose_essential(torch.tensor(E, dtype=torch.float32))
    assert isinstance(Rt, torch.Tensor) and Rt.dtype == torch.float32 and tt.shape == (8, 4, 3)


def test_triangulate_points_matches_opencv():
    K, T, X, p1, p2, F = random_scenes(4, 60, seed=51)
    P1, P2 = g.projection_matrix(K[:, 0], T[:, 0]), g.projection_matrix(K[:, 1], T[:, 1])
    np.testing.assert_allclose(P1, K[:, 0] @ T[:, 0])
    Xe = g.triangulate_points(P1, P2, p1, p2)  # batched, noise-free: exact
    assert Xe.shape == (4, 60, 3)
    np.testing.assert_allclose(Xe, X, atol=1e-10)
    _, _, _, n1, n2, _ = random_scenes(4, 60, seed=51, noise_px=1.0)
    Xn = g.triangulate_points(P1, P2, n1, n2)
    for b in range(4):
        Q = cv2.triangulatePoints(P1[b], P2[b], n1[b].T, n2[b].T)
        Q = (Q[:3] / Q[3]).T
        assert np.abs(Xn[b] - Q).max() < 1e-9 * np.abs(Q).max()  # measured ~2e-14 relative
    assert np.abs(Xn - X).max() < 0.1  # 1 px of noise moves the points a little


def test_pose_from_essential_matches_recover_pose():
    K, T, X, p1, p2, F = random_scenes(6, 80, seed=52)
    R, t = g.relative_pose(T[:, 0], T[:, 1])
    E = g.essential_from_pose(R, t)
    Rp, tp, n = g.pose_from_essential(E, p1, p2, K[:, 0], K[:, 1])
    assert Rp.shape == (6, 3, 3) and tp.shape == (6, 3) and n.dtype == np.int64
    assert (n == 80).all()
    assert g.rotation_angle_deg(Rp, R).max() < 1e-4  # the true relative pose (t up to scale)
    np.testing.assert_allclose(tp, t / np.linalg.norm(t, axis=1, keepdims=True), atol=1e-10)
    for noise in (0.0, 0.5):
        _, _, _, q1, q2, _ = random_scenes(6, 80, seed=52, noise_px=noise)
        Fe = g.eight_point(q1, q2)
        Ee = np.einsum("bji,bjk,bkl->bil", K[:, 1], Fe, K[:, 0])  # E = K2^T F K1
        Rq, tq, nq = g.pose_from_essential(Ee, q1, q2, K[:, 0], K[:, 1])
        for b in range(6):  # different K per view: give OpenCV normalised coordinates
            h1 = g.project(np.eye(3), np.linalg.inv(K[b, 0]) @ np.eye(3, 4), np.c_[q1[b], np.ones(80)])
            h2 = g.project(np.eye(3), np.linalg.inv(K[b, 1]) @ np.eye(3, 4), np.c_[q2[b], np.ones(80)])
            cnt, Rc, tc, _ = cv2.recoverPose(Ee[b], h1, h2, np.eye(3))
            assert g.rotation_angle_deg(Rq[b], Rc) < 0.01 and np.abs(Rq[b] - Rc).max() < 1e-9
            assert tq[b] @ tc[:, 0] > 1 - 1e-12
            assert nq[b] == cnt
        assert g.rotation_angle_deg(Rq, R).max() < (1e-4 if noise == 0 else 5.0)  # 8-point E: ~1-3 deg
    # same K in both views: OpenCV takes the pixels and K directly
    K, T, X, p1, p2, F = random_scenes(1, 50, seed=53, noise_px=0.5, focal_mm=50.0)
    Ee = K[0, 1].T @ g.eight_point(p1[0], p2[0]) @ K[0, 0]
    Rq, tq, nq = g.pose_from_essential(Ee, p1[0], p2[0], K[0, 0], K[0, 1])
    cnt, Rc, tc, _ = cv2.recoverPose(Ee, p1[0], p2[0], K[0, 0])
    assert np.abs(Rq - Rc).max() < 1e-9 and tq @ tc[:, 0] > 1 - 1e-12 and nq == cnt


def test_seven_point_matches_opencv():
    worst, counts = 0.0, []
    for noise in (0.0, 1.0):
        K, T, X, p1, p2, F = random_scenes(10, 7, seed=54, noise_px=noise)
        a, b = as_float32(p1, p2)
        Fs, k = g.seven_point(a, b)  # batched
        assert Fs.shape == (10, 3, 3, 3) and k.shape == (10,)
        for i in range(10):
            ref, _ = cv2.findFundamentalMat(a[i], b[i], cv2.FM_7POINT)
            ref = ref.reshape(-1, 3, 3)  # OpenCV stacks the k solutions as (3k, 3)
            assert k[i] == len(ref)
            assert np.isnan(Fs[i, k[i]:]).all() and np.isfinite(Fs[i, :k[i]]).all()
            for r in ref:  # the same set, up to scale
                worst = max(worst, min(same_up_to_scale(Fs[i, j], r) for j in range(k[i])))
            for j in range(k[i]):
                assert np.abs(g.algebraic_error(a[i], b[i], Fs[i, j])).max() < 1e-10
                assert g.singular_value_ratio(Fs[i, j]) < 1e-12
            if noise == 0:  # in float64 the true F is one of the solutions
                Ft, kt = g.seven_point(p1[i], p2[i])
                assert min(same_up_to_scale(Ft[j], F[i]) for j in range(kt)) < 1e-7
        counts += list(k)
    assert worst < 1e-10, worst  # measured ~1e-13
    assert set(counts) == {1, 3}  # both cases occur on these seeds


def test_homography_dlt_matches_opencv():
    K, T, X, p1, p2, n, d = plane_scene(6, 40, seed=55)
    Ht = g.homography_from_plane(K[:, 0], T[:, 0], K[:, 1], T[:, 1], n, d)
    H = g.homography_dlt(p1, p2)  # batched, float64, exact: the plane's homography
    assert H.shape == (6, 3, 3)
    np.testing.assert_allclose(H, Ht, rtol=1e-7, atol=1e-9 * np.abs(Ht).max())
    np.testing.assert_allclose(g.homography_dlt(p1, p2, normalize=False), Ht, rtol=1e-5,
                               atol=1e-7 * np.abs(Ht).max())
    a, b = as_float32(p1, p2)
    Ha = g.homography_dlt(a, b)
    for i in range(6):  # exact points (up to float32 rounding)
        Hc, _ = cv2.findHomography(a[i], b[i], 0)
        assert np.abs(Ha[i] - Hc).max() < 1e-6 * np.abs(Hc).max()  # measured <= 1.2e-7
        assert np.abs(transfer(Ha[i], a[i]) - transfer(Hc, a[i])).max() < 1e-5  # px; measured <= 1.5e-6
    K, T, X, p1, p2, n, d = plane_scene(6, 50, seed=56, noise_px=0.5)
    a, b = as_float32(p1, p2)
    Ha = g.homography_dlt(a, b)
    for i in range(6):  # noisy: OpenCV refines the transfer error after its DLT, so the two differ a bit
        Hc, _ = cv2.findHomography(a[i], b[i], 0)
        assert np.abs(transfer(Ha[i], a[i]) - transfer(Hc, a[i])).max() < 0.5  # px; measured <= 0.23
        rms = [np.sqrt(((transfer(M, a[i]) - b[i]) ** 2).sum(1).mean()) for M in (Ha[i], Hc)]
        assert rms[0] < 1.01 * rms[1], rms  # its transfer error is within 1% of OpenCV's optimum


def test_homography_from_plane_sign_convention():
    K, T, X, p1, p2, n, d = plane_scene(5, 30, seed=57)
    H = g.homography_from_plane(K[:, 0], T[:, 0], K[:, 1], T[:, 1], n, d)
    assert np.abs(transfer(H, p1) - p2).max() < 1e-9
    np.testing.assert_allclose(H[:, 2, 2], 1.0)
    # the plane z = 2 in front of camera 1: n = (0, 0, 1), d = -2, i.e. H = K2 (R + t n^T / 2) K1^-1
    K1, K2 = K[0, 0], K[0, 1]
    R, t = g.relative_pose(T[0, 0], T[0, 1])
    H2 = g.homography_from_plane(K1, T[0, 0], K2, T[0, 1], np.array([0.0, 0, 1]), -2.0)
    ref = K2 @ (R + np.outer(t, [0, 0, 0.5])) @ np.linalg.inv(K1)
    np.testing.assert_allclose(H2, ref / ref[2, 2], rtol=1e-12)
    Xc = np.c_[np.random.default_rng(0).uniform(-0.3, 0.3, (10, 2)), np.full(10, 2.0)]  # on z = 2
    x1 = g.project(K1, np.eye(3, 4), Xc)
    x2 = g.project(K2, np.c_[R, t], Xc)
    assert np.abs(transfer(H2, x1) - x2).max() < 1e-9


def test_fundamental_nullity_planar_degeneracy():
    K, T, X, p1, p2, n, d = plane_scene(4, 30, seed=58)
    Fp = random_scenes(4, 1, seed=58)[5]  # the true F of these cameras
    for m in (30, 8):
        nul, s = g.fundamental_nullity(p1[:, :m], p2[:, :m])
        assert (nul == 3).all() and s.shape == (4, 9)
        assert (s[:, 6:] < 1e-10).all() and (s[:, 5] > 1e-4).all()
    Kg, Tg, Xg, q1, q2, Fg = random_scenes(4, 30, seed=58)
    nul, s = g.fundamental_nullity(q1, q2)
    assert (nul == 1).all() and (s[:, 7] > 1e-6).all()
    # on the plane, the 8-point algorithm returns some F of the 3-parameter family: it fits the
    # matches perfectly and yet is not the cameras' F
    Fe = g.eight_point(p1, p2)
    assert g.sampson_distance(p1, p2, Fe, squared=False).max() < 1e-6
    assert min(same_up_to_scale(Fe[b], Fp[b]) for b in range(4)) > 1e-3


@pytest.mark.parametrize("zero_disparity", [True, False])
def test_rectify_calibrated_matches_opencv(zero_disparity):
    K, T, X, p1, p2, F = random_scenes(10, 40, seed=7)
    R, t = g.relative_pose(T[:, 0], T[:, 1])
    R1, R2, P1, P2 = g.rectify_calibrated(K[:, 0], K[:, 1], R, t, (640, 480), zero_disparity=zero_disparity)
    assert R1.shape == (10, 3, 3) and P2.shape == (10, 3, 4)
    flags = cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0
    vertical = 0
    for b in range(10):
        r1, r2, q1, q2, *_ = cv2.stereoRectify(K[b, 0], np.zeros(5), K[b, 1], np.zeros(5), (640, 480),
                                                R[b], t[b].reshape(3, 1), flags=flags, alpha=-1)
        assert np.abs(R1[b] - r1).max() < 1e-12 and np.abs(R2[b] - r2).max() < 1e-12
        # OpenCV finds the principal points from float32 corners: up to ~8e-6 relative here (far
        # corners of strongly rotated views); with float32 rounding emulated they agree exactly
        assert np.abs(P1[b] - q1).max() < 5e-5 * np.abs(q1).max()
        assert np.abs(P2[b] - q2).max() < 5e-5 * np.abs(q2).max()
        # rectified matches share the coordinate across the baseline (y for horizontal stereo)
        idx = 0 if P2[b, 0, 3] != 0 else 1
        vertical += idx
        y1 = transfer(P1[b, :, :3] @ R1[b] @ np.linalg.inv(K[b, 0]), p1[b])[:, 1 - idx]
        y2 = transfer(P2[b, :, :3] @ R2[b] @ np.linalg.inv(K[b, 1]), p2[b])[:, 1 - idx]
        assert np.abs(y1 - y2).max() < 1e-6
        np.testing.assert_allclose(np.abs(P2[b, idx, 3]), P1[b, 0, 0] * np.linalg.norm(t[b]), rtol=1e-12)
    assert 0 < vertical < 10  # both horizontal and vertical pairs were tested


def ba_scene(n_cams=4, n_pts=80, seed=0, noise_px=0.5, rot_deg=2.0, trans_frac=0.05, point_std=0.03):
    """`n_cams` cameras sampled as in random_scenes (upper hemisphere) seeing `n_pts` points of the
    unit cube with `noise_px` noise; initial poses off by `rot_deg` and `trans_frac` of the distance
    (camera 0 exact), initial points off by `point_std`. Returns K, T, X, T0, X0, observations."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(35, 60, n_cams)
    K = g.intrinsics_from_focal(f, 640, 480)
    d = rng.normal(size=(n_cams, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    eye = d * rng.uniform(3, 5, (n_cams, 1)) * f[:, None] / 40
    T = g.look_at(eye, rng.uniform(-0.1, 0.1, (n_cams, 3)), np.array([0.0, 0.0, 1.0]))
    X = rng.uniform(-0.5, 0.5, (n_pts, 3))
    cam, pt = np.repeat(np.arange(n_cams), n_pts), np.tile(np.arange(n_pts), n_cams)
    uv = np.concatenate([g.project(K[c], T[c], X) for c in range(n_cams)])
    uv = uv + rng.normal(0, noise_px, uv.shape)
    T0 = T.copy()
    for c in range(1, n_cams):
        axis = rng.normal(size=3)
        Rc = cv2.Rodrigues(np.radians(rot_deg) * axis / np.linalg.norm(axis))[0] @ T[c, :, :3]
        C = -T[c, :, :3].T @ T[c, :, 3]
        dC = rng.normal(size=3)
        C = C + dC * trans_frac * np.linalg.norm(C) / np.linalg.norm(dC)
        T0[c] = np.c_[Rc, -Rc @ C]
    return K, T, X, T0, X + rng.normal(0, point_std, X.shape), (cam, pt, uv)


def centres(T):
    return -np.einsum("...ji,...j->...i", T[..., :3], T[..., 3])


def pose_errors(T, T_ref):
    """Rotation errors (deg) and centre errors after fixing the scale by the 0-1 baseline (camera 0
    is the same in both)."""
    C, Cr = centres(T), centres(T_ref)
    s = np.linalg.norm(Cr[1] - Cr[0]) / np.linalg.norm(C[1] - C[0])
    return (g.rotation_angle_deg(T[:, :, :3], T_ref[:, :, :3]),
            np.linalg.norm((C - C[0]) * s - (Cr - Cr[0]), axis=1))


def test_bundle_adjust_refines_a_noisy_scene():
    K, T, X, T0, X0, obs = ba_scene()
    Tb, Xb, rms_before, rms_after = g.bundle_adjust(K, T0, X0, obs)
    assert Tb.shape == T.shape and Xb.shape == X.shape
    cam, pt, uv = obs
    proj = np.concatenate([g.project(K[c], T[c], X) for c in range(4)])
    rms_truth = np.sqrt(((proj - uv) ** 2).sum(1).mean())  # ~ sqrt(2) * 0.5 px
    assert rms_before > 10 and rms_after < 0.7 and rms_after <= rms_truth, (rms_before, rms_after, rms_truth)
    np.testing.assert_array_equal(Tb[0], T0[0])  # gauge: camera 0 fixed ...
    C0, Cb = centres(T0), centres(Tb)  # ... and its distance to camera 1
    np.testing.assert_allclose(np.linalg.norm(Cb[1] - Cb[0]), np.linalg.norm(C0[1] - C0[0]), rtol=1e-12)
    rot0, pos0 = pose_errors(T0, T)
    rot1, pos1 = pose_errors(Tb, T)
    assert (rot1[1:] < rot0[1:] / 5).all() and (pos1[1:] < pos0[1:] / 5).all(), (rot0, rot1, pos0, pos1)
    # a shared K, torch input, and no gauge at all give the same reprojection error
    Tt, Xt, _, rms_t = g.bundle_adjust(torch.tensor(K[0]), torch.tensor(T0), X0, obs, fix_first=False)
    assert isinstance(Tt, np.ndarray)
    K1 = np.broadcast_to(K[0], K.shape)
    Ts, Xs, _, rms_s = g.bundle_adjust(K1, T0, X0, obs)
    np.testing.assert_allclose(rms_t, rms_s, rtol=1e-6)


def test_bundle_adjust_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    K, T, X, T0, X0, obs = ba_scene(seed=1)
    cam, pt, uv = obs
    rec = pycolmap.Reconstruction()
    C, P = len(T0), len(X0)
    for c in range(C):  # COLMAP's pixel origin is the corner of the first pixel: +0.5
        rec.add_camera_with_trivial_rig(pycolmap.Camera(
            model="PINHOLE", width=640, height=480, camera_id=c + 1,
            params=[K[c, 0, 0], K[c, 1, 1], K[c, 0, 2] + 0.5, K[c, 1, 2] + 0.5]))
    row = np.zeros(len(cam), int)
    for c in range(C):
        m = np.nonzero(cam == c)[0]
        row[m] = np.arange(len(m))
        rec.add_image_with_trivial_frame(pycolmap.Image(name=str(c), keypoints=uv[m] + 0.5, camera_id=c + 1,
                                                        image_id=c + 1), pycolmap.Rigid3d(T0[c]))
    ids = []
    for p in range(P):
        els = [pycolmap.TrackElement(int(cam[m]) + 1, int(row[m])) for m in np.nonzero(pt == p)[0]]
        ids.append(rec.add_point3D(X0[p], pycolmap.Track(els)))
        for e in els:
            rec.image(e.image_id).set_point3D_for_point2D(e.point2D_idx, ids[-1])
    opts = pycolmap.BundleAdjustmentOptions(refine_focal_length=False, refine_principal_point=False,
                                            refine_extra_params=False, print_summary=False)
    so = opts.ceres.solver_options
    so.function_tolerance = so.gradient_tolerance = so.parameter_tolerance = 1e-14
    so.num_threads = 1
    cfg = pycolmap.BundleAdjustmentConfig()
    for c in range(C):
        cfg.add_image(c + 1)
        cfg.set_constant_cam_intrinsics(c + 1)
    cfg.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(opts, cfg, rec).solve()
    Tc = np.stack([rec.image(c + 1).cam_from_world().matrix() for c in range(C)])
    Xc = np.stack([rec.point3D(i).xyz for i in ids])
    rms_c = np.sqrt(((np.concatenate([g.project(K[c], Tc[c], Xc) for c in range(C)])
                      - np.concatenate([uv[cam == c] for c in range(C)])) ** 2).sum(1).mean())
    Tb, Xb, _, rms_after = g.bundle_adjust(K, T0, X0, obs)
    np.testing.assert_allclose(rms_after, rms_c, rtol=1e-8)

    def invariant(T):  # gauge-free: rotations relative to camera 0, centres in camera 0's frame / baseline
        R, Cc = T[:, :, :3], centres(T)
        return R @ R[0].T, (Cc - Cc[0]) @ R[0].T / np.linalg.norm(Cc[1] - Cc[0])
    (Ra, ca), (Rb, cb) = invariant(Tb), invariant(Tc)
    # measured: rms equal to 3e-15 relative, R to 1e-9, centres to 1e-8
    assert np.abs(Ra - Rb).max() < 1e-6 and np.abs(ca - cb).max() < 1e-6


def test_new_degenerate_inputs_raise():
    K, T, X, p1, p2, F = random_scenes(1, 20, seed=59)
    with pytest.raises(ValueError, match="at least 7 matches, got 6"):
        g.seven_point(p1[0, :6], p2[0, :6])
    _, _, _, c1, c2, _, _ = plane_scene(1, 7, seed=59)
    with pytest.raises(ValueError, match="degenerate 7-point sample"):
        g.seven_point(c1[0], c2[0])
    with pytest.raises(ValueError, match="at least 4 matches, got 3"):
        g.homography_dlt(p1[0, :3], p2[0, :3])
    line = np.c_[np.linspace(0, 100, 6), np.linspace(0, 50, 6)]
    with pytest.raises(ValueError, match="collinear"):
        g.homography_dlt(line, line + 3.0)
    with pytest.raises(ValueError, match="at least 8 matches, got 7"):
        g.fundamental_nullity(p1[0, :7], p2[0, :7])
    bad = p1[0].copy()
    bad[2, 0] = np.nan
    P1, P2 = g.projection_matrix(K[0, 0], T[0, 0]), g.projection_matrix(K[0, 1], T[0, 1])
    with pytest.raises(ValueError, match="NaN or inf"):
        g.triangulate_points(P1, P2, bad, p2[0])
    with pytest.raises(ValueError, match=r"P1 must have shape \(\*, 3, 4\)"):
        g.triangulate_points(K[0, 0], P2, p1[0], p2[0])
    with pytest.raises(ValueError, match="rank < 2"):
        g.decompose_essential(np.diag([1.0, 0.0, 0.0]))
    R, t = g.relative_pose(T[0, 0], T[0, 1])
    E = g.essential_from_pose(R, t)
    with pytest.raises(ValueError, match="in front of both cameras"):
        g.pose_from_essential(E, p1[0], p2[0], K[0, 0], K[0, 1], max_depth=1e-6)
    with pytest.raises(ValueError, match="passes through camera 1's centre"):
        g.homography_from_plane(K[0, 0], T[0, 0], K[0, 1], T[0, 1], np.array([0.0, 0, 1]), 0.0)
    with pytest.raises(ValueError, match="no baseline"):
        g.rectify_calibrated(K[0, 0], K[0, 1], R, np.zeros(3), (640, 480))
    K3, Tt, Xt, T0, X0, obs = ba_scene(n_cams=3, n_pts=10, seed=2)
    Xbad = X0.copy()
    Xbad[4] = centres(T0)[0] - T0[0, 2, :3]  # one unit behind camera 0
    with pytest.raises(ValueError, match="behind"):
        g.bundle_adjust(K3, T0, Xbad, obs)
    with pytest.raises(ValueError, match=r"T_init must have shape \(n, 3, 4\)"):
        g.bundle_adjust(K3, T0[:, :, :3], X0, obs)
    with pytest.raises(ValueError, match="out of range"):
        g.bundle_adjust(K3, T0, X0[:5], obs)
