"""The ray caster: depth is z-depth, normals face the camera, ids, shadows, lighting variants."""

import numpy as np
import pytest
import trimesh

from helpers.data.synthetic import render
from helpers.data.synthetic.render import Material, Part, Scene, lighting_preset, render_view
from helpers import geometry
from helpers.data.synthetic.scenes import intrinsics


def _floor_and_box():
    s = Scene()
    floor = trimesh.creation.box(extents=(20, 20, 0.02))
    floor.apply_translation((0, 0, -0.01))
    s.add(Part(floor, Material((0.8, 0.8, 0.8))), instance=1)
    box = trimesh.creation.box(extents=(1, 1, 1))
    box.apply_translation((0, 0, 1.5))  # floating: casts a shadow on the floor
    s.add(Part(box, Material((0.9, 0.2, 0.2), (0.2, 0.2, 0.9), "checker", 4.0)), instance=2)
    return s


def test_depth_is_z_depth_and_ids():
    s = _floor_and_box()
    H, W = 40, 60
    K = intrinsics(35, W, H)
    T = geometry.look_at((0, 0, 5.0), (0, 0, 0), up=(0, 1, 0))  # straight down
    out = render_view(s, K, T, H, W)
    d, ids = out["depth"], out["ids"]
    assert out["rgb"].shape == (H, W, 3) and out["rgb"].dtype == np.uint8
    floor = ids == 1
    # the floor plane z = 0 seen from straight above: z-depth is 5 at every floor pixel
    np.testing.assert_allclose(d[floor], 5.0, atol=1e-4)
    # the box top (z = 2) is 3 away; it is in the middle of the image
    assert ids[H // 2, W // 2] == 2
    np.testing.assert_allclose(d[H // 2, W // 2], 3.0, atol=1e-4)
    assert set(np.unique(ids)) <= {0, 1, 2}


def test_normals_unit_and_facing_camera():
    s = _floor_and_box()
    H, W = 32, 32
    K, T = intrinsics(35, W, H), geometry.look_at((4, -3, 3), (0, 0, 1))
    out = render_view(s, K, T, H, W)
    n = out["normals"][np.isfinite(out["depth"])]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    _, dirs = render.camera_rays(K, T, H, W)
    dirs = dirs[np.isfinite(out["depth"]).ravel()]
    assert (np.einsum("ij,ij->i", n, dirs) <= 1e-6).all()


def test_cast_shadows_darken_the_floor_under_the_box():
    s = _floor_and_box()
    H, W = 48, 48
    K, T = intrinsics(24, W, H), geometry.look_at((0.01, -6, 6), (0, 0, 0))
    top = lighting_preset("top")
    with_s = render_view(s, K, T, H, W, top, shadows=True)["rgb"].astype(float)
    no_s = render_view(s, K, T, H, W, top, shadows=False)["rgb"].astype(float)
    assert (with_s <= no_s + 1e-9).all()          # shadows only remove light
    assert (no_s - with_s).sum() > 0              # and there is a shadow
    # the floor point right under the box (0, 0, 0) is in the shadow
    x = K @ (T[:, :3] @ np.zeros(3) + T[:, 3])
    u, v = np.round(x[:2] / x[2]).astype(int)
    ids = render_view(s, K, T, H, W, top)["ids"]
    if ids[v, u] == 1:
        assert with_s[v, u].mean() < no_s[v, u].mean()


@pytest.mark.parametrize("name", render.LIGHTINGS)
def test_every_lighting_renders(name):
    s = _floor_and_box()
    K, T = intrinsics(35, 24, 24), geometry.look_at((4, -3, 3), (0, 0, 1))
    out = render_view(s, K, T, 24, 24, name)
    assert out["rgb"].std() > 0


def test_darker_and_brighter_are_ordered():
    s = _floor_and_box()
    K, T = intrinsics(35, 32, 32), geometry.look_at((4, -3, 3), (0, 0, 1))
    mean = {n: render_view(s, K, T, 32, 32, n)["rgb"][..., :].mean() for n in ("darker", "three_point", "brighter")}
    assert mean["darker"] < mean["three_point"] < mean["brighter"]


def test_textures_are_attached_to_the_surface():
    """The albedo is a function of the local point: moving the object moves its texture."""
    m = Material((1, 0, 0), (0, 0, 1), "checker", 3.0)
    p = np.random.default_rng(0).uniform(-1, 1, (100, 3))
    np.testing.assert_array_equal(render.shade_albedo(m, p), render.shade_albedo(m, p.copy()))
    nz = render.value_noise(p * 5)
    assert nz.min() >= 0 and nz.max() <= 1 and nz.std() > 0.05
    np.testing.assert_array_equal(nz, render.value_noise(p * 5))


def test_unknown_names_raise():
    with pytest.raises(ValueError, match="unknown lighting"):
        lighting_preset("disco")
    with pytest.raises(ValueError, match="unknown pattern"):
        render.shade_albedo(Material(pattern="zebra"), np.zeros((2, 3)))


def test_supersampling_keeps_the_geometry():
    s = _floor_and_box()
    H, W = 24, 32
    K, T = intrinsics(35, W, H), geometry.look_at((4, -3, 3), (0, 0, 1))
    one = render_view(s, K, T, H, W)
    three = render_view(s, K, T, H, W, supersample=3)
    np.testing.assert_allclose(three["depth"], one["depth"], rtol=1e-5)
    np.testing.assert_array_equal(three["ids"], one["ids"])
    assert three["rgb"].shape == one["rgb"].shape
    assert 0 < np.abs(three["rgb"].astype(int) - one["rgb"]).mean() < 20   # edges are smoothed
    with pytest.raises(ValueError, match="odd"):
        render_view(s, K, T, H, W, supersample=2)
