"""Perturbations of chapter 7: occlusion masks exactly what it says, lighting variants change only
the chosen view, and the failure rule is the study's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import scoring
from helpers.experiments import priors
from helpers.data import patch_correspondences, views_from_samples
from helpers.data.synthetic.scenes import render_pair

PATCH = 8


@pytest.fixture(scope="module")
def pair():
    return render_pair("chair", 0, "small", 50, 64, seed=0)


def test_occlusion_masks_exactly_the_chosen_patches(pair):
    occ = priors.occlude(pair, PATCH, n_patches=3, rng=np.random.default_rng(0))
    assert len(occ.sources) == 3
    corr = patch_correspondences(pair, PATCH, "12")
    assert np.array_equal(occ.targets, corr[occ.sources])
    grid = (64 // PATCH, 64 // PATCH)
    masked = occ.masked.reshape(grid)
    # every target patch and its 3x3 neighbourhood is masked, nothing else
    expected = np.zeros(grid, bool)
    for j in np.flatnonzero(occ.targets.any(0)):
        r, c = divmod(j, grid[1])
        expected[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = True
    assert np.array_equal(masked, expected)
    img = occ.sample.images[1]
    for r in range(grid[0]):
        for c in range(grid[1]):
            block = img[r * PATCH:(r + 1) * PATCH, c * PATCH:(c + 1) * PATCH]
            original = pair.images[1][r * PATCH:(r + 1) * PATCH, c * PATCH:(c + 1) * PATCH]
            if masked[r, c]:
                assert (block == 255).all()
            else:
                assert np.array_equal(block, original)
    assert np.array_equal(occ.sample.images[0], pair.images[0]), "view 1 must stay untouched"
    assert np.array_equal(occ.sample.F, pair.F) and np.array_equal(occ.sample.pts1, pair.pts1)


def test_occlusion_without_correspondences_is_a_clear_error(pair):
    from dataclasses import replace

    empty = replace(pair, pts1=pair.pts1[:0], pts2=pair.pts2[:0])
    with pytest.raises(ValueError, match="no patch with a known correspondence"):
        priors.occlude(empty, PATCH, 2, np.random.default_rng(0))


def test_lighting_variant_changes_only_the_chosen_view(pair):
    variant = render_pair("chair", 0, "small", 50, 64, lighting=("three_point", "neon"), seed=0)
    assert np.array_equal(variant.images[0], pair.images[0])
    assert (variant.images[1] != pair.images[1]).mean() > 0.1
    assert np.array_equal(variant.F, pair.F), "lighting must not move the cameras"


def test_failure_rule_is_invalid_or_above_10px():
    errors = np.array([0.5, 2.0, 10.0, 10.5, np.nan])
    valid = np.array([True, True, True, True, False])
    s = scoring.failure_summary(errors, valid)
    assert s["failure_rate"] == pytest.approx(2 / 5)
    assert s["median_px"] == pytest.approx(2.0)
    assert s["failed"].tolist() == [False, False, False, True, True]


def test_failure_threshold_scales_with_the_image_width():
    assert scoring.failure_threshold_px(518) == pytest.approx(10.0)
    assert scoring.failure_threshold_px(96) == pytest.approx(10.0 * 96 / 518)
    with pytest.raises(ValueError, match="positive"):
        scoring.failure_threshold_px(0)


def test_compare_methods_marks_failures_per_pair_at_the_scaled_threshold(pair, monkeypatch):
    e = np.array([0.1, 1.5, 2.5, np.nan])
    rows = [{"method": "x", "config": "small", "valid": bool(np.isfinite(x)), "sampson": x} for x in e]
    monkeypatch.setattr(priors, "score_run", lambda model, samples, device="cpu": scoring.PairScores.from_rows(rows))
    monkeypatch.setattr(priors, "sift_rows", lambda samples, method, upsample=1: rows[::-1])
    res = priors.compare_methods(None, [pair] * 4)  # 64 px images: threshold 10 * 64 / 518 = 1.24 px
    assert res["model"]["threshold_px"] == pytest.approx(10 * 64 / 518)
    assert res["model"]["failed"].tolist() == [False, True, True, True]
    assert res["model"]["failure_rate"] == pytest.approx(3 / 4)
    assert res["sift_ransac"]["failed"].tolist() == [True, True, True, False]


def test_ground_truth_f_scores_zero_and_baselines_run(pair):
    assert scoring.sampson_rms(pair.pts1, pair.pts2, pair.F) < 1e-3
    scores = scoring.PairScores.from_rows(scoring.sift_rows([pair], "ransac", upsample=4))
    errors, valid = scores.errors, scores.valid
    assert errors.shape == valid.shape == (1,)
    assert (not valid[0]) or np.isfinite(errors[0])
    with pytest.raises(ValueError, match="method must be one of"):
        scoring.sift_rows([pair], "orb")


def test_missing_matcher_weights_say_what_to_download(tmp_path):
    with pytest.raises(FileNotFoundError, match="LoFTR weights not found"):
        priors.LoFTRMatcher(tmp_path / "loftr_outdoor.ckpt")


def test_matched_heads_counts_per_layer_and_head(pair):
    from dataclasses import replace

    from helpers.models.organism import Organism, OrganismConfig

    torch.manual_seed(0)
    cfg = OrganismConfig.tiny()
    model = Organism(cfg).eval()
    small = replace(pair, images=pair.images[:, :32, :32], depth=pair.depth[:, :32, :32],
                    pts1=pair.pts1[(pair.pts1 < 31.5).all(1) & (pair.pts2 < 31.5).all(1)],
                    pts2=pair.pts2[(pair.pts1 < 31.5).all(1) & (pair.pts2 < 31.5).all(1)],
                    ids=pair.ids[:, :32, :32])
    occ = priors.occlude(small, cfg.patch_size, 2, np.random.default_rng(0), on_object=False)
    hits = priors.matched_heads(model, small, occ.sources, occ.targets)
    assert hits.shape == (cfg.depth, cfg.num_heads, len(occ.sources)) and hits.dtype == bool
    # the reducer path agrees with reading the full pattern
    views = views_from_samples([small])
    site = [s for s in model.attention_sites(2, (32, 32)) if s.covers(0, 1)][0]
    _, trace = model.run_with_trace(views, [site.name])
    block = site.patch_block(trace[site.name], 0, 1)[0]
    best = block[:, occ.sources].argmax(-1)
    expected = np.take_along_axis(occ.targets[None], best.numpy()[..., None], -1)[..., 0]
    assert np.array_equal(hits[0], expected)
