"""Probes: small networks trained, with the model frozen, to read F out of one layer's cached vectors
(:mod:`helpers.experiments.probing`). All layers (and controls) are trained at once as one
:class:`StackedProbe`, weights stacked on a leading "probe" axis; Adam is element-wise, so this is
training each probe alone (tested: equal to float rounding, since a stack computes its loss and its
narrow layers with matrix products laid out for the stack, :class:`_StackedSampson`, :class:`_StackedLinear`).

Loss and coordinates
--------------------
Probes output 9 numbers, read as ``F_n`` in *normalised* image coordinates
``x_n = (x - c) * s`` with ``c = ((W-1)/2, (H-1)/2)`` and ``s = 2 / max(H, W)`` (Hartley-style
conditioning; exactly invertible: ``F_px = N^T F_n N``), and scaled to unit Frobenius norm so the
loss is scale-free. The loss is the study's squared Sampson distance **in pixels** (px^2): with an
isotropic ``s`` it is ``(x2n^T F_n x1n)^2 / (s^2 (|(F_n x1n)_{1:2}|^2 + |(F_n^T x2n)_{1:2}|^2))``,
identical to :func:`helpers.geometry.sampson_distance` on ``F_px`` and pixel points (tested). No
rank-2 constraint is imposed. The reported error of a pair is the mean over its correspondences of
the root Sampson distance (px); a split is summarised by the median and mean over its pairs.

Training follows the study: Adam, lr 1e-4, StepLR(step 10 epochs, gamma 0.5), 30 epochs, early
stopping on the validation split (the epoch with the lowest validation loss is kept, per probe),
the kept probe is evaluated on the test split. What the study does not state, and we chose:

* batch size 32 (the book's ci scale uses 8: it has 40 training pairs);
* inputs standardised per probe with the training split's mean and std (stored in the probe);
* every probe starts at the best constant F (:func:`fit_constant_F`) as its output bias, with its
  last layer's weights scaled by 0.1 (``init_F``), so it starts at the constant-F control and
  learns what the features add (without it, a few hundred steps at lr 1e-4 leave probes *worse*
  than the constant F, so at small scale every curve would sit above its own control);
* a gauge term ``(|out|^2 - 1)^2`` pins the scale of the raw output, which the scale-free loss
  cannot see and which Adam otherwise inflates (shrinking the effective learning rate).

Adam at lr 1e-4 converges slowly on this loss (it is badly conditioned: a pixel of error is a
~1/W relative change of F); ``optimizer="lbfgs"`` shows what the same probe reaches when optimised
to convergence (the tests use it to check that a probe recovers a known F to ~0 px).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as Fnn
from torch import Tensor, nn
from tqdm.auto import tqdm

from helpers import geometry as geo
from helpers.data.pairs import batch_slices
from helpers.experiments.probing.cache import FeatureSet

STUDY = {"epochs": 30, "lr": 1e-4, "step_size": 10, "gamma": 0.5, "hidden": 512}

__all__ = [
    "STUDY", "TensorBatch", "Targets", "StackedProbe", "TrainedProbes", "BestPerProbe", "probe_inputs",
    "make_targets", "sampson_px", "decode_F", "rotation_6d", "setup_probes", "train_probes", "evaluate_probes",
]


# ============================================================================ probe inputs/targets
def probe_inputs(fs: FeatureSet, pair: int = 0, inputs: str = "auto") -> Tensor:
    """Probe inputs for pair number ``pair`` of ``fs.pairs``: ``(L, N, D)`` float32.

    inputs: ``"target"`` (the token of the pair's second view; the study's choice for
    camera-token models, whose world frame is view 0), ``"pair"`` (both views' vectors
    concatenated; DUSt3R and pairs not involving view 0), ``"all"`` (every view), or ``"auto"``.
    """
    i, j = fs.pairs[pair]
    if inputs == "auto":
        inputs = "target" if (fs.hook == "camera_token" and i == 0) else "pair"
    f = fs.feats.transpose(0, 1)                                     # (L, N, S, C)
    if inputs == "target":
        return f[:, :, j].contiguous()
    if inputs == "pair":
        return torch.cat([f[:, :, i], f[:, :, j]], -1)
    if inputs == "all":
        return f.flatten(2)
    raise ValueError(f"inputs must be 'auto', 'target', 'pair' or 'all'; got {inputs!r}")


class TensorBatch:
    """Base of the dataclasses whose fields are tensors over the same N samples on their first axis
    (:class:`Targets`, :class:`helpers.experiments.trifocal.TripletTargets`): their length, a subset,
    a copy on another device."""

    def __len__(self) -> int:
        return getattr(self, fields(self)[0].name).shape[0]

    def index(self, idx: Tensor):
        """The samples ``idx`` (an index tensor or a slice), every field indexed alike."""
        return type(self)(*(getattr(self, f.name)[idx] for f in fields(self)))

    def to(self, device):
        return type(self)(*(getattr(self, f.name).to(device) for f in fields(self)))


@dataclass
class Targets(TensorBatch):
    """What the loss needs for N pairs, in normalised coordinates (see module docstring)."""

    x1: Tensor      # (N, M, 3) normalised homogeneous points of the first view
    x2: Tensor      # (N, M, 3)
    w: Tensor       # (N, M) 1 for real correspondences, 0 for padding
    s: Tensor       # (N,) pixel -> normalised scale (2 / max(H, W))
    Kn: Tensor      # (N, 2, 3, 3) intrinsics of both views in normalised coordinates
    Nm: Tensor      # (N, 3, 3) pixel -> normalised map: F_px = Nm^T F_n Nm
    R: Tensor       # (N, 3, 3) ground-truth relative rotation (view j w.r.t. view i)
    t: Tensor       # (N, 3) ground-truth relative translation direction (unit)
    F_px: Tensor    # (N, 3, 3) ground-truth F in pixels (unit norm)


def make_targets(fs: FeatureSet, pair: int = 0) -> Targets:
    """Targets of pair number ``pair`` (float32; normalisation uses each sample's image size)."""
    i, j = fs.pairs[pair]
    hw = fs.image_hw.double()
    s = 2.0 / hw.max(-1).values                                     # (N,)
    cx, cy = (hw[:, 1] - 1) / 2, (hw[:, 0] - 1) / 2
    Nm = torch.zeros(len(fs), 3, 3, dtype=torch.float64)
    Nm[:, 0, 0] = Nm[:, 1, 1] = s
    Nm[:, 0, 2], Nm[:, 1, 2], Nm[:, 2, 2] = -cx * s, -cy * s, 1
    p = fs.pts[:, pair].double()                                    # (N, 2, M, 2)
    hom = torch.cat([p, torch.ones_like(p[..., :1])], -1)          # (N, 2, M, 3)
    xn = hom @ Nm[:, None].transpose(-1, -2)                        # rows: Nm x
    Kn = Nm[:, None] @ fs.K[:, [i, j]].double()
    R, t = geo.relative_pose(fs.extrinsics[:, i].double(), fs.extrinsics[:, j].double())
    t = t / t.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w = fs.valid[:, pair].float()
    return Targets(xn[:, 0].float(), xn[:, 1].float(), w, s.float(), Kn.float(), Nm.float(),
                   R.float(), t.float(), fs.F[:, pair].float())


def sampson_px(Fn: Tensor, x1: Tensor, x2: Tensor, s: Tensor, eps: float = 1e-12) -> Tensor:
    """Squared Sampson distance in px^2 from ``F_n`` in normalised coordinates.

    :func:`helpers.geometry.sampson_distance` of the normalised points, over ``s^2``: with the isotropic
    normalisation ``x_n = s (x - c)`` the distance scales with ``s^2`` (``eps`` clamps its denominator
    in normalised units). Differentiable in ``Fn`` (the probes' loss).

    Args:
        Fn: ``(*, 3, 3)``; x1, x2: ``(*, M, 3)`` normalised homogeneous points; s: ``(*,)`` scale.
    Returns:
        ``(*, M)``, equal to ``geometry.sampson_distance(pts1_px, pts2_px, Nm^T Fn Nm)``.
    """
    return geo.sampson_distance(x1, x2, Fn, eps=eps) / s[..., None] ** 2


class _StackedSampson(torch.autograd.Function):
    """The training loss of G probes at once: per pair, the mean over its valid correspondences of
    :func:`sampson_px` (px^2), ``F_n (G, B, 3, 3)`` -> ``(G, B)``.

    The value of ``(sampson_px(Fn, x1[None], x2[None], s[None]) * w).sum(-1) / w.sum(-1).clamp_min(1)``
    (to float rounding; tested, gradient too), computed the way a stack of probes makes cheap: the
    correspondences are the same for every probe, so the five linear functions of ``F`` the distance
    is made of (``x2^T F x1``, ``(F x1)_{1:2}``, ``(F^T x2)_{1:2}``) come out of two matrix products
    over all G probes at once (batched over pairs), and the backward pass is written out (a few
    element-wise passes where autograd would take some twenty).
    """

    @staticmethod
    def forward(ctx, Fn: Tensor, x1: Tensor, x2: Tensor, w: Tensor, s: Tensor, eps: float) -> Tensor:
        G, B = Fn.shape[:2]
        A = (x2[..., :, None] * x1[..., None, :]).flatten(-2)               # (B, M, 9): x2^T F x1 = A vec(F)
        r = torch.bmm(A, Fn.reshape(G, B, 9).permute(1, 2, 0))              # (B, M, G)
        X12 = torch.cat([x1, x2], -1)                                       # (B, M, 6)
        W = Fn.new_zeros(B, 6, 4 * G)                                       # column c*G + g
        W[:, :3, :2 * G] = Fn[:, :, :2, :].permute(1, 3, 2, 0).reshape(B, 3, 2 * G)   # (F x1)_c
        W[:, 3:, 2 * G:] = Fn[:, :, :, :2].permute(1, 2, 3, 0).reshape(B, 3, 2 * G)   # (F^T x2)_c
        q = torch.bmm(X12, W)                                               # (B, M, 4G)
        qc = q.view(B, -1, 4, G).unbind(2)
        den = qc[0].square()                                                # (B, M, G), normalised units
        for c in qc[1:]:
            den.addcmul_(c, c)            # in place: no (B, M, 4, G) temporary (the cost is memory passes)
        keep = den > eps                                                    # where the clamp lets gradient through
        den.clamp_min_(eps).mul_(s.square()[:, None, None])                 # as sampson_px: d in px^2
        d = r.square().div_(den)
        wn = w / w.sum(-1, keepdim=True).clamp_min(1)                       # (B, M) weights of the mean
        ctx.save_for_backward(A, X12, r, q, den, d, keep, wn, s)
        return torch.bmm(wn[:, None], d)[:, 0].T                            # (G, B)

    @staticmethod
    def backward(ctx, grad: Tensor):
        A, X12, r, q, den, d, keep, wn, s = ctx.saved_tensors
        G, B = grad.shape
        h = (wn[:, :, None] * grad.T[:, None, :]).div_(den)                # dloss/dd / den: (B, M, G)
        g_r = (h * r).mul_(2)                                               # d = r^2 / den
        g_den = h.mul_(d).mul_(-2 * s.square()[:, None, None]).masked_fill_(~keep, 0)
        g_q = q.view(B, -1, 4, G) * g_den[:, :, None]                       # den = s^2 sum q^2
        g_F = torch.bmm(A.transpose(1, 2), g_r).permute(2, 0, 1).reshape(G, B, 3, 3)
        g_W = torch.bmm(X12.transpose(1, 2), g_q.view(B, -1, 4 * G))        # (B, 6, 4G)
        g_F[:, :, :2, :] += g_W[:, :3, :2 * G].reshape(B, 3, 2, G).permute(3, 0, 2, 1)
        g_F[:, :, :, :2] += g_W[:, 3:, 2 * G:].reshape(B, 3, 2, G).permute(3, 0, 1, 2)
        return g_F, None, None, None, None, None


STACKED_FROM = 4   # probes in a stack from which _StackedSampson is faster than sampson_px (CPU, 1 thread)


def _sampson_loss(Fn: Tensor, tg: Targets, stacked: bool | None = None, eps: float = 1e-12) -> Tensor:
    """Per pair, the weighted mean of :func:`sampson_px` over its correspondences for G probes:
    ``F_n (G, B, 3, 3)`` and B pairs' targets -> ``(G, B)`` px^2 (differentiable in ``Fn``).

    ``stacked``: compute it as :class:`_StackedSampson` (the same loss to float rounding); by default
    for ``G >= STACKED_FROM`` probes (below, its fixed cost, the products shared by the probes,
    outweighs what it saves)."""
    if stacked if stacked is not None else Fn.shape[0] >= STACKED_FROM:
        return _StackedSampson.apply(Fn, tg.x1, tg.x2, tg.w, tg.s, eps)
    d = sampson_px(Fn, tg.x1[None], tg.x2[None], tg.s[None], eps)          # (G, B, M)
    return (d * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1)


def rotation_6d(r: Tensor) -> Tensor:
    """Zhou et al. (CVPR 2019) 6D rotation representation ``(*, 6)`` -> ``(*, 3, 3)`` (Gram-Schmidt;
    the two vectors are the first two columns)."""
    a, b = r[..., :3], r[..., 3:6]
    c1 = Fnn.normalize(a, dim=-1)
    c2 = Fnn.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], -1)


def decode_F(out: Tensor, head: str = "F", Kn: Tensor | None = None) -> tuple[Tensor, dict]:
    """Probe output ``(*, 9)`` -> unit-Frobenius ``F_n (*, 3, 3)`` (and R, t for ``head="pose"``).

    ``head="F"``: the 9 numbers are F_n (unconstrained, rank not enforced).
    ``head="pose"``: 6D rotation + translation direction, ``F_n = Kn2^-T [t]x R Kn1^-1`` with the
    known intrinsics ``Kn (*, 2, 3, 3)`` (rank 2 by construction).
    """
    if head == "F":
        Fn, extra = out.reshape(*out.shape[:-1], 3, 3), {}
    elif head == "pose":
        R = rotation_6d(out[..., :6])
        t = Fnn.normalize(out[..., 6:9], dim=-1)
        Kinv = torch.linalg.inv(Kn)
        Fn = Kinv[..., 1, :, :].transpose(-1, -2) @ geo.skew(t) @ R @ Kinv[..., 0, :, :]
        extra = {"R": R, "t": t}
    else:
        raise ValueError(f"head must be 'F' or 'pose'; got {head!r}")
    return Fn / Fn.flatten(-2).norm(dim=-1)[..., None, None].clamp_min(1e-12), extra

# ============================================================================ batched probes
class StackedProbe(nn.Module):
    """``G`` independent probes with stacked weights: ``(G, B, D) -> (G, B, 9)``.

    ``hidden`` > 0: two-layer MLP ``Linear(D, hidden) -> ReLU -> Linear(hidden, 9)``; ``hidden=0``:
    linear probe. Every probe starts from the same initialisation (nn.Linear's, from ``seed``), so
    training probe g alone with the same seed is the same computation as in the stack.
    Inputs are standardised with the stored per-probe ``mean``/``std``
    (:meth:`standardize`; training standardises its inputs once and calls :meth:`forward_standardized`).
    """

    def __init__(self, G: int, D: int, hidden: int = 512, out: int = 9, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        dims = [D, hidden, out] if hidden else [D, out]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            bound = 1 / math.sqrt(a)
            W = (torch.rand(a, b, generator=gen) * 2 - 1) * bound
            bias = (torch.rand(1, b, generator=gen) * 2 - 1) * bound
            self.weights.append(nn.Parameter(W.expand(G, a, b).clone()))
            self.biases.append(nn.Parameter(bias.expand(G, 1, b).clone()))
        self.register_buffer("mean", torch.zeros(G, 1, D))
        self.register_buffer("std", torch.ones(G, 1, D))

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_standardized(self.standardize(x))

    def standardize(self, x: Tensor) -> Tensor:
        """``(G, B, D)`` inputs -> the same standardised with each probe's ``mean`` and ``std``."""
        return (x - self.mean) / self.std

    def forward_standardized(self, x: Tensor) -> Tensor:
        """The probes on inputs already passed through :meth:`standardize`: ``(G, B, D) -> (G, B, out)``."""
        last = len(self.weights) - 1
        for k, (W, b) in enumerate(zip(self.weights, self.biases)):
            narrow = len(W) > 1 and W.shape[-1] <= _StackedLinear.NARROW   # (one probe: baddbmm is as fast)
            x = _StackedLinear.apply(x, W, b) if narrow else torch.baddbmm(b, x, W)
            if k < last:
                x = torch.relu(x)
        return x


class _StackedLinear(torch.autograd.Function):
    """``x (G, B, a) @ W (G, a, b) + bias (G, 1, b)``, with the matrix products laid out for a narrow
    output (``b <= NARROW``, the probes' 9 numbers; wider layers use ``baddbmm``): the CPU BLAS (MKL)
    is several times faster on ``(W^T x^T)^T`` than on ``x W``, and on ``(g^T x)^T`` than on ``x^T g`` for the weight gradient
    (measured ~5x and ~6x for 24 probes of ``(32, 512) x (512, 9)``, one thread). The same products,
    summed in another order: equal to float rounding (tested)."""

    NARROW = 16

    @staticmethod
    def forward(ctx, x: Tensor, W: Tensor, bias: Tensor) -> Tensor:
        ctx.save_for_backward(x, W)
        return torch.bmm(W.transpose(1, 2), x.transpose(1, 2)).transpose(1, 2) + bias

    @staticmethod
    def backward(ctx, grad: Tensor):
        x, W = ctx.saved_tensors
        g_x = torch.bmm(grad, W.transpose(1, 2)) if ctx.needs_input_grad[0] else None
        return g_x, torch.bmm(grad.transpose(1, 2), x).transpose(1, 2), grad.sum(1, keepdim=True)


@dataclass
class TrainedProbes:
    probe: StackedProbe
    head: str
    history: dict            # "train", "val": (epochs, G) mean squared Sampson (px^2)
    best_epoch: Tensor       # (G,) 0-based epoch kept by early stopping
    seconds: float


def _output_loss(out: Tensor, tg: Targets, head: str, gauge: float = 0.0) -> Tensor:
    """(G, B) per-pair mean squared Sampson (px^2) over valid correspondences of the probes' raw
    outputs ``out (G, B, 9)``.

    ``gauge`` > 0 adds ``gauge * (|out|^2 - 1)^2``: it pins the scale of the raw output, which the
    Sampson loss of the normalised F does not see (so the minimisers are unchanged) but which
    otherwise grows under Adam and shrinks the effective learning rate (scale-invariant loss).
    """
    Fn, _ = decode_F(out, head, tg.Kn[None].expand(out.shape[0], *tg.Kn.shape) if head == "pose" else None)
    loss = _sampson_loss(Fn, tg)
    if gauge:
        scale = out.pow(2).sum(-1) if head == "F" else out[..., 6:9].pow(2).sum(-1)
        loss = loss + gauge * (scale - 1).pow(2)
    return loss


@torch.no_grad()
def _split_loss(probe: StackedProbe, Xs: Tensor, tg: Targets, head: str, batch: int = 256) -> Tensor:
    """(G,) mean over a split's pairs of the loss (no gauge) of standardised inputs ``Xs (G, N, D)``."""
    out = [_output_loss(probe.forward_standardized(Xs[:, sl]), tg.index(sl), head)
           for sl in batch_slices(len(tg), batch)]
    return torch.cat(out, 1).mean(1)


def _eval_loss(probe: StackedProbe, X: Tensor, tg: Targets, head: str, batch: int = 256) -> Tensor:
    """(G,) mean over the pairs of the loss (no gauge) of inputs ``X (G, N, D)``: the validation loss."""
    return _split_loss(probe, probe.standardize(X), tg, head, batch)


class BestPerProbe:
    """Early stopping for a stack of G probes trained at once: each probe keeps the state of its own
    lowest validation loss (the stacked parameters are indexed by probe along their first axis)."""

    def __init__(self, probe: nn.Module, num_probes: int, device) -> None:
        self.state = {k: v.detach().clone() for k, v in probe.state_dict().items()}
        self.val = torch.full((num_probes,), float("inf"), device=device)
        self.epoch = torch.zeros(num_probes, dtype=torch.long)

    def update(self, probe: nn.Module, val: Tensor, epoch: int) -> None:
        """Keep ``probe``'s current parameters for the probes whose validation loss ``val (G,)`` improved."""
        better = val < self.val
        if better.any():
            self.val = torch.where(better, val, self.val)
            self.epoch[better.cpu()] = epoch
            idx = better.nonzero().squeeze(1)          # index_copy_: one pass (a boolean mask takes three)
            for k, v in probe.state_dict().items():
                self.state[k].index_copy_(0, idx, v.detach().index_select(0, idx))

    def restore(self, probe: nn.Module) -> nn.Module:
        probe.load_state_dict(self.state)
        return probe


def setup_probes(train: tuple[Tensor, TensorBatch], val: tuple[Tensor, TensorBatch], *, kind: str, hidden: int,
                 out: int, init: Tensor | None, init_scale: float, seed: int, device,
                 what: str = "pairs") -> tuple[StackedProbe, tuple[Tensor, TensorBatch], tuple[Tensor, TensorBatch]]:
    """The start of a stacked training run (:func:`train_probes`,
    :func:`helpers.experiments.trifocal.train_trifocal_probes`): the inputs checked, G probes with
    ``out`` outputs, inputs (float) and targets on ``device``, the probes' output bias set to ``init``
    (``(out,)``, if given) with their last layer scaled by ``init_scale``, and their standardisation
    fitted on the training inputs.

    Args:
        train, val: ``(X (G, N, D), targets)`` of each split; ``what`` names the samples in errors.
    Returns:
        ``probe, (X, targets), (X_val, val_targets)``.
    """
    (X, targets), (X_val, val_targets) = train, val
    if kind not in ("mlp", "linear"):
        raise ValueError(f"kind must be 'mlp' or 'linear'; got {kind!r}")
    if X.dim() != 3 or X.shape[1] != len(targets):
        raise ValueError(f"X must be (G, N, D) with N = {len(targets)} training {what}; got {tuple(X.shape)}")
    G, N, D = X.shape
    probe = StackedProbe(G, D, hidden if kind == "mlp" else 0, out, seed).to(device)
    X, X_val = X.float().to(device), X_val.float().to(device)
    targets, val_targets = targets.to(device), val_targets.to(device)
    if init is not None:
        with torch.no_grad():
            probe.weights[-1].mul_(init_scale)
            probe.biases[-1].copy_(init.reshape(1, 1, out).float().to(device))
    probe.mean.copy_(X.mean(1, keepdim=True))
    probe.std.copy_(X.std(1, keepdim=True).clamp_min(1e-6) if N > 1 else torch.ones_like(probe.std))
    return probe, (X, targets), (X_val, val_targets)


def train_probes(X: Tensor, targets: Targets, X_val: Tensor, val_targets: Targets, *,
                 kind: str = "mlp", head: str = "F", epochs: int = 30, lr: float = 1e-4,
                 step_size: int = 10, gamma: float = 0.5, batch_size: int = 32, hidden: int = 512,
                 gauge: float = 1.0, optimizer: str = "adam", init_F: Tensor | None = None,
                 init_scale: float = 0.1, seed: int = 0, device: str | torch.device = "cpu",
                 progress: bool = False) -> TrainedProbes:
    """Train G probes at once (one per layer, or per layer x control) as the study does.

    Args:
        X: ``(G, N, D)`` training inputs (e.g. :func:`probe_inputs`), targets: N training pairs.
        X_val, val_targets: the validation split, for early stopping (per probe).
        kind: ``"mlp"`` (hidden ``hidden``) or ``"linear"``. head: ``"F"`` or ``"pose"`` (see
            :func:`decode_F`).
        epochs, lr, step_size, gamma: Adam + StepLR (per epoch), the study's values by default.
        gauge: weight of the scale-pinning term of :func:`_output_loss` (not in the study; it leaves
            the Sampson minimisers unchanged and makes Adam converge several times faster on the
            toy problem of the tests). 0 trains on the pure study loss.
        init_F: start every probe at this constant output (the output bias): an F_n, or for
            ``head="pose"`` a raw pose vector (from ``fit_constant_F(..., head="pose", return_raw=True)``) with its last layer's weights scaled by ``init_scale``, so a
            probe starts at the constant-F baseline and only has to learn what the features add.
            Not in the study; it matters where few steps are taken (the book's ci scale).
        optimizer: ``"adam"`` (the study) or ``"lbfgs"`` (full batch, ``epochs`` outer steps of 20
            iterations; probes are then coupled through the shared line search). L-BFGS shows what
            the probe *can* reach on a problem where Adam at lr 1e-4 is far from converged.
    Returns:
        :class:`TrainedProbes` holding, per probe, the weights of its best validation epoch.
    """
    t0 = time.perf_counter()
    init = None if init_F is None else init_F.reshape(9).float()
    if init is not None and head == "F":
        init = decode_F(init)[0].reshape(9)
    probe, (X, targets), (X_val, val_targets) = setup_probes(
        (X, targets), (X_val, val_targets), kind=kind, hidden=hidden, out=9, init=init, init_scale=init_scale,
        seed=seed, device=device)
    G, N, _ = X.shape
    Xs, Xs_val = probe.standardize(X), probe.standardize(X_val)      # once, not at every step
    if optimizer == "lbfgs":
        opt = torch.optim.LBFGS(probe.parameters(), lr=1, max_iter=20, line_search_fn="strong_wolfe")
        sched = None
    elif optimizer == "adam":
        # fused: one pass over each stacked parameter per step (the for-loop update to float rounding)
        opt = torch.optim.Adam(probe.parameters(), lr=lr, fused=True)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step_size, gamma=gamma)
    else:
        raise ValueError(f"optimizer must be 'adam' or 'lbfgs'; got {optimizer!r}")
    gen = torch.Generator().manual_seed(seed)
    keep = BestPerProbe(probe, G, device)
    hist_train, hist_val = [], []
    for epoch in tqdm(range(epochs), disable=not progress, desc=f"{kind} probes x{G}"):
        perm = torch.randperm(N, generator=gen).to(device)
        total = torch.zeros(G, device=device)
        if sched is None:                  # full-batch L-BFGS: one outer step per "epoch"
            def closure():
                opt.zero_grad(set_to_none=True)
                value = _output_loss(probe.forward_standardized(Xs), targets, head, gauge).mean(1).sum()
                value.backward()
                return value
            opt.step(closure)
            with torch.no_grad():
                total = _output_loss(probe.forward_standardized(Xs), targets, head, gauge).mean(1) * N
        if sched is not None:              # the targets in the epoch's order at once (nine small tensors)
            targets_epoch = targets.index(perm)
        for sl in batch_slices(N if sched is not None else 0, batch_size):
            loss = _output_loss(probe.forward_standardized(Xs[:, perm[sl]]), targets_epoch.index(sl), head,
                                gauge).mean(1)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()          # sum over probes: each probe gets its own gradient
            opt.step()
            total += loss.detach() * (sl.stop - sl.start)   # (includes the gauge term, ~0 after a few steps)
        if sched is not None:
            sched.step()
        val = _split_loss(probe, Xs_val, val_targets, head)
        hist_train.append((total / N).cpu())
        hist_val.append(val.cpu())
        keep.update(probe, val, epoch)
    return TrainedProbes(keep.restore(probe).eval(), head, {"train": torch.stack(hist_train), "val": torch.stack(hist_val)},
                         keep.epoch, time.perf_counter() - t0)


@torch.no_grad()
def evaluate_probes(trained: TrainedProbes | StackedProbe, X: Tensor, targets: Targets, head: str | None = None,
                    batch: int = 256) -> dict[str, Tensor]:
    """Test-split metrics of each probe.

    Returns a dict of tensors:
        ``error (G, N)``: per pair, the mean over its correspondences of the root Sampson distance (px);
        ``median``, ``mean (G,)``: over pairs; ``sv_ratio (G, N)``: sigma3/sigma1 of the predicted F in
        normalised coordinates; ``sv_ratio_px (G, N)``: the same for the pixel F; and for
        ``head="pose"``, ``rot_err``, ``trans_err (G, N)`` in degrees (translation up to sign, rotation up to the
        twisted pair: the ambiguities F leaves).
    """
    probe = trained.probe if isinstance(trained, TrainedProbes) else trained
    head = head or (trained.head if isinstance(trained, TrainedProbes) else "F")
    device = probe.mean.device
    X, targets = X.float().to(device), targets.to(device)
    errs, svr, svp, rot, tra = [], [], [], [], []
    for sl in batch_slices(len(targets), batch):
        tg = targets.index(sl)
        out = probe(X[:, sl])
        Fn, ex = decode_F(out, head, tg.Kn[None].expand(X.shape[0], *tg.Kn.shape) if head == "pose" else None)
        d = sampson_px(Fn, tg.x1[None], tg.x2[None], tg.s[None]).clamp_min(0).sqrt()
        errs.append((d * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1))
        svr.append(geo.singular_value_ratio(Fn.double()).float())
        Fpx = tg.Nm.transpose(-1, -2)[None].double() @ Fn.double() @ tg.Nm[None].double()
        svp.append(geo.singular_value_ratio(Fpx).float())
        if head == "pose":
            # F fixes R only up to the "twisted pair" R_t(pi) R (H&Z result 9.19): take the nearer
            Rg = tg.R[None].expand_as(ex["R"])
            tw = 2 * tg.t[..., :, None] * tg.t[..., None, :] - torch.eye(3, device=device)
            rot.append(torch.minimum(geo.rotation_angle_deg(Rg, ex["R"]),
                                     geo.rotation_angle_deg(tw[None] @ Rg, ex["R"])))
            c = (ex["t"] * tg.t[None]).sum(-1).abs().clamp(max=1.0)
            tra.append(torch.rad2deg(torch.arccos(c)))
    err = torch.cat(errs, 1).cpu()
    res = {"error": err, "median": err.median(1).values, "mean": err.mean(1),
           "sv_ratio": torch.cat(svr, 1).cpu(), "sv_ratio_px": torch.cat(svp, 1).cpu()}
    if rot:
        res["rot_err"], res["trans_err"] = torch.cat(rot, 1).cpu(), torch.cat(tra, 1).cpu()
    return res
