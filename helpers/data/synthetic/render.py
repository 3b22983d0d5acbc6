"""A small ray caster on trimesh meshes and Embree (through ``embreex``).

One primary ray per pixel, cast through the pixel centre (OpenCV convention: the centre of the
top-left pixel is (0, 0), so with ``cx = (W - 1) / 2`` the principal point is the image centre),
and one shadow ray per pixel and shadow-casting light. Per view the renderer returns

    rgb     (H, W, 3) uint8    Lambertian shading of procedural textures, cast shadows
    depth   (H, W)    float32  z-depth in the camera frame (not ray length); inf where no surface
    normals (H, W, 3) float32  world-frame unit normals facing the camera; 0 where no surface
    ids     (H, W)    int16    0 background, 1 floor, 2 + k object instance k

Lights are directional and fixed in the world, so a scene looks consistent from every view;
a lighting *variant* (darker, neon, ...) can still be given to one view only, which is how the
study's robustness experiments break photometric consistency on purpose.

Textures are functions of the point in the object's own frame (``Material.pattern``), so they
stick to the surface: the same 3D point has the same albedo in every view, which is what makes
dense ground-truth correspondences meaningful.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import trimesh

__all__ = [
    "Material", "Part", "Light", "Lighting", "Scene", "LIGHTINGS", "lighting_preset",
    "render_view", "camera_rays", "value_noise",
]


# --------------------------------------------------------------------------------------------
# Materials and procedural textures
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Material:
    """A procedural material: albedo = mix(color, color2, pattern(p_local)).

    pattern: "plain", "checker", "stripes" (along local z), "rings" (concentric in local xy,
    depends on radius only: keeps surfaces of revolution symmetric), "noise" (value noise),
    "dots", "wood" (noisy rings), "grid" (tile lines).
    """

    color: tuple = (0.7, 0.7, 0.7)
    color2: tuple = (0.3, 0.3, 0.3)
    pattern: str = "plain"
    scale: float = 8.0      # pattern frequency, cycles per unit length
    mix: float = 1.0        # pattern contrast in [0, 1]
    octaves: int = 2        # for "noise" and "wood"


_PATTERNS = ("plain", "checker", "stripes", "rings", "noise", "dots", "wood", "grid")


_NOISE = np.random.default_rng(20240611).random(64 ** 3, dtype=np.float32)


def value_noise(p: np.ndarray, seed: int = 0, octaves: int = 2) -> np.ndarray:
    """Fractal 3D value noise in [0, 1] at points ``p (N, 3)``: trilinear interpolation (with
    smoothstep weights) of a fixed random lattice that tiles every 64 units."""
    p = np.asarray(p, np.float32)
    out = np.zeros(len(p), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        q = p * np.float32(2.0 ** o) + np.float32(17.0 * (seed + o))
        fl = np.floor(q)
        f = q - fl
        f = f * f * (3 - 2 * f)
        i = fl.astype(np.int32) & 63
        j = (i + 1) & 63
        x0, x1 = i[:, 0], j[:, 0]
        y0, y1 = i[:, 1] << 6, j[:, 1] << 6
        z0, z1 = i[:, 2] << 12, j[:, 2] << 12
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        n = _NOISE

        def lerp(a, b, w):
            return a + (b - a) * w

        c00 = lerp(n[x0 + y0 + z0], n[x1 + y0 + z0], fx)
        c10 = lerp(n[x0 + y1 + z0], n[x1 + y1 + z0], fx)
        c01 = lerp(n[x0 + y0 + z1], n[x1 + y0 + z1], fx)
        c11 = lerp(n[x0 + y1 + z1], n[x1 + y1 + z1], fx)
        out += amp * lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz)
        total += amp
        amp *= 0.5
    return out / total


def _pattern(mat: Material, p: np.ndarray) -> np.ndarray:
    """Pattern weight in [0, 1] at local points ``p (N, 3)``."""
    s = mat.scale
    if mat.pattern == "plain":
        return np.zeros(len(p), np.float32)
    if mat.pattern == "checker":
        q = np.floor(p * s).astype(np.int64)
        return ((q.sum(1)) % 2).astype(np.float32)
    if mat.pattern == "stripes":
        return (np.floor(p[:, 2] * s) % 2).astype(np.float32)
    if mat.pattern == "rings":
        r = np.hypot(p[:, 0], p[:, 1])
        return (np.floor(r * s) % 2).astype(np.float32)
    if mat.pattern == "noise":
        return value_noise(p * s, octaves=mat.octaves)
    if mat.pattern == "dots":
        q = p * s
        d = np.linalg.norm(q - np.round(q), axis=1)
        return (d < 0.3).astype(np.float32)
    if mat.pattern == "wood":
        r = np.hypot(p[:, 0], p[:, 2]) * s + 2.0 * value_noise(p * 2.0, octaves=1)
        return (0.5 + 0.5 * np.sin(2 * np.pi * r)).astype(np.float32)
    if mat.pattern == "grid":
        q = np.abs(p * s - np.round(p * s))
        return (q.min(1) < 0.06).astype(np.float32)
    raise ValueError(f"unknown pattern {mat.pattern!r}; expected one of {_PATTERNS}")


def shade_albedo(mat: Material, p: np.ndarray) -> np.ndarray:
    """Albedo ``(N, 3)`` of ``mat`` at local points ``p (N, 3)``."""
    w = (_pattern(mat, p) * mat.mix)[:, None]
    c1, c2 = np.asarray(mat.color, np.float32), np.asarray(mat.color2, np.float32)
    return c1 * (1 - w) + c2 * w


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------

@dataclass
class Part:
    """One mesh with one material. ``smooth``: interpolate vertex normals (curved surfaces)."""

    mesh: trimesh.Trimesh
    material: Material = field(default_factory=Material)
    smooth: bool = False


@dataclass(frozen=True)
class Light:
    """A directional light. ``direction``: unit vector from the surface towards the light."""

    direction: tuple
    color: tuple = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    shadows: bool = True


@dataclass(frozen=True)
class Lighting:
    name: str
    lights: tuple
    ambient: tuple = (0.2, 0.2, 0.2)
    background: tuple = (0.82, 0.85, 0.9)
    exposure: float = 1.0


def _dir(az_deg, el_deg):
    a, e = np.radians(az_deg), np.radians(el_deg)
    return (float(np.cos(e) * np.cos(a)), float(np.cos(e) * np.sin(a)), float(np.sin(e)))


#: the lighting variants of the study (appendix, "Lighting and color variations")
LIGHTINGS = ("three_point", "darker", "brighter", "top", "neon", "rainbow", "warm")


def lighting_preset(name: str, azimuth_deg: float = 0.0) -> Lighting:
    """World-space lighting ``name`` (one of ``LIGHTINGS``), rotated about z by ``azimuth_deg``.

    three_point: key (45 deg left of front, 50 deg up, casts the shadows), fill (opposite side,
    weak), back/rim light (behind, high); fill and rim cast no shadows (as in a studio, and it
    saves two shadow rays per pixel). darker / brighter: the same, scaled.
    top: one light straight above plus ambient: rotationally symmetric, almost no visible
    shadows (the study's "top-lit"). neon: saturated magenta key, cyan fill, green rim.
    rainbow: six coloured lights around the object. warm: three-point at ~3000 K.
    """
    az = azimuth_deg
    key, fill, back = _dir(az + 45, 50), _dir(az - 70, 25), _dir(az + 180, 60)
    if name in ("three_point", "darker", "brighter", "warm"):
        k = {"three_point": 1.0, "darker": 0.35, "brighter": 1.9, "warm": 1.0}[name]
        c = (1.0, 0.72, 0.45) if name == "warm" else (1.0, 1.0, 1.0)
        bg = {"three_point": (0.82, 0.85, 0.9), "darker": (0.3, 0.31, 0.34),
              "brighter": (0.95, 0.96, 0.98), "warm": (0.9, 0.8, 0.68)}[name]
        return Lighting(name, (Light(key, c, 0.85 * k), Light(fill, c, 0.3 * k, shadows=False),
                               Light(back, c, 0.35 * k, shadows=False)),
                        ambient=tuple(0.22 * k * np.asarray(c)), background=bg)
    if name == "top":
        return Lighting(name, (Light((0.0, 0.0, 1.0), (1, 1, 1), 0.9),), ambient=(0.38,) * 3)
    if name == "neon":
        return Lighting(name, (Light(key, (1.0, 0.1, 0.9), 1.0), Light(fill, (0.0, 0.9, 1.0), 0.6,
                                                                       shadows=False),
                               Light(back, (0.3, 1.0, 0.2), 0.5)),
                        ambient=(0.08, 0.02, 0.12), background=(0.1, 0.05, 0.15))
    if name == "rainbow":
        cols = [(1, 0.1, 0.1), (1, 0.6, 0), (0.9, 1, 0), (0.1, 1, 0.2), (0.1, 0.3, 1), (0.7, 0.1, 1)]
        lights = tuple(Light(_dir(az + 60 * i, 35), c, 0.4, shadows=(i % 2 == 0))
                       for i, c in enumerate(cols))
        return Lighting(name, lights, ambient=(0.12,) * 3, background=(0.85, 0.85, 0.85))
    raise ValueError(f"unknown lighting {name!r}; expected one of {LIGHTINGS}")


class Scene:
    """Parts placed in the world, packed into one Embree scene (built once, rendered many times).

    ``add(part, transform, instance)``: ``transform (4, 4)`` maps the part's local frame (where
    its texture lives) to the world; ``instance``: 1 = floor, 2 + k = object instance k.
    """

    def __init__(self):
        self._tris, self._local, self._normals = [], [], []
        self._mat_idx, self._inst, self.materials = [], [], []
        self._embree = None
        self.bounds = None

    def add(self, part: Part, transform: np.ndarray | None = None, instance: int = 2):
        m = part.mesh
        T = np.eye(4) if transform is None else np.asarray(transform, float)
        v_local = np.asarray(m.vertices, float)
        v_world = v_local @ T[:3, :3].T + T[:3, 3]
        f = np.asarray(m.faces)
        if part.smooth:
            n = np.asarray(m.vertex_normals, float)[f]
        else:
            n = np.repeat(np.asarray(m.face_normals, float)[:, None], 3, axis=1)
        n = n @ np.linalg.inv(T[:3, :3])  # normals transform with the inverse transpose
        n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
        self._tris.append(v_world[f])
        self._local.append(v_local[f])
        self._normals.append(n)
        self._mat_idx.append(np.full(len(f), len(self.materials), np.int32))
        self._inst.append(np.full(len(f), instance, np.int16))
        self.materials.append(part.material)
        self._embree = None
        return self

    def _build(self):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.tris = np.concatenate(self._tris).astype(np.float32)
        self.local = np.concatenate(self._local).astype(np.float32)
        self.corner_normals = np.concatenate(self._normals).astype(np.float32)
        self.face_material = np.concatenate(self._mat_idx)
        self.face_instance = np.concatenate(self._inst)
        self._embree = rtcore_scene.EmbreeScene()
        TriangleMesh(self._embree, self.tris)
        obj = self.tris[self.face_instance >= 2].reshape(-1, 3)
        self.bounds = (obj.min(0), obj.max(0)) if len(obj) else None

    @property
    def embree(self):
        if self._embree is None:
            self._build()
        return self._embree

    @property
    def num_faces(self) -> int:
        self.embree
        return len(self.tris)


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------

@lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width]
    return np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], 1)


def camera_rays(K: np.ndarray, T: np.ndarray, height: int, width: int):
    """World-space ray origins and directions through every pixel centre, row-major.

    Directions are scaled so that their camera-frame z component is 1: the ray parameter of a
    hit is then directly its z-depth. Returns ``origins (H*W, 3)``, ``dirs (H*W, 3)`` float32.
    """
    K, T = np.asarray(K, float), np.asarray(T, float)
    R, t = T[:3, :3], T[:3, 3]
    M = (R.T @ np.linalg.inv(K)).T  # d_world = R^T K^-1 [x, y, 1]^T: z_cam = 1 for this K
    # einsum, not @: numpy's (N, 3) x (3, 3) matmul goes through BLAS threads, 10x slower here
    dirs = np.einsum("ij,jk->ik", _pixel_grid(int(height), int(width)), M).astype(np.float32)
    centre = (-R.T @ t).astype(np.float32)
    return np.ascontiguousarray(np.broadcast_to(centre, dirs.shape)), dirs


def render_view(scene: Scene, K: np.ndarray, T: np.ndarray, height: int, width: int,
                lighting: Lighting | str = "three_point", shadows: bool = True,
                supersample: int = 1) -> dict:
    """Render one view. ``K (3, 3)``, ``T (3, 4)`` camera-from-world (OpenCV axes).

    ``supersample``: an odd factor s > 1 anti-aliases the RGB image (the mean of s x s samples per
    pixel, s^2 times the cost); depth, normals and ids stay those of the pixel centre, which is
    the middle sample, so the geometry is exactly that of ``supersample=1``.
    Returns a dict with ``rgb, depth, normals, ids`` (see the module docstring).
    """
    s = int(supersample)
    if s != 1:
        if s < 1 or s % 2 == 0:
            raise ValueError(f"supersample must be an odd positive integer, got {supersample}")
        K = np.array(K, np.float64)
        K_hi = K.copy()
        K_hi[:2, :2] *= s
        K_hi[:2, 2] = (K[:2, 2] + 0.5) * s - 0.5   # hi-res pixel (s x + s // 2) = pixel x's centre
        hi = render_view(scene, K_hi, T, height * s, width * s, lighting, shadows)
        H, W = int(height), int(width)
        rgb = hi["rgb"].reshape(H, s, W, s, 3).astype(np.float32).mean((1, 3))
        c = s // 2
        return {"rgb": (rgb + 0.5).astype(np.uint8), "depth": hi["depth"][c::s, c::s].copy(),
                "normals": hi["normals"][c::s, c::s].copy(), "ids": hi["ids"][c::s, c::s].copy()}
    if isinstance(lighting, str):
        lighting = lighting_preset(lighting)
    es = scene.embree
    H, W = int(height), int(width)
    origins, dirs = camera_rays(K, T, H, W)
    hit = es.run(origins, dirs, query="INTERSECT", output=1)
    prim = hit["primID"]
    m = prim >= 0
    idx = np.nonzero(m)[0]
    f = prim[idx]
    u, v = hit["u"][idx, None], hit["v"][idx, None]
    w0 = 1.0 - u - v
    tdist = hit["tfar"][idx]

    depth = np.full(H * W, np.inf, np.float32)
    depth[idx] = tdist
    # shading normal: interpolated corner normals, turned to face the camera (two-sided)
    cn = scene.corner_normals[f]
    n = w0 * cn[:, 0] + u * cn[:, 1] + v * cn[:, 2]
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    d = dirs[idx]
    flip = np.einsum("ij,ij->i", n, d) > 0
    n[flip] *= -1
    normals = np.zeros((H * W, 3), np.float32)
    normals[idx] = n
    ids = np.zeros(H * W, np.int16)
    ids[idx] = scene.face_instance[f]

    # albedo from the procedural material, evaluated at the hit in the part's local frame
    loc = scene.local[f]
    p_local = w0 * loc[:, 0] + u * loc[:, 1] + v * loc[:, 2]
    albedo = np.empty((len(idx), 3), np.float32)
    fm = scene.face_material[f]
    order = np.argsort(fm, kind="stable")
    mats, starts = np.unique(fm[order], return_index=True)
    for mi, a, b in zip(mats, starts, list(starts[1:]) + [len(order)]):
        sel = order[a:b]
        albedo[sel] = shade_albedo(scene.materials[mi], p_local[sel])

    # Lambert + shadow rays
    X = origins[0] + d * tdist[:, None]
    radiance = np.broadcast_to(np.asarray(lighting.ambient, np.float32), (len(idx), 3)).copy()
    eps = (1e-4 * tdist + 1e-4)[:, None]  # shadow-ray offset along the normal, above float32 noise
    for light in lighting.lights:
        ldir = np.asarray(light.direction, np.float32)
        w = np.maximum(np.einsum("ij,j->i", n, ldir), 0.0)
        if shadows and light.shadows:
            lit = np.nonzero(w > 0)[0]
            if len(lit):
                o = (X[lit] + eps[lit] * n[lit]).astype(np.float32)
                occ = es.run(o, np.ascontiguousarray(np.broadcast_to(ldir, o.shape)), query="OCCLUDED")
                w[lit[occ >= 0]] = 0.0
        radiance += (np.asarray(light.color, np.float32) * np.float32(light.intensity)) * w[:, None]
    col = albedo * radiance * lighting.exposure

    rgb = np.empty((H * W, 3), np.float32)
    rgb[:] = np.asarray(lighting.background, np.float32)
    # a soft vertical gradient in the background
    rgb *= _gradient(H, W)
    rgb[idx] = col
    rgb = np.clip(rgb, 0.0, 1.0) ** (1 / 1.1)
    return {
        "rgb": (rgb * 255 + 0.5).astype(np.uint8).reshape(H, W, 3),
        "depth": depth.reshape(H, W),
        "normals": normals.reshape(H, W, 3),
        "ids": ids.reshape(H, W),
    }


@lru_cache(maxsize=8)
def _gradient(H, W):
    return (1.0 - 0.15 * np.repeat(np.arange(H), W) / max(H - 1, 1)).astype(np.float32)[:, None]
