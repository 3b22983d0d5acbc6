"""helpers.exercises.check: the verdicts chapters print for the reader's answers."""

import numpy as np
import pytest

from helpers.exercises import check


def test_check_verdicts(capsys):
    assert check("E", None, 1.0) is None
    assert check("E", 1.0000001, 1.0) is True
    assert check("E", 2.0, 1.0, hint="look again") is False
    assert check("E", [1.0, 2.0], 1.0) is False
    assert check("E", "abc", 1.0) is False
    assert check("E", -3 * np.eye(3), np.eye(3), up_to_scale=True) is True
    assert check("E", np.diag([1.0, 2, 3]), np.eye(3), up_to_scale=True) is False
    assert check("E", 5, test=lambda a: a > 3 or "too small") is True
    assert check("E", 1, test=lambda a: a > 3 or "too small") is False
    assert check("E", 1, test=lambda a: 1 / 0) is False  # an exception in the test is a verdict
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "E: not attempted (set `answer`, then run this cell again)"
    assert out[1] == "E: correct"
    assert out[2] == "E: not right yet (hint: look again)"
    assert "expected shape ()" in out[3] and "too small" in out[8] and "ZeroDivisionError" in out[9]
    assert "1.0" not in out[2]  # the expected value is not given away


def _two_cameras():
    from helpers import geometry as G

    rng = np.random.default_rng(0)
    K = G.intrinsics_from_focal(35.0, 640, 480)
    T1 = G.look_at(np.array([0.0, -5.0, 1.0]), np.zeros(3))
    T2 = G.look_at(np.array([2.5, -4.5, 1.5]), np.zeros(3))
    X = rng.uniform(-0.5, 0.5, (30, 3))
    return G, K, T1, T2, X, G.project(K, T1, X), G.project(K, T2, X)


def test_essential_solution_index_is_the_cheirality_choice():
    from helpers.exercises import essential_solution_index

    G, K, T1, T2, X, x1, x2 = _two_cameras()
    R, t = G.relative_pose(T1, T2)
    for sign in (1.0, -1.0):  # E up to sign: the index may change, the pose may not
        E = sign * G.essential_from_pose(R, t)
        i = essential_solution_index(E, x1, x2, K, K)
        Rs, ts = G.decompose_essential(E)
        assert i in range(4)
        assert G.rotation_angle_deg(Rs[i], R) < 1e-6
        assert np.allclose(ts[i], t / np.linalg.norm(t), atol=1e-9)


def test_triangulation_test_accepts_the_dlt_point_only(capsys):
    from helpers.exercises import triangulation_test

    G, K, T1, T2, X, x1, x2 = _two_cameras()
    P1, P2 = G.projection_matrix(K, T1), G.projection_matrix(K, T2)
    y1, y2 = x1[0] + [0.7, -0.4], x2[0] + [-0.3, 0.5]  # a noisy match: the DLT point is not X[0]
    test = triangulation_test(P1, P2, y1, y2)
    assert check("T", G.triangulate_points(P1, P2, y1[None], y2[None])[0], test=test) is True
    assert check("T", X[0], test=test) is False
    assert check("T", np.zeros(2), test=test) is False
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "T: correct"
    assert "reprojects" in out[1] and "shape (3,)" in out[2]


def test_multiple_choice_accepts_the_key_only(capsys):
    from helpers.exercises import multiple_choice

    assert check("C", "a", test=multiple_choice("3.4")) is True
    assert check("C", " (A) ", test=multiple_choice("3.4")) is True
    assert check("C", "b", test=multiple_choice("4.4")) is True
    assert check("C", "c", test=multiple_choice("3.4")) is False
    assert check("C", "a", test=multiple_choice("4.4")) is False
    assert check("C", "ab", test=multiple_choice("4.4")) is False
    assert check("C", 1, test=multiple_choice("4.4")) is False
    out = capsys.readouterr().out.splitlines()
    assert out[3] == "C: not right yet" and "one letter" in out[5] and "one letter" in out[6]


# ------------------------------------------------------------------------------------ chapter 3
def test_attention_size_counts_vggt_tokens():
    from helpers.exercises import attention_size

    assert attention_size(518, 14, 4, 3, 16) == (1374, 4122, 16 * 4122 ** 2)
    assert attention_size(96, 8, 4, 2, 4) == (149, 298, 4 * 298 ** 2)   # the organism's trace (1, 4, 298, 298)
    assert attention_size((96, 128), 8, 0, 1, 1) == (193, 193, 193 ** 2)   # the camera token and 12 x 16 patches
    assert check("A", (1369, 2738, 16 * 2738 ** 2), attention_size(518, 14, 4, 2, 16), rtol=0, atol=0.5) is False


def test_relative_rotation_error_is_the_evaluation_metric():
    from helpers import scoring as ev
    from helpers.exercises import relative_rotation_error_deg

    G, K, T1, T2, X, x1, x2 = _two_cameras()
    c, s = np.cos(np.radians(7.0)), np.sin(np.radians(7.0))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    world = lambda T: np.concatenate([T[:, :3] @ Rz.T, T[:, 3:]], 1)  # noqa: E731  (another world frame)
    gt = np.stack([T1, T2])
    assert np.isclose(relative_rotation_error_deg(np.stack([world(T1), world(T2)]), gt), 0.0, atol=1e-5)
    pred = np.stack([world(T1), np.concatenate([Rz @ T2[:, :3] @ Rz.T, T2[:, 3:]], 1)])  # camera 2 turned
    expected = float(ev.pose_errors(pred[None], gt[None])["rot_err"][0])
    assert expected > 1.0
    assert np.isclose(relative_rotation_error_deg(pred, gt), expected, atol=1e-6)
    assert check("R", expected + 1.0, relative_rotation_error_deg(pred, gt)) is False


def test_same_position_rates():
    from helpers.exercises import same_position_rates

    m = np.zeros((4, 4), bool)
    m[0, 0] = m[1, 2] = m[2, [2, 3]] = True     # sources 0 and 2 have their own position among the matches
    assert same_position_rates([m, np.eye(3, dtype=bool)]) == [2 / 3, 1.0]
    assert np.isnan(same_position_rates([np.zeros((2, 2), bool)])[0])
    assert check("S", [0.5, 1.0], same_position_rates([m, np.eye(3, dtype=bool)])) is False


# ------------------------------------------------------------------------------------ chapter 4
def test_normalised_sampson_equals_the_pixel_sampson():
    from helpers.exercises import mean_root_sampson_normalised, normalisation_matrix

    G, K, T1, T2, X, x1, x2 = _two_cameras()
    hw = (480, 640)
    N = normalisation_matrix(hw)
    assert np.allclose(N @ [319.5, 239.5, 1.0], [0, 0, 1]) and np.allclose(N @ [639.5, 239.5, 1.0], [1, 0, 1])
    F = G.fundamental_from_cameras(K, T1, K, T2)
    y2 = x2 + np.random.default_rng(1).normal(0, 1.0, x2.shape)
    Fn = np.linalg.inv(N).T @ F @ np.linalg.inv(N)
    expected = float(np.mean(G.sampson_distance(x1, y2, F, squared=False)))
    assert np.isclose(mean_root_sampson_normalised(3.0 * Fn, x1, y2, hw), expected, rtol=1e-9)
    assert mean_root_sampson_normalised(Fn, x1, x2, hw) < 1e-6
    assert check("N", mean_root_sampson_normalised(F, x1, y2, hw), expected, rtol=1e-3) is False  # F not moved to N


def test_pixel_singular_value_ratio():
    from helpers.exercises import normalisation_matrix, pixel_singular_value_ratio

    N = normalisation_matrix((96, 96))
    sv = np.linalg.svd(N, compute_uv=False)
    assert np.isclose(pixel_singular_value_ratio(np.eye(3), (96, 96)), (sv[-1] / sv[0]) ** 2)
    assert pixel_singular_value_ratio(np.eye(3), (96, 96)) < 1e-3     # full rank, yet "nearly rank 2" in px
    assert check("P", 1.0, pixel_singular_value_ratio(np.eye(3), (96, 96))) is False


def test_largest_drop_layer_is_the_transition_rule():
    from helpers.experiments import probing
    from helpers.exercises import largest_drop_layer

    toy = [7.1, 7.0, 6.9, 5.2, 5.0, 4.1, 4.0, 4.05]
    assert largest_drop_layer(toy) == 3 == probing.transition_layer(toy)
    rng = np.random.default_rng(0)
    for _ in range(20):
        e = rng.normal(5, 1, 8)
        assert largest_drop_layer(e) == probing.transition_layer(e)
    assert largest_drop_layer([3.0]) == 0
    assert check("T", 5, largest_drop_layer(toy), rtol=0, atol=0) is False


# ------------------------------------------------------------------------------------ chapter 6
def test_knockout_masks_test(capsys):
    from helpers.exercises import knockout_masks_test

    corr = np.zeros((4, 4), bool)          # a 2 x 2 grid
    corr[0, 3] = corr[2, [0, 1]] = True
    image_map = np.zeros((4, 4), bool)
    image_map[[0, 2]] = True
    block = np.zeros((4, 4), bool)
    block[0] = block[2] = True             # a 3 x 3 block around any patch of a 2 x 2 grid covers it all
    test = knockout_masks_test(corr, (2, 2), 3)
    assert check("K", (image_map, block), test=test) is True
    assert check("K", (corr, block), test=test) is False
    assert check("K", (image_map,), test=test) is False
    big = np.zeros((9, 9), bool)
    big[4, 0] = True                        # a 3 x 3 grid: the block around a corner patch
    want = np.zeros((9, 9), bool)
    want[4, [0, 1, 3, 4]] = True
    assert check("K", (np.repeat(big.any(1, keepdims=True), 9, 1), want), test=knockout_masks_test(big, (3, 3))) is True
    out = capsys.readouterr().out.splitlines()
    assert "5 wrong entries" in out[1] and "pair" in out[2]


def test_removed_attention():
    from helpers.exercises import removed_attention

    block = np.array([[0.2, 0.1, 0.0], [0.3, 0.3, 0.3], [0.05, 0.05, 0.1]])
    corr = np.array([[True, False, False], [False, False, False], [False, True, True]])
    assert np.allclose(removed_attention(block, corr), ((0.3 + 0.2) / 2, (0.2 + 0.15) / 2))
    assert all(np.isnan(removed_attention(block, np.zeros((3, 3), bool))))
    assert check("M", [0.3, 0.35], removed_attention(block, corr)) is False


def test_paired_and_unpaired_medians():
    from helpers.exercises import paired_and_unpaired_medians

    clean = np.array([1.0, 2.0, 3.0, 10.0])
    knocked = np.array([5.0, 2.5, 3.5, np.nan])
    paired, unpaired = paired_and_unpaired_medians(clean, knocked, [True, True, True, False])
    assert (paired, unpaired) == (0.5, 1.5)
    assert check("D", (1.5, 0.5), (paired, unpaired)) is False


# ------------------------------------------------------------------------------------ chapter 7
def test_scaled_threshold_px():
    from helpers import scoring
    from helpers.exercises import scaled_threshold_px

    for w in (96, 224, 518, 1024):
        assert np.isclose(scaled_threshold_px(w), scoring.failure_threshold_px(w))
    assert scaled_threshold_px(518) == 10.0
    assert check("F", 10.0, scaled_threshold_px(96)) is False


def test_chance_head_hits():
    from helpers.exercises import chance_head_hits

    e, p = chance_head_hits(32, 1, 144)
    assert np.isclose(e, 32 / 144) and np.isclose(p, 1 - (143 / 144) ** 32)
    rng = np.random.default_rng(0)                          # the same by simulation
    hits = (rng.integers(0, 144, (20000, 32)) == 0)
    assert abs(hits.sum(1).mean() - e) < 0.02 and abs(hits.any(1).mean() - p) < 0.02
    assert check("H", (e, e), (e, p)) is False


def test_failure_rate_interval():
    from helpers.exercises import failure_rate_interval
    from helpers.stats import binomial_interval

    failed = np.array([True, False, False, True] + [False] * 16)
    lo, hi, n = failure_rate_interval(failed)
    assert (lo, hi) == binomial_interval(2, 20)
    assert n == 36                                          # (0.025)^(1/n) > 0.9 from n = 36 on
    assert binomial_interval(0, n - 1)[1] >= 0.1 > binomial_interval(0, n)[1]
    assert check("B", (lo, hi, 35), failure_rate_interval(failed), rtol=1e-6) is False


def test_chapter5_exercise_helpers():
    import torch

    from helpers import exercises as X
    from helpers.experiments.attention_results import HeadAccuracy

    # 2x2 grid: source 0 matches patch 3 (distance 1, not displaced at 2), source 1 matches 1 and 2,
    # source 2 has no target, source 3 matches 0 (diagonal: Chebyshev 1)
    m = np.zeros((4, 4), bool)
    m[0, 3] = m[1, 1] = m[1, 2] = m[3, 0] = True
    n, chance, displaced = X.patch_map_statistics(m, (2, 2))
    assert (n, displaced) == (3, 0) and chance == pytest.approx((1 / 4 + 2 / 4 + 1 / 4) / 3)
    big = np.zeros((9, 9), bool)
    big[0, 8] = True  # (0,0) -> (2,2): Chebyshev 2, displaced
    assert X.patch_map_statistics(big, (3, 3))[2] == 1
    t = np.stack([np.arange(6.0).reshape(2, 3), np.arange(6.0).reshape(2, 3) ** 2], -1)
    t[0, 0, 1] = np.nan
    a, b = t[..., 0].ravel()[1:], t[..., 1].ravel()[1:]
    assert X.symmetry_of(t) == pytest.approx(np.corrcoef(a, b)[0, 1])
    # held-out gap: per-pair tallies where head (0, 1) wins on the even pairs only
    hits = torch.zeros(4, 1, 2, 2, dtype=torch.long)
    hits[0::2, 0, 1, 0] = 5
    hits[1::2, 0, 0, 0] = 5
    counts = torch.full((4, 2), 10)
    pp = {"hits": hits, "disp_hits": hits, "counts": counts, "disp_counts": counts, "same": torch.zeros(4, 2),
          "expected": counts * 0.1, "disp_expected": counts * 0.1}
    acc = HeadAccuracy(acc=torch.zeros(1, 2, 2), disp_acc=torch.zeros(1, 2, 2), hits=hits.sum(0),
                       disp_hits=hits.sum(0), counts=counts.sum(0), disp_counts=counts.sum(0),
                       chance=torch.full((2,), 0.1), disp_chance=torch.full((2,), 0.1), same_position=torch.zeros(2),
                       layers=(0,), heads=(0, 1), per_pair=pp).subset_pairs(range(4))
    assert X.held_out_gap(acc, [0, 2], [1, 3]) == pytest.approx((0.5, 0.0))
