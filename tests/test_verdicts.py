"""Each chapter's claims on a null sample (no effect: nothing may come out "reproduced") and a planted
one (the effect the study reports, built into the sample: the claims about it must be reproduced).

The samples have the book's ci shape: 40 test pairs from 8 scenes, 8 layers, 4 heads.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import verdicts
from helpers.claims import NOT_TESTABLE, REPRODUCED
from helpers.experiments.attention_results import HeadAccuracy

N, L, H, SCENES = 40, 8, 4, 8
GROUPS = [f"scene-{i // (N // SCENES)}" for i in range(N)]


def by_key(ev):
    return {e.key: e.verdict for e in ev}


def assert_null(ev):
    got = by_key(ev)
    assert REPRODUCED not in got.values(), got


# ------------------------------------------------------------------------------------------ chapter 4
def probing_sample(planted: bool, seed: int):
    rng = np.random.default_rng(seed)
    difficulty = rng.gamma(2.0, 1.5, N)  # per-pair, shared by every probe
    noise = lambda: rng.normal(0, 0.3, (L, N))  # noqa: E731
    base = 6.0 + difficulty
    if planted:  # F readable from layer 3 on (drop at 3 of 0..7: relative depth 0.43), rank 2 there too
        drop = np.where(np.arange(L) >= 3, 4.0, 0.0)[:, None] + 0.1 * np.arange(L)[:, None]
        mlp = base - drop + noise()
        linear = base - 0.6 * drop + noise()
        one = base - 0.3 * drop + noise()
        sv = np.where(np.arange(L) == 3, 1e-3, 0.1)[:, None] * rng.uniform(0.5, 1.5, (L, N))
    else:
        mlp, linear, one = base + noise(), base + noise(), base + noise()
        sv = rng.uniform(0.05, 0.15, (L, N))
    random_weights = base + noise()
    constant = base + rng.normal(0, 0.3, N)
    # the chapter picks each probe's layer on validation pairs: an independent draw of the same curves
    val = {k: np.median(v, 1) + rng.normal(0, 0.3 / np.sqrt(N), L) for k, v in (("mlp", mlp), ("linear", linear),
                                                                               ("one_epoch", one))}
    best = {k: int(v.argmin()) for k, v in val.items()}
    return dict(mlp=mlp, constant=constant, linear=linear, one_epoch=one, sv_ratio=sv, best=best,
                random_weights=random_weights, groups=GROUPS)


@pytest.mark.parametrize("seed", range(3))
def test_probing_null_never_reproduces(seed):
    assert_null(verdicts.probing_claims(**probing_sample(False, seed), seed=seed))


def test_probing_planted_is_reproduced():
    got = by_key(verdicts.probing_claims(**probing_sample(True, 0)))
    for key in ("ch4.readable", "ch4.learned", "ch4.middle", "ch4.mlp_vs_linear", "ch4.one_epoch", "ch4.rank2"):
        assert got[key] == REPRODUCED, (key, got)
    assert got["ch4.dust3r"] == NOT_TESTABLE


# ------------------------------------------------------------------------------------------ chapter 5
def head_accuracy(planted: bool, seed: int, trials: int = 30, disp_trials: int = 20, chance: float = 0.02):
    """Per-pair tallies of a model whose attention is uniform (null) or whose layer-3 head 1 hits
    half the displaced matches in both directions (planted)."""
    rng = np.random.default_rng(seed)
    p = np.full((L, H, 2), chance)
    p_disp = np.full((L, H, 2), chance)
    if planted:
        p[3, 1], p_disp[3, 1] = 0.6, 0.5
    hits = torch.as_tensor(rng.binomial(trials, np.broadcast_to(p, (N, L, H, 2))))
    disp_hits = torch.as_tensor(rng.binomial(disp_trials, np.broadcast_to(p_disp, (N, L, H, 2))))
    counts = torch.full((N, 2), trials)
    disp_counts = torch.full((N, 2), disp_trials)
    pp = {"hits": hits, "disp_hits": disp_hits, "counts": counts, "disp_counts": disp_counts,
          "same": torch.as_tensor(rng.binomial(trials, 0.05, (N, 2))),
          "expected": counts * chance, "disp_expected": disp_counts * chance}
    acc = HeadAccuracy(acc=torch.zeros(L, H, 2), disp_acc=torch.zeros(L, H, 2), hits=hits.sum(0),
                       disp_hits=disp_hits.sum(0), counts=counts.sum(0), disp_counts=disp_counts.sum(0),
                       chance=torch.full((2,), chance), disp_chance=torch.full((2,), chance),
                       same_position=torch.zeros(2), layers=tuple(range(L)), heads=tuple(range(H)), per_pair=pp)
    return acc.subset_pairs(range(N))  # recomputes the rates from the tallies


@pytest.mark.parametrize("seed", range(3))
def test_attention_null_never_reproduces(seed):
    ev = verdicts.attention_claims(head_accuracy(False, seed), head_accuracy(False, 100 + seed), GROUPS, L,
                                   seed=seed, n_boot=300)
    assert_null(ev)


def test_attention_planted_is_reproduced():
    ev = verdicts.attention_claims(head_accuracy(True, 0), head_accuracy(False, 100), GROUPS, L, n_boot=300)
    got = by_key(ev)
    for key in ("ch5.exist", "ch5.learned", "ch5.same_position", "ch5.middle"):
        assert got[key] == REPRODUCED, (key, got)


def test_attention_on_too_few_scenes_decides_nothing():
    """A planted head on pairs of only two scenes: the bootstrap cannot see how scenes vary, so no claim
    may be decided (with 2 clusters it has 3 distinct resamples and a deceptively tight interval)."""
    ev = verdicts.attention_claims(head_accuracy(True, 0), head_accuracy(False, 100), ["a", "b"] * (N // 2), L,
                                   n_boot=300)
    assert all(e.verdict in ("inconclusive", NOT_TESTABLE) for e in ev), by_key(ev)
    assert "too few to decide" in ev[0].note
    with pytest.raises(ValueError, match=">= 2 pairs"):
        verdicts.attention_claims(head_accuracy(False, 0), head_accuracy(False, 1), ["one"], L, n_boot=10)


# ------------------------------------------------------------------------------------------ chapter 6
def knockout_sample(planted: bool, seed: int, uses_view2: bool = True):
    rng = np.random.default_rng(seed)
    clean = rng.gamma(2.0, 1.0, N) + 1.0
    noisy = lambda x, s=0.1: x + rng.normal(0, s, N)  # noqa: E731
    effect = {"whole_head": 2.0, "image_map": 1.5, "block": 0.6, "patch": 0.5} if planted else dict.fromkeys(
        ("whole_head", "image_map", "block", "patch"), 0.0)
    errors = {}
    for loc, e in effect.items():
        errors[("matching (one layer)", loc)] = noisy(clean * (1 + e))
        errors[("matching (spread)", loc)] = noisy(clean * (1 + e))
        errors[("random", loc)] = noisy(clean * 1.02)
    corrupted = noisy(clean * 3.0) if uses_view2 else noisy(clean)
    all_heads = noisy(clean * 2.5) if uses_view2 else noisy(clean)
    return dict(errors=errors, clean=clean, corrupted=corrupted, all_heads=all_heads, groups=GROUPS)


@pytest.mark.parametrize("seed", range(3))
def test_knockout_null_never_reproduces_its_effects(seed):
    got = by_key(verdicts.knockout_claims(**knockout_sample(False, seed), seed=seed))
    effects = [k for k in got if k not in ("ch6.view2", "ch6.all_heads", "ch6.random_small")]
    assert all(got[k] != REPRODUCED for k in effects), got


def test_knockout_planted_is_reproduced():
    got = by_key(verdicts.knockout_claims(**knockout_sample(True, 0)))
    for key in ("ch6.view2", "ch6.all_heads", "ch6.whole_head", "ch6.image_map", "ch6.block", "ch6.patch",
                "ch6.spread", "ch6.coarse_vs_fine", "ch6.random_small"):
        assert got[key] == REPRODUCED, (key, got)


def test_knockout_model_that_ignores_view2_reproduces_nothing():
    """The defect of a naive rule: 'random knockouts barely matter' passes for a model that ignores
    view 2. Gated on the controls, it cannot."""
    assert_null(verdicts.knockout_claims(**knockout_sample(True, 1, uses_view2=False)))


# ------------------------------------------------------------------------------------------ chapter 7
def priors_sample(planted: bool, seed: int, model_works: bool = True):
    rng = np.random.default_rng(seed)

    def fails(rate, n=N):
        return rng.random(n) < rate

    m, s = (0.1, 0.6) if planted else (0.4, 0.4)
    return dict(
        threshold_px=1.85, clean_failed=fails(0.1 if model_works else 0.9),
        occlusion_change={"model": rng.normal(0.2 if planted else 1.0, 0.3, N), "sift_ransac": rng.normal(1.0, 0.3, N)},
        heads_occluded=rng.normal(2.0 if planted else 0.8, 0.2, N), heads_chance=rng.normal(0.8, 0.05, N),
        lighting_failed={"asym": {"model": fails(0.5 if planted else 0.3), "sift_ransac": fails(0.8 if planted else 0.3)},
                         "sym": {"model": fails(0.1 if planted else 0.3), "sift_ransac": fails(0.8 if planted else 0.3)}},
        shadow_failed={"model": fails(m), "sift_ransac": fails(s)},
        ambiguous_failed={"model": fails(0.95 if planted else 0.5), "sift_ransac": fails(0.97 if planted else 0.5)},
        focal_failed={"model": fails(m, 120), "sift_ransac": fails(s, 120)})


@pytest.mark.parametrize("seed", range(3))
def test_priors_null_never_reproduces_its_effects(seed):
    got = by_key(verdicts.priors_claims(**priors_sample(False, seed), seed=seed))
    assert all(v != REPRODUCED for k, v in got.items() if k != "ch7.model_works"), got


def test_priors_planted_is_reproduced_and_a_failing_model_reproduces_nothing():
    got = by_key(verdicts.priors_claims(**priors_sample(True, 0)))
    assert all(v == REPRODUCED for v in got.values()), got
    assert_null(verdicts.priors_claims(**priors_sample(True, 0, model_works=False)))


# ------------------------------------------------------------------------------------------ uncertainty
def test_probing_accepts_probe_seeds_and_a_disagreeing_seed_blocks_the_claim():
    """(S, L, N) per-seed errors: three planted seeds reproduce; if one seed's probe is no better than
    the constant F, 'readable' may not be reproduced (the seeds' spread straddles the claim)."""
    samples = [probing_sample(True, k) for k in range(3)]
    base = samples[0]
    per_seed = {k: np.stack([s[k] for s in samples]) for k in ("mlp", "linear", "one_epoch", "sv_ratio",
                                                                  "random_weights")}
    best = {k: [s["best"][k] for s in samples] for k in ("mlp", "linear", "one_epoch")}
    got = by_key(verdicts.probing_claims(**per_seed, constant=base["constant"], best=best, groups=GROUPS))
    for key in ("ch4.readable", "ch4.learned", "ch4.middle"):
        assert got[key] == REPRODUCED, (key, got)
    bad = dict(per_seed, mlp=per_seed["mlp"].copy())
    bad["mlp"][2] = base["constant"][None] + 1.0  # seed 2's probe is worse than the constant everywhere
    ev = {e.key: e for e in verdicts.probing_claims(**bad, constant=base["constant"], best=best, groups=GROUPS)}
    assert ev["ch4.readable"].verdict != REPRODUCED and "seeds disagree" in ev["ch4.readable"].note
    with pytest.raises(ValueError, match="one layer per probe seed"):
        verdicts.probing_claims(**per_seed, constant=base["constant"], best=dict(best, mlp=[1, 2]), groups=GROUPS)


def test_knockout_random_draws_a_draw_as_bad_as_the_matching_set_blocks_the_claim():
    s = knockout_sample(True, 0)
    rng = np.random.default_rng(5)
    draws = {loc: s["clean"] * 1.02 + rng.normal(0, 0.1, (10, N)) for loc in verdicts.LOCALITY_TITLES}
    got = by_key(verdicts.knockout_claims(**s, random_draws=draws))
    assert got["ch6.whole_head"] == REPRODUCED and got["ch6.patch"] == REPRODUCED, got
    draws["whole_head"][3] = s["errors"][("matching (one layer)", "whole_head")]  # one draw hurts as much
    ev = {e.key: e for e in verdicts.knockout_claims(**s, random_draws=draws)}
    assert ev["ch6.whole_head"].verdict != REPRODUCED and "random draw hurts" in ev["ch6.whole_head"].note
    assert ev["ch6.patch"].verdict == REPRODUCED
