"""Probes that read the trifocal tensor (:mod:`helpers.geometry.trifocal`) out of three views' camera tokens.

Probes (the study's future work)
--------------------------------
A probe reads all three views' camera tokens of one layer concatenated (``(L, N, 3C)``) and outputs
27 numbers, read as the tensor ``T_n`` in the same normalised image coordinates as
:mod:`helpers.experiments.probing` (``x_n = N x``, ``N`` from :func:`helpers.experiments.probing.make_targets`; ``T_n`` is
``T_px`` transformed by :func:`transform_trifocal`). The loss is in **pixels**: the point-point-point
transfer error ``|x''_transferred - x''|`` of ground-truth triple correspondences, under a pseudo-Huber
penalty with scale ``ROBUST`` times the image size and clamped at the image size (a bad tensor sends
some points to infinity).
A triplet's reported error is the mean over its correspondences of the transfer error capped at the
image size (a point sent off the image counts as lost, not as infinitely wrong). Training reuses
:class:`helpers.experiments.probing.StackedProbe` (all layers at once) and chapter 4's recipe (Adam, StepLR, early
stopping on validation, start at the best constant output, scale gauge): :func:`train_trifocal_probes`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from helpers import geometry as geo
from helpers.geometry.trifocal import (
    TRIFOCAL_PAIRS, dehomogenize, fundamentals_from_trifocal, normalize_trifocal, perpendicular_lines,
    transform_trifocal, trifocal_consistency, trifocal_from_cameras,
)
from helpers.experiments import probing as P
from helpers import stats
from helpers.claims import Claim, Evidence, Exceeds, Near, decide
from helpers.verdicts import drop_at

ROBUST = 0.05          # pseudo-Huber scale of the training loss, as a fraction of max(H, W) (4.8 px at 96 px)
PAIRS = TRIFOCAL_PAIRS  # the three view pairs (i, j) of a triplet

__all__ = ["ROBUST", "PAIRS", "triplet_correspondences", "triplet_points", "TripletTargets", "make_triplet_targets", "train_trifocal_probes", "evaluate_trifocal_probes", "fit_constant_T", "constant_tensor_probe", "layer_bands", "trifocal_claims"]


# ============================================================================ triplet correspondences
def triplet_correspondences(sample: Any, rel_tol: float = 0.01) -> np.ndarray:
    """Pixels of view 0 that see a surface visible in views 1 and 2, with their matches: ``(3, N, 2)``
    float32 (depth-checked by :func:`helpers.experiments.probing.correspondences_from_depth`, view 0 pixel centres)."""
    d, K, T = (np.asarray(getattr(sample, k)) for k in ("depth", "K", "extrinsics"))
    if len(K) != 3:
        raise ValueError(f"a triplet has 3 views; this sample has {len(K)}")
    a0, a1 = P.correspondences_from_depth(d[0], K[0], T[0], d[1], K[1], T[1], rel_tol)
    b0, b2 = P.correspondences_from_depth(d[0], K[0], T[0], d[2], K[2], T[2], rel_tol)
    w = d.shape[-1]
    ka = a0[:, 1].astype(np.int64) * w + a0[:, 0].astype(np.int64)
    kb = b0[:, 1].astype(np.int64) * w + b0[:, 0].astype(np.int64)
    _, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    return np.stack([a0[ia], a1[ia], b2[ib]]).astype(np.float32)


def triplet_points(samples: Sequence, num_points: int = 128, seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    """Seeded subsample of every triplet's correspondences: ``pts (N, 3, M, 2)`` float32, ``valid (N, M)``
    bool (False for padding), ``count (N,)`` int64 (how many the triplet had before subsampling)."""
    pts = np.zeros((len(samples), 3, num_points, 2), np.float32)
    valid = np.zeros((len(samples), num_points), bool)
    count = np.zeros(len(samples), np.int64)
    for k, s in enumerate(samples):
        c = triplet_correspondences(s)
        count[k] = c.shape[1]
        idx = np.random.default_rng([seed, k]).choice(c.shape[1], min(num_points, c.shape[1]), replace=False)
        pts[k, :, :len(idx)] = c[:, idx]          # random order: any prefix is a random subsample
        valid[k, :len(idx)] = True
    return torch.as_tensor(pts), torch.as_tensor(valid), torch.as_tensor(count)


# ============================================================================ probe targets and loss
@dataclass
class TripletTargets(P.TensorBatch):
    """What the trifocal loss needs for N triplets, in normalised coordinates (float32)."""

    x0: Tensor      # (N, M, 3) homogeneous normalised points of view 0
    x1: Tensor      # (N, M, 3) view 1
    x2: Tensor      # (N, M, 2) view 2 (euclidean)
    l1: Tensor      # (N, M, 3) lines through x1 perpendicular to the ground-truth epipolar lines of x0
    w: Tensor       # (N, M) 1 for real correspondences, 0 for padding
    s: Tensor       # (N,) pixel -> normalised scale; a distance d_n is d_n / s pixels
    cap: Tensor     # (N,) max(H, W) px: a transfer error is capped here when reported
    T: Tensor       # (N, 27) ground-truth T_n (unit norm)
    Nm: Tensor      # (N, 3, 3) pixel -> normalised map


def make_triplet_targets(fs: P.FeatureSet, pts: Tensor, valid: Tensor) -> TripletTargets:
    """Targets of N triplets from their FeatureSet (cameras, image size, ground-truth F of views 0-1) and
    their triple correspondences ``pts (N, 3, M, 2)`` pixels, ``valid (N, M)`` (:func:`triplet_points`)."""
    if fs.K.shape[1] != 3 or (0, 1) not in fs.pairs:
        raise ValueError(f"make_triplet_targets needs triplet features (3 views, pair (0, 1)); got "
                         f"{fs.K.shape[1]} views, pairs {fs.pairs}")
    if len(pts) != len(fs):
        raise ValueError(f"pts has {len(pts)} triplets, the FeatureSet {len(fs)}: compute both from the same samples")
    pt = P.make_targets(fs, fs.pairs.index((0, 1)))             # the normalisation of chapter 4
    Nm = pt.Nm.double()
    hom = torch.cat([pts.double(), torch.ones_like(pts[..., :1]).double()], -1) @ Nm[:, None].transpose(-1, -2)
    Ninv = torch.linalg.inv(Nm)
    F01n = Ninv.transpose(-1, -2) @ fs.F[:, fs.pairs.index((0, 1))].double() @ Ninv
    l1 = perpendicular_lines(hom[:, 0], hom[:, 1, ..., :2], F01n)
    Ps = geo.projection_matrix(fs.K.double(), fs.extrinsics.double())     # (N, 3, 3, 4)
    Tn = transform_trifocal(trifocal_from_cameras(Ps[:, 0], Ps[:, 1], Ps[:, 2]), Nm, Nm, Nm)
    return TripletTargets(hom[:, 0].float(), hom[:, 1].float(), hom[:, 2, ..., :2].float(), l1.float(),
                          valid.float(), pt.s.float(), fs.image_hw.max(-1).values.float(), Tn.flatten(1).float(),
                          pt.Nm.float())


def _transfer_px(out: Tensor, tg: TripletTargets) -> Tensor:
    """``out (G, B, 27)`` -> transfer error ``(G, B, M)`` in pixels."""
    T = out.reshape(*out.shape[:-1], 3, 3, 3)
    xh = torch.einsum("bmi,bmj,gbijk->gbmk", tg.x0, tg.l1, T)
    return (dehomogenize(xh) - tg.x2[None]).norm(dim=-1) / tg.s[None, :, None]


def _robust(d: Tensor, tg: TripletTargets) -> Tensor:
    """``(G, B, M)`` px -> ``(G, B)``: per triplet, the mean over its correspondences of the pseudo-Huber
    penalty ``sqrt(d^2 + c^2) - c`` (px; ``c = ROBUST * cap``) of the transfer error clamped at ``cap``:
    quadratic near 0, linear beyond ``c`` (a point far off still pulls, with a bounded gradient), and flat
    beyond the image size (a point sent to infinity by a near-degenerate tensor does not dominate)."""
    c = (ROBUST * tg.cap)[None, :, None]
    dc = torch.minimum(d, tg.cap[None, :, None])
    rho = (dc ** 2 + c ** 2).sqrt() - c
    return (rho * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1)


def _triplet_loss(probe: nn.Module, X: Tensor, tg: TripletTargets, gauge: float = 0.0) -> Tensor:
    """(G, B) per-triplet robust transfer loss (px, :func:`_robust`), plus the scale gauge."""
    out = probe(X)
    loss = _robust(_transfer_px(out, tg), tg)
    if gauge:
        loss = loss + gauge * (out.pow(2).sum(-1) - 1).pow(2)
    return loss


# ============================================================================ training and evaluation
def constant_tensor_probe(T: Tensor) -> P.StackedProbe:
    """A one-probe linear probe of a 1-d zero input whose bias is ``T`` (27): score a constant like any probe
    (feed ``torch.zeros(1, N, 1)``)."""
    p = P.StackedProbe(1, 1, hidden=0, out=27)
    with torch.no_grad():
        p.weights[0].zero_()
        p.biases[0].copy_(torch.as_tensor(T, dtype=torch.float32).reshape(1, 1, 27))
    return p.eval()


def fit_constant_T(targets: TripletTargets, val_targets: TripletTargets | None = None, *, candidates: int = 48,
                   keep: int = 4, steps: int = 400, lr: float = 0.03, max_points: int = 64,
                   seed: int = 0) -> Tensor:
    """Control: the single ``T_n`` that minimises the loss on ``targets``. The loss is far from convex
    (transfer sends points to infinity near degenerate tensors), so the starts are the ground-truth
    tensors of ``candidates`` training triplets; the ``keep`` best are refined with full-batch Adam
    (``steps``, ``lr``, on the first ``max_points`` correspondences of each triplet, a random subsample)
    and the best on ``val_targets`` (or the training set) is returned (unit norm, ``(27,)``)."""
    gen = torch.Generator().manual_seed(seed)
    fit = targets.index(torch.arange(len(targets)))
    fit = TripletTargets(*(v[:, :max_points] if k in ("x0", "x1", "x2", "l1", "w") else v
                           for k, v in fit.__dict__.items()))
    pick = torch.randperm(len(targets), generator=gen)[:candidates]
    start = targets.T[pick]                                          # (C, 27)

    def loss_of(Tc: Tensor, tg: TripletTargets) -> Tensor:
        return _robust(_transfer_px(Tc[:, None].expand(len(Tc), len(tg), 27), tg), tg).mean(1)

    with torch.no_grad():
        best = loss_of(start, fit).argsort()[:keep]
    Tc = nn.Parameter(start[best].clone())
    opt = torch.optim.Adam([Tc], lr=lr)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss_of(Tc, fit).sum().backward()
        opt.step()
    with torch.no_grad():
        k = int(loss_of(Tc, val_targets if val_targets is not None else fit).argmin())
        return (Tc[k] / Tc[k].norm()).detach().clone()


def train_trifocal_probes(X: Tensor, targets: TripletTargets, X_val: Tensor, val_targets: TripletTargets, *,
                          kind: str = "mlp", epochs: int = 30, lr: float = 1e-4, step_size: int = 10,
                          gamma: float = 0.5, batch_size: int = 32, hidden: int = 512, gauge: float = 1.0,
                          init_T: Tensor | None = None, init_scale: float = 0.1, seed: int = 0,
                          device: str | torch.device = "cpu") -> P.TrainedProbes:
    """G probes at once (one per layer, or per layer x control) to the trifocal tensor: chapter 4's
    :func:`helpers.experiments.probing.train_probes` recipe (Adam + StepLR per epoch, early stopping per probe on the
    validation loss, standardised inputs, the scale gauge, start at ``init_T`` with the last layer
    scaled by ``init_scale``) with 27 outputs and the robust pixel transfer loss.

    Args:
        X: ``(G, N, D)`` inputs (e.g. ``probing.probe_inputs(fs, 0, "all")``); X_val ``(G, N_val, D)``.
    Returns:
        :class:`helpers.experiments.probing.TrainedProbes` (``head="trifocal"``; history in px of the robust loss).
    """
    t0 = time.perf_counter()
    probe, (X, targets), (X_val, val_targets) = P.setup_probes(
        (X, targets), (X_val, val_targets), kind=kind, hidden=hidden, out=27, init=init_T, init_scale=init_scale,
        seed=seed, device=device, what="triplets")
    G, N, _ = X.shape
    opt = torch.optim.Adam(probe.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step_size, gamma=gamma)
    gen = torch.Generator().manual_seed(seed)
    keep = P.BestPerProbe(probe, G, device)
    hist_train, hist_val = [], []
    for epoch in range(epochs):
        perm = torch.randperm(N, generator=gen).to(device)
        total = torch.zeros(G, device=device)
        for b in range(0, N, batch_size):
            idx = perm[b:b + batch_size]
            loss = _triplet_loss(probe, X[:, idx], targets.index(idx), gauge)
            opt.zero_grad(set_to_none=True)
            loss.mean(1).sum().backward()       # sum over probes: each gets its own gradient
            opt.step()
            total += loss.detach().sum(1)
        sched.step()
        with torch.no_grad():
            val = _triplet_loss(probe, X_val, val_targets).mean(1)
        hist_train.append((total / N).cpu())
        hist_val.append(val.cpu())
        keep.update(probe, val, epoch)
    return P.TrainedProbes(keep.restore(probe).eval(), "trifocal",
                           {"train": torch.stack(hist_train), "val": torch.stack(hist_val)},
                           keep.epoch, time.perf_counter() - t0)


@torch.no_grad()
def evaluate_trifocal_probes(trained: P.TrainedProbes | P.StackedProbe, X: Tensor, targets: TripletTargets,
                             pair_targets: dict[tuple[int, int], P.Targets] | None = None) -> dict[str, Any]:
    """Test metrics of each probe's tensor.

    Returns:
        ``error (G, N)``: per triplet, the mean over its correspondences of the transfer error (px) capped
        at ``max(H, W)``; ``median``, ``mean (G,)`` over triplets; ``consistency (G, N)``
        (:func:`trifocal_consistency` of the predicted tensor); ``tensor (G, N, 27)`` the predicted ``T_n``;
        and with ``pair_targets`` (``{(i, j): probing.make_targets(fs, q)}``), ``F_error``: ``{(i, j): (G, N)}``
        the mean root Sampson distance (px) of the F's recovered from the predicted tensor.
    """
    probe = trained.probe if isinstance(trained, P.TrainedProbes) else trained
    device = probe.mean.device
    out = probe(X.float().to(device)).cpu()
    tg = targets
    d = torch.minimum(_transfer_px(out.double(), TripletTargets(*(v.double() for v in tg.__dict__.values()))),
                      tg.cap.double()[None, :, None])
    err = ((d * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1)).float()
    T = out.double().reshape(*out.shape[:-1], 3, 3, 3)
    res: dict[str, Any] = {"error": err, "median": err.median(1).values, "mean": err.mean(1),
                           "consistency": trifocal_consistency(T).float(), "tensor": normalize_trifocal(T).flatten(-3)}
    if pair_targets:
        Fs = fundamentals_from_trifocal(T)
        res["F_error"] = {}
        for ij, pt in pair_targets.items():
            e = P.sampson_px(Fs[ij], pt.x1[None].double(), pt.x2[None].double(), pt.s[None].double()).clamp_min(0).sqrt()
            res["F_error"][ij] = ((e * pt.w).sum(-1) / pt.w.sum(-1).clamp_min(1)).float()
    return res


# ============================================================================ summaries and the claim
def layer_bands(per_unit, groups=None, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> np.ndarray:
    """Per layer, the percentile interval of the median over units (bootstrap over ``groups``, e.g. scenes):
    ``(L, N)`` -> ``(L, 2)``."""
    v = np.asarray(per_unit, float)
    out = np.empty((len(v), 2))
    for layer, row in enumerate(v):
        reps = stats.bootstrap(lambda i: np.median(row[i], axis=1), len(row), n_boot, seed, groups)
        out[layer] = stats.percentile_interval(reps, level)
    return out


TRIFOCAL = {
    "readable": Claim("ch12.readable", "the trifocal tensor is readable: the best trifocal probe beats the best "
                      "constant tensor", "future work", "median transfer error (px), MLP probe at its best layer "
                      "on validation", "the best constant tensor (fitted on train)", Exceeds(lower_is_better=True, unit=" px")),
    "learned": Claim("ch12.learned", "... and beats the same probe on the random-weights twin (same layer)",
                     "future work", "median transfer error (px), same layer", "random-weights twin",
                     Exceeds(lower_is_better=True, unit=" px")),
    "pair_readable": Claim("ch12.pair_readable", "on the same triplets, F of views 0-1 is readable: the best F "
                           "probe beats the best constant F", "ch. 4", "median root Sampson (px), MLP at its best "
                           "layer on validation", "the best constant F", Exceeds(lower_is_better=True, unit=" px")),
    "pair_learned": Claim("ch12.pair_learned", "... and beats the random-weights twin", "ch. 4",
                          "median root Sampson (px), same layer", "random-weights twin",
                          Exceeds(lower_is_better=True, unit=" px")),
    "same_layers": Claim("ch12.same_layers", "three-view information appears where two-view information does: "
                         "the trifocal probe's largest drop is within one layer of the pairwise F probe's",
                         "future work", "layer of the largest drop of each median-error curve (same resamples)",
                         "each other, ±1 layer", Near(1),
                         requires=("ch12.readable", "ch12.learned", "ch12.pair_readable", "ch12.pair_learned")),
}


def trifocal_claims(tri, tri_constant, tri_twin, pair, pair_constant, pair_twin, best: dict[str, int],
                    groups=None, seed: int = 0) -> list[Evidence]:
    """The chapter's claims, decided as one family (Holm). ``tri``, ``tri_twin``: ``(L, N)`` per-triplet
    transfer errors; ``pair``, ``pair_twin``: ``(L, N)`` per-triplet root Sampson of F01 on the same
    triplets; ``*_constant``: ``(N,)``; ``best``: ``{"tri": layer, "pair": layer}`` chosen on validation;
    ``groups``: one scene label per triplet (scenes are resampled)."""
    tri, tri_twin, pair, pair_twin = (np.asarray(x, float) for x in (tri, tri_twin, pair, pair_twin))
    if tri.shape != pair.shape:
        raise ValueError(f"the two curves must be on the same triplets and layers: {tri.shape} vs {pair.shape}")
    L, n = tri.shape
    bt, bp = best["tri"], best["pair"]
    ta, reps_a = stats.location_replicates(tri, drop_at, seed=seed, groups=groups)
    tb, reps_b = stats.location_replicates(pair, drop_at, seed=seed, groups=groups)
    kw = dict(groups=groups, seed=seed)
    c = TRIFOCAL
    ev = [c["readable"].test(tri[bt], tri_constant, label_a=f"layer {bt}", label_b="constant T", **kw),
          c["learned"].test(tri[bt], tri_twin[bt], label_a="trained", label_b="random weights", **kw),
          c["pair_readable"].test(pair[bp], pair_constant, label_a=f"layer {bp}", label_b="constant F", **kw),
          c["pair_learned"].test(pair[bp], pair_twin[bp], label_a="trained", label_b="random weights", **kw),
          c["same_layers"].test(ta, tb, reps_a, reps_b, n, label="trifocal vs pairwise drop:")]
    return decide(ev)
