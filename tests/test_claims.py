"""The verdict rules can fail: null samples must not come out "reproduced", planted ones must.

Each rule is run on many seeded samples of the size the book uses (40 pairs at ci scale): under the
null, the share of "reproduced" must stay near or below alpha; with a planted effect of a size the
study reports, it must be reproduced nearly always.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import claims, stats
from helpers.claims import (ALPHA, INCONCLUSIVE, NOT_REPRODUCED, NOT_TESTABLE, REPRODUCED, AboveChance, Claim,
                            Exceeds, LocatedIn, Near, Rate)

N_PAIRS = 40
TRIALS = 60  # samples per rule and hypothesis; enough to see a 5% rate from a 50% one


def _claim(rule, key="c", requires=()):
    return Claim(key, "a claim", "study number", "statistic", "control", rule, requires)


def _rate(verdicts, v=REPRODUCED):
    return float(np.mean([x == v for x in verdicts]))


def test_paired_difference_null_and_planted():
    c = _claim(Exceeds(margin=0.0, lower_is_better=True, unit=" px"))
    null, planted = [], []
    for s in range(TRIALS):
        rng = np.random.default_rng(s)
        base = rng.gamma(2.0, 2.0, N_PAIRS)  # per-pair difficulty shared by both methods
        a = base + rng.normal(0, 1, N_PAIRS)
        b = base + rng.normal(0, 1, N_PAIRS)
        null.append(c.test(a, b, seed=s).verdict)
        planted.append(c.test(a - 1.5, b, seed=s).verdict)  # a lower by 1.5 px on every pair
    assert _rate(null) <= 2 * ALPHA
    assert _rate(planted) >= 0.95
    assert NOT_REPRODUCED not in planted


def test_paired_difference_is_contradicted_when_the_effect_goes_the_other_way():
    rng = np.random.default_rng(0)
    b = rng.gamma(2.0, 2.0, N_PAIRS)
    ev = _claim(Exceeds(lower_is_better=True)).test(b + 2.0, b + rng.normal(0, 0.3, N_PAIRS))
    assert ev.verdict == NOT_REPRODUCED and ev.hi < 0 and ev.n == N_PAIRS


def test_margin_makes_a_tiny_effect_not_reproduced():
    rng = np.random.default_rng(1)
    b = rng.gamma(2.0, 2.0, N_PAIRS)
    ev = _claim(Exceeds(margin=1.0, lower_is_better=True)).test(b - 0.05, b)  # real but far below the margin
    assert ev.verdict == NOT_REPRODUCED


def test_cluster_bootstrap_keeps_shared_scene_noise_from_passing():
    """8 scenes x 5 pairs, a per-scene offset between the methods and no true effect: resampling
    pairs overclaims, resampling scenes does not."""
    groups = np.repeat(np.arange(8), 5)
    c = _claim(Exceeds(stat="mean"))
    by_pair, by_scene = [], []
    for s in range(TRIALS):
        rng = np.random.default_rng(100 + s)
        scene = rng.normal(0, 1.0, 8)[groups]
        a, b = scene + rng.normal(0, 0.2, 40), rng.normal(0, 0.2, 40)
        by_pair.append(c.test(a, b, seed=s).verdict)
        by_scene.append(c.test(a, b, groups=groups, seed=s).verdict)
    assert _rate(by_scene) <= 2 * ALPHA + 0.05
    assert _rate(by_pair) > _rate(by_scene)


def test_above_chance_null_and_planted():
    c = _claim(AboveChance(factor=2.0))
    chance, trials = 0.02, np.full(N_PAIRS, 100)
    null, planted = [], []
    for s in range(TRIALS):
        rng = np.random.default_rng(s)
        null.append(c.test(rng.binomial(trials, chance), trials, chance, seed=s).verdict)
        planted.append(c.test(rng.binomial(trials, 10 * chance), trials, chance, seed=s).verdict)
    assert _rate(null) == 0.0 and _rate(null, NOT_REPRODUCED) >= 0.9
    assert _rate(planted) == 1.0


def test_above_chance_one_unit_uses_the_exact_interval():
    ev = _claim(AboveChance(factor=1.0)).test(30, 100, 0.1)
    lo, hi = stats.binomial_interval(30, 100)
    assert ev.verdict == REPRODUCED and ev.lo == pytest.approx(lo / 0.1) and ev.hi == pytest.approx(hi / 0.1)


def test_rate_claims_decide_only_outside_the_interval():
    c = _claim(Rate(threshold=0.5, above=True))
    assert c.test(9, 10).verdict == REPRODUCED
    assert c.test(6, 10).verdict == INCONCLUSIVE  # 0.6, but 10 trials cannot tell it from 0.5
    assert c.test(1, 10).verdict == NOT_REPRODUCED
    assert _claim(Rate(0.2, above=False)).test(2, 100).verdict == REPRODUCED


def test_located_in_middle_null_planted_and_wrong_place():
    L = 8
    c = _claim(LocatedIn())
    assert claims.middle_layers(L) == [2, 3, 4, 5]

    def replicates(curve_fn, seed):
        rng = np.random.default_rng(seed)
        reps = [int(np.argmin(curve_fn(rng))) for _ in range(200)]
        return reps[0], reps

    null = [c.test(*replicates(lambda r: r.normal(0, 1, L), s), L, N_PAIRS).verdict for s in range(20)]
    drop_mid = np.r_[np.full(3, 5.0), np.full(5, 1.0)] + 0.2 * np.arange(L)  # drop at layer 3, minimum there
    mid = [c.test(*replicates(lambda r: drop_mid + r.normal(0, 0.1, L), s), L, N_PAIRS).verdict for s in range(20)]
    late = np.r_[np.full(7, 5.0), 1.0]
    end = [c.test(*replicates(lambda r: late + r.normal(0, 0.1, L), s), L, N_PAIRS).verdict for s in range(20)]
    assert _rate(null) == 0.0
    assert _rate(mid) == 1.0
    assert _rate(end, NOT_REPRODUCED) == 1.0
    with pytest.raises(ValueError, match="at least 3 layers"):
        claims.middle_layers(2)


def test_holm_matches_a_worked_example_and_makes_families_stricter():
    p = [0.01, 0.04, 0.03, 0.005, float("nan")]
    np.testing.assert_allclose(stats.holm(p)[:4], [0.03, 0.06, 0.06, 0.02])
    assert np.isnan(stats.holm(p)[4])
    # One claim at p ~ 0.03 passes alone, and not in a family of four others that all fail.
    rng = np.random.default_rng(3)
    b = rng.normal(5, 1, N_PAIRS)
    weak = _claim(Exceeds(lower_is_better=True), "weak").test(b - 0.25 + rng.normal(0, 0.5, N_PAIRS), b, seed=0)
    nulls = [_claim(Exceeds(), f"n{i}").test(rng.normal(0, 1, N_PAIRS), rng.normal(0, 1, N_PAIRS), seed=i)
             for i in range(4)]
    alone = claims.decide([weak])[0]
    family = claims.decide([weak, *nulls])[0]
    assert alone.p_adjusted == pytest.approx(weak.p)
    assert family.p_adjusted >= alone.p_adjusted


def test_requires_turns_a_located_claim_inconclusive():
    exists = _claim(AboveChance(2.0), "exists").test(np.full(10, 1), np.full(10, 100), 0.02)  # 0.5x chance
    where = _claim(Rate(0.5), "where", requires=("exists",)).test(10, 10)
    out = claims.decide([exists, where])
    assert out[0].verdict == NOT_REPRODUCED and out[1].verdict == INCONCLUSIVE and "exists" in out[1].note
    # decided alone, its presupposition was missing; once it is met, no stale note remains
    good = _claim(AboveChance(2.0), "exists").test(np.full(10, 50), np.full(10, 100), 0.02)
    again = claims.decide([good, where])[1]
    assert again.verdict == REPRODUCED and again.note == ""


def test_record_collect_per_model_checkpoint_dataset(tmp_path):
    c = _claim(Rate(0.5), "rate")
    ev = [c.test(9, 10), _claim(Rate(0.5), "dust3r").not_testable("needs MODEL='dust3r'")]
    claims.record("05", ev, tmp_path, "organism", "abc123", "synthetic", "ci")
    claims.record("05", [c.test(1, 10)], tmp_path, "vggt", "def456", "synthetic", "ci")
    claims.record("04", [c.test(5, 10)], tmp_path, "organism", "abc123", "synthetic", "ci")
    recs = claims.collect(tmp_path, "organism", "abc123", "synthetic")
    assert [r["chapter"] for r in recs] == ["04", "05"]  # the vggt run did not overwrite the organism's
    assert recs[1]["claims"][1]["verdict"] == NOT_TESTABLE and recs[1]["claims"][1]["statistic"] is None
    rows = claims.book_verdicts(recs)
    assert [r["verdict"] for r in rows] == [INCONCLUSIVE, REPRODUCED, NOT_TESTABLE]
    table = claims.format_table(rows)
    assert "[reproduced] ch05 a claim: 9/10" in table and "<details>" not in table._repr_html_()
    assert claims.collect(tmp_path, "organism", "other", "synthetic") == []


def test_checkpoint_tag_is_the_file_digest(tmp_path):
    f = tmp_path / "w.safetensors"
    f.write_bytes(b"weights")
    import hashlib

    assert claims.checkpoint_tag(f) == hashlib.sha256(b"weights").hexdigest()[:12]
    assert claims.checkpoint_tag(None) == "random"


def test_near_and_location_replicates():
    rng = np.random.default_rng(0)
    L, N = 8, N_PAIRS
    drop_at_3 = np.r_[np.full(3, 5.0), np.full(5, 1.0)][:, None] + rng.normal(0, 0.3, (L, N))
    t, reps = stats.location_replicates(drop_at_3, lambda c: np.argmax(c[:, :-1] - c[:, 1:], axis=1) + 1)
    assert t == 3 and np.mean(reps == 3) > 0.99
    sv_min_at_3 = np.r_[np.full(3, 1.0), 0.01, np.full(4, 1.0)][:, None] * rng.uniform(0.5, 1.5, (L, N))
    s, sreps = stats.location_replicates(sv_min_at_3, lambda c: c.argmin(1))
    c = _claim(Near(1))
    assert c.test(s, t, sreps, reps, N).verdict == REPRODUCED
    noise = rng.normal(0, 1, (L, N))
    u, ureps = stats.location_replicates(noise, lambda c: c.argmin(1))
    assert c.test(u, t, ureps, reps, N).verdict != REPRODUCED
    far = np.r_[np.full(7, 1.0), 0.01][:, None] * rng.uniform(0.5, 1.5, (L, N))
    f, freps = stats.location_replicates(far, lambda c: c.argmin(1))
    assert c.test(f, t, freps, reps, N).verdict == NOT_REPRODUCED


def test_too_few_scenes_decide_nothing():
    rng = np.random.default_rng(0)
    b = rng.gamma(2.0, 2.0, N_PAIRS)
    c = _claim(Exceeds(lower_is_better=True))
    strong = b - 3.0  # a large effect on every pair
    assert c.test(strong, b, groups=np.arange(N_PAIRS) % 8).verdict == REPRODUCED
    few = c.test(strong, b, groups=np.arange(N_PAIRS) % 3)  # 3 scenes: the interval cannot be trusted
    assert few.verdict == INCONCLUSIVE and "3 independent scenes" in few.note
    assert claims.decide([few])[0].note == few.note  # the caveat survives a re-decision
