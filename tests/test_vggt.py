"""VGGT: fixture equivalence with the official code, full-size keys, hooks, interventions, loading."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from helpers.models import Knockout, Patch, load
from helpers.models import _fixture_weights as fw
from helpers.models.checkpoints import CheckpointError
from helpers.models.pose_encoding import (extri_intri_to_pose_encoding, mat_to_quat, pose_encoding_to_extri_intri,
                                          quat_to_mat)
from helpers.models.vggt import HEAD_PREFIXES, PRESETS, VGGT, load_vggt

ATOL = RTOL = 1e-5  # the fixtures README's suggested tolerances


def close(ours: torch.Tensor, ref: np.ndarray, atol: float = ATOL, rtol: float = RTOL) -> None:
    ref_t = torch.from_numpy(np.asarray(ref))
    assert ours.shape == ref_t.shape, (ours.shape, ref_t.shape)
    assert torch.equal(torch.isinf(ours), torch.isinf(ref_t)), "inf positions differ"
    finite = torch.isfinite(ref_t)
    torch.testing.assert_close(ours[finite], ref_t[finite], atol=atol, rtol=rtol)


@pytest.fixture(scope="module")
def fixture(shared_dir):
    fx = dict(np.load(shared_dir / "fixtures" / "vggt_tiny.npz"))
    entries = fw.read_keys(shared_dir / "fixtures" / "vggt_tiny_keys.json")
    return fx, entries


@pytest.fixture(scope="module")
def tiny_sd(fixture):
    return fw.state_dict_from_keys(fixture[1])


@pytest.fixture(scope="module")
def tiny(tiny_sd):
    model = VGGT(PRESETS["tiny"])
    model.load_state_dict(tiny_sd, strict=True)
    return model.eval()


@pytest.fixture(scope="module")
def tiny_pt(tiny_sd, tmp_path_factory):
    """The tiny fixture weights saved as a .pt file, once."""
    path = tmp_path_factory.mktemp("vggt") / "tiny.pt"
    torch.save(tiny_sd, path)
    return path


@pytest.fixture(scope="module")
def images(fixture):
    return torch.from_numpy(fixture[0]["images"])


@pytest.fixture(scope="module")
def reference_run(tiny, images):
    """One traced forward pass shared by the equivalence tests."""
    names = ["aggregator.frame_blocks.0.attn.hook_pattern", "aggregator.global_blocks.*.attn.hook_pattern",
             "layers.*.hook_camera_token"]
    pred, trace = tiny.run_with_trace(images, names)
    with torch.no_grad():
        outputs, ps = tiny.aggregator(images)
    return pred, trace, outputs, ps


# ------------------------------------------------------------------ weight rule

def test_weight_rule_seeds_and_first_values():
    w = fw.rule_tensor("aggregator.camera_token", (1, 2, 1, 384))
    np.testing.assert_allclose(w.ravel()[:3], [-0.0072719059, -0.0000920995, 0.0069450759], atol=1e-9)
    w = fw.rule_tensor("aggregator.frame_blocks.0.norm1.weight", (384,), "one_plus_normal")
    np.testing.assert_allclose(w[:3], [1.0102423, 1.0072161, 1.0105627], atol=1e-7)


def test_weight_rule_digest_and_rules_from_modules(fixture, tiny_sd):
    _, entries = fixture
    sd = tiny_sd
    assert fw.sha256_of(entries, sd) == "5c47bc13451717be756558a2c4322a374a02e71817a0527ed0c51324a6893c17"
    model = VGGT(PRESETS["tiny"])
    assert [(k, list(v.shape)) for k, v in model.state_dict().items()] == [(e["key"], e["shape"]) for e in entries]
    assert [fw.rule_of(model, e["key"], e["shape"]) for e in entries] == [e["rule"] for e in entries]


def test_full_size_keys_match_official_minus_unimplemented_heads(shared_dir):
    official = fw.read_keys(shared_dir / "fixtures" / "vggt_1b_keys.json")
    with torch.device("meta"):
        model = VGGT(PRESETS["1b"])
    ours = [(k, list(v.shape)) for k, v in model.state_dict().items()]
    expected = [(e["key"], e["shape"]) for e in official if not e["key"].startswith(HEAD_PREFIXES)]
    assert ours == expected
    assert len(ours) == 1279
    assert sum(int(np.prod(s)) for _, s in ours) == 1_125_286_930


def test_full_size_keys_with_dense_heads_match_official_minus_track_head(shared_dir):
    official = fw.read_keys(shared_dir / "fixtures" / "vggt_1b_keys.json")
    with torch.device("meta"):
        model = VGGT(replace(PRESETS["1b"], dense_heads=True))
    ours = [(k, list(v.shape)) for k, v in model.state_dict().items()]
    assert ours == [(e["key"], e["shape"]) for e in official if not e["key"].startswith("track_head.")]
    assert [fw.rule_of(model, k, s) for k, s in ours] == [e["rule"] for e in official
                                                          if not e["key"].startswith("track_head.")]


SMALL_DPT = dict(dense_heads=True, dense_layers=(0, 1, 1, 1), dense_features=16, dense_out_channels=(8, 16, 32, 32))


def test_dense_heads_run_and_load_strictly(tmp_path, images, tiny_sd):
    model = VGGT(replace(PRESETS["tiny"], **SMALL_DPT)).eval()
    dense = {k: torch.from_numpy(fw.rule_tensor(k, v.shape, fw.rule_of(model, k, v.shape)))
             for k, v in model.state_dict().items() if k.startswith(("depth_head.", "point_head."))}
    model.load_state_dict({**tiny_sd, **dense}, strict=True)
    with torch.no_grad():
        pred = model(images)
    assert pred.extras["depth"].shape == (1, 2, 56, 70) and pred.extras["world_points"].shape == (1, 2, 56, 70, 3)
    assert (pred.extras["depth"] > 0).all() and (pred.extras["depth_conf"] > 1).all()
    torch.save({**tiny_sd, **dense, "track_head.x": torch.zeros(1)}, tmp_path / "dense.pt")
    again = load_vggt(tmp_path / "dense.pt", preset="tiny", **SMALL_DPT)
    assert again.ignored_keys == ["track_head.x"]
    with torch.no_grad():
        torch.testing.assert_close(again(images).extras["depth"], pred.extras["depth"])


def test_checkpoint_dense_keys_are_ignored_without_dense_heads(tmp_path, tiny_sd):
    extra = {"point_head.norm.weight": torch.ones(768), "depth_head.norm.weight": torch.ones(768)}
    torch.save({**tiny_sd, **extra}, tmp_path / "model.pt")
    model = load_vggt(tmp_path / "model.pt", preset="tiny")
    assert sorted(model.ignored_keys) == sorted(extra)


# ------------------------------------------------------------------ equivalence with the official outputs

def test_dinov2_and_interpolated_pos_embed(tiny, fixture, images):
    fx, _ = fixture
    agg = tiny.aggregator
    with torch.no_grad():
        x = ((images - agg._resnet_mean) / agg._resnet_std).reshape(2, 3, 56, 70)
        out = agg.patch_embed(x)
        close(agg.patch_embed.interpolate_pos_encoding(4, 5), fx["dino_pos_embed_interp"])
    close(out["x_norm_patchtokens"], fx["dino_x_norm_patchtokens"])
    close(out["x_norm_clstoken"], fx["dino_x_norm_clstoken"])
    close(out["x_norm_regtokens"], fx["dino_x_norm_regtokens"])


def test_aggregator_layer_outputs(reference_run, fixture):
    fx, _ = fixture
    _, trace, outputs, ps = reference_run
    assert ps == int(fx["patch_start_idx"]) == 5
    for i in range(2):
        close(outputs[i], fx[f"agg_out_{i}"])
        # the standard hook sees the camera token of the concatenated output
        close(trace[f"layers.{i}.hook_camera_token"], fx[f"agg_out_{i}"][:, :, 0])


def test_attention_probabilities_through_our_hooks(reference_run, fixture):
    fx, _ = fixture
    _, trace, _, _ = reference_run
    close(trace["aggregator.frame_blocks.0.attn.hook_pattern"], fx["attn_frame_block0"])
    close(trace["aggregator.global_blocks.0.attn.hook_pattern"], fx["attn_global_block0"])
    close(trace["aggregator.global_blocks.1.attn.hook_pattern"], fx["attn_global_block1"])
    torch.testing.assert_close(trace["aggregator.global_blocks.0.attn.hook_pattern"].sum(-1),
                               torch.ones(1, 6, 50), atol=1e-5, rtol=0)


def test_pose_encodings_and_cameras(tiny, reference_run, fixture, images):
    fx, _ = fixture
    pred, _, outputs, _ = reference_run
    for i in range(4):
        close(pred.extras["pose_enc_iters"][i], fx[f"pose_enc_iter{i}"])
    E, K = pose_encoding_to_extri_intri(pred.extras["pose_enc"], (56, 70))
    close(E, fx["extrinsics"])
    close(K, fx["intrinsics"])  # contains +inf (the fixture's degenerate FoV): isinf mask + rtol
    close(pred.extras["extrinsics_vggt"], fx["extrinsics"])
    # the book's conventions: pixel-centre principal point, world = view 0's camera
    assert pred.intrinsics[0, 0, 0, 2].item() == pytest.approx(34.5)
    assert pred.intrinsics[0, 0, 1, 2].item() == pytest.approx(27.5)
    torch.testing.assert_close(pred.extrinsics[0, 0], torch.eye(3, 4), atol=1e-6, rtol=0)
    assert not pred.valid.item()  # infinite focal lengths -> invalid, as the study counts them
    assert pred.image_hw == (56, 70)


def test_synthetic_pose_encoding_conversions(fixture):
    fx, _ = fixture
    enc = torch.from_numpy(fx["synth_pose_enc"])
    E, K = pose_encoding_to_extri_intri(enc, (56, 70))
    close(E, fx["synth_extrinsics"])
    close(K, fx["synth_intrinsics"])
    back = extri_intri_to_pose_encoding(torch.from_numpy(fx["synth_extrinsics"]),
                                        torch.from_numpy(fx["synth_intrinsics"]), (56, 70))
    close(back, fx["synth_pose_enc_roundtrip"])
    q = enc[..., 3:7] / enc[..., 3:7].norm(dim=-1, keepdim=True)
    q = torch.where(q[..., 3:] < 0, -q, q)
    torch.testing.assert_close(back[..., 3:7], q, atol=1e-6, rtol=0)
    torch.testing.assert_close(back[..., :3], enc[..., :3])
    torch.testing.assert_close(back[..., 7:], enc[..., 7:], atol=1e-6, rtol=0)


def test_quaternion_round_trip_all_branches():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(256, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, 3:] < 0, -q, q)
    R = quat_to_mat(q)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(256, 3, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(mat_to_quat(R), q, atol=1e-5, rtol=0)


# ------------------------------------------------------------------ hooks and interventions

def test_hook_names_and_sites(tiny):
    names = tiny.hook_names()
    for i in range(2):
        assert f"layers.{i}.hook_camera_token" in names and f"layers.{i}.hook_features" in names
        assert f"aggregator.global_blocks.{i}.attn.hook_pattern" in names
        assert f"aggregator.frame_blocks.{i}.attn.hook_pattern" in names
    assert "camera_head.trunk.0.attn.hook_pattern" in names
    sites = tiny.attention_sites(2, (56, 70))
    assert [s.name for s in sites] == [f"aggregator.global_blocks.{i}.attn.hook_pattern" for i in range(2)]
    s = sites[1]
    assert (s.tokens_per_view, s.patch_start, s.grid, s.layer) == (25, 5, (4, 5), 1)
    assert s.patch_tokens("key", 1) == slice(30, 50)


def test_feature_hook_shapes(tiny, images):
    _, trace = tiny.run_with_trace(images, ["layers.1.hook_features", "layers.1.hook_camera_token"])
    assert trace["layers.1.hook_features"].shape == (1, 2, 20, 768)
    assert trace["layers.1.hook_camera_token"].shape == (1, 2, 768)


def test_explicit_attention_equals_fused(tiny, images):
    with torch.no_grad():
        fused = tiny(images).extras["pose_enc"]
        outputs_fused, _ = tiny.aggregator(images)
    every = {"*.attn.hook_pattern": lambda x, name: None}  # forces the explicit path everywhere
    with tiny.hooks(every), torch.no_grad():
        explicit = tiny(images).extras["pose_enc"]
        outputs_explicit, _ = tiny.aggregator(images)
    torch.testing.assert_close(explicit, fused, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(outputs_explicit[-1], outputs_fused[-1], atol=1e-5, rtol=1e-5)


def test_empty_knockout_and_tracing_change_nothing(tiny, images):
    with torch.no_grad():
        base = tiny(images).extras["pose_enc"]
        with tiny.intervene(Knockout("aggregator.global_blocks.0.attn.hook_pattern", heads=[])):
            empty = tiny(images).extras["pose_enc"]
    torch.testing.assert_close(empty, base, atol=1e-5, rtol=1e-5)
    traced, _ = tiny.run_with_trace(images, ["layers.*.hook_camera_token", "*.attn.hook_pattern"])
    torch.testing.assert_close(traced.extras["pose_enc"], base, atol=1e-5, rtol=1e-5)


def test_knockout_of_global_heads_changes_pose(tiny, images):
    with torch.no_grad():
        base = tiny(images).extras["pose_enc"]
        edits = [Knockout(f"aggregator.global_blocks.{i}.attn.hook_pattern", heads=[0, 1, 2]) for i in range(2)]
        with tiny.intervene(*edits):
            knocked = tiny(images).extras["pose_enc"]
    assert (knocked - base).abs().max() > 1e-4


def test_knockout_with_patch_mask(tiny, images):
    site = tiny.attention_sites(2, (56, 70))[0]
    mask = site.token_mask(torch.ones(20, 20, dtype=torch.bool), 0, 1)  # view-0 patches -> view-1 patches
    with torch.no_grad():
        base = tiny(images).extras["pose_enc"]
        with tiny.intervene(Knockout(site.name, heads=None, mask=mask)):
            _, trace = tiny.run_with_trace(images, site.name)
            knocked = tiny(images).extras["pose_enc"]
    block = site.patch_block(trace[site.name], 0, 1)
    assert block.abs().max() == 0  # the trace records after the knockout (added later)
    assert (knocked - base).abs().max() > 0


def test_patching_camera_token_propagates(tiny, images):
    with torch.no_grad():
        base = tiny(images).extras["pose_enc"]
        _, trace = tiny.run_with_trace(images, "layers.0.hook_camera_token")
        clean = trace["layers.0.hook_camera_token"]
        with tiny.intervene(Patch("layers.0.hook_camera_token", clean)):
            same = tiny(images).extras["pose_enc"]
        with tiny.intervene(Patch("layers.0.hook_camera_token", torch.zeros_like(clean))):
            changed = tiny(images).extras["pose_enc"]
    torch.testing.assert_close(same, base, atol=1e-5, rtol=1e-5)
    assert (changed - base).abs().max() > 1e-4


def test_run_with_trace_reducer_keeps_only_the_result(tiny, images):
    sites = tiny.attention_sites(2, (56, 70))

    def argmax_other_view(pattern, name):
        site = next(s for s in sites if s.name == name)
        return site.patch_block(pattern, 0, 1).argmax(-1)  # (B, heads, P)

    _, trace = tiny.run_with_trace(images, "aggregator.global_blocks.*.attn.hook_pattern", reduce=argmax_other_view)
    assert sorted(trace) == [s.name for s in sites]
    stacked = trace.stack("aggregator.global_blocks.*.attn.hook_pattern")
    assert stacked.shape == (2, 1, 6, 20) and stacked.dtype == torch.int64
    assert int(stacked.max()) < 20


# ------------------------------------------------------------------ loading

def test_load_without_checkpoint_is_the_rule_model(images):
    model = load("vggt")
    assert isinstance(model, VGGT) and not model.training
    assert model.config == PRESETS["tiny"]
    assert torch.equal(model.aggregator.camera_token.detach(),
                       torch.from_numpy(fw.rule_tensor("aggregator.camera_token", (1, 2, 1, 384))))


def test_load_checkpoint_pt_and_safetensors(tmp_path, tiny_sd, images):
    sd = tiny_sd
    extra = {"depth_head.projects.0.weight": torch.zeros(2, 2)}
    torch.save({**sd, **extra}, tmp_path / "model.pt")
    model = load("vggt", checkpoint=tmp_path / "model.pt", preset="tiny")
    assert model.ignored_keys == ["depth_head.projects.0.weight"]
    from safetensors.torch import save_file
    save_file(sd, str(tmp_path / "model.safetensors"))
    model2 = load("vggt", checkpoint=tmp_path / "model.safetensors", preset="tiny")
    with torch.no_grad():
        torch.testing.assert_close(model(images).extras["pose_enc"], model2(images).extras["pose_enc"])
    torch.testing.assert_close(model.aggregator._resnet_std.flatten(), torch.tensor([0.229, 0.224, 0.225]))


def test_missing_checkpoint_names_file_and_download(tmp_path):
    path = tmp_path / "nowhere" / "model.pt"
    with pytest.raises(FileNotFoundError) as err:
        load("vggt", checkpoint=path)
    msg = str(err.value)
    assert str(path) in msg and "facebook/VGGT-1B" in msg and "model.pt" in msg


def test_wrong_model_checkpoint(tmp_path, shared_dir):
    dust3r = fw.read_keys(shared_dir / "fixtures" / "dust3r_tiny_keys.json")
    torch.save({e["key"]: torch.zeros(e["shape"]) for e in dust3r}, tmp_path / "dust3r.pth")
    with pytest.raises(CheckpointError) as err:
        load("vggt", checkpoint=tmp_path / "dust3r.pth", preset="tiny")
    msg = str(err.value)
    assert "dust3r.pth" in msg and "not a VGGT checkpoint" in msg and "aggregator.camera_token" in msg
    assert "facebook/VGGT-1B" in msg


def test_wrong_shapes_checkpoint(tiny_pt):
    with pytest.raises(CheckpointError, match="wrong shapes"):
        load_vggt(tiny_pt, preset="tiny", embed_dim=192, num_heads=3)


def test_truncated_checkpoint(tmp_path, tiny_pt):
    data = tiny_pt.read_bytes()
    (tmp_path / "model.pt").write_bytes(data[: len(data) // 3])
    (tmp_path / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\":")
    for name in ("model.pt", "model.safetensors"):
        with pytest.raises(CheckpointError) as err:
            load("vggt", checkpoint=tmp_path / name, preset="tiny")
        msg = str(err.value)
        assert name in msg and "truncated" in msg and "facebook/VGGT-1B" in msg
