"""Real pairs: the ground-truth F of the motorcycle pair and of the Middlebury temple ring agrees
with SIFT + RANSAC inlier matches to well under a pixel (median Sampson distance)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import geometry as g
from helpers import matching as m
from helpers.datasets import middlebury, motorcycle


def median_sampson_on_sift(images, F_gt):
    p1, p2 = m.sift_matches(images[0], images[1])
    F, inl = m.estimate_fundamental(p1, p2, method="ransac", threshold=1.0)
    assert F is not None, "SIFT + RANSAC found no F"
    return float(np.median(g.sampson_distance(p1[inl], p2[inl], F_gt, squared=False))), int(inl.sum())


def test_motorcycle_ground_truth():
    d = motorcycle.load_motorcycle()
    assert d["images"].shape == (2, 500, 741, 3) and d["images"].dtype == np.uint8
    # rectified: epipolar lines are rows, F ~ [[0,0,0],[0,0,-1],[0,1,0]]
    np.testing.assert_allclose(d["F"], np.array([[0, 0, 0], [0, 0, 1], [0, -1, 0]]) / np.sqrt(2), atol=1e-12)
    # the disparity map is consistent with F: x_right = x_left - d on the same row
    ys, xs = np.nonzero(np.isfinite(d["disparity"]))
    x1 = np.stack([xs, ys], 1).astype(np.float64)
    x2 = x1 - np.stack([d["disparity"][ys, xs], np.zeros_like(xs)], 1)
    assert g.sampson_distance(x1, x2, d["F"]).max() < 1e-12
    med, n = median_sampson_on_sift(d["images"], d["F"])
    print(f"motorcycle: {n} inliers, median Sampson {med:.3f} px")
    assert n > 300 and med < 0.5


def test_read_middlebury_par(shared_dir):
    cams = middlebury.read_middlebury_par(shared_dir / "data/middlebury_temple_sparse_ring/templeSR_par.txt")
    assert len(cams) == 16 and list(cams)[0] == "templeSR0001.png"
    K, R, t = cams["templeSR0001.png"]
    np.testing.assert_allclose(K, [[1520.4, 0, 302.32], [0, 1525.9, 246.87], [0, 0, 1]])
    for K, R, t in cams.values():
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert t.shape == (3,)
    # the object's bounding box (README.txt) projects into every image, in front of the camera
    lo, hi = np.array([-0.073568, 0.021728, -0.012445]), np.array([0.028855, 0.181892, 0.062736])
    corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
    for K, R, t in cams.values():
        pts, z = g.project(K, np.concatenate([R, t[:, None]], 1), corners, return_depth=True)
        assert (z > 0).all() and (pts > -50).all() and (pts[:, 0] < 690).all() and (pts[:, 1] < 530).all()
    with pytest.raises(FileNotFoundError, match="mview/data"):
        middlebury.read_middlebury_par(shared_dir / "no_such_dir")


def _ring_pairs():
    from conftest import SHARED
    root = SHARED / "data/middlebury_temple_sparse_ring"
    return middlebury.ring_neighbours(root) if root.is_dir() else [("missing", "missing")]


@pytest.mark.parametrize("pair", _ring_pairs(), ids=lambda p: f"{p[0][-8:-4]}-{p[1][-8:-4]}")
def test_temple_ring_neighbours(shared_dir, pair):
    root = shared_dir / "data/middlebury_temple_sparse_ring"
    s = middlebury.load_middlebury_pair(root, *pair)
    assert s["images"].shape == (2, 480, 640, 3) and s["F"].shape == (3, 3)
    assert 5 < s["meta"]["angle_deg"] < 45  # ring neighbours (file order is not ring order)
    med, n = median_sampson_on_sift(s["images"], s["F"])
    print(f"{pair}: angle {s['meta']['angle_deg']:.1f} deg, {n} inliers, median Sampson {med:.3f} px")
    assert n >= 15 and med < 0.5


def test_temple_ring_order(shared_dir):
    pairs = middlebury.ring_neighbours(shared_dir / "data/middlebury_temple_sparse_ring")
    # 16 images, two of them (0001 and 0011) from the same pose: a ring of 15 views
    assert len(pairs) == 15
    names = [a for a, _ in pairs]
    assert len(set(names)) == 15 and "templeSR0011.png" not in names
    with pytest.raises(ValueError, match="coincident camera centres"):
        middlebury.load_middlebury_pair(shared_dir / "data/middlebury_temple_sparse_ring",
                                        "templeSR0001.png", "templeSR0011.png")
