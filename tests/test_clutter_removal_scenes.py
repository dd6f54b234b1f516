"""Clutter-removal benchmark building blocks: workspace, pile / packed scenes, GIGA camera, dex noise.

The benchmark object sets are used from ``../shared/benchmarks`` when that folder exists (it is
never copied into the repository); the test that needs them is skipped otherwise.
"""

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from zerograsp_env.builtin_objects import builtin_object_asset
from zerograsp_env.camera import CameraRenderer, apply_dex_noise, cam_to_world_opencv
from zerograsp_env.clutter_removal_scenes import (
    BOX_PARK_POSITION_M,
    ClutterGenerationSim,
    ClutterRemovalWorkspace,
    PackedConfig,
    PileConfig,
    generate_packed,
    generate_pile,
    giga_side_camera,
    place_clutter_scene,
    scale_object_asset,
)
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.scene import CAMERA_NAME, CellLayout
from zerograsp_env.simulation import CellSimulation

CLUTTER_OBJECTS = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "clutter-objects"
PACKED_TEST = CLUTTER_OBJECTS / "packed" / "test"

# Objects that stand stably in their own frame (packed scenes check "upright"); the pile adds
# objects that roll.
UPRIGHT = ["cube_5cm", "box_4x6x10cm", "can_r33_h100mm", "cylinder_r20_h80mm", "l_block"]
PILE = UPRIGHT + ["ball_r30mm", "flat_box_3x6x12cm"]
WS = ClutterRemovalWorkspace()


def _base(name: str) -> str:
    return name.split("#")[0]


def _tilt_deg(T: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(T[2, 2], -1.0, 1.0)))


@pytest.fixture(scope="module")
def candidates():
    return {n: builtin_object_asset(n) for n in PILE}


@pytest.fixture(scope="module")
def piles(candidates):
    objs = [candidates[n] for n in PILE]
    return {seed: generate_pile(objs, np.random.default_rng(seed)) for seed in (0, 1)}


@pytest.fixture(scope="module")
def packs(candidates):
    objs = [candidates[n] for n in UPRIGHT]
    return {seed: generate_packed(objs, np.random.default_rng(seed)) for seed in (0, 1)}


# ----------------------------------------------------------------------------- workspace
def test_workspace_frame_and_containment():
    assert WS.size_m == pytest.approx(0.30)
    assert np.allclose(WS.origin, [0.37, -0.15, -0.05])  # VGN / GIGA: the table one finger depth up the cube
    assert WS.table_height_m == pytest.approx(0.05)
    p = np.array([[0.15, 0.15, 0.10], [0.0, 0.0, 0.0]])
    assert np.allclose(WS.to_world(p), [[0.52, 0.0, 0.05], [0.37, -0.15, -0.05]])
    assert np.allclose(WS.to_workspace(WS.to_world(p)), p)
    assert np.allclose(WS.T_world_workspace[:3, 3], WS.origin) and np.allclose(WS.T_world_workspace[:3, :3], np.eye(3))
    T = np.eye(4)
    T[:3, 3] = [0.52, 0.0, 0.1]
    assert np.allclose(WS.pose_to_workspace(T)[:3, 3], [0.15, 0.15, 0.15])
    assert WS.contains([0.52, 0.0, 0.05]) and WS.contains([0.669, 0.149, 0.249])
    assert not WS.contains([0.52, 0.0, 0.26])
    assert not WS.contains([0.69, 0.0, 0.05]) and not WS.contains([0.52, -0.16, 0.05])
    assert WS.contains([0.69, 0.0, 0.05], margin_m=0.03)


def test_scale_object_asset(candidates):
    a = candidates["box_4x6x10cm"]
    s = scale_object_asset(a, 0.8)
    assert np.allclose(s.vertices_m, a.vertices_m * 0.8)
    assert np.allclose(s.extents_m, a.extents_m * 0.8)
    assert all(np.allclose(h2, h1 * 0.8) for h1, h2 in zip(a.hulls_m, s.hulls_m))
    assert s.mass_kg == pytest.approx(a.mass_kg * 0.8**3)
    assert np.allclose(s.inertia_kg_m2, a.inertia_kg_m2 * 0.8**5)
    assert s.name == a.name and s.friction == a.friction and not s.vertices_m.flags.writeable
    with pytest.raises(ZeroGraspError):
        scale_object_asset(a, 0.0)


# ----------------------------------------------------------------------------- pile
def test_pile_counts_scales_and_workspace(piles, candidates):
    for scene in piles.values():
        assert scene.kind == "pile" and scene.tries == 5
        assert 1 <= scene.num_objects <= 5
        assert scene.num_objects + len(scene.removed) == 5
        assert all(r.reason == "outside_workspace" for r in scene.removed)
        assert len(set(scene.names)) == scene.num_objects  # unique names
        for asset, scale, T in zip(scene.assets, scene.scales, scene.poses_world):
            assert 0.8 <= scale <= 1.0
            assert asset.mass_kg == pytest.approx(candidates[_base(asset.name)].mass_kg * scale**3)
            assert WS.contains(T[:3, 3])
            assert T[2, 3] < 0.15  # resting on the table or on another object, not in the air


def test_pile_box_walls_confine_objects(candidates):
    """A ball rolled at 1 m/s towards the +x wall of the box (0.26 m inside) hits it and stays in."""
    sim = ClutterGenerationSim(CellLayout(), [candidates["ball_r30mm"]], WS, box=(0.26, 0.13, 0.01))
    sim.activate(0, WS.to_world([0.15, 0.15, 0.05]), np.eye(3))
    sim.data.qvel[sim.qvel_adr[0]] = 1.0
    seen = 0
    for _ in range(100):
        sim.settle(0.006, check_every=3)
        seen = max(seen, sim.box_contacts())
    assert seen > 0
    x = WS.to_workspace(sim.data.xpos[sim.body_ids[0]])[0]
    assert x + 0.03 <= 0.15 + 0.13 + 1e-3


def test_pile_box_is_gone(piles):
    for scene in piles.values():
        sim = scene.generation_sim
        assert sim.box_body >= 0 and len(sim.box_geoms) == 4
        assert np.allclose(sim.data.xpos[sim.box_body], BOX_PARK_POSITION_M)
        assert np.all(sim.model.geom_contype[sim.box_geoms] == 0)
        assert sim.box_contacts() == 0
        mujoco.mj_step(sim.model, sim.data, 5)
        assert sim.box_contacts() == 0


def test_pile_deterministic_per_seed(piles, candidates):
    objs = [candidates[n] for n in PILE]
    again = generate_pile(objs, np.random.default_rng(0))
    ref = piles[0]
    assert again.names == ref.names and again.scales == ref.scales
    assert all(np.allclose(a, b, atol=1e-9) for a, b in zip(again.poses_world, ref.poses_world))
    other = piles[1]
    assert other.names != ref.names or not all(
        np.allclose(a, b, atol=1e-3) for a, b in zip(other.poses_world, ref.poses_world)
    )


def test_pile_rests_in_the_cell(piles):
    """The env's CellSimulation (no box) built from scene.assets keeps the generated poses."""
    scene = piles[0]
    sim = CellSimulation(CellLayout(), list(scene.assets))
    place_clutter_scene(sim, scene)
    before = [sim.object_position(i) for i in range(sim.num_objects)]
    sim.step(250)  # 0.5 s
    drift = [np.linalg.norm(sim.object_position(i) - before[i]) for i in range(sim.num_objects)]
    assert max(drift) < 0.003
    with pytest.raises(ZeroGraspError, match="scene.assets"):
        place_clutter_scene(CellSimulation(CellLayout(), list(scene.assets[:1])), scene)


# ----------------------------------------------------------------------------- packed
def test_packed_counts_upright_not_touching(packs, candidates):
    for scene in packs.values():
        assert scene.kind == "packed" and scene.tries <= 12
        assert 1 <= scene.num_objects <= 5
        assert scene.num_objects == 5 or scene.tries == 12
        assert scene.num_objects + len(scene.removed) == scene.tries
        sim = scene.generation_sim
        kept = sorted(sim.active)
        for i, (asset, scale, T) in zip(kept, zip(scene.assets, scene.scales, scene.poses_world)):
            assert 0.7 <= scale <= 0.9
            assert asset.mass_kg == pytest.approx(candidates[_base(asset.name)].mass_kg * scale**3)
            assert WS.contains(T[:3, 3])
            assert _tilt_deg(T) < 3.0, f"{asset.name} tilted by {_tilt_deg(T):.1f} deg"
            # resting on the table: lowest hull point at z = 0 (within penetration tolerance)
            low = min((h @ T[:3, :3].T + T[:3, 3])[:, 2].min() for h in asset.hulls_m)
            assert abs(low) < 0.003
            assert not sim.touching_objects(i), f"{asset.name} touches another object"


def test_packed_deterministic_per_seed(packs, candidates):
    objs = [candidates[n] for n in UPRIGHT]
    again = generate_packed(objs, np.random.default_rng(1))
    ref = packs[1]
    assert again.names == ref.names and again.tries == ref.tries and again.removed == ref.removed
    assert all(np.allclose(a, b, atol=1e-9) for a, b in zip(again.poses_world, ref.poses_world))
    other = packs[0]
    assert other.names != ref.names or not all(
        np.allclose(a, b, atol=1e-3) for a, b in zip(other.poses_world, ref.poses_world)
    )


def test_packed_fewer_objects_when_crowded(candidates):
    """Large objects in a small placement square: touching tries are dropped, at most max_tries."""
    big = [scale_object_asset(candidates["can_r33_h100mm"], 1.4)]
    config = PackedConfig(num_objects=5, max_tries=6, xy_range_m=(0.13, 0.17))
    scene = generate_packed(big, np.random.default_rng(3), config=config)
    assert scene.tries == 6 and scene.num_objects < 5
    assert any(r.reason == "touching" for r in scene.removed)


# ----------------------------------------------------------------------------- camera
def test_giga_side_camera_pose_and_intrinsics():
    cam = giga_side_camera(WS)
    target = np.array([0.52, 0.0, 0.05])  # 0.10 m up the cube = 5 cm above the table
    eye = np.array(cam.position_world_m)
    assert np.allclose(cam.target_world_m, target)
    offset = eye - target
    assert np.linalg.norm(offset) == pytest.approx(0.6)
    assert math.degrees(math.acos(offset[2] / np.linalg.norm(offset))) == pytest.approx(60.0)
    assert math.degrees(math.atan2(offset[1], offset[0])) == pytest.approx(-90.0)  # default azimuth
    assert (cam.width, cam.height, cam.focal_px, cam.far_m) == (640, 480, 540.0, 2.0)
    K = cam.intrinsics()
    assert K[0, 0] == K[1, 1] == 540.0 and (K[0, 2], K[1, 2]) == (319.5, 239.5)
    east = giga_side_camera(WS, azimuth_rad=0.0)
    assert np.allclose(east.position_world_m, target + [0.6 * math.sin(math.pi / 3), 0.0, 0.3])


def test_giga_side_camera_renders_looking_at_the_workspace_point():
    cam = giga_side_camera(WS)
    sim = CellSimulation(CellLayout(camera=cam), [])
    T = cam_to_world_opencv(sim.model, sim.data, CAMERA_NAME)
    assert np.allclose(T[:3, 3], cam.position_world_m)
    forward = T[:3, 2]
    to_target = np.array(cam.target_world_m) - T[:3, 3]
    assert np.allclose(forward, to_target / np.linalg.norm(to_target), atol=1e-6)
    renderer = CameraRenderer(sim.model, CAMERA_NAME, cam)
    try:
        depth = renderer.render_depth(sim.data)
    finally:
        renderer.close()
    assert depth.shape == (480, 640)
    # The optical axis descends 0.3 m per 0.6 m from 0.35 m: it meets the table (z = 0) 0.7 m
    # from the camera.
    assert float(np.median(depth[238:242, 318:322])) == pytest.approx(0.7, abs=0.005)


# ----------------------------------------------------------------------------- dex noise
def test_dex_noise_statistics_and_zero_depth():
    depth = np.full((48, 64), 0.7, dtype=np.float32)
    depth[:, :10] = 0.0
    ratios, fields = [], []
    for seed in range(300):
        noisy = apply_dex_noise(depth, np.random.default_rng(seed))
        assert noisy.dtype == np.float32 and noisy.shape == depth.shape
        assert np.all(noisy[:, :10] == 0.0)
        r = noisy[:, 10:] / 0.7
        ratios.append(float(np.median(r)))
        fields.append(float(np.std(noisy[:, 10:])))
    ratios = np.array(ratios)
    assert abs(ratios.mean() - 1.0) < 0.01
    assert 0.02 < ratios.std() < 0.045  # Gamma(1000, 0.001): std 0.032
    with_field = np.array(fields) > 1e-5
    assert 0.35 < with_field.mean() < 0.65  # probability 0.5
    sigma = np.array(fields)[with_field]
    assert 0.001 < np.median(sigma) < 0.006  # 5 mm samples, bilinearly resized up


def test_dex_noise_deterministic_per_seed():
    depth = np.random.default_rng(5).uniform(0.5, 1.0, size=(40, 60)).astype(np.float32)
    a = apply_dex_noise(depth, np.random.default_rng(7))
    b = apply_dex_noise(depth, np.random.default_rng(7))
    c = apply_dex_noise(depth, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError):
        apply_dex_noise(depth[None], np.random.default_rng(0))


# ----------------------------------------------------------------------------- benchmark set
@pytest.mark.skipif(
    not PACKED_TEST.is_dir(),
    reason=f"benchmark object set not present at {PACKED_TEST} (see ../shared/benchmarks/README.md)",
)
def test_packed_scene_from_benchmark_test_objects(private_cache):
    from zerograsp_env.object_pool import ObjectPool

    pool = ObjectPool(PACKED_TEST)
    assert len(pool) == 16
    objs = pool.sample(6, np.random.default_rng(0))
    scene = generate_packed(objs, np.random.default_rng(0))
    assert 1 <= scene.num_objects <= 5 and scene.tries <= 12
    by_name = {a.name: a for a in objs}
    sim = scene.generation_sim
    for i, (asset, scale, T) in zip(sorted(sim.active), zip(scene.assets, scene.scales, scene.poses_world)):
        assert asset.mass_kg == pytest.approx(by_name[_base(asset.name)].mass_kg * scale**3)
        assert WS.contains(T[:3, 3])
        assert _tilt_deg(T) < 10.0, f"{asset.name} tilted by {_tilt_deg(T):.1f} deg"
        assert not sim.touching_objects(i)
    pile = generate_pile(objs, np.random.default_rng(0), config=PileConfig(num_objects=5))
    assert pile.num_objects <= 5 and all(WS.contains(T[:3, 3]) for T in pile.poses_world)
