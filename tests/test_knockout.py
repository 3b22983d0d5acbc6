"""Attention knockout (helpers.experiments.knockout): each locality zeroes exactly the intended entries.

Everything runs on a constructed site / pattern and on a tiny two-layer global-attention model
written here, so the tests need neither the organism's weights nor the synthetic data.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from helpers.data.pairs import DIRECTIONS
from helpers.experiments.knockout import (LOCALITIES, clean_run, group_heads, knockout_edits, knockout_effect,
                                          locality_mask, random_head_draws, random_head_set, select_head_sets)
from helpers.experiments.patching import (HeadPatch, corrupt_partners, corrupted_views, patching_effect,
                                          patching_effects)
from helpers.models.hooks import AttentionSite, HookedModel, HookPoint, Knockout, Patch, Prediction, attention
from helpers.scoring import score_prediction

torch.set_num_threads(1)

GRID = (5, 6)  # rows, cols of patches per view
P = GRID[0] * GRID[1]
TPV = 2 + P  # camera + register token, then patches
SITE = AttentionSite("layers.0.global.attn.hook_pattern", 0, (0, 1), (0, 1), TPV, 2, GRID)


def _corr(seed: int) -> torch.Tensor:
    """A source->target patch map with unmatched rows and rows with several matches."""
    g = torch.Generator().manual_seed(seed)
    corr = torch.rand(P, P, generator=g) > 0.97
    corr[0] = False
    corr[0, 0] = True              # corner match: its block is clipped by the image border
    corr[1] = False                # no match: must stay untouched by every locality
    corr[2] = False
    corr[2, 14] = corr[2, 15] = True  # a point split over two target patches
    return corr


def _expected_patch_mask(corr: torch.Tensor, locality: str) -> torch.Tensor:
    """Reference masks written with explicit loops (independent of the implementation)."""
    rows, cols = GRID
    out = torch.zeros(P, P, dtype=torch.bool)
    for i in range(P):
        targets = [j for j in range(P) if corr[i, j]]
        if not targets:
            continue
        for j2 in range(P):
            r2, c2 = divmod(j2, cols)
            if locality == "image_map":
                out[i, j2] = True
            elif locality == "patch":
                out[i, j2] = j2 in targets
            elif locality == "block":
                out[i, j2] = any(max(abs(r2 - j // cols), abs(c2 - j % cols)) <= 2 for j in targets)
    return out


@pytest.mark.parametrize("locality", ["image_map", "block", "patch"])
def test_locality_patch_masks(locality):
    corr = _corr(1)
    got = locality_mask(corr, locality, GRID)
    assert torch.equal(got, _expected_patch_mask(corr, locality))
    assert not got[1].any()  # source patch without correspondence: untouched
    # batched maps give the per-sample masks
    batch = torch.stack([corr, _corr(2)])
    got_b = locality_mask(batch, locality, GRID)
    assert torch.equal(got_b[1], _expected_patch_mask(_corr(2), locality))


def test_block_is_5x5_around_the_match():
    corr = torch.zeros(P, P, dtype=torch.bool)
    corr[7, 2 * 6 + 3] = True  # target patch at row 2, col 3
    m = locality_mask(corr, "block", GRID)[7].reshape(GRID)
    expected = torch.zeros(GRID, dtype=torch.bool)
    expected[0:5, 1:6] = True
    assert torch.equal(m, expected) and int(m.sum()) == 25


@pytest.mark.parametrize("locality", LOCALITIES)
@pytest.mark.parametrize("direction", DIRECTIONS)
def test_knockout_zeroes_exactly_the_intended_entries(locality, direction):
    corr = _corr(3)
    heads = [0, 2]
    edits = knockout_edits([SITE], [(0, h) for h in heads], locality, direction, corr)
    assert len(edits) == 1 and edits[0].name == SITE.name
    pattern = torch.rand(2, 4, 2 * TPV, 2 * TPV) + 0.1  # strictly positive: every zero is an edit
    out = edits[0](pattern, SITE.name)
    zeroed = out == 0
    expected = torch.zeros(2 * TPV, 2 * TPV, dtype=torch.bool)
    if locality == "whole_head":
        expected[:] = True
    else:
        src, dst = (0, 1) if direction == "12" else (1, 0)
        q0, k0 = src * TPV + 2, dst * TPV + 2
        expected[q0:q0 + P, k0:k0 + P] = _expected_patch_mask(corr, locality)
    for h in range(4):
        want = expected if h in heads else torch.zeros_like(expected)
        assert torch.equal(zeroed[0, h], want), f"head {h}"
        assert torch.equal(zeroed[1, h], want)
    assert torch.equal(out[~zeroed], pattern[~zeroed])  # nothing else changes, no renormalisation


def test_batched_masks_differ_per_sample():
    corrs = torch.stack([_corr(4), _corr(5)])
    (edit,) = knockout_edits([SITE], [(0, 1)], "patch", "12", corrs)
    out = edit(torch.ones(2, 2, 2 * TPV, 2 * TPV), SITE.name)
    for b in range(2):
        assert torch.equal((out[b, 1, 2:2 + P, TPV + 2:TPV + 2 + P] == 0), corrs[b])
    assert (out[:, 0] == 1).all()


def test_cross_attention_sites_follow_direction():
    """DUSt3R-like layout: decoder 1 attends view 1 -> view 2, decoder 2 the reverse."""
    dec1 = AttentionSite("dec1.3.cross.attn.hook_pattern", 3, (0,), (1,), P, 0, GRID)
    dec2 = AttentionSite("dec2.3.cross.attn.hook_pattern", 3, (1,), (0,), P, 0, GRID)
    other = AttentionSite("dec1.4.cross.attn.hook_pattern", 4, (0,), (1,), P, 0, GRID)
    sites = [dec1, dec2, other]
    corr = _corr(6)
    assert [e.name for e in knockout_edits(sites, [(3, 0)], "patch", "12", corr)] == [dec1.name]
    assert [e.name for e in knockout_edits(sites, [(3, 0)], "patch", "21", corr)] == [dec2.name]
    (e,) = knockout_edits(sites, [(3, 0), (3, 5)], "whole_head", "21")
    assert e.name == dec2.name and list(e.heads) == [0, 5] and e.mask is None
    out = e(torch.ones(1, 6, P, P), e.name)
    assert (out[:, [0, 5]] == 0).all() and (out[:, [1, 2, 3, 4]] == 1).all()
    (e,) = knockout_edits(sites, [(3, 1)], "image_map", "12", corr)
    assert torch.equal(e.mask, locality_mask(corr, "image_map", GRID))
    assert knockout_edits(sites, [], "block", "12", corr) == []
    with pytest.raises(ValueError, match="no cross-view attention site"):
        knockout_edits(sites, [(7, 0)], "whole_head", "12")
    with pytest.raises(ValueError, match="needs the patch correspondence"):
        knockout_edits(sites, [(3, 0)], "patch", "12")


def test_select_head_sets():
    acc = np.zeros((9, 4, 2))
    acc[4, :, :] = [[0.9, 0.8], [0.7, 0.7], [0.1, 0.1], [0.6, 0.5]]   # the best layer
    acc[5, 2] = 0.85
    acc[3, 1] = 0.8
    acc = SimpleNamespace(acc=torch.as_tensor(acc), layers=list(range(10, 19)))
    sets = select_head_sets(acc, n_heads=3, seed=0)
    assert list(sets) == ["random early", "matching (one layer)", "matching (spread)", "random late"]
    assert sets["matching (one layer)"] == [(14, 0), (14, 1), (14, 3)]
    # fewer heads (3 - 1 = 2), the best of each of the 2 best layers, one per layer
    assert sets["matching (spread)"] == [(14, 0), (15, 2)]
    assert len(sets["random early"]) == len(sets["random late"]) == 3
    assert all(l in (10, 11, 12) for l, _ in sets["random early"])
    assert all(l in (16, 17, 18) for l, _ in sets["random late"])
    # a matching layer inside the late third: its heads are not drawn as "random"
    late = np.zeros((6, 2, 2))
    late[5, :] = 1.0
    s2 = select_head_sets(late, n_heads=2, seed=0)
    assert s2["matching (one layer)"] == [(5, 0), (5, 1)]
    assert s2["random late"] and not set(s2["random late"]) & {(5, 0), (5, 1)}
    late[2, 1] = 0.5
    s3 = select_head_sets(late, n_heads=2, seed=0, exclude_layers=[5])
    assert all(l != 5 for l, _ in s3["matching (one layer)"] + s3["matching (spread)"])
    assert (2, 1) in s3["matching (one layer)"] and (2, 1) in s3["matching (spread)"]
    assert not set(s3["random late"]) & {(5, 0), (5, 1)}  # the best heads are never "random"
    assert select_head_sets(acc, 3, seed=0) == sets  # seeded
    assert len(random_head_set(acc, 5, seed=0)) == 5


def test_corrupt_partners_pick_another_scene():
    samples = [SimpleNamespace(meta={"scene_id": s}) for s in ["a", "a", "b", "b", "c"]]
    partners = corrupt_partners(samples)
    assert all(samples[i].meta["scene_id"] != samples[j].meta["scene_id"] for i, j in enumerate(partners))


# --- a tiny hooked model: two alternating (frame, global) layers ---------------------------------

class _Block(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.attn = nn.Module()
        self.attn.hook_pattern = HookPoint()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = attention(q, k, v, self.attn.hook_pattern).transpose(1, 2).reshape(b, n, c)
        return x + self.proj(out)


class TinyModel(HookedModel):
    """Views (B, 2, 3, 20, 24), patch 4 -> grid (5, 6); a camera and a register token per view."""

    num_layers = 2
    patch = 4

    def __init__(self, dim: int = 16, heads: int = 2) -> None:
        super().__init__()
        self.embed = nn.Linear(3 * self.patch ** 2, dim)
        self.special = nn.Parameter(torch.randn(2, dim))
        self.blocks = nn.ModuleList([_Block(dim, heads) for _ in range(self.num_layers)])
        self.cam = nn.Linear(dim, 6)
        self.setup_hooks()

    def forward(self, views: torch.Tensor) -> Prediction:
        b, s, _, h, w = views.shape
        p = self.patch
        x = views.unfold(3, p, p).unfold(4, p, p)  # (B, S, 3, h/p, w/p, p, p)
        x = x.permute(0, 1, 3, 4, 2, 5, 6).reshape(b, s, -1, 3 * p * p)
        x = torch.cat([self.special.expand(b, s, 2, -1), self.embed(x)], 2)
        x = self.blocks[0](x.reshape(b, -1, x.shape[-1]))
        x = self.blocks[1](x)
        cam = self.cam(x.reshape(b, s, -1, x.shape[-1])[:, :, 0]) * 0.1  # (B, S, 6)
        eye = torch.eye(3).expand(b, s, 3, 3)
        rot = torch.linalg.matrix_exp(torch.cross(eye, cam[..., None, :3].expand(b, s, 3, 3), dim=-1))
        t = cam[..., 3:].clone()
        t[:, 1, 0] += 1.0
        ext = torch.cat([rot, t[..., None]], -1)
        K = torch.tensor([[20.0, 0, (w - 1) / 2], [0, 20.0, (h - 1) / 2], [0, 0, 1]]).expand(b, s, 3, 3)
        return Prediction(ext, K, torch.ones(b, dtype=torch.bool), (h, w))

    def attention_sites(self, num_views, image_hw):
        grid = (image_hw[0] // self.patch, image_hw[1] // self.patch)
        tpv = 2 + grid[0] * grid[1]
        views = tuple(range(num_views))
        return [AttentionSite(f"blocks.{i}.attn.hook_pattern", i, views, views, tpv, 2, grid)
                for i in range(self.num_layers)]


@pytest.fixture
def tiny():
    torch.manual_seed(0)
    return TinyModel().eval(), torch.rand(2, 2, 3, 20, 24)


def test_empty_intervention_is_a_no_op(tiny):
    model, views = tiny
    with torch.no_grad():
        ref = model(views)
        with model.intervene(*knockout_edits(model.attention_sites(2, (20, 24)), [], "patch", "12",
                                             torch.zeros(P, P, dtype=torch.bool))):
            out = model(views)
        with model.intervene(Knockout("blocks.0.attn.hook_pattern", heads=[])):
            out2 = model(views)
    assert torch.equal(ref.extrinsics, out.extrinsics)  # no edits: nothing attached at all
    # an attached edit that selects no head only switches to the explicit-softmax path
    torch.testing.assert_close(ref.extrinsics, out2.extrinsics, rtol=0, atol=1e-6)


def test_knockout_reaches_the_pattern(tiny):
    model, views = tiny
    sites = model.attention_sites(2, (20, 24))
    corr = torch.stack([_corr(7), _corr(8)])
    edits = knockout_edits(sites, [(0, 1)], "block", "21", corr)
    name = sites[0].name
    with torch.no_grad():
        _, clean = model.run_with_trace(views, [name])
        with model.intervene(*edits):
            pred, trace = model.run_with_trace(views, [name])  # traced after the knockout hook
            ref = model(views)
    got = trace[name]
    mask = edits[0].mask
    assert (got[:, 1][mask] == 0).all()
    assert torch.equal(got[:, 1][~mask], clean[name][:, 1][~mask])
    assert torch.equal(got[:, 0], clean[name][:, 0])
    assert not torch.allclose(pred.extrinsics, model(views).extrinsics)  # the edit changes the output
    assert torch.equal(pred.extrinsics, ref.extrinsics)


def _pairs(n: int = 3):
    rng = np.random.default_rng(0)
    return [SimpleNamespace(images=rng.integers(0, 256, (2, 20, 24, 3), dtype=np.uint8),
                            pts1=rng.uniform(0, 20, (12, 2)).astype(np.float32),
                            pts2=rng.uniform(0, 20, (12, 2)).astype(np.float32),
                            meta={"scene_id": i, "config": "small" if i % 2 else "medium"})
            for i in range(n)]


def test_knockout_effect_table(tiny):
    model, _ = tiny
    pairs = _pairs()
    clean = clean_run(model, pairs, batch_size=2)
    assert clean.valid.all() and np.isfinite(clean.errors).all()
    none = knockout_effect(model, pairs, [], "whole_head", "12", clean=clean, batch_size=2)
    assert np.array_equal(none.delta, np.zeros(3)) and none.failures == 0
    hit = knockout_effect(model, pairs, [(0, 0), (0, 1)], "whole_head", "12", clean=clean, name="x")
    assert hit.summary()["head_set"] == "x" and not np.allclose(hit.delta, 0)
    assert set(hit.per_config()) == {"small", "medium"}


def test_patching_without_heads_leaves_the_corrupted_run(tiny):
    model, _ = tiny
    pairs = _pairs()
    none = patching_effect(model, pairs, [], batch_size=2)
    assert np.array_equal(none.patched, none.corrupted)
    some = patching_effect(model, pairs, [(0, 1)], batch_size=2)
    np.testing.assert_allclose(some.clean, none.clean, rtol=1e-5)  # traced clean run: explicit softmax
    assert not np.array_equal(some.patched, some.corrupted)


def test_head_patch_equals_patch_with_head_selector():
    clean, bad = torch.rand(2, 4, 9, 9), torch.rand(2, 4, 9, 9)
    where = torch.zeros(1, 4, 1, 1, dtype=torch.bool)
    where[0, [1, 3]] = True
    ref = Patch("x", clean, where)(bad, "x")
    got = HeadPatch("x", [1, 3], clean[:, [1, 3]])(bad, "x")
    assert torch.equal(ref, got) and torch.equal(got[:, 0], bad[:, 0])


def test_patching_effects_share_runs(tiny):
    model, _ = tiny
    pairs = _pairs()
    sets = {"a": [(0, 1)], "b": [(0, 0), (1, 1)], "none": []}
    many = patching_effects(model, pairs, sets, batch_size=2)
    for r in many:
        one = patching_effect(model, pairs, sets[r.head_set], name=r.head_set, batch_size=2)
        np.testing.assert_allclose(r.patched, one.patched, rtol=1e-6)


def test_pair_errors_zero_for_true_cameras_and_invalid_without_baseline():
    rng = np.random.default_rng(0)
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 15.5], [0, 0, 1]])
    a = 0.2
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T = np.stack([np.eye(3, 4), np.concatenate([R, [[-0.5], [0.1], [0.0]]], 1)])
    X = rng.uniform([-1, -1, 4], [1, 1, 6], (30, 3))
    pts = [((K @ (X @ t[:, :3].T + t[:, 3]).T).T) for t in T]
    pts = [p[:, :2] / p[:, 2:] for p in pts]
    sample = SimpleNamespace(pts1=pts[0], pts2=pts[1])
    ext = torch.as_tensor(np.stack([T, T.copy()]))
    ext[1, 1, :, 3] = 0.0  # second "prediction": both centres at the origin, no F
    pred = Prediction(ext, torch.as_tensor(K).expand(2, 2, 3, 3), torch.ones(2, dtype=torch.bool), (32, 32))
    scores = score_prediction(pred, [sample, sample])
    err, valid = scores.errors, scores.valid
    assert valid.tolist() == [True, False] and err[0] < 1e-6 and np.isnan(err[1])
    assert np.isnan(scores.rot_err).all()  # no ground-truth cameras in the sample: no pose errors


def test_corrupted_run_swaps_view_2_only():
    pairs = _pairs(4)
    partners = corrupt_partners(pairs)
    v = corrupted_views(pairs, partners)
    for i, j in enumerate(partners):
        assert torch.equal(v[i, 0], torch.from_numpy(pairs[i].images[0]).permute(2, 0, 1).float() / 255)
        assert torch.equal(v[i, 1], torch.from_numpy(pairs[j].images[1]).permute(2, 0, 1).float() / 255)


def test_random_head_draws_extend_the_chapter_sets():
    acc = np.random.default_rng(0).random((6, 4, 2))
    sets = select_head_sets(acc, n_heads=2, seed=3, exclude_layers=(5,))
    draws = random_head_draws(acc, 10, n_heads=2, seed=3, exclude_layers=(5,))
    assert list(draws)[:4] == ["random early", "random late", "random early #2", "random late #2"]
    assert draws["random early"] == sets["random early"] and draws["random late"] == sets["random late"]
    matching = set(sets["matching (one layer)"]) | set(sets["matching (spread)"])
    assert all(len(v) == 2 and not matching & set(v) for v in draws.values())
    assert all(layer <= 1 for n, v in draws.items() if "early" in n for layer, _ in v)  # first third: layers 0-1


def test_group_heads_sorts_layers_and_drops_repeats():
    assert group_heads([(2, 1), (0, 3), (2, 1), (2, 0)]) == {0: [3], 2: [0, 1]}
    assert group_heads([]) == {}


def test_head_patch_of_query_rows_touches_only_those_rows():
    clean, bad = torch.rand(2, 4, 9, 9), torch.rand(2, 4, 9, 9)
    rows = [0, 5]
    got = HeadPatch("x", [1, 3], clean[:, [1, 3]][:, :, rows], rows=rows)(bad, "x")
    others = [r for r in range(9) if r not in rows]
    assert torch.equal(got[:, [1, 3]][:, :, rows], clean[:, [1, 3]][:, :, rows])
    assert torch.equal(got[:, :, others], bad[:, :, others]) and torch.equal(got[:, [0, 2]], bad[:, [0, 2]])
    every = HeadPatch("x", None, clean[:, :, rows], rows=rows)(bad, "x")           # heads=None: every head
    assert torch.equal(every[:, :, rows], clean[:, :, rows])
    with pytest.raises(ValueError, match="does not fit"):
        HeadPatch("x", [1], clean[:, [1]], rows=rows)(bad, "x")


def test_corrupted_views_of_a_batch_equal_the_whole_list_sliced():
    pairs = _pairs(5)
    partners = corrupt_partners(pairs)
    assert torch.equal(corrupted_views(pairs, partners, sl=slice(2, 4)), corrupted_views(pairs, partners)[2:4])
