"""The one on-disk/in-memory pair format (CONTRIBUTING.md, "Pair format") and its ground truth.

A :class:`PairSample` holds two views with their cameras (OpenCV axes, camera-from-world
``T = [R | t]``), optional depth, the fundamental matrix ``F`` (``x2^T F x1 = 0``: view-1 points to
view-2 lines) and dense (synthetic, DTU) or sparse (COLMAP) correspondences.

``.npz`` files are written deterministically (fixed zip timestamps, sorted keys): the same sample
gives the same bytes, which the dataset manifests' checksums rely on.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["PairSample", "dense_correspondences", "patch_correspondences", "fundamental_np",
           "sampson_np", "camera_angle_np", "write_npz_deterministic", "read_npz"]


# --------------------------------------------------------------------------------------------
# numpy conveniences over helpers.geometry (the one implementation, torch, batched)
# --------------------------------------------------------------------------------------------

def fundamental_np(K1, T1, K2, T2) -> np.ndarray:
    """F with ``x2^T F x1 = 0`` from two cameras (float64, unit Frobenius norm, sign fixed)."""
    from helpers import geometry
    return np.asarray(geometry.fundamental_from_cameras(*(np.asarray(a, np.float64) for a in (K1, T1, K2, T2))))


def sampson_np(pts1, pts2, F) -> np.ndarray:
    """Sampson distance (the root, px) of correspondences ``(N, 2)`` under F."""
    from helpers import geometry
    if len(pts1) == 0:
        return np.zeros(0)
    d2 = geometry.sampson_distance(np.asarray(pts1, np.float64), np.asarray(pts2, np.float64),
                                   np.asarray(F, np.float64))
    return np.sqrt(np.asarray(d2))


def camera_angle_np(T1, T2) -> float:
    """Angle in degrees between the optical axes of two cameras."""
    from helpers import geometry
    return float(geometry.camera_angle_deg(np.asarray(T1, np.float64), np.asarray(T2, np.float64)))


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
    visible = inside & (z2 <= d2 * (1 + rel_tol))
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
    patch ``(floor((y + 0.5) / p), floor((x + 0.5) / p))`` (pixel centres at integers). Points
    outside the patch grid are ignored. ``direction="12"``: source view 1, target view 2;
    ``"21"``: the reverse, from view 2's own dense correspondences when depth is available.
    """
    if direction not in ("12", "21"):
        raise ValueError(f"direction must be '12' or '21', got {direction!r}")
    p = int(patch_size)
    s = sample if direction == "12" else sample.swapped()
    (H1, W1), (H2, W2) = s.image_size(0), s.image_size(1)
    g1, g2 = (H1 // p, W1 // p), (H2 // p, W2 // p)
    P = np.zeros((g1[0] * g1[1], g2[0] * g2[1]), bool)
    if len(s.pts1) == 0:
        return P
    c1 = np.floor((s.pts1 + 0.5) / p).astype(int)
    c2 = np.floor((s.pts2 + 0.5) / p).astype(int)
    ok = (c1[:, 0] < g1[1]) & (c1[:, 1] < g1[0]) & (c2[:, 0] >= 0) & (c2[:, 1] >= 0) \
        & (c2[:, 0] < g2[1]) & (c2[:, 1] < g2[0]) & (c1[:, 0] >= 0) & (c1[:, 1] >= 0)
    i = c1[ok, 1] * g1[1] + c1[ok, 0]
    j = c2[ok, 1] * g2[1] + c2[ok, 0]
    P[i, j] = True
    return P


def views_from_samples(samples, device="cpu"):
    """Model input ``(B, 2, 3, H, W)`` float in [0, 1] from pairs with ``images (2, H, W, 3)`` uint8.

    This is the one conversion from the pair format to the views every model takes
    (``helpers.models.hooks``); all pairs of a batch must have the same image size.
    """
    import torch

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

    images: np.ndarray | None
    K: np.ndarray
    extrinsics: np.ndarray
    depth: np.ndarray | None
    F: np.ndarray
    pts1: np.ndarray
    pts2: np.ndarray
    meta: dict = field(default_factory=dict)
    normals: np.ndarray | None = None
    ids: np.ndarray | None = None

    # ---- derived ground truth
    @property
    def R(self) -> np.ndarray:
        return self.extrinsics[:, :3, :3]

    @property
    def t(self) -> np.ndarray:
        return self.extrinsics[:, :3, 3]

    @property
    def F21(self) -> np.ndarray:
        """F of the reverse direction: ``x1^T F21 x2 = 0``."""
        return self.F.T

    @property
    def E(self) -> np.ndarray:
        """Essential matrix ``E = K2^T F K1`` (``x2n^T E x1n = 0`` in normalised coordinates)."""
        return self.K[1].T @ self.F @ self.K[0]

    def relative_pose(self):
        """``(R, t)`` of camera 2 w.r.t. camera 1: ``x_cam2 = R x_cam1 + t``."""
        T1, T2 = self.extrinsics.astype(np.float64)
        R = T2[:, :3] @ T1[:, :3].T
        return R, T2[:, 3] - R @ T1[:, 3]

    def image_size(self, view: int):
        """``(H, W)`` of view ``view``."""
        if self.images is not None:
            return tuple(self.images[view].shape[:2])
        if self.depth is not None:
            return tuple(self.depth[view].shape)
        return tuple(self.meta["image_size"][view])

    @property
    def angle_deg(self) -> float:
        return camera_angle_np(self.extrinsics[0], self.extrinsics[1])

    def sampson(self) -> np.ndarray:
        """Sampson distance (px) of the stored correspondences under the stored F."""
        return sampson_np(self.pts1, self.pts2, self.F)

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
            meta = json.loads(bytes(np.asarray(meta)).decode())
        return cls(images=d.get("images"), K=np.asarray(d["K"]), extrinsics=np.asarray(d["extrinsics"]),
                   depth=d.get("depth"), F=np.asarray(d["F"]), pts1=np.asarray(d["pts1"]),
                   pts2=np.asarray(d["pts2"]), meta=dict(meta), normals=d.get("normals"),
                   ids=d.get("ids"))

    def to_npz(self, path, compress: bool = True) -> Path:
        """Write deterministically (atomic: a temporary file, then ``os.replace``)."""
        d = self.to_dict()
        d["meta"] = np.frombuffer(json.dumps(_jsonable(self.meta), sort_keys=True).encode(), np.uint8)
        return write_npz_deterministic(path, d, compress)

    @classmethod
    def from_npz(cls, path) -> "PairSample":
        return cls.from_dict(read_npz(path))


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
