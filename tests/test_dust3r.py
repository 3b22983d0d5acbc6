"""DUSt3R against the official code's outputs (../shared/fixtures, tiny configs, deterministic weights),
the hook interface, pose recovery from pointmaps, and checkpoint loading errors."""

from __future__ import annotations

import argparse
import zlib

import cv2
import numpy as np
import pytest
import torch

from helpers.models import Knockout, Patch, load
from helpers.models import _fixture_weights as fw
from helpers.models._fixture_weights import rule_tensor
from helpers.models.dust3r import CONFIGS, DUSt3R, config_from_state_dict, load_dust3r
from helpers.models.pointmap_cameras import pixel_grid, recover_pair, recover_pair_cameras

ATOL = RTOL = 1e-5  # the fixtures README's suggested tolerance
TINY = {"linear": ("tiny_linear", "dust3r_tiny"), "dpt": ("tiny_dpt", "dust3r_tiny_dpt")}
TINY_ARGS = ("AsymmetricCroCo3DStereo(enc_embed_dim=64, enc_depth=2, enc_num_heads=4, dec_embed_dim=48, "
             "dec_depth=2, dec_num_heads=4, img_size=(64, 64), patch_size=16, pos_embed='RoPE100', "
             "head_type='linear', output_mode='pts3d', depth_mode=('exp', -inf, inf), "
             "conf_mode=('exp', 1, inf), landscape_only=False)")


# -- the fixtures' deterministic weight rule (README, "Deterministic weight rule"): the package's --------

def read_keys(shared_dir, name):
    return fw.read_keys(shared_dir / "fixtures" / f"{name}_keys.json")


_WEIGHTS: dict[str, dict[str, torch.Tensor]] = {}


def fixture_weights(shared_dir, name):
    """The rule's state dict of fixture ``name`` (generated once per session: 46 M numbers for DPT)."""
    if name not in _WEIGHTS:
        _WEIGHTS[name] = fw.state_dict_from_keys(read_keys(shared_dir, name))
    return _WEIGHTS[name]


_MODELS: dict[str, tuple] = {}


def tiny_model(shared_dir, head):
    """(model with the rule's weights from the JSON key list, npz arrays, head type), cached."""
    if head not in _MODELS:
        cfg, name = TINY[head]
        model = DUSt3R(CONFIGS[cfg]).eval()
        model.load_state_dict(fixture_weights(shared_dir, name), strict=True)
        _MODELS[head] = model, dict(np.load(shared_dir / "fixtures" / f"{name}.npz")), head
    return _MODELS[head]


@pytest.fixture(params=["linear", "dpt"])
def tiny(request, shared_dir):
    return tiny_model(shared_dir, request.param)


@pytest.fixture
def tiny_linear(shared_dir):
    """The decoder (hooks, knockouts) is the same code for both heads: the cheaper one suffices."""
    return tiny_model(shared_dir, "linear")


def views_of(d) -> torch.Tensor:
    """The fixture's [-1, 1] images as the book's (1, 2, 3, H, W) views in [0, 1]."""
    return (torch.from_numpy(np.stack([d["img1"], d["img2"]], 1)) + 1) / 2


def close(a, b, atol=ATOL):
    a = a.detach().numpy() if isinstance(a, torch.Tensor) else a
    assert a.shape == b.shape, (a.shape, b.shape)
    np.testing.assert_allclose(a, b, atol=atol, rtol=RTOL)


# -- weights and keys ----------------------------------------------------------------------------

def test_weight_rule_matches_readme(shared_dir):
    key = "enc_blocks.0.attn.qkv.weight"
    assert zlib.crc32(key.encode()) == 3959081306
    np.testing.assert_allclose(rule_tensor(key, (192, 64), "normal").ravel()[:2],
                               [-0.0032531505, -0.0150089106], rtol=1e-6)
    digests = {"dust3r_tiny": "6df65d6a1dde0d0a27fba0a0d642285b3ef966c6950e5ba98cee9bd2dfc479b1",
               "dust3r_tiny_dpt": "a687d4be55c0a8a4c942fe0a03f9fa83254a3adfe833bde1c5e8fe5ace20db68"}
    for name, digest in digests.items():
        entries, sd = read_keys(shared_dir, name), fixture_weights(shared_dir, name)
        assert fw.sha256_of(entries, sd) == digest, name


@pytest.mark.parametrize("config,name", [("tiny_linear", "dust3r_tiny"), ("tiny_dpt", "dust3r_tiny_dpt"),
                                         ("DUSt3R_ViTLarge_BaseDecoder_224_linear", "dust3r_224_linear"),
                                         ("DUSt3R_ViTLarge_BaseDecoder_512_linear", "dust3r_224_linear"),
                                         ("DUSt3R_ViTLarge_BaseDecoder_512_dpt", "dust3r_512_dpt")])
def test_state_dict_keys_and_shapes_match_official(shared_dir, config, name):
    model = load_dust3r(None, config=config, device="meta")
    ours = [(k, list(v.shape)) for k, v in model.state_dict().items()]
    assert ours == [(e["key"], e["shape"]) for e in read_keys(shared_dir, name)]
    # the layout alone gives back the architecture (head counts from the official head dim 64)
    if not config.startswith("tiny"):
        got = config_from_state_dict(model.state_dict())
        assert got.head_type == CONFIGS[config].head_type
        assert (got.enc_depth, got.dec_depth, got.enc_num_heads, got.dec_num_heads) == (24, 12, 16, 12)


def test_builtin_rule_weights_equal_the_fixture_rule(tiny, shared_dir):
    """``load("dust3r")`` without a checkpoint is the fixtures' model (aliases included)."""
    model, _, head = tiny
    cfg, name = TINY[head]
    ours = load("dust3r", config=cfg).state_dict()
    ref = fixture_weights(shared_dir, name)
    assert list(ours) == list(ref) and all(torch.equal(ours[k], ref[k]) for k in ref)


def test_strict_load_keeps_dpt_aliases(tiny):
    model, _, head = tiny
    if head == "dpt":
        for h in (model.downstream_head1, model.downstream_head2):
            for i in range(4):
                assert h.dpt.scratch.layer_rn[i].weight is getattr(h.dpt.scratch, f"layer{i + 1}_rn").weight


# -- the official outputs ------------------------------------------------------------------------

def test_matches_every_stored_output(tiny):
    model, d, head = tiny
    torch_hooks, seen = [], {}
    torch_hooks.append(model.patch_embed.register_forward_hook(lambda m, i, o: seen.update(pe=o)))
    torch_hooks.append(model.enc_norm.register_forward_hook(lambda m, i, o: seen.update(enc=o)))
    torch_hooks.append(model.dec_norm.register_forward_hook(
        lambda m, i, o: seen.setdefault("dec_norm", []).append(o)))
    names = ["layers.*.hook_features", "enc_blocks.0.attn.hook_pattern", "dec_blocks.0.attn.hook_pattern",
             "dec_blocks2.0.attn.hook_pattern", "dec_blocks.0.cross_attn.hook_pattern",
             "dec_blocks2.0.cross_attn.hook_pattern"]
    try:
        pred, trace = model.run_with_trace(views_of(d), names)
    finally:
        for h in torch_hooks:
            h.remove()

    close(seen["pe"][0], d["patch_embed_out"])
    assert (seen["pe"][1][:1].numpy() == d["pos"]).all()
    close(seen["enc"][:1], d["view1_enc"])
    close(seen["enc"][1:], d["view2_enc"])
    for i in range(model.num_layers):  # our standard hook = the official raw decoder block outputs
        feats = trace[f"layers.{i}.hook_features"]
        assert feats.shape == (1, 2, 12, 48)
        close(feats[:, 0], d[f"view1_dec_block{i}"])
        close(feats[:, 1], d[f"view2_dec_block{i}"])
    close(seen["dec_norm"][0], d["view1_dec_final_norm"])
    close(seen["dec_norm"][1], d["view2_dec_final_norm"])
    close(trace["enc_blocks.0.attn.hook_pattern"], d["enc_block0_selfattn"], atol=1e-6)
    close(trace["dec_blocks.0.attn.hook_pattern"], d["view1_dec_block0_selfattn"], atol=1e-6)
    close(trace["dec_blocks2.0.attn.hook_pattern"], d["view2_dec_block0_selfattn"], atol=1e-6)
    close(trace["dec_blocks.0.cross_attn.hook_pattern"], d["view1_dec_block0_crossattn"], atol=1e-6)
    close(trace["dec_blocks2.0.cross_attn.hook_pattern"], d["view2_dec_block0_crossattn"], atol=1e-6)
    for pr in (pred, model(views_of(d))):  # explicit (traced) and fused attention
        close(pr.extras["pts3d_1"], d["view1_pts3d"])
        close(pr.extras["pts3d_2"], d["view2_pts3d_in_other_view"])
        close(pr.extras["conf_1"], d["view1_conf"])
        close(pr.extras["conf_2"], d["view2_conf"])


# -- hooks and interventions ---------------------------------------------------------------------

def all_patterns(model):
    return [n for n in model.hook_names() if n.endswith("hook_pattern")]


def test_explicit_attention_equals_fused_and_empty_knockout_is_identity(tiny):
    model, d, _ = tiny
    with torch.no_grad():
        fused = model(views_of(d)).extras
        with model.hooks({n: (lambda x, name: None) for n in all_patterns(model)}):
            explicit = model(views_of(d)).extras
        with model.intervene(*(Knockout(n, heads=[]) for n in all_patterns(model))):
            empty = model(views_of(d)).extras
    for k in ("pts3d_1", "pts3d_2", "conf_1", "conf_2"):
        torch.testing.assert_close(explicit[k], fused[k], atol=1e-6, rtol=1e-5)
        assert torch.equal(empty[k], explicit[k])


def test_cross_attention_knockout_changes_pointmaps(tiny_linear):
    model, d, _ = tiny_linear
    sites = model.attention_sites(2, (48, 64))
    with torch.no_grad():
        base = model(views_of(d)).extras
        with model.intervene(*(Knockout(s.name) for s in sites)):
            ko = model(views_of(d)).extras
        # a patch-level knockout (view-1 patch 0 -> every view-2 patch) in layer 0, through the site
        site = sites[0]
        mask = site.token_mask(torch.zeros(12, 12, dtype=torch.bool).index_fill_(0, torch.tensor([0]), True), 0, 1)
        with model.intervene(Knockout(site.name, mask=mask)):
            ko_patch = model(views_of(d)).extras
    for k in ("pts3d_1", "pts3d_2"):
        assert (ko[k] - base[k]).abs().max() > 1e-5
    assert (ko_patch["pts3d_1"] - base["pts3d_1"]).abs().max() > 1e-7


def test_hook_names_sites_and_feature_patch(tiny_linear):
    model, d, _ = tiny_linear
    L = model.num_layers
    sites = model.attention_sites(2, (48, 64))
    assert len(sites) == 2 * L and all(s.name in model.hook_names() for s in sites)
    assert sites[0].query_views == (0,) and sites[0].key_views == (1,) and sites[0].grid == (3, 4)
    assert sites[1].name == "dec_blocks2.0.cross_attn.hook_pattern" and sites[1].covers(1, 0)
    assert model.resolve("layers.*.hook_features") == [f"layers.{i}.hook_features" for i in range(L)]
    with pytest.raises(KeyError, match="hook_camera_token"):
        model.resolve("layers.0.hook_camera_token")  # DUSt3R has no camera token
    with pytest.raises(ValueError, match="pairs"):
        model.attention_sites(3, (48, 64))
    # a replaced feature reaches the heads
    with torch.no_grad():
        base = model(views_of(d)).extras["pts3d_1"]
        with model.intervene(Patch(f"layers.{L - 1}.hook_features", torch.zeros(1, 2, 12, 48))):
            patched = model(views_of(d)).extras["pts3d_1"]
    assert (patched - base).abs().max() > 1e-4


def test_forward_prediction_contract(tiny_linear):
    model, d, _ = tiny_linear
    pred = model(views_of(d))
    assert pred.extrinsics.shape == (1, 2, 3, 4) and pred.intrinsics.shape == (1, 2, 3, 3)
    assert pred.valid.shape == (1,) and pred.valid.dtype == torch.bool and pred.image_hw == (48, 64)
    assert pred.extras["world_points"].shape == (1, 2, 48, 64, 3) and pred.extras["conf"].shape == (1, 2, 48, 64)
    # random weights: confidence ~2 < DUSt3R's threshold 3, so no camera can be recovered
    assert not pred.valid.any() and torch.isnan(pred.extrinsics).all()
    with pytest.raises(ValueError, match="pair"):
        model(torch.rand(1, 3, 3, 48, 64))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        model(views_of(d) * 2 - 1)


# -- cameras from pointmaps ----------------------------------------------------------------------

def synthetic_pair(h=48, w=64, f1=55.0, f2=75.0, seed=0):
    """Pointmaps of a random non-planar scene seen by two known cameras (world = camera 1)."""
    g = np.random.default_rng(seed)
    pix, pp = pixel_grid(h, w), np.array([(w - 1) / 2, (h - 1) / 2])
    R = cv2.Rodrigues(np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1]) * np.deg2rad(20))[0]
    t = np.array([-0.8, 0.1, 0.3])

    def pointmap(f, depth):
        return np.concatenate([(pix - pp) / f, np.ones((h, w, 1))], -1) * depth[..., None]

    X1 = pointmap(f1, g.uniform(2, 4, (h, w)))           # view 1 in its own frame
    X2_own = pointmap(f2, g.uniform(2, 4, (h, w)))       # view 2 in its own frame
    X2 = (X2_own - t) @ R                                # ... in view 1's frame: R^T (X - t)
    return X1, X2, X2_own, R, t


@pytest.mark.parametrize("own", [False, True])
def test_pose_recovery_on_synthetic_pointmaps(own):
    X1, X2, X2_own, R, t = synthetic_pair()
    conf = np.full(X1.shape[:2], 5.0)
    r = recover_pair(X1, X2, conf, conf, pts3d_2_own=X2_own if own else None)
    assert r["valid"], r["reason"]
    np.testing.assert_allclose(r["intrinsics"][:, 0, 0], [55.0, 75.0], rtol=1e-5)
    np.testing.assert_allclose(r["intrinsics"][0, :2, 2], [31.5, 23.5])
    np.testing.assert_allclose(r["extrinsics"][0], np.eye(3, 4))
    np.testing.assert_allclose(r["extrinsics"][1, :, :3], R, atol=1e-5)
    np.testing.assert_allclose(r["extrinsics"][1, :, 3], t, atol=1e-5)


def test_pose_recovery_tolerates_noise_and_outliers():
    X1, X2, _, R, t = synthetic_pair(seed=1)
    g = np.random.default_rng(2)
    X2 = X2 + g.normal(scale=0.003, size=X2.shape)
    out = g.random(X2.shape[:2]) < 0.2
    X2[out] = g.normal(size=(out.sum(), 3))             # 20 % outliers
    conf = np.full(X1.shape[:2], 5.0)
    r = recover_pair(X1, X2, conf, conf)
    assert r["valid"], r["reason"]
    assert abs(r["intrinsics"][1, 0, 0] / 75.0 - 1) < 0.03
    angle = np.degrees(np.arccos(np.clip((np.trace(r["extrinsics"][1, :, :3].T @ R) - 1) / 2, -1, 1)))
    assert angle < 1.0 and np.linalg.norm(r["extrinsics"][1, :, 3] - t) < 0.05


def test_pose_recovery_garbage_is_invalid_not_an_exception():
    X1, X2, _, _, _ = synthetic_pair()
    g = np.random.default_rng(3)
    conf = np.full(X1.shape[:2], 5.0)
    cases = {
        "noise": (g.normal(size=X1.shape), g.normal(size=X1.shape), conf, conf),
        "noise in view 2": (X1, g.normal(size=X1.shape), conf, conf),
        "low confidence": (X1, X2, conf * 0 + 2.0, conf),
        "nan": (X1 * np.nan, X2, conf, conf),
        "inf view 2": (X1, X2 * np.inf, conf, conf),
        "behind the camera": (-X1, X2, conf, conf),
        "zeros": (np.zeros_like(X1), np.zeros_like(X2), conf, conf),
    }
    for name, args in cases.items():
        r = recover_pair(*args)
        assert not r["valid"] and r["reason"], name
        assert np.isnan(r["extrinsics"]).all() and np.isnan(r["intrinsics"]).all(), name
    # batched: a good pair and a garbage pair
    good = [torch.from_numpy(a).float() for a in (X1, X2, conf, conf)]
    bad = [torch.from_numpy(a).float() for a in cases["noise"]]
    ext, K, valid = recover_pair_cameras(*(torch.stack(p) for p in zip(good, bad)))
    assert valid.tolist() == [True, False]
    assert torch.isfinite(ext[0]).all() and torch.isnan(ext[1]).all() and torch.isnan(K[1]).all()


# -- loading -------------------------------------------------------------------------------------

def test_load_official_pth_and_safetensors(shared_dir, tmp_path):
    from safetensors.torch import save_file

    sd = fixture_weights(shared_dir, "dust3r_tiny")
    d = dict(np.load(shared_dir / "fixtures" / "dust3r_tiny.npz"))
    pth = tmp_path / "DUSt3R_tiny.pth"  # the official layout: {'model': ..., 'args': Namespace(model=...)}
    torch.save({"model": sd, "args": argparse.Namespace(model=TINY_ARGS, lr=1e-4), "epoch": 3}, pth)
    st = tmp_path / "dust3r_tiny.safetensors"
    save_file({k: v.contiguous() for k, v in sd.items()}, str(st))
    for model in (load("dust3r", checkpoint=pth),                       # config from the args string
                  load("dust3r", checkpoint=st, config="tiny_linear")):  # tiny heads are not 64-wide
        assert model.cfg.enc_num_heads == 4 and model.cfg.head_type == "linear" and not model.training
        close(model(views_of(d)).extras["pts3d_2"], d["view2_pts3d_in_other_view"])


def test_load_errors_name_file_expectation_and_download(shared_dir, tmp_path):
    missing = tmp_path / "DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth"
    with pytest.raises(FileNotFoundError, match="does not exist") as err:
        load("dust3r", checkpoint=missing)
    assert str(missing) in str(err.value) and "naver/dust3r" in str(err.value)

    vggt = tmp_path / "model.pt"
    torch.save({"aggregator.camera_token": torch.zeros(1, 2, 1, 8),
                "camera_head.token_norm.weight": torch.ones(8)}, vggt)
    with pytest.raises(ValueError, match="VGGT") as err:
        load("dust3r", checkpoint=vggt)
    assert str(vggt) in str(err.value) and "DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth" in str(err.value)

    good = tmp_path / "good.pth"
    torch.save({"model": fixture_weights(shared_dir, "dust3r_tiny"),
                "args": argparse.Namespace(model=TINY_ARGS)}, good)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated") as err:
        load("dust3r", checkpoint=truncated)
    assert str(truncated) in str(err.value) and "naver/dust3r" in str(err.value)

    with pytest.raises(ValueError, match="does not match the architecture") as err:
        load("dust3r", checkpoint=good, config="tiny_dpt")  # right model family, wrong head
    assert str(good) in str(err.value)


def test_config_from_official_args_string():
    from helpers.models.dust3r import _parse_args_string

    args = _parse_args_string(
        "AsymmetricCroCo3DStereo(pos_embed='RoPE100', patch_embed_cls='ManyAR_PatchEmbed', "
        "img_size=(512, 512), head_type='dpt', output_mode='pts3d', depth_mode=('exp', -inf, inf), "
        "conf_mode=('exp', 1, inf), enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, "
        "dec_embed_dim=768, dec_depth=12, dec_num_heads=12, norm_layer=partial(nn.LayerNorm, eps=1e-6))")
    assert args["depth_mode"] == ("exp", -float("inf"), float("inf")) and args["img_size"] == (512, 512)
    assert "norm_layer" not in args  # non-literal values are skipped, never evaluated
    sd = load_dust3r(None, config="DUSt3R_ViTLarge_BaseDecoder_512_dpt", device="meta").state_dict()
    assert config_from_state_dict(sd, args) == CONFIGS["DUSt3R_ViTLarge_BaseDecoder_512_dpt"]
    with pytest.raises(NotImplementedError, match="depth_mode"):
        config_from_state_dict(sd, dict(args, depth_mode=("linear", -float("inf"), float("inf"))))


def test_forward_recovers_cameras_from_good_pointmaps(monkeypatch):
    """The wiring of forward -> recover_pair_cameras -> Prediction, with the network replaced by
    pointmaps of known cameras (random weights give no confident points)."""
    X1, X2, _, R, t = synthetic_pair()
    model = DUSt3R(CONFIGS["tiny_linear"]).eval()
    conf = torch.full((1, 48, 64), 5.0)
    monkeypatch.setattr(model, "pointmaps", lambda a, b: {
        "pts3d_1": torch.from_numpy(X1).float()[None], "pts3d_2": torch.from_numpy(X2).float()[None],
        "conf_1": conf, "conf_2": conf})
    pred = model(torch.rand(1, 2, 3, 48, 64))
    assert pred.valid.tolist() == [True]
    torch.testing.assert_close(pred.extrinsics[0, 1, :, :3], torch.from_numpy(R).float(), atol=1e-4, rtol=0)
    torch.testing.assert_close(pred.extrinsics[0, 1, :, 3], torch.from_numpy(t).float(), atol=1e-4, rtol=0)
    torch.testing.assert_close(pred.intrinsics[0, :, 0, 0], torch.tensor([55.0, 75.0]), atol=1e-3, rtol=0)
    torch.testing.assert_close(pred.extrinsics[0, 0], torch.eye(3, 4))


def test_truncated_safetensors_is_reported(shared_dir, tmp_path):
    from safetensors.torch import save_file

    st = tmp_path / "DUSt3R.safetensors"
    save_file({k: v.contiguous() for k, v in fixture_weights(shared_dir, "dust3r_tiny").items()}, str(st))
    st.write_bytes(st.read_bytes()[:1000])
    with pytest.raises(ValueError, match="truncated") as err:
        load("dust3r", checkpoint=st, config="tiny_linear")
    assert str(st) in str(err.value)
