"""Assets, camera configurations, ground truth of rendered pairs and triplets, splits."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from helpers.data.synthetic import assets
from helpers.data.synthetic import scenes
from helpers.data import patch_correspondences
from helpers import geometry

RES = 48


@pytest.mark.parametrize("category", assets.CATEGORIES)
def test_asset_is_normalised_and_instances_differ(category):
    a = assets.make_asset(category, assets.instance_seed(category, 0))
    b = assets.make_asset(category, assets.instance_seed(category, 1))
    v = np.concatenate([p.mesh.vertices for p in a])
    lo, hi = v.min(0), v.max(0)
    assert abs(lo[2]) < 1e-9 and abs(np.linalg.norm(hi - lo) / 2 - 1) < 1e-9
    vb = np.concatenate([p.mesh.vertices for p in b])
    assert v.shape != vb.shape or not np.allclose(v, vb)


@pytest.mark.parametrize("category", assets.SYMMETRIC)
def test_symmetric_assets_are_surfaces_of_revolution(category):
    parts = assets.make_asset(category, 3)
    v = np.concatenate([p.mesh.vertices for p in parts])
    a = 2 * np.pi / 48  # revolve() uses 48 sections
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    d, _ = cKDTree(v).query(v @ R.T)
    assert d.max() < 1e-6
    assert all(p.material.pattern in ("plain", "stripes") for p in parts)


def test_unknown_category_raises():
    with pytest.raises(ValueError, match="unknown category"):
        assets.make_asset("unicorn")


def test_mesh_loader_on_a_written_obj(tmp_path):
    import trimesh
    m = trimesh.creation.box(extents=(2, 1, 4))  # y-up file: 4 units tall along y after export? no: z
    path = tmp_path / "model_normalized.obj"
    m.export(path)
    parts = assets.load_mesh_asset(path, y_up=True)
    v = parts[0].mesh.vertices
    ext = v.max(0) - v.min(0)
    assert abs(v.min(0)[2]) < 1e-9
    np.testing.assert_allclose(ext / ext.max(), np.array([2, 4, 1]) / 4, atol=1e-9)  # y-up -> z-up
    with pytest.raises(FileNotFoundError, match="ShapeNet"):
        assets.load_mesh_asset(tmp_path / "missing.obj")


@pytest.mark.parametrize("config", list(scenes.CONFIGS))
def test_camera_configurations(config):
    lo, hi = scenes.CONFIGS[config]
    for k in range(20):
        T1, T2 = scenes.sample_pair_cameras(config, np.random.default_rng(k))
        a = geometry.camera_angle_deg(T1, T2)
        if config == "stereo":
            np.testing.assert_allclose(T1[:, :3], T2[:, :3])          # parallel image planes
            C1, C2 = -T1[:, :3].T @ T1[:, 3], -T2[:, :3].T @ T2[:, 3]
            b = T1[:, :3] @ (C2 - C1)                                 # baseline in camera 1
            assert abs(b[0]) > 0.1 and abs(b[1]) < 1e-9 and abs(b[2]) < 1e-9
        else:
            assert lo <= a <= hi


@pytest.mark.parametrize("position", scenes.TRIPLET_POSITIONS)
def test_triplet_cameras(position):
    for k in range(10):
        Ts = scenes.sample_triplet_cameras("large", position, np.random.default_rng(k))
        a01, a02, a12 = geometry.camera_angle_deg(Ts[0], Ts[1]), geometry.camera_angle_deg(Ts[0], Ts[2]), geometry.camera_angle_deg(Ts[1], Ts[2])
        span = max(a01, a02, a12)
        assert 85 <= span <= 141
        if position == "middle":   # the reference lies between the others
            assert a12 > max(a01, a02)
        else:                      # the reference is at one end
            assert a02 > a12 and a02 > a01


def test_gt_fundamental_matrix_on_gt_correspondences():
    s = scenes.render_pair("chair", 0, "medium", 35, RES, seed=3)
    assert len(s.pts1) > 200
    assert geometry.sampson_distance(s.pts1, s.pts2, s.F, squared=False).max() < 1e-3           # px
    # both directions: the reverse pair uses F^T and view 2's own pixels
    r = s.swapped()
    assert len(r.pts1) > 200 and geometry.sampson_distance(r.pts1, r.pts2, r.F, squared=False).max() < 1e-3
    np.testing.assert_allclose(r.F, s.F.T)
    # E = K2^T F K1 has two equal singular values and one zero
    sv = np.linalg.svd(s.E.astype(np.float64), compute_uv=False)
    assert sv[2] / sv[0] < 1e-5 and abs(sv[0] - sv[1]) / sv[0] < 1e-4


def test_occluded_points_are_excluded():
    # a repetition scene seen at a large angle: objects hide each other and themselves
    s = scenes.render_pair("bottle", 0, "large", 35, 64, seed=1, copies=5)
    assert s.meta["n_occluded"] > 0
    # every kept point is the surface view 2 sees: its depth there matches view 2's depth map
    K2, T2 = s.K[1].astype(np.float64), s.extrinsics[1].astype(np.float64)
    z1 = s.depth[0][s.pts1[:, 1].astype(int), s.pts1[:, 0].astype(int)]
    K1, T1 = s.K[0].astype(np.float64), s.extrinsics[0].astype(np.float64)
    X = ((np.c_[s.pts1, np.ones(len(s.pts1))] @ np.linalg.inv(K1).T) * z1[:, None] - T1[:, 3]) @ T1[:, :3]
    z2 = X @ T2[:, :3].T[:, 2] + T2[2, 3]
    xi, yi = np.round(s.pts2).astype(int).T
    d2 = s.depth[1][yi, xi]
    assert (z2 <= d2 * 1.01 + 1e-6).all()
    # and the occluded ones are those with something in front of them in view 2
    from helpers.data.pairs import dense_correspondences
    _, _, occ = dense_correspondences(s.depth[0], K1, T1, s.depth[1], K2, T2, return_occluded=True)
    assert len(occ) > 0
    kept = {tuple(p) for p in s.pts1.astype(int).tolist()}
    assert not kept & {tuple(p) for p in occ.astype(int).tolist()}


def test_render_pair_is_deterministic_and_focal_sets_K():
    a = scenes.render_pair("mug", 2, "small", 85, (RES, RES + 16), seed=5, pair_index=1)
    b = scenes.render_pair("mug", 2, "small", 85, (RES, RES + 16), seed=5, pair_index=1)
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.pts2, b.pts2)
    assert a.images.shape == (2, RES, RES + 16, 3)
    np.testing.assert_allclose(a.K[0, 0, 0], 85 / 36 * (RES + 16), rtol=1e-6)
    c = scenes.render_pair("mug", 2, "small", 85, (RES, RES + 16), seed=5, pair_index=2)
    assert not np.allclose(a.extrinsics, c.extrinsics)


def test_lighting_variant_on_one_view():
    base = scenes.render_pair("car", 0, "small", 50, RES, "three_point", seed=2)
    one = scenes.render_pair("car", 0, "small", 50, RES, ("three_point", "neon"), seed=2)
    np.testing.assert_array_equal(base.images[0], one.images[0])
    assert np.abs(base.images[1].astype(int) - one.images[1]).mean() > 10
    np.testing.assert_array_equal(base.pts2, one.pts2)  # geometry is untouched
    assert one.meta["lighting"] == ["three_point", "neon"]


def test_repetition_scene_symmetry_depends_on_lighting():
    """Five copies on a circle: turning the camera by 72 deg about the vertical gives the same
    image under top light (ambiguous), a different one under three-point light (shadows)."""
    spec = scenes.SceneSpec("vase", 0, copies=5, yaw_deg=10.0, floor_pattern="plain")
    T = geometry.look_at((6.0, 2.0, 3.0), (0, 0, 0.3))
    a = np.radians(72)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T2 = np.concatenate([T[:, :3] @ Rz.T, T[:, 3:]], 1)
    sym = scenes.render_views(spec, [T, T2], 35, RES, "top")[0].astype(int)
    asym = scenes.render_views(spec, [T, T2], 35, RES, "three_point")[0].astype(int)
    assert np.abs(sym[0] - sym[1]).max() <= 1          # identical up to rounding
    assert np.abs(asym[0] - asym[1]).max() > 50 and np.abs(asym[0] - asym[1]).mean() > 0.5


def test_triplet_pairs():
    t = scenes.render_triplet("bed", 0, "medium", "left", 50, RES, seed=1)
    assert t.images.shape == (3, RES, RES, 3)
    p = t.pair(0, 2)
    assert geometry.sampson_distance(p.pts1, p.pts2, p.F, squared=False).max() < 1e-3
    assert p.meta["views"] == [0, 2]


def test_patch_correspondences_row_major():
    s = scenes.render_pair("bench", 0, "small", 50, RES, seed=0)
    p = 8
    P = patch_correspondences(s, p)
    g = RES // p
    assert P.shape == (g * g, g * g) and P.dtype == bool
    # recompute one entry by hand: the patch of the first point and the patch of its match
    x1, y1 = s.pts1[0]
    x2, y2 = s.pts2[0]
    i = int((y1 + 0.5) // p) * g + int((x1 + 0.5) // p)
    j = int((y2 + 0.5) // p) * g + int((x2 + 0.5) // p)
    assert P[i, j]
    assert P.any(1).sum() > 0 and (P.sum(1) >= 1).sum() == P.any(1).sum()
    P21 = patch_correspondences(s, p, "21")
    assert P21.shape == P.shape and P21.sum() > 0
    with pytest.raises(ValueError):
        patch_correspondences(s, p, "13")


def test_split_counts_follow_the_study():
    full = {sp: len(scenes.split_specs(sp, "full")) for sp in scenes.SPLITS}
    # 10 unique categories x 15 / 2 / 2 instances x 4 configurations x 5 pairs
    assert full["train"] == 10 * 15 * 4 * 5 and full["val"] == full["test"] == 10 * 2 * 4 * 5
    assert full["test_small"] == 5 * 4 * 5 and full["test_large"] == 40 * 4 * 5
    specs = scenes.split_specs("train", "full")
    assert len({s["pair_id"] for s in specs}) == len(specs)
    assert {s["focal_mm"] for s in specs} == set(scenes.FOCALS_MM)
    test_inst = {(s["category"], s["instance"]) for s in scenes.split_specs("test", "full")}
    train_inst = {(s["category"], s["instance"]) for s in specs}
    assert not test_inst & train_inst


@pytest.mark.parametrize("scale", ["ci", "full"])
def test_every_split_is_disjoint_from_the_others_by_instance(scale):
    """No evaluation split scores a scene another split has seen (the organism trains on the train
    instances of every category, symmetric ones included; val chooses checkpoints)."""
    scenes_of = {sp: {(s["category"], s["instance"]) for s in scenes.split_specs(sp, scale)} for sp in scenes.SPLITS}
    for a in scenes.SPLITS:
        assert {i for _, i in scenes_of[a]} <= set(scenes.SPLIT_INSTANCES[a]), a
        for b in scenes.SPLITS:
            if a < b:
                assert not scenes_of[a] & scenes_of[b], (a, b, sorted(scenes_of[a] & scenes_of[b])[:3])
    ranges = [set(r) for r in scenes.SPLIT_INSTANCES.values()]
    assert sum(len(r) for r in ranges) == len(set().union(*ranges))  # the instance ranges do not overlap


def test_organism_trains_on_train_instances_only(monkeypatch):
    from helpers.data.synthetic import stream as od

    class Drawn(Exception):
        pass

    def capture(category, instance, *args, **kwargs):
        raise Drawn(instance)

    monkeypatch.setattr(scenes, "render_pair", capture)  # stop at the draw: no rendering
    seen = set()
    for seed in range(200):
        with pytest.raises(Drawn) as drawn:
            od.scenes_pair(seed, 32)
        seen.add(drawn.value.args[0])
    assert seen <= set(scenes.TRAIN) and len(seen) > 10


def test_shapenet_folder_replaces_the_procedural_assets(tmp_path):
    import trimesh
    model = tmp_path / "03001627" / "abc123" / "models"
    model.mkdir(parents=True)
    trimesh.creation.box(extents=(1, 2, 1)).export(model / "model_normalized.obj")
    try:
        scenes.use_shapenet(tmp_path)
        s = scenes.render_pair("chair", 0, "small", 50, RES, seed=0)
        assert (s.ids[0] == 2).sum() > 50 and geometry.sampson_distance(s.pts1, s.pts2, s.F, squared=False).max() < 1e-3
        with pytest.raises(FileNotFoundError, match="ShapeNet"):      # no bed in this folder
            scenes.render_pair("bed", 0, "small", 50, RES, seed=0)
    finally:
        scenes.use_shapenet(None)
    assert len(scenes._asset("chair", 0)) > 1  # procedural again


def test_cameras_circle_both_ways():
    """The second camera moves left or right of the first with equal probability (and within the
    configuration's range of angles), so no constant relative rotation is a good blind guess."""
    from helpers.data.synthetic.scenes import CONFIGS, sample_pair_cameras

    rng = np.random.default_rng(0)
    side = []
    for _ in range(300):
        T1, T2 = sample_pair_cameras("small", rng)
        lo, hi = CONFIGS["small"]
        assert lo <= geometry.camera_angle_deg(T1, T2) <= hi
        c1, c2 = -T1[:, :3].T @ T1[:, 3], -T2[:, :3].T @ T2[:, 3]
        side.append(np.sign((c2 - c1) @ T1[0, :3]))      # along view 1's x axis: right (+) or left (-)
    assert 0.4 < np.mean(np.array(side) > 0) < 0.6
    T1, T2 = sample_pair_cameras("medium", rng, angle_range=(30.0, 35.0))
    assert 30.0 <= geometry.camera_angle_deg(T1, T2) <= 35.0
