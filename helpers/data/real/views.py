"""Real multi-view datasets into the pair format: COLMAP models (ETH3D, MipNeRF360), Middlebury
``*_par.txt`` sets, DTU (MVSNet cameras + depth), and pair sampling by angular distance.

Every loader returns :class:`Views` (all cameras of one scene, in the book's conventions);
``views.pair(i, j)`` makes a :class:`PairSample`. Correspondences are

* dense and visibility-checked where depth exists (DTU: MVSNet depth maps, as the study),
* sparse where only a COLMAP model exists (the observations of the 3D points both images see).

The study bins pairs by the angle between the optical axes, upper bin edges 15, 30, ..., 120 deg,
and samples per scene 75 pairs per bin (DTU) or 100 (MipNeRF360); ETH3D keeps all pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from helpers.data.pairs import PairSample, camera_angle_np, dense_correspondences, fundamental_np

__all__ = ["ANGLE_BINS", "PAIRS_PER_BIN", "Views", "pair_angles", "bin_pairs_by_angle",
           "sample_pairs_by_angle", "load_colmap", "load_middlebury", "read_dtu_cam", "write_dtu_cam",
           "read_pfm", "write_pfm", "load_dtu", "pair_angle_histogram", "export_pairs",
           "dtu_cam_image_size", "DTU_VAL", "DTU_TEST"]

ANGLE_BINS = (15, 30, 45, 60, 75, 90, 105, 120)
PAIRS_PER_BIN = {"dtu": 75, "mipnerf360": 100}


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
# a scene's views
# --------------------------------------------------------------------------------------------

def _read_rgb(path) -> np.ndarray:
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _resize(img, size_hw, nearest=False):
    import cv2
    h, w = size_hw
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _scale_K(K, sx, sy):
    """Intrinsics after resizing an image by (sx, sy), with pixel centres at integers."""
    K = np.array(K, np.float64)
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


@dataclass
class Views:
    """All cameras of one scene. ``K (N, 3, 3)``, ``extrinsics (N, 3, 4)`` camera-from-world,
    ``sizes (N, 2)`` (H, W). Optional per view: image paths, depth (paths or loader), and sparse
    observations ``{point id: (x, y)}`` (pixel centres at integers)."""

    names: list
    K: np.ndarray
    extrinsics: np.ndarray
    sizes: np.ndarray
    image_paths: list | None = None
    depth_loader: object = None
    observations: list | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.names)

    def sample_pairs(self, per_bin: int | None = None, bins=ANGLE_BINS, seed: int = 0):
        """Pairs by angle bins (``per_bin=None``: every pair up to the last bin edge)."""
        if per_bin is None:
            return [p for ps in bin_pairs_by_angle(self.extrinsics, bins).values() for p in ps]
        return sample_pairs_by_angle(self.extrinsics, per_bin, bins, seed)

    def pair(self, i: int, j: int, max_side: int | None = None, load_images: bool = True) -> PairSample:
        """PairSample of views ``i, j``; ``max_side`` resizes (K, points scaled accordingly)."""
        K = [np.array(self.K[i], np.float64), np.array(self.K[j], np.float64)]
        T = np.stack([self.extrinsics[i], self.extrinsics[j]]).astype(np.float64)
        sizes = [tuple(int(v) for v in self.sizes[k]) for k in (i, j)]
        depth = None
        if self.depth_loader is not None:  # depth defines the working resolution
            depth = [np.asarray(self.depth_loader(k), np.float32) for k in (i, j)]
            for a, k in enumerate((i, j)):
                h, w = depth[a].shape
                K[a] = _scale_K(K[a], w / sizes[a][1], h / sizes[a][0])
                sizes[a] = (h, w)
        if max_side is not None:
            for a in range(2):
                h, w = sizes[a]
                s = max_side / max(h, w)
                if s < 1:
                    nh, nw = int(round(h * s)), int(round(w * s))
                    K[a] = _scale_K(K[a], nw / w, nh / h)
                    if depth is not None:
                        depth[a] = _resize(depth[a], (nh, nw), nearest=True)
                    sizes[a] = (nh, nw)
        images = None
        if load_images and self.image_paths is not None and all(Path(self.image_paths[k]).is_file() for k in (i, j)):
            ims = [_read_rgb(self.image_paths[k]) for k in (i, j)]
            ims = [im if im.shape[:2] == sizes[a] else _resize(im, sizes[a]) for a, im in enumerate(ims)]
            images = np.stack(ims) if sizes[0] == sizes[1] else np.array(ims, dtype=object)
        K = np.stack(K)
        if depth is not None:
            d = [np.where(x > 0, x, np.inf).astype(np.float32) for x in depth]
            pts1, pts2 = dense_correspondences(d[0], K[0], T[0], d[1], K[1], T[1])
            depth = np.stack(d) if d[0].shape == d[1].shape else None
        elif self.observations is not None:
            o1, o2 = self.observations[i], self.observations[j]
            common = sorted(set(o1) & set(o2))
            s1 = np.array([sizes[0][1] / self.sizes[i][1], sizes[0][0] / self.sizes[i][0]])
            s2 = np.array([sizes[1][1] / self.sizes[j][1], sizes[1][0] / self.sizes[j][0]])
            pts1 = ((np.array([o1[c] for c in common]).reshape(-1, 2) + 0.5) * s1 - 0.5).astype(np.float32)
            pts2 = ((np.array([o2[c] for c in common]).reshape(-1, 2) + 0.5) * s2 - 0.5).astype(np.float32)
        else:
            pts1 = pts2 = np.zeros((0, 2), np.float32)
        F = fundamental_np(K[0], T[0], K[1], T[1]).astype(np.float32)
        meta = dict(self.meta, names=[self.names[i], self.names[j]], views=[int(i), int(j)],
                    angle_deg=round(camera_angle_np(T[0], T[1]), 4), image_size=[list(sizes[0]), list(sizes[1])],
                    n_corr=int(len(pts1)), direction="12")
        return PairSample(images, K.astype(np.float32), T.astype(np.float32), depth, F, pts1, pts2, meta)


# --------------------------------------------------------------------------------------------
# COLMAP (ETH3D, MipNeRF360, any sparse model)
# --------------------------------------------------------------------------------------------

COLMAP_HINT = ("a COLMAP model folder (cameras.txt/images.txt/points3D.txt or the .bin files): "
               "ETH3D high-res: <scene>/dslr_calibration_undistorted/; MipNeRF360: <scene>/sparse/0/")


def load_colmap(model_dir, image_dir=None, name: str | None = None) -> Views:
    """A COLMAP model (via pycolmap) as Views.

    COLMAP's pixel origin is the corner of the first pixel; the book's (OpenCV) is its centre:
    principal points and observations are shifted by -0.5 px here. Distortion parameters of
    non-pinhole models are ignored (use undistorted models: ETH3D's ``*_undistorted``,
    MipNeRF360's images are already undistorted).
    """
    import pycolmap

    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"{model_dir} not found: expected {COLMAP_HINT}")
    rec = pycolmap.Reconstruction(str(model_dir))
    ids = sorted(rec.images, key=lambda k: rec.images[k].name)
    names, Ks, Ts, sizes, obs, models = [], [], [], [], [], set()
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
        models.add(str(cam.model).split(".")[-1])
        o = {}
        for p in im.points2D:
            if p.has_point3D():
                o[int(p.point3D_id)] = (float(p.xy[0]) - 0.5, float(p.xy[1]) - 0.5)
        obs.append(o)
    paths = None
    if image_dir is not None:
        paths = [str(Path(image_dir) / n) for n in names]
    return Views(names, np.stack(Ks), np.stack(Ts), np.array(sizes), paths, None, obs,
                 {"dataset": name or "colmap", "scene": model_dir.name, "camera_models": sorted(models)})


# --------------------------------------------------------------------------------------------
# Middlebury multi-view (*_par.txt), on top of helpers.data.real.middlebury
# --------------------------------------------------------------------------------------------

def load_middlebury(path) -> Views:
    """A Middlebury multi-view set (folder with ``*_par.txt`` and the PNGs) as Views.
    Views sharing a camera centre (templeSparseRing's first and last) are kept; pair them with
    care (no baseline: F is undefined)."""
    from helpers.data.real.middlebury import _par_file, read_middlebury_par

    par = _par_file(path)
    cams = read_middlebury_par(par)
    names = list(cams)
    K = np.stack([cams[n][0] for n in names])
    T = np.stack([np.concatenate([cams[n][1], cams[n][2][:, None]], 1) for n in names])
    paths = [str(par.parent / n) for n in names]
    sizes = []
    for p in paths:
        sizes.append(_read_rgb(p).shape[:2] if Path(p).is_file() else (480, 640))
    return Views(names, K, T, np.array(sizes), paths, None, None,
                 {"dataset": "middlebury", "scene": par.stem.replace("_par", "")})


# --------------------------------------------------------------------------------------------
# DTU with MVSNet cameras and depth
# --------------------------------------------------------------------------------------------

DTU_HINT = ("DTU as preprocessed by MVSNet (github.com/YoYo000/MVSNet, 'dtu_training.rar': "
            "Cameras/*_cam.txt, Depths/scanN_train/depth_map_*.pfm, Rectified/scanN_train/*.png)")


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


def load_dtu(root, scan: int | str, light: int = 3, cam_image_size="auto") -> Views:
    """One DTU scan (MVSNet layout under ``root``) as Views with dense depth.

    Cameras: ``root/Cameras/{v:08d}_cam.txt`` (or ``Cameras/train/``); depth:
    ``root/Depths/scan{N}[_train]/depth_map_{v:04d}.pfm``; images:
    ``root/Rectified/scan{N}[_train]/rect_{v+1:03d}_{light}_r5000.png``. ``cam_image_size``: the
    ``(H, W)`` the cameras' intrinsics refer to (``"auto"``: the DTU/MVSNet size whose centre is
    nearest the principal point, see ``dtu_cam_image_size``); the pair's working resolution is
    the depth map's (K rescaled).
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
    sizes = np.array([cam_image_size] * len(names))
    return Views(names, np.stack(Ks), np.stack(Ts), sizes, ipaths, lambda k: read_pfm(dpaths[k]), None,
                 {"dataset": "dtu", "scene": scan})


# --------------------------------------------------------------------------------------------
# writing converted pairs (data_scripts/convert_*.py)
# --------------------------------------------------------------------------------------------

DTU_SIZES = ((128, 160), (512, 640), (600, 800), (1200, 1600))

#: the MVSNet split of DTU's scans (lists/dtu/{val,test}.txt of github.com/YoYo000/MVSNet);
#: training is every other scan
DTU_VAL = (3, 5, 17, 21, 28, 35, 37, 38, 40, 43, 56, 59, 66, 67, 82, 86, 106, 117)
DTU_TEST = (1, 4, 9, 10, 11, 12, 13, 15, 23, 24, 29, 32, 33, 34, 48, 49, 62, 75, 77, 110, 114, 118)


def dtu_cam_image_size(K) -> tuple:
    """The DTU/MVSNet image size ``(H, W)`` a camera's intrinsics refer to (nearest principal point)."""
    cx = float(np.asarray(K)[0, 2])
    return min(DTU_SIZES, key=lambda s: abs(s[1] / 2 - cx))


def export_pairs(views: Views, pairs, out_dir, max_side: int | None = None, progress: bool = True) -> dict:
    """Write ``views.pair(i, j)`` for each pair to ``out_dir/<i>_<j>.npz`` (atomic, resumable)
    with ``out_dir/manifest.json`` (sha256 of every file, the scene's meta)."""
    import json
    import os

    from helpers.data.synthetic.splits import sha256

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / "manifest.json"
    manifest = json.loads(mpath.read_text()) if mpath.is_file() else {"files": {}}
    manifest.update(meta=views.meta, max_side=max_side, num_pairs=len(pairs))
    it = pairs
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(pairs, desc=str(views.meta.get("scene", "")), unit="pair")
    for n, (i, j) in enumerate(it):
        name = f"{views.names[i].replace('/', '_')}__{views.names[j].replace('/', '_')}.npz"
        if name in manifest["files"] and (out / name).is_file():
            continue
        views.pair(i, j, max_side=max_side).to_npz(out / name)
        manifest["files"][name] = sha256(out / name)
        if n % 20 == 19:
            tmp = mpath.with_name(".manifest.tmp")
            tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True, default=str))
            os.replace(tmp, mpath)
    tmp = mpath.with_name(".manifest.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True, default=str))
    os.replace(tmp, mpath)
    return manifest
