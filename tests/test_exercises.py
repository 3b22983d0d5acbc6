"""helpers.exercises.check: the verdicts chapters print for the reader's answers."""

import numpy as np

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
