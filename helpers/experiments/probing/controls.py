"""The probing experiment's controls (:mod:`helpers.experiments.probing`): what a probe's error is
compared with. :func:`shuffled_inputs` (labels permuted: a probe can only learn their distribution),
:func:`fit_constant_F` and :func:`constant_probe` (the best single F, or relative pose, for every
pair) and :func:`reinitialize` (the same architecture with random weights).
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fnn
from torch import Tensor, nn

from helpers.models import random_weights_like
from helpers.experiments.probing.probes import StackedProbe, Targets, _sampson_loss, decode_F

__all__ = ["shuffled_inputs", "fit_constant_F", "constant_probe", "reinitialize"]


def shuffled_inputs(X: Tensor, seed: int = 0) -> Tensor:
    """Control: the same inputs with the pair-to-target assignment permuted (``(G, N, D)``, one
    permutation shared by all probes). A probe trained on it can only learn the label distribution."""
    perm = torch.randperm(X.shape[1], generator=torch.Generator().manual_seed(seed + 12345))
    return X[:, perm]


def fit_constant_F(targets: Targets, val_targets: Targets | None = None, *, head: str = "F",
                   restarts: int = 8, steps: int = 300, lr: float = 0.05, max_points: int = 64,
                   seed: int = 0, return_raw: bool = False):
    """Control: the single F_n (normalised coordinates) that minimises the same loss on ``targets``.

    The loss is non-convex in a scale-free F, so ``restarts`` random starts are optimised with
    full-batch Adam (``lr``, ``steps``) and the best on ``val_targets`` (or the training set) is
    kept (the fit uses the first ``max_points`` correspondences of each pair, a random subsample).
    ``head="pose"`` fits the best constant relative pose instead (one R and t direction for all
    pairs, F built with each pair's K).
    Returns ``(F_n (3, 3), its training loss)``, or the raw 9-vector (for ``train_probes(init=)``)
    with ``return_raw``; evaluate a constant F with :func:`constant_probe`.
    """
    gen = torch.Generator().manual_seed(seed)
    fit = Targets(*(getattr(targets, k)[:, :max_points] if k in ("x1", "x2", "w") else getattr(targets, k)
                    for k in Targets.__dataclass_fields__))
    F = nn.Parameter(torch.randn(restarts, 9, generator=gen))
    opt = torch.optim.Adam([F], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)

    def loss_of(tg):
        Kn = tg.Kn[None].expand(restarts, *tg.Kn.shape) if head == "pose" else None
        Fn, _ = decode_F(F[:, None].expand(restarts, len(tg), 9), head, Kn)
        return _sampson_loss(Fn, tg, stacked=False).mean(1)   # the probes' loss, computed directly

    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss_of(fit).sum().backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        score = loss_of(val_targets if val_targets is not None else targets)
        k = int(score.argmin())
        raw = F[k].detach().clone()
        if head == "pose":
            raw[6:9] = Fnn.normalize(raw[6:9], dim=0)
        if return_raw:
            return raw if head == "pose" else decode_F(raw)[0].reshape(9)
        Fn, _ = decode_F(raw)
        return Fn, float(loss_of(targets)[k])


def constant_probe(Fn: Tensor) -> StackedProbe:
    """A one-probe 'linear probe' of a 1-d zero input whose bias is ``Fn``: lets
    :func:`evaluate_probes` score a constant F like any probe (feed ``torch.zeros(1, N, 1)``)."""
    p = StackedProbe(1, 1, hidden=0)
    with torch.no_grad():
        p.weights[0].zero_()
        p.biases[0].copy_(Fn.reshape(1, 1, 9))
    return p.eval()


@torch.no_grad()
def reinitialize(model: nn.Module, seed: int = 0) -> nn.Module:
    """Control: a copy of ``model`` with random weights (same architecture); the book's one
    random-weights control, :func:`helpers.models.random_weights_like`. For the organism prefer its
    own untrained snapshot (:func:`helpers.models.untrained_twin`), which uses the training init."""
    return random_weights_like(model, seed=seed)
