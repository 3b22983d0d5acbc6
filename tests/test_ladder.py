"""The causal ladder (helpers.experiments.ladder): every rung edits exactly what it says, and its no-op cases are no-ops.

A tiny randomly initialised organism (OrganismConfig.tiny(): 2 layers, 2 heads, 32 px images, 2x2
patches) on random pairs with random ground truth; no weights or data needed.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from helpers.data.pairs import views_from_samples
from helpers.experiments import knockout as ko
from helpers.experiments import ladder, ladder_paths, patching
from helpers.experiments.patching import HeadPatch
from helpers.scoring import PairScores
from helpers.models.organism import Organism, OrganismConfig

torch.set_num_threads(1)
N_PAIRS = 4


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = Organism(OrganismConfig.tiny()).eval()
    with torch.no_grad():  # a camera head whose output depends on the input (random init is near constant)
        m.camera_head[-1].weight.normal_(0, 0.3, generator=torch.Generator().manual_seed(1))
    return m


def _pose(rng):
    a = rng.normal(size=3) * 0.2
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + K + K @ K / 2
    u, _, vt = np.linalg.svd(R)
    return np.concatenate([u @ vt, rng.normal(size=(3, 1))], 1)


@pytest.fixture(scope="module")
def samples():
    rng = np.random.default_rng(0)
    out = []
    for i in range(N_PAIRS):
        K = np.array([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]])
        ext = np.stack([np.concatenate([np.eye(3), np.zeros((3, 1))], 1), _pose(rng)])
        out.append(SimpleNamespace(images=rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8),
                                   K=np.stack([K, K]), extrinsics=ext,
                                   pts1=rng.uniform(0, 31, (20, 2)), pts2=rng.uniform(0, 31, (20, 2)),
                                   meta={"scene_id": i, "config": "small"}))
    return out


@pytest.fixture(scope="module")
def base(model, samples):
    return ladder.baseline(model, samples, batch_size=2)


def _views(samples):
    return views_from_samples(samples)


def _assert_same(a: PairScores, b: PairScores, exact: bool = False):
    assert np.array_equal(a.valid, b.valid)
    for m in ladder.METRICS:
        if exact:
            assert np.array_equal(a.metric(m), b.metric(m), equal_nan=True)
        else:
            np.testing.assert_allclose(a.metric(m), b.metric(m), rtol=1e-4, atol=1e-5)


def test_fixture_pairs_are_scored_and_corruption_changes_them(base):
    assert base.clean.valid.all() and base.corrupted.valid.all()
    assert not np.allclose(base.clean.errors, base.corrupted.errors)  # so the no-op tests can fail


def test_patch_of_unchanged_pattern_is_a_noop(model, samples):
    views = _views(samples[:2])
    site = model.attention_sites(2, (32, 32))[1]
    _, tr = model.run_with_trace(views, site.name, reduce=lambda x, n: x[:, [0, 1]].clone())
    with model.hooks({site.name: lambda x, n: None}):   # the same explicit attention path, no edit
        ref = model(views)
    with model.intervene(HeadPatch(site.name, [0, 1], tr[site.name])):
        out = model(views)
    assert torch.equal(ref.extrinsics, out.extrinsics) and torch.equal(ref.intrinsics, out.intrinsics)


def test_clean_to_clean_patching_rung_is_a_noop(model, samples):
    own = ladder.baseline(model, samples, partners=range(N_PAIRS), batch_size=2)  # "corrupted" = clean
    r = ladder.patching(model, samples, [(0, 0), (1, 1)], "clean->corrupted", own, batch_size=2)
    _assert_same(r.intervened, own.clean)


def test_zero_rung_is_chapter_6_whole_head_knockout(model, samples, base):
    heads = [(0, 1), (1, 0)]
    r = ladder.ablation(model, samples, heads, "zero", base, batch_size=2)
    t = ko.knockout_effect(model, samples, heads, "whole_head", "12", batch_size=2)
    assert np.array_equal(r.intervened.errors, t.intervened, equal_nan=True)
    assert not np.allclose(r.intervened.errors, base.clean.errors)


def test_mean_ablation_over_one_pair_is_no_change(model, samples):
    one = samples[:1]
    b1 = ladder.baseline(model, one)
    site = model.attention_sites(2, (32, 32))[0]
    _, tr = model.run_with_trace(_views(one), site.name)
    means = ladder.mean_patterns(model, one, [(0, 0), (0, 1)])
    assert torch.equal(means[site.name], tr[site.name][0])
    r = ladder.ablation(model, one, [(0, 0), (1, 1)], "mean", b1)
    _assert_same(r.intervened, b1.clean)


def test_mean_patterns_are_distributions_and_mean_ablation_acts(model, samples, base):
    means = ladder.mean_patterns(model, samples, [(1, 0)], batch_size=3)   # batches of unequal size
    (pattern,) = means.values()
    torch.testing.assert_close(pattern.sum(-1), torch.ones(pattern.shape[:-1]))
    r = ladder.ablation(model, samples, [(0, 0), (0, 1), (1, 0), (1, 1)], "mean", base, batch_size=2)
    assert not np.allclose(r.intervened.errors, base.clean.errors)


def test_resample_with_itself_as_partner_is_a_noop(model, samples, base):
    own = ladder.baseline(model, samples, partners=range(N_PAIRS), batch_size=2)
    every = [(0, 0), (0, 1), (1, 0), (1, 1)]
    r = ladder.ablation(model, samples, every, "resample", own, batch_size=2)
    _assert_same(r.intervened, own.clean)
    moved = ladder.ablation(model, samples, every, "resample", base, batch_size=2)   # another scene's patterns
    assert not np.allclose(moved.intervened.errors, base.clean.errors)


def test_rungs_leave_untouched_layers_and_heads_alone(model, samples):
    views = _views(samples[:2])
    sites = model.attention_sites(2, (32, 32))
    _, clean = model.run_with_trace(views, [s.name for s in sites])
    seen = {}
    record = {s.name: (lambda x, n: seen.__setitem__(n, x.clone())) for s in sites}
    _, tr = model.run_with_trace(_views(samples[2:4]), sites[1].name, reduce=lambda x, n: x[:, [0]].clone())
    with model.intervene(HeadPatch(sites[1].name, [0], tr[sites[1].name])), model.hooks(record):
        model(views)
    assert torch.equal(seen[sites[0].name], clean[sites[0].name])           # earlier layer untouched
    assert torch.equal(seen[sites[1].name][:, 1], clean[sites[1].name][:, 1])  # other head untouched
    assert torch.equal(seen[sites[1].name][:, 0], tr[sites[1].name][:, 0])     # patched head = source


def test_conversion_of_zero_layers_is_the_identity(model, samples, base):
    sites = model.attention_sites(2, (32, 32))
    assert ladder_paths.conversion_edits(sites, []) == []
    views = _views(samples)
    with model.intervene(*ladder_paths.conversion_edits(sites, [])):
        out = model(views)
    assert torch.equal(out.extrinsics, model(views).extrinsics)


def test_converted_layer_has_no_cross_view_attention_and_unit_rows(model, samples):
    views = _views(samples[:2])
    sites = model.attention_sites(2, (32, 32))
    tpv = sites[0].tokens_per_view
    _, clean = model.run_with_trace(views, sites[0].name)
    seen = {}
    record = {s.name: (lambda x, n: seen.__setitem__(n, x.clone())) for s in sites}
    with model.intervene(*ladder_paths.conversion_edits(sites, [1])), model.hooks(record):
        model(views)
    p = seen[sites[1].name]
    assert (p[..., :tpv, tpv:] == 0).all() and (p[..., tpv:, :tpv] == 0).all()
    torch.testing.assert_close(p.sum(-1), torch.ones(p.shape[:-1]))
    assert torch.equal(seen[sites[0].name], clean[sites[0].name])   # layer 0 not converted


def test_conversion_equals_frame_attention_with_the_global_weights(model):
    from helpers.models.organism import patch_positions

    blk = model.aggregator.global_blocks[0]
    tpv, b, s, c = 6, 2, 2, model.cfg.dim
    x = torch.randn(b, s * tpv, c, generator=torch.Generator().manual_seed(3))
    pos = patch_positions(b * s, 2, 2, 2, "cpu")
    with torch.no_grad():
        with model.intervene(ladder_paths.FrameConversion(blk.attn.hook_pattern.name, tpv)):
            converted = blk(x, pos.reshape(b, s * tpv, 2))
        frame = blk(x.reshape(b * s, tpv, c), pos).reshape(b, s * tpv, c)
        unconverted = blk(x, pos.reshape(b, s * tpv, 2))
    torch.testing.assert_close(converted, frame, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(unconverted, frame, atol=1e-4)


def test_conversion_sweep_labels_and_effect(model, samples, base):
    sweep = ladder_paths.conversion_sweep(model, samples, base, batch_size=2)
    assert [r.label for r in sweep.single] == ["layer 0", "layer 1"]
    assert [r.label for r in sweep.cumulative] == ["layers 0-0", "layers 0-1"]
    assert not np.allclose(sweep.cumulative[1].intervened.errors, base.clean.errors)


def test_converting_every_layer_makes_the_views_independent(model, samples):
    sites = model.attention_sites(2, (32, 32))
    a = _views(samples[:2])
    b = a.clone()
    b[:, 0] = _views(samples[2:4])[:, 0]           # another view 1, the same view 2
    with torch.no_grad():
        with model.intervene(*ladder_paths.conversion_edits(sites, [0, 1])):
            pa, pb = model(a).extras["pose_enc"][:, 1], model(b).extras["pose_enc"][:, 1]
        qa, qb = model(a).extras["pose_enc"][:, 1], model(b).extras["pose_enc"][:, 1]
    torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)   # view 2's camera no longer sees view 1
    assert not torch.allclose(qa, qb, atol=1e-4)


def test_layer_patching_matches_patching_one_layer(model, samples, base):
    rows = ladder.layer_patching(model, samples, base, batch_size=3)
    assert [(r.rung, r.label) for r in rows] == [(d, f"layer {i}") for d in ladder.PATCH_DIRECTIONS for i in (0, 1)]
    one = ladder.patching(model, samples, [(1, 0), (1, 1)], "corrupted->clean", base, batch_size=3)
    # the shared trace runs every layer's attention explicitly (patching's only the traced one): float tolerance
    _assert_same(rows[3].intervened, one.intervened)
    assert not np.allclose(rows[3].intervened.errors, rows[2].intervened.errors)


def test_path_patching_with_nothing_frozen_equals_plain_patching(model, samples, base):
    heads = [(0, 0), (1, 1)]
    plain = ladder.patching(model, samples, heads, "clean->corrupted", base, batch_size=2)
    path = ladder_paths.path_patching(model, samples, heads, base, sender_rows="all", freeze_camera_rows=False,
                                batch_size=2)
    _assert_same(path.intervened, plain.intervened, exact=True)
    assert not np.allclose(plain.intervened.errors, base.corrupted.errors)


def test_path_patching_freezes_later_camera_rows_only(model, samples, base):
    sub = samples[:2]
    sites = model.attention_sites(2, (32, 32))
    cam = ladder_paths.camera_rows(sites[0])
    sources, edits_fn = ladder_paths.path_patching_plan(model, sub, [(0, 0)], sender_rows="tokens",
                                                  freeze_camera_rows=True)
    clean_v = patching.batch_views(samples, slice(0, 2), "clean", base.partners, "cpu")
    bad_v = patching.batch_views(samples, slice(0, 2), "corrupted", base.partners, "cpu")
    traces = {"clean": model.run_with_trace(clean_v, list(sources["clean"]), reduce=sources["clean"])[1],
              "corrupted": model.run_with_trace(bad_v, list(sources["corrupted"]), reduce=sources["corrupted"])[1]}
    names = [s.name for s in sites] + ["aggregator.frame_blocks.1.attn.hook_pattern"]
    _, corrupted = model.run_with_trace(bad_v, names)
    seen = {}
    with model.intervene(*edits_fn(slice(0, 2), traces, bad_v)), \
            model.hooks({n: (lambda x, n: seen.__setitem__(n, x.clone())) for n in names}):
        model(bad_v)
    g1, f1 = sites[1].name, names[-1]
    assert torch.equal(seen[g1][:, :, cam], corrupted[g1][:, :, cam])       # camera rows frozen
    assert torch.equal(seen[f1][:, :, 0], corrupted[f1][:, :, 0])
    rest = [r for r in range(seen[g1].shape[-2]) if r not in cam]
    assert not torch.allclose(seen[g1][:, :, rest], corrupted[g1][:, :, rest])  # the rest still moves
    _, clean = model.run_with_trace(clean_v, sites[0].name)
    g0 = sites[0].name
    assert torch.equal(seen[g0][:, 0, rest], clean[g0][:, 0, rest])          # sender rows are clean
    assert torch.equal(seen[g0][:, 0, cam], corrupted[g0][:, 0, cam])        # its camera rows are not


def _scores(sampson, rotation):
    n = len(sampson)
    return PairScores(sampson, np.ones(n, bool), rotation, np.full(n, np.nan), ["small"] * n)


def test_gap_shares_and_interval():
    n = 10
    clean = _scores(np.ones(n), np.ones(n))
    bad = _scores(np.full(n, 3.0), np.full(n, 5.0))
    base = ladder.Baseline(clean, bad, list(range(n)))
    half = _scores(np.full(n, 2.0), np.full(n, 3.0))
    assert ladder.RungResult("zero", "", [], "damage", base, half).share() == pytest.approx(0.5)
    assert ladder.RungResult("zero", "", [], "restore", base, clean).share("rotation") == pytest.approx(1.0)
    assert ladder.RungResult("zero", "", [], "damage", base, clean).share() == pytest.approx(0.0)
    lo, hi = ladder.RungResult("zero", "", [], "damage", base, half).interval(n_boot=200)
    assert lo == pytest.approx(0.5) and hi == pytest.approx(0.5)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="method"):
        ladder.ablation(None, [], [], "shuffle", None)
    with pytest.raises(ValueError, match="sender_rows"):
        ladder_paths.path_patching_plan(None, [], [], sender_rows="keys")


def test_shared_runs_equal_one_set_at_a_time(model, samples, base):
    sets = {"a": [(0, 0), (1, 1)], "b": [(1, 0), (1, 1)]}
    for rung in ladder.LADDER_RUNGS:
        together = ladder.rung_runs(model, samples, sets, rung, base, batch_size=2)
        for r in together:
            alone = ladder.rung_runs(model, samples, {r.label: sets[r.label]}, rung, base, batch_size=2)[0]
            _assert_same(r.intervened, alone.intervened)


def test_path_variants_together_equal_alone(model, samples, base):
    variants = [("all", False), ("all", True), ("tokens", True), ("camera", False)]
    together = ladder_paths.path_patching_variants(model, samples, [(0, 1), (1, 0)], base, variants, batch_size=2)
    for (rows, frz), r in zip(variants, together):
        alone = ladder_paths.path_patching(model, samples, [(0, 1), (1, 0)], base, sender_rows=rows, freeze_camera_rows=frz,
                                     batch_size=2)
        assert r.rung == alone.rung == ladder_paths.path_rung(rows, frz)
        _assert_same(r.intervened, alone.intervened)
    assert not np.allclose(together[0].intervened.errors, together[2].intervened.errors)
