"""Heads as matchers (helpers.experiments.head_matching): pre/post softmax, reciprocity, the cost-volume matcher;
its figures (helpers.viz.head_matching)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from helpers import scoring
from helpers.data import views_from_samples
from helpers.data.semantic import SemanticPair
from helpers.experiments import attention as C
from helpers.experiments import head_matching as HM
from helpers.viz import head_matching as VHM
from helpers.models.hooks import AttentionSite
from helpers.models.organism import Organism, OrganismConfig

torch.set_num_threads(1)


def test_argmax_is_the_same_pre_and_post_softmax_but_columns_differ():
    g = torch.Generator().manual_seed(0)
    # one global site, 2 views x (1 special + 9 patches): rows compete with their own view and the special token
    site = AttentionSite("s", 0, (0, 1), (0, 1), 10, 1, (3, 3))
    scores = torch.randn(3, 4, 20, 20, generator=g) * 3
    pattern = scores.softmax(-1)
    q, k = site.patch_tokens("query", 0), site.patch_tokens("key", 1)
    s_blk, p_blk = scores[..., q, k], pattern[..., q, k]
    assert torch.equal(s_blk.argmax(-1), p_blk.argmax(-1))                  # row argmax: identical
    assert not torch.equal(s_blk.argmax(-2), p_blk.argmax(-2))              # column argmax: not
    assert not torch.equal(HM.dual_softmax(s_blk).argmax(-1), HM.dual_normalise(p_blk).argmax(-1))
    m = torch.rand(3, 9, 9, generator=g) < 0.2
    near = C.dilate_patch_map(m, (3, 3), 1)
    st = HM._direction_stats(s_blk, pattern, site, 0, 1, m, near)
    assert st["agree"].all() and torch.equal(st["hits_pre"], st["hits_post"])
    # the model's pattern mass is the restricted softmax mass times the row's mass on view 2
    torch.testing.assert_close(st["soft_post"], st["row_mass"] * st["soft_pre"], atol=1e-6, rtol=0)
    assert (st["row_mass"] < 1).all() and (st["soft_pre3"] >= st["soft_pre"] - 1e-7).all()
    # the whole-row argmax leaves view 2 for some rows; where it stays, it is the restricted argmax
    assert 0 < st["inside"].float().mean() < 1
    assert torch.equal(st["full_hits"], st["inside"] & st["hits_post"])
    # without the scores (log p instead) every row measure is unchanged, only the dual softmax is lost
    st_log = HM._direction_stats(None, pattern, site, 0, 1, m, near)
    torch.testing.assert_close(st_log["soft_pre"], st["soft_pre"], atol=1e-5, rtol=0)
    assert torch.equal(st_log["hits_pre"], st["hits_pre"]) and torch.isnan(st_log["dual_pre"]).all()


def test_mutual_matches_of_a_permutation_are_all_mutual_and_correct():
    perm = torch.randperm(25, generator=torch.Generator().manual_seed(1))
    c12 = torch.zeros(25, 25)
    c12[torch.arange(25), perm] = 1.0
    pairs = HM.mutual_nearest(c12, c12.T)
    assert len(pairs) == 25 and torch.equal(pairs[:, 1], perm)
    assert HM.mutual_mask(perm, torch.argsort(perm)).all()
    # break reciprocity for source 3: its target now points back at source 4
    c21 = c12.T.clone()
    c21[perm[3], 3], c21[perm[3], 4] = 0.0, 2.0
    pairs = HM.mutual_nearest(c12, c21)
    assert len(pairs) == 24 and 3 not in pairs[:, 0].tolist()
    with pytest.raises(ValueError, match="c21"):
        HM.mutual_nearest(c12, c12[:5])


def test_mutual_chance_matches_monte_carlo():
    g = torch.Generator().manual_seed(2)
    p1, p2, trials = 12, 16, 6000
    m = torch.rand(p1, p2, generator=g) < 0.15
    m[0] = False                                   # a source without a match: not scored
    frac, acc = HM.mutual_chance(m)
    a12 = torch.rand(trials, p1, p2, generator=g).argmax(-1)
    a21 = torch.rand(trials, p2, p1, generator=g).argmax(-1)
    mutual = HM.mutual_mask(a12, a21) & m.any(-1)
    hits = HM.hits_at(a12, m)
    assert frac == pytest.approx(1 / p1)
    assert mutual.float().sum() / (trials * m.any(-1).sum()) == pytest.approx(frac, rel=0.06)
    assert (hits & mutual).sum() / mutual.sum() == pytest.approx(acc, abs=0.02)
    assert acc == pytest.approx(C.chance_level(m))


def stereo_scene(patch_size: int = 8, grid=(8, 10), seed: int = 0):
    """A rectified stereo pair whose true matches map patch centres onto patch centres (integer-patch
    disparities at random depths) and the planted one-hot cost volumes of those matches."""
    rows, cols = grid
    h, w = rows * patch_size, cols * patch_size
    f, b = 80.0, 0.5
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    T1 = np.eye(4)[:3]
    T2 = np.concatenate([np.eye(3), [[-b], [0], [0]]], 1)             # camera 2 is b to the right
    rng = np.random.default_rng(seed)
    # disparities non-increasing along each row: no two patches land on one (no occlusion), depths vary
    disp = -np.sort(-rng.integers(1, 5, (rows, cols)), axis=1).reshape(-1)
    r, c = np.divmod(np.arange(rows * cols), cols)
    keep = c - disp >= 0
    i = np.flatnonzero(keep)
    j = r[keep] * cols + (c[keep] - disp[keep])
    c12 = torch.zeros(rows * cols, rows * cols)
    c12[torch.as_tensor(i), torch.as_tensor(j)] = 1.0
    pts1 = HM.patch_centres(i, grid, patch_size)
    pts2 = HM.patch_centres(j, grid, patch_size)
    sample = SimpleNamespace(pts1=pts1, pts2=pts2, K=np.stack([K, K]), extrinsics=np.stack([T1, T2]),
                             meta={"config": "stereo"})
    return sample, c12, grid, patch_size


def test_planted_volumes_recover_f_with_zero_error():
    sample, c12, grid, ps = stereo_scene()
    p1, p2, pairs = HM.match_points(c12, c12.T.clone(), grid, ps)
    assert len(pairs) == int(c12.sum())
    row = scoring.match_scores(sample, p1, p2, "ransac", threshold=ps / 2, pose=True)
    assert row["valid"] and row["inliers"] == len(p1)
    assert row["sampson"] < 1e-6 and row["rot_err"] < 1e-3
    # too few matches: no F, NaN errors (counted as failures by compare)
    few = scoring.match_scores(sample, p1[:5], p2[:5], "ransac", threshold=ps / 2, pose=True)
    assert not few["valid"] and np.isnan(few["sampson"])


def test_oracle_patch_matches_and_compare():
    sample, c12, grid, ps = stereo_scene()
    pairs = HM.oracle_patch_matches(sample.pts1, sample.pts2, grid, ps)
    assert torch.equal(pairs, torch.nonzero(c12))            # one true target per matched source patch
    # patch centres in the OpenCV pixel convention: patch (r, c) holds pixels floor((x + 0.5) / p) == c
    xy = HM.patch_centres(np.array([0, 11, 79]), grid, ps)
    assert xy.tolist() == [[3.5, 3.5], [11.5, 11.5], [75.5, 59.5]]
    assert (np.floor((xy + 0.5) / ps) == [[0, 0], [1, 1], [9, 7]]).all()
    a = [{"sampson": x, "config": "small"} for x in (1.0, 2.0, 3.0, np.nan, 1.0)]
    b = [{"sampson": x, "config": "small"} for x in (2.0, 3.0, 5.0, 1.0, np.nan)]
    cmp = HM.compare(a, b, n_boot=200)
    assert cmp["n"] == 3 and cmp["fail_a"] == 1 and cmp["fail_b"] == 1
    assert cmp["diff"] == pytest.approx(2.0 - 3.0) and cmp["wins_a"] == 1.0 and cmp["hi"] <= 0


@pytest.fixture(scope="module")
def tiny_model() -> Organism:
    torch.manual_seed(0)
    m = Organism(OrganismConfig.tiny()).eval()
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.endswith("gamma"):
                p.fill_(1.0)
    return m


def random_pairs(n: int = 3, size: int = 64, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kps1 = rng.uniform(0, size - 1, (12, 2)).astype(np.float32)
        kps2 = np.clip(kps1 + rng.normal(0, 10, kps1.shape), 0, size - 1).astype(np.float32)
        out.append(SemanticPair(rng.integers(0, 255, (2, size, size, 3), dtype=np.uint8), kps1, kps2))
    return out


def test_head_matching_on_a_model_agrees_with_chapter_5(tiny_model):
    pairs = random_pairs()
    hm = HM.head_matching(tiny_model, pairs, batch_size=2)
    assert hm.has_scores and hm.layers == (0, 1) and hm.grid == (4, 4) and hm.num_pairs == 3
    assert torch.allclose(hm.rate("agree"), torch.ones(()).double())
    acc = C.attention_accuracy(tiny_model, pairs)
    torch.testing.assert_close(hm.rate("argmax_post").float(), acc.acc)
    torch.testing.assert_close(hm.rate("argmax_pre"), hm.rate("argmax_post"))
    assert (hm.rate("soft_post") <= hm.rate("soft_pre") + 1e-9).all()
    torch.testing.assert_close(hm.chance("argmax_post").float(), acc.chance)
    assert hm.chance("mutual_fraction").tolist() == pytest.approx([1 / 16, 1 / 16])
    v, lo, hi = hm.interval("argmax_post", 1, 0, "12", n_boot=200)
    assert lo <= v <= hi
    assert hm.rate("argmax_post", [0, 0]).shape == (2, 2, 2)
    # the cost volume of one head is that head's pattern block
    c12, c21 = HM.cost_volumes(tiny_model, pairs[:1], [(1, 0)])
    _, trace = tiny_model.run_with_trace(views_from_samples(pairs[:1]), "aggregator.global_blocks.1.attn.hook_pattern")
    site = tiny_model.attention_sites(2, (64, 64))[1]
    torch.testing.assert_close(c12[0], site.patch_block(trace[site.name], 0, 1)[0, 0])
    s12, _ = HM.cost_volumes(tiny_model, pairs[:1], [(1, 0)], source="scores")
    assert torch.equal(s12.argmax(-1), c12.argmax(-1))


def test_sift_on_hires_images_maps_points_back_like_upsampling():
    import cv2

    sample, _, _, _ = stereo_scene()
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (64, 96, 3)).astype(np.uint8), (3, 3), 0)
    sample.images = np.stack([tex[:, :80], tex[:, 8:88]])            # view 2: the scene shifted 8 px
    big = SimpleNamespace(images=np.stack([cv2.resize(im, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
                                           for im in sample.images]))
    up = HM.sift_rows([sample], upsample=2)[0]
    hi = HM.sift_rows([sample], hires=[big])[0]
    assert up["matches"] >= 8 and up["matches"] == hi["matches"]
    assert up["sampson"] == pytest.approx(hi["sampson"], nan_ok=True) and hi["method"] == "SIFT (2x renders)"
    with pytest.raises(ValueError, match="same pairs"):
        HM.sift_rows([sample], hires=[big, big])


def test_figures_draw_the_results(tiny_model):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = random_pairs(2)
    hm = HM.head_matching(tiny_model, pairs)
    fig, axes = plt.subplots(1, 3)
    VHM.plot_pre_post(axes[0], hm)
    VHM.plot_mutual(axes[1:], hm)
    assert len(axes[0].lines) == 3 + 1  # pre, post, argmax and the chance line
    rows = [{"method": m, "config": "small", "sampson": v} for m, v in (("a", 0.5), ("a", float("nan")))]
    fig, axes = plt.subplots(1, 3)
    VHM.plot_pairs_scatter(axes[0], rows, [dict(r, method="b", sampson=1.0) for r in rows])
    VHM.plot_differences(axes[1], {"a - b": {"diff": -0.5, "lo": -0.7, "hi": -0.2, "n": 1}})
    pts = np.array([[3.0, 3.0], [20.0, 10.0]])
    VHM.plot_matches(axes[2], SimpleNamespace(images=np.zeros((2, 32, 32, 3), np.uint8)), pts, pts, np.array([1, 0]), 16)
    assert len(axes[2].lines) >= 2
    plt.close("all")
