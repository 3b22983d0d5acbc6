"""The model organism: shapes, conventions, checkpoints, its data and a training smoke test."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from helpers import geometry, scoring as ev
from helpers.models import load
from helpers.data.synthetic import stream as od
from helpers.models.pose_encoding import extri_intri_to_pose_encoding
from helpers.models.organism import (Organism, OrganismConfig, available_checkpoints, load_organism,
                                     pose_encoding_to_extri_intri, read_organism_checkpoint,
                                     read_organism_metadata, save_checkpoint)

torch.set_num_threads(1)
OVERFIT_STEPS = 700   # the median rotation error passes 1 deg near step 400: margin for CPU-dependent numerics
OVERFIT_LAYERSCALE = 1.0


def test_forward_shapes_and_conventions():
    m = Organism(OrganismConfig.tiny()).eval()
    views = torch.rand(2, 3, 3, 32, 48)
    with torch.no_grad():
        pred = m(views)
    assert pred.extrinsics.shape == (2, 3, 3, 4) and pred.intrinsics.shape == (2, 3, 3, 3)
    assert pred.image_hw == (32, 48) and pred.valid.all()
    assert pred.extras["world_points"].shape == (2, 3, 8, 12, 3)
    assert pred.extras["track_features"].shape == (2, 3, 6, 16)
    # untrained camera head: near the identity rotation, principal point at the pixel-centre image centre
    assert torch.allclose(pred.extrinsics[..., :3], torch.eye(3).expand(2, 3, 3, 3), atol=0.05)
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
    assert total <= 45 * 2 ** 20   # final + init + snapshots, fp16
    for name in shipped:
        load("organism", checkpoint=name)


def test_data_ground_truth_is_consistent():
    p = od.pair(3, config="medium", size=64)
    a, b = p.correspondences(stride=2)
    assert len(a) > 50
    assert np.median(geometry.sampson_distance(a, b, p.F, squared=False)) < 1e-3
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


def _script(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "data_scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """Eight 32-px training pairs (organism primitives) rendered by the data script."""
    out = tmp_path_factory.mktemp("organism_data") / "set"
    render = _script("render_organism_data")
    render.main(["--out", str(out), "--n", "8", "--size", "32", "--chunk", "4", "--workers", "1",
                 "--scenes-frac", "0"])
    render.main(["--out", str(out), "--n", "8", "--size", "32", "--chunk", "4", "--workers", "1",
                 "--scenes-frac", "0"])   # resumes: nothing left to render
    assert sorted(p.name for p in out.glob("chunk_*.npz")) == ["chunk_0000.npz", "chunk_0001.npz"]
    with pytest.raises(SystemExit, match="different set"):
        render.main(["--out", str(out), "--n", "9", "--size", "32", "--chunk", "4", "--workers", "1"])
    return out


def test_training_set_targets(tiny_set):
    train = _script("train_organism").load_train_set(tiny_set, patch=8)
    assert train["views"].shape == (8, 2, 32, 32, 3) and train["track"].shape == (8, 2, 16)
    assert np.allclose(train["ext"][:, 0], np.eye(4)[:3], atol=1e-5)          # view 0 is the reference
    assert set(train["config"]) <= {"stereo", "orbit"}
    stereo = train["config"] == "stereo"
    assert (train["bin"][stereo] == "stereo").all() and (train["angle"][~stereo] >= od.ORBIT_ANGLES[0] - 1).all()


def test_training_smoke(tiny_set, tmp_path):
    main = _script("train_organism").main
    out = tmp_path / "run"
    common = ["--out", str(out), "--data", str(tiny_set), "--tiny", "--batch", "2", "--val-per-config", "1",
              "--warmup", "1", "--threads", "1"]
    main(common + ["--steps", "3", "--val-every", "2", "--snapshots", "2", "--w-match", "1"])
    rows = [json.loads(line) for line in open(out / "log.jsonl")]
    assert "baseline_identity_small" in rows[0]
    assert [r["step"] for r in rows[1:]] == [1, 2, 3] and "val_rot_med" in rows[2]
    assert (out / "snapshots" / "organism_step-2.safetensors").exists()
    m = load_organism(out / "snapshots" / "organism_final.safetensors")
    assert m.cfg.dim == OrganismConfig.tiny().dim
    with pytest.raises(SystemExit, match="--resume"):
        main(common + ["--steps", "4"])
    main(common + ["--steps", "4", "--resume", "--w-match", "1"])
    rows = [json.loads(line) for line in open(out / "log.jsonl")]
    assert rows[-1]["step"] == 4
    dest = tmp_path / "weights"
    main(["--out", str(out), "--export", str(dest), "--export-snapshots", "init,step-2"])
    assert sorted(p.name for p in dest.iterdir()) == ["organism_final.safetensors", "organism_init.safetensors",
                                                     "organism_log.jsonl", "organism_step-2.safetensors"]
    assert load_organism(dest / "organism_final.safetensors").cfg.match_head
    main(["--out", str(out), "--export", str(dest), "--export-snapshots", "init", "--drop-heads", "match_head"])
    slim = load_organism(dest / "organism_final.safetensors")
    assert not slim.cfg.match_head and not hasattr(slim, "match_head")
    assert not (dest / "organism_step-2.safetensors").exists()      # earlier exports are replaced


def test_log_spaced_snapshots():
    steps = _script("train_organism").log_spaced(12000, first=50, n=10)
    assert len(steps) == 10 and steps[0] == 50 and steps[-1] == 12000
    assert all(b / a > 1.5 for a, b in zip(steps, steps[1:]))


def test_curriculum_widens_to_all_angles():
    T = _script("train_organism")
    assert T.curriculum_max_angle(0, 1000, 30.0, 0.2) == 30.0
    assert T.curriculum_max_angle(200, 1000, 30.0, 0.2) > od.ORBIT_ANGLES[1]
    data = {"angle": np.array([0.0, 20.0, 60.0, 100.0])}
    for k in T.TARGET_KEYS:
        data[k] = np.zeros((4, 1), np.float32)
    data["views"] = np.zeros((4, 2, 8, 8, 3), np.uint8)
    for step in range(20):   # only the pairs at or below the limit are drawn
        b = T.make_batch(data, step, 0, 4, 30.0)
        assert b["views"].shape == (4, 2, 3, 8, 8)


def test_image_blind_baselines():
    """The identity scores each pair's own angle; the best constant beats it where the rotations share a
    direction, and not where they circle both ways."""
    T = _script("train_organism")
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    ang = rng.uniform(10, 25, 400)
    one_way = Rotation.from_euler("y", ang[:, None], degrees=True).as_matrix()
    both_ways = Rotation.from_euler("y", (ang * rng.choice([-1, 1], 400))[:, None], degrees=True).as_matrix()
    for R, constant_wins in ((one_way, True), (both_ways, False)):
        ext = np.zeros((400, 2, 3, 4), np.float32)
        ext[:, 0, :, :3] = np.eye(3)
        ext[:, 1, :, :3] = R
        train = {"ext": ext[:300], "bin": np.array(["small"] * 300)}
        val = {"ext": torch.as_tensor(ext[300:]), "configs": ["small"] * 100}
        rows = T.baseline_rows(val, T.constant_rotations(train))
        assert abs(rows["baseline_identity_small"] - np.median(ang[300:])) < 0.5
        if constant_wins:
            assert rows["baseline_constant_small"] < 0.5 * rows["baseline_identity_small"]
        else:
            assert rows["baseline_constant_small"] > 0.8 * rows["baseline_identity_small"]


def _tiny_on_set(tiny_set, **overrides):
    """The diagnostics module, the tiny set's training targets and a seeded tiny organism (patch 8,
    match head) with ``overrides`` of its config."""
    D = _script("diagnose_organism")
    train = D.T.load_train_set(tiny_set, patch=8)
    torch.manual_seed(0)
    cfg = OrganismConfig.tiny()
    cfg.patch_size = 8
    cfg.match_head = True
    for k, v in overrides.items():
        setattr(cfg, k, v)
    return D, train, Organism(cfg)


def test_every_loss_reaches_its_head_and_the_trunk(tiny_set):
    D, train, model = _tiny_on_set(tiny_set)
    grads = D.gradient_report(model, D.fixed_pairs(train, 4), {"camera": 4.0, "points": 1.0, "track": 0.5,
                                                                "match": 1.0})
    own = {"camera": "camera_head", "points": "point_head", "track": "track_head", "match": "match_head"}
    for term, head in own.items():
        assert grads[term][head] > 0, (term, grads[term])
        assert grads[term]["aggregator"] > 0, (term, grads[term])     # every loss trains the trunk
        for other in set(own.values()) - {head}:
            assert grads[term][other] == 0


def test_overfit_a_few_pairs(tiny_set):
    """Diagnostic before any long run: the tiny organism memorises 8 fixed pairs (every loss falls and
    the median rotation error on them reaches < 1 deg)."""
    D, train, model = _tiny_on_set(tiny_set, init_values=OVERFIT_LAYERSCALE, reference_identity=True)
    rows = D.overfit(model, D.fixed_pairs(train, 8), steps=OVERFIT_STEPS, lr=2e-3, batch=8, every=50,
                     log=lambda _: None)
    assert D.check_overfit(rows) == [], (D.check_overfit(rows), rows[-1])


class _PointOracle:
    """A stand-in model whose point map is the ground truth (planted): PnP on it must recover the pose."""

    def __init__(self, samples):
        self.samples = samples
        self.i = 0

    def __call__(self, views):
        from helpers.models.hooks import Prediction

        chunk = self.samples[self.i:self.i + len(views)]
        self.i += len(views)
        tg = [od.targets(od.from_sample(s), patch=16, stride=4) for s in chunk]
        pts = torch.as_tensor(np.stack([t["points"] for t in tg]))
        K = torch.as_tensor(np.stack([s.K for s in chunk])).float()
        ext = torch.eye(4)[:3].expand(len(chunk), 2, 3, 4)
        return Prediction(ext, K, torch.ones(len(chunk), dtype=torch.bool), tuple(views.shape[-2:]),
                          {"world_points": pts})


def test_pnp_from_a_true_point_map_recovers_the_pose():
    samples = [od.pair(40 + i, config=c, size=64).to_sample() for i, c in enumerate(("small", "medium", "large"))]
    rows = ev.pnp_rows(_PointOracle(samples), samples, batch_size=2)
    assert all(r["valid"] for r in rows)
    assert max(r["rot_err"] for r in rows) < 1.0 and max(r["trans_err"] for r in rows) < 3.0
    assert max(r["sampson"] for r in rows) < 1.0


def test_identity_rows_and_median_interval():
    samples = [od.pair(50 + i, config="medium", size=48).to_sample() for i in range(3)]
    rows = ev.identity_rows(samples)
    assert all(45 <= r["rot_err"] <= 100 and not r["valid"] for r in rows)
    lo, hi = ev.median_interval(np.arange(101.0))
    assert lo < 50 < hi and hi - lo < 30
    assert np.isnan(ev.median_interval([np.nan])[0])
    summ = ev.summarize(rows)
    assert summ[0]["rot_err_med_lo"] <= summ[0]["rot_err_med"] <= summ[0]["rot_err_med_hi"]


def test_metadata_alone_is_the_checkpoints_metadata(tmp_path):
    # the emergence chapter reads each snapshot's step without loading its tensors
    torch.manual_seed(0)
    path = save_checkpoint(Organism(OrganismConfig.tiny()), tmp_path / "organism_step-5.safetensors",
                           meta={"step": 5}, half=False)
    assert read_organism_metadata(path) == read_organism_checkpoint(path)[1]
    assert json.loads(read_organism_metadata(path)["step"]) == 5
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_organism_metadata(tmp_path / "missing.safetensors")
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign), metadata={"format": "other"})
    with pytest.raises(Exception, match="not an organism checkpoint"):
        read_organism_metadata(foreign)
