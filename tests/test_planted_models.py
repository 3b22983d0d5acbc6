"""The verdict rules run through the chapters' own pipelines on models whose mechanism is known.

* null models: the organism's random-weights snapshot ("init") and the trained organism run on
  (view 1, view 1) (:class:`helpers.models.planted.IgnoresViewTwo`, whose output cannot depend on
  view 2): none of chapter 4's, 5's or 6's claims may come out "reproduced";
* a planted model (:class:`helpers.models.planted.PlantedModel`): matching heads in layer 3 of 8
  whose attention *is* the ground-truth correspondence, cameras computed from it: the attention and
  knockout claims and the probing claims about F's readability must come out "reproduced".

The pipelines are the chapters' (feature cache and probes as chapter 4, ``attention_accuracy`` and
``attention_claims`` as chapter 5, head sets, >= 10 random draws, knockout grid and
``knockout_claims`` as chapter 6) on the ci splits rendered at 96 px (the organism's own size). Each model's claims are
computed once per session (fixtures) and printed with ``pytest -s``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers.experiments import knockout as ko
from helpers.experiments import patching
from helpers.experiments import probing as P
from helpers import verdicts
from helpers.claims import INCONCLUSIVE, NOT_REPRODUCED, NOT_TESTABLE, REPRODUCED
from helpers.experiments.attention import attention_accuracy
from helpers.data.synthetic.study import study_pairs
from helpers.data import synthetic_split, views_from_samples
from helpers.models import load, random_weights_like
from helpers.models.planted import IgnoresViewTwo, PlantedModel

RES, SEED = 96, 0  # the planted model's pairs (at 64 px a quarter of its pairs fall back to the prior pose)
NULL_RES = 64      # the null models' pairs (smaller: they only have to show nothing)
PROBE_SEEDS = (0, 1, 2)


# ------------------------------------------------------------------------------------ the pipelines
def chapter4(model, twin, splits, seeds=(SEED,), num_points=128):
    """Chapter 4's probes (MLP, linear, 1 epoch; the twin's features as the random-weights control)
    for each probe seed, and its claims from the per-seed results."""
    feats = {s: P.FeatureSet.from_samples(model, splits[s], num_points=num_points, seed=SEED) for s in splits}
    rand = {s: feats[s].with_model(twin, splits[s]) for s in splits}
    runs = P.run_probe_seeds(feats["train"], feats["val"], feats["test"], seeds, epochs=P.STUDY["epochs"],
                             batch_size=8, random_weights=(rand["train"], rand["val"], rand["test"]),
                             variants=("mlp", "linear", "mlp_1epoch"))
    return verdicts.probing_claims(**P.claim_inputs(runs), groups=verdicts.scene_groups(feats["test"].meta),
                                   seed=SEED)


def chapter5(model, twin, pairs):
    acc = attention_accuracy(model, pairs, label="model")
    acc_rnd = attention_accuracy(twin, pairs, label="random weights")
    return verdicts.attention_claims(acc, acc_rnd, verdicts.scene_groups([p.meta for p in pairs]),
                                     model.num_layers, "organism", seed=SEED)


def chapter6(model, pairs, n_draws=10):
    """Chapter 6: head sets from the accuracy table, the knockout grid, the controls, >= 10 random draws."""
    acc = attention_accuracy(model, pairs, batch_size=20)
    n_heads = max(2, min(4, acc.acc.shape[1] - 1))
    exclude = (max(acc.layers),)
    head_sets = ko.select_head_sets(acc, n_heads=n_heads, seed=SEED, exclude_layers=exclude)
    draws = ko.random_head_draws(acc, n_draws, n_heads=n_heads, seed=SEED, exclude_layers=exclude)
    clean = ko.clean_run(model, pairs, batch_size=20)
    corrupt = patching.corrupted_run(model, pairs, batch_size=20)
    tables = ko.knockout_grid(model, pairs, {**head_sets, **draws}, clean=clean, batch_size=20)
    every = [(layer, h) for layer in acc.layers for h in acc.heads]
    all_heads = ko.knockout_effect(model, pairs, every, "image_map", "21", clean=clean, batch_size=20)

    def per_pair(names, loc):
        rows = [np.where(t.valid_intervened, t.intervened, np.nan) for t in tables
                if t.head_set in names and t.locality == loc]
        return np.nanmean(np.stack(rows), 0)

    kinds = {"matching (one layer)": ["matching (one layer)"], "matching (spread)": ["matching (spread)"],
             "random": [n for n in head_sets if n.startswith("random")]}
    errors = {(k, loc): per_pair(names, loc) for k, names in kinds.items() for loc in ko.LOCALITIES}
    random_draws = {loc: np.stack([per_pair([n], loc) for n in draws]) for loc in ko.LOCALITIES}
    return verdicts.knockout_claims(
        errors, clean=np.where(clean.valid, clean.errors, np.nan),
        corrupted=np.where(corrupt.valid, corrupt.errors, np.nan),
        all_heads=np.where(all_heads.valid_intervened, all_heads.intervened, np.nan),
        groups=verdicts.scene_groups([p.meta for p in pairs]), seed=SEED, random_draws=random_draws)


def by_key(ev):
    return {e.key: e.verdict for e in ev}


def show(name, ev):
    for e in ev:
        print(f"[{name}] {e.key:<22} {e.verdict:<15} {e.number} {('(' + e.note + ')') if e.note else ''}")


# ------------------------------------------------------------------------------------ fixtures
def rendered(res):
    return ({s: synthetic_split(s, "ci", resolution=res, seed=SEED) for s in ("train", "val", "test")},
            study_pairs("ci", resolution=res, seed=SEED))


@pytest.fixture(scope="session")
def splits():
    return rendered(RES)[0]


@pytest.fixture(scope="session")
def pairs():
    return rendered(RES)[1]


@pytest.fixture(scope="session")
def null_data():
    return rendered(NULL_RES)


@pytest.fixture(scope="session")
def planted(splits, pairs):
    model = PlantedModel(image_size=RES).plant(pairs)
    for s in splits.values():
        model.plant(s)
    return model, random_weights_like(model)


@pytest.fixture(scope="session")
def nulls():
    torch.set_num_threads(1)
    init = load("organism", checkpoint="init")
    return {"init": (init, random_weights_like(init, seed=1)),
            "ignores_view2": (IgnoresViewTwo(load("organism")), IgnoresViewTwo(init))}


@pytest.fixture(scope="session")
def planted_claims(planted, splits, pairs):
    model, twin = planted
    ev = {"ch4": chapter4(model, twin, splits, PROBE_SEEDS), "ch5": chapter5(model, twin, pairs),
          "ch6": chapter6(model, pairs)}
    for ch, e in ev.items():
        show(f"planted {ch}", e)
    return ev


@pytest.fixture(scope="session")
def null_claims(nulls, null_data):
    splits, pairs = null_data
    out = {}
    for name, (model, twin) in nulls.items():
        out[name] = {"ch4": chapter4(model, twin, splits, num_points=64), "ch5": chapter5(model, twin, pairs),
                     "ch6": chapter6(model, pairs)}
        for ch, e in out[name].items():
            show(f"{name} {ch}", e)
    return out


# ------------------------------------------------------------------------------------ the models
def test_ignores_view2_output_does_not_depend_on_view2(nulls, null_data):
    blind = nulls["ignores_view2"][0]
    views = views_from_samples(null_data[1][:4])
    other = views.clone()
    other[:, 1] = torch.rand_like(other[:, 1])
    a, b = blind(views), blind(other)
    assert torch.equal(a.extrinsics, b.extrinsics) and torch.equal(a.intrinsics, b.intrinsics)
    # ... while the organism itself does depend on it (the wrapper is what removes the dependence)
    assert not torch.allclose(blind.inner(views).extrinsics, blind.inner(other).extrinsics)
    assert "layers.0.hook_camera_token" in blind.hook_names()


def test_planted_heads_attend_to_the_true_correspondences(planted, pairs):
    model, twin = planted
    acc = attention_accuracy(model, pairs, batch_size=20)
    assert acc.top(1, "12", "displaced")[0] == (model.plant_layer, model.plant_heads[0])
    assert float(acc.disp_acc[model.plant_layer, model.plant_heads[0], 0]) > 10 * float(acc.disp_chance[0])
    assert twin.plant_heads == ()  # the random-weights twin has no planted heads


def test_planted_cameras_come_from_the_planted_attention(planted, pairs):
    """Clean cameras are near-exact on most pairs; knocking out the planted heads leaves the prior
    pose; knocking out other heads changes nothing (nothing reads them)."""
    model, _ = planted
    clean = ko.clean_run(model, pairs, batch_size=20)
    assert clean.median < 1.0
    hit = ko.knockout_effect(model, pairs, [(model.plant_layer, h) for h in model.plant_heads], "whole_head",
                             clean=clean, batch_size=20)
    other = ko.knockout_effect(model, pairs, [(0, 0), (5, 1), (model.plant_layer, 0)], "whole_head", clean=clean,
                               batch_size=20)
    assert hit.median_delta > 2.0
    assert np.array_equal(other.intervened, other.clean)


def test_random_head_draws_are_distinct_and_avoid_the_matching_heads(planted, pairs):
    model, _ = planted
    acc = attention_accuracy(model, pairs, batch_size=20)
    sets = ko.select_head_sets(acc, 3, seed=SEED, exclude_layers=(7,))
    draws = ko.random_head_draws(acc, 10, n_heads=3, seed=SEED, exclude_layers=(7,))
    assert len(draws) == 10 and draws["random early"] == sets["random early"]
    assert draws["random late"] == sets["random late"]
    assert len({tuple(v) for v in draws.values()}) >= 8
    planted_heads = {(model.plant_layer, h) for h in model.plant_heads}
    assert all(not planted_heads & set(v) for v in draws.values())
    with pytest.raises(ValueError, match="n_draws"):
        ko.random_head_draws(acc, 0)


# ------------------------------------------------------------------------------------ the verdicts
@pytest.mark.parametrize("null", ["init", "ignores_view2"])
def test_null_models_reproduce_nothing(null_claims, null):
    for ch, ev in null_claims[null].items():
        got = by_key(ev)
        assert all(v in (NOT_REPRODUCED, INCONCLUSIVE, NOT_TESTABLE) for v in got.values()), (null, ch, got)


def test_planted_model_reproduces_the_attention_claims(planted_claims):
    got = by_key(planted_claims["ch5"])
    for key in ("ch5.exist", "ch5.learned", "ch5.same_position", "ch5.middle", "ch5.symmetric"):
        assert got[key] == REPRODUCED, (key, got)


def test_planted_model_reproduces_the_knockout_claims(planted_claims):
    got = by_key(planted_claims["ch6"])
    for key in ("ch6.view2", "ch6.all_heads", "ch6.whole_head", "ch6.image_map", "ch6.block", "ch6.spread",
                "ch6.random_small"):
        assert got[key] == REPRODUCED, (key, got)


def test_planted_model_reproduces_the_probing_claims(planted_claims):
    got = by_key(planted_claims["ch4"])
    for key in ("ch4.readable", "ch4.learned", "ch4.middle", "ch4.mlp_vs_linear", "ch4.one_epoch"):
        assert got[key] == REPRODUCED, (key, got)
