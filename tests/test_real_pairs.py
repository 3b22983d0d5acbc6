"""Real pairs: the ground-truth F of the motorcycle pair and of the Middlebury temple ring agrees
with SIFT + RANSAC inlier matches to well under a pixel (median Sampson distance)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import geometry as g
from helpers.geometry import matching as m
from helpers.data.real import middlebury
from helpers.data.real import motorcycle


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


# ---------------------------------------------------------------------------------------------
# real pairs at a model's input size (helpers.data.real.folders, data_scripts/convert_middlebury.py)
# ---------------------------------------------------------------------------------------------

from helpers.data.real import folders as rp


def test_square_window_keeps_the_epipolar_geometry():
    d = motorcycle.load_motorcycle()
    ys, xs = np.nonzero(np.isfinite(d["disparity"]))
    sel = np.random.default_rng(0).choice(len(xs), 2000, replace=False)
    x1 = np.stack([xs[sel], ys[sel]], 1).astype(np.float64)
    x2 = x1 - np.stack([d["disparity"][ys[sel], xs[sel]], np.zeros(len(sel))], 1)
    K1, to_w = rp.square_window(d["K"][0], 120, 0, 500, 96)
    K2, _ = rp.square_window(d["K"][1], 120, 0, 500, 96)
    F = g.fundamental_from_cameras(K1, d["extrinsics"][0], K2, d["extrinsics"][1])
    assert g.sampson_distance(to_w(x1), to_w(x2), F, squared=False).max() < 1e-6
    # pixel centres: the window's first pixel centre is the mean of the 500/96 source pixels it covers
    np.testing.assert_allclose(to_w([[120 + (500 / 96 - 1) / 2, (500 / 96 - 1) / 2]]), [[0, 0]], atol=1e-9)


def test_visible_disparity_hides_what_a_nearer_surface_covers():
    disp = np.ones((1, 12))
    disp[0, 6:9] = 3.0            # a near object: its pixels land 3 px left in the right view
    disp[0, 11] = np.inf          # unknown
    vis = rp._visible_disparity(disp, tol=0.5)
    # background pixels 4 and 5 land on right pixels 3 and 4, which the object (6, 7 -> 3, 4) covers
    assert not vis[0, 4] and not vis[0, 5] and not vis[0, 11]
    assert vis[0, 3] and vis[0, 6:9].all() and vis[0, 9]


def test_motorcycle_pairs_are_dense_and_on_their_rows():
    pairs = rp.motorcycle_pairs(size=32, windows=2)
    assert len(pairs) == 2 and pairs[0].meta["window"][0] == 0 and pairs[1].meta["window"][0] == 741 - 500
    for p in pairs:
        assert p.images.shape == (2, 32, 32, 3) and p.meta["correspondences"] == rp.DISPARITY
        assert len(p.pts1) > 0.5 * 32 * 32                    # dense: most window pixels
        np.testing.assert_allclose(p.pts1[:, 1], p.pts2[:, 1], atol=1e-4)   # rectified: same row
        assert (p.pts2[:, 0] <= p.pts1[:, 0] + 1e-4).all()      # x_right = x_left - d, d > 0
        assert p.sampson().max() < 1e-3 and rp.angle_bin_label(p.angle_deg) == "0 (parallel)"


def test_angle_bins_are_the_study_s():
    assert [rp.angle_bin_label(a) for a in (0.0, 10, 15, 15.1, 120, 130)] == \
        ["0 (parallel)", "(0, 15]", "(0, 15]", "(15, 30]", "(105, 120]", "> 120"]
    labels = ["(105, 120]", "> 120", "(15, 30]", "0 (parallel)", "(90, 105]"]
    assert sorted(labels, key=rp.angle_bin_order) == ["0 (parallel)", "(15, 30]", "(90, 105]", "(105, 120]", "> 120"]


def test_pair_folders_write_resumably_and_read_back(tmp_path):
    pairs = rp.motorcycle_pairs(size=32, windows=2)
    out = tmp_path / "moto"
    m1 = rp.write_pairs(pairs, out, {"size": 32})
    stamps = {f.name: f.stat().st_mtime_ns for f in out.glob("*.npz")}
    m2 = rp.write_pairs(pairs, out, {"size": 32})          # resumed: nothing rewritten
    assert m1 == m2 and m1["num_pairs"] == 2
    assert stamps == {f.name: f.stat().st_mtime_ns for f in out.glob("*.npz")}
    with pytest.raises(ValueError, match="size=32"):
        rp.write_pairs(pairs, out, {"size": 64})
    back = rp.load_pairs(out, size=32)
    assert [p.meta["pair_id"] for p in back] == ["motorcycle_w0", "motorcycle_w1"]
    np.testing.assert_array_equal(back[1].pts2, pairs[1].pts2)
    assert len(rp.load_pairs(out, per_bin=1)) == 1           # one scene, one angle bin
    with pytest.raises(ValueError, match="--size 96"):
        rp.load_pairs(out, size=96)
    assert rp.data_kind(out) == "pairs" and rp.data_kind(None) == "synthetic"
    (tmp_path / "syn" / "test").mkdir(parents=True)
    (tmp_path / "syn" / "test" / "manifest.json").write_text('{"split": "test", "scale": "ci", "files": {}}')
    assert rp.data_kind(tmp_path / "syn") == "synthetic"
    with pytest.raises(FileNotFoundError, match="not a folder"):
        rp.data_kind(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no pair .npz"):
        rp.data_kind(tmp_path / "empty")


def test_temple_ring_pairs_are_sift_verified_by_the_ground_truth(shared_dir):
    pairs = list(rp.temple_ring_pairs(shared_dir / "data/middlebury_temple_sparse_ring", size=96, per_bin=1))
    assert len(pairs) >= 3
    bins = [rp.angle_bin_label(p.angle_deg) for p in pairs]
    assert len(set(bins)) == len(bins) and all(b != "> 120" for b in bins)   # at most one per study bin
    for p in pairs:
        assert p.meta["correspondences"] == rp.SIFT_GT_F and len(p.pts1) >= 8
        assert p.sampson().max() < 1.0 * 96 / 480 + 1e-3    # < 1 px at 480 px, scaled to the window
        assert p.images.shape == (2, 96, 96, 3) and {"templeSR0001.png", "templeSR0011.png"} != set(p.meta["names"])


def test_feature_cache_reads_real_pairs(tmp_path):
    """data_scripts/cache_features.py --data-root on a folder of real pairs: every pair cached as a
    test pair, with its own ground-truth F and correspondences; triplets are refused."""
    import sys
    from pathlib import Path

    from helpers.experiments import probing

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data_scripts"))
    import cache_features

    pairs = rp.motorcycle_pairs(size=32, windows=2)
    rp.write_pairs(pairs, tmp_path / "moto", {"size": 32})
    assert cache_features.main(["--data-root", str(tmp_path / "moto"), "--resolution", "32",
                                "--out", str(tmp_path / "feat"), "--num-points", "16"]) == 0
    fs = probing.load_features(tmp_path / "feat")
    assert len(fs.meta) == 2 and fs.info["extra"]["split"] == "real"
    assert fs.meta[0]["correspondences"] == pairs[0].meta["correspondences"]
    np.testing.assert_allclose(np.asarray(g.normalize_fundamental(fs.F[0, 0].numpy())),
                               np.asarray(g.normalize_fundamental(np.asarray(pairs[0].F, np.float64))), atol=1e-6)
    with pytest.raises(SystemExit, match="triplets come from the synthetic scenes"):
        cache_features.main(["--data-root", str(tmp_path / "moto"), "--triplets", "--out", str(tmp_path / "t")])
