"""The probing experiment's feature cache: per sample, one vector per layer and view of a frozen model, plus
the correspondences, F and cameras the probes' loss needs (:mod:`helpers.experiments.probing`).

:func:`cache_features` writes a split to disk in shards (resumable, atomic); :func:`load_features` reads it
back as a :class:`FeatureSet`; :meth:`FeatureSet.from_samples` computes the same in memory for small splits.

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

import hashlib
import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as Fnn
from torch import Tensor, nn
from tqdm.auto import tqdm

from helpers import geometry as geo
from helpers.data.pairs import batch_slices, depth_visible, subsample_matches

FORMAT = "probing-features/1"

__all__ = [
    "FORMAT", "FeatureSet", "hook_kind", "sample_views", "sample_pairs", "correspondences_from_depth",
    "resize_sample_geometry", "extract_layer_features", "cache_features", "load_features", "parse_shard",
    "shard_chunks", "weights_fingerprint",
]


# ============================================================================ samples -> targets
def _np(x: Any) -> np.ndarray:
    """An array of a sample's field, which may be a tensor, an array or a list."""
    return np.asarray(geo.to_numpy(x))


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
    ok = inside & depth_visible(Xj[2], dj, rel_tol)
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


def _padded_subsample(pi: np.ndarray, pj: np.ndarray, m: int, rng: np.random.Generator):
    """``m`` of the matches (:func:`helpers.data.pairs.subsample_matches`) as ``(2, m, 2)`` points and
    ``(m,)`` valid flags, padded with zeros / False where the pair has fewer."""
    a, b = subsample_matches(pi, pj, m, rng)
    out = np.zeros((2, m, 2), np.float32)
    valid = np.zeros(m, bool)
    out[0, :len(a)], out[1, :len(b)] = a, b
    valid[:len(a)] = True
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
def extract_layer_features(model: Any, views: Tensor, hook: str = "auto",
                           return_prediction: bool = False) -> Tensor | tuple[Tensor, Any]:
    """Per-layer vectors of every view: ``(B, S, 3, H, W)`` -> ``(B, L, S, C)`` float32.

    ``hook="camera_token"`` reads ``layers.{i}.hook_camera_token`` ``(B, S, C)``;
    ``"features"`` averages ``layers.{i}.hook_features`` ``(B, S, P, C)`` over patches (DUSt3R);
    ``"auto"`` picks the camera token where the model has one. The hooks only read, so the forward
    pass is the model's own: ``return_prediction=True`` returns ``(features, prediction)``, the
    :class:`~helpers.models.hooks.Prediction` of the same pass (no second pass to score the cameras).
    """
    kind = hook_kind(model, hook)
    if kind == "camera_token":
        name, reduce = "layers.*.hook_camera_token", lambda x, n: x.detach().float().cpu()
    else:
        name, reduce = "layers.*.hook_features", lambda x, n: x.detach().float().mean(2).cpu()
    pred, trace = model.run_with_trace(views, name, reduce=reduce)
    feats = trace.stack(name).transpose(0, 1).contiguous()         # (L, B, S, C) -> (B, L, S, C)
    return (feats, pred) if return_prediction else feats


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
        for sl in batch_slices(len(recs), batch_size):
            views = torch.stack([r.pop("views") for r in recs[sl]]).to(device)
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


def _resized(views: Tensor, image_hw) -> Tensor:
    """Views ``(S, 3, H, W)`` resized to ``image_hw`` when it is given and differs."""
    if image_hw is not None and tuple(image_hw) != tuple(views.shape[-2:]):
        views = Fnn.interpolate(views, size=tuple(image_hw), mode="bilinear", antialias=True,
                                align_corners=False).clamp(0, 1)
    return views


def _features(model: Any, views: Sequence[Tensor], kind: str, batch_size: int, device, progress: bool) -> Tensor:
    """:func:`extract_layer_features` of a list of ``(S, 3, H, W)`` views, in batches: ``(N, L, S, C)``."""
    feats = []
    for sl in tqdm(list(batch_slices(len(views), batch_size)), disable=not progress, desc="features"):
        feats.append(extract_layer_features(model, torch.stack(views[sl]).to(device), kind))
    return torch.cat(feats)


def _sample_record(sample: Any, k: int, num_points: int, seed: int, image_hw) -> dict:
    views = sample_views(sample)
    src_hw = tuple(views.shape[-2:])
    views = _resized(views, image_hw)
    K = _np(sample.K).astype(np.float64)
    T = _np(sample.extrinsics).astype(np.float64)
    pairs = sample_pairs(sample)
    if image_hw is not None and tuple(image_hw) != src_hw:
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
        p, v = _padded_subsample(pi, pj, num_points, rng)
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
        kind = hook_kind(model, hook)
        recs = [_sample_record(s, k, num_points, seed, image_hw) for k, s in enumerate(samples)]
        feats = _features(model, [r.pop("views") for r in recs], kind, batch_size, device, progress)
        st = {k: torch.as_tensor(np.stack([r[k] for r in recs]))
              for k in ("pts", "valid", "F", "K", "extrinsics", "image_hw")}
        return cls(feats, st["pts"], st["valid"], st["F"], st["K"], st["extrinsics"],
                   st["image_hw"], recs[0]["pairs"], kind, [r["meta"] for r in recs], {})

    def with_model(self, model: Any, samples: Sequence, *, batch_size: int = 8, image_hw=None, device="cpu",
                   progress: bool = False) -> "FeatureSet":
        """This set with ``model``'s features (e.g. the random-weights twin's) of ``samples``, the samples
        it was made from (in order, same ``image_hw``): the targets and correspondences are reused, not
        recomputed. Equals ``FeatureSet.from_samples(model, samples, ...)`` with this set's arguments."""
        if len(samples) != len(self):
            raise ValueError(f"with_model needs the {len(self)} samples this set was made from; got {len(samples)}")
        feats = _features(model, [_resized(sample_views(s), image_hw) for s in samples], hook_kind(model, self.hook),
                          batch_size, device, progress)
        return replace(self, feats=feats, meta=list(self.meta), info=dict(self.info))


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
