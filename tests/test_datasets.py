"""The pair format, the synthetic splits on disk, real loaders (COLMAP, Middlebury, DTU), binning."""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers.data.synthetic import scenes
from helpers.data import (ANGLE_BINS, PairSample, bin_pairs_by_angle, load_colmap, load_dtu,
                              load_middlebury, pair_angle_histogram, sample_pairs_by_angle,
                              synthetic_split)
from helpers import geometry
from helpers.data.real.views import read_dtu_cam, read_pfm, write_dtu_cam, write_pfm

ROOT = Path(__file__).resolve().parents[1]


def _sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def pair():
    return scenes.render_pair("chair", 1, "small", 50, (32, 40), seed=0)


def test_npz_round_trip_is_exact_and_deterministic(pair, tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    pair.to_npz(a)
    pair.to_npz(b)
    assert _sha(a) == _sha(b)
    back = PairSample.from_npz(a)
    for k in ("images", "K", "extrinsics", "depth", "F", "pts1", "pts2", "normals", "ids"):
        np.testing.assert_array_equal(getattr(back, k), getattr(pair, k))
    assert back.meta == json.loads(json.dumps(pair.meta))
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporary file


def test_make_synthetic_is_byte_identical_and_resumes(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "data_scripts"))
    import make_synthetic

    monkeypatch.setattr("helpers.data.synthetic.scenes.SCALES", dict(scenes.SCALES, ci=dict(scenes.SCALES["ci"], resolution=24)))
    monkeypatch.setattr("helpers.data.synthetic.scenes.SMALL_TEST_CATEGORIES", ("cap",))
    args = ["--scale", "ci", "--split", "test_small", "--seed", "3"]
    assert make_synthetic.main(["--out", str(tmp_path / "a"), *args]) == 0
    assert make_synthetic.main(["--out", str(tmp_path / "b"), *args]) == 0
    ma = json.loads((tmp_path / "a/test_small/manifest.json").read_text())
    mb = json.loads((tmp_path / "b/test_small/manifest.json").read_text())
    assert ma == mb and len(ma["files"]) == 4
    for name, digest in ma["files"].items():
        assert _sha(tmp_path / "a/test_small" / name) == digest
    # interrupted run: a file is missing and another is truncated -> the rerun repairs both
    names = sorted(ma["files"])
    (tmp_path / "a/test_small" / names[0]).unlink()
    (tmp_path / "a/test_small" / names[1]).write_bytes(b"junk")
    assert make_synthetic.main(["--out", str(tmp_path / "a"), *args, "--verify"]) == 0
    for name, digest in ma["files"].items():
        assert _sha(tmp_path / "a/test_small" / name) == digest
    # a different seed into the same folder is refused
    with pytest.raises(ValueError, match="seed"):
        make_synthetic.main(["--out", str(tmp_path / "a"), "--scale", "ci", "--split", "test_small", "--seed", "4"])
    # and synthetic_split reads the folder back
    got = synthetic_split("test_small", "ci", root=tmp_path / "a", seed=3)
    assert len(got) == 4 and got[0].images.shape[1:] == (24, 24, 3)


def test_triplets_on_disk(tmp_path, monkeypatch):
    from helpers.data import synthetic_triplets

    monkeypatch.setattr("helpers.data.synthetic.scenes.SCALES", dict(scenes.SCALES, ci=dict(scenes.SCALES["ci"], resolution=24)))
    monkeypatch.setattr("helpers.data.synthetic.scenes.SMALL_TEST_CATEGORIES", ("cap",))
    sys.path.insert(0, str(ROOT / "data_scripts"))
    import make_synthetic

    assert make_synthetic.main(["--out", str(tmp_path), "--split", "test_small", "--triplets"]) == 0
    m = json.loads((tmp_path / "test_small_triplets/manifest.json").read_text())
    assert m["kind"] == "triplets" and len(m["files"]) == 3
    disk = synthetic_triplets("test_small", "ci", root=tmp_path)
    mem = synthetic_triplets("test_small", "ci")
    for a, b in zip(disk, mem):
        np.testing.assert_array_equal(a.images, b.images)
        assert a.meta == json.loads(json.dumps(b.meta))
    p = disk[0].pair(0, 1)
    assert geometry.sampson_distance(p.pts1, p.pts2, p.F, squared=False).max() < 1e-3


def test_synthetic_split_in_memory_matches_render_pair():
    specs = scenes.split_specs("test_small", "ci", resolution=24)
    spec = dict(specs[0])
    s = scenes.render_pair(**spec)
    assert s.meta["pair_id"] == spec["pair_id"]
    assert geometry.sampson_distance(s.pts1, s.pts2, s.F, squared=False).max() < 1e-3


def test_colmap_loader(shared_dir):
    v = load_colmap(shared_dir / "data/colmap_maupertuis/reconstruction")
    assert len(v) == 4
    np.testing.assert_allclose(v.K[0][:2, 2], [959.0, 539.0])  # COLMAP 959.5, 539.5 minus 0.5
    pairs = v.sample_pairs()
    assert len(pairs) == 6
    for i, j in pairs:
        p = v.pair(i, j)
        assert p.images is None and len(p.pts1) > 100
        assert np.median(geometry.sampson_distance(p.pts1, p.pts2, p.F, squared=False)) < 0.5
        r = p.swapped()
        np.testing.assert_allclose(r.F, p.F.T)
        assert np.median(geometry.sampson_distance(r.pts1, r.pts2, r.F, squared=False)) < 0.5
    p = v.pair(0, 1, max_side=480)  # resizing scales K and the points together
    assert p.image_size(0) == (270, 480) and np.median(geometry.sampson_distance(p.pts1, p.pts2, p.F, squared=False)) < 0.5 / 4 + 0.1


def test_middlebury_loader(shared_dir):
    v = load_middlebury(shared_dir / "data/middlebury_temple_sparse_ring")
    assert len(v) == 16 and tuple(v.sizes[0]) == (480, 640)
    pairs = v.sample_pairs(per_bin=3, seed=0)
    angles = [float(np.degrees(np.arccos(np.clip(v.extrinsics[i][2, :3] @ v.extrinsics[j][2, :3], -1, 1))))
              for i, j in pairs]
    assert all(0 < a <= 120 for a in angles)
    assert pair_angle_histogram(angles).max() <= 3
    p = v.pair(*pairs[0])
    assert p.images.shape == (2, 480, 640, 3) and p.images.dtype == np.uint8
    assert np.linalg.matrix_rank(p.F.astype(np.float64), tol=1e-6) == 2


def test_dtu_loader_on_written_files(tmp_path, pair):
    root = tmp_path / "dtu"
    (root / "Cameras").mkdir(parents=True)
    (root / "Depths/scan1_train").mkdir(parents=True)
    for v in range(2):
        write_dtu_cam(root / f"Cameras/{v:08d}_cam.txt", pair.K[v], pair.extrinsics[v])
        d = np.where(np.isfinite(pair.depth[v]), pair.depth[v], 0)  # MVSNet: 0 = no depth
        write_pfm(root / f"Depths/scan1_train/depth_map_{v:04d}.pfm", d)
    K, T, rng = read_dtu_cam(root / "Cameras/00000000_cam.txt")
    np.testing.assert_allclose(K, pair.K[0], rtol=1e-6)
    np.testing.assert_allclose(read_pfm(root / "Depths/scan1_train/depth_map_0001.pfm"), d)
    views = load_dtu(root, 1, cam_image_size=(32, 40))
    p = views.pair(0, 1)
    assert p.images is None and p.depth.shape == (2, 32, 40)
    assert geometry.sampson_distance(p.pts1, p.pts2, p.F, squared=False).max() < 1e-3
    # the same visibility test as the synthetic pairs (which also drop back-facing points)
    assert len(p.pts1) >= len(pair.pts1) > 0
    with pytest.raises(FileNotFoundError, match="MVSNet"):
        load_dtu(tmp_path / "nothing", 1)


def test_angle_bins():
    # 18 cameras on a circle looking at the centre, every 7 degrees (no angle on a bin edge)
    Ts = [geometry.look_at((4 * np.cos(np.radians(a)), 4 * np.sin(np.radians(a)), 0.0), (0, 0, 0))
          for a in range(0, 126, 7)]
    bins = bin_pairs_by_angle(np.stack(Ts))
    assert list(bins) == list(ANGLE_BINS)
    assert all(j > i for ps in bins.values() for i, j in ps)
    assert len(bins[15]) == 17 + 16     # 7 and 14 degrees apart
    assert len(bins[30]) == 15 + 14     # 21 and 28 degrees
    got = sample_pairs_by_angle(np.stack(Ts), per_bin=5, seed=0)
    assert len(got) == 5 * len(ANGLE_BINS)
    assert got == sample_pairs_by_angle(np.stack(Ts), per_bin=5, seed=0)

