"""Real pairs at a model's input size, and any pair-format folder read back for the chapters.

Two small real sets become pair folders (``data_scripts/convert_middlebury.py``):

* the **motorcycle** pair (Middlebury 2014, rectified, scikit-image): correspondences are *dense*,
  from the ground-truth disparity map, with an occlusion test (a left pixel is kept when no other
  left pixel with a larger disparity lands on the same right pixel);
* the **temple ring** (Middlebury multi-view, 16 calibrated views, no depth): correspondences are
  *SIFT matches verified by the ground-truth F* (root Sampson distance below 1 px at the original
  resolution), since the set has neither depth nor disparity.

Both are cut to a square window (the models' patch grids are square at their nominal size) and
resized to ``size`` px, ``K`` and points following (pixel centres at integers). Pairs of a ring are
chosen with the study's angular bins (``ANGLE_BINS``).

Reading back: :func:`data_kind` tells a synthetic root (``make_synthetic.py``) from a folder of
real pairs; :func:`load_pairs` reads every ``*.npz`` pair under a folder (optionally a few per
angle bin); :func:`angle_bin_label` names the bin of a pair.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from helpers import geometry
from helpers.data.pairs import PairSample, meta_from_bytes, sha256, write_json_atomic
from helpers.data.real.middlebury import read_rgb
from helpers.data.real.motorcycle import load_motorcycle
from helpers.data.real.views import (ANGLE_BINS, centre_square, inside, load_middlebury, resample, to_window,
                                     window_intrinsics)
from helpers.geometry import matching

__all__ = ["square_window", "motorcycle_pairs", "temple_ring_pairs", "write_pairs", "data_kind",
           "load_pairs", "angle_bin_label", "angle_bin_order", "correspondence_kinds", "SIFT_GT_F", "DISPARITY"]

#: how the two kinds of real correspondences are named in the pairs' meta and the chapters' output
SIFT_GT_F = "SIFT matches verified by the ground-truth F (< 1 px Sampson)"
DISPARITY = "dense, from the ground-truth disparity map (occlusion-checked)"
PAIR_FORMAT = "helpers.data.PairSample npz v1"


# --------------------------------------------------------------------------------------------
# a square window of an image, resized
# --------------------------------------------------------------------------------------------

def square_window(K, x0: int, y0: int, side: int, size: int):
    """Geometry of cutting the window ``[x0, x0 + side) x [y0, y0 + side)`` and resizing it to
    ``size x size`` (:func:`helpers.data.real.views.window_intrinsics` / ``to_window``). Returns
    ``(K' (3, 3), to_window)`` where ``to_window(pts (N, 2)) -> (N, 2)`` maps original pixel
    coordinates into the window's (pixel centres at integers)."""
    window, out_hw = (x0, y0, side, side), (size, size)
    return window_intrinsics(K, window, out_hw), lambda pts: to_window(pts, window, out_hw)


# --------------------------------------------------------------------------------------------
# the motorcycle pair: dense correspondences from disparity
# --------------------------------------------------------------------------------------------

def _visible_disparity(disp: np.ndarray, tol: float = 1.0) -> np.ndarray:
    """``(H, W)`` bool: left pixels with a finite disparity that are not occluded in the right view
    (the largest disparity landing on a right pixel is the nearest surface; ``tol`` px slack)."""
    H, W = disp.shape
    ok = np.isfinite(disp) & (disp > 0)
    ys, xs = np.nonzero(ok)
    xr = np.round(xs - disp[ys, xs]).astype(int)
    inside = (xr >= 0) & (xr < W)
    front = np.full((H, W), -np.inf)
    np.maximum.at(front, (ys[inside], xr[inside]), disp[ys[inside], xs[inside]])
    vis = np.zeros((H, W), bool)
    keep = inside.copy()
    keep[inside] = disp[ys[inside], xs[inside]] >= front[ys[inside], xr[inside]] - tol
    vis[ys[keep], xs[keep]] = True
    return vis


def motorcycle_pairs(size: int = 96, windows: int = 3) -> list[PairSample]:
    """The motorcycle pair as ``windows`` square windows (left to right, full height), each
    resized to ``size`` px: one scene, ``windows`` pairs, rectified (angle 0).

    Correspondences: every window pixel of view 1 whose source pixel has a visible ground-truth
    disparity, matched to ``x - d`` on the same row of view 2 (dense; meta ``correspondences``).
    """
    d = load_motorcycle()
    H, W = d["images"].shape[1:3]
    side = min(H, W)
    disp = np.asarray(d["disparity"], np.float64)
    vis = _visible_disparity(disp)
    x0s = np.linspace(0, W - side, windows).round().astype(int) if windows > 1 else [(W - side) // 2]
    out = []
    for k, x0 in enumerate(x0s):
        K1, to_w = square_window(d["K"][0], int(x0), 0, side, size)
        K2, _ = square_window(d["K"][1], int(x0), 0, side, size)
        v, u = np.mgrid[0:size, 0:size]
        src = np.stack([(u.ravel() + 0.5) * side / size - 0.5 + x0, (v.ravel() + 0.5) * side / size - 0.5], 1)
        xi = np.clip(np.round(src[:, 0]).astype(int), 0, W - 1)
        yi = np.clip(np.round(src[:, 1]).astype(int), 0, H - 1)
        ok = vis[yi, xi]
        p1 = src[ok]
        p2 = p1 - np.stack([disp[yi[ok], xi[ok]], np.zeros(int(ok.sum()))], 1)
        w1, w2 = to_w(p1), to_w(p2)
        keep = inside(w1, (size, size)) & inside(w2, (size, size))
        T = np.asarray(d["extrinsics"], np.float64)
        K = np.stack([K1, K2])
        F = geometry.fundamental_from_cameras(K[0], T[0], K[1], T[1])
        meta = {"dataset": "middlebury2014", "scene": "motorcycle", "category": "motorcycle", "instance": 0,
                "pair_id": f"motorcycle_w{k}", "window": [int(x0), 0, int(side)], "angle_deg": 0.0,
                "rectified": True, "correspondences": DISPARITY, "image_size": [[size, size], [size, size]],
                "n_corr": int(keep.sum()), "direction": "12", "source": "skimage.data.stereo_motorcycle"}
        images = np.stack([resample(im, im.shape[:2], (int(x0), 0, side, side), (size, size)) for im in d["images"]])
        out.append(PairSample(images, K.astype(np.float32), T.astype(np.float32), None, F.astype(np.float32),
                              w1[keep].astype(np.float32), w2[keep].astype(np.float32), meta))
    return out


# --------------------------------------------------------------------------------------------
# the temple ring: SIFT matches verified by the ground-truth F
# --------------------------------------------------------------------------------------------

def temple_ring_pairs(root, size: int = 96, per_bin: int | None = None, seed: int = 0,
                      max_sampson_px: float = 1.0, min_matches: int = 8, bins=ANGLE_BINS):
    """Pairs of a Middlebury multi-view ring (``*_par.txt`` + PNGs under ``root``), chosen by the
    study's angle bins (``per_bin`` per bin, seeded; None: every pair up to the last edge), each
    cut to its central square and resized to ``size`` px.

    Correspondences: SIFT + Lowe ratio matches at the original resolution, kept where their root
    Sampson distance under the ground-truth F is below ``max_sampson_px``; pairs with fewer than
    ``min_matches`` such matches inside both windows are dropped (wide or 180-degree-rotated pairs
    often have none). Yields ``PairSample`` (generator, so a writer can resume).
    """
    views = load_middlebury(root)
    C = np.stack([-T[:, :3].T @ T[:, 3] for T in views.extrinsics])
    scene = views.meta.get("scene", "middlebury")
    rgb: dict[int, np.ndarray] = {}  # a view recurs in many pairs: read its image once
    for i, j in views.sample_pairs(per_bin, bins, seed):
        if np.linalg.norm(C[i] - C[j]) < 1e-6 * max(1.0, np.linalg.norm(C[i])):
            continue  # one camera centre: no epipolar geometry
        for k in (i, j):
            if k not in rgb:
                rgb[k] = read_rgb(views.image_paths[k])
        ims = [rgb[i], rgb[j]]
        H, W = ims[0].shape[:2]
        x0, y0, side, _ = window = centre_square((H, W))
        T = np.stack([views.extrinsics[i], views.extrinsics[j]]).astype(np.float64)
        F_full = geometry.fundamental_from_cameras(views.K[i], T[0], views.K[j], T[1])
        p1, p2 = matching.sift_matches(ims[0], ims[1])
        good = geometry.sampson_distance(p1, p2, F_full, squared=False) < max_sampson_px
        K1, to_w = square_window(views.K[i], x0, y0, side, size)
        K2, _ = square_window(views.K[j], x0, y0, side, size)
        w1, w2 = to_w(p1[good]), to_w(p2[good])
        keep = inside(w1, (size, size)) & inside(w2, (size, size))
        if keep.sum() < min_matches:
            continue
        K = np.stack([K1, K2])
        F = geometry.fundamental_from_cameras(K[0], T[0], K[1], T[1])
        names = [views.names[i], views.names[j]]
        meta = {"dataset": "middlebury_mview", "scene": scene, "category": scene, "instance": 0,
                "pair_id": f"{Path(names[0]).stem}__{Path(names[1]).stem}", "names": names,
                "views": [int(i), int(j)], "angle_deg": round(float(geometry.camera_angle_deg(T[0], T[1])), 4),
                "correspondences": SIFT_GT_F, "max_sampson_px": max_sampson_px,
                "image_size": [[size, size], [size, size]], "n_corr": int(keep.sum()), "direction": "12",
                "window": [int(x0), int(y0), int(side)]}
        images = np.stack([resample(im, im.shape[:2], window, (size, size)) for im in ims])
        yield PairSample(images, K.astype(np.float32), T.astype(np.float32), None, F.astype(np.float32),
                         w1[keep].astype(np.float32), w2[keep].astype(np.float32), meta)


# --------------------------------------------------------------------------------------------
# writing and reading pair folders
# --------------------------------------------------------------------------------------------

def write_pairs(samples, out_dir, header: dict) -> dict:
    """Write pairs to ``out_dir/<pair_id>.npz`` (atomic) with ``manifest.json`` (sha256 per file,
    ``header``). Resumable: a folder written with another header raises; the manifest is updated
    after every pair, so an interrupted run keeps what it wrote. ``samples`` may be a generator."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / "manifest.json"
    header = dict(header, format=PAIR_FORMAT, kind="real pairs")
    manifest = json.loads(mpath.read_text()) if mpath.is_file() else dict(header, files={})
    for k, v in header.items():
        if json.loads(json.dumps(manifest.get(k), default=str)) != json.loads(json.dumps(v, default=str)):
            raise ValueError(f"{mpath} was written with {k}={manifest.get(k)!r}, asked for {v!r}: "
                             "use another output folder (or delete this one)")
    for s in samples:
        name = s.meta["pair_id"] + ".npz"
        if name in manifest["files"] and (out / name).is_file():
            continue
        s.to_npz(out / name)
        manifest["files"][name] = sha256(out / name)
        write_json_atomic(mpath, manifest)
    manifest["files"] = dict(sorted(manifest["files"].items()))
    manifest["num_pairs"] = len(manifest["files"])
    write_json_atomic(mpath, manifest)
    return manifest


def data_kind(path) -> str:
    """``"synthetic"`` for ``None`` or a ``make_synthetic.py`` root (``<split>/manifest.json`` with
    a scale), ``"pairs"`` for any other folder holding pair ``.npz`` files. A missing folder or one
    without pairs raises, naming what was expected."""
    if path is None:
        return "synthetic"
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"DATA={str(path)!r} is not a folder (relative paths are relative to the "
                                f"notebook's folder, book/): expected a pair folder written by "
                                "data_scripts/convert_*.py or make_synthetic.py")
    for m in [root / "manifest.json", *sorted(root.glob("*/manifest.json"))]:
        if m.is_file():
            head = json.loads(m.read_text())
            if "scale" in head and "split" in head and head.get("kind", "pairs") in ("pairs", "triplets"):
                return "synthetic"
    if not any(root.rglob("*.npz")):
        raise FileNotFoundError(f"{root} holds no pair .npz files: convert a dataset into it first "
                                "(data_scripts/convert_middlebury.py, convert_dtu.py, ...)")
    return "pairs"


def angle_bin_label(angle_deg: float, bins=ANGLE_BINS) -> str:
    """The study's angle bin of a pair, ``"(15, 30]"``; ``"0 (parallel)"`` for parallel optical axes
    (rectified stereo); ``"> 120"`` beyond the last edge."""
    a = float(angle_deg)
    if a <= 1e-6:
        return "0 (parallel)"
    edges = [0] + list(bins)
    for lo, hi in zip(edges[:-1], edges[1:]):
        if lo < a <= hi:
            return f"({lo}, {hi}]"
    return f"> {edges[-1]}"


def angle_bin_order(label: str) -> float:
    """Sort key of :func:`angle_bin_label`'s labels (parallel first, then by lower edge)."""
    if label.startswith("0 "):
        return -1.0
    if label.startswith(">"):
        return 1e9
    return float(label.strip("(]").split(",")[0])


def load_pairs(path, per_bin: int | None = None, seed: int = 0, size: int | None = None,
               bins=ANGLE_BINS) -> list[PairSample]:
    """Every pair ``.npz`` under ``path`` (recursively, sorted), optionally at most ``per_bin`` per
    scene and angle bin (seeded). ``size``: the square input size the model takes; pairs of another
    size raise with the command that converts them at the right one.

    The size check and the binning read each file's meta only (its images where the meta has no
    ``image_size``, its cameras where it has no ``angle_deg``); only the kept pairs are read whole."""
    root = Path(path)
    files = sorted(f for f in root.rglob("*.npz") if "_triplets" not in f.parent.name)
    if not files:
        raise FileNotFoundError(f"no pair .npz files under {root}")
    bad, angles, scenes = set(), [], []
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            meta = meta_from_bytes(z["meta"]) if "meta" in z.files else {}
            if size is not None:
                bad.add(_image_hw(z, meta))
            if per_bin is not None:
                scenes.append(str(meta.get("scene")))
                angles.append(meta["angle_deg"] if "angle_deg" in meta
                              else float(geometry.camera_angle_deg(z["extrinsics"][0], z["extrinsics"][1])))
    bad.discard((size, size))
    if bad:
        raise ValueError(f"pairs under {root} are {sorted(bad)} px, the model takes {size}x{size}: convert them at "
                         f"its size, e.g. data_scripts/convert_middlebury.py --size {size}")
    keep = range(len(files))
    if per_bin is not None:
        rng = np.random.default_rng(seed)
        groups: dict = {}
        for k, (scene, angle) in enumerate(zip(scenes, angles)):
            groups.setdefault((scene, angle_bin_label(angle, bins)), []).append(k)
        keep = []
        for key in sorted(groups, key=lambda g: (g[0], angle_bin_order(g[1]))):
            idx = groups[key]
            keep += idx if len(idx) <= per_bin else sorted(rng.choice(idx, per_bin, replace=False).tolist())
        keep = sorted(keep)
    samples = [PairSample.from_npz(files[k]) for k in keep]
    for k, s in zip(keep, samples):
        s.meta.setdefault("pair_id", "pair")
        s.meta.setdefault("category", s.meta.get("scene", root.name))
        s.meta.setdefault("instance", 0)
    return samples


def _image_hw(z, meta: dict) -> tuple:
    """``(H, W)`` of an open pair ``.npz``'s images (``()`` without images): its meta's
    ``image_size`` where that names one size for both views, else the images' own shape."""
    if "images" not in z.files:
        return ()
    sizes = {tuple(int(v) for v in hw) for hw in meta.get("image_size", ())}
    return sizes.pop() if len(sizes) == 1 else tuple(z["images"].shape[1:3])


def correspondence_kinds(samples) -> list[str]:
    """The distinct ``meta["correspondences"]`` of pairs (what their ground-truth matches are)."""
    return sorted({str(s.meta.get("correspondences", "dense, from depth (visibility-checked)")) for s in samples})
