"""Real multi-view datasets into the pair format: COLMAP models (ETH3D, MipNeRF360), Middlebury
``*_par.txt`` sets, DTU (MVSNet cameras + depth), and pair sampling by angular distance.

Every loader returns :class:`Views` (all cameras of one scene, in the book's conventions);
``views.pair(i, j)`` makes a :class:`PairSample`, the whole frame or (``size=``) the centred square
resized to a model's input size. Correspondences are

* dense and visibility-checked where depth exists (DTU: MVSNet depth maps, as the study),
* sparse where only a COLMAP model exists (the observations of the 3D points both images see).

The study bins pairs by the angle between the optical axes, upper bin edges 15, 30, ..., 120 deg,
and samples per scene 75 pairs per bin (DTU) or 100 (MipNeRF360); ETH3D keeps all pairs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from helpers import geometry
from helpers.data.pairs import PairSample, dense_correspondences
from helpers.data.real.middlebury import _par_file, read_middlebury_par, read_rgb

__all__ = ["ANGLE_BINS", "PAIRS_PER_BIN", "Views", "pair_angles", "bin_pairs_by_angle",
           "sample_pairs_by_angle", "load_colmap", "load_middlebury", "read_dtu_cam", "write_dtu_cam",
           "read_pfm", "write_pfm", "load_dtu", "pair_angle_histogram", "centre_square",
           "window_intrinsics", "to_window", "inside", "resample", "dtu_cam_image_size", "DTU_VAL", "DTU_TEST",
           "DENSE_DEPTH", "SPARSE_TRACKS"]

ANGLE_BINS = (15, 30, 45, 60, 75, 90, 105, 120)
PAIRS_PER_BIN = {"dtu": 75, "mipnerf360": 100}

#: how the two kinds of ground-truth correspondences are named in the pairs' meta
DENSE_DEPTH = "dense, from the MVSNet depth maps (visibility-checked)"
SPARSE_TRACKS = "sparse: the COLMAP 3D points (points3D tracks) both images observe"


# --------------------------------------------------------------------------------------------
# pair selection by angle
# --------------------------------------------------------------------------------------------

def pair_angles(extrinsics) -> np.ndarray:
    """``(N, N)`` angles (deg) between the optical axes of all cameras ``(N, 3, 4)``."""
    z = np.asarray(extrinsics, np.float64)[:, 2, :3]
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(z @ z.T, -1, 1)))


def bin_pairs_by_angle(extrinsics, bins=ANGLE_BINS, min_angle: float = 0.0) -> dict:
    """``{upper edge: [(i, j), ...]}`` with ``i < j``: bin ``b`` holds angles in
    ``(previous edge, b]`` (the first bin starts at ``min_angle``, exclusive)."""
    A = pair_angles(extrinsics)
    i, j = np.triu_indices(len(A), 1)
    a = A[i, j]
    edges = [min_angle] + list(bins)
    out = {}
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (a > lo) & (a <= hi)
        out[hi] = list(zip(i[sel].tolist(), j[sel].tolist()))
    return out


def sample_pairs_by_angle(extrinsics, per_bin: int = 75, bins=ANGLE_BINS, seed: int = 0,
                          min_angle: float = 0.0) -> list[tuple[int, int]]:
    """At most ``per_bin`` pairs from each angle bin, uniformly without replacement (seeded)."""
    rng = np.random.default_rng(seed)
    out = []
    for hi, pairs in bin_pairs_by_angle(extrinsics, bins, min_angle).items():
        if len(pairs) > per_bin:
            pairs = [pairs[k] for k in sorted(rng.choice(len(pairs), per_bin, replace=False))]
        out += pairs
    return out


def pair_angle_histogram(angles, bins=ANGLE_BINS):
    """Counts of ``angles`` per bin ``(previous edge, edge]`` (first bin from 0)."""
    edges = [0.0] + list(bins)
    a = np.asarray(angles, float)
    return np.array([int(((a > lo) & (a <= hi)).sum()) for lo, hi in zip(edges[:-1], edges[1:])])


# --------------------------------------------------------------------------------------------
# a window of a frame, resized (pixel centres at integers, CONTRIBUTING.md)
# --------------------------------------------------------------------------------------------

def _scale_K(K, sx, sy):
    """Intrinsics after resizing an image by (sx, sy), with pixel centres at integers."""
    K = np.array(K, np.float64)
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def centre_square(hw) -> tuple[int, int, int, int]:
    """The centred square window ``(x0, y0, side, side)`` of an ``(H, W)`` frame, ``side = min(H, W)``."""
    H, W = (int(v) for v in hw)
    s = min(H, W)
    return (W - s) // 2, (H - s) // 2, s, s


def window_intrinsics(K, window, out_hw) -> np.ndarray:
    """``K (3, 3)`` of the image made by cutting ``window = (x0, y0, w, h)`` (pixels ``x0 .. x0+w-1``,
    ``y0 .. y0+h-1``) out of a frame and resizing it to ``out_hw = (H', W')``: the cut shifts the
    principal point by ``(-x0, -y0)``, the resize scales ``fx`` and ``cx + 1/2`` by ``W'/w`` (``fy``,
    ``cy + 1/2`` by ``H'/h``), since pixel centres sit at integers."""
    x0, y0, w, h = window
    Kc = np.array(K, np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    return _scale_K(Kc, out_hw[1] / w, out_hw[0] / h)


def to_window(pts, window, out_hw) -> np.ndarray:
    """Frame pixel coordinates ``(N, 2)`` -> the resized window's (as :func:`window_intrinsics`)."""
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    x0, y0, w, h = window
    return np.stack([(p[:, 0] - x0 + 0.5) * out_hw[1] / w - 0.5, (p[:, 1] - y0 + 0.5) * out_hw[0] / h - 0.5], 1)


def inside(p, hw) -> np.ndarray:
    """bool ``(N,)``: which points ``(N, 2)`` lie in an ``hw = (H, W)`` image (pixel centres at integers,
    so its area is ``(-0.5, W - 0.5) x (-0.5, H - 0.5)``)."""
    return (p[:, 0] > -0.5) & (p[:, 0] < hw[1] - 0.5) & (p[:, 1] > -0.5) & (p[:, 1] < hw[0] - 0.5)


def resample(raster, frame_hw, window, out_hw, nearest: bool = False) -> np.ndarray:
    """``window`` of a frame of size ``frame_hw`` (the size the intrinsics refer to), resized to
    ``out_hw``, from a raster ``(Hr, Wr[, C])`` that covers the whole frame at its own resolution
    (an image file of another size, a depth map). ``nearest``: the raster pixel nearest each output
    pixel centre (depth: surfaces are not mixed); else area averaging (images)."""
    Hr, Wr = raster.shape[:2]
    H, W = frame_hw
    if abs((Wr / Hr) / (W / H) - 1) > 0.01 + 1 / Hr + 1 / Wr:  # allow a downscaled copy's rounded sizes
        raise ValueError(f"a {Wr}x{Hr} raster does not cover a {W}x{H} camera frame (other aspect ratio): "
                         "the image or depth map does not belong to these intrinsics")
    x0, y0, w, h = window
    oh, ow = out_hw
    sx, sy = Wr / W, Hr / H
    ax, bx = w / ow * sx, (x0 + 0.5 * w / ow) * sx - 0.5    # output pixel u -> raster coordinate ax u + bx
    ay, by = h / oh * sy, (y0 + 0.5 * h / oh) * sy - 0.5
    if nearest:
        xi = np.clip(np.floor(ax * np.arange(ow) + bx + 0.5).astype(int), 0, Wr - 1)
        yi = np.clip(np.floor(ay * np.arange(oh) + by + 0.5).astype(int), 0, Hr - 1)
        return raster[yi[:, None], xi[None, :]]
    r = [x0 * sx, y0 * sy, w * sx, h * sy]
    if all(abs(v - round(v)) < 1e-6 for v in r):  # whole raster pixels: cut, then average
        rx0, ry0, rw, rh = (int(round(v)) for v in r)
        cut = raster[ry0:ry0 + rh, rx0:rx0 + rw]
        return cut if cut.shape[:2] == (oh, ow) else cv2.resize(np.ascontiguousarray(cut), (ow, oh),
                                                                 interpolation=cv2.INTER_AREA)
    if ax > 1 or ay > 1:  # average down to about the output's pixel size, then interpolate the sub-pixel rest
        iw, ih = max(1, round(Wr / max(ax, 1))), max(1, round(Hr / max(ay, 1)))
        raster = cv2.resize(np.ascontiguousarray(raster), (iw, ih), interpolation=cv2.INTER_AREA)
        ax, bx, ay, by = ax * iw / Wr, (bx + 0.5) * iw / Wr - 0.5, ay * ih / Hr, (by + 0.5) * ih / Hr - 0.5
    M = np.array([[ax, 0.0, bx], [0.0, ay, by]])
    return cv2.warpAffine(np.ascontiguousarray(raster), M, (ow, oh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


# --------------------------------------------------------------------------------------------
# a scene's views
# --------------------------------------------------------------------------------------------

@dataclass
class Views:
    """All cameras of one scene. ``K (N, 3, 3)``, ``extrinsics (N, 3, 4)`` camera-from-world,
    ``sizes (N, 2)`` (H, W) the intrinsics refer to. Optional per view: image paths (any resolution
    covering the frame), depth (a loader ``k -> (h, w)``, 0 = no surface), and sparse observations
    ``{point id: (x, y)}`` (pixel centres at integers). ``meta["correspondences"]`` names their kind."""

    names: list
    K: np.ndarray
    extrinsics: np.ndarray
    sizes: np.ndarray
    image_paths: list | None = None
    depth_loader: object = None
    observations: list | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):  # a view recurs in many pairs: keep its recent rasters
        self._raster = functools.lru_cache(maxsize=64)(self._load_raster)
        self._depth = functools.lru_cache(maxsize=64)(lambda k: np.asarray(self.depth_loader(k), np.float32))

    def __len__(self):
        return len(self.names)

    def sample_pairs(self, per_bin: int | None = None, bins=ANGLE_BINS, seed: int = 0):
        """Pairs by angle bins (``per_bin=None``: every pair up to the last bin edge)."""
        if per_bin is None:
            return [p for ps in bin_pairs_by_angle(self.extrinsics, bins).values() for p in ps]
        return sample_pairs_by_angle(self.extrinsics, per_bin, bins, seed)

    def pair_id(self, i: int, j: int) -> str:
        """``<name i>__<name j>`` without extensions (whole names where stems repeat in the scene)."""
        stems = [Path(n).stem for n in self.names]
        ids = stems if len(set(stems)) == len(stems) else [n.replace("/", "_") for n in self.names]
        return f"{ids[i]}__{ids[j]}"

    def _load_raster(self, k: int, kind: str, window, out_hw):
        frame = tuple(int(v) for v in self.sizes[k])
        if kind == "depth":
            return resample(self._depth(k), frame, window, out_hw, nearest=True)
        return resample(read_rgb(self.image_paths[k]), frame, window, out_hw)

    def _geometry(self, k: int, max_side, size):
        """``(window, out_hw)`` of view ``k``: the centred square resized to ``size``, or the whole
        frame at the depth maps' resolution (else the cameras'), longer side at most ``max_side``."""
        H, W = (int(v) for v in self.sizes[k])
        if size is not None:
            return centre_square((H, W)), (int(size), int(size))
        h, w = self._depth(k).shape[:2] if self.depth_loader is not None else (H, W)
        s = 1.0 if max_side is None else max_side / max(h, w)
        if s < 1:
            h, w = int(round(h * s)), int(round(w * s))
        return (0, 0, W, H), (int(h), int(w))

    def pair(self, i: int, j: int, max_side: int | None = None, load_images: bool = True,
             size: int | None = None) -> PairSample:
        """PairSample of views ``i, j``.

        ``size``: each view's centred square (side ``min(H, W)``) resized to ``size x size``, the
        models' input (K follows: :func:`window_intrinsics`). Without it: the whole frame (at the
        depth maps' resolution where there are depth maps), longer side shrunk to ``max_side``.
        Correspondences: dense from depth at the output resolution, or the shared COLMAP
        observations mapped into the output pixels (kept where inside both views).
        """
        ks = (i, j)
        geo = [self._geometry(k, max_side, size) for k in ks]
        K = np.stack([window_intrinsics(self.K[k], *g) for k, g in zip(ks, geo)])
        T = np.stack([self.extrinsics[i], self.extrinsics[j]]).astype(np.float64)
        sizes = [g[1] for g in geo]
        images = None
        if load_images and self.image_paths is not None and all(Path(self.image_paths[k]).is_file() for k in ks):
            ims = [self._raster(k, "image", *g) for k, g in zip(ks, geo)]
            images = np.stack(ims) if sizes[0] == sizes[1] else np.array(ims, dtype=object)
        depth = None
        if self.depth_loader is not None:
            d = [np.where(x > 0, x, np.inf).astype(np.float32) for x in (self._raster(k, "depth", *g)
                                                                         for k, g in zip(ks, geo))]
            pts1, pts2 = dense_correspondences(d[0], K[0], T[0], d[1], K[1], T[1])
            depth = np.stack(d) if d[0].shape == d[1].shape else None
        elif self.observations is not None:
            o1, o2 = self.observations[i], self.observations[j]
            common = sorted(set(o1) & set(o2))
            p1 = to_window(np.array([o1[c] for c in common]).reshape(-1, 2), *geo[0])
            p2 = to_window(np.array([o2[c] for c in common]).reshape(-1, 2), *geo[1])
            full = all(g[0] == (0, 0, int(self.sizes[k][1]), int(self.sizes[k][0])) for k, g in zip(ks, geo))
            keep = np.ones(len(p1), bool) if full else inside(p1, sizes[0]) & inside(p2, sizes[1])
            pts1, pts2 = p1[keep].astype(np.float32), p2[keep].astype(np.float32)
        else:
            pts1 = pts2 = np.zeros((0, 2), np.float32)
        F = geometry.fundamental_from_cameras(K[0], T[0], K[1], T[1]).astype(np.float32)
        scene = str(self.meta.get("scene", ""))
        meta = dict(self.meta, names=[self.names[i], self.names[j]], views=[int(i), int(j)],
                    angle_deg=round(float(geometry.camera_angle_deg(T[0], T[1])), 4),
                    image_size=[list(sizes[0]), list(sizes[1])], n_corr=int(len(pts1)), direction="12",
                    pair_id=self.pair_id(i, j))
        meta.setdefault("category", scene)
        meta.setdefault("instance", 0)
        if size is not None:
            meta.update(square=int(size), window=[list(geo[0][0]), list(geo[1][0])])
        return PairSample(images, K.astype(np.float32), T.astype(np.float32), depth, F, pts1, pts2, meta)


# --------------------------------------------------------------------------------------------
# COLMAP (ETH3D, MipNeRF360, any sparse model)
# --------------------------------------------------------------------------------------------

COLMAP_HINT = ("a COLMAP model folder (cameras.txt/images.txt/points3D.txt or the .bin files): "
               "ETH3D high-res: <scene>/dslr_calibration_undistorted/; MipNeRF360: <scene>/sparse/0/")
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")


def load_colmap(model_dir, image_dir=None, name: str | None = None) -> Views:
    """A COLMAP model (via pycolmap) as Views; images at ``image_dir / <image name>``.

    COLMAP's pixel origin is the corner of the first pixel; the book's (OpenCV) is its centre:
    principal points and observations are shifted by -0.5 px here. Distortion parameters of
    non-pinhole models are ignored; ``meta["distorted_views"]`` counts the views whose camera has
    non-zero ones (the converters refuse those: use undistorted models).
    """
    import pycolmap  # optional, heavy: only COLMAP users need it

    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"{model_dir} not found: expected {COLMAP_HINT}")
    rec = pycolmap.Reconstruction(str(model_dir))
    ids = sorted(rec.images, key=lambda k: rec.images[k].name)
    names, Ks, Ts, sizes, obs, models, distorted = [], [], [], [], [], set(), 0
    for k in ids:
        im = rec.images[k]
        cam = rec.cameras[im.camera_id]
        K = np.array(cam.calibration_matrix(), np.float64)
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        pose = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        Ts.append(np.array(pose.matrix(), np.float64))
        Ks.append(K)
        names.append(im.name)
        sizes.append((cam.height, cam.width))
        model = str(cam.model).split(".")[-1]
        models.add(model)
        extra = np.asarray(cam.params, np.float64)[list(cam.extra_params_idxs())]
        distorted += int(model not in PINHOLE_MODELS and bool(np.any(extra != 0)))
        o = {}
        for p in im.points2D:
            if p.has_point3D():
                o[int(p.point3D_id)] = (float(p.xy[0]) - 0.5, float(p.xy[1]) - 0.5)
        obs.append(o)
    paths = None
    if image_dir is not None:
        paths = [str(Path(image_dir) / n) for n in names]
    return Views(names, np.stack(Ks), np.stack(Ts), np.array(sizes), paths, None, obs,
                 {"dataset": name or "colmap", "scene": model_dir.name, "camera_models": sorted(models),
                  "distorted_views": distorted, "correspondences": SPARSE_TRACKS})


# --------------------------------------------------------------------------------------------
# Middlebury multi-view (*_par.txt), on top of helpers.data.real.middlebury
# --------------------------------------------------------------------------------------------

def load_middlebury(path) -> Views:
    """A Middlebury multi-view set (folder with ``*_par.txt`` and the PNGs) as Views.
    Views sharing a camera centre (templeSparseRing's first and last) are kept; pair them with
    care (no baseline: F is undefined)."""
    par = _par_file(path)
    cams = read_middlebury_par(par)
    names = list(cams)
    K = np.stack([cams[n][0] for n in names])
    T = np.stack([np.concatenate([cams[n][1], cams[n][2][:, None]], 1) for n in names])
    paths = [str(par.parent / n) for n in names]
    sizes = []
    for p in paths:
        sizes.append(read_rgb(p).shape[:2] if Path(p).is_file() else (480, 640))
    return Views(names, K, T, np.array(sizes), paths, None, None,
                 {"dataset": "middlebury", "scene": par.stem.replace("_par", "")})


# --------------------------------------------------------------------------------------------
# DTU with MVSNet cameras and depth
# --------------------------------------------------------------------------------------------

DTU_HINT = ("DTU as preprocessed by MVSNet (github.com/YoYo000/MVSNet, 'dtu_training.rar': "
            "Cameras/train/*_cam.txt, Depths/scanN_train/depth_map_*.pfm, Rectified/scanN_train/*.png)")

DTU_SIZES = ((128, 160), (512, 640), (600, 800), (1200, 1600))

#: the MVSNet split of DTU's scans (lists/dtu/{val,test}.txt of github.com/YoYo000/MVSNet);
#: training is every other scan
DTU_VAL = (3, 5, 17, 21, 28, 35, 37, 38, 40, 43, 56, 59, 66, 67, 82, 86, 106, 117)
DTU_TEST = (1, 4, 9, 10, 11, 12, 13, 15, 23, 24, 29, 32, 33, 34, 48, 49, 62, 75, 77, 110, 114, 118)


def read_dtu_cam(path):
    """An MVSNet ``*_cam.txt``: ``extrinsic`` 4x4 (camera-from-world), ``intrinsic`` 3x3, then
    ``depth_min depth_interval [num_depth depth_max]``. Returns ``(K, T (3, 4), depth_range)``."""
    words = Path(path).read_text().split()
    e = words.index("extrinsic")
    E = np.array(words[e + 1:e + 17], np.float64).reshape(4, 4)
    i = words.index("intrinsic")
    K = np.array(words[i + 1:i + 10], np.float64).reshape(3, 3)
    rest = np.array(words[i + 10:], np.float64)
    return K, E[:3], rest


def write_dtu_cam(path, K, T, depth_min=425.0, depth_interval=2.5):
    E = np.eye(4)
    E[:3] = T
    lines = ["extrinsic"] + [" ".join(f"{v:.9g}" for v in r) for r in E] + ["", "intrinsic"]
    lines += [" ".join(f"{v:.9g}" for v in r) for r in np.asarray(K)] + ["", f"{depth_min} {depth_interval}"]
    Path(path).write_text("\n".join(lines) + "\n")


def read_pfm(path) -> np.ndarray:
    """A PFM image (MVSNet depth maps): ``(H, W)`` or ``(H, W, 3)`` float32, top row first."""
    with open(path, "rb") as f:
        kind = f.readline().decode().strip()
        w, h = (int(v) for v in f.readline().decode().split())
        scale = float(f.readline().decode().strip())
        data = np.fromfile(f, "<f4" if scale < 0 else ">f4")
    shape = (h, w, 3) if kind == "PF" else (h, w)
    return np.flipud(data.reshape(shape)).astype(np.float32)


def write_pfm(path, img):
    img = np.asarray(img, np.float32)
    with open(path, "wb") as f:
        f.write(b"PF\n" if img.ndim == 3 else b"Pf\n")
        f.write(f"{img.shape[1]} {img.shape[0]}\n".encode())
        f.write(b"-1\n")
        np.flipud(img).astype("<f4").tofile(f)


def dtu_cam_image_size(K) -> tuple:
    """The DTU/MVSNet image size ``(H, W)`` a camera's intrinsics refer to (nearest principal point)."""
    cx = float(np.asarray(K)[0, 2])
    return min(DTU_SIZES, key=lambda s: abs(s[1] / 2 - cx))


def load_dtu(root, scan: int | str, light: int = 3, cam_image_size="auto") -> Views:
    """One DTU scan (MVSNet layout under ``root``) as Views with dense depth.

    Cameras: ``root/Cameras/train/{v:08d}_cam.txt`` (else ``Cameras/``); depth:
    ``root/Depths/scan{N}[_train]/depth_map_{v:04d}.pfm`` (0 = no surface); images:
    ``root/Rectified/scan{N}[_train]/rect_{v+1:03d}_{light}_r5000.png``. ``cam_image_size``: the
    ``(H, W)`` the cameras' intrinsics refer to (``"auto"``: the DTU/MVSNet size whose centre is
    nearest the principal point, see ``dtu_cam_image_size``); depth maps and images may have any
    resolution covering that frame (MVSNet's: 160x128 cameras and depth, 640x512 images).
    """
    root = Path(root)
    scan = f"scan{scan}" if not str(scan).startswith("scan") else str(scan)
    camdir = root / "Cameras" / "train" if (root / "Cameras" / "train").is_dir() else root / "Cameras"
    cams = sorted(camdir.glob("*_cam.txt"))
    if not cams:
        raise FileNotFoundError(f"no cameras in {camdir}: expected {DTU_HINT}")

    def first(*cands):
        for c in cands:
            if c.is_dir():
                return c
        return cands[0]

    ddir = first(root / "Depths" / f"{scan}_train", root / "Depths" / scan)
    idir = first(root / "Rectified" / f"{scan}_train", root / "Rectified" / scan)
    Ks, Ts, names, dpaths, ipaths = [], [], [], [], []
    for c in cams:
        v = int(c.name.split("_")[0])
        dp = ddir / f"depth_map_{v:04d}.pfm"
        if not dp.is_file():
            continue
        K, T, _ = read_dtu_cam(c)
        Ks.append(K)
        Ts.append(T)
        names.append(f"{v:04d}")
        dpaths.append(dp)
        ipaths.append(str(idir / f"rect_{v + 1:03d}_{light}_r5000.png"))
    if not names:
        raise FileNotFoundError(f"no depth maps in {ddir}: expected {DTU_HINT}")
    if cam_image_size == "auto":
        cam_image_size = dtu_cam_image_size(Ks[0])
    h, w = read_pfm(dpaths[0]).shape[:2]
    H, W = cam_image_size
    if abs(w * H - W * h) > 0.01 * W * h:  # MVSNet's Cameras/ (1600x1200) do not cover the cropped depth maps
        raise ValueError(f"{camdir} refers to {W}x{H} images but the depth maps are {w}x{h} (another aspect "
                         "ratio): use MVSNet's Cameras/train/ with Depths/scanN_train/, or give cam_image_size")
    return Views(names, np.stack(Ks), np.stack(Ts), np.array([cam_image_size] * len(names)), ipaths,
                 lambda k: read_pfm(dpaths[k]), None,
                 {"dataset": "dtu", "scene": scan, "light": int(light), "correspondences": DENSE_DEPTH})
