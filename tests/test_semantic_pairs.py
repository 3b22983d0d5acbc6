"""Semantic keypoint pairs: the format and its patch map (helpers.data.semantic), SPair-71k
(helpers.data.real.spair) and synthetic instance pairs (helpers.data.synthetic.semantic)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from helpers.data.real.spair import load_spair
from helpers.data.semantic import SemanticPair, keypoint_patch_map
from helpers.data.synthetic.semantic import synthetic_semantic_pairs


def test_keypoint_patch_map_pixel_convention():
    m = keypoint_patch_map(np.array([[3.4, 0.0], [3.6, 0.0]]), np.array([[0.0, 4.0], [-1.0, 0]]),
                           4, (2, 3))
    assert m[0, 3] and m.sum() == 1  # x = 3.4 -> column 0; x = 3.6 -> column 1 (dropped: partner outside)


def write_tiny_spair(root):
    """A two-image, one-pair SPair-71k tree in the official layout."""
    (root / "JPEGImages" / "chair").mkdir(parents=True)
    (root / "PairAnnotation" / "test").mkdir(parents=True)
    (root / "Layout" / "large").mkdir(parents=True)
    for name, w, h in (("a.jpg", 40, 20), ("b.jpg", 30, 30)):
        Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(root / "JPEGImages" / "chair" / name)
    ann = {"pair_id": 1, "src_imname": "a.jpg", "trg_imname": "b.jpg", "category": "chair",
           "src_kps": [[0, 0], [39, 19], [20, 10]], "trg_kps": [[5, 5], [29, 29], [15, 15]],
           "src_bndbox": [0, 0, 39, 19], "trg_bndbox": [0, 0, 29, 29], "kps_ids": ["1", "4", "7"],
           "viewpoint_variation": 1}
    name = "000001-a-b:chair"
    (root / "PairAnnotation" / "test" / f"{name}.json").write_text(json.dumps(ann))
    (root / "Layout" / "large" / "test.txt").write_text(name + "\n")


def test_spair_loader_on_a_tiny_tree(tmp_path):
    write_tiny_spair(tmp_path)
    (pair,) = load_spair(tmp_path, "test", size=16, crop=False)
    assert pair.images.shape == (2, 16, 16, 3) and pair.images.dtype == np.uint8
    assert pair.meta["category"] == "chair" and pair.meta["kps_ids"] == ["1", "4", "7"]
    # pixel-centre scaling: x' = (x + 0.5) * 16 / 40 - 0.5
    np.testing.assert_allclose(pair.kps1[1], [(39.5) * 16 / 40 - 0.5, 19.5 * 16 / 20 - 0.5], atol=1e-5)
    np.testing.assert_allclose(pair.kps2[2], [15.5 * 16 / 30 - 0.5] * 2, atol=1e-5)
    cropped = load_spair(tmp_path, size=16)[0]
    assert len(cropped.kps1) == len(cropped.kps2) >= 1
    with pytest.raises(FileNotFoundError, match="SPair-71k.tar.gz"):
        load_spair(tmp_path / "missing")


def test_synthetic_semantic_pairs_are_visible_and_deterministic():
    a = synthetic_semantic_pairs(("mug",), 1, size=48, num_points=300, seed=3)
    b = synthetic_semantic_pairs(("mug",), 1, size=48, num_points=300, seed=3)
    (p,) = a
    assert p.images.shape == (2, 48, 48, 3) and len(p.kps1) == len(p.kps2) > 10
    assert np.all((p.kps1 > -0.5) & (p.kps1 < 47.5)) and np.all((p.kps2 > -0.5) & (p.kps2 < 47.5))
    np.testing.assert_array_equal(p.kps1, b[0].kps1)
    assert p.meta["instances"][0] != p.meta["instances"][1]


def test_keypoint_patch_map_drops_keypoints_outside_the_grid_in_either_view():
    # 2 x 3 grid of 4 px patches; source (11.4, 7.4) is patch (1, 2) = 5, (11.6, 0) is outside (x >= 11.5)
    m = keypoint_patch_map(np.array([[11.4, 7.4], [11.6, 0.0], [0.0, 0.0]], np.float32),
                           np.array([[0.0, 0.0], [0.0, 0.0], [4.0, 8.0]], np.float32), 4, (2, 3))
    assert m[5, 0] and m.sum() == 1  # the third partner (row 2) is below the grid
    assert not keypoint_patch_map(np.zeros((0, 2)), np.zeros((0, 2)), 4, (2, 3)).any()
    pair = SemanticPair(np.zeros((2, 8, 12, 3), np.uint8), np.zeros((1, 2), np.float32), np.zeros((1, 2), np.float32))
    assert pair.meta == {}
