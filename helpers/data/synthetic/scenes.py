"""Scenes, camera configurations, splits, and pair/triplet rendering (the study's sec. 3.3, app. A).

World frame: z up, the floor is ``z = 0``, the object stands at the origin. Cameras follow
CONTRIBUTING.md (OpenCV axes, camera-from-world ``T = [R | t]``, ``fx = focal_mm / 36 * W``).

Camera configurations (angle between the optical axes):

    stereo  parallel image planes, horizontal baseline (camera 2 = camera 1 moved along its x axis)
    small   10-25 deg      medium  45-75 deg      large  90-120 deg

Triplets (``render_triplet``): a reference camera (view 0) and two others on one arc spanning
``small`` 10-25, ``medium`` 45-75 or ``large`` 90-140 deg, with the reference in the ``middle``
(others at -span/2, +span/2), on the ``left`` (+span/2, +span) or ``right`` (-span/2, -span).

``render_pair(category, instance, config, focal_mm, resolution, lighting, seed, pair_index)`` is
all a training loop needs; ``split_specs(split, scale)`` lists the pairs of the study's splits.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import trimesh

from helpers import geometry
from helpers.data.pairs import (PairSample, dense_correspondences, meta_from_bytes, meta_to_bytes, read_npz,
                                write_npz_deterministic)
from helpers.data.synthetic import assets as _assets
from helpers.data.synthetic.render import LIGHTINGS, Material, Part, Scene, lighting_preset, render_view

__all__ = ["CONFIGS", "TRIPLET_CONFIGS", "TRIPLET_POSITIONS", "FOCALS_MM", "LIGHTINGS", "SPLITS",
           "SceneSpec", "TripletSample", "build_scene", "sample_pair_cameras", "render_views",
           "render_pair", "render_triplet", "split_specs", "pair_cameras", "split_angles",
           "use_shapenet", "triplet_specs", "intrinsics"]

CONFIGS = {"stereo": (0.0, 0.0), "small": (10.0, 25.0), "medium": (45.0, 75.0), "large": (90.0, 120.0)}
TRIPLET_CONFIGS = {"small": (10.0, 25.0), "medium": (45.0, 75.0), "large": (90.0, 140.0)}
TRIPLET_POSITIONS = ("middle", "left", "right")
FOCALS_MM = (24, 35, 40, 50, 70, 85, 100)
SENSOR_MM = 36.0


def _rng(*keys) -> np.random.Generator:
    """A generator seeded by a tuple of ints/strings, stable across runs and platforms."""
    ints = [k if isinstance(k, (int, np.integer)) else zlib.crc32(str(k).encode()) for k in keys]
    return np.random.default_rng([int(i) & 0xFFFFFFFF for i in ints])


# --------------------------------------------------------------------------------------------
# cameras
# --------------------------------------------------------------------------------------------

def intrinsics(focal_mm: float, width: int, height: int) -> np.ndarray:
    """``K`` with ``fx = fy = focal_mm / 36 * W`` and the principal point at the image centre."""
    return np.asarray(geometry.intrinsics_from_focal(np.float64(focal_mm), int(width), int(height)))


def _unit(az, el):
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _rotate_towards(u, theta, phi):
    """Rotate unit vector ``u`` by ``theta`` along the sphere, heading ``phi`` (0 = horizontal)."""
    up = np.array([0.0, 0.0, 1.0])
    e1 = up - up @ u * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    w = np.cos(phi) * e2 + np.sin(phi) * e1
    return np.cos(theta) * u + np.sin(theta) * w


def _elevation(u):
    return np.degrees(np.arcsin(np.clip(u[2], -1, 1)))


def sample_pair_cameras(config: str, rng: np.random.Generator, target=(0, 0, 0.5),
                        distance: float = 4.0, angle_range: tuple[float, float] | None = None):
    """Two camera-from-world ``(3, 4)`` matrices in configuration ``config`` (see ``CONFIGS``).

    The second camera moves along the sphere by the configuration's angle, heading within 35 deg of
    horizontal, to the left or to the right with equal probability (cameras circle both ways, so
    the relative rotation says nothing until the images are read). ``angle_range`` (deg) replaces
    the configuration's range (training data with continuous angles; ``config`` must not be stereo).
    """
    if config not in CONFIGS:
        raise ValueError(f"unknown config {config!r}; expected one of {tuple(CONFIGS)}")
    target = np.asarray(target, float)
    for _ in range(200):
        u1 = _unit(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(10, 40)))
        d1 = distance * rng.uniform(0.9, 1.1)
        jit = rng.normal(0, 0.04 * distance, size=(2, 3))
        T1 = geometry.look_at(target + d1 * u1, target + jit[0])
        if config == "stereo":
            b = d1 * rng.uniform(0.12, 0.3) * rng.choice([-1, 1])
            T2 = T1.copy()
            T2[:, 3] -= T1[:, :3] @ (b * T1[0, :3])  # centre moves by b along camera x
            return T1, T2
        lo, hi = CONFIGS[config] if angle_range is None else angle_range
        theta = np.radians(rng.uniform(lo, hi))
        heading = np.radians(rng.uniform(-35, 35)) + np.pi * rng.choice([0, 1])   # left or right
        u2 = _rotate_towards(u1, theta, heading)
        if not 5 <= _elevation(u2) <= 75:
            continue
        T2 = geometry.look_at(target + distance * rng.uniform(0.9, 1.1) * u2, target + jit[1])
        if lo <= geometry.camera_angle_deg(T1, T2) <= hi:
            return T1, T2
    raise RuntimeError(f"could not sample cameras for {config}")  # pragma: no cover


def sample_triplet_cameras(config: str, position: str, rng, target=(0, 0, 0.5), distance=4.0):
    """Three cameras: view 0 is the reference (see the module docstring)."""
    if config not in TRIPLET_CONFIGS or position not in TRIPLET_POSITIONS:
        raise ValueError(f"config in {tuple(TRIPLET_CONFIGS)}, position in {TRIPLET_POSITIONS}; "
                         f"got {config!r}, {position!r}")
    target = np.asarray(target, float)
    lo, hi = TRIPLET_CONFIGS[config]
    for _ in range(200):
        u0 = _unit(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(15, 35)))
        span = np.radians(rng.uniform(lo, hi))
        phi = np.radians(rng.uniform(-15, 15))
        offs = {"middle": (-span / 2, span / 2), "left": (span / 2, span),
                "right": (-span / 2, -span)}[position]
        us = [u0] + [_rotate_towards(u0, o, phi) for o in offs]
        if not all(5 <= _elevation(u) <= 75 for u in us):
            continue
        Ts = [geometry.look_at(target + distance * rng.uniform(0.95, 1.05) * u, target) for u in us]
        return Ts
    raise RuntimeError("could not sample triplet cameras")  # pragma: no cover


# --------------------------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SceneSpec:
    """What stands on the floor. ``copies > 1``: a repetition scene, ``copies`` identical
    instances on a circle, each turned by ``360 / copies`` deg (exact rotational symmetry)."""

    category: str
    instance: int = 0
    copies: int = 1
    yaw_deg: float = 0.0
    floor: bool = True
    floor_pattern: str = "noise"

    @property
    def extent(self) -> float:
        """Rough radius of the scene (for framing)."""
        return 1.0 if self.copies == 1 else _rep_layout(self.copies)[0] + _rep_layout(self.copies)[1]

    @property
    def target(self):
        return (0.0, 0.0, 0.45 if self.copies == 1 else 0.3)


def _rep_layout(copies):
    scale = 0.55
    radius = max(1.2, 1.15 * scale / np.sin(np.pi / copies))
    return radius, scale


def _yaw(deg, tx=0.0, ty=0.0, s=1.0):
    a = np.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, :3] *= s
    T[:2, 3] = tx, ty
    return T


_SHAPENET_ROOT = None


def use_shapenet(root=None):
    """Render real ShapeNetCore v2 meshes (``root/<synset>/<model>/models/model_normalized.obj``)
    instead of the procedural stand-ins: instance ``i`` of a category is its ``i``-th model in
    sorted order, with a seeded procedural texture (ShapeNet's own textures are not read).
    ``None`` switches back. Categories without a ShapeNet synset stay procedural."""
    global _SHAPENET_ROOT
    _SHAPENET_ROOT = None if root is None else str(root)
    _asset.cache_clear()
    build_scene.cache_clear()


@lru_cache(maxsize=16)
def _asset(category: str, instance: int):
    seed = _assets.instance_seed(category, instance)
    if _SHAPENET_ROOT is not None and category in _assets.SHAPENET_SYNSETS:
        files = _assets.shapenet_models(_SHAPENET_ROOT, category)
        return _assets.load_mesh_asset(files[instance % len(files)], y_up=True, seed=seed)
    return _assets.make_asset(category, seed)


@lru_cache(maxsize=16)
def build_scene(spec: SceneSpec) -> Scene:
    """The ray-casting scene of ``spec`` (cached: rendering many views of one scene is cheap)."""
    scene = Scene()
    if spec.floor:
        # a disc as a polar grid (60 sectors: symmetric under the repetition scenes' 360/k
        # turns for k = 3, 4, 5, 6); one fan of long thin triangles would slow Embree down
        rings, sectors = np.array([0.0, 1.5, 3.0, 6.0, 12.0]), 60
        a = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
        verts = np.concatenate([[[0, 0, 0]]] + [np.stack([r * np.cos(a), r * np.sin(a), np.zeros(sectors)], 1)
                                                 for r in rings[1:]])
        k = np.arange(sectors)
        faces = [np.stack([np.zeros(sectors, int), 1 + k, 1 + (k + 1) % sectors], 1)]
        for ri in range(len(rings) - 2):
            o0, o1 = 1 + ri * sectors, 1 + (ri + 1) * sectors
            faces.append(np.stack([o0 + k, o1 + k, o1 + (k + 1) % sectors], 1))
            faces.append(np.stack([o0 + k, o1 + (k + 1) % sectors, o0 + (k + 1) % sectors], 1))
        disc = trimesh.Trimesh(verts, np.concatenate(faces), process=False)
        mat = Material((0.78, 0.76, 0.72), (0.55, 0.53, 0.5), spec.floor_pattern, 1.5, 0.55, octaves=1)
        scene.add(Part(disc, mat), None, instance=1)
    parts = _asset(spec.category, spec.instance)
    if spec.copies == 1:
        for p in parts:
            scene.add(p, _yaw(spec.yaw_deg), instance=2)
    else:
        radius, s = _rep_layout(spec.copies)
        for k in range(spec.copies):
            a = spec.yaw_deg + 360.0 * k / spec.copies
            tx, ty = radius * np.cos(np.radians(a)), radius * np.sin(np.radians(a))
            for p in parts:
                scene.add(p, _yaw(a, tx, ty, s), instance=2 + k)
    scene.embree
    return scene


def _resolution(resolution):
    if np.isscalar(resolution):
        return int(resolution), int(resolution)
    h, w = resolution
    return int(h), int(w)


def _lightings(lighting, n):
    if isinstance(lighting, str):
        return [lighting] * n
    lighting = list(lighting)
    if len(lighting) != n:
        raise ValueError(f"lighting: one name or {n} names, got {lighting}")
    return lighting


def render_views(spec: SceneSpec, Ts, focal_mm, resolution, lighting="three_point",
                 light_azimuth_deg: float = 0.0, supersample: int = 1):
    """Render views of one scene. Returns ``(images, K, T, depth, normals, ids)`` stacked."""
    H, W = _resolution(resolution)
    focals = [focal_mm] * len(Ts) if np.isscalar(focal_mm) else list(focal_mm)
    scene = build_scene(spec)
    out = []
    for T, f, name in zip(Ts, focals, _lightings(lighting, len(Ts))):
        K = intrinsics(f, W, H)
        out.append((render_view(scene, K, T, H, W, lighting_preset(name, light_azimuth_deg),
                                supersample=supersample), K, T))
    imgs = np.stack([o[0]["rgb"] for o in out])
    depth = np.stack([o[0]["depth"] for o in out])
    normals = np.stack([o[0]["normals"] for o in out])
    ids = np.stack([o[0]["ids"] for o in out])
    K = np.stack([o[1] for o in out]).astype(np.float32)
    T = np.stack([o[2] for o in out]).astype(np.float32)
    return imgs, K, T, depth, normals, ids


def _scene_spec(category, instance, copies, rng, floor):
    yaw = float(rng.uniform(0, 360))
    pattern = "noise" if copies == 1 else "plain"  # a textured floor would break the symmetry
    return SceneSpec(category, int(instance), int(copies), yaw, floor, pattern)


def make_pair(images, K, T, depth, normals, ids, meta) -> PairSample:
    """A :class:`PairSample` from two rendered views: F, dense visibility-checked matches."""
    pts1, pts2, occ = dense_correspondences(depth[0], K[0], T[0], depth[1], K[1], T[1],
                                            normals1=normals[0], return_occluded=True)
    F = geometry.fundamental_from_cameras(K[0], T[0], K[1], T[1]).astype(np.float32)
    meta = dict(meta, angle_deg=round(float(geometry.camera_angle_deg(T[0], T[1])), 4), n_corr=int(len(pts1)),
                n_occluded=int(len(occ)), direction="12", image_size=[list(depth[0].shape), list(depth[1].shape)])
    return PairSample(images, K, T, depth.astype(np.float32), F, pts1, pts2, meta,
                      normals.astype(np.float16), ids)


def pair_cameras(category: str, instance: int = 0, config: str = "small", seed: int = 0,
                 pair_index: int = 0, *, copies: int = 1, floor: bool = True,
                 angle_range: tuple[float, float] | None = None):
    """The scene and cameras :func:`render_pair` uses, without rendering (cheap: for angle
    statistics of a whole split). Returns ``(SceneSpec, (T1, T2), light_azimuth_deg)``."""
    rs = _rng("scene", category, instance, copies, seed)
    spec = _scene_spec(category, instance, copies, rs, floor)
    light_az = float(rs.uniform(0, 360))
    rc = _rng("pair", category, instance, copies, seed, config, pair_index)
    return spec, sample_pair_cameras(config, rc, spec.target, 4.0 * spec.extent, angle_range), light_az


def split_angles(split: str, scale: str = "ci", seed: int = 0) -> np.ndarray:
    """Angles (deg) between the optical axes of every pair of ``split``, without rendering."""
    keys = ("category", "instance", "config", "seed", "pair_index", "copies")
    return np.array([float(geometry.camera_angle_deg(*pair_cameras(**{k: s[k] for k in keys})[1]))
                     for s in split_specs(split, scale, seed)])


def render_pair(category: str, instance: int = 0, config: str = "small", focal_mm=50,
                resolution=224, lighting="three_point", seed: int = 0, pair_index: int = 0, *,
                copies: int = 1, floor: bool = True, pair_id: str | None = None,
                supersample: int = 1, angle_range: tuple[float, float] | None = None) -> PairSample:
    """Render one ground-truth pair.

    category, instance: the asset (``helpers.data.synthetic.assets.CATEGORIES``; instance = its seeded variant).
    config: ``"stereo" | "small" | "medium" | "large"``. focal_mm: one value or ``(f1, f2)``.
    resolution: ``S`` (square) or ``(H, W)``. lighting: a name of ``LIGHTINGS`` for both views
    or ``(name1, name2)`` (a variant on one view only). seed: the scene (object yaw, light
    azimuth); pair_index: which of the scene's camera pairs. copies: > 1 makes a repetition
    scene (``copies`` instances on a circle). supersample: odd s > 1 anti-aliases the images
    (s^2 times the cost; the geometry is unchanged). angle_range: see :func:`sample_pair_cameras`.
    Deterministic in all arguments.
    """
    spec, (T1, T2), light_az = pair_cameras(category, instance, config, seed, pair_index,
                                            copies=copies, floor=floor, angle_range=angle_range)
    views = render_views(spec, [T1, T2], focal_mm, resolution, lighting, light_az, supersample)
    f = [float(focal_mm)] * 2 if np.isscalar(focal_mm) else [float(x) for x in focal_mm]
    meta = dict(scene_id=f"{category}-{instance:03d}-r{copies}-s{seed}", category=category,
                instance=int(instance), config=config, focal_mm=f, lighting=_lightings(lighting, 2),
                copies=int(copies), seed=int(seed), pair_index=int(pair_index),
                symmetric=category in _assets.SYMMETRIC)
    if pair_id is not None:
        meta["pair_id"] = pair_id
    return make_pair(*views, meta)


@dataclass
class TripletSample:
    """Three views (view 0 the reference) with their ground truth; ``pair(i, j)`` gives a pair."""

    images: np.ndarray
    K: np.ndarray
    extrinsics: np.ndarray
    depth: np.ndarray
    normals: np.ndarray
    ids: np.ndarray
    meta: dict = field(default_factory=dict)

    def to_npz(self, path):
        """Write deterministically and atomically (as :meth:`PairSample.to_npz`)."""
        d = {k: getattr(self, k) for k in ("images", "K", "extrinsics", "depth", "normals", "ids")}
        d["meta"] = meta_to_bytes(self.meta)
        return write_npz_deterministic(path, d)

    @classmethod
    def from_npz(cls, path) -> "TripletSample":
        d = read_npz(path)
        meta = meta_from_bytes(d.pop("meta"))
        return cls(meta=meta, **d)

    def pair(self, i: int, j: int) -> PairSample:
        sl = [i, j]
        return make_pair(self.images[sl], self.K[sl], self.extrinsics[sl], self.depth[sl],
                         self.normals[sl].astype(np.float32), self.ids[sl],
                         dict(self.meta, views=[i, j]))


def render_triplet(category: str, instance: int = 0, config: str = "small", position: str = "middle",
                   focal_mm=50, resolution=224, lighting="three_point", seed: int = 0,
                   triplet_index: int = 0, *, copies: int = 1, floor: bool = True,
                   triplet_id: str | None = None, supersample: int = 1) -> TripletSample:
    """Render a triplet (see the module docstring); arguments as :func:`render_pair`."""
    rs = _rng("scene", category, instance, copies, seed)
    spec = _scene_spec(category, instance, copies, rs, floor)
    light_az = float(rs.uniform(0, 360))
    rc = _rng("triplet", category, instance, copies, seed, config, position, triplet_index)
    Ts = sample_triplet_cameras(config, position, rc, spec.target, 4.0 * spec.extent)
    imgs, K, T, depth, normals, ids = render_views(spec, Ts, focal_mm, resolution, lighting, light_az, supersample)
    f = [float(focal_mm)] * 3 if np.isscalar(focal_mm) else [float(x) for x in focal_mm]
    meta = dict(scene_id=f"{category}-{instance:03d}-r{copies}-s{seed}", category=category,
                instance=int(instance), config=config, position=position, focal_mm=f,
                lighting=_lightings(lighting, 3), copies=int(copies), seed=int(seed),
                triplet_index=int(triplet_index),
                angles_deg=[round(float(geometry.camera_angle_deg(T[0], T[k])), 4) for k in (1, 2)])
    if triplet_id is not None:
        meta["triplet_id"] = triplet_id
    return TripletSample(imgs, K, T, depth.astype(np.float32), normals.astype(np.float16), ids, meta)


# --------------------------------------------------------------------------------------------
# splits (the study's appendix A)
# --------------------------------------------------------------------------------------------

TRAIN, VAL, TEST = range(0, 15), range(15, 17), range(17, 19)
# Instances of the other evaluation splits: disjoint from train (which the organism trains on, over
# every category, symmetric ones included), from val (which chooses checkpoints and stops probes
# early) and from each other, so no split scores a scene another split has seen.
TEST_SMALL, TEST_LARGE, SYMMETRIC_INSTANCES, REPETITION_INSTANCES = (range(19, 20), range(20, 24), range(24, 28),
                                                                     range(28, 30))
SMALL_TEST_CATEGORIES = ("bed", "cap", "car", "chair", "jar")
SPLITS = ("train", "val", "test", "test_small", "test_large", "symmetric", "repetition")
SPLIT_INSTANCES = {"train": TRAIN, "val": VAL, "test": TEST, "test_small": TEST_SMALL, "test_large": TEST_LARGE,
                   "symmetric": SYMMETRIC_INSTANCES, "repetition": REPETITION_INSTANCES}

#: per scale: instances per category for train/val/test, pairs per (scene, config), resolution
SCALES = {
    "ci": dict(train=1, val=1, test=1, symmetric=1, repetition=1, pairs=1, resolution=112),
    "full": dict(train=15, val=2, test=2, symmetric=4, repetition=2, pairs=5, resolution=224),
}


def _scenes(split: str, scale: str):
    """(category, instance, copies, lighting) of every scene in ``split``."""
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {tuple(SCALES)}, got {scale!r}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    c = SCALES[scale]
    if split in ("train", "val", "test"):
        rng = {"train": TRAIN, "val": VAL, "test": TEST}[split]
        return [(cat, i, 1, "three_point") for cat in _assets.UNIQUE for i in list(rng)[:c[split]]]
    if split == "test_small":  # 5 instances, one from each of 5 categories
        return [(cat, TEST_SMALL[0], 1, "three_point") for cat in SMALL_TEST_CATEGORIES]
    if split == "test_large":  # 4 held-out instances of every unique category: 40 at full scale
        n = 1 if scale == "ci" else len(TEST_LARGE)
        return [(cat, i, 1, "three_point") for cat in _assets.UNIQUE for i in list(TEST_LARGE)[:n]]
    if split == "symmetric":
        return [(cat, i, 1, "three_point") for cat in _assets.SYMMETRIC
                for i in list(SYMMETRIC_INSTANCES)[:c["symmetric"]]]
    # repetition: 5 copies of one symmetric instance; top light = fully ambiguous,
    # three-point = shadows break the symmetry
    return [(cat, i, 5, light) for cat in _assets.SYMMETRIC for i in list(REPETITION_INSTANCES)[:c["repetition"]]
            for light in ("top", "three_point")]


def split_specs(split: str, scale: str = "ci", seed: int = 0, resolution=None) -> list[dict]:
    """Keyword arguments of :func:`render_pair` for every pair of ``split`` (plus ``pair_id``).

    Each scene is rendered in the four configurations, ``pairs`` camera pairs each (5 at full
    scale, as the study), with a focal length drawn from ``FOCALS_MM`` per pair.
    """
    c = SCALES[scale] if scale in SCALES else SCALES["ci"]
    res = c["resolution"] if resolution is None else resolution
    out = []
    for cat, inst, copies, light in _scenes(split, scale):
        for config in CONFIGS:
            for k in range(c["pairs"]):
                f = int(_rng("focal", split, cat, inst, copies, light, config, k, seed).choice(FOCALS_MM))
                out.append(dict(category=cat, instance=inst, config=config, focal_mm=f, resolution=res,
                                lighting=light, seed=seed, pair_index=k, copies=copies,
                                pair_id=f"{cat}-{inst:03d}-r{copies}-{light}-{config}-{k}"))
    return out


def triplet_specs(split: str, scale: str = "ci", seed: int = 0, resolution=None) -> list[dict]:
    """Keyword arguments of :func:`render_triplet` for ``split``: every scene in the three
    triplet configurations and three reference positions (ci: one position per configuration)."""
    c = SCALES[scale]
    res = c["resolution"] if resolution is None else resolution
    out = []
    for cat, inst, copies, light in _scenes(split, scale):
        for ci, config in enumerate(TRIPLET_CONFIGS):
            positions = TRIPLET_POSITIONS if scale == "full" else (TRIPLET_POSITIONS[ci],)
            for pos in positions:
                f = int(_rng("focal3", split, cat, inst, config, pos, seed).choice(FOCALS_MM))
                out.append(dict(category=cat, instance=inst, config=config, position=pos, focal_mm=f,
                                resolution=res, lighting=light, seed=seed, copies=copies,
                                triplet_id=f"{cat}-{inst:03d}-r{copies}-{light}-{config}-{pos}"))
    return out
