"""The whole probing experiment of chapter 4 and its summaries (:mod:`helpers.experiments.probing`):
:func:`run_probes` trains and evaluates every probe and control for one pair of the samples, all layers at
once; :func:`run_probe_seeds` repeats it per probe seed; :func:`claim_inputs` hands the results to
:func:`helpers.verdicts.probing_claims`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from helpers.experiments.probing.cache import FeatureSet
from helpers.experiments.probing.controls import constant_probe, fit_constant_F, shuffled_inputs
from helpers.experiments.probing.probes import evaluate_probes, make_targets, probe_inputs, train_probes

__all__ = ["transition_layer", "paired_bootstrap", "summarize", "run_probes", "run_probe_seeds", "claim_inputs"]


# ============================================================================ summaries
def transition_layer(errors: Sequence[float] | Tensor) -> int:
    """The layer where the error drops most relative to the previous layer (the study's
    'sudden improvement'): ``argmax_l (e[l-1] - e[l])`` for l >= 1."""
    e = torch.as_tensor(errors, dtype=torch.float64)
    if len(e) < 2:
        return 0
    return int((e[:-1] - e[1:]).argmax()) + 1


def paired_bootstrap(a: Tensor, b: Tensor, n: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``median(a) - median(b)`` over the same test pairs and its 95% bootstrap interval
    (pairs resampled with replacement, ``n`` times). ``a``, ``b``: ``(N,)`` per-pair errors."""
    a, b = torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)
    idx = torch.randint(0, len(a), (n, len(a)), generator=torch.Generator().manual_seed(seed))
    diff = a[idx].median(1).values - b[idx].median(1).values
    lo, hi = torch.quantile(diff, torch.tensor([0.025, 0.975], dtype=torch.float64)).tolist()
    return float(a.median() - b.median()), lo, hi


def summarize(results: dict[str, dict[str, Tensor]], digits: int = 3) -> list[dict]:
    """Rows ``{"probe", "layer", "median_px", "mean_px", "sv_ratio"}`` for printing (rounded)."""
    def r(v):
        return float(f"{float(v):.{digits}g}")

    rows = []
    for name, res in results.items():
        for layer in range(len(res["median"])):
            rows.append({"probe": name, "layer": layer, "median_px": r(res["median"][layer]),
                         "mean_px": r(res["mean"][layer]),
                         "sv_ratio": r(res["sv_ratio"][layer].median())})
    return rows


# ============================================================================ the whole experiment
def run_probes(train: FeatureSet, val: FeatureSet, test: FeatureSet, *, pair: int = 0, inputs: str = "auto",
               epochs: int = 30, lr: float = 1e-4, batch_size: int = 32, hidden: int = 512,
               random_weights: tuple[FeatureSet, FeatureSet, FeatureSet] | None = None,
               variants: Sequence[str] = ("mlp", "linear", "mlp_1epoch", "shuffled", "pose"),
               init_constant: bool = True, seed: int = 0, device="cpu", progress: bool = False) -> dict:
    """Every probe and control of chapter 4 for one pair of the samples, all layers at once.

    Returns ``{name: evaluate_probes(...) dict (+ "best_epoch", "seconds", "val_loss": the kept
    validation loss per probe, px^2)}`` for ``"mlp"``,
    ``"linear"``, ``"mlp_1epoch"``, ``"shuffled"`` (labels permuted in train and val),
    ``"random_weights"`` (if its features are given), ``"pose"`` (the constrained probe) and
    ``"constant"`` (the best constant F, one value), ``"constant_pose"`` (the best constant relative
    pose, with "pose"). The MLP, shuffled and random-weights probes
    are trained in one stacked pass (3L probes).
    """
    X = [probe_inputs(f, pair, inputs) for f in (train, val, test)]
    T = [make_targets(f, pair) for f in (train, val, test)]
    L = X[0].shape[0]
    Fc, _ = fit_constant_F(T[0], T[1], seed=seed)
    out = {"constant": evaluate_probes(constant_probe(Fc), torch.zeros(1, len(T[2]), 1), T[2])}
    init = Fc if init_constant else None
    kw = dict(lr=lr, batch_size=batch_size, hidden=hidden, seed=seed, device=device, progress=progress)
    stack_tr, stack_va, stack_te, names = [X[0]], [X[1]], [X[2]], ["mlp"]
    if "shuffled" in variants:
        stack_tr.append(shuffled_inputs(X[0], seed))
        stack_va.append(shuffled_inputs(X[1], seed + 1))
        stack_te.append(X[2])
        names.append("shuffled")
    if random_weights is not None:
        R = [probe_inputs(f, pair, inputs) for f in random_weights]
        stack_tr.append(R[0]); stack_va.append(R[1]); stack_te.append(R[2])
        names.append("random_weights")
    trained = train_probes(torch.cat(stack_tr), T[0], torch.cat(stack_va), T[1], kind="mlp", epochs=epochs,
                           init_F=init, **kw)
    res = evaluate_probes(trained, torch.cat(stack_te), T[2])
    for k, name in enumerate(names):
        sl = slice(k * L, (k + 1) * L)
        out[name] = {key: v[sl] for key, v in res.items()}
        out[name]["best_epoch"] = trained.best_epoch[sl]
        out[name]["val_loss"] = trained.history["val"].min(0).values[sl]
        out[name]["seconds"] = trained.seconds
    if "linear" in variants:
        t = train_probes(X[0], T[0], X[1], T[1], kind="linear", epochs=epochs, init_F=init, **kw)
        out["linear"] = evaluate_probes(t, X[2], T[2]) | {"best_epoch": t.best_epoch, "seconds": t.seconds,
                                                       "val_loss": t.history["val"].min(0).values}
    if "mlp_1epoch" in variants:
        # its own seed (other initial weights and batch order): with the MLP's seed and early stopping
        # at epoch 0 the two probes would be the same network, and "1 epoch is worse" could not fail
        t = train_probes(X[0], T[0], X[1], T[1], kind="mlp", epochs=1, init_F=init, **{**kw, "seed": seed + 1})
        out["mlp_1epoch"] = evaluate_probes(t, X[2], T[2]) | {"best_epoch": t.best_epoch, "seconds": t.seconds,
                                                       "val_loss": t.history["val"].min(0).values}
    if "pose" in variants:
        init_pose = fit_constant_F(T[0], T[1], head="pose", seed=seed, return_raw=True)
        out["constant_pose"] = evaluate_probes(constant_probe(init_pose), torch.zeros(1, len(T[2]), 1), T[2],
                                               head="pose")
        init_pose = init_pose if init_constant else None
        t = train_probes(X[0], T[0], X[1], T[1], kind="mlp", head="pose", epochs=epochs, init_F=init_pose, **kw)
        out["pose"] = evaluate_probes(t, X[2], T[2]) | {"best_epoch": t.best_epoch, "seconds": t.seconds,
                                                       "val_loss": t.history["val"].min(0).values}
    return out


# ============================================================================ probe seeds
def run_probe_seeds(train: FeatureSet, val: FeatureSet, test: FeatureSet, seeds: Sequence[int] = (0, 1, 2),
                    **kwargs) -> list[dict]:
    """:func:`run_probes` once per probe seed (other initial weights, batch orders and constant-F
    restarts; the same features and pairs): how much a probe's curve depends on its training run.
    ``kwargs`` are :func:`run_probes`'s. Returns one result dict per seed, in order."""
    if len(seeds) < 1:
        raise ValueError("run_probe_seeds needs at least one seed")
    return [run_probes(train, val, test, seed=int(s), **kwargs) for s in seeds]


def claim_inputs(runs: Sequence[dict]) -> dict:
    """The probe arrays of :func:`helpers.verdicts.probing_claims` from one or more :func:`run_probes`
    results (one per seed): ``mlp``, ``linear``, ``one_epoch``, ``sv_ratio`` (and ``random_weights``
    where the runs have it) as ``(S, L, N)``, ``best`` as per-seed lists of the layer each probe chose
    on validation, ``constant (N,)`` from the first run."""
    runs = list(runs)
    if not runs:
        raise ValueError("claim_inputs needs at least one run_probes result")
    missing = [k for k in ("mlp", "linear", "mlp_1epoch", "constant") if k not in runs[0]]
    if missing:
        raise ValueError(f"the runs lack {missing}: run run_probes with variants including "
                         "'mlp', 'linear' and 'mlp_1epoch'")

    def stack(name: str, key: str = "error") -> np.ndarray:
        return np.stack([r[name][key].numpy() for r in runs])

    out = {"mlp": stack("mlp"), "constant": runs[0]["constant"]["error"][0].numpy(), "linear": stack("linear"),
           "one_epoch": stack("mlp_1epoch"), "sv_ratio": stack("mlp", "sv_ratio"),
           "best": {k: [int(r[n]["val_loss"].argmin()) for r in runs]
                    for k, n in (("mlp", "mlp"), ("linear", "linear"), ("one_epoch", "mlp_1epoch"))}}
    if all("random_weights" in r for r in runs):
        out["random_weights"] = stack("random_weights")
    return out
