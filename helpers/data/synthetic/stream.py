"""The organism's own training data: a fast analytic ray caster of textured primitives (numpy).

Why a separate source from :mod:`helpers.data.synthetic.scenes`: training on 2 CPU cores needs tens of thousands
of pairs rendered on the fly in a few milliseconds each, with the exact ground truth the losses
need (cameras, depth, dense visible correspondences). Scenes are a textured ground disc with 2-5
boxes, spheres and cylinders near the origin; every surface carries a *solid* 3D texture
(checkers + sinusoids of random frequencies and colours) under Lambertian light, so appearance is
view-independent and every visible point is matchable. Cameras follow the study's configurations:
``stereo`` (parallel, horizontal baseline), ``small`` (10-25 deg between optical axes), ``medium``
(45-75), ``large`` (90-120), focal lengths 24-100 mm on a 36 mm sensor.

Samples are :class:`helpers.data.PairSample`-shaped (a small dataclass of numpy arrays, cheap to
batch; :meth:`Pair.to_sample` gives the PairSample); :func:`pair` is deterministic given its seed.
The configurations and focal lengths are those of :mod:`helpers.data.synthetic.scenes` (``CONFIGS``,
``FOCALS_MM``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from helpers import geometry
from helpers.data.pairs import PairSample, depth_visible, direction_views, views_from_samples
from helpers.data.synthetic import assets, scenes
from helpers.data.synthetic.render import LIGHTINGS
from helpers.data.synthetic.scenes import CONFIGS, FOCALS_MM

ORBIT_ANGLES = (3.0, 120.0)   # training pairs: any angle in this range (config "orbit"), not only the four bins


@dataclass
class Pair:
    """One rendered pair, in the book's pair format (see CONTRIBUTING.md, "Pair format")."""

    images: np.ndarray        # (2, H, W, 3) uint8
    K: np.ndarray             # (2, 3, 3)
    extrinsics: np.ndarray    # (2, 3, 4) camera-from-world (world = the scene frame, not view 0)
    depth: np.ndarray         # (2, H, W) float32, inf = no surface
    meta: dict = field(default_factory=dict)

    @property
    def F(self) -> np.ndarray:
        """F with ``x2^T F x1 = 0`` (float64, unit Frobenius norm, sign fixed)."""
        return geometry.fundamental_from_cameras(self.K[0], self.extrinsics[0], self.K[1], self.extrinsics[1])

    def correspondences(self, stride: int = 1, direction: str = "12") -> tuple[np.ndarray, np.ndarray]:
        """Visible correspondences ``(pts_src, pts_dst)`` ``(N, 2)`` from pixel centres of the source view."""
        a, b = direction_views(direction)
        return correspond(self.depth[a], self.K[a], self.extrinsics[a], self.depth[b], self.K[b],
                          self.extrinsics[b], stride)

    def to_sample(self):
        """This pair as a :class:`helpers.data.PairSample` (what the book's scoring code takes)."""
        p1, p2 = self.correspondences()
        return PairSample(self.images, self.K, self.extrinsics, self.depth, self.F.astype(np.float32),
                          p1, p2, dict(self.meta))

    @property
    def pts1(self) -> np.ndarray:
        return self.correspondences()[0]

    @property
    def pts2(self) -> np.ndarray:
        return self.correspondences()[1]


def correspond(d1, K1, T1, d2, K2, T2, stride: int = 1, rel_tol: float = 0.01):
    """Pixels of view 1 (every ``stride``) whose surface point is visible in view 2, and where it lands.

    Visible: inside view 2, in front of it, and at the depth view 2 sees there (two-sided
    :func:`helpers.data.pairs.depth_visible`, ``rel_tol`` plus 0.02 scene units: the analytic
    renderer's depth is exact, the slack absorbs nearest-pixel lookup on slanted surfaces).
    Returns ``pts1, pts2 (N, 2)`` float32.
    """
    h, w = d1.shape
    ys, xs = np.mgrid[0:h:stride, 0:w:stride]
    z = d1[ys, xs]
    ok = np.isfinite(z)
    xs, ys, z = xs[ok].astype(np.float64), ys[ok].astype(np.float64), z[ok].astype(np.float64)
    pix = np.stack([xs, ys, np.ones_like(xs)], -1)
    Xc = (pix @ np.linalg.inv(K1).T) * z[:, None]
    Xw = (Xc - T1[:, 3]) @ T1[:, :3]               # R^T (x - t)
    X2 = Xw @ T2[:, :3].T + T2[:, 3]
    front = X2[:, 2] > 1e-6
    uv = (X2 @ K2.T)
    uv = uv[:, :2] / np.where(front, X2[:, 2], 1.0)[:, None]
    inside = front & (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    vis = inside & depth_visible(X2[:, 2], d2[v, u], rel_tol, abs_tol=0.02)
    return (np.stack([xs, ys], -1)[vis].astype(np.float32), uv[vis].astype(np.float32))


# ----------------------------------------------------------------------------------------------
# Scenes


def _texture_params(rng: np.random.Generator, centre, extent: float, n_cells: int) -> dict:
    """A non-periodic solid texture: random-colour Voronoi cells in 3D, modulated by a sinusoid."""
    seeds = np.asarray(centre) + rng.uniform(-extent, extent, (n_cells, 3))
    palette = rng.uniform(0.05, 0.95, (3, 3))
    mix = rng.dirichlet(np.ones(3) * 0.7, n_cells)
    return {"seeds": seeds, "colors": np.clip(mix @ palette + rng.normal(0, 0.08, (n_cells, 3)), 0, 1),
            "dir": rng.normal(size=3), "freq": rng.uniform(2.0, 6.0), "phase": rng.uniform(0, 6.3),
            "amp": rng.uniform(0.05, 0.2)}


def _shade_texture(p: np.ndarray, tex: dict) -> np.ndarray:
    """Solid texture at points ``p (N, 3)`` -> colours ``(N, 3)``."""
    if "tree" not in tex:
        tex["tree"] = cKDTree(tex["seeds"])
    col = tex["colors"][tex["tree"].query(p)[1]]
    d = tex["dir"] / np.linalg.norm(tex["dir"])
    wave = np.sin(p @ d * tex["freq"] * 2 * np.pi + tex["phase"])
    return np.clip(col * (1 - tex["amp"] + tex["amp"] * wave[:, None]), 0, 1)


def random_scene(rng: np.random.Generator) -> dict:
    n = int(rng.integers(2, 6))
    objects = []
    for _ in range(n):
        kind = rng.choice(["box", "sphere", "cylinder"], p=[0.45, 0.3, 0.25])
        r = rng.uniform(0, 1.3)
        a = rng.uniform(0, 2 * np.pi)
        cx, cy = r * np.cos(a), r * np.sin(a)
        if kind == "sphere":
            rad = rng.uniform(0.25, 0.6)
            objects.append({"kind": "sphere", "c": np.array([cx, cy, rad]), "r": rad})
        elif kind == "box":
            hs = rng.uniform(0.15, 0.55, 3)
            yaw = rng.uniform(0, np.pi)
            R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
            objects.append({"kind": "box", "c": np.array([cx, cy, hs[2]]), "hs": hs, "R": R})
        else:
            rad, hh = rng.uniform(0.15, 0.45), rng.uniform(0.2, 0.7)
            objects.append({"kind": "cylinder", "c": np.array([cx, cy, hh]), "r": rad, "hh": hh})
        ext = max(objects[-1].get("r", 0), *objects[-1].get("hs", [0]), objects[-1].get("hh", 0)) * 1.2
        objects[-1]["tex"] = _texture_params(rng, objects[-1]["c"], ext, int(rng.integers(12, 40)))
    light = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 1.5)])
    ground_r = rng.uniform(3.0, 5.0)
    ground_tex = _texture_params(rng, (0, 0, 0), ground_r, int(rng.integers(60, 140)))
    ground_tex["seeds"][:, 2] = 0.0
    return {"objects": objects, "ground_tex": ground_tex, "ground_r": ground_r,
            "light": light / np.linalg.norm(light), "ambient": rng.uniform(0.3, 0.5),
            "sky": rng.uniform(0.3, 1.0, 3)}


def _intersect(o: np.ndarray, d: np.ndarray, obj: dict):
    """Ray hits with one primitive: distances ``(N,)`` (inf = miss) and normals ``(N, 3)``."""
    n = len(d)
    if obj["kind"] == "sphere":
        oc = o - obj["c"]
        b = d @ oc
        c = oc @ oc - obj["r"] ** 2
        disc = b * b - c
        t = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        t = np.where(t > 1e-4, t, np.inf)
        nrm = (o + t[:, None] * d - obj["c"]) / obj["r"]
        return t, nrm
    if obj["kind"] == "box":
        R = obj["R"]
        ol = R.T @ (o - obj["c"])
        dl = d @ R                                    # rows: R^T d
        dl = np.where(np.abs(dl) < 1e-9, 1e-9, dl)
        t1 = (-obj["hs"] - ol) / dl
        t2 = (obj["hs"] - ol) / dl
        tmin = np.minimum(t1, t2)
        tnear = tmin.max(1)
        tfar = np.maximum(t1, t2).min(1)
        t = np.where((tnear < tfar) & (tnear > 1e-4), tnear, np.inf)
        axis = tmin.argmax(1)
        nl = np.zeros((n, 3))
        nl[np.arange(n), axis] = -np.sign(dl[np.arange(n), axis])
        return t, nl @ R.T
    # vertical cylinder with caps
    c, r, hh = obj["c"], obj["r"], obj["hh"]
    oc = o - c
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = d[:, 0] * oc[0] + d[:, 1] * oc[1]
    cc = oc[0] ** 2 + oc[1] ** 2 - r * r
    disc = b * b - a * cc
    ts = np.where((disc > 0) & (a > 1e-9), (-b - np.sqrt(np.maximum(disc, 0))) / np.maximum(a, 1e-9), np.inf)
    zs = oc[2] + ts * d[:, 2]
    ts = np.where((np.abs(zs) <= hh) & (ts > 1e-4), ts, np.inf)
    tc = np.where(np.abs(d[:, 2]) > 1e-9, (hh - oc[2]) / np.where(np.abs(d[:, 2]) > 1e-9, d[:, 2], 1), np.inf)
    pc = oc + tc[:, None] * d
    tc = np.where((pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r * r) & (tc > 1e-4), tc, np.inf)
    t = np.minimum(ts, tc)
    p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
    nrm = np.where((tc < ts)[:, None], np.array([0.0, 0.0, 1.0]), np.stack([p[:, 0], p[:, 1], 0 * p[:, 0]], 1) / r)
    return t, nrm


def render(scene: dict, K: np.ndarray, T: np.ndarray, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """RGB ``(H, W, 3)`` uint8 and depth ``(H, W)`` float32 (camera z; inf where nothing is hit)."""
    h, w = hw
    ys, xs = np.mgrid[0:h, 0:w]
    pix = np.stack([xs.ravel(), ys.ravel(), np.ones(h * w)], -1).astype(np.float64)
    R, t = T[:, :3], T[:, 3]
    dc = pix @ np.linalg.inv(K).T                         # camera ray directions (z = 1)
    d = dc @ R                                            # world directions (R^T dc)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / norm
    o = -R.T @ t
    best = np.full(h * w, np.inf)
    nrm = np.zeros((h * w, 3))
    idx = np.full(h * w, -2)
    # ground disc z = 0
    tg = np.where(d[:, 2] < -1e-9, -o[2] / np.where(d[:, 2] < -1e-9, d[:, 2], -1), np.inf)
    pg = o + np.where(np.isfinite(tg), tg, 0)[:, None] * d
    tg = np.where(pg[:, 0] ** 2 + pg[:, 1] ** 2 < scene["ground_r"] ** 2, tg, np.inf)
    hit = tg < best
    best[hit], idx[hit], nrm[hit] = tg[hit], -1, (0, 0, 1)
    for k, obj in enumerate(scene["objects"]):
        tk, nk = _intersect(o, d, obj)
        hit = tk < best
        best[hit], idx[hit], nrm[hit] = tk[hit], k, nk[hit]
    rgb = np.tile(scene["sky"] * (0.8 + 0.2 * d[:, 2:3].clip(0, 1)), (1, 1))
    p = o + np.where(np.isfinite(best), best, 0)[:, None] * d
    shade = scene["ambient"] + (1 - scene["ambient"]) * np.clip(nrm @ scene["light"], 0, 1)
    for k in range(-1, len(scene["objects"])):
        m = idx == k
        if m.any():
            tex = scene["ground_tex"] if k < 0 else scene["objects"][k]["tex"]
            rgb[m] = _shade_texture(p[m], tex) * shade[m, None]
    depth = np.where(np.isfinite(best), best / norm[:, 0], np.inf).astype(np.float32)
    img = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    return img.reshape(h, w, 3), depth.reshape(h, w)


def _camera_pair(rng: np.random.Generator, config: str, max_angle: float | None, focal_mm: float | None = None):
    el1 = np.deg2rad(rng.uniform(15, 55))
    az1 = rng.uniform(0, 2 * np.pi)
    focal = [float(rng.choice(FOCALS_MM)) for _ in range(2)]
    if focal_mm is not None:
        focal = [float(focal_mm)] * 2
    if config == "stereo":
        focal[1] = focal[0]
    dist = rng.uniform(3.5, 5.0) * (focal[0] / 35.0) ** 0.6
    target = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.0, 0.4)])
    eye1 = target + dist * np.array([np.cos(el1) * np.cos(az1), np.cos(el1) * np.sin(az1), np.sin(el1)])
    T1 = geometry.look_at(eye1, target)
    if config == "stereo":
        base = rng.uniform(0.2, 0.6) * (dist / 4.0)
        eye2 = eye1 + T1[0, :3] * base * rng.choice([-1, 1])
        T2 = np.concatenate([T1[:, :3], -T1[:, :3] @ eye2[:, None]], axis=1)
        return T1, T2, focal
    lo, hi = ORBIT_ANGLES if config == "orbit" else CONFIGS[config]
    if max_angle is not None:
        hi = max(lo, min(hi, max_angle))
    for attempt in range(100):
        ang = np.deg2rad(rng.uniform(lo, hi))
        if attempt:  # large angles need low elevations: redraw both
            el1 = np.deg2rad(rng.uniform(10, 55 - 0.4 * attempt if attempt < 100 else 15))
            eye1 = target + dist * np.array([np.cos(el1) * np.cos(az1), np.cos(el1) * np.sin(az1), np.sin(el1)])
            T1 = geometry.look_at(eye1, target)
        el2 = np.clip(el1 + np.deg2rad(rng.uniform(-15, 15)), np.deg2rad(8), np.deg2rad(70))
        # azimuth step that gives the wanted angle between the viewing directions
        c = (np.cos(ang) - np.sin(el1) * np.sin(el2)) / (np.cos(el1) * np.cos(el2))
        if abs(c) > 1:
            continue
        az2 = az1 + rng.choice([-1, 1]) * np.arccos(c)
        dist2 = dist * rng.uniform(0.85, 1.15) * (focal[1] / focal[0]) ** 0.6
        target2 = target + rng.normal(0, 0.1, 3)
        eye2 = target2 + dist2 * np.array([np.cos(el2) * np.cos(az2), np.cos(el2) * np.sin(az2), np.sin(el2)])
        T2 = geometry.look_at(eye2, target2)
        if lo <= float(geometry.camera_angle_deg(T1, T2)) <= hi + 5 or attempt > 90:
            return T1, T2, focal
    raise RuntimeError(f"could not place a {config} camera pair")


def pair(seed: int, config: str | None = None, size: int = 128, max_angle: float | None = None,
         config_probs: dict | None = None, min_overlap: float = 0.15, focal_mm: float | None = None) -> Pair:
    """Render one pair from ``seed`` (deterministic). Re-draws (up to 8 times) pairs with little overlap.

    ``config``: one of :data:`CONFIGS`, or ``"orbit"`` (any angle in :data:`ORBIT_ANGLES`);
    ``focal_mm``: both views at this focal length (default: random from :data:`FOCALS_MM`).
    """
    rng = np.random.default_rng(seed)
    for attempt in range(8):
        cfg = config
        if cfg is None:
            probs = config_probs or {c: 0.25 for c in CONFIGS}
            cfg = str(rng.choice(list(probs), p=np.array(list(probs.values())) / sum(probs.values())))
        scene = random_scene(rng)
        T1, T2, focal = _camera_pair(rng, cfg, max_angle, focal_mm)
        K = geometry.intrinsics_from_focal(np.asarray(focal, np.float64), size, size)
        im1, d1 = render(scene, K[0], T1, (size, size))
        im2, d2 = render(scene, K[1], T2, (size, size))
        p1, _ = correspond(d1, K[0], T1, d2, K[1], T2, stride=4)
        overlap = len(p1) / (size // 4) ** 2
        if overlap >= min_overlap or attempt == 7:
            break
    return Pair(images=np.stack([im1, im2]), K=K, extrinsics=np.stack([T1, T2]), depth=np.stack([d1, d2]),
                meta={"seed": seed, "config": cfg, "focal_mm": focal,
                      "angle_deg": float(geometry.camera_angle_deg(T1, T2)), "overlap": overlap,
                      "source": "organism_data"})


SPLIT_SEEDS = {"train": 0, "val": 10_000_000, "test": 20_000_000}


def split(name: str, n_per_config: int, size: int = 128, focal_mm: float | None = None) -> list[Pair]:
    """Fixed evaluation pairs: ``n_per_config`` of each camera configuration, disjoint seeds per split
    (``focal_mm``: both views at this focal length; default random per pair)."""
    base = SPLIT_SEEDS[name]
    return [pair(base + 1000 * k + i, config=c, size=size, focal_mm=focal_mm) for k, c in enumerate(CONFIGS)
            for i in range(n_per_config)]


# ----------------------------------------------------------------------------------------------
# Batches for the organism


def relative_cameras(ext: np.ndarray) -> np.ndarray:
    """``(S, 3, 4)`` camera-from-world -> the same cameras with world = view 0's camera frame."""
    R0, t0 = ext[0, :, :3], ext[0, :, 3]
    out = []
    for T in ext:
        R = T[:, :3] @ R0.T
        out.append(np.concatenate([R, (T[:, 3] - R @ t0)[:, None]], 1))
    return np.stack(out)


TARGET_KEYS = ("ext", "K", "points", "point_mask", "track", "track_xy")   # the arrays of targets() that batch


def targets(p: Pair, patch: int = 16, stride: int = 4) -> dict:
    """Training targets of one pair, in view 0's frame at the scale where view 0's points have mean norm 1.

    ``ext (2, 3, 4)``, ``K (2, 3, 3)``, ``points (2, h, w, 3)`` at 1/stride resolution with
    ``point_mask (2, h, w)``, ``track (2, P)``: for each patch centre of view a, the patch of
    view 1-a it is seen in (-1: not visible there), ``track_xy (2, P, 2)``: where exactly (in
    :func:`normalized_xy` units; 0 where ``track`` is -1), ``scale``.
    """
    ext = relative_cameras(p.extrinsics)
    H, W = p.depth.shape[1:]
    off = stride // 2
    ys, xs = np.mgrid[off:H:stride, off:W:stride]
    pts, masks = [], []
    for v in range(2):
        z = p.depth[v][ys, xs].astype(np.float64)
        m = np.isfinite(z)
        pix = np.stack([xs, ys, np.ones_like(xs)], -1).astype(np.float64)
        Xc = (pix @ np.linalg.inv(p.K[v]).T) * np.where(m, z, 0)[..., None]
        X0 = (Xc - ext[v][:, 3]) @ ext[v][:, :3]
        pts.append(np.where(m[..., None], X0, 0))
        masks.append(m)
    scale = float(np.linalg.norm(pts[0][masks[0]], axis=-1).mean()) if masks[0].any() else 1.0
    ext[:, :, 3] /= scale
    gh, gw = H // patch, W // patch
    track = np.full((2, gh * gw), -1, dtype=np.int64)
    track_xy = np.zeros((2, gh * gw, 2), dtype=np.float32)
    for a in range(2):
        src, dst = p.correspondences(stride=1, direction="12" if a == 0 else "21")
        # patch-centre pixels of view a (the pixel just below-right of the centre)
        cx = (src[:, 0] % patch == patch // 2) & (src[:, 1] % patch == patch // 2)
        si = (src[cx, 1] // patch).astype(int) * gw + (src[cx, 0] // patch).astype(int)
        dj = np.clip(np.floor((dst[cx, 1] + 0.5) / patch), 0, gh - 1).astype(int) * gw + \
            np.clip(np.floor((dst[cx, 0] + 0.5) / patch), 0, gw - 1).astype(int)
        track[a, si] = dj
        track_xy[a, si] = normalized_xy(dst[cx], (H, W))
    return {"ext": ext.astype(np.float32), "K": p.K.astype(np.float32),
            "points": (np.stack(pts) / scale).astype(np.float32), "point_mask": np.stack(masks),
            "track": track, "track_xy": track_xy, "scale": scale}


def normalized_xy(xy: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates (pixel centres at integers) -> ``[-1, 1]`` across the image (the match head's units)."""
    h, w = hw
    return np.stack([(xy[..., 0] + 0.5) / w * 2 - 1, (xy[..., 1] + 0.5) / h * 2 - 1], -1).astype(np.float32)


def collate(pairs: list[Pair], patch: int = 16, stride: int = 4) -> dict:
    """Stack pairs into torch tensors: ``views (B, 2, 3, H, W)`` in [0, 1] and the :func:`targets`."""
    tg = [targets(p, patch, stride) for p in pairs]
    out = {k: torch.as_tensor(np.stack([t[k] for t in tg])) for k in TARGET_KEYS}
    out["scale"] = torch.tensor([t["scale"] for t in tg])
    out["views"] = views_from_samples(pairs)
    return out


# ----------------------------------------------------------------------------------------------
# The book's synthetic scenes (helpers.data.synthetic.scenes) as a second training source


def from_sample(sample) -> Pair:
    """A :class:`helpers.data.PairSample` as a :class:`Pair` (depth 0 -> inf)."""
    depth = np.asarray(sample.depth, dtype=np.float32).copy()
    depth[~(depth > 0)] = np.inf
    return Pair(images=np.asarray(sample.images), K=np.asarray(sample.K, dtype=np.float64),
                extrinsics=np.asarray(sample.extrinsics, dtype=np.float64), depth=depth, meta=dict(sample.meta))


def scenes_pair(seed: int, size: int = 128, config_probs: dict | None = None, focal_mm: float | None = None,
                vary_lighting: bool = True) -> Pair:
    """A random *train-split* pair of :mod:`helpers.data.synthetic.scenes` (train instances only, random category,
    configuration, focal lengths, lighting and scene seed). ``config_probs`` may name ``"orbit"``
    (any angle in :data:`ORBIT_ANGLES`); ``focal_mm`` fixes both focal lengths; ``vary_lighting=False``
    keeps the default three-point lighting."""
    rng = np.random.default_rng([seed, 7])
    probs = config_probs or {c: 0.25 for c in CONFIGS}
    config = str(rng.choice(list(probs), p=np.array(list(probs.values())) / sum(probs.values())))
    category = str(rng.choice(assets.UNIQUE + assets.SYMMETRIC))
    instance = int(rng.choice(list(scenes.TRAIN)))
    f1 = float(rng.choice(FOCALS_MM))
    f2 = f1 if config == "stereo" or rng.random() < 0.5 else float(rng.choice(FOCALS_MM))
    if focal_mm is not None:
        f1 = f2 = float(focal_mm)
    light = str(rng.choice(LIGHTINGS)) if rng.random() < 0.3 and vary_lighting else "three_point"
    orbit = config == "orbit"
    s = scenes.render_pair(category, instance, "medium" if orbit else config, (f1, f2), size, light,
                           seed=int(rng.integers(1000, 10**6)), pair_index=int(rng.integers(0, 5)),
                           angle_range=ORBIT_ANGLES if orbit else None)
    p = from_sample(s)
    p.meta.update(source="helpers.data.synthetic.scenes", config=config, overlap=len(s.pts1) / size ** 2,
                  angle_deg=float(geometry.camera_angle_deg(p.extrinsics[0], p.extrinsics[1])))
    return p


TRAIN_CONFIG_PROBS = {"stereo": 0.15, "orbit": 0.85}


def training_pair(seed: int, size: int = 128, scenes_frac: float = 0.5, focal_mm: float | None = 50.0,
                  config_probs: dict | None = None) -> Pair:
    """One training pair from ``seed``: the book's scenes (train instances) or the organism's textured
    primitives, stereo or an orbit of any angle in :data:`ORBIT_ANGLES`, cameras circling either way,
    view 0 the reference. Fixed focal length and default lighting unless ``focal_mm=None``."""
    probs = config_probs or TRAIN_CONFIG_PROBS
    if (seed % 1000) / 1000 < scenes_frac:
        return scenes_pair(seed, size=size, config_probs=probs, focal_mm=focal_mm, vary_lighting=focal_mm is None)
    return pair(seed, size=size, config_probs=probs, focal_mm=focal_mm)
