"""The model organism: shapes, conventions, checkpoints, its data and a training smoke test."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from helpers import evaluation as ev
from helpers.models import load
from helpers.models import organism_data as od
from helpers.models.organism import (Organism, OrganismConfig, available_checkpoints,
                                     extri_intri_to_pose_encoding, load_organism,
                                     pose_encoding_to_extri_intri, save_checkpoint)

torch.set_num_threads(1)


def test_forward_shapes_and_conventions():
    m = Organism(OrganismConfig.tiny()).eval()
    views = torch.rand(2, 3, 3, 32, 48)
    with torch.no_grad():
        pred = m(views)
    assert pred.extrinsics.shape == (2, 3, 3, 4) and pred.intrinsics.shape == (2, 3, 3, 3)
    assert pred.image_hw == (32, 48) and pred.valid.all()
    assert pred.extras["world_points"].shape == (2, 3, 8, 12, 3)
    assert pred.extras["track_features"].shape == (2, 3, 6, 16)
    # untrained camera head: identity rotation, principal point at the pixel-centre image centre
    assert torch.allclose(pred.extrinsics[..., :3], torch.eye(3).expand(2, 3, 3, 3), atol=1e-5)
    assert torch.allclose(pred.intrinsics[0, 0, :2, 2], torch.tensor([23.5, 15.5]))
    with pytest.raises(ValueError, match="multiple of the patch size"):
        m(torch.rand(1, 2, 3, 30, 32))
    with pytest.raises(ValueError, match="at least 2 views"):
        m(torch.rand(1, 1, 3, 32, 32))


def test_pose_encoding_roundtrip():
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(5, 4, generator=g), dim=-1)
    enc = torch.cat([torch.randn(5, 3, generator=g), q, torch.rand(5, 2, generator=g) + 0.5], -1)
    ext, K = pose_encoding_to_extri_intri(enc, (60, 80))
    R = ext[:, :, :3]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand(5, 3, 3), atol=1e-5)
    back = extri_intri_to_pose_encoding(ext, K, (60, 80))
    ext2, K2 = pose_encoding_to_extri_intri(back, (60, 80))
    assert torch.allclose(ext, ext2, atol=1e-5) and torch.allclose(K, K2, atol=1e-3)


def test_checkpoint_roundtrip_and_errors(tmp_path):
    torch.manual_seed(0)
    m = Organism(OrganismConfig.tiny()).eval()
    path = save_checkpoint(m, tmp_path / "organism_step-5.safetensors", meta={"step": 5}, half=False)
    m2 = load_organism(path)
    assert m2.checkpoint_meta["step"] == 5
    v = torch.rand(1, 2, 3, 32, 32)
    with torch.no_grad():
        assert torch.allclose(m(v).extras["world_points"], m2(v).extras["world_points"])
    via_load = load("organism", path)
    assert not via_load.training
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_organism(tmp_path / "missing.safetensors")
    with pytest.raises(FileNotFoundError, match="no shipped organism snapshot named"):
        load("organism", checkpoint="step-999999")
    trunc = tmp_path / "trunc.safetensors"
    trunc.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="truncated"):
        load_organism(trunc)
    with pytest.raises(TypeError, match="pretrained=False"):
        load_organism(path, dim=8)


def test_shipped_checkpoints_load():
    shipped = available_checkpoints()
    if "final" not in shipped:
        pytest.skip("no shipped organism weights in helpers/weights/")
    m = load("organism")
    assert m.num_layers == m.cfg.depth
    total = sum(p.stat().st_size for p in shipped.values())
    assert total <= 25 * 2 ** 20
    for name in shipped:
        load("organism", checkpoint=name)


def test_data_ground_truth_is_consistent():
    p = od.pair(3, config="medium", size=64)
    a, b = p.correspondences(stride=2)
    assert len(a) > 50
    assert np.median(ev.sampson_distance(a, b, p.F)) < 1e-3
    t = od.targets(p, patch=16, stride=4)
    assert t["ext"].shape == (2, 3, 4) and np.allclose(t["ext"][0], np.eye(4)[:3], atol=1e-6)
    pm = t["points"][0][t["point_mask"][0]]
    assert abs(np.linalg.norm(pm, axis=-1).mean() - 1) < 1e-4
    assert (t["track"] >= 0).any()
    assert 40 <= p.meta["angle_deg"] <= 80


def test_fixed_pose_baseline_and_camera_rows():
    pairs = [od.pair(i, config="small", size=48) for i in range(4)]
    base = ev.FixedPoseBaseline.fit(pairs, candidates=4, points=50)
    assert np.isfinite(base.train_median_px) and base.fundamental().shape == (3, 3)
    rows = ev.fixed_pose_rows(base, pairs)
    summ = ev.summarize(rows)
    assert summ[-1]["config"] == "all" and summ[-1]["n"] == 4
    assert "fixed pose" in ev.format_table(summ)
    m = Organism(OrganismConfig.tiny()).eval()
    crow = ev.camera_rows(m, pairs, batch_size=2)
    assert all(np.isfinite(r["rot_err"]) for r in crow)


def test_training_smoke(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "data_scripts" / "train_organism.py"
    spec = importlib.util.spec_from_file_location("train_organism", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    main = mod.main

    out = tmp_path / "run"
    main(["--out", str(out), "--tiny", "--steps", "3", "--batch", "2", "--val-per-config", "1",
          "--val-every", "2", "--snapshots", "2", "--workers", "0", "--warmup", "1", "--scenes-frac", "0"])
    rows = [json.loads(line) for line in open(out / "log.jsonl")]
    assert [r["step"] for r in rows] == [1, 2, 3] and "val_rot_med" in rows[1]
    assert (out / "snapshots" / "organism_step-2.safetensors").exists()
    m = load_organism(out / "snapshots" / "organism_final.safetensors")
    assert m.cfg.dim == OrganismConfig.tiny().dim
    # resume is a no-op once finished, and continues when more steps are asked for
    main(["--out", str(out), "--tiny", "--steps", "4", "--batch", "2", "--val-per-config", "1", "--resume",
          "--workers", "0", "--warmup", "1", "--scenes-frac", "0"])
    rows = [json.loads(line) for line in open(out / "log.jsonl")]
    assert rows[-1]["step"] == 4


def test_camera_from_tracks_starts_as_identity_map():
    torch.manual_seed(0)
    cfg = OrganismConfig.tiny()
    plain = Organism(cfg).eval()
    cfg2 = OrganismConfig.tiny()
    cfg2.camera_from_tracks = True
    flow = Organism(cfg2).eval()
    missing, _ = flow.load_state_dict(plain.state_dict(), strict=False)
    assert all(k.startswith("track_flow.") for k in missing)
    assert "track_flow.hook_flow" in flow.hook_names()
    v = torch.rand(1, 3, 3, 32, 32)
    with torch.no_grad():
        assert torch.allclose(plain(v).extras["pose_enc"], flow(v).extras["pose_enc"], atol=1e-6)
        torch.nn.init.normal_(flow.track_flow.out.weight)
        torch.nn.init.normal_(flow.camera_head[-1].weight)
        _, trace = flow.run_with_trace(v, "track_flow.hook_flow")
    assert trace["track_flow.hook_flow"].shape == (1, 3, cfg.dim)
    assert trace["track_flow.hook_flow"][:, 0].abs().max() == 0   # the reference view gets nothing
