"""Synthetic semantic keypoint pairs: two *instances* of one procedural category, matched by construction.

The procedural assets (:mod:`helpers.data.synthetic.assets`) carry no part labels, so
:func:`synthetic_semantic_pairs` defines "the same part" geometrically (normalised bounding-box
coordinates, snapped to the other instance's surface) and keeps the keypoints visible in both
renders. The result is :class:`helpers.data.semantic.SemanticPair`, the format of SPair-71k
(:mod:`helpers.data.real.spair`), for chapter 5's semantic test.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from helpers.data.pairs import depth_visible
from helpers.data.semantic import SemanticPair
from helpers.data.synthetic.assets import instance_seed, make_asset
from helpers.data.synthetic.render import Scene, render_view
from helpers.geometry import intrinsics_from_focal, look_at

__all__ = ["synthetic_semantic_pairs"]


def _instance_mesh(category: str, instance: int):
    """The parts of one procedural instance and their meshes concatenated into one."""
    parts = make_asset(category, instance_seed(category, instance))
    return parts, trimesh.util.concatenate([p.mesh for p in parts])


def synthetic_semantic_pairs(categories: Sequence[str] = ("chair", "car", "mug", "airplane", "bench"),
                             pairs_per_category: int = 2, size: int = 128, focal_mm: float = 50.0,
                             distance: float = 3.0, elevation_deg: tuple[float, float] = (15.0, 35.0),
                             view_change_deg: tuple[float, float] = (30.0, 90.0),
                             num_points: int = 3000, snap_tol: float = 0.05, first_instance: int = 100,
                             lighting: str = "three_point", seed: int = 0) -> list[SemanticPair]:
    """Semantic keypoint pairs between two *instances* of one synthetic category, by construction.

    The procedural assets (:mod:`helpers.data.synthetic.assets`) expose no part labels, so "the same part" is
    defined geometrically in the canonical asset frame (z up, resting on z = 0, bounding sphere of
    radius 1): a point ``X_a`` on instance A's surface, with bounding-box coordinates
    ``u = (X_a - lo_a) / (hi_a - lo_a)``, corresponds to the point of instance B's surface nearest to
    ``lo_b + u (hi_b - lo_b)``; pairs whose snap distance exceeds ``snap_tol`` (in units of the
    bounding-sphere radius) are dropped, so a chair leg maps to a chair leg, not to the seat.
    Both instances stand at the origin; A is rendered from a camera at ``distance``, elevation in
    ``elevation_deg`` and random azimuth, B from the same camera turned about the vertical axis by
    an angle in ``view_change_deg`` (``(0, 0)``: the very same camera). The keypoints are the
    projections of the surface points visible (depth test) in both renders.

    Instances ``first_instance, first_instance + 1, ...`` (seeds via :func:`helpers.data.synthetic.assets.instance_seed`),
    far from the indices a training split uses. Returns pairs at ``size x size`` pixels.
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(intrinsics_from_focal(focal_mm, size, size), np.float64).reshape(3, 3)
    out = []
    for category in categories:
        for k in range(pairs_per_category):
            ia, ib = first_instance + 2 * k, first_instance + 2 * k + 1
            (pa, ma), (pb, mb) = _instance_mesh(category, ia), _instance_mesh(category, ib)
            az = rng.uniform(0, 2 * np.pi)
            el = np.radians(rng.uniform(*elevation_deg))
            dz = np.radians(rng.uniform(*view_change_deg)) * rng.choice([-1, 1])
            target = np.array([0.0, 0.0, 0.5 * (ma.bounds[1, 2] + mb.bounds[1, 2]) / 2])
            renders, Ts = [], []
            for parts, a in ((pa, az), (pb, az + dz)):
                eye = target + distance * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
                T = np.asarray(look_at(eye, target), np.float64).reshape(3, 4)
                scene = Scene()
                for p in parts:
                    scene.add(p)
                renders.append(render_view(scene, K, T, size, size, lighting=lighting))
                Ts.append(T)
            xa, _ = _sample_surface(ma, num_points, rng)
            lo_a, hi_a, lo_b, hi_b = ma.bounds[0], ma.bounds[1], mb.bounds[0], mb.bounds[1]
            u = (xa - lo_a) / np.maximum(hi_a - lo_a, 1e-9)
            dense_b, _ = _sample_surface(mb, 20 * num_points, rng)
            dist, idx = cKDTree(dense_b).query(lo_b + u * (hi_b - lo_b))
            keep = dist < snap_tol
            xa, xb = xa[keep], dense_b[idx[keep]]
            ka, va = _visible_projection(xa, K, Ts[0], renders[0]["depth"])
            kb, vb = _visible_projection(xb, K, Ts[1], renders[1]["depth"])
            ok = va & vb
            meta = {"dataset": "synthetic-semantic", "category": category, "instances": (ia, ib),
                    "view_change_deg": float(np.degrees(abs(dz))), "focal_mm": focal_mm}
            out.append(SemanticPair(np.stack([renders[0]["rgb"], renders[1]["rgb"]]),
                                    ka[ok].astype(np.float32), kb[ok].astype(np.float32), meta))
    return out


def _sample_surface(mesh, n: int, rng: np.random.Generator):
    """``n`` points uniformly on the surface (area-weighted), seeded by ``rng``."""
    tri = np.asarray(mesh.triangles)
    area = np.asarray(mesh.area_faces)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random((2, n, 1))
    s = np.sqrt(r1)
    pts = tri[f, 0] * (1 - s) + tri[f, 1] * (s * (1 - r2)) + tri[f, 2] * (s * r2)
    return pts, f


def _visible_projection(X: np.ndarray, K: np.ndarray, T: np.ndarray, depth: np.ndarray,
                        rel_tol: float = 0.01):
    """Pixel ``(x, y)`` of world points and whether each is unoccluded (its z matches the depth map
    at the nearest pixel within ``rel_tol * z + 1e-3``: :func:`helpers.data.pairs.depth_visible`)."""
    xc = X @ T[:, :3].T + T[:, 3]
    z = xc[:, 2]
    uv = (xc @ K.T)[:, :2] / np.maximum(z[:, None], 1e-9)
    h, w = depth.shape
    col, row = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    vis = np.zeros(len(X), bool)
    vis[inside] = depth_visible(z[inside], depth[row[inside], col[inside]], rel_tol=rel_tol, abs_tol=1e-3)
    return uv, vis
