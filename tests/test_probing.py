"""Probing: the loss, batched training, controls and the feature cache, on toy problems with a known F."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch

from helpers import geometry as geo
from helpers.experiments import probing as pr
from helpers.experiments.probing import cache as pr_cache
from helpers.experiments.probing.probes import (
    STACKED_FROM, _eval_loss, _sampson_loss, _StackedLinear, _StackedSampson,
)

torch.set_num_threads(1)

H = W = 64


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(axis_angle)
    if th < 1e-12:
        return np.eye(3)
    k = axis_angle / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def toy_pairs(n: int, seed: int = 0, m: int = 64):
    """n synthetic camera pairs looking at random points: (K, T, pts1, pts2, pose params (n, 6))."""
    rng = np.random.default_rng(seed)
    K = np.array([[80.0, 0, (W - 1) / 2], [0, 80.0, (H - 1) / 2], [0, 0, 1]])
    out = []
    while len(out) < n:
        aa = rng.normal(0, 0.3, 3)
        c2 = rng.normal(0, 1, 3)
        c2 = c2 / np.linalg.norm(c2) * 0.8
        R2 = _rot(aa)
        T1 = np.hstack([np.eye(3), np.zeros((3, 1))])
        T2 = np.hstack([R2, (-R2 @ c2)[:, None]])
        X = np.stack([rng.uniform(-1.5, 1.5, 400), rng.uniform(-1.5, 1.5, 400), rng.uniform(3, 6, 400)], 1)
        p1 = geo.project(K, T1, X)
        p2 = geo.project(K, T2, X)
        ok = ((p1 >= 0) & (p1 <= W - 1)).all(1) & ((p2 >= 0) & (p2 <= W - 1)).all(1)
        if ok.sum() < m:
            continue
        out.append((K, T1, T2, p1[ok][:m].astype(np.float32), p2[ok][:m].astype(np.float32),
                    np.concatenate([aa, c2])))
    return out


def toy_featureset(n: int, seed: int = 0, layers: int = 3, noise=(0.0, 0.3, 3.0), m: int = 64) -> pr.FeatureSet:
    """Layer l encodes the ground-truth F_n (linearly mixed) plus noise of std noise[l]."""
    pairs = toy_pairs(n, seed, m)
    rng = np.random.default_rng(seed + 1)
    pts = np.zeros((n, 1, 2, m, 2), np.float32)
    valid = np.zeros((n, 1, m), bool)
    for k, (_, _, _, p1, p2, _) in enumerate(pairs):
        pts[k, 0, 0, :len(p1)], pts[k, 0, 1, :len(p2)] = p1, p2
        valid[k, 0, :len(p1)] = True
    K = np.stack([[p[0], p[0]] for p in pairs])
    T = np.stack([[p[1], p[2]] for p in pairs])
    F = np.stack([[geo.fundamental_from_cameras(p[0], p[1], p[0], p[2])] for p in pairs])
    fs = pr.FeatureSet(torch.zeros(n, layers, 2, 9), torch.as_tensor(pts), torch.as_tensor(valid),
                       torch.as_tensor(F), torch.as_tensor(K), torch.as_tensor(T),
                       torch.full((n, 2), H, dtype=torch.long), [(0, 1)])
    tg = pr.make_targets(fs)
    Fn = (tg.Nm.transpose(-1, -2).inverse() @ tg.F_px @ tg.Nm.inverse())
    Fn = Fn / Fn.flatten(1).norm(dim=1)[:, None, None]
    Fn = Fn * torch.sign(Fn[:, 1, 2])[:, None, None]       # one sign convention across pairs
    base = Fn.flatten(1)
    feats = torch.zeros(n, layers, 2, 9)
    for layer in range(layers):
        feats[:, layer, 1] = base + noise[layer] * torch.as_tensor(rng.normal(size=(n, 9)), dtype=torch.float32)
    fs.feats = feats
    return fs


def test_sampson_px_matches_geometry():
    fs = toy_featureset(4)
    tg = pr.make_targets(fs)
    Fn = torch.randn(4, 3, 3)
    mine = pr.sampson_px(Fn, tg.x1, tg.x2, tg.s)
    Fpx = tg.Nm.transpose(-1, -2) @ Fn @ tg.Nm
    ref = geo.sampson_distance(fs.pts[:, 0, 0], fs.pts[:, 0, 1], Fpx)
    w = tg.w.bool()
    assert torch.allclose(mine[w], ref[w], rtol=1e-3, atol=1e-4)
    # ground-truth F: zero error; normalised GT F from the targets reproduces it
    gt = geo.sampson_distance(fs.pts[:, 0, 0].double(), fs.pts[:, 0, 1].double(), fs.F[:, 0])
    assert gt[w].sqrt().max() < 1e-3


def test_probe_recovers_known_F_and_controls_are_worse():
    fs = toy_featureset(96, seed=0, m=16)
    tr, va, te = fs.subset(range(64)), fs.subset(range(64, 80)), fs.subset(range(80, 96))
    X = [pr.probe_inputs(f)[:1] for f in (tr, va, te)]
    T = [pr.make_targets(f) for f in (tr, va, te)]
    # the probe (same loss) reaches ~0 px when optimised to convergence
    exact = pr.train_probes(X[0], T[0], X[1], T[1], kind="linear", optimizer="lbfgs", epochs=15)
    res = pr.evaluate_probes(exact, X[2], T[2])
    assert res["median"][0] < 0.05, res["median"]          # px, on 64 px images
    # controls, fitted with the same loss, stay far above it
    Fc, _ = pr.fit_constant_F(T[0], T[1], restarts=2, steps=100)
    const = pr.evaluate_probes(pr.constant_probe(Fc), torch.zeros(1, len(te), 1), T[2])
    shuf = pr.train_probes(pr.shuffled_inputs(X[0]), T[0], pr.shuffled_inputs(X[1]), T[1], kind="linear",
                           optimizer="lbfgs", epochs=3)
    shuf = pr.evaluate_probes(shuf, X[2], T[2])
    assert const["median"][0] > 1.0 and shuf["median"][0] > 0.7 * const["median"][0]
    assert shuf["median"][0] > 20 * res["median"][0]


def test_pose_head_decodes_ground_truth_and_is_rank_two():
    fs = toy_featureset(64, seed=3, layers=1)
    tg = pr.make_targets(fs)
    enc = torch.cat([tg.R[:, :, 0], tg.R[:, :, 1], tg.t * 3.0], 1)
    Fn, ex = pr.decode_F(enc[None], "pose", tg.Kn[None])
    assert tg.w.all()
    assert pr.sampson_px(Fn, tg.x1[None], tg.x2[None], tg.s[None]).sqrt().max() < 1e-3
    assert torch.allclose(ex["R"][0], tg.R, atol=1e-5)
    # a (untrained) pose probe: rank 2 by construction; its pose errors are reported
    probe = pr.StackedProbe(1, 9, hidden=0)
    res = pr.evaluate_probes(probe, pr.probe_inputs(fs), tg, head="pose")
    assert res["sv_ratio"].max() < 1e-4
    assert res["rot_err"].shape == (1, 64) and (res["trans_err"] <= 90.0).all()
    # a perfect pose probe (identity on the encoding) has zero pose error, up to the twisted pair
    perfect = pr.StackedProbe(1, 9, hidden=0)
    with torch.no_grad():
        perfect.weights[0].copy_(torch.eye(9)[None])
        perfect.biases[0].zero_()
    fs.feats[:, 0, 1] = enc
    res = pr.evaluate_probes(perfect, pr.probe_inputs(fs), tg, head="pose")
    assert res["median"][0] < 1e-3 and res["rot_err"].max() < 0.1 and res["trans_err"].max() < 0.1


def test_batched_training_equals_per_layer():
    """A stack (here of STACKED_FROM probes: the stacked loss and layers) trains each probe as it
    trains alone (the direct loss, plain layers), to float rounding."""
    fs = toy_featureset(48, seed=1, layers=STACKED_FROM, noise=tuple(np.linspace(0.0, 3.0, STACKED_FROM)))
    tr, va = fs.subset(range(32)), fs.subset(range(32, 48))
    X, Xv = pr.probe_inputs(tr), pr.probe_inputs(va)
    T, Tv = pr.make_targets(tr), pr.make_targets(va)
    kw = dict(kind="mlp", hidden=32, epochs=3, lr=1e-3, step_size=2, batch_size=8, seed=7)
    both = pr.train_probes(X, T, Xv, Tv, **kw)
    eb = pr.evaluate_probes(both, Xv, Tv)["error"]
    for layer in range(X.shape[0]):
        one = pr.train_probes(X[layer:layer + 1], T, Xv[layer:layer + 1], Tv, **kw)
        e1 = pr.evaluate_probes(one, Xv[layer:layer + 1], Tv)["error"][0]
        assert torch.allclose(eb[layer], e1, rtol=1e-3, atol=1e-4)
        assert int(both.best_epoch[layer]) == int(one.best_epoch[0])
        assert torch.allclose(both.history["val"][:, layer], one.history["val"][:, 0], rtol=1e-3)


def test_stacked_sampson_loss_equals_the_direct_one_with_its_gradient():
    """The stacked loss (matrix products over the stack, written-out backward) is sampson_px's."""
    g = torch.Generator().manual_seed(0)
    tg = pr.make_targets(toy_featureset(6, seed=6, m=16))
    tg.w[0, 5:] = 0                                                   # padding is left out
    G = STACKED_FROM + 1
    for head in ("F", "pose"):
        out = torch.randn(G, len(tg), 9, generator=g)
        Kn = tg.Kn[None].expand(G, *tg.Kn.shape) if head == "pose" else None
        losses, grads = [], []
        for stacked in (False, True):
            o = out.clone().requires_grad_()
            loss = _sampson_loss(pr.decode_F(o, head, Kn)[0], tg, stacked)
            loss.sum().backward()
            losses.append(loss.detach())
            grads.append(o.grad)
        assert losses[1].shape == (G, len(tg))
        assert torch.allclose(losses[0], losses[1], rtol=1e-4, atol=1e-6)
        assert torch.allclose(grads[0], grads[1], rtol=1e-3, atol=1e-5 * grads[0].abs().max())
    # the written-out backward against finite differences (float64, few points)
    x1, x2 = tg.x1[:3, :5].double(), tg.x2[:3, :5].double()
    w, s = tg.w[:3, :5].double(), tg.s[:3].double()
    Fn = torch.randn(2, 3, 3, 3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda F: _StackedSampson.apply(F, x1, x2, w, s, 1e-12), (Fn,))


def test_stacked_linear_equals_baddbmm_with_its_gradient():
    """The narrow-output layout of _StackedLinear computes x W + b and its gradients (wide and narrow)."""
    g = torch.Generator().manual_seed(3)
    for out in (9, 40):
        x = torch.randn(5, 7, 12, generator=g, dtype=torch.float64, requires_grad=True)
        W = torch.randn(5, 12, out, generator=g, dtype=torch.float64, requires_grad=True)
        b = torch.randn(5, 1, out, generator=g, dtype=torch.float64, requires_grad=True)
        y = _StackedLinear.apply(x, W, b)
        assert torch.allclose(y, torch.baddbmm(b, x, W))
        assert torch.autograd.gradcheck(lambda *a: _StackedLinear.apply(*a), (x, W, b))


def test_early_stopping_keeps_best_validation_epoch():
    fs = toy_featureset(48, seed=2)
    tr, va = fs.subset(range(32)), fs.subset(range(32, 48))
    X, Xv = pr.probe_inputs(tr), pr.probe_inputs(va)
    T, Tv = pr.make_targets(tr), pr.make_targets(va)
    t = pr.train_probes(X, T, Xv, Tv, kind="linear", epochs=4, lr=1e-2, batch_size=8)
    best = t.history["val"].min(0).values
    sq = _eval_loss(t.probe, Xv, Tv, "F")
    assert torch.allclose(sq, best, rtol=1e-4)
    assert torch.equal(t.best_epoch, t.history["val"].argmin(0))


def test_transition_layer():
    assert pr.transition_layer([9.0, 8.5, 3.0, 2.5]) == 2
    assert pr.transition_layer([5.0]) == 0


# ------------------------------------------------------------------------------- feature cache
class _ToyModel(torch.nn.Module):
    """A stand-in HookedModel: 'camera token' of layer i = mean colour of each view times (i+1)."""

    num_layers = 2

    def hook_names(self):
        return [f"layers.{i}.hook_camera_token" for i in range(2)]

    def run_with_trace(self, views, names, reduce=None):
        from helpers.models.hooks import Trace
        tr = Trace()
        base = views.mean((-1, -2))                        # (B, S, 3)
        for i in range(2):
            tr[f"layers.{i}.hook_camera_token"] = reduce(base * (i + 1), "")
        return None, tr


def _toy_samples(n: int):
    out = []
    for k, (K, T1, T2, p1, p2, _) in enumerate(toy_pairs(n, seed=4)):
        img = np.full((2, H, W, 3), k % 255, np.uint8)
        out.append(types.SimpleNamespace(images=img, K=np.stack([K, K]), extrinsics=np.stack([T1, T2]),
                                         pts1=p1, pts2=p2, meta={"id": k}))
    return out


def test_cache_shards_partition_and_resume(tmp_path, monkeypatch):
    samples = _toy_samples(10)
    model = _ToyModel()
    for i in range(3):
        pr.cache_features(model, samples, "auto", tmp_path, shard=f"{i}/3", chunk_size=2,
                          num_points=16, progress=False)
    chunks = [set(pr.shard_chunks(10, 2, (i, 3))) for i in range(3)]
    assert set().union(*chunks) == set(range(5)) and sum(map(len, chunks)) == 5
    fs = pr.load_features(tmp_path)
    assert fs.feats.shape == (10, 2, 2, 3) and fs.pts.shape == (10, 1, 2, 16, 2)
    assert [m["id"] for m in fs.meta] == list(range(10))
    assert torch.allclose(fs.feats[:, 1], 2 * fs.feats[:, 0])
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["format"] == pr.FORMAT and meta["hook"] == "camera_token"

    # interruption: delete one chunk, corrupt another; a re-run recomputes only those
    (tmp_path / "chunk-00003.npz").unlink()
    (tmp_path / "chunk-00001.npz").write_bytes(b"truncated")
    with pytest.raises(FileNotFoundError):
        pr.load_features(tmp_path)
    calls = []
    orig = pr_cache.extract_layer_features
    monkeypatch.setattr(pr_cache, "extract_layer_features", lambda m, v, h: calls.append(len(v)) or orig(m, v, h))
    pr.cache_features(model, samples, "auto", tmp_path, chunk_size=2, num_points=16, progress=False)
    assert sum(calls) == 4
    fs2 = pr.load_features(tmp_path)
    assert torch.equal(fs2.feats, fs.feats) and torch.equal(fs2.pts, fs.pts)
    # interrupted before meta.json was written: a re-run with nothing left to compute rebuilds it
    (tmp_path / "meta.json").unlink()
    pr.cache_features(model, samples, "auto", tmp_path, chunk_size=2, num_points=16, progress=False)
    assert pr.load_features(tmp_path).pairs == [(0, 1)]
    # another configuration in the same directory is refused
    with pytest.raises(ValueError, match="different feature cache"):
        pr.cache_features(model, samples, "auto", tmp_path, chunk_size=2, num_points=32, progress=False)
    # and so is a shard computed with other weights
    other = _ToyModel()
    other.w = torch.nn.Parameter(torch.ones(1))
    with pytest.raises(ValueError, match="weights"):
        pr.cache_features(other, samples, "auto", tmp_path, chunk_size=2, num_points=16, progress=False)


def test_correspondences_from_depth_lie_on_epipolar_lines():
    K, T1, T2, _, _, _ = toy_pairs(1, seed=5)[0]
    depth = np.full((H, W), 4.0, np.float32)               # a fronto-parallel plane at z = 4
    d2 = np.full((H, W), np.inf, np.float32)
    p1, p2 = pr.correspondences_from_depth(depth, K, T1, d2, K, T2)
    assert len(p1) == 0                                    # nothing visible in view 2's depth
    # view 2's depth of the same plane
    ys, xs = np.mgrid[0:H, 0:W]
    ray = np.linalg.inv(K) @ np.stack([xs.ravel(), ys.ravel(), np.ones(H * W)])
    R2, t2 = T2[:, :3], T2[:, 3]
    c2 = -R2.T @ t2
    dirs = R2.T @ ray
    lam = (4.0 - c2[2]) / dirs[2]
    d2 = (R2 @ (c2[:, None] + dirs * lam) + t2[:, None])[2].reshape(H, W).astype(np.float32)
    p1, p2 = pr.correspondences_from_depth(depth, K, T1, d2, K, T2)
    assert len(p1) > 100
    F = geo.fundamental_from_cameras(K, T1, K, T2)
    assert np.sqrt(geo.sampson_distance(p1.astype(np.float64), p2.astype(np.float64), F)).max() < 1e-2


def test_reinitialize_changes_weights_not_architecture():
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.LayerNorm(4))
    with torch.no_grad():
        net[0].weight.fill_(3.0)
    r = pr.reinitialize(net, seed=0)
    assert r[0].weight.shape == net[0].weight.shape and not torch.equal(r[0].weight, net[0].weight)
    assert net[0].weight.eq(3.0).all()


def test_run_probes_returns_every_variant_and_control():
    fs = toy_featureset(40, seed=6, m=16)
    tr, va, te = fs.subset(range(24)), fs.subset(range(24, 32)), fs.subset(range(32, 40))
    res = pr.run_probes(tr, va, te, epochs=1, batch_size=8, hidden=16, random_weights=(tr, va, te))
    assert {"mlp", "linear", "mlp_1epoch", "shuffled", "random_weights", "pose", "constant",
            "constant_pose"} <= set(res)
    assert res["mlp"]["median"].shape == (3,) and res["random_weights"]["error"].shape == (3, 8)
    assert res["constant"]["median"].shape == (1,) and "rot_err" in res["pose"]
    # probes start at the best constant F: after one epoch at lr 1e-4 they are still close to it
    assert torch.allclose(res["mlp_1epoch"]["median"], res["constant"]["median"].expand(3), rtol=0.2)


@pytest.mark.parametrize("name,kind", [("organism", "camera_token"), ("dust3r", "features")])
def test_cache_features_of_real_hooked_models(tmp_path, name, kind):
    from dataclasses import asdict

    from helpers.models import load
    from helpers.models.organism import OrganismConfig

    model = (load("organism", None, pretrained=False, **asdict(OrganismConfig.tiny())) if name == "organism"
             else load("dust3r"))
    samples = _toy_samples(3)
    pr.cache_features(model, samples, "auto", tmp_path, chunk_size=2, batch_size=2, num_points=8, progress=False)
    fs = pr.load_features(tmp_path)
    assert fs.hook == kind and fs.feats.shape[:3] == (3, model.num_layers, 2)
    X = pr.probe_inputs(fs)
    width = fs.feats.shape[-1] * (1 if kind == "camera_token" else 2)   # DUSt3R: both views concatenated
    assert X.shape == (model.num_layers, 3, width) and torch.isfinite(X).all()


def test_claim_inputs_stacks_seeds_and_names_what_is_missing():
    L, N = 3, 5
    g = torch.Generator().manual_seed(0)

    def run(seed):
        res = lambda: {"error": torch.rand(L, N, generator=g), "sv_ratio": torch.rand(L, N, generator=g),  # noqa: E731
                       "val_loss": torch.tensor([3.0, 1.0 + seed, 2.0])}
        return {"mlp": res(), "linear": res(), "mlp_1epoch": res(), "constant": {"error": torch.rand(1, N, generator=g)}}

    runs = [run(0), run(5)]
    got = pr.claim_inputs(runs)
    assert got["mlp"].shape == (2, L, N) and got["constant"].shape == (N,)
    assert got["best"]["mlp"] == [1, 2] and "random_weights" not in got
    assert np.array_equal(got["mlp"][1], runs[1]["mlp"]["error"].numpy())
    with pytest.raises(ValueError, match="mlp_1epoch"):
        pr.claim_inputs([{k: v for k, v in runs[0].items() if k != "mlp_1epoch"}])
    with pytest.raises(ValueError, match="at least one"):
        pr.claim_inputs([])
