"""The conventions every pair consumer shares (helpers.data.pairs): directions, batching, the one
subsample of matches, the depth test of visibility and the pixel -> patch rule."""

import numpy as np
import pytest
import torch

from helpers import geometry
from helpers.data.pairs import (DIRECTION_LABELS, DIRECTIONS, batch_slices, depth_visible, direction_views,
                                pixel_to_patch, subsample_matches)


def test_directions_and_their_views():
    assert DIRECTIONS == ("12", "21")
    assert set(DIRECTION_LABELS) == set(DIRECTIONS)
    assert direction_views("12") == (0, 1)
    assert direction_views("21") == (1, 0)
    with pytest.raises(ValueError, match="'12', '21'"):
        direction_views("13")


def test_batch_slices_cover_the_range_once():
    assert list(batch_slices(5, 2)) == [slice(0, 2), slice(2, 4), slice(4, 5)]
    assert list(batch_slices(4, 4)) == [slice(0, 4)]
    assert list(batch_slices(0, 3)) == []
    got = np.concatenate([np.arange(17)[s] for s in batch_slices(17, 5)])
    np.testing.assert_array_equal(got, np.arange(17))
    with pytest.raises(ValueError, match="positive"):
        list(batch_slices(3, 0))


def test_subsample_matches_draws_once_without_replacement():
    a = np.arange(20, dtype=np.float32).reshape(10, 2)
    b = a + 100
    pa, pb = subsample_matches(a, b, 4, np.random.default_rng(0))
    idx = np.random.default_rng(0).choice(10, 4, replace=False)   # the rule, spelled out
    np.testing.assert_array_equal(pa, a[idx])
    np.testing.assert_array_equal(pb, b[idx])
    assert len(np.unique(pa[:, 0])) == 4
    # n or fewer: all, in order, and the generator is not advanced
    rng = np.random.default_rng(1)
    pa, pb = subsample_matches(a, b, 10, rng)
    np.testing.assert_array_equal(pa, a)
    assert rng.random() == np.random.default_rng(1).random()
    with pytest.raises(ValueError, match="same length"):
        subsample_matches(a, b[:3], 2, rng)


def test_depth_visible_two_sided_and_one_sided():
    z = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 2.0])
    d = np.array([1.005, 1.02, np.inf, 0.0, 0.9, 2.0])
    np.testing.assert_array_equal(depth_visible(z, d), [True, False, False, False, False, True])
    np.testing.assert_array_equal(depth_visible(z, d, abs_tol=0.02), [True, True, False, False, False, True])
    # one-sided: only "nothing in front", so a farther map value or no surface at all is visible
    np.testing.assert_array_equal(depth_visible(z, d, two_sided=False), [True, True, True, False, False, True])
    assert depth_visible(1.0, 0.995, two_sided=False)          # within rel_tol in front
    assert not depth_visible(1.0, 0.98, two_sided=False)
    assert depth_visible(np.ones((2, 3)), np.ones((2, 3))).shape == (2, 3)


def test_pixel_to_patch_row_major_with_pixel_centres():
    grid = (2, 3)                               # 2 rows, 3 columns of 4-pixel patches: a 8 x 12 image
    xy = np.array([[0, 0], [3.4, 0], [3.5, 0], [11.4, 7.4], [11.5, 0], [-0.5, 0], [-0.6, 0], [0, 7.6]])
    np.testing.assert_array_equal(pixel_to_patch(xy, 4, grid), [0, 0, 1, 5, -1, 0, -1, -1])
    assert pixel_to_patch(np.zeros((2, 5, 2)), 4, grid).shape == (2, 5)
    assert pixel_to_patch(np.array([[4, 4]]), 4, grid).tolist() == [4]     # integers work too
    with pytest.raises(ValueError, match=r"\(\*, 2\)"):
        pixel_to_patch(np.zeros((3, 3)), 4, grid)


def test_pixel_to_patch_keeps_float32_rounding():
    # float32 points are binned in float32, as the dense ground truth always was
    x = np.random.default_rng(0).uniform(-1, 224, (5000, 2)).astype(np.float32)
    c = np.floor((x + 0.5) / 14).astype(int)
    ok = (c >= 0).all(1) & (c < 16).all(1)
    want = np.where(ok, c[:, 1] * 16 + c[:, 0], -1)
    np.testing.assert_array_equal(pixel_to_patch(x, 14, (16, 16)), want)


def test_to_numpy_is_public_and_recursive():
    t = torch.arange(3.0, requires_grad=True)
    out = geometry.to_numpy({"a": (t, [t * 2]), "b": None})
    assert isinstance(out["a"][0], np.ndarray) and isinstance(out["a"][1][0], np.ndarray)
    np.testing.assert_array_equal(out["a"][1][0], [0, 2, 4])
    assert out["b"] is None
    arr = np.ones(2)
    assert geometry.to_numpy(arr) is arr


def test_camera_configurations_are_defined_once():
    from helpers.data.synthetic import scenes, stream

    assert stream.CONFIGS is scenes.CONFIGS and stream.FOCALS_MM is scenes.FOCALS_MM
