"""The one scorer (helpers.scoring): F from cameras, the failure rule, runs with edits, baselines as rows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from helpers import geometry, scoring
from helpers.data.synthetic import stream as od
from helpers.models import Knockout
from helpers.models.hooks import Prediction
from helpers.models.organism import Organism, OrganismConfig

torch.set_num_threads(1)

K = np.array([[50.0, 0, 15.5], [0, 50.0, 15.5], [0, 0, 1]])


def _cameras():
    a = 0.2
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return np.eye(3, 4), np.concatenate([R, [[-0.5], [0.1], [0.0]]], 1)


def _sample(T1, T2, n: int = 30, seed: int = 0):
    X = np.random.default_rng(seed).uniform([-1, -1, 4], [1, 1, 6], (n, 3))
    pts = [geometry.project(K, T, X) for T in (T1, T2)]
    return SimpleNamespace(pts1=pts[0], pts2=pts[1], extrinsics=np.stack([T1, T2]), meta={"config": "small"})


def test_fundamental_or_nan_is_the_geometry_f_or_nan_where_there_is_none():
    T1, T2 = _cameras()
    F = scoring.fundamental_or_nan(K, T1, K, T2)
    np.testing.assert_allclose(F, geometry.fundamental_from_cameras(K, T1, K, T2), atol=1e-12)
    same = T2.copy()
    same[:, 3] = 0.0                                    # both centres at the origin: no epipolar geometry
    bad = np.full((3, 4), np.nan)
    batch = scoring.fundamental_or_nan(K, np.stack([T1, T1, T1]), K, np.stack([T2, same, bad]))
    assert batch.shape == (3, 3, 3) and np.allclose(batch[0], F)
    assert np.isnan(batch[1]).all() and np.isnan(batch[2]).all()


def test_score_cameras_failure_rule():
    T1, T2 = _cameras()
    s = _sample(T1, T2)
    empty = SimpleNamespace(pts1=np.zeros((0, 2)), pts2=np.zeros((0, 2)), extrinsics=s.extrinsics, meta={})
    same = T2.copy()
    same[:, 3] = 0.0
    ext = np.stack([[T1, T2], [T1, T2], [T1, same], [T1, T2]])
    cams = {"extrinsics": ext, "intrinsics": np.array(np.broadcast_to(K, (4, 2, 3, 3))),
            "valid": np.array([True, False, True, True])}
    got = scoring.score_cameras(cams, [s, s, s, empty])
    assert got.valid.tolist() == [True, False, False, False]          # flagged, no baseline, no matches
    assert got.errors[0] < 1e-6 and np.isnan(got.errors[1:]).all()
    assert np.allclose(got.rot_err[[0, 1, 3]], 0, atol=1e-6)            # pose errors also where F failed
    assert got.configs == ["small", "small", "small", "all"] and got.median == pytest.approx(got.errors[0])
    pred = Prediction(torch.as_tensor(ext), torch.as_tensor(cams["intrinsics"]),
                      torch.as_tensor(cams["valid"]), (32, 32))
    again = scoring.score_prediction(pred, [s, s, s, empty])
    assert np.array_equal(again.valid, got.valid) and np.allclose(again.errors[0], got.errors[0])


def test_rows_round_trip_and_concat():
    a = scoring.PairScores(np.array([1.0, np.nan]), np.array([True, False]), np.array([2.0, 3.0]),
                           np.array([4.0, 5.0]), ["small", "large"])
    rows = a.rows("m")
    assert rows[1] == {"method": "m", "config": "large", "rot_err": 3.0, "trans_err": 5.0, "valid": False,
                       "sampson": rows[1]["sampson"]} and np.isnan(rows[1]["sampson"])
    b = scoring.PairScores.from_rows(rows)
    assert np.array_equal(b.errors, a.errors, equal_nan=True) and np.array_equal(b.valid, a.valid)
    both = scoring.PairScores.concat([a, b])
    assert len(both) == 4 and both.configs == ["small", "large"] * 2
    assert np.array_equal(both.metric("rotation"), [2.0, 3.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="metric must be one of"):
        a.metric("depth")


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    pairs = [od.pair(i, config="small", size=48) for i in range(3)]
    return Organism(OrganismConfig.tiny()).eval(), pairs


def test_score_run_applies_edits_and_other_views(tiny):
    model, pairs = tiny
    plain = scoring.score_run(model, pairs, batch_size=2)
    ref = scoring.camera_rows(model, pairs, batch_size=2)
    assert [r["sampson"] for r in ref] == pytest.approx(list(plain.errors), nan_ok=True)
    site = model.attention_sites(2, (48, 48))[0]
    edits = [Knockout(site.name)]
    knocked = scoring.score_run(model, pairs, edits, batch_size=2)
    with torch.no_grad(), model.intervene(*edits):
        direct = scoring.score_prediction(model(torch.stack([torch.from_numpy(np.asarray(p.images)).permute(0, 3, 1, 2)
                                                            .float() / 255 for p in pairs])), pairs)
    np.testing.assert_allclose(knocked.errors, direct.errors, rtol=1e-5)
    assert not np.allclose(knocked.errors, plain.errors)
    runs = scoring.score_runs(model, pairs, lambda sl, v: {"plain": [], "knocked": edits}, batch_size=2)
    np.testing.assert_allclose(runs["plain"].errors, plain.errors, rtol=1e-6)
    np.testing.assert_allclose(runs["knocked"].errors, knocked.errors, rtol=1e-6)


def test_matcher_rows_with_true_matches_score_near_zero():
    s = od.pair(5, config="medium", size=64).to_sample()
    rows = scoring.matcher_rows([s], lambda a, b: (s.pts1, s.pts2), "ransac", label="oracle")
    assert rows[0]["method"] == "oracle" and rows[0]["valid"] and rows[0]["sampson"] < 0.1
    none = scoring.matcher_rows([s], lambda a, b: (s.pts1[:5], s.pts2[:5]))     # < 8 matches: no F
    assert not none[0]["valid"] and np.isnan(none[0]["sampson"])
    cube = _sample(*_cameras(), n=100)                   # points in a volume (no planar degeneracy)
    cube.K = np.stack([K, K])
    pose = scoring.match_scores(cube, cube.pts1, cube.pts2, pose=True)
    assert pose["rot_err"] < 0.1 and pose["inliers"] == 100 and pose["sampson"] < 1e-3
