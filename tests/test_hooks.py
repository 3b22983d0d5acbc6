"""The hook interface (helpers/models/hooks.py) on the organism at a tiny config."""

from __future__ import annotations

import pytest
import torch

from helpers.models import Knockout, Patch
from helpers.models.organism import Organism, OrganismConfig

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def model() -> Organism:
    torch.manual_seed(0)
    m = Organism(OrganismConfig.tiny()).eval()
    with torch.no_grad():  # LayerScale 0.01 keeps random blocks near the identity; make them matter
        for name, p in m.named_parameters():
            if name.endswith("gamma"):
                p.fill_(1.0)
        torch.nn.init.normal_(m.camera_head[-1].weight, std=0.1)
    return m


@pytest.fixture(scope="module")
def views() -> torch.Tensor:
    return torch.rand(2, 2, 3, 32, 32, generator=torch.Generator().manual_seed(1))


def test_hook_names_listed(model):
    names = model.hook_names()
    for i in range(model.num_layers):
        assert f"layers.{i}.hook_camera_token" in names
        assert f"layers.{i}.hook_features" in names
        assert f"aggregator.global_blocks.{i}.attn.hook_pattern" in names
        assert f"aggregator.frame_blocks.{i}.attn.hook_pattern" in names
    with pytest.raises(KeyError, match="hook_names"):
        model.hook_point("layers.0.hook_nothing")


def test_explicit_attention_equals_fused(model, views):
    with torch.no_grad():
        fused = model(views)
        with model.hooks({"aggregator.*.attn.hook_pattern": lambda x, n: None}):
            explicit = model(views)
    assert torch.allclose(fused.extrinsics, explicit.extrinsics, atol=1e-5)
    assert torch.allclose(fused.extras["world_points"], explicit.extras["world_points"], atol=1e-5)


def test_tracing_does_not_change_outputs(model, views):
    with torch.no_grad():
        ref = model(views)
    pred, trace = model.run_with_trace(views, ["layers.*.hook_camera_token", "layers.*.hook_features",
                                               "aggregator.global_blocks.*.attn.hook_pattern"])
    assert torch.allclose(ref.extrinsics, pred.extrinsics, atol=1e-5)
    b, s = views.shape[:2]
    p = (32 // 16) ** 2
    assert trace["layers.0.hook_camera_token"].shape == (b, s, 32)
    assert trace["layers.1.hook_features"].shape == (b, s, p, 32)
    t = 1 + 1 + p
    pat = trace["aggregator.global_blocks.0.attn.hook_pattern"]
    assert pat.shape == (b, 2, s * t, s * t)
    assert torch.allclose(pat.sum(-1), torch.ones(()), atol=1e-5)
    assert trace.stack("layers.*.hook_camera_token").shape == (model.num_layers, b, s, 32)


def test_reduce_inside_hook(model, views):
    _, trace = model.run_with_trace(views, "aggregator.global_blocks.*.attn.hook_pattern",
                                    reduce=lambda x, n: x.amax(-1).mean().item())
    assert all(isinstance(v, float) for v in trace.values())


def test_empty_intervention_is_noop(model, views):
    with torch.no_grad():
        ref = model(views)
        site = model.attention_sites(2, (32, 32))[0]
        empty = torch.zeros(2 * site.tokens_per_view, 2 * site.tokens_per_view, dtype=torch.bool)
        with model.intervene(Knockout(site.name, heads=[]), Knockout(site.name, heads=None, mask=empty)):
            out = model(views)
    assert torch.allclose(ref.extrinsics, out.extrinsics, atol=1e-5)


def test_knockout_changes_pose(model, views):
    with torch.no_grad():
        ref = model(views)
        edits = [Knockout(s.name) for s in model.attention_sites(2, (32, 32))]
        with model.intervene(*edits):
            out = model(views)
    assert (ref.extrinsics - out.extrinsics).abs().max() > 1e-4


def test_patch_with_clean_cache_restores(model, views):
    name = f"layers.{model.num_layers - 1}.hook_features"   # the point head reads these
    clean, trace = model.run_with_trace(views, name)
    corrupt = views.flip(-1)
    with torch.no_grad():
        plain = model(corrupt)
        with model.intervene(Patch(name, trace[name])):
            patched = model(corrupt)
    assert torch.allclose(patched.extras["world_points"], clean.extras["world_points"], atol=1e-5)
    assert not torch.allclose(plain.extras["world_points"], clean.extras["world_points"], atol=1e-3)


def test_attention_sites_layout(model):
    sites = model.attention_sites(3, (32, 48))
    assert len(sites) == model.num_layers
    s = sites[0]
    assert s.grid == (2, 3) and s.patch_start == 2 and s.tokens_per_view == 8
    assert s.patch_tokens("key", 2) == slice(18, 24)
    m = s.token_mask(torch.eye(6, dtype=torch.bool), 0, 1)
    assert m.shape == (24, 24) and m.sum() == 6 and m[2, 10]


# ------------------------------------------------------------------ pre-softmax scores (hook_scores)

def test_scores_hook_sees_scaled_qk():
    from helpers.models.hooks import HookPoint, attention

    g = torch.Generator().manual_seed(2)
    q, k, v = (torch.randn(2, 3, 5, 8, generator=g) for _ in range(3))
    hp, hs = HookPoint(), HookPoint()
    seen = {}
    hs.add(lambda x, n: seen.__setitem__("scores", x.clone()))
    hp.add(lambda x, n: seen.__setitem__("pattern", x.clone()))
    out = attention(q, k, v, hp, hs)
    torch.testing.assert_close(seen["scores"], q @ k.transpose(-2, -1) / 8 ** 0.5)
    torch.testing.assert_close(seen["pattern"], seen["scores"].softmax(-1))
    torch.testing.assert_close(out, torch.nn.functional.scaled_dot_product_attention(q, k, v), atol=1e-5, rtol=0)
    # only the scores hooked (no pattern hook): still the explicit path, same output
    hp2, hs2 = HookPoint(), HookPoint()
    hs2.add(lambda x, n: None)
    torch.testing.assert_close(attention(q, k, v, hp2, hs2), out, atol=1e-5, rtol=0)


def test_scores_hook_on_model(model, views):
    names = model.hook_names()
    for i in range(model.num_layers):
        assert f"aggregator.global_blocks.{i}.attn.hook_scores" in names
        assert f"aggregator.frame_blocks.{i}.attn.hook_scores" in names
    assert not any("hook_scores" in k for k in model.state_dict())  # checkpoints load strictly as before
    site = "aggregator.global_blocks.1.attn"
    ref, trace = model.run_with_trace(views, [f"{site}.hook_scores", f"{site}.hook_pattern"])
    scores, pattern = trace[f"{site}.hook_scores"], trace[f"{site}.hook_pattern"]
    assert scores.shape == pattern.shape
    torch.testing.assert_close(scores.softmax(-1), pattern, atol=1e-6, rtol=0)
    assert not torch.allclose(scores, pattern)  # the logits, not the probabilities
    with torch.no_grad():
        fused = model(views)
        # a per-row constant added to the logits leaves the softmax, hence the output, unchanged ...
        with model.hooks({f"{site}.hook_scores": lambda x, n: x + 3.0}):
            shifted = model(views)
        # ... flattening them (uniform attention) does not
        with model.hooks({f"{site}.hook_scores": lambda x, n: torch.zeros_like(x)}):
            flat = model(views)
    torch.testing.assert_close(ref.extrinsics, fused.extrinsics, atol=1e-5, rtol=0)
    torch.testing.assert_close(shifted.extrinsics, fused.extrinsics, atol=1e-5, rtol=0)
    assert (flat.extrinsics - fused.extrinsics).abs().max() > 1e-4
