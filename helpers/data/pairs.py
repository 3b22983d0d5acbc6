"""The one on-disk/in-memory pair format (CONTRIBUTING.md, "Pair format") and its ground truth.

A :class:`PairSample` holds two views with their cameras (OpenCV axes, camera-from-world
``T = [R | t]``), optional depth, the fundamental matrix ``F`` (``x2^T F x1 = 0``: view-1 points to
view-2 lines) and dense (synthetic, DTU) or sparse (COLMAP) correspondences.

``.npz`` files are written deterministically (fixed zip timestamps, sorted keys): the same sample
gives the same bytes, which the dataset manifests' checksums rely on.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from helpers import geometry

__all__ = ["PairSample", "dense_correspondences", "patch_correspondences", "views_from_samples",
           "write_npz_deterministic", "read_npz", "meta_to_bytes", "meta_from_bytes", "sha256",
           "write_json_atomic",
           "DIRECTIONS", "DIRECTION_LABELS", "direction_views", "batch_slices", "subsample_matches",
           "depth_visible", "pixel_to_patch"]


# --------------------------------------------------------------------------------------------
# conventions shared by every pair consumer (the one definition of each)
# --------------------------------------------------------------------------------------------

DIRECTIONS = ("12", "21")
"""The two directions of a pair: ``"12"`` view 1 (index 0) -> view 2 (index 1), ``"21"`` back."""

DIRECTION_LABELS = {"12": "F (1→2)", "21": "R (2→1)"}
"""How figures and tables name the directions (forward, reverse)."""


def direction_views(direction: str) -> tuple[int, int]:
    """``(source, target)`` view indices of a direction: ``"12"`` -> ``(0, 1)``, ``"21"`` -> ``(1, 0)``.

    Raises:
        ValueError: for anything not in :data:`DIRECTIONS`.
    """
    if direction == "12":
        return 0, 1
    if direction == "21":
        return 1, 0
    raise ValueError(f"direction must be one of {DIRECTIONS} (view 1 -> view 2 or back); got {direction!r}")


def batch_slices(n: int, size: int) -> Iterator[slice]:
    """Consecutive slices of at most ``size`` items covering ``range(n)`` (none when ``n == 0``).

    ``list(batch_slices(5, 2)) == [slice(0, 2), slice(2, 4), slice(4, 5)]``.
    """
    n, size = int(n), int(size)
    if size < 1:
        raise ValueError(f"size must be a positive integer, got {size}")
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    for start in range(0, n, size):
        yield slice(start, min(start + size, n))


def subsample_matches(pts1, pts2, n: int, rng: np.random.Generator):
    """At most ``n`` of the matches ``pts1[k] <-> pts2[k]``, drawn without replacement.

    Where there are more than ``n`` matches, ``rng.choice(len(pts1), n, replace=False)`` picks them
    (one draw from ``rng``, in the order drawn); with ``n`` or fewer all are kept in order and
    ``rng`` is not touched. Every random subsample of matched points in the package is this one.

    Args:
        pts1, pts2: ``(N, *)`` arrays, row k of one matching row k of the other.
        n: how many to keep at most.
        rng: a ``numpy.random.Generator`` (or a seed for ``np.random.default_rng``).
    Returns:
        ``pts1[idx], pts2[idx]``, each ``(min(N, n), *)``.
    """
    pts1, pts2 = np.asarray(pts1), np.asarray(pts2)
    if len(pts1) != len(pts2):
        raise ValueError(f"pts1 and pts2 must have the same length, got {len(pts1)} and {len(pts2)}")
    if len(pts1) > n:
        idx = np.random.default_rng(rng).choice(len(pts1), n, replace=False)
        return pts1[idx], pts2[idx]
    return pts1, pts2


def depth_visible(z, depth_at, rel_tol: float = 0.01, abs_tol: float = 0.0,
                  two_sided: bool = True) -> np.ndarray:
    """The depth test of visibility: is a point at camera depth ``z`` the surface a depth map shows?

    ``two_sided=True``: the depth map has a surface there (finite, > 0) and agrees with ``z``,
    ``|depth_at - z| <= rel_tol * z + abs_tol``. ``two_sided=False``: only that nothing is in front
    of the point, ``z <= depth_at * (1 + rel_tol) + abs_tol`` (an infinite ``depth_at``, no surface,
    hides nothing). Callers project a point into a view, look up the view's depth map at the
    nearest pixel (``depth_at``) and pass the point's own depth in that camera (``z``).

    Args:
        z, depth_at: ``(*)`` broadcastable arrays (camera z, same units).
    Returns:
        bool ``(*)``.
    """
    z = np.asarray(z, np.float64)
    d = np.asarray(depth_at, np.float64)
    if two_sided:
        with np.errstate(invalid="ignore"):
            return np.isfinite(d) & (d > 0) & (np.abs(d - z) <= rel_tol * z + abs_tol)
    return z <= d * (1 + rel_tol) + abs_tol


def pixel_to_patch(xy, patch_size: int, grid: tuple[int, int]) -> np.ndarray:
    """Row-major patch index of pixels, ``-1`` outside the patch grid.

    Pixel centres are at integers (CONTRIBUTING.md), so pixel ``(x, y)`` covers
    ``[x - 0.5, x + 0.5)`` and lies in patch column ``floor((x + 0.5) / patch_size)``, row
    ``floor((y + 0.5) / patch_size)``; the index is ``row * cols + col``.

    Args:
        xy: ``(*, 2)`` pixels ``(x, y)``.
        patch_size: pixels per patch side.
        grid: ``(rows, cols)`` of the patch grid.
    Returns:
        int64 ``(*)``, in ``[0, rows * cols)`` or ``-1``.

    Computed in ``xy``'s floating dtype (integers as float64), so float32 points give the float32
    rounding the dense ground truth has always used; pass float64 for the float64 rule.
    """
    xy = np.asarray(xy)
    if not np.issubdtype(xy.dtype, np.floating):
        xy = xy.astype(np.float64)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"xy must have shape (*, 2), got {xy.shape}")
    rows, cols = int(grid[0]), int(grid[1])
    c = np.floor((xy + 0.5) / patch_size).astype(np.int64)
    col, row = c[..., 0], c[..., 1]
    ok = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    return np.where(ok, row * cols + col, -1)


# --------------------------------------------------------------------------------------------
# ground-truth correspondences
# --------------------------------------------------------------------------------------------

def dense_correspondences(depth1, K1, T1, depth2, K2, T2, normals1=None, rel_tol=0.01,
                          stride: int = 1, return_occluded: bool = False):
    """Dense view-1 -> view-2 correspondences with a visibility test.

    Every view-1 pixel centre with a finite depth is lifted to 3D and projected into view 2.
    It is kept when it lands inside view 2, in front of the camera, and is *not occluded* there:
    its depth in view 2 is at most ``(1 + rel_tol)`` times view 2's rendered depth at the nearest
    pixel (something closer means the point is hidden behind it). With ``normals1`` (world frame,
    facing camera 1) points whose surface faces away from camera 2 are dropped as well.

    Returns ``pts1, pts2 (N, 2) float32``; with ``return_occluded`` also the ``(M, 2)`` view-1 pixels
    that project inside view 2 but are occluded there.
    """
    H1, W1 = depth1.shape
    H2, W2 = depth2.shape
    ys, xs = np.mgrid[0:H1:stride, 0:W1:stride]
    z = depth1[ys, xs]
    ok = np.isfinite(z) & (z > 0)
    xs, ys, z = xs[ok], ys[ok], z[ok].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], 1).astype(np.float64)
    K1, T1, K2, T2 = (np.asarray(a, np.float64) for a in (K1, T1, K2, T2))
    mm = lambda A, B: np.einsum("ij,jk->ik", A, B)  # noqa: E731  (BLAS-free: faster for (N, 3))
    Xc1 = mm(pix, np.linalg.inv(K1).T) * z[:, None]
    X = mm(Xc1 - T1[:3, 3], T1[:3, :3])           # R^T (x - t)
    Xc2 = mm(X, T2[:3, :3].T) + T2[:3, 3]
    z2 = Xc2[:, 2]
    front = z2 > 1e-9
    p2 = mm(Xc2, K2.T)
    p2 = p2[:, :2] / np.where(front, z2, 1.0)[:, None]
    inside = front & (p2[:, 0] > -0.5) & (p2[:, 0] < W2 - 0.5) & (p2[:, 1] > -0.5) & (p2[:, 1] < H2 - 0.5)
    xi = np.clip(np.round(p2[:, 0]).astype(int), 0, W2 - 1)
    yi = np.clip(np.round(p2[:, 1]).astype(int), 0, H2 - 1)
    d2 = depth2[yi, xi].astype(np.float64)
    visible = inside & depth_visible(z2, d2, rel_tol, two_sided=False)
    if normals1 is not None:
        n = normals1[ys, xs].astype(np.float64)
        C2 = -T2[:3, :3].T @ T2[:3, 3]
        visible &= np.einsum("ij,ij->i", n, C2 - X) > 0
    pts1 = np.stack([xs, ys], 1).astype(np.float32)
    out = (pts1[visible], p2[visible].astype(np.float32))
    if return_occluded:
        return out + (pts1[inside & ~visible],)
    return out


def patch_correspondences(sample: "PairSample", patch_size: int, direction: str = "12") -> np.ndarray:
    """Patch-level correspondence map, bool ``(P_src, P_tgt)``.

    ``P[i, j]`` is True when patch i of the source view contains a point whose match falls in
    patch j of the target view (several j when discretisation splits a patch's matches). Patches
    are numbered row-major over ``(H // patch_size, W // patch_size)``; pixel ``(x, y)`` lies in
    patch ``(floor((y + 0.5) / p), floor((x + 0.5) / p))`` (:func:`pixel_to_patch`). Points
    outside the patch grid are ignored. ``direction="12"``: source view 1, target view 2;
    ``"21"``: the reverse, from view 2's own dense correspondences when depth is available.
    """
    direction_views(direction)  # checks the direction
    p = int(patch_size)
    s = sample if direction == "12" else sample.swapped()
    (H1, W1), (H2, W2) = s.image_size(0), s.image_size(1)
    g1, g2 = (H1 // p, W1 // p), (H2 // p, W2 // p)
    P = np.zeros((g1[0] * g1[1], g2[0] * g2[1]), bool)
    if len(s.pts1) == 0:
        return P
    i, j = pixel_to_patch(s.pts1, p, g1), pixel_to_patch(s.pts2, p, g2)
    ok = (i >= 0) & (j >= 0)
    P[i[ok], j[ok]] = True
    return P


def views_from_samples(samples, device="cpu"):
    """Model input ``(B, 2, 3, H, W)`` float in [0, 1] from pairs with ``images (2, H, W, 3)`` uint8.

    This is the one conversion from the pair format to the views every model takes
    (``helpers.models.hooks``); all pairs of a batch must have the same image size.
    """
    sizes = {np.asarray(s.images).shape for s in samples}
    if len(sizes) != 1:
        raise ValueError(f"a batch of pairs needs one image size; got {sorted(sizes)} (render or resize "
                         "them to the model's resolution first)")
    imgs = np.stack([np.asarray(s.images) for s in samples])
    x = torch.from_numpy(imgs).to(device).permute(0, 1, 4, 2, 3).float()
    return x / 255.0 if imgs.dtype == np.uint8 else x


# --------------------------------------------------------------------------------------------
# the pair
# --------------------------------------------------------------------------------------------

@dataclass
class PairSample:
    """Two views and their ground truth (numpy). Shapes as in CONTRIBUTING.md "Pair format".

    ``images`` may be None (a COLMAP model without its images), ``depth`` None for sparse data.
    ``normals (2, H, W, 3)`` and ``ids (2, H, W)`` are optional extras of synthetic pairs.
    """

    images: np.ndarray | None          # (2, H, W, 3) uint8
    K: np.ndarray                      # (2, 3, 3) intrinsics (pixels)
    extrinsics: np.ndarray             # (2, 3, 4) camera-from-world [R | t]
    depth: np.ndarray | None           # (2, H, W) float32 z-depth; inf / 0 where no surface
    F: np.ndarray                      # (3, 3) x2^T F x1 = 0
    pts1: np.ndarray                   # (N, 2) float32 points of view 1 (dense: pixel centres also seen in view 2)
    pts2: np.ndarray                   # (N, 2) float32 their matches in view 2
    meta: dict[str, Any] = field(default_factory=dict)   # scene id, category, config, focal_mm, angle_deg, ...
    normals: np.ndarray | None = None  # (2, H, W, 3) world-frame unit normals (synthetic)
    ids: np.ndarray | None = None      # (2, H, W) 0 background, 1 floor, 2 + k object instance k (synthetic)

    # ---- derived ground truth
    @property
    def R(self) -> np.ndarray:
        return self.extrinsics[:, :3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.extrinsics[:, :3, 3]

    @property
    def E(self) -> np.ndarray:
        """Essential matrix ``E = K2^T F K1`` (``x2n^T E x1n = 0`` in normalised coordinates)."""
        return self.K[1].T @ self.F @ self.K[0]

    def image_size(self, view: int):
        """``(H, W)`` of view ``view``."""
        if self.images is not None:
            return tuple(self.images[view].shape[:2])
        if self.depth is not None:
            return tuple(self.depth[view].shape)
        return tuple(self.meta["image_size"][view])

    @property
    def angle_deg(self) -> float:
        """Angle in degrees between the optical axes of the two cameras."""
        return float(geometry.camera_angle_deg(self.extrinsics[0], self.extrinsics[1]))

    def sampson(self) -> np.ndarray:
        """Sampson distance (the root, px) of the stored correspondences under the stored F, ``(N,)``."""
        return geometry.sampson_distance(self.pts1, self.pts2, self.F, squared=False)

    def swapped(self) -> "PairSample":
        """The reverse direction (view 2 first). Dense correspondences are recomputed from view
        2's depth (its own pixel centres); sparse ones are swapped."""
        flip = (lambda a: None if a is None else a[::-1].copy())
        if self.depth is not None and self.depth.ndim == 3 and self.depth.shape[1] > 1:
            n2 = None if self.normals is None else self.normals[1]
            p1, p2 = dense_correspondences(self.depth[1], self.K[1], self.extrinsics[1],
                                           self.depth[0], self.K[0], self.extrinsics[0], n2)
        else:
            p1, p2 = self.pts2.copy(), self.pts1.copy()
        meta = dict(self.meta, direction="21" if self.meta.get("direction", "12") == "12" else "12",
                    n_corr=int(len(p1)))
        if "image_size" in meta:
            meta["image_size"] = list(meta["image_size"])[::-1]
        return PairSample(flip(self.images), flip(self.K), flip(self.extrinsics), flip(self.depth),
                          self.F.T.copy(), p1, p2, meta, flip(self.normals), flip(self.ids))

    # ---- serialisation
    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("images", "K", "extrinsics", "depth", "F", "pts1",
                                           "pts2", "normals", "ids")}
        d = {k: v for k, v in d.items() if v is not None}
        d["meta"] = self.meta
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PairSample":
        meta = d.get("meta", {})
        if isinstance(meta, (bytes, np.ndarray)):
            meta = meta_from_bytes(meta)
        return cls(images=d.get("images"), K=np.asarray(d["K"]), extrinsics=np.asarray(d["extrinsics"]),
                   depth=d.get("depth"), F=np.asarray(d["F"]), pts1=np.asarray(d["pts1"]),
                   pts2=np.asarray(d["pts2"]), meta=dict(meta), normals=d.get("normals"),
                   ids=d.get("ids"))

    def to_npz(self, path, compress: bool = True) -> Path:
        """Write deterministically (atomic: a temporary file, then ``os.replace``)."""
        d = self.to_dict()
        d["meta"] = meta_to_bytes(self.meta)
        return write_npz_deterministic(path, d, compress)

    @classmethod
    def from_npz(cls, path) -> "PairSample":
        return cls.from_dict(read_npz(path))


def meta_to_bytes(meta: dict) -> np.ndarray:
    """``meta`` as uint8 ``(L,)`` sorted-key JSON (numpy values as plain numbers): how a sample's
    meta is stored inside its ``.npz``."""
    return np.frombuffer(json.dumps(_jsonable(meta), sort_keys=True).encode(), np.uint8)


def meta_from_bytes(buf) -> dict:
    """The inverse of :func:`meta_to_bytes`."""
    return json.loads(bytes(np.asarray(buf)).decode())


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def write_npz_deterministic(path, arrays: dict, compress: bool = True) -> Path:
    """``np.savez`` with fixed zip timestamps and sorted keys, written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(tmp, "w", compression=mode) as zf:
        for k in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[k]), allow_pickle=False)
            info = zipfile.ZipInfo(k + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = mode
            for attr in ("compress_level", "_compresslevel"):  # fast deflate (Python 3.13 / 3.11 name)
                if attr in type(info).__slots__:
                    setattr(info, attr, 1)
                    break
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)
    return path


def read_npz(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def sha256(path) -> str:
    """Hex sha256 of a file (the checksum pair-folder manifests record)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_json_atomic(path, obj: dict) -> None:
    """Write ``obj`` as indented sorted-key JSON (non-JSON values via ``str``), atomically: a
    temporary file, then ``os.replace`` (a manifest is never half written)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)
