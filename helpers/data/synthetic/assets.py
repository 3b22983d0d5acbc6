"""Procedural stand-ins for the study's ShapeNet categories, built from trimesh primitives.

``make_asset(category, seed)`` returns a list of :class:`helpers.data.synthetic.render.Part` in the asset's own
frame: z up, resting on ``z = 0``, centred on the z axis, scaled to a bounding sphere of radius 1
(about its bounding-box centre). Each seed gives a different instance (proportions, colours,
patterns, optional parts).

* ``UNIQUE`` categories have a distinctive, asymmetric shape (a chair's back, a mug's handle, a
  cap's brim, a car's cabin set towards the rear) and asymmetric textures (value noise, checker,
  decals), so every surface point has a locally unique appearance.
* ``SYMMETRIC`` categories are surfaces of revolution about z with a plain material (or
  horizontal bands, which keep the symmetry): a rotation about z maps them onto themselves, the
  source of the correspondence ambiguity the repetition scenes use.

``load_mesh_asset(path)`` brings a real mesh (ShapeNet ``model_normalized.obj``, any OBJ/PLY/GLB)
into the same frame.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import trimesh

from helpers.data.synthetic.render import Material, Part

__all__ = ["UNIQUE", "SYMMETRIC", "CATEGORIES", "make_asset", "load_mesh_asset",
           "shapenet_models", "instance_seed"]

UNIQUE = ("airplane", "bag", "bathtub", "bed", "bench", "cap", "car", "chair", "earphone", "mug")
SYMMETRIC = ("basket", "bottle", "bowl", "jar", "vase")
CATEGORIES = UNIQUE + SYMMETRIC

_PALETTE = np.array([
    (0.80, 0.22, 0.18), (0.93, 0.55, 0.15), (0.95, 0.82, 0.25), (0.35, 0.65, 0.25),
    (0.18, 0.50, 0.70), (0.30, 0.30, 0.72), (0.60, 0.30, 0.62), (0.85, 0.45, 0.55),
    (0.55, 0.38, 0.22), (0.75, 0.62, 0.45), (0.85, 0.85, 0.82), (0.25, 0.25, 0.27),
    (0.20, 0.60, 0.58), (0.68, 0.75, 0.30),
])
_TEXTURED = ("checker", "noise", "dots", "grid", "stripes", "wood")


def instance_seed(category: str, instance: int) -> int:
    """Stable seed of instance ``instance`` of ``category`` (independent of Python's hash)."""
    return zlib.crc32(f"{category}/{instance}".encode()) & 0x7FFFFFFF


# --------------------------------------------------------------------------------------------
# primitives
# --------------------------------------------------------------------------------------------

def _box(extents, center, rot_z=0.0, rot_y=0.0):
    T = trimesh.transformations.euler_matrix(0, rot_y, rot_z)
    T[:3, 3] = center
    return trimesh.creation.box(extents=extents, transform=T)


def _cyl(radius, p0, p1, sections=24):
    return trimesh.creation.cylinder(radius=radius, segment=[p0, p1], sections=sections)


def _sphere(radius, center, scale=(1, 1, 1), subdiv=2):
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    m.apply_scale(scale)
    m.apply_translation(center)
    return m


def _tube(points, radius, sections=12):
    """A tube along a polyline: cylinders between consecutive points plus joint spheres."""
    pts = np.asarray(points, float)
    parts = [_cyl(radius, pts[i], pts[i + 1], sections) for i in range(len(pts) - 1)]
    parts += [_sphere(radius, p, subdiv=1) for p in pts[1:-1]]
    return trimesh.util.concatenate(parts)


def _arc(center, radius, a0, a1, n, plane="xz"):
    a = np.linspace(a0, a1, n)
    c, s = radius * np.cos(a), radius * np.sin(a)
    z = np.zeros_like(a)
    pts = {"xz": np.stack([c, z, s], 1), "yz": np.stack([z, c, s], 1), "xy": np.stack([c, s, z], 1)}[plane]
    return pts + np.asarray(center, float)


def _revolve(profile, sections=48):
    """Surface of revolution about z from a profile of (radius, z) points."""
    return trimesh.creation.revolve(np.asarray(profile, float), sections=sections)


class _Builder:
    def __init__(self, rng):
        self.rng = rng
        self.parts: list[Part] = []

    def color(self):
        return tuple(self.rng.choice(_PALETTE) * self.rng.uniform(0.85, 1.1))

    def textured(self, pattern=None, scale=None):
        r = self.rng
        c1 = self.color()
        c2 = tuple(np.clip(np.asarray(c1) * r.uniform(0.35, 0.6) + r.uniform(0, 0.25), 0, 1))
        if r.random() < 0.35:
            c2 = self.color()
        return Material(c1, c2, pattern or str(r.choice(_TEXTURED)),
                        scale or float(r.uniform(4, 12)), float(r.uniform(0.6, 1.0)))

    def plain(self, color=None):
        return Material(color or self.color(), pattern="plain")

    def add(self, mesh, material, smooth=False):
        self.parts.append(Part(mesh, material, smooth))


# --------------------------------------------------------------------------------------------
# unique categories
# --------------------------------------------------------------------------------------------

def _chair(b: _Builder):
    r = b.rng
    w, d, h = r.uniform(0.8, 1.1), r.uniform(0.8, 1.0), r.uniform(0.8, 1.0)
    t = r.uniform(0.06, 0.12)
    seat, wood = b.textured(), b.textured("wood", r.uniform(6, 10))
    b.add(_box((w, d, t), (0, 0, h)), seat)
    lr = r.uniform(0.03, 0.06)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add(_cyl(lr, (sx * (w / 2 - lr), sy * (d / 2 - lr), 0),
                       (sx * (w / 2 - lr), sy * (d / 2 - lr), h)), wood, smooth=True)
    bh = r.uniform(0.7, 1.1)
    if r.random() < 0.5:  # solid back
        b.add(_box((w, t, bh), (0, d / 2 - t / 2, h + bh / 2), rot_y=0), seat)
    else:  # slats
        n = int(r.integers(3, 6))
        for i in range(n):
            x = -w / 2 + (i + 0.5) * w / n
            b.add(_box((w / n * 0.6, t, bh), (x, d / 2 - t / 2, h + bh / 2)), wood)
        b.add(_box((w, t * 1.2, 0.12), (0, d / 2 - t / 2, h + bh)), wood)
    if r.random() < 0.5:  # armrest on one side only: breaks the mirror symmetry
        b.add(_box((0.08, d, 0.06), (-w / 2, 0, h + 0.35)), wood)
        b.add(_cyl(0.03, (-w / 2, -d / 2 + 0.05, h), (-w / 2, -d / 2 + 0.05, h + 0.35)), wood)


def _bench(b: _Builder):
    r = b.rng
    w, d, h = r.uniform(2.0, 2.8), r.uniform(0.5, 0.7), r.uniform(0.5, 0.7)
    wood, metal = b.textured("wood", r.uniform(5, 9)), b.textured(str(r.choice(["noise", "grid"])))
    n = int(r.integers(3, 6))
    for i in range(n):
        y = -d / 2 + (i + 0.5) * d / n
        b.add(_box((w, d / n * 0.8, 0.05), (0, y, h)), wood)
    for x in (-w / 2 + 0.15, w / 2 - 0.15):
        b.add(_box((0.08, d, h), (x, 0, h / 2)), metal)
    bh = r.uniform(0.4, 0.6)
    for k in range(2):
        b.add(_box((w, 0.05, 0.12), (0, d / 2, h + 0.2 + k * bh / 2)), wood)
    for x in (-w / 2 + 0.15, w / 2 - 0.15):
        b.add(_box((0.06, 0.06, bh + 0.1), (x, d / 2, h + bh / 2 + 0.05)), metal)
    b.add(_box((0.1, d, 0.05), (w / 2 - 0.15, 0, h + 0.3)), metal)  # one armrest
    if r.random() < 0.6:  # a bag or a box left on the bench
        b.add(_box((0.3, 0.25, 0.2), (-w / 4, 0, h + 0.12), rot_z=r.uniform(0, 1)), b.textured())


def _bed(b: _Builder):
    r = b.rng
    L, W, H = r.uniform(2.0, 2.4), r.uniform(1.2, 1.8), r.uniform(0.3, 0.45)
    frame = b.textured("wood", r.uniform(4, 8))
    b.add(_box((L, W, H), (0, 0, H / 2)), frame)
    mattress = Material((0.93, 0.93, 0.9), (0.8, 0.8, 0.85), "noise", 6, 0.4)
    b.add(_box((L * 0.97, W * 0.95, 0.2), (0, 0, H + 0.1)), mattress)
    b.add(_box((0.12, W, r.uniform(0.7, 1.1)), (-L / 2, 0, r.uniform(0.45, 0.55))), frame)
    if r.random() < 0.5:
        b.add(_box((0.1, W, 0.5), (L / 2, 0, 0.3)), frame)
    blanket = b.textured(str(r.choice(["checker", "stripes", "dots", "grid"])))
    bl = L * r.uniform(0.5, 0.7)
    b.add(_box((bl, W * 0.99, 0.06), (L / 2 - bl / 2 - 0.02, 0, H + 0.22)), blanket)
    npil = int(r.integers(1, 3))
    for i in range(npil):
        y = 0 if npil == 1 else (i - 0.5) * W / 2
        b.add(_sphere(0.5, (-L / 2 + 0.3, y, H + 0.3), scale=(0.4, W / npil * 0.8, 0.22)),
              b.textured("noise", 8), smooth=True)


def _car(b: _Builder):
    r = b.rng
    L, W, H = r.uniform(2.0, 2.6), r.uniform(0.9, 1.1), r.uniform(0.35, 0.5)
    wr = r.uniform(0.18, 0.24)
    body = b.textured(str(r.choice(["noise", "stripes", "checker"])), r.uniform(3, 6))
    b.add(_box((L, W, H), (0, 0, wr + H / 2)), body)
    cl = L * r.uniform(0.45, 0.6)
    cx = -L * r.uniform(0.05, 0.15)  # cabin towards the rear
    b.add(_box((cl, W * 0.9, H * 0.9), (cx, 0, wr + H + H * 0.45)),
          Material((0.2, 0.3, 0.45), (0.85, 0.9, 0.95), "grid", 3.0, 0.9))
    tyre = Material((0.12, 0.12, 0.12), (0.5, 0.5, 0.5), "rings", 20.0, 0.5)
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (L / 2 - wr * 1.6), sy * (W / 2)
            b.add(_cyl(wr, (x, y - 0.06 * sy, wr), (x, y + 0.06 * sy, wr)), tyre, smooth=True)
    for sy in (-1, 1):  # headlights at the front, red lights at the back
        b.add(_box((0.04, 0.18, 0.1), (L / 2, sy * W * 0.32, wr + H * 0.7)), Material((1, 0.95, 0.6)))
        b.add(_box((0.04, 0.2, 0.08), (-L / 2, sy * W * 0.32, wr + H * 0.7)), Material((0.85, 0.1, 0.1)))
    if r.random() < 0.5:
        b.add(_box((0.3, W * 0.8, 0.04), (-L / 2 + 0.1, 0, wr + H + 0.05)), b.plain())  # spoiler


def _cap(b: _Builder):
    r = b.rng
    R = r.uniform(0.55, 0.7)
    crown = b.textured(str(r.choice(["noise", "checker", "stripes", "dots"])))
    prof = [(R * np.sin(a), R * 0.85 * np.cos(a)) for a in np.linspace(np.pi / 2, 0, 14)]
    prof[-1] = (0.0, prof[-1][1])
    b.add(_revolve(prof, 40), crown, smooth=True)
    # brim: a flat half-disc in front (+x), slightly tilted
    bl = r.uniform(0.45, 0.65)
    brim = trimesh.creation.revolve(np.array([(0.0, 0.0), (bl, 0.0), (bl, 0.03), (0.0, 0.03)]),
                                    angle=np.pi, sections=16)
    brim.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (0, 0, 1)))
    brim.apply_scale((1.0, R * 0.95 / bl, 1.0))
    brim.apply_transform(trimesh.transformations.rotation_matrix(-r.uniform(0.05, 0.2), (0, 1, 0)))
    brim.apply_translation((R * 0.6, 0, 0.02))
    b.add(brim, b.textured("stripes" if r.random() < 0.5 else "plain"))
    b.add(_sphere(0.06, (0, 0, R * 0.85)), b.plain(), smooth=True)  # button
    b.add(_box((0.02, 0.3, 0.2), (R * 0.72, 0, R * 0.4), rot_y=-0.6), b.textured("checker", 20))  # logo


def _bag(b: _Builder):
    r = b.rng
    W, D, H = r.uniform(1.0, 1.4), r.uniform(0.35, 0.55), r.uniform(0.8, 1.1)
    body = b.textured()
    b.add(_box((W, D, H), (0, 0, H / 2)), body)
    b.add(_box((W * 0.6, 0.08, H * 0.4), (r.uniform(-0.15, 0.15) * W, -D / 2 - 0.04, H * 0.3)),
          b.textured())  # front pocket
    hr = W * r.uniform(0.25, 0.35)
    b.add(_tube(_arc((0, 0, H), hr, 0, np.pi, 10), 0.035), b.plain((0.3, 0.2, 0.1)), smooth=True)
    b.add(_box((0.12, 0.04, 0.12), (W * 0.3, -D / 2 - 0.09, H * 0.45)), Material((0.9, 0.8, 0.2)))  # buckle
    if r.random() < 0.5:
        b.add(_box((0.06, D * 1.02, H), (W / 2 - 0.03, 0, H / 2)), b.plain())  # side band


def _bathtub(b: _Builder):
    r = b.rng
    L, W, H, t = r.uniform(1.8, 2.2), r.uniform(0.8, 1.0), r.uniform(0.5, 0.65), 0.07
    shell = Material(b.color(), (0.95, 0.95, 0.95), str(r.choice(["grid", "noise", "checker"])), r.uniform(4, 8), 0.7)
    inner = Material((0.93, 0.95, 0.97), (0.75, 0.85, 0.9), "noise", 5.0, 0.5)
    b.add(_box((L, W, t), (0, 0, t / 2 + 0.08)), inner)
    for sx in (-1, 1):
        b.add(_box((t, W, H), (sx * (L / 2 - t / 2), 0, H / 2 + 0.08)), shell)
    for sy in (-1, 1):
        b.add(_box((L, t, H), (0, sy * (W / 2 - t / 2), H / 2 + 0.08)), shell)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add(_sphere(0.07, (sx * (L / 2 - 0.15), sy * (W / 2 - 0.15), 0.07)),
                  b.plain((0.8, 0.7, 0.3)), smooth=True)
    metal = Material((0.75, 0.75, 0.8))
    fx = -L / 2 + 0.05
    tap = [(fx, 0, H + 0.08), (fx, 0, H + 0.35), (fx + 0.25, 0, H + 0.35), (fx + 0.25, 0, H + 0.25)]
    b.add(_tube(tap, 0.03), metal, smooth=True)
    b.add(_cyl(0.05, (fx, 0.2, H + 0.08), (fx, 0.2, H + 0.16)), Material((0.8, 0.2, 0.2)), smooth=True)


def _earphone(b: _Builder):
    r = b.rng
    R = r.uniform(0.55, 0.7)
    band = b.textured(str(r.choice(["noise", "stripes", "checker"])), 10)
    b.add(_tube(_arc((0, 0, 0.45), R, 0.08, np.pi - 0.08, 14), 0.045), band, smooth=True)
    cup = b.textured(str(r.choice(["noise", "dots", "grid"])))
    cr, cw = r.uniform(0.25, 0.32), r.uniform(0.12, 0.18)
    for sx in (-1, 1):
        x = sx * R
        b.add(_cyl(cr, (x - sx * cw / 2, 0, cr), (x + sx * cw / 2, 0, cr), 32), cup, smooth=True)
        b.add(_cyl(cr * 0.8, (x - sx * cw / 2 - sx * 0.06, 0, cr), (x - sx * cw / 2, 0, cr), 32),
              Material((0.15, 0.15, 0.15), (0.3, 0.3, 0.3), "noise", 20, 0.6), smooth=True)
    # cable from the left cup only: breaks the mirror symmetry
    pts = [(-R - cw / 2, 0, cr * 0.6)]
    for i in range(5):
        pts.append((pts[-1][0] - r.uniform(0.05, 0.2), pts[-1][1] + r.uniform(-0.3, 0.3), max(0.02, pts[-1][2] - 0.1)))
    b.add(_tube(pts, 0.015, 8), Material((0.1, 0.1, 0.1)), smooth=True)
    b.add(_box((0.06, 0.12, 0.2), (R + cw / 2 + 0.02, 0, cr * 1.2)), Material((0.9, 0.3, 0.1)))  # a button on the right


def _mug(b: _Builder):
    r = b.rng
    R, H = r.uniform(0.35, 0.45), r.uniform(0.8, 1.1)
    t = 0.04
    prof = [(0, 0), (R, 0), (R, H), (R - t, H), (R - t, t), (0, t)]
    body = b.textured(str(r.choice(["dots", "stripes", "noise", "checker"])), r.uniform(5, 10))
    b.add(_revolve(prof, 48), body, smooth=True)
    hr = H * r.uniform(0.25, 0.32)
    pts = _arc((R, 0, H / 2), hr, -np.pi / 2, np.pi / 2, 12)
    pts[:, 0] = R + (pts[:, 0] - R) * r.uniform(0.8, 1.2)
    b.add(_tube(pts, 0.05), b.plain(), smooth=True)
    if r.random() < 0.7:  # a decal on one side
        b.add(_box((0.02, 0.35, 0.3), (-R - 0.005, 0, H * 0.55)), b.textured("checker", 14))


def _airplane(b: _Builder):
    r = b.rng
    L, fr = r.uniform(2.0, 2.4), r.uniform(0.13, 0.18)
    body = Material((0.92, 0.92, 0.94), b.color(), str(r.choice(["stripes", "noise", "checker"])), r.uniform(3, 6), 0.8)
    z0 = 0.35
    fus = trimesh.creation.capsule(height=L - 2 * fr, radius=fr, count=[16, 16])
    fus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    fus.apply_translation((0, 0, z0))
    b.add(fus, body, smooth=True)
    wing = b.textured(str(r.choice(["noise", "grid", "checker"])))
    span, chord, sweep = r.uniform(1.8, 2.2), r.uniform(0.3, 0.45), r.uniform(0.1, 0.5)
    for sy in (-1, 1):
        b.add(_box((chord, span / 2, 0.04), (-sweep / 2, sy * span / 4, z0), rot_z=sy * sweep * 0.6), wing)
        b.add(_cyl(0.07, (0.15 - sweep * 0.3, sy * span * 0.2, z0 - 0.1),
                   (-0.2 - sweep * 0.3, sy * span * 0.2, z0 - 0.1)), b.plain((0.4, 0.4, 0.45)), smooth=True)
        b.add(_box((0.22, 0.5, 0.03), (-L / 2 + 0.15, sy * 0.25, z0 + 0.05)), wing)
    b.add(_box((0.3, 0.03, 0.4), (-L / 2 + 0.15, 0, z0 + 0.25), rot_y=0.3), b.textured("checker", 10))
    b.add(_box((0.18, fr * 1.2, 0.08), (L / 2 - 0.25, 0, z0 + fr * 0.75)), Material((0.15, 0.2, 0.3)))  # cockpit
    for x in (0.5, -0.3):  # landing gear
        b.add(_cyl(0.02, (x, 0, 0.06), (x, 0, z0)), Material((0.3, 0.3, 0.3)))
        b.add(_cyl(0.06, (x, -0.03, 0.06), (x, 0.03, 0.06)), Material((0.1, 0.1, 0.1)), smooth=True)


# --------------------------------------------------------------------------------------------
# symmetric categories (surfaces of revolution, plain material)
# --------------------------------------------------------------------------------------------

def _bottle(b: _Builder):
    r = b.rng
    R, H, nr = r.uniform(0.25, 0.35), r.uniform(0.9, 1.3), r.uniform(0.08, 0.12)
    nh = r.uniform(0.3, 0.45)
    prof = [(0, 0), (R, 0), (R, H), (nr, H + 0.2), (nr, H + 0.2 + nh), (nr * 1.2, H + 0.22 + nh),
            (nr * 1.2, H + 0.26 + nh), (0, H + 0.26 + nh)]
    b.add(_revolve(prof, 48), b.plain(), smooth=True)


def _bowl(b: _Builder):
    r = b.rng
    R, H, t = r.uniform(0.8, 1.0), r.uniform(0.35, 0.5), 0.04
    a = np.linspace(0, np.pi / 2, 10)
    outer = [(R * np.sin(x), H * (1 - np.cos(x))) for x in a]
    inner = [((R - t) * np.sin(x), t + (H - t) * (1 - np.cos(x))) for x in a[::-1]]
    prof = [(0.3 * R, 0)] + outer[1:] + inner[:-1] + [(0, t)]
    prof = [(0.0, 0.0)] + prof
    b.add(_revolve(prof, 48), b.plain(), smooth=True)


def _jar(b: _Builder):
    r = b.rng
    R, H = r.uniform(0.4, 0.55), r.uniform(0.7, 1.0)
    prof = [(0, 0), (R * 0.8, 0), (R, 0.15), (R, H), (R * 0.75, H + 0.1), (R * 0.75, H + 0.18),
            (R * 0.8, H + 0.18), (R * 0.8, H + 0.28), (R * 0.2, H + 0.3), (R * 0.2, H + 0.38), (0, H + 0.38)]
    b.add(_revolve(prof, 48), b.plain(), smooth=True)


def _vase(b: _Builder):
    r = b.rng
    R, H = r.uniform(0.3, 0.4), r.uniform(1.2, 1.6)
    z = np.linspace(0, H, 14)
    w = R * (0.6 + 0.5 * np.sin(np.pi * z / H * r.uniform(1.0, 1.6) + 0.3))
    prof = [(0, 0)] + list(zip(w, z)) + [(w[-1] * 0.9, H), (w[-1] * 0.9, H * 0.9)]
    b.add(_revolve(prof, 48), b.plain(), smooth=True)


def _basket(b: _Builder):
    r = b.rng
    R, H, t = r.uniform(0.6, 0.8), r.uniform(0.5, 0.7), 0.04
    prof = [(0, 0), (R * 0.8, 0), (R, H), (R + 0.04, H + 0.04), (R - t, H), (R * 0.8 - t, t), (0, t)]
    band = Material(b.color(), (0.5, 0.35, 0.2), "stripes", r.uniform(8, 14), 0.6)  # bands keep the symmetry
    b.add(_revolve(prof, 48), band, smooth=True)


_MAKERS = {
    "airplane": _airplane, "bag": _bag, "bathtub": _bathtub, "bed": _bed, "bench": _bench,
    "cap": _cap, "car": _car, "chair": _chair, "earphone": _earphone, "mug": _mug,
    "basket": _basket, "bottle": _bottle, "bowl": _bowl, "jar": _jar, "vase": _vase,
}


def _normalize(parts: list[Part]) -> list[Part]:
    """Rest on z = 0, centre the bounding box on the z axis, bounding sphere radius 1."""
    v = np.concatenate([p.mesh.vertices for p in parts])
    lo, hi = v.min(0), v.max(0)
    c = (lo + hi) / 2
    s = 1.0 / (np.linalg.norm(hi - lo) / 2)
    out = []
    for p in parts:
        m = p.mesh.copy()
        m.apply_translation((-c[0], -c[1], -lo[2]))
        m.apply_scale(s)
        out.append(Part(m, p.material, p.smooth))
    return out


def make_asset(category: str, seed: int = 0) -> list[Part]:
    """Instance ``seed`` of ``category`` (one of ``CATEGORIES``) as parts in its own frame."""
    if category not in _MAKERS:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    b = _Builder(np.random.default_rng(seed))
    _MAKERS[category](b)
    return _normalize(b.parts)


# --------------------------------------------------------------------------------------------
# real meshes
# --------------------------------------------------------------------------------------------

def load_mesh_asset(path, y_up: bool = True, material: Material | None = None,
                    seed: int = 0) -> list[Part]:
    """A mesh file (OBJ, PLY, GLB, ...) as one part in the asset frame.

    ``y_up``: the file is y-up (ShapeNet, most OBJ exports) and is turned to z-up. ``material``:
    defaults to a random textured one (``seed``); a mesh's own textures are not used.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: give the path of a mesh file "
                                "(ShapeNetCore: <root>/<synset>/<model>/models/model_normalized.obj)")
    mesh = trimesh.load(path, force="mesh", process=True)
    if y_up:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    if material is None:
        material = _Builder(np.random.default_rng(seed)).textured()
    return _normalize([Part(mesh, material, smooth=False)])


# ShapeNetCore v2 synset ids of the study's categories
SHAPENET_SYNSETS = {
    "airplane": "02691156", "bag": "02773838", "basket": "02801938", "bathtub": "02808440",
    "bed": "02818832", "bench": "02828884", "bottle": "02876657", "bowl": "02880940",
    "cap": "02954340", "car": "02958343", "chair": "03001627", "earphone": "03261776",
    "jar": "03593526", "mug": "03797390",
}


def shapenet_models(root, category: str) -> list[Path]:
    """Sorted model files of ``category`` under a ShapeNetCore v2 folder ``root``."""
    root = Path(root)
    syn = SHAPENET_SYNSETS.get(category, category)
    files = sorted((root / syn).glob("*/models/model_normalized.obj"))
    if not files:
        raise FileNotFoundError(f"no ShapeNet models under {root / syn}: download ShapeNetCore v2 "
                                "(shapenet.org, after registration) and pass its root folder")
    return files
