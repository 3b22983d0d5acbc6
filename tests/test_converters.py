"""The real-data converters against miniature trees of the real layouts.

Each miniature is written here field by field from the datasets' documented formats (not with the
project's own writers): DTU as MVSNet preprocessed it (``Cameras/train/*_cam.txt``,
``Depths/scanN_train/depth_map_*.pfm``, ``Rectified/scanN_train/rect_*_3_r5000.png``), ETH3D's
undistorted DSLR calibration (COLMAP text) and MipNeRF360 (COLMAP binary, byte by byte, + ``images_4``).
Known 3D points are projected through the *original* cameras; the converted pairs (square crops
resized to 96 px, the chapters' input) must put them where their own K, T and F say, their F must
equal the original F carried through the crop and resize, and blobs drawn at those points in the
source images must appear at the predicted pixels of the converted images.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import geometry
from helpers.data import PairSample
from helpers.data.real.folders import correspondence_kinds, load_pairs
from helpers.data.real.views import load_colmap, load_dtu, write_dtu_cam, write_pfm
from helpers.data.synthetic import scenes

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "data_scripts"))

import convert_dtu  # noqa: E402
import convert_eth3d  # noqa: E402
import convert_mipnerf360  # noqa: E402

SIZE = 96


def sampson(pts1, pts2, F):
    return geometry.sampson_distance(np.asarray(pts1, np.float64), np.asarray(pts2, np.float64),
                                     np.asarray(F, np.float64), squared=False)


# --------------------------------------------------------------------------------------------
# a scene: cameras on an arc around the origin (OpenCV axes, y down), known 3D points
# --------------------------------------------------------------------------------------------

def look_at(eye):
    eye = np.asarray(eye, np.float64)
    z = -eye / np.linalg.norm(eye)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return np.concatenate([R, (-R @ eye)[:, None]], 1)


def arc_cameras(dist, angles_deg, height=0.0):
    return [look_at(dist * np.array([np.sin(np.radians(a)), height, -np.cos(np.radians(a))]))
            for a in angles_deg]


def project(K, T, X):
    x = (np.asarray(X, np.float64) @ T[:, :3].T + T[:, 3]) @ K.T
    return x[:, :2] / x[:, 2:]


def fundamental(K1, T1, K2, T2):
    R = T2[:, :3] @ T1[:, :3].T
    t = T2[:, 3] - R @ T1[:, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(K2).T @ tx @ R @ np.linalg.inv(K1)


def square_map(hw, size=SIZE):
    """The centred square of an (H, W) frame resized to size: (A with x_frame = A x_out, out <- frame)."""
    H, W = hw
    side = min(H, W)
    x0, y0, s = (W - side) // 2, (H - side) // 2, side / size
    A = np.array([[s, 0, x0 - 0.5 + 0.5 * s], [0, s, y0 - 0.5 + 0.5 * s], [0, 0, 1.0]])
    return A, lambda p: (np.asarray(p, np.float64) - A[:2, 2]) / s


def same_up_to_scale(F, G):
    f, g = np.ravel(F) / np.linalg.norm(F), np.ravel(G) / np.linalg.norm(G)
    return abs(float(f @ g)) > 1 - 1e-7


def draw_blobs(hw, centres, sigma):
    """uint8 RGB image (H, W, 3): a Gaussian blob at each centre (raster pixel coordinates, centres at integers)."""
    H, W = hw
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.zeros((H, W))
    for cx, cy in centres:
        img = np.maximum(img, np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma ** 2)))
    return np.repeat(np.round(255 * img).astype(np.uint8)[..., None], 3, 2)


def blob_centroid(img, xy, r=4):
    g = img.astype(np.float64).mean(2)
    u, v = (int(round(c)) for c in xy)
    win = g[v - r:v + r + 1, u - r:u + r + 1]
    win = np.clip(win - np.median(g), 0, None)
    yy, xx = np.mgrid[v - r:v + r + 1, u - r:u + r + 1]
    return np.array([(xx * win).sum(), (yy * win).sum()]) / win.sum()


def spread_points(rng, n, radius):
    return rng.uniform(-radius, radius, (n, 3))


def blob_points(points, cams, frame_hw, margin=6, min_gap=12):
    """Indices of points inside every camera's square (``margin`` output px) and ``min_gap`` apart."""
    _, to_out = square_map(frame_hw)
    outs = [to_out(project(K, T, points)) for K, T in cams]
    ok = np.all([(o > margin).all(1) & (o < SIZE - 1 - margin).all(1) for o in outs], 0)
    chosen = []
    for k in np.nonzero(ok)[0]:
        if all(min(np.linalg.norm(o[k] - o[c]) for o in outs) >= min_gap for c in chosen):
            chosen.append(int(k))
    return chosen


def check_pair(p: PairSample, Ks, Ts, frame_hw, X_blobs, dense=False):
    """The converted pair ``p`` of original cameras ``Ks, Ts`` (frame ``frame_hw``): K, T, F, points, images."""
    A, to_out = square_map(frame_hw)
    assert p.images.shape == (2, SIZE, SIZE, 3) and p.images.dtype == np.uint8
    np.testing.assert_allclose(p.extrinsics, np.stack(Ts), atol=1e-6)
    # F: the original F carried through the crop and resize (x_frame = A x_out)
    assert same_up_to_scale(p.F.astype(np.float64), A.T @ fundamental(Ks[0], Ts[0], Ks[1], Ts[1]) @ A)
    # known 3D points: the original cameras' projections, mapped into the square, are the converted K, T's
    for v in range(2):
        np.testing.assert_allclose(project(p.K[v].astype(np.float64), Ts[v], X_blobs),
                                   to_out(project(Ks[v], Ts[v], X_blobs)), atol=1e-3)
    x1, x2 = (to_out(project(Ks[v], Ts[v], X_blobs)) for v in range(2))
    assert sampson(x1, x2, p.F).max() < 1e-3
    # the ground-truth correspondences satisfy F; blobs sit where the cameras put them
    assert len(p.pts1) >= 8 and sampson(p.pts1, p.pts2, p.F).max() < (1e-3 if dense else 1e-2)
    for v, x in enumerate((x1, x2)):
        got = np.stack([blob_centroid(p.images[v], c) for c in x])
        assert np.abs(got - x).max() < 0.1, (v, np.abs(got - x).max())


# --------------------------------------------------------------------------------------------
# DTU, MVSNet preprocessing
# --------------------------------------------------------------------------------------------

def write_mvsnet_cam(path, K, T, depth_min=425.0, depth_interval=2.65):
    E = np.vstack([T, [0, 0, 0, 1]])
    rows = lambda M: [" ".join(f"{v:.10f}" for v in r) for r in M]  # noqa: E731
    path.write_text("\n".join(["extrinsic", *rows(E), "", "intrinsic", *rows(K), "",
                               f"{depth_min} {depth_interval} 192 {depth_min + 191 * depth_interval}"]) + "\n")
    lines = path.read_text().splitlines()  # as MVSNet's loaders read it: fixed lines
    np.testing.assert_allclose(np.array(" ".join(lines[1:5]).split(), float).reshape(4, 4), E, atol=1e-9)
    np.testing.assert_allclose(np.array(" ".join(lines[7:10]).split(), float).reshape(3, 3), K, atol=1e-9)
    assert float(lines[11].split()[0]) == depth_min


def write_mvsnet_pfm(path, depth):
    with open(path, "wb") as f:  # "Pf" = one channel, width height, negative scale = little-endian
        f.write(b"Pf\n" + f"{depth.shape[1]} {depth.shape[0]}\n".encode() + b"-1.000000\n")
        f.write(np.ascontiguousarray(depth[::-1], "<f4").tobytes())  # bottom row first


def sphere_depth(K, T, hw, radius):
    """z-depth (H, W) of a sphere at the origin (0 = no surface), pixel centres at integers."""
    H, W = hw
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T       # z = 1
    d = d_cam @ T[:, :3]                                                      # world directions
    C = -T[:, :3].T @ T[:, 3]
    a, b, c = (d * d).sum(-1), 2 * d @ C, C @ C - radius ** 2
    disc = b * b - 4 * a * c
    s = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)
    return np.where(disc > 0, s, 0.0).astype(np.float32)


DTU_RADIUS = 100.0  # mm, seen from 600 mm


def dtu_scene():
    K = np.array([[200.0, 0, 82.9], [0, 200.0, 66.4], [0, 0, 1]])   # 160 x 128 (MVSNet's Cameras/train)
    Ts = arc_cameras(600.0, [0, 12, 27, 44], height=0.1)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(400, 3))
    X = DTU_RADIUS * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    C = [-T[:, :3].T @ T[:, 3] for T in Ts]
    visible = np.all([np.einsum("ij,ij->i", X, c - X) > 0 for c in C], 0)  # facing every camera
    X = X[visible]
    return K, Ts, X[blob_points(X, [(K, T) for T in Ts], (128, 160))]


def make_dtu_tree(root: Path, scan=1):
    K, Ts, Xb = dtu_scene()
    for d in ("Cameras/train", f"Depths/scan{scan}_train", f"Rectified/scan{scan}_train"):
        (root / d).mkdir(parents=True)
    K1600 = np.array([[K[0, 0] * 8, 0, K[0, 2] * 8], [0, K[1, 1] * 8, K[1, 2] * 8], [0, 0, 1]])  # any: not read
    for v, T in enumerate(Ts):
        write_mvsnet_cam(root / f"Cameras/{v:08d}_cam.txt", K1600, T)
        write_mvsnet_cam(root / f"Cameras/train/{v:08d}_cam.txt", K, T)
        write_mvsnet_pfm(root / f"Depths/scan{scan}_train/depth_map_{v:04d}.pfm",
                         sphere_depth(K, T, (128, 160), DTU_RADIUS))
        blobs = (project(K, T, Xb) + 0.5) * 4 - 0.5          # 640 x 512 images: the 160 x 128 frame, 4x
        img = draw_blobs((512, 640), blobs, sigma=6.0)
        assert cv2.imwrite(str(root / f"Rectified/scan{scan}_train/rect_{v + 1:03d}_3_r5000.png"), img[..., ::-1])
    return K, Ts, Xb


def test_dtu_miniature_converts_and_agrees_with_the_cameras(tmp_path):
    K, Ts, Xb = make_dtu_tree(tmp_path / "dtu")
    assert len(Xb) >= 4
    out = tmp_path / "out"
    assert convert_dtu.main(["--root", str(tmp_path / "dtu"), "--out", str(out), "--scans", "1"]) == 0
    pairs = load_pairs(out, size=SIZE)        # what chapters 4-7 call with DATA=out
    assert len(pairs) == 6 and correspondence_kinds(pairs) == ["dense, from the MVSNet depth maps (visibility-checked)"]
    for p in pairs:
        i, j = p.meta["views"]
        check_pair(p, [K, K], [Ts[i], Ts[j]], (128, 160), Xb, dense=True)
        # dense points: lifted with the analytic sphere through the original camera 1, seen by camera 2
        A, to_out = square_map((128, 160))
        x1f = np.c_[p.pts1, np.ones(len(p.pts1))] @ A.T          # frame pixels of view 1
        ray = x1f @ np.linalg.inv(K).T
        C1 = -Ts[i][:, :3].T @ Ts[i][:, 3]
        dw = ray @ Ts[i][:, :3]
        b, c = 2 * dw @ C1, C1 @ C1 - DTU_RADIUS ** 2
        a = (dw * dw).sum(1)
        s = (-b - np.sqrt(np.clip(b * b - 4 * a * c, 0, None))) / (2 * a)
        X = C1 + s[:, None] * dw
        err = np.linalg.norm(to_out(project(K, Ts[j], X)) - p.pts2, axis=1)
        assert np.median(err) < 0.25   # the depth is sampled at the nearest 160 x 128 pixel
    m = json.loads((out / "test/scan1/manifest.json").read_text())
    assert m["size"] == SIZE and m["num_pairs"] == 6
    # the whole frame on request: at the depth maps' 160 x 128, F still the cameras'
    assert convert_dtu.main(["--root", str(tmp_path / "dtu"), "--out", str(tmp_path / "full"), "--scans", "1",
                             "--full-frame"]) == 0
    p = load_pairs(tmp_path / "full")[0]
    i, j = p.meta["views"]
    assert p.images.shape == (2, 128, 160, 3) and same_up_to_scale(p.F, fundamental(K, Ts[i], K, Ts[j]))
    with pytest.raises(ValueError, match="--size"):  # and the chapters refuse it, naming the option
        load_pairs(tmp_path / "full", size=SIZE)


def test_dtu_refuses_uncropped_cameras_against_cropped_depth(tmp_path):
    make_dtu_tree(tmp_path / "dtu")
    for f in (tmp_path / "dtu/Cameras/train").iterdir():
        f.unlink()
    (tmp_path / "dtu/Cameras/train").rmdir()   # only Cameras/ (1600 x 1200, 4:3) against 160 x 128 depth (5:4)
    with pytest.raises(ValueError, match="Cameras/train"):
        load_dtu(tmp_path / "dtu", 1)


# --------------------------------------------------------------------------------------------
# COLMAP models: ETH3D (text), MipNeRF360 (binary)
# --------------------------------------------------------------------------------------------

def colmap_scene(hw, f, radius=1.0, n_points=300, seed=0):
    """PINHOLE K (book convention) of an (H, W) frame, 4 cameras, points and their observations
    (COLMAP: + 0.5, the origin at the corner of the first pixel), a few untriangulated keypoints."""
    H, W = hw
    K = np.array([[f, 0, (W - 1) / 2 + 3.25], [0, f * 1.01, (H - 1) / 2 - 2.5], [0, 0, 1]])
    Ts = arc_cameras(4.0, [0, 14, 31, 47], height=0.05)
    rng = np.random.default_rng(seed)
    X = spread_points(rng, n_points, radius)
    obs = []
    for T in Ts:
        x = project(K, T, X)
        inside = (x > -0.5).all(1) & (x[:, 0] < W - 0.5) & (x[:, 1] < H - 0.5)
        kp = [(float(a) + 0.5, float(b) + 0.5, int(k)) for k, (a, b) in enumerate(x) if inside[k]]
        kp += [(float(rng.uniform(0, W)), float(rng.uniform(0, H)), -1) for _ in range(5)]
        obs.append(kp)
    return K, Ts, X, obs


def qvec(T):
    x, y, z, w = Rotation.from_matrix(T[:, :3]).as_quat()
    return [w, x, y, z] if w >= 0 else [-w, -x, -y, -z]


def tracks(obs):
    out = {}
    for im, kps in enumerate(obs):
        for idx, (_, _, pid) in enumerate(kps):
            if pid >= 0:
                out.setdefault(pid, []).append((im + 1, idx))
    return out


def num(v) -> str:
    return repr(float(v))  # shortest exact decimal


def write_colmap_text(folder: Path, K, hw, Ts, names, obs, X):
    folder.mkdir(parents=True)
    H, W = hw
    (folder / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 PINHOLE {W} {H} {num(K[0, 0])} {num(K[1, 1])} {num(K[0, 2] + 0.5)} {num(K[1, 2] + 0.5)}\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for im, (T, name) in enumerate(zip(Ts, names)):
        lines.append(f"{im + 1} " + " ".join(map(num, [*qvec(T), *T[:, 3]])) + f" 1 {name}")
        lines.append(" ".join(f"{num(x)} {num(y)} {pid + 1 if pid >= 0 else -1}" for x, y, pid in obs[im]))
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    pts = ["#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for pid, tr in sorted(tracks(obs).items()):
        pts.append(f"{pid + 1} " + " ".join(map(num, X[pid])) + " 128 128 128 0.5 "
                   + " ".join(f"{a} {b}" for a, b in tr))
    (folder / "points3D.txt").write_text("\n".join(pts) + "\n")


def write_colmap_binary(folder: Path, K, hw, Ts, names, obs, X):
    folder.mkdir(parents=True)
    H, W = hw
    with open(folder / "cameras.bin", "wb") as f:   # PINHOLE is model id 1, 4 params
        f.write(struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, 1, W, H)
                + struct.pack("<4d", K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5))
    with open(folder / "images.bin", "wb") as f:
        f.write(struct.pack("<Q", len(Ts)))
        for im, (T, name) in enumerate(zip(Ts, names)):
            f.write(struct.pack("<i7di", im + 1, *qvec(T), *T[:, 3].tolist(), 1) + name.encode() + b"\0")
            f.write(struct.pack("<Q", len(obs[im])))
            for x, y, pid in obs[im]:
                f.write(struct.pack("<ddq", x, y, pid + 1 if pid >= 0 else -1))
    tr = tracks(obs)
    with open(folder / "points3D.bin", "wb") as f:
        f.write(struct.pack("<Q", len(tr)))
        for pid, els in sorted(tr.items()):
            f.write(struct.pack("<Q3d3Bd", pid + 1, *X[pid].tolist(), 128, 128, 128, 0.5))
            f.write(struct.pack("<Q", len(els)) + b"".join(struct.pack("<ii", a, b) for a, b in els))


def test_eth3d_miniature_converts_and_agrees_with_the_cameras(tmp_path):
    hw = (480, 720)                                  # 3:2 as the DSLR's 6048 x 4032, 8x smaller
    K, Ts, X, obs = colmap_scene(hw, f=700.0, radius=1.5)   # some points outside the squares
    names = [f"dslr_images_undistorted/DSC_{286 + k:04d}.JPG" for k in range(len(Ts))]
    scene = tmp_path / "eth3d/courtyard"
    write_colmap_text(scene / "dslr_calibration_undistorted", K, hw, Ts, names, obs, X)
    Xb = X[blob_points(X, [(K, T) for T in Ts], hw)]
    assert len(Xb) >= 4
    (scene / "images/dslr_images_undistorted").mkdir(parents=True)
    for T, name in zip(Ts, names):
        img = draw_blobs(hw, project(K, T, Xb), sigma=6.0)
        assert cv2.imwrite(str(scene / "images" / name), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98])
    out = tmp_path / "out"
    assert convert_eth3d.main(["--root", str(tmp_path / "eth3d"), "--out", str(out)]) == 0
    pairs = load_pairs(out, size=SIZE)
    assert len(pairs) == 6 and "COLMAP" in correspondence_kinds(pairs)[0]
    _, to_out = square_map(hw)
    for p in pairs:
        i, j = p.meta["views"]
        assert p.meta["pair_id"] == f"DSC_{286 + i:04d}__DSC_{286 + j:04d}"
        check_pair(p, [K, K], [Ts[i], Ts[j]], hw, Xb)
        # the correspondences are exactly the shared tracks inside both squares, moved to pixel centres
        shared = sorted({pid for *_, pid in obs[i] if pid >= 0} & {pid for *_, pid in obs[j] if pid >= 0})
        x1, x2 = to_out(project(K, Ts[i], X[shared])), to_out(project(K, Ts[j], X[shared]))
        keep = ((x1 > -0.5) & (x1 < SIZE - 0.5)).all(1) & ((x2 > -0.5) & (x2 < SIZE - 0.5)).all(1)
        assert 20 <= keep.sum() < len(keep)
        np.testing.assert_allclose(p.pts1, x1[keep], atol=1e-3)
        np.testing.assert_allclose(p.pts2, x2[keep], atol=1e-3)


def test_mipnerf360_miniature_converts_and_agrees_with_the_cameras(tmp_path):
    hw = (658, 990)                                  # images_4: 247.5 x 164.5 -> 248 x 165 (rounded)
    K, Ts, X, obs = colmap_scene(hw, f=700.0, radius=1.8, seed=1)
    names = [f"_DSC{8679 + k}.JPG" for k in range(len(Ts))]
    scene = tmp_path / "360_v2/treehill"
    write_colmap_binary(scene / "sparse/0", K, hw, Ts, names, obs, X)
    Xb = X[blob_points(X, [(K, T) for T in Ts], hw)]
    (scene / "images_4").mkdir(parents=True)
    small = (165, 248)
    for T, name in zip(Ts, names):   # a downscaled copy covers the whole frame at its own size
        c = (project(K, T, Xb) + 0.5) * [small[1] / hw[1], small[0] / hw[0]] - 0.5
        assert cv2.imwrite(str(scene / "images_4" / name), draw_blobs(small, c, sigma=2.2)[..., ::-1],
                           [cv2.IMWRITE_JPEG_QUALITY, 98])
    out = tmp_path / "out"
    assert convert_mipnerf360.main(["--root", str(tmp_path / "360_v2"), "--out", str(out)]) == 0
    pairs = load_pairs(out / "test", size=SIZE)
    assert len(pairs) == 6
    for p in pairs:
        i, j = p.meta["views"]
        check_pair(p, [K, K], [Ts[i], Ts[j]], hw, Xb)
    # this file's text and binary writers describe the same model (pycolmap reads both alike)
    write_colmap_text(tmp_path / "txt", K, hw, Ts, names, obs, X)
    a, b = load_colmap(scene / "sparse/0"), load_colmap(tmp_path / "txt")
    np.testing.assert_allclose(a.K, b.K)
    np.testing.assert_allclose(a.extrinsics, b.extrinsics, atol=1e-12)
    assert [sorted(o) for o in a.observations] == [sorted(o) for o in b.observations]


def test_mipnerf360_downscaled_images_matched_by_order(tmp_path):
    scene = tmp_path / "s"
    (scene / "images").mkdir(parents=True)
    (scene / "images_4").mkdir()
    for k in range(3):
        (scene / "images" / f"IMG_{k}.JPG").write_bytes(b"")
        (scene / "images_4" / f"frame_{k:05d}.png").write_bytes(b"")
    got = convert_mipnerf360.image_paths(scene, "images_4", ["IMG_2.JPG", "IMG_0.JPG"])
    assert [Path(p).name for p in got] == ["frame_00002.png", "frame_00000.png"]


def test_help_says_what_was_not_checked(capsys):
    for mod in (convert_dtu, convert_eth3d, convert_mipnerf360):
        with pytest.raises(SystemExit):
            mod.main(["--help"])
        text = capsys.readouterr().out
        assert "Not checked against the real files" in text and "--size" in text and "--full-frame" in text


def test_size_must_fit_the_patch_size(tmp_path):
    with pytest.raises(SystemExit):
        convert_eth3d.main(["--root", str(tmp_path), "--out", str(tmp_path / "o"), "--size", "100"])


# --------------------------------------------------------------------------------------------
# the older small inputs (the shared COLMAP model; a rendered pair as a DTU scan), whole frames
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rendered_pair():
    return scenes.render_pair("chair", 1, "small", 50, (32, 40), seed=0)


def test_convert_scripts_on_small_inputs(tmp_path, rendered_pair, shared_dir):
    pair = rendered_pair
    # ETH3D layout around the shared COLMAP model (no images: correspondences only)
    scene = tmp_path / "eth3d" / "maupertuis"
    scene.mkdir(parents=True)
    (scene / "dslr_calibration_undistorted").symlink_to(shared_dir / "data/colmap_maupertuis/reconstruction")
    assert convert_eth3d.main(["--root", str(tmp_path / "eth3d"), "--out", str(tmp_path / "o1"), "--full-frame"]) == 0
    m = json.loads((tmp_path / "o1/maupertuis/manifest.json").read_text())
    assert len(m["files"]) == 6
    p = PairSample.from_npz(tmp_path / "o1/maupertuis" / sorted(m["files"])[0])
    assert p.image_size(0) == (291, 518) and np.median(sampson(p.pts1, p.pts2, p.F)) < 0.5
    # DTU layout written from a rendered pair
    root = tmp_path / "dtu"
    (root / "Cameras").mkdir(parents=True)
    (root / "Depths/scan1_train").mkdir(parents=True)
    for v in range(2):
        write_dtu_cam(root / f"Cameras/{v:08d}_cam.txt", pair.K[v], pair.extrinsics[v])
        d = np.where(np.isfinite(pair.depth[v]), pair.depth[v], 0)
        write_pfm(root / f"Depths/scan1_train/depth_map_{v:04d}.pfm", d)
    # 40 x 32 is not one of DTU's sizes, so it is given (--cam-size) instead of guessed
    assert convert_dtu.main(["--root", str(root), "--out", str(tmp_path / "o2"), "--scans", "1",
                             "--cam-size", "32", "40", "--full-frame"]) == 0
    m = json.loads((tmp_path / "o2/test/scan1/manifest.json").read_text())
    p = PairSample.from_npz(tmp_path / "o2/test/scan1" / next(iter(m["files"])))
    assert len(p.pts1) > 0 and sampson(p.pts1, p.pts2, p.F).max() < 1e-3
