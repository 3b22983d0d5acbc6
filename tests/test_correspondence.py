"""Correspondence scores (helpers.experiments.attention) on constructed attention maps with known argmax,
their result tables (helpers.experiments.attention_results) and figures (helpers.viz.attention)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from helpers.data import views_from_samples
from helpers.data.pairs import DIRECTIONS, direction_views
from helpers.data.semantic import SemanticPair
from helpers.experiments import attention as C
from helpers.experiments.attention_results import HeadAccuracy
from helpers.models import model_device, model_resolution, patch_geometry, random_weights_like
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, LayerHooks, Prediction
from helpers.viz import attention as VA

torch.set_num_threads(1)


def one_hot_block(targets, p_dst, heads=1):
    """(heads, P_src, P_dst) attention whose row i peaks at targets[i] (a list per head or shared)."""
    p_src = len(targets)
    block = torch.full((heads, p_src, p_dst), 0.1)
    for h in range(heads):
        for i, j in enumerate(targets):
            block[h, i, j] = 0.9
    return block.softmax(-1)


def test_hit_rule_single_and_several_targets_and_excluded_sources():
    # 4 sources, 5 targets. Source 0: one target (2), argmax 2 -> hit.
    # Source 1: targets {0, 3}, argmax 3 -> hit (any valid target counts).
    # Source 2: targets {1, 4}, argmax 2 -> miss.  Source 3: no valid target -> not scored (argmax anything).
    m = torch.zeros(4, 5, dtype=torch.bool)
    m[0, 2] = True
    m[1, [0, 3]] = True
    m[2, [1, 4]] = True
    block = one_hot_block([2, 3, 2, 0], 5)
    assert C.qk_hits(block, m).tolist() == [2]
    assert C.num_sources(m).item() == 3
    # excluded source 3 cannot become a hit: its argmax on an unmapped patch changes nothing
    block2 = one_hot_block([2, 3, 2, 2], 5)
    assert C.qk_hits(block2, m).tolist() == [2]
    # several heads and a batch axis
    b = torch.stack([torch.cat([block, one_hot_block([0, 0, 4, 0], 5)])])  # (1, 2, 4, 5)
    assert C.qk_hits(b, m[None]).tolist() == [[2, 2]]
    # a sources mask restricts the scored set
    assert C.qk_hits(block, m, sources=torch.tensor([False, True, True, True])).tolist() == [1]


def test_chance_level_formula():
    m = torch.zeros(3, 10, dtype=torch.bool)
    m[0, 1] = True
    assert C.chance_level(m) == pytest.approx(1 / 10)
    m[1, [2, 3, 4]] = True  # 3 targets: 3/10
    assert C.chance_level(m) == pytest.approx((1 / 10 + 3 / 10) / 2)  # source 2 has none: excluded
    # uniform random argmax matches the formula (Monte Carlo, seeded)
    g = torch.Generator().manual_seed(0)
    block = torch.rand(2000, 3, 10, generator=g)
    assert C.qk_hits(block, m).float().mean().item() / 2 == pytest.approx(C.chance_level(m), abs=0.02)


def test_dilate_and_feature_rule_at_the_three_patch_boundary():
    grid = (8, 8)
    p = 64
    m = torch.zeros(1, p, dtype=torch.bool)
    m[0, 0] = True  # target at (0, 0)
    near = C.dilate_patch_map(m, grid, 3)
    at = lambda r, c: bool(near[0, r * 8 + c])
    assert at(3, 3) and at(0, 3) and not at(0, 4) and not at(4, 0)  # Chebyshev: 7x7 block
    eu = C.dilate_patch_map(m, grid, 3, metric="euclidean")
    assert bool(eu[0, 3]) and not bool(eu[0, 3 * 8 + 1])  # (1, 3): sqrt(10) > 3
    assert C.chance_level(near) == pytest.approx(16 / 64)
    # nearest neighbour exactly 3 patches away hits, 4 misses
    for (r, c), expected in [((3, 0), 1), ((3, 3), 1), ((4, 0), 0), ((0, 4), 0)]:
        sim = torch.zeros(1, 1, p)
        sim[0, 0, r * 8 + c] = 1.0
        assert C.qk_hits(sim, near).item() == expected


def test_displaced_sources_and_same_position():
    grid = (1, 5)
    m = torch.zeros(5, 5, dtype=torch.bool)
    m[0, 0] = True            # same position: not displaced, same-position guess hits
    m[1, [2, 4]] = True       # nearest target 1 away: not displaced
    m[2, 4] = True            # 2 away: displaced
    assert C.displaced_sources(m, grid).tolist() == [False, False, True, False, False]
    assert C.same_position_hits(m).item() == 1


class ToyModel(HookedModel):
    """Two layers of fixed global attention over 2 views of (1 camera token + 6 patches), grid 2x3."""

    def __init__(self, logits: torch.Tensor, features: torch.Tensor):
        super().__init__()
        self.num_layers = logits.shape[0]
        self.logits = nn.Parameter(logits)  # (layers, heads, N, N)
        self.feats = nn.Parameter(features)  # (layers, 2, P, C)
        self.blocks = nn.ModuleList(nn.Module() for _ in range(self.num_layers))
        for b in self.blocks:
            b.attn = nn.Module()
            b.attn.hook_pattern = HookPoint()
        self.layers = nn.ModuleList(LayerHooks() for _ in range(self.num_layers))
        self.patch_size = 4
        self.setup_hooks()

    def attention_sites(self, num_views, image_hw):
        grid = (image_hw[0] // 4, image_hw[1] // 4)
        return [AttentionSite(f"blocks.{i}.attn.hook_pattern", i, tuple(range(num_views)),
                              tuple(range(num_views)), 1 + grid[0] * grid[1], 1, grid)
                for i in range(self.num_layers)]

    def forward(self, views):
        b = views.shape[0]
        for i in range(self.num_layers):
            self.blocks[i].attn.hook_pattern(self.logits[i].softmax(-1).expand(b, -1, -1, -1))
            self.layers[i].hook_features(self.feats[i].expand(b, -1, -1, -1))
        eye = torch.eye(3, 4).expand(b, 2, 3, 4)
        return Prediction(eye, torch.eye(3).expand(b, 2, 3, 3), torch.ones(b, dtype=torch.bool),
                          tuple(views.shape[-2:]))


def toy(seed=0, layers=2, heads=3):
    g = torch.Generator().manual_seed(seed)
    n = 2 * 7
    return ToyModel(torch.randn(layers, heads, n, n, generator=g) * 3,
                    torch.randn(layers, 2, 6, 5, generator=g)).eval()


def semantic_pairs(n=3, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k1 = rng.uniform(0, 11.5, (5, 2)).astype(np.float32)  # 12 x 8 px image: grid 2 x 3
        k1[:, 1] = k1[:, 1] % 7.5
        k2 = rng.uniform(0, 7.5, (5, 2)).astype(np.float32)
        out.append(SemanticPair(rng.integers(0, 255, (2, 8, 12, 3), dtype=np.uint8), k1, k2))
    return out


def test_reducer_equals_full_pattern_forward_and_reverse():
    model = toy()
    pairs = semantic_pairs()
    views = views_from_samples(pairs)
    sites = model.attention_sites(2, (8, 12))
    maps = [C.patch_maps_for(s, 4, (2, 3)) for s in pairs]
    pm = {d: torch.stack([m[d] for m in maps]) for d in DIRECTIONS}
    _, full = model.run_with_trace(views, [s.name for s in sites])
    _, red = model.run_with_trace(views, [s.name for s in sites],
                                  reduce=C.correspondence_reducer(sites, pm))
    for site in sites:
        pattern = full[site.name]
        fwd = C.qk_hits(pattern[:, :, 1:7, 8:14], pm["12"])   # view-1 patches -> view-2 patches
        rev = C.qk_hits(pattern[:, :, 8:14, 1:7], pm["21"])
        assert torch.equal(red[site.name]["12"]["hits"], fwd)
        assert torch.equal(red[site.name]["21"]["hits"], rev)
    acc = C.attention_accuracy(model, pairs, batch_size=2)
    assert acc.acc.shape == (2, 3, 2) and acc.layers == (0, 1)
    total = sum(red[s.name]["12"]["hits"].sum(0) for s in sites[:1])
    assert torch.equal(acc.hits[0, :, 0], total)
    assert acc.counts[0] == pm["12"].any(-1).sum()
    assert acc.chance[0].item() == pytest.approx(C.chance_level(pm["12"]))
    (layer, head), = acc.top(1, direction="12")
    assert acc.value(layer, head, "12") == pytest.approx(float(acc.acc[..., 0].max()))


def test_per_pair_tallies_add_up_and_subset_recomputes():
    model = toy()
    pairs = semantic_pairs()
    acc = C.attention_accuracy(model, pairs, batch_size=2)
    pp = acc.per_pair
    assert pp["hits"].shape == (len(pairs), 2, 3, 2) and pp["counts"].shape == (len(pairs), 2)
    assert torch.equal(pp["hits"].sum(0), acc.hits) and torch.equal(pp["counts"].sum(0), acc.counts)
    whole = acc.subset_pairs(range(len(pairs)))
    assert torch.allclose(whole.acc, acc.acc, equal_nan=True) and torch.allclose(whole.chance, acc.chance)
    one = acc.subset_pairs([1])
    alone = C.attention_accuracy(model, [pairs[1]])
    assert torch.allclose(one.acc, alone.acc, equal_nan=True) and torch.equal(one.counts, alone.counts)
    twice = acc.subset_pairs([1, 1])  # a bootstrap resample: rates unchanged, counts doubled
    assert torch.allclose(twice.acc, alone.acc, equal_nan=True) and torch.equal(twice.counts, 2 * alone.counts)


def test_attention_accuracy_finds_a_planted_head():
    model = toy(heads=2)
    pairs = semantic_pairs(2)
    maps = C.patch_maps_for(pairs[0], 4, (2, 3))
    # plant layer 1 head 0: each view-1 patch attends to its first keypoint partner (pairs share maps)
    pairs[1] = SemanticPair(pairs[1].images, pairs[0].kps1, pairs[0].kps2)
    with torch.no_grad():
        lg = model.logits[1, 0]
        lg.fill_(0.0)
        for d in DIRECTIONS:
            src, dst = direction_views(d)
            for i in range(6):
                js = torch.nonzero(maps[d][i]).flatten()
                if len(js):
                    lg[1 + 7 * src + i, 1 + 7 * dst + js[0]] = 10.0
    acc = C.attention_accuracy(model, pairs)
    assert acc.top(1) == [(1, 0)]
    assert acc.value(1, 0, "12") == 1.0 and acc.value(1, 0, "21") == 1.0


def test_feature_accuracy_runs_and_random_weights_differ():
    model = toy()
    pairs = semantic_pairs()
    fa = C.feature_accuracy(model, pairs)
    assert fa.acc.shape == (2, 2) and fa.layers == (0, 1) and fa.metric == "chebyshev"
    assert torch.all((fa.acc >= 0) & (fa.acc <= 1))
    # radius covering the whole 2x3 grid: every source is a hit, chance is 1
    full = C.feature_accuracy(model, pairs, radius=3)
    assert torch.allclose(full.acc, torch.ones(2, 2)) and torch.allclose(full.chance, torch.ones(2))
    rnd = random_weights_like(model, seed=1)
    assert not torch.equal(rnd.logits, model.logits)
    assert torch.equal(random_weights_like(model, seed=1).logits, rnd.logits)


def test_feature_reducer_displaced_subset_and_same_position():
    # grid 1 x 5, features: view-2 patch j equals view-1 patch (j - 2) -> NN of source i is i + 2
    grid = (1, 5)
    eye = torch.eye(5)
    feats = torch.stack([eye, torch.roll(eye, 2, dims=0)])[None]  # (1, 2, 5, 5)
    m = torch.zeros(1, 5, 5, dtype=torch.bool)
    m[0, 0, 2] = True   # displaced (2 away), NN = 2: hit
    m[0, 1, 1] = True   # same position, NN = 3: miss at radius 0, hit at radius 2
    red = C.feature_reducer({"12": m}, grid, radius=0)(feats, "layers.0.hook_features")
    assert red["12"]["hits"].tolist() == [1] and red["12"]["disp_hits"].tolist() == [1]
    red2 = C.feature_reducer({"12": m}, grid, radius=2)(feats, "layers.0.hook_features")
    assert red2["12"]["hits"].tolist() == [2]


def test_static_patch_figure_and_explorer_build():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = toy()
    pair = semantic_pairs(1)[0]
    attn = C.patch_attention(model, pair, layer=1)
    assert attn["12"].shape == (3, 6, 6) and torch.allclose(
        attn["12"], model.logits[1].softmax(-1)[:, 1:7, 8:14])
    axes = VA.plot_patch_attention(pair, attn, (0, 1), [0, 2], 4, "21", layer=1)
    assert len(axes) == 3
    plt.close("all")
    widget = VA.attention_explorer(model, pair)
    pytest.importorskip("ipywidgets")
    assert widget is not None and len(widget.children) == 3
    plt.close("all")


def test_is_interactive_follows_the_override(monkeypatch):
    monkeypatch.setenv("BOOK_INTERACTIVE", "0")
    assert not VA.is_interactive()
    monkeypatch.delenv("BOOK_INTERACTIVE")
    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)
    assert not VA.is_interactive()  # no Jupyter server session (pytest, papermill)


def test_head_accuracy_save_load(tmp_path):
    acc = C.attention_accuracy(toy(), semantic_pairs(2))
    acc.save(tmp_path / "acc.pt")
    back = HeadAccuracy.load(tmp_path / "acc.pt")
    assert torch.equal(back.hits, acc.hits) and back.layers == acc.layers and back.top(3) == acc.top(3)


def test_score_accuracy_matches_qk_hits():
    pairs = semantic_pairs(2)
    g = torch.Generator().manual_seed(1)
    scores = {d: torch.randn(2, 6, 6, generator=g) for d in DIRECTIONS}
    r = C.score_accuracy(scores, pairs, 4, (2, 3))
    pm = torch.stack([C.patch_maps_for(p, 4, (2, 3))["12"] for p in pairs])
    expected = C.qk_hits(scores["12"][:, None], pm).sum() / C.num_sources(pm).sum()
    assert r["acc"][0].item() == pytest.approx(expected.item())
    assert r["chance"][0].item() == pytest.approx(C.chance_level(pm))


def test_head_heatmap_draws_the_table_with_chance_on_the_colour_bar():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    acc = C.attention_accuracy(toy(), semantic_pairs(2), label="toy")
    fig, ax = plt.subplots()
    im = VA.plot_head_heatmap(ax, acc, "21", subset="all")
    np.testing.assert_allclose(im.get_array(), acc.acc[..., 1].numpy())
    assert "toy" in ax.get_title() and f"{float(acc.chance[1]):.3f}" in ax.get_title()
    assert torch.equal(acc.scores("mean"), acc.acc.nanmean(-1))
    plt.close("all")


def test_model_geometry_helpers():
    model = toy()
    assert model_device(model) == torch.device("cpu")
    assert model_device(nn.Module()) == torch.device("cpu")  # no parameters: the CPU
    assert patch_geometry(model, (8, 12)) == (4, (2, 3))
    assert patch_geometry(model, (8, 12), patch_size=4) == (4, (2, 3))
    with pytest.raises(ValueError, match="model's input size"):
        patch_geometry(model, (8, 12), patch_size=3)  # a 2 x 4 grid for the model's 2 x 3
    with pytest.raises(ValueError, match="no cross-view attention"):
        patch_geometry(type("NoSites", (), {"attention_sites": lambda self, n, hw: []})(), (8, 12))
    assert model_resolution(nn.Module(), default=100) == 100
    m = nn.Module()
    m.patch_size, m.image_size = 14, 520
    assert model_resolution(m) == 518  # rounded down to a patch multiple


def test_sample_batches_split_at_size_changes():
    pairs = semantic_pairs(3)
    big = SemanticPair(np.zeros((2, 16, 12, 3), np.uint8), pairs[0].kps1, pairs[0].kps2)
    batches = list(C.sample_batches([pairs[0], pairs[1], big, pairs[2]], 3))
    assert [len(b) for b in batches] == [2, 1, 1] and batches[1][0] is big
    assert [len(b) for b in C.sample_batches(pairs, 2)] == [2, 1]
