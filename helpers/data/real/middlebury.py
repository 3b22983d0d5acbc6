"""Middlebury multi-view stereo calibrated image sets (Seitz et al., CVPR 2006), e.g. templeSparseRing.

Get the data from https://vision.middlebury.edu/mview/data/ (templeSparseRing.zip): a folder with
``templeSR0001.png`` ... and ``templeSR_par.txt``. Each line of ``*_par.txt`` is
``name k11 .. k33 r11 .. r33 t1 t2 t3``; the projection is ``P = K [R | t]`` (world to camera,
OpenCV axes, image origin top-left), i.e. exactly the book's convention.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from helpers import geometry

__all__ = ["read_middlebury_par", "load_middlebury_pair", "ring_neighbours", "read_rgb", "DOWNLOAD_HINT"]

DOWNLOAD_HINT = ("download templeSparseRing.zip from https://vision.middlebury.edu/mview/data/ and "
                 "unzip it (a folder with templeSR0001.png ... and templeSR_par.txt)")


def _par_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*_par.txt"))
        if not found:
            raise FileNotFoundError(f"no *_par.txt in {path}: {DOWNLOAD_HINT}")
        path = found[0]
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: {DOWNLOAD_HINT}")
    return path


def read_middlebury_par(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Read a Middlebury ``*_par.txt`` (or the folder holding it).

    Returns:
        ``{image name: (K (3, 3), R (3, 3), t (3,))}`` in file order, float64, camera-from-world.
    """
    path = _par_file(path)
    lines = path.read_text().split("\n")
    n = int(lines[0].split()[0])
    cams: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for line in lines[1:]:
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 22:
            raise ValueError(f"{path}: expected 'name' + 21 numbers per line, got {len(parts)} fields")
        v = np.array(parts[1:], np.float64)
        cams[parts[0]] = (v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:21])
    if len(cams) != n:
        raise ValueError(f"{path}: header says {n} images, found {len(cams)}")
    return cams


def ring_neighbours(path: str | Path) -> list[tuple[str, str]]:
    """Neighbouring views of a ring capture: pairs of consecutive cameras in order of their azimuth
    around the ring's axis, closing the ring (last, first).

    File order is not ring order (some views were taken from the mirrored gantry position and
    stored rotated 180 degrees in the image plane, see the data's README), so the order comes from
    the camera centres ``C = -R^T t``: the ring's axis is the normal of their best-fit plane.
    A view whose centre coincides with an earlier one's (templeSparseRing's 0001 and 0011: the
    same pose at longitude -180 and 180) is left out, since two views from one centre have no
    epipolar geometry.
    """
    cams = read_middlebury_par(path)
    names, centres = [], []
    for name, (_, R, t) in cams.items():
        c = -R.T @ t
        if all(np.linalg.norm(c - o) > 1e-6 * max(1.0, np.linalg.norm(c)) for o in centres):
            names.append(name)
            centres.append(c)
    C = np.stack(centres)
    C = C - C.mean(0)
    _, _, Vt = np.linalg.svd(C)
    az = np.arctan2(C @ Vt[1], C @ Vt[0])
    order = [names[i] for i in np.argsort(az, kind="stable")]
    return [(order[i], order[(i + 1) % len(order)]) for i in range(len(order))]


def read_rgb(path, hint: str = "") -> np.ndarray:
    """An image file as RGB ``(H, W, 3)`` uint8, the raster as stored (EXIF rotation ignored: COLMAP's
    and the datasets' image sizes ignore it). ``hint``: what to do when it is missing, for the error."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}" + (f": {hint}" if hint else ""))
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def load_middlebury_pair(root: str | Path, name1: str, name2: str) -> dict:
    """Two views of a Middlebury set with their cameras and ground-truth F.

    Returns:
        dict with ``images (2, H, W, 3) uint8``, ``K (2, 3, 3)``, ``extrinsics (2, 3, 4)``
        (camera-from-world), ``F (3, 3)`` (``x2^T F x1 = 0``, unit norm) and ``meta``
        (names, ``angle_deg`` between the optical axes).
    """
    root = Path(root)
    cams = read_middlebury_par(root)
    for name in (name1, name2):
        if name not in cams:
            raise KeyError(f"{name} is not in {_par_file(root)} (has {list(cams)[:3]} ...)")
    K = np.stack([cams[name1][0], cams[name2][0]])
    T = np.stack([np.concatenate([cams[n][1], cams[n][2][:, None]], 1) for n in (name1, name2)])
    images = np.stack([read_rgb(root / name1, DOWNLOAD_HINT), read_rgb(root / name2, DOWNLOAD_HINT)])
    F = geometry.fundamental_from_cameras(K[0], T[0], K[1], T[1])
    meta = {"dataset": "middlebury", "names": (name1, name2),
            "angle_deg": float(geometry.camera_angle_deg(T[0], T[1]))}
    return {"images": images, "K": K, "extrinsics": T, "F": F, "meta": meta}
