"""helpers.geometry.matching: SIFT matches and the OpenCV F baselines."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data

from helpers import geometry as g
from helpers.geometry import matching as m

from test_geometry import random_scenes


def test_sift_matches_follow_a_known_homography():
    img = data.astronaut()[::2, ::2].copy()  # (256, 256, 3)
    H = np.array([[0.95, 0.08, 12.0], [-0.06, 1.02, 5.0], [1e-4, 0.0, 1.0]])
    warped = cv2.warpPerspective(img, H, (256, 256))
    p1, p2 = m.sift_matches(img, warped, ratio=0.8)
    assert p1.dtype == np.float32 and p1.shape == p2.shape and p1.shape[1] == 2
    assert len(p1) > 50
    proj = cv2.perspectiveTransform(p1.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
    err = np.linalg.norm(proj - p2, axis=1)
    assert np.median(err) < 0.5 and (err < 2).mean() > 0.9  # pixel-centre convention is consistent
    # a stricter ratio keeps fewer matches; gray input works; blank images give no matches
    assert len(m.sift_matches(img, warped, ratio=0.6)[0]) < len(p1)
    assert len(m.sift_matches(img[..., 0], warped[..., 0])[0]) > 50
    e1, e2 = m.sift_matches(np.zeros((64, 64, 3), np.uint8), img)
    assert e1.shape == (0, 2) and e2.shape == (0, 2)
    with pytest.raises(ValueError, match="img1 must be"):
        m.sift_matches(np.zeros((4, 4, 2)), img)


@pytest.mark.parametrize("method", ["ransac", "magsac", "8point"])
def test_estimate_fundamental(method):
    K, T, X, p1, p2, F = random_scenes(1, 200, seed=50, noise_px=0.5)
    p1, p2, F = p1[0].astype(np.float32), p2[0].astype(np.float32), F[0]
    rng = np.random.default_rng(0)
    out = np.zeros(200, bool)
    if method != "8point":
        out[:60] = True
        p2[out] = rng.uniform(0, 480, (60, 2))
    Fe, inl = m.estimate_fundamental(p1, p2, method=method, threshold=1.5)
    assert Fe.shape == (3, 3) and abs(np.linalg.norm(Fe) - 1) < 1e-12
    assert inl.dtype == bool and inl.shape == (200,)
    clean = ~out
    assert np.median(g.sampson_distance(p1[clean], p2[clean], Fe, squared=False)) < 0.6
    if method != "8point":
        assert (inl & clean).sum() / clean.sum() > 0.8 and (inl & out).sum() / max(inl.sum(), 1) < 0.05
    else:
        np.testing.assert_allclose(Fe, g.eight_point(p1, p2), atol=1e-6)  # our 8-point == OpenCV's
    # seeded: the same call gives the same answer
    Fe2, inl2 = m.estimate_fundamental(p1, p2, method=method, threshold=1.5)
    np.testing.assert_array_equal(Fe, Fe2)
    np.testing.assert_array_equal(inl, inl2)


def test_estimate_fundamental_failure_is_none():
    rng = np.random.default_rng(0)
    assert m.estimate_fundamental(rng.uniform(0, 100, (7, 2)), rng.uniform(0, 100, (7, 2))) == (None, None)
    bad = rng.uniform(0, 100, (20, 2))
    bad[0, 0] = np.nan
    assert m.estimate_fundamental(bad, bad) == (None, None)
    with pytest.raises(ValueError, match="method must be one of"):
        m.estimate_fundamental(bad, bad, method="lmeds")



def test_opencv_usac_assertion_is_a_failure_not_an_exception():
    """SIFT matches (55, from an occluded synthetic pair) on which cv2.USAC_MAGSAC raises
    `!model.empty()`: the baseline must report a failure, not crash a chapter."""
    from pathlib import Path

    pts1, pts2 = np.load(Path(__file__).parent / "data" / "magsac_assertion_matches.npy")
    cv2.setRNGSeed(0)
    with pytest.raises(cv2.error):
        cv2.findFundamentalMat(pts1, pts2, cv2.USAC_MAGSAC, 1.0, 0.999, 10000)
    F, inliers = m.estimate_fundamental(pts1, pts2, method="magsac", threshold=1.0)
    assert F is None and inliers is None
