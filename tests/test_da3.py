"""DA3 (the depth-anything-3 package) behind the hook interface: DA3-small, deterministic random weights."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("depth_anything_3", reason="install with: .venv/bin/pip install --no-deps -r environment-nodeps.txt")

from helpers.models import Knockout, Patch, load  # noqa: E402
from helpers.models.checkpoints import CheckpointError  # noqa: E402


@pytest.fixture(scope="module")
def da3():
    return load("da3", preset="da3-small")


@pytest.fixture(scope="module")
def views():
    g = torch.Generator().manual_seed(0)
    return torch.rand(1, 2, 3, 56, 70, generator=g)


@pytest.fixture(scope="module")
def base(da3, views):
    with torch.no_grad():
        return da3(views)


def test_hook_list_and_sites(da3):
    names = da3.hook_names()
    assert da3.num_layers == 12 and da3.global_layers() == [5, 7, 9, 11]
    for i in range(12):
        assert f"layers.{i}.hook_camera_token" in names and f"layers.{i}.hook_features" in names
        assert f"net.backbone.pretrained.blocks.{i}.attn.hook_pattern" in names
    sites = da3.attention_sites(2, (56, 70))
    assert [s.layer for s in sites] == [5, 7, 9, 11]
    assert (sites[0].tokens_per_view, sites[0].patch_start, sites[0].grid) == (21, 1, (4, 5))
    # hook points add no parameters: the package's state dict is unchanged
    assert not any("hook" in k for k in da3.state_dict())


def test_prediction_conventions(base):
    assert base.extrinsics.shape == (1, 2, 3, 4) and base.intrinsics.shape == (1, 2, 3, 3)
    torch.testing.assert_close(base.extrinsics[0, 0], torch.eye(3, 4), atol=1e-6, rtol=0)
    assert base.intrinsics[0, 0, 0, 2].item() == pytest.approx(34.5)
    assert base.intrinsics[0, 0, 1, 2].item() == pytest.approx(27.5)
    assert base.valid.item()
    assert base.extras["pose_enc"].shape == (1, 2, 9)


def test_trace_shapes(da3, views):
    sites = da3.attention_sites(2, (56, 70))
    _, trace = da3.run_with_trace(views, [sites[0].name, "net.backbone.pretrained.blocks.0.attn.hook_pattern",
                                          "layers.*.hook_camera_token", "layers.11.hook_features"])
    assert trace[sites[0].name].shape == (1, 6, 42, 42)
    assert trace["net.backbone.pretrained.blocks.0.attn.hook_pattern"].shape == (2, 6, 21, 21)  # per view
    torch.testing.assert_close(trace[sites[0].name].sum(-1), torch.ones(1, 6, 42), atol=1e-5, rtol=0)
    assert trace.stack("layers.*.hook_camera_token").shape == (12, 1, 2, 384)
    assert trace["layers.11.hook_features"].shape == (1, 2, 20, 384)


def test_explicit_attention_equals_fused(da3, views, base):
    with da3.hooks({"*.attn.hook_pattern": lambda x, name: None}), torch.no_grad():
        explicit = da3(views)
    torch.testing.assert_close(explicit.extras["pose_enc"], base.extras["pose_enc"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(explicit.extrinsics, base.extrinsics, atol=1e-5, rtol=1e-5)


def test_empty_knockout_is_a_no_op(da3, views, base):
    with da3.intervene(*[Knockout(s.name, heads=[]) for s in da3.attention_sites(2, (56, 70))]), torch.no_grad():
        out = da3(views)
    torch.testing.assert_close(out.extras["pose_enc"], base.extras["pose_enc"], atol=1e-6, rtol=1e-6)


def test_knockout_changes_pose(da3, views, base):
    edits = [Knockout(s.name, heads=[0, 1, 2]) for s in da3.attention_sites(2, (56, 70))]
    with da3.intervene(*edits), torch.no_grad():
        out = da3(views)
    diff = (out.extras["pose_enc"] - base.extras["pose_enc"]).abs().max()
    assert diff > 1e-5  # vs < 1e-7 between the explicit and fused paths


def test_camera_token_patch_propagates(da3, views, base):
    _, trace = da3.run_with_trace(views, "layers.6.hook_camera_token")
    clean = trace["layers.6.hook_camera_token"]
    with da3.intervene(Patch("layers.6.hook_camera_token", clean)), torch.no_grad():
        same = da3(views)
    with da3.intervene(Patch("layers.6.hook_camera_token", clean.flip(1))), torch.no_grad():
        swapped = da3(views)
    torch.testing.assert_close(same.extras["pose_enc"], base.extras["pose_enc"], atol=1e-6, rtol=1e-6)
    assert (swapped.extras["pose_enc"] - base.extras["pose_enc"]).abs().max() > 1e-5


def test_view_order_is_stable_for_three_views(da3):
    """With S >= 3 the package may reorder views; we force view 0 as reference, so index k is input view k."""
    g = torch.Generator().manual_seed(1)
    views = torch.rand(1, 3, 3, 28, 28, generator=g)
    pred, trace = da3.run_with_trace(views, "layers.0.hook_features")
    _, alone = da3.run_with_trace(views[:, 2:3], "layers.0.hook_features")  # layer 0 is within-view
    torch.testing.assert_close(trace["layers.0.hook_features"][:, 2], alone["layers.0.hook_features"][:, 0],
                               atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(pred.extrinsics[0, 0], torch.eye(3, 4), atol=1e-6, rtol=0)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="depth-anything/DA3-SMALL"):
        load("da3", checkpoint=tmp_path / "model.safetensors")
    torch.save({"aggregator.camera_token": torch.zeros(1)}, tmp_path / "vggt.pt")
    with pytest.raises(CheckpointError, match="not a DA3"):
        load("da3", checkpoint=tmp_path / "vggt.pt")


def test_load_checkpoint_round_trip(tmp_path, da3, views, base):
    from safetensors.torch import save_file
    sd = {"model." + k: v.clone() for k, v in da3.net.state_dict().items()}
    save_file(sd, str(tmp_path / "model.safetensors"))
    again = load("da3", checkpoint=tmp_path / "model.safetensors", preset="da3-small")
    with torch.no_grad():
        torch.testing.assert_close(again(views).extras["pose_enc"], base.extras["pose_enc"])


def test_preset_is_inferred_from_the_checkpoint_shapes(tmp_path, da3, views, base):
    from safetensors.torch import save_file

    from helpers.models.da3 import build_da3_net, infer_da3_preset

    # every preset recognised from its own keys and shapes (meta tensors: no memory)
    for preset in ("da3-base", "da3-large"):
        assert infer_da3_preset(build_da3_net(preset, device="meta").state_dict()) == preset
    save_file({k: v.clone() for k, v in da3.net.state_dict().items()}, str(tmp_path / "model.safetensors"))
    again = load("da3", checkpoint=tmp_path / "model.safetensors")  # no preset: inferred
    assert again.preset == "da3-small"
    with torch.no_grad():
        torch.testing.assert_close(again(views).extras["pose_enc"], base.extras["pose_enc"])
    with pytest.raises(CheckpointError, match="is a da3-small checkpoint, not da3-large: pass preset='da3-small'"):
        load("da3", checkpoint=tmp_path / "model.safetensors", preset="da3-large")


@pytest.mark.parametrize("block", [4, 5])  # 4: local block with qk-norm and RoPE; 5: global block
def test_traced_pattern_is_softmax_of_normed_rotated_qk(da3, views, block):
    attn = da3.net.backbone.pretrained.blocks[block].attn
    seen = {}

    def grab(module, args, kwargs):
        seen["x"], seen["pos"] = args[0], kwargs.get("pos")

    handle = attn.register_forward_pre_hook(grab, with_kwargs=True)
    try:
        name = f"net.backbone.pretrained.blocks.{block}.attn.hook_pattern"
        _, trace = da3.run_with_trace(views, name)
    finally:
        handle.remove()
    x, pos = seen["x"], seen["pos"]
    B, N, C = x.shape
    h = attn.num_heads
    with torch.no_grad():
        q, k, _ = attn.qkv(x).reshape(B, N, 3, h, C // h).permute(2, 0, 3, 1, 4)
        q, k = attn.q_norm(q), attn.k_norm(k)
        assert pos is not None and attn.rope is not None
        q, k = attn.rope(q, pos), attn.rope(k, pos)
        expected = (q @ k.transpose(-2, -1) * (C // h) ** -0.5).softmax(-1)
    torch.testing.assert_close(trace[name], expected, atol=1e-5, rtol=1e-5)
    assert not isinstance(attn.q_norm, torch.nn.Identity)  # qk-norm is on from qknorm_start = 4
