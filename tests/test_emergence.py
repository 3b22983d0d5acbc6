"""helpers.experiments.emergence: the onset rule on planted and null series, snapshot ordering, the record's JSON
round trip, the order claims, and a snapshot's features and cameras against the chapters' functions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from helpers.experiments import emergence as E
from helpers import scoring as ev
from helpers.experiments import probing as P
from helpers.claims import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED
from helpers.data import views_from_samples
from helpers.models.organism import OrganismConfig, load_organism

torch.set_num_threads(1)

STEPS = np.array([0, 50, 150, 480, 1470, 2240, 2810, 4140, 5570, 8000, 14000])


def _series(value_fn, n_units: int = 30, n_boot: int = 400, noise: float = 1.0, seed: int = 0,
            threshold: float = 2.0) -> E.Series:
    """A per-unit sample at each snapshot (mean value_fn(step) + noise), bootstrapped over units."""
    rng = np.random.default_rng(seed)
    per_unit = np.stack([value_fn(s) + noise * rng.standard_normal(n_units) for s in STEPS])   # (S, n)
    idx = rng.integers(0, n_units, (n_boot, n_units))
    return E.Series("q", STEPS, per_unit.mean(1), per_unit[:, idx].mean(2), threshold, True, n_units)


def test_onset_planted_series_returns_its_step():
    on = E.onset(_series(lambda s: 5.0 if s >= 2240 else 0.0))
    assert on.index == 5 and on.step == 2240
    assert on.lo_step == on.hi_step == 2240 and on.first_clear == 5


def test_onset_null_series_is_none():
    for seed in range(5):  # flat at the threshold, noisy: never clearly beyond it
        on = E.onset(_series(lambda s: 2.0, seed=seed))
        assert on.index is None and on.step is None


def test_onset_must_be_sustained():
    # beyond at 150, back below at 480, beyond again from 2810 on: the onset is the second rise
    on = E.onset(_series(lambda s: 5.0 if s == 150 or s >= 2810 else 0.0, noise=0.2))
    assert on.step == 2810


def test_onset_lower_is_better_and_interval_widens_with_noise():
    s = _series(lambda s: -5.0 if s >= 480 else 0.0, threshold=-2.0)
    s = E.Series(s.name, s.steps, s.value, s.replicates, -2.0, False, s.units)
    assert E.onset(s).step == 480
    noisy = _series(lambda s: 2.0 + 0.3 * np.log1p(s), noise=3.0, n_units=10)   # a slow ramp, noisy
    on = E.onset(noisy)
    assert on.lo_step < on.hi_step     # the resamples disagree on where it starts


def test_sustained_start_vectorised():
    b = np.array([[0, 1, 1], [1, 0, 1], [1, 1, 1]], bool)    # (S=3, replicates=3)
    assert E._sustained_start(b).tolist() == [1, 2, 0]
    assert int(E._sustained_start(np.zeros(3, bool))) == 3


def _onset(idx, reps, units=10):
    step = None if idx is None else int(STEPS[idx])
    return E.Onset("q", idx, step, 0.0, 0.0, np.asarray(reps), units, idx, len(STEPS))


def test_order_claims_planted_null_and_missing():
    B = 200
    early, late = np.full(B, 2), np.full(B, 6)
    ev_ = E.order_claims({"matching": _onset(2, early), "F": _onset(6, late), "cameras": _onset(9, np.full(B, 9))})
    assert [e.verdict for e in ev_] == [REPRODUCED, REPRODUCED]
    rng = np.random.default_rng(0)
    same = rng.integers(4, 7, B)
    ev_ = E.order_claims({"matching": _onset(5, same), "F": _onset(5, rng.permutation(same)),
                          "cameras": _onset(2, np.full(B, 2))})
    assert ev_[0].verdict == INCONCLUSIVE and ev_[1].verdict == NOT_REPRODUCED
    ev_ = E.order_claims({"matching": _onset(2, early), "F": _onset(None, np.full(B, 11)),
                          "cameras": _onset(9, np.full(B, 9))})
    assert all(e.verdict == INCONCLUSIVE for e in ev_) and "no onset" in ev_[0].note


def test_snapshot_list_orders_by_step_and_refuses_real_models_without_snapshots():
    snaps = E.snapshot_list("organism", ["final", "step-480", "init", "step-50"])
    assert [s.step for s in snaps] == [0, 50, 480, 14000]
    assert [s.name for s in snaps] == ["init", "step-50", "step-480", "final"]
    with pytest.raises(E.NoSnapshots, match="CHECKPOINTS"):
        E.snapshot_list("vggt")
    with pytest.raises(E.NoSnapshots, match="at least two"):
        E.snapshot_list("organism", ["final"])


def test_snapshot_steps_from_file_names(tmp_path):
    paths = [tmp_path / n for n in ("run_step-2000.pt", "run_step-10.pt", "init.pt")]
    for p in paths:
        p.write_bytes(b"")
    assert [s.step for s in E.snapshot_list("vggt", paths)] == [0, 10, 2000]
    (tmp_path / "weights.pt").write_bytes(b"")
    with pytest.raises(E.NoSnapshots, match="step-N"):
        E.snapshot_list("vggt", [tmp_path / "weights.pt", paths[0]])


def test_record_round_trip():
    rng = np.random.default_rng(0)
    rot = rng.random(5)
    rot[2] = np.nan
    rec = E.SnapshotRecord("step-50", 50, [0, 1], rng.integers(0, 9, (4, 2, 3)), rng.integers(0, 9, (4, 2, 3)),
                           np.arange(4), np.arange(4), rng.random(4), rng.random(4), np.arange(4), rot, rng.random(5),
                           np.array([True, False, True, True, True]),
                           {"matching (one layer)": [(1, 0), (1, 2)], "random early": [(0, 1)]},
                           rng.random((2, 5)), rng.random(2),
                           {"clean": np.array([1.0, np.nan, 2.0, 3.0]), "random late": np.ones(4)})
    back = E.SnapshotRecord.from_dict(json.loads(json.dumps(rec.to_dict())))
    for f in ("hits", "disp_hits", "counts", "expected", "rot_err", "valid", "probe_err", "probe_val"):
        a, b = getattr(rec, f), getattr(back, f)
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.knockout["clean"], rec.knockout["clean"])
    assert back.head_sets == rec.head_sets and back.layers == [0, 1] and back.step == 50


def test_save_and_load_records(tmp_path):
    rec = E.SnapshotRecord("init", 0, [0], *(np.zeros((2, 1, 1)),) * 2, *(np.ones(2),) * 5,
                           np.zeros(3), np.zeros(3), np.ones(3, bool))
    back = E.load_records(E.save_records([rec, rec], tmp_path / "r" / "records.json"))
    assert len(back) == 2 and back[0].knockout is None and back[0].probe_err is None


@pytest.fixture(scope="module")
def tiny_pairs():
    from helpers.data.synthetic.scenes import render_pair
    return [render_pair("mug", 0, c, resolution=32, pair_index=k) for k, c in enumerate(("small", "medium", "stereo"))]


def test_measure_snapshot_reads_features_and_cameras_with_the_chapters_functions(tiny_pairs):
    torch.manual_seed(0)
    model = load_organism(pretrained=False, **vars(OrganismConfig.tiny()))
    views, n, splits = views_from_samples(tiny_pairs), len(tiny_pairs), ("train", "val", "test")
    probe = P.FeatureSet.from_samples(model, tiny_pairs, num_points=16)
    # the splits and pairs measure_snapshot reads (the floors, read only by series(), are placeholders:
    # EmergenceData.build's constant-F fit alone takes seconds)
    data = E.EmergenceData({k: probe for k in splits}, {k: views for k in splits}, tiny_pairs, tiny_pairs,
                           np.zeros(n), np.zeros(n), torch.eye(3), np.zeros(n))
    rec, feats = E.measure_snapshot(model, E.Snapshot("init", 0, ""), data, batch_size=2)
    ref_feats = P.extract_layer_features(model, views, "camera_token")
    for split in splits:
        torch.testing.assert_close(feats[split], ref_feats)
    ref = ev.camera_rows(model, tiny_pairs, batch_size=2)
    np.testing.assert_array_equal(rec.valid, [r["valid"] for r in ref])
    np.testing.assert_allclose(np.stack([rec.rot_err, rec.sampson]), [[r["rot_err"] for r in ref],
                                                                      [r["sampson"] for r in ref]], rtol=1e-6)


def test_features_come_with_the_prediction_of_the_same_pass(tiny_pairs):
    # measure_snapshot scores the test split's cameras on the pass that reads its features: the read-only
    # hooks leave that pass the model's own, to the bit
    torch.manual_seed(0)
    model = load_organism(pretrained=False, **vars(OrganismConfig.tiny()))
    views = views_from_samples(tiny_pairs)
    feats, pred = P.extract_layer_features(model, views, "camera_token", return_prediction=True)
    assert torch.equal(feats, P.extract_layer_features(model, views, "camera_token"))
    ref = model(views)
    for k in ("extrinsics", "intrinsics", "valid"):
        assert torch.equal(getattr(pred, k), getattr(ref, k))
    a, b = ev.score_prediction(pred, tiny_pairs), ev.score_run(model, tiny_pairs, batch_size=len(tiny_pairs))
    for k in ("errors", "valid", "rot_err", "trans_err"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_feature_set_with_another_models_features_equals_building_it_anew(tiny_pairs):
    # chapters 4 and 12 give the random-weights twin the model's targets instead of recomputing them
    torch.manual_seed(0)
    model = load_organism(pretrained=False, **vars(OrganismConfig.tiny()))
    twin = load_organism(pretrained=False, **vars(OrganismConfig.tiny()))
    fs = P.FeatureSet.from_samples(model, tiny_pairs, num_points=16, seed=3)
    new, ref = fs.with_model(twin, tiny_pairs), P.FeatureSet.from_samples(twin, tiny_pairs, num_points=16, seed=3)
    assert not torch.equal(new.feats, fs.feats)
    for k in ("feats", "pts", "valid", "F", "K", "extrinsics", "image_hw"):
        assert torch.equal(getattr(new, k), getattr(ref, k)), k
    assert new.pairs == ref.pairs and new.hook == ref.hook and new.meta == ref.meta
    with pytest.raises(ValueError, match="samples this set was made from"):
        fs.with_model(twin, tiny_pairs[:2])
