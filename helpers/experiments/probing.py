"""Probing per-layer representations for the fundamental matrix (the study's sec. 4.1 and app. B).

A *probe* is a small network trained, with the model frozen, to read a quantity out of one
layer's representation. If a two-layer MLP on the camera token of layer ``i`` predicts an ``F``
with low Sampson error on unseen pairs, the information that determines the epipolar geometry is
present (and, for a linear probe, linearly readable) at that layer. This module has the three
parts of the experiment:

1. **Feature caching** (:func:`cache_features`, :func:`load_features`): run a split through the
   model once and keep, per sample, one vector per layer and view plus the targets the loss needs.
2. **Probes** (:func:`train_probes`, :func:`evaluate_probes`): MLP (hidden 512) or linear probes,
   *all layers trained in one batched pass* (weights stacked on a leading "probe" axis and applied
   with ``torch.baddbmm``; Adam is element-wise, so this equals training each layer alone).
3. **Controls** (:func:`shuffled_inputs`, :func:`fit_constant_F`, :func:`reinitialize`, and the
   pose-constrained head ``head="pose"``).

What is probed (the study's choice, per architecture)
-----------------------------------------------------
* camera-token models (organism, VGGT, DA3): ``layers.{i}.hook_camera_token`` of the *second*
  view (``inputs="target"``); world = view 0's camera, so the second view's token is where the
  relative pose lives. Other views' tokens are cached too (triplets).
* DUSt3R: ``layers.{i}.hook_features`` averaged over patches, both views concatenated
  (``inputs="pair"``).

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

On-disk feature cache (``format = "probing-features/1"``)
---------------------------------------------------------
A directory with ``meta.json`` and ``chunk-{c:05d}.npz`` files. Sample ``k`` of the split lives in
chunk ``k // chunk_size``. ``--shard i/n`` computes the chunks ``c`` with ``c % n == i``, so ``n``
shards partition the split and can run anywhere in any order; each chunk is written to a
temporary file and renamed (atomic), and existing chunks are skipped (resume). ``meta.json``::

    {"format", "model", "checkpoint", "weights" (a fingerprint: shards of other weights are refused),
     "hook" ("camera_token" | "features"), "names",
     "num_samples", "chunk_size", "num_layers", "num_views", "dim", "num_points", "pairs",
     "seed", "image_hw", "dtype", "extra"}

Each chunk holds, for its ``n`` samples (``L`` layers, ``S`` views, ``C`` channels, ``Q`` pairs,
``M = num_points``)::

    index      (n,)              int64    sample indices in the split
    feats      (n, L, S, C)      float32/16  per-layer vector of every view
    pts        (n, Q, 2, M, 2)   float32  correspondences (pixels) of each pair (i, j): [x_i, x_j]
    valid      (n, Q, M)         bool     False for padding where a pair has fewer than M points
    F          (n, Q, 3, 3)      float64  ground-truth F of each pair (x_j^T F x_i = 0), unit norm
    K          (n, S, 3, 3)      float64  intrinsics (pixels of the cached image size)
    extrinsics (n, S, 3, 4)      float64  camera-from-world
    image_hw   (n, 2)            int64    image size the model saw
    meta       (n,)              str      JSON of each sample's meta dict
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as Fnn
from torch import Tensor, nn

from helpers import geometry as geo

FORMAT = "probing-features/1"
STUDY = {"epochs": 30, "lr": 1e-4, "step_size": 10, "gamma": 0.5, "hidden": 512}

__all__ = [
    "FORMAT", "STUDY", "FeatureSet", "Targets", "StackedProbe", "TrainedProbes",
    "hook_kind", "sample_views", "sample_pairs", "correspondences_from_depth", "resize_sample_geometry",
    "extract_layer_features", "cache_features", "load_features", "parse_shard", "shard_chunks",
    "probe_inputs", "make_targets", "sampson_px", "decode_F", "rotation_6d",
    "train_probes", "evaluate_probes", "shuffled_inputs", "fit_constant_F", "reinitialize",
    "transition_layer", "summarize", "run_probes", "constant_probe", "paired_bootstrap", "weights_fingerprint",
    "run_probe_seeds", "claim_inputs",
]


# ============================================================================ samples -> targets
def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)


def sample_views(sample: Any) -> Tensor:
    """``images (S, H, W, 3) uint8`` of a PairSample / triplet -> ``(S, 3, H, W)`` float in [0, 1]."""
    img = torch.as_tensor(_np(sample.images))
    if img.dim() != 4 or img.shape[-1] != 3:
        raise ValueError(f"sample.images must be (S, H, W, 3); got {tuple(img.shape)}")
    img = img.permute(0, 3, 1, 2)
    return img.float() / 255.0 if img.dtype == torch.uint8 else img.float()


def correspondences_from_depth(depth_i: np.ndarray, K_i: np.ndarray, T_i: np.ndarray,
                               depth_j: np.ndarray, K_j: np.ndarray, T_j: np.ndarray,
                               rel_tol: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Visible correspondences from view i to view j using z-depth maps (pixel centres of view i).

    A pixel of view i with a surface is lifted with its depth, projected into view j, and kept if
    it lands inside the image in front of the camera and agrees with view j's depth there (within
    ``rel_tol``; otherwise it is occluded). Used for triplets, whose samples carry depth but no
    per-pair correspondences.

    Returns:
        ``pts_i, pts_j (N, 2)`` float32 pixels.
    """
    h, w = depth_i.shape
    ys, xs = np.nonzero(np.isfinite(depth_i) & (depth_i > 0))
    z = depth_i[ys, xs].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], 0).astype(np.float64)
    Xc = np.linalg.inv(K_i) @ pix * z                                    # (3, N) camera i
    Xw = T_i[:, :3].T @ (Xc - T_i[:, 3:])                                # world
    Xj = T_j[:, :3] @ Xw + T_j[:, 3:]
    uv = K_j @ Xj
    front = uv[2] > 1e-9
    u, v = uv[0] / np.where(front, uv[2], 1), uv[1] / np.where(front, uv[2], 1)
    hj, wj = depth_j.shape
    ui, vi = np.round(u).astype(np.int64), np.round(v).astype(np.int64)
    inside = front & (ui >= 0) & (ui < wj) & (vi >= 0) & (vi < hj)
    dj = np.full(u.shape, np.inf)
    dj[inside] = depth_j[vi[inside], ui[inside]]
    ok = inside & np.isfinite(dj) & (dj > 0) & (np.abs(dj - Xj[2]) <= rel_tol * Xj[2])
    return (np.stack([xs[ok], ys[ok]], 1).astype(np.float32),
            np.stack([u[ok], v[ok]], 1).astype(np.float32))


def sample_pairs(sample: Any) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """``[(i, j, pts_i, pts_j), ...]`` for a sample: the one pair (0, 1) of a PairSample (its
    ``pts1``/``pts2``), or every pair ``i < j`` of a multi-view sample (its ``pairs`` attribute if
    it has one, as ``{(i, j): (pts_i, pts_j)}``, else its ``pair(i, j)`` PairSample, else from
    depth)."""
    if getattr(sample, "pts1", None) is not None and getattr(sample, "pts2", None) is not None:
        return [(0, 1, _np(sample.pts1).astype(np.float32), _np(sample.pts2).astype(np.float32))]
    given = getattr(sample, "pairs", None) or getattr(sample, "correspondences", None)
    s = len(_np(sample.K))
    out = []
    for i in range(s):
        for j in range(i + 1, s):
            if isinstance(given, dict) and (i, j) in given:
                pi, pj = given[(i, j)]
                out.append((i, j, _np(pi).astype(np.float32), _np(pj).astype(np.float32)))
            elif callable(getattr(sample, "pair", None)):        # helpers.data.synthetic.scenes.TripletSample
                p = sample.pair(i, j)
                out.append((i, j, _np(p.pts1).astype(np.float32), _np(p.pts2).astype(np.float32)))
            else:
                depth, K, T = _np(sample.depth), _np(sample.K), _np(sample.extrinsics)
                pi, pj = correspondences_from_depth(depth[i], K[i], T[i], depth[j], K[j], T[j])
                out.append((i, j, pi, pj))
    return out


def resize_sample_geometry(K: np.ndarray, pts: np.ndarray, src_hw: tuple[int, int],
                           dst_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsics and pixel points after resizing an image from ``src_hw`` to ``dst_hw``
    (pixel-centre convention: ``x' = (x + 0.5) * sx - 0.5``)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    A = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
    pts = pts.copy()
    pts[..., 0] = (pts[..., 0] + 0.5) * sx - 0.5
    pts[..., 1] = (pts[..., 1] + 0.5) * sy - 0.5
    return A @ K, pts


def _subsample(pi: np.ndarray, pj: np.ndarray, m: int, rng: np.random.Generator):
    n = len(pi)
    out = np.zeros((2, m, 2), np.float32)
    valid = np.zeros(m, bool)
    idx = rng.choice(n, m, replace=False) if n > m else np.arange(n)
    out[0, :len(idx)], out[1, :len(idx)] = pi[idx], pj[idx]
    valid[:len(idx)] = True
    return out, valid


# ============================================================================ feature extraction
def hook_kind(model: Any, hook: str = "auto") -> str:
    """``"camera_token"`` where the model has ``layers.0.hook_camera_token`` (for ``hook="auto"``), else ``"features"``."""
    if hook != "auto":
        if hook not in ("camera_token", "features"):
            raise ValueError(f"hook must be 'auto', 'camera_token' or 'features'; got {hook!r}")
        return hook
    names = model.hook_names()
    return "camera_token" if "layers.0.hook_camera_token" in names else "features"


@torch.no_grad()
def extract_layer_features(model: Any, views: Tensor, hook: str = "auto") -> Tensor:
    """Per-layer vectors of every view: ``(B, S, 3, H, W)`` -> ``(B, L, S, C)`` float32.

    ``hook="camera_token"`` reads ``layers.{i}.hook_camera_token`` ``(B, S, C)``;
    ``"features"`` averages ``layers.{i}.hook_features`` ``(B, S, P, C)`` over patches (DUSt3R);
    ``"auto"`` picks the camera token where the model has one.
    """
    kind = hook_kind(model, hook)
    if kind == "camera_token":
        name, reduce = "layers.*.hook_camera_token", lambda x, n: x.detach().float().cpu()
    else:
        name, reduce = "layers.*.hook_features", lambda x, n: x.detach().float().mean(2).cpu()
    _, trace = model.run_with_trace(views, name, reduce=reduce)
    return trace.stack(name).transpose(0, 1).contiguous()          # (L, B, S, C) -> (B, L, S, C)


def parse_shard(shard: str | tuple[int, int] | None) -> tuple[int, int]:
    """``"2/8"`` -> ``(2, 8)``; None -> ``(0, 1)``. Shards are 0-based."""
    if shard is None:
        return 0, 1
    if isinstance(shard, str):
        try:
            i, n = (int(v) for v in shard.split("/"))
        except ValueError:
            raise ValueError(f"shard must look like 'i/n' (e.g. '0/4'); got {shard!r}") from None
    else:
        i, n = shard
    if not 0 <= i < n:
        raise ValueError(f"shard {i}/{n}: need 0 <= i < n")
    return i, n


def shard_chunks(num_samples: int, chunk_size: int, shard: tuple[int, int]) -> list[int]:
    """Chunk indices of one shard: chunks ``c`` with ``c % n == i`` (n shards partition the split)."""
    i, n = shard
    return [c for c in range(math.ceil(num_samples / chunk_size)) if c % n == i]


def _chunk_path(root: Path, c: int) -> Path:
    return root / f"chunk-{c:05d}.npz"


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _chunk_ok(path: Path) -> bool:
    try:
        with np.load(path) as z:
            return {"index", "feats", "pts", "valid", "F"} <= set(z.files)
    except Exception:  # truncated or unreadable: recompute
        return False


_META_KEYS = ("format", "model", "checkpoint", "weights", "hook", "num_samples", "chunk_size", "num_points",
              "seed", "image_hw", "dtype")


@torch.no_grad()
def weights_fingerprint(model: nn.Module) -> str:
    """A short hash of a model's weights (names, shapes, a sample of values and sums), stored in a
    cache's meta.json so that shards computed with different weights cannot be mixed."""
    import hashlib

    h = hashlib.sha1()
    for name, p in model.state_dict().items():
        v = p.detach().float().flatten()
        h.update(name.encode())
        h.update(str(tuple(p.shape)).encode())
        h.update(v[:4096].cpu().numpy().tobytes())
        h.update(np.float64(v.double().sum().item()).tobytes())
    return h.hexdigest()[:16]


def cache_features(model: Any, samples: Sequence, names: str = "auto", path: str | Path = "features",
                   *, shard: str | tuple[int, int] | None = None, chunk_size: int = 32,
                   batch_size: int = 8, num_points: int = 256, seed: int = 0,
                   image_hw: tuple[int, int] | None = None, dtype: str = "float32",
                   device: str | torch.device = "cpu", model_name: str = "", checkpoint: str = "",
                   extra: dict | None = None, progress: bool = True) -> Path:
    """Compute and store per-layer features and probing targets of ``samples`` (format above).

    Args:
        model: a :class:`~helpers.models.hooks.HookedModel` (frozen, eval mode).
        samples: an indexable sequence of PairSample (or multi-view samples with ``images``, ``K``,
            ``extrinsics``, ``depth``).
        names: ``"auto"``, ``"camera_token"`` / ``"features"``, or the hook pattern
            ``"layers.*.hook_camera_token"`` / ``"layers.*.hook_features"``.
        path: the cache directory (created).
        shard: ``"i/n"``: compute only this shard's chunks (see :func:`shard_chunks`).
        chunk_size: samples per chunk file (the unit of resumption).
        batch_size: samples per forward pass (samples of one batch must share an image size).
        num_points: correspondences kept per pair (seeded subsample; padded with ``valid=False``).
        image_hw: resize images (and K, points, F) to this size first; None keeps the native size.
        dtype: ``"float32"`` or ``"float16"`` for the stored features.
    Returns:
        ``path``. Chunks already on disk are skipped, so re-running after an interruption resumes.
    """
    from tqdm.auto import tqdm

    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    hook = hook_kind(model, {"layers.*.hook_camera_token": "camera_token",
                              "layers.*.hook_features": "features"}.get(names, names))
    n_total = len(samples)
    meta = {"format": FORMAT, "model": model_name or type(model).__name__, "checkpoint": str(checkpoint),
            "weights": weights_fingerprint(model),
            "hook": hook, "names": f"layers.*.hook_{hook}", "num_samples": n_total,
            "chunk_size": chunk_size, "num_layers": int(getattr(model, "num_layers", 0)),
            "num_points": num_points, "seed": seed, "image_hw": list(image_hw) if image_hw else None,
            "dtype": dtype, "extra": extra or {}}
    meta_path = root / "meta.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        diff = {k: (old.get(k), meta[k]) for k in _META_KEYS if old.get(k) != meta[k]}
        if diff:
            raise ValueError(f"{root} holds a different feature cache ({diff}); use another --out "
                             "directory or delete it")
    chunks = shard_chunks(n_total, chunk_size, parse_shard(shard))
    todo = [c for c in chunks if not (_chunk_path(root, c).exists() and _chunk_ok(_chunk_path(root, c)))]
    model = model.to(device)
    bar = tqdm(total=sum(min(chunk_size, n_total - c * chunk_size) for c in todo), disable=not progress,
               desc=f"features {root.name}", unit="sample")
    for c in todo:
        idx = list(range(c * chunk_size, min((c + 1) * chunk_size, n_total)))
        recs = [_sample_record(samples[k], k, num_points, seed, image_hw) for k in idx]
        feats = []
        for b0 in range(0, len(recs), batch_size):
            views = torch.stack([r.pop("views") for r in recs[b0:b0 + batch_size]]).to(device)
            feats.append(extract_layer_features(model, views, hook))
            bar.update(len(views))
        feats = torch.cat(feats).numpy().astype(dtype)
        if not meta.get("num_views"):
            meta.update(num_layers=feats.shape[1], num_views=feats.shape[2], dim=feats.shape[3],
                        pairs=[list(p) for p in recs[0]["pairs"]])
        arrays = {"index": np.asarray(idx, np.int64), "feats": feats,
                  **{k: np.stack([r[k] for r in recs]) for k in ("pts", "valid", "F", "K", "extrinsics", "image_hw")},
                  "meta": np.asarray([json.dumps(r["meta"], default=str) for r in recs])}
        _atomic_write_bytes(_chunk_path(root, c), lambda f: np.savez(f, **arrays))
        if not meta_path.exists():
            _atomic_write_bytes(meta_path, lambda f: f.write(json.dumps(meta, indent=1).encode()))
    bar.close()
    if not meta_path.exists() and chunks:   # interrupted between a chunk and meta.json: rebuild it
        with np.load(_chunk_path(root, chunks[0])) as z:
            _, n_layers, n_views, dim = z["feats"].shape
            n_pairs = z["F"].shape[1]
        pairs = [[i, j] for i in range(n_views) for j in range(i + 1, n_views)]
        meta.update(num_layers=int(n_layers), num_views=int(n_views), dim=int(dim),
                    pairs=pairs[:1] if n_pairs == 1 else pairs)
        _atomic_write_bytes(meta_path, lambda f: f.write(json.dumps(meta, indent=1).encode()))
    return root


def _sample_record(sample: Any, k: int, num_points: int, seed: int, image_hw) -> dict:
    views = sample_views(sample)
    src_hw = tuple(views.shape[-2:])
    K = _np(sample.K).astype(np.float64)
    T = _np(sample.extrinsics).astype(np.float64)
    pairs = sample_pairs(sample)
    if image_hw is not None and tuple(image_hw) != src_hw:
        views = Fnn.interpolate(views, size=tuple(image_hw), mode="bilinear", antialias=True,
                                align_corners=False).clamp(0, 1)
        Ks = []
        for v in range(len(K)):
            Kv, _ = resize_sample_geometry(K[v], np.zeros((0, 2), np.float32), src_hw, image_hw)
            Ks.append(Kv)
        pairs = [(i, j, resize_sample_geometry(K[i], pi, src_hw, image_hw)[1],
                  resize_sample_geometry(K[j], pj, src_hw, image_hw)[1]) for i, j, pi, pj in pairs]
        K = np.stack(Ks)
    rng = np.random.default_rng([seed, k])
    pts, valid, Fs = [], [], []
    for i, j, pi, pj in pairs:
        p, v = _subsample(pi, pj, num_points, rng)
        pts.append(p)
        valid.append(v)
        Fs.append(geo.fundamental_from_cameras(K[i], T[i], K[j], T[j]))
    meta = dict(getattr(sample, "meta", {}) or {})
    return {"views": views, "pts": np.stack(pts), "valid": np.stack(valid), "F": np.stack(Fs),
            "K": K, "extrinsics": T, "image_hw": np.asarray(views.shape[-2:], np.int64),
            "pairs": [(i, j) for i, j, _, _ in pairs], "meta": meta}


# ============================================================================ the loaded cache
@dataclass
class FeatureSet:
    """A split's cached features and targets, as torch tensors (shapes in the module docstring)."""

    feats: Tensor          # (N, L, S, C) float32
    pts: Tensor            # (N, Q, 2, M, 2)
    valid: Tensor          # (N, Q, M) bool
    F: Tensor              # (N, Q, 3, 3) float64
    K: Tensor              # (N, S, 3, 3) float64
    extrinsics: Tensor     # (N, S, 3, 4) float64
    image_hw: Tensor       # (N, 2)
    pairs: list[tuple[int, int]]
    hook: str = "camera_token"
    meta: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.feats.shape[0]

    @property
    def num_layers(self) -> int:
        return self.feats.shape[1]

    def subset(self, idx: Sequence[int] | Tensor) -> "FeatureSet":
        idx = torch.as_tensor(idx, dtype=torch.long)
        return FeatureSet(self.feats[idx], self.pts[idx], self.valid[idx], self.F[idx], self.K[idx],
                          self.extrinsics[idx], self.image_hw[idx], self.pairs, self.hook,
                          [self.meta[i] for i in idx.tolist()] if self.meta else [], dict(self.info))

    @classmethod
    def from_samples(cls, model: Any, samples: Sequence, hook: str = "auto", *, batch_size: int = 8,
                     num_points: int = 256, seed: int = 0, image_hw=None, device="cpu",
                     progress: bool = False) -> "FeatureSet":
        """The same content as a cache, computed in memory (for small splits)."""
        from tqdm.auto import tqdm

        kind = hook_kind(model, hook)
        recs = [_sample_record(s, k, num_points, seed, image_hw) for k, s in enumerate(samples)]
        feats = []
        for b0 in tqdm(range(0, len(recs), batch_size), disable=not progress, desc="features"):
            views = torch.stack([r.pop("views") for r in recs[b0:b0 + batch_size]]).to(device)
            feats.append(extract_layer_features(model, views, kind))
        st = {k: torch.as_tensor(np.stack([r[k] for r in recs]))
              for k in ("pts", "valid", "F", "K", "extrinsics", "image_hw")}
        return cls(torch.cat(feats), st["pts"], st["valid"], st["F"], st["K"], st["extrinsics"],
                   st["image_hw"], recs[0]["pairs"], kind, [r["meta"] for r in recs], {})


def load_features(path: str | Path, allow_partial: bool = False) -> FeatureSet:
    """Read a cache directory written by :func:`cache_features` (all shards) into a FeatureSet.

    Raises if chunks are missing (some shard has not run), unless ``allow_partial``.
    """
    root = Path(path)
    meta_path = root / "meta.json"
    if not meta_path.exists():
        raise FileNotFoundError(f"{root} is not a feature cache (no meta.json); create it with "
                                "data_scripts/cache_features.py")
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"{root}: format {meta.get('format')!r}, expected {FORMAT!r}")
    n_chunks = math.ceil(meta["num_samples"] / meta["chunk_size"])
    missing = [c for c in range(n_chunks) if not _chunk_path(root, c).exists()]
    if missing and not allow_partial:
        raise FileNotFoundError(f"{root}: {len(missing)} of {n_chunks} chunks missing (e.g. {missing[:5]}); "
                                "run the remaining shards of data_scripts/cache_features.py")
    parts: dict[str, list] = {}
    for c in range(n_chunks):
        if c in missing:
            continue
        with np.load(_chunk_path(root, c)) as z:
            for k in z.files:
                parts.setdefault(k, []).append(z[k])
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    t = {k: torch.as_tensor(cat[k]) for k in ("pts", "valid", "F", "K", "extrinsics", "image_hw")}
    return FeatureSet(torch.as_tensor(cat["feats"]).float(), t["pts"], t["valid"], t["F"], t["K"],
                      t["extrinsics"], t["image_hw"], [tuple(p) for p in meta["pairs"]], meta["hook"],
                      [json.loads(m) for m in cat["meta"]], meta)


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


@dataclass
class Targets:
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

    def __len__(self) -> int:
        return self.x1.shape[0]

    def index(self, idx: Tensor) -> "Targets":
        return Targets(*(getattr(self, k)[idx] for k in self.__dataclass_fields__))

    def to(self, device) -> "Targets":
        return Targets(*(getattr(self, k).to(device) for k in self.__dataclass_fields__))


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

    Args:
        Fn: ``(*, 3, 3)``; x1, x2: ``(*, M, 3)`` normalised homogeneous points; s: ``(*,)`` scale.
    Returns:
        ``(*, M)``, equal to ``geometry.sampson_distance(pts1_px, pts2_px, Nm^T Fn Nm)``.
    """
    Fx1 = x1 @ Fn.transpose(-1, -2)
    Ftx2 = x2 @ Fn
    num = (x2 * Fx1).sum(-1) ** 2
    den = Fx1[..., 0] ** 2 + Fx1[..., 1] ** 2 + Ftx2[..., 0] ** 2 + Ftx2[..., 1] ** 2
    return num / (den * s[..., None] ** 2).clamp_min(eps)


def rotation_6d(r: Tensor) -> Tensor:
    """Zhou et al. (CVPR 2019) 6D rotation representation ``(*, 6)`` -> ``(*, 3, 3)`` (Gram-Schmidt;
    the two vectors are the first two columns)."""
    a, b = r[..., :3], r[..., 3:6]
    c1 = Fnn.normalize(a, dim=-1)
    c2 = Fnn.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], -1)


def _skew(v: Tensor) -> Tensor:
    z = torch.zeros_like(v[..., 0])
    return torch.stack([torch.stack([z, -v[..., 2], v[..., 1]], -1),
                        torch.stack([v[..., 2], z, -v[..., 0]], -1),
                        torch.stack([-v[..., 1], v[..., 0], z], -1)], -2)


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
        Fn = Kinv[..., 1, :, :].transpose(-1, -2) @ _skew(t) @ R @ Kinv[..., 0, :, :]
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
    Inputs are standardised with the stored per-probe ``mean``/``std``.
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
        x = (x - self.mean) / self.std
        for k, (W, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, W)
            if k < len(self.weights) - 1:
                x = torch.relu(x)
        return x


@dataclass
class TrainedProbes:
    probe: StackedProbe
    head: str
    history: dict            # "train", "val": (epochs, G) mean squared Sampson (px^2)
    best_epoch: Tensor       # (G,) 0-based epoch kept by early stopping
    seconds: float


GAUGE = 0.01


def _pair_loss(probe: nn.Module, X: Tensor, tg: Targets, head: str, gauge: float = 0.0) -> Tensor:
    """(G, B) per-pair mean squared Sampson (px^2) over valid correspondences.

    ``gauge`` > 0 adds ``gauge * (|out|^2 - 1)^2``: it pins the scale of the raw output, which the
    Sampson loss of the normalised F does not see (so the minimisers are unchanged) but which
    otherwise grows under Adam and shrinks the effective learning rate (scale-invariant loss).
    """
    out = probe(X)
    Fn, _ = decode_F(out, head, tg.Kn[None].expand(X.shape[0], *tg.Kn.shape) if head == "pose" else None)
    d = sampson_px(Fn, tg.x1[None], tg.x2[None], tg.s[None])        # (G, B, M)
    loss = (d * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1)
    if gauge:
        scale = out.pow(2).sum(-1) if head == "F" else out[..., 6:9].pow(2).sum(-1)
        loss = loss + gauge * (scale - 1).pow(2)
    return loss


@torch.no_grad()
def _eval_loss(probe: nn.Module, X: Tensor, tg: Targets, head: str, batch: int = 256) -> Tensor:
    out = [(_pair_loss(probe, X[:, b:b + batch], tg.index(torch.arange(b, min(b + batch, len(tg)))), head))
           for b in range(0, len(tg), batch)]
    return torch.cat(out, 1).mean(1)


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
            for k, v in probe.state_dict().items():
                self.state[k][better] = v.detach()[better]

    def restore(self, probe: nn.Module) -> nn.Module:
        probe.load_state_dict(self.state)
        return probe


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
        gauge: weight of the scale-pinning term of :func:`_pair_loss` (not in the study; it leaves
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
    from tqdm.auto import tqdm

    if kind not in ("mlp", "linear"):
        raise ValueError(f"kind must be 'mlp' or 'linear'; got {kind!r}")
    if X.dim() != 3 or X.shape[1] != len(targets):
        raise ValueError(f"X must be (G, N, D) with N = {len(targets)} training pairs; got {tuple(X.shape)}")
    t0 = time.perf_counter()
    G, N, D = X.shape
    probe = StackedProbe(G, D, hidden if kind == "mlp" else 0, 9, seed).to(device)
    X, X_val = X.float().to(device), X_val.float().to(device)
    targets, val_targets = targets.to(device), val_targets.to(device)
    if init_F is not None:
        init = init_F.reshape(9).float()
        if head == "F":
            init = decode_F(init)[0].reshape(9)
        with torch.no_grad():
            probe.weights[-1].mul_(init_scale)
            probe.biases[-1].copy_(init.reshape(1, 1, 9).to(device))
    probe.mean.copy_(X.mean(1, keepdim=True))
    probe.std.copy_(X.std(1, keepdim=True).clamp_min(1e-6) if N > 1 else torch.ones_like(probe.std))
    if optimizer == "lbfgs":
        opt = torch.optim.LBFGS(probe.parameters(), lr=1, max_iter=20, line_search_fn="strong_wolfe")
        sched = None
    elif optimizer == "adam":
        opt = torch.optim.Adam(probe.parameters(), lr=lr)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step_size, gamma=gamma)
    else:
        raise ValueError(f"optimizer must be 'adam' or 'lbfgs'; got {optimizer!r}")
    gen = torch.Generator().manual_seed(seed)
    keep = BestPerProbe(probe, G, device)
    hist_train, hist_val = [], []
    for epoch in tqdm(range(epochs), disable=not progress, desc=f"{kind} probes x{G}"):
        perm = torch.randperm(N, generator=gen)
        total = torch.zeros(G, device=device)
        if sched is None:                  # full-batch L-BFGS: one outer step per "epoch"
            def closure():
                opt.zero_grad(set_to_none=True)
                value = _pair_loss(probe, X, targets, head, gauge).mean(1).sum()
                value.backward()
                return value
            opt.step(closure)
            with torch.no_grad():
                total = _pair_loss(probe, X, targets, head, gauge).mean(1) * N
        for b in range(0, N if sched is not None else 0, batch_size):
            idx = perm[b:b + batch_size]
            loss = _pair_loss(probe, X[:, idx.to(device)], targets.index(idx.to(device)), head, gauge).mean(1)
            opt.zero_grad(set_to_none=True)
            loss.sum().backward()          # sum over probes: each probe gets its own gradient
            opt.step()
            total += loss.detach() * len(idx)      # (includes the gauge term, ~0 after a few steps)
        if sched is not None:
            sched.step()
        val = _eval_loss(probe, X_val, val_targets, head)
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
    for b in range(0, len(targets), batch):
        idx = torch.arange(b, min(b + batch, len(targets)), device=device)
        tg = targets.index(idx)
        out = probe(X[:, idx])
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


# ============================================================================ controls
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
        d = sampson_px(Fn, tg.x1[None], tg.x2[None], tg.s[None])
        return ((d * tg.w).sum(-1) / tg.w.sum(-1).clamp_min(1)).mean(1)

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
    from helpers.models import random_weights_like

    return random_weights_like(model, seed=seed)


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
