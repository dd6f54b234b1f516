"""VGN (policy.vgn_network, policy.vgn): network, strict loading, TSDF, detection, frames, policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from policy.vgn import (
    R_VGN_GRIPPER,
    VOXEL_SIZE_M,
    VGNConfig,
    VGNPolicy,
    detect_grasps,
    vgn_to_grasp,
    workspace_tsdf,
)
from policy.vgn_network import WEIGHTS_ENV_VAR, VGNNetwork, load_vgn, resolve_weights_path
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.hand import MAX_OPENING_M

PUBLISHED_WEIGHTS = Path(__file__).resolve().parents[2] / "shared" / "peers" / "vgn_conv.pth"
needs_weights = pytest.mark.skipif(not PUBLISHED_WEIGHTS.is_file(),
                                   reason=f"the published VGN weights are not at {PUBLISHED_WEIGHTS}")


# ---------------------------------------------------------------- TSDF
def _camera_looking_down(height_m: float = 0.6) -> np.ndarray:
    """cam_to_world of a camera above (0.15, 0.15) looking straight down, slightly rolled."""
    R = np.column_stack([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # OpenCV axes in the world
    R = Rotation.from_euler("z", 0.3).as_matrix() @ Rotation.from_euler("x", 0.2).as_matrix() @ R
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.15, 0.15 + 0.6 * np.sin(0.2), height_m]
    return T


def _plane_depth(K, cam_to_world, W, H, normal, offset):
    """(H, W) z-depth of the plane normal . p = offset seen by the camera (ray casting)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    rays_world = rays_cam @ cam_to_world[:3, :3].T
    o = cam_to_world[:3, 3]
    t = (offset - normal @ o) / (rays_world @ normal)  # ray parameter = z-depth (ray z_cam = 1)
    return np.where(t > 0, t, 0.0)


def _brute_force_tsdf(depth, K, cam_to_world, T_world_ws, res, voxel, trunc_vox):
    """Per-voxel loop, written out from the definition."""
    world_to_cam = np.linalg.inv(cam_to_world)
    H, W = depth.shape
    trunc = trunc_vox * voxel
    out = np.zeros((res, res, res), dtype=np.float32)
    for i in range(res):
        for j in range(res):
            for k in range(res):
                p_ws = np.array([i + 0.5, j + 0.5, k + 0.5, 1.0]) * np.array([voxel, voxel, voxel, 1.0])
                x, y, z = (world_to_cam @ (T_world_ws @ p_ws))[:3]
                if z <= 0:
                    continue
                u = int(np.floor(K[0, 0] * x / z + K[0, 2] + 0.5))
                v = int(np.floor(K[1, 1] * y / z + K[1, 2] + 0.5))
                if not (0 <= u < W and 0 <= v < H) or depth[v, u] <= 0:
                    continue
                sdf = depth[v, u] - z
                if sdf < -trunc:
                    continue
                tsdf = min(1.0, sdf / trunc)
                if abs(tsdf) < 0.98:
                    out[i, j, k] = (tsdf + 1.0) / 2.0
    return out


def test_tsdf_matches_a_brute_force_reference_on_a_tilted_plane():
    W, H = 64, 48
    K = np.array([[60.0, 0, 31.7], [0, 60.0, 23.6], [0, 0, 1]])
    cam_to_world = _camera_looking_down()
    T_ws = np.eye(4)
    T_ws[:3, 3] = [0.01, -0.02, 0.0]
    normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    depth = _plane_depth(K, cam_to_world, W, H, normal, normal @ [0.15, 0.15, 0.1])
    depth[10:14, 20:30] = 0.0  # no return there
    res, voxel = 20, 0.015
    fast = workspace_tsdf(depth, K, cam_to_world, T_ws, resolution=res, voxel_size_m=voxel, truncation_voxels=4)
    ref = _brute_force_tsdf(depth, K, cam_to_world, T_ws, res, voxel, 4)
    assert fast.shape == (res, res, res) and fast.dtype == np.float32
    np.testing.assert_allclose(fast, ref, atol=1e-5)
    # Physically: a band of non-zero voxels around the plane, 0.5 on it, > 0.5 above (camera side).
    assert 0.02 < np.mean(fast > 0) < 0.5
    assert fast.max() < 0.99 + 1e-6 and fast[fast > 0].min() > 0.01 - 1e-6
    centres = (np.argwhere(fast > 0) + 0.5) * voxel + T_ws[:3, 3]
    signed = centres @ normal - normal @ [0.15, 0.15, 0.1]
    values = fast[fast > 0]
    assert np.all(values[signed > 0.01] > 0.5) and np.all(values[signed < -0.01] < 0.5)


def test_tsdf_of_the_default_grid_matches_brute_force_and_rejects_bad_shapes():
    W, H = 48, 36
    K = np.array([[40.0, 0, 23.9], [0, 40.0, 17.8], [0, 0, 1]])
    cam_to_world = _camera_looking_down(0.5)
    normal = np.array([0.0, 0.0, 1.0])
    depth = _plane_depth(K, cam_to_world, W, H, normal, 0.12)
    fast = workspace_tsdf(depth, K, cam_to_world, np.eye(4))
    assert fast.shape == (40, 40, 40)
    # the default grid: 7.5 mm voxels, truncation 4 voxels = 3 cm, so 8 layers around z = 0.12
    layers = np.flatnonzero(fast.any(axis=(0, 1)))
    assert set(layers) <= set(range(int(0.09 / VOXEL_SIZE_M) - 1, int(0.15 / VOXEL_SIZE_M) + 1))
    np.testing.assert_allclose(fast, _brute_force_tsdf(depth, K, cam_to_world, np.eye(4), 40, VOXEL_SIZE_M, 4),
                               atol=1e-5)
    with pytest.raises(ValueError, match="expected shape"):
        workspace_tsdf(depth[0], K, cam_to_world, np.eye(4))
    with pytest.raises(ValueError, match="expected"):
        workspace_tsdf(depth, K[:2], cam_to_world, np.eye(4))


# ---------------------------------------------------------------- network and loading
def test_network_output_shapes_on_random_weights():
    torch.manual_seed(0)
    net = VGNNetwork().eval()
    with torch.no_grad():
        out = net(torch.rand(2, 1, 40, 40, 40))
    assert out.quality.shape == (2, 40, 40, 40) and out.width.shape == (2, 40, 40, 40)
    assert out.rotation.shape == (2, 4, 40, 40, 40)
    assert 0.0 <= out.quality.min() and out.quality.max() <= 1.0
    torch.testing.assert_close(out.rotation.norm(dim=1), torch.ones(2, 40, 40, 40))
    with pytest.raises(ValueError, match=r"expected shape \(B, 1, 40, 40, 40\)"):
        net(torch.rand(1, 1, 32, 32, 32))


@pytest.fixture()
def saved_state(tmp_path):
    state = VGNNetwork().state_dict()
    return tmp_path, state


def test_strict_loading_round_trips_a_state_dict(saved_state):
    tmp, state = saved_state
    torch.save(state, tmp / "ok.pth")
    net = load_vgn(tmp / "ok.pth")
    for k, v in net.state_dict().items():
        torch.testing.assert_close(v, state[k])


def test_strict_loading_names_the_file_and_the_missing_or_unexpected_keys(saved_state):
    tmp, state = saved_state
    missing = dict(state)
    del missing["conv_qual.bias"]
    torch.save(missing, tmp / "missing.pth")
    with pytest.raises(ZeroGraspError, match=r"missing\.pth.*missing keys \['conv_qual\.bias'\]"):
        load_vgn(tmp / "missing.pth")
    extra = dict(state, **{"head.weight": torch.zeros(1)})
    torch.save(extra, tmp / "extra.pth")
    with pytest.raises(ZeroGraspError, match=r"extra\.pth.*unexpected keys \['head\.weight'\]"):
        load_vgn(tmp / "extra.pth")
    wrong = dict(state, **{"conv_rot.bias": torch.zeros(3)})
    torch.save(wrong, tmp / "shape.pth")
    with pytest.raises(ZeroGraspError, match=r"shape\.pth.*conv_rot\.bias: expected \(4,\), found \(3,\)"):
        load_vgn(tmp / "shape.pth")


def test_strict_loading_rejects_a_wrong_file_and_a_non_state_dict(tmp_path):
    (tmp_path / "notes.pth").write_text("not a torch file")
    with pytest.raises(ZeroGraspError, match=r"notes\.pth.*not a loadable torch state dict"):
        load_vgn(tmp_path / "notes.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(ZeroGraspError, match=r"list\.pth.*expected a state dict of tensors, found list"):
        load_vgn(tmp_path / "list.pth")


def test_without_weights_one_error_names_the_option_and_the_env_var(monkeypatch, tmp_path):
    monkeypatch.delenv(WEIGHTS_ENV_VAR, raising=False)
    for call in (resolve_weights_path, VGNPolicy):
        with pytest.raises(ZeroGraspError, match=rf"weights_path=.*{WEIGHTS_ENV_VAR}"):
            call()
    from zerograsp_env.policies import make_policy

    with pytest.raises(ZeroGraspError, match=rf"weights_path=.*{WEIGHTS_ENV_VAR}"):
        make_policy("vgn")
    monkeypatch.setenv(WEIGHTS_ENV_VAR, str(tmp_path / "absent.pth"))
    with pytest.raises(ZeroGraspError, match=rf"absent\.pth.*from {WEIGHTS_ENV_VAR}.*does not exist.*weights_path="):
        VGNPolicy()
    (tmp_path / "bad.pth").write_text("x")
    with pytest.raises(ZeroGraspError, match=r"bad\.pth"):
        VGNPolicy(weights_path=tmp_path / "bad.pth")


# ---------------------------------------------------------------- detection
def _bump(shape, centre, amplitude, sigma):
    idx = np.indices(shape).astype(float)
    r2 = sum((idx[a] - centre[a]) ** 2 for a in range(3))
    return amplitude * np.exp(-r2 / (2 * sigma**2))


def test_detection_smooths_masks_and_keeps_maxima_above_the_threshold():
    R = 40
    tsdf = np.zeros((R, R, R), dtype=np.float32)
    tsdf[:, :, 8:10] = 0.3  # just behind the surface
    tsdf[:, :, 10] = 0.5  # the surface
    tsdf[:, :, 11:15] = np.linspace(0.6, 0.95, 4)  # free side, observed; above z = 14: far free space (0)
    quality = np.full((R, R, R), 0.5)
    quality += _bump(quality.shape, (20, 20, 12), 0.49, 3.0)  # smoothed peak 0.5 + 0.49 * 0.9^1.5 = 0.918
    quality += _bump(quality.shape, (8, 8, 12), 0.30, 3.0)  # 0.756: only above a threshold of 0.7
    quality += _bump(quality.shape, (30, 30, 3), 0.49, 3.0)  # behind the surface: masked out
    quality += _bump(quality.shape, (30, 8, 22), 0.49, 3.0)  # out in free space, beyond 2 dilations: masked
    quality[30, 20, 12] = 1.0  # a one-voxel spike: smoothed away
    rotation = np.zeros((4, R, R, R))
    rotation[3] = 1.0
    rotation[:, 8, 8, 12] = [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]
    width = np.indices((R, R, R))[0].astype(float)  # = x index

    det = detect_grasps(tsdf, quality, rotation, width, threshold=0.9)
    assert det.index.tolist() == [[20, 20, 12]]
    assert det.quality[0] == pytest.approx(0.5 + 0.49 * 0.9**1.5, abs=0.01)
    det = detect_grasps(tsdf, quality, rotation, width, threshold=0.7)
    assert det.index.tolist() == [[20, 20, 12], [8, 8, 12]]  # best first
    assert det.quality[0] > det.quality[1] > 0.7
    np.testing.assert_allclose(det.quat_xyzw, [[0, 0, 0, 1], [0, 0, np.sqrt(0.5), np.sqrt(0.5)]])
    np.testing.assert_allclose(det.width_vox, [20, 8])
    # without the mask both masked bumps would be maxima, without smoothing the spike would win
    det = detect_grasps(np.full_like(tsdf, 0.7), quality, rotation, width, threshold=0.9)
    assert {(30, 30, 3), (30, 8, 22), (20, 20, 12)} <= set(map(tuple, det.index.tolist()))
    det = detect_grasps(tsdf, quality, rotation, width, threshold=0.9, sigma_vox=1e-6)
    assert det.index.tolist()[0] == [30, 20, 12]
    with pytest.raises(ValueError, match="expected"):
        detect_grasps(tsdf, quality[:-1], rotation, width)


# ---------------------------------------------------------------- frames
def test_vgn_frame_becomes_ours_with_the_tcp_moved_forward_along_the_approach():
    # VGN frame of a top-down grasp closing along world x: z = approach = -z_world, y = x_world,
    # x = y × z = y_world.
    R_vgn = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    quat = Rotation.from_matrix(R_vgn).as_quat()  # x, y, z, w
    T_ws = VGNConfig().T_world_workspace
    g = vgn_to_grasp(np.array([0.15, 0.15, 0.10]), quat, 0.1, 0.95, T_ws, tcp_offset_m=0.045)
    np.testing.assert_allclose(g.approach_world, [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(g.closing_world, [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(g.rotation_world[:, 2], np.cross([0, 0, -1], [1, 0, 0]), atol=1e-9)
    # VGN point at (0.52, 0, 0.05) in the world; the TCP 4.5 cm further down the approach
    np.testing.assert_allclose(g.position_world_m, [0.52, 0.0, 0.05 - 0.045], atol=1e-9)
    assert g.width_m == MAX_OPENING_M and g.score == pytest.approx(0.95)
    assert np.linalg.det(R_VGN_GRIPPER) == pytest.approx(1.0)
    # a tilted approach: the offset follows it
    R_tilt = Rotation.from_euler("y", 0.5).as_matrix() @ R_vgn
    g = vgn_to_grasp(np.zeros(3), Rotation.from_matrix(R_tilt).as_quat(), 0.05, 0.9, np.eye(4), 0.02)
    np.testing.assert_allclose(g.approach_world, R_tilt[:, 2], atol=1e-9)
    np.testing.assert_allclose(g.position_world_m, 0.02 * R_tilt[:, 2], atol=1e-9)
    assert g.width_m == pytest.approx(0.05)


# ---------------------------------------------------------------- the published weights
@needs_weights
def test_the_published_weights_load_strictly():
    state = torch.load(PUBLISHED_WEIGHTS, map_location="cpu", weights_only=True)
    assert set(state) == set(VGNNetwork().state_dict())
    net = load_vgn(PUBLISHED_WEIGHTS)
    torch.testing.assert_close(net.conv_qual.weight, state["conv_qual.weight"].cpu())


@needs_weights
def test_the_policy_grasps_an_object_top_down_in_a_rendered_scene(monkeypatch):
    import gymnasium as gym

    from zerograsp_env.camera import depth_to_points_world
    from zerograsp_env.policies import make_policy

    monkeypatch.setenv(WEIGHTS_ENV_VAR, str(PUBLISHED_WEIGHTS))
    policy = make_policy("vgn")
    env = gym.make("ZeroGraspPick-v0", width=320, height=240)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    policy.reset(0)
    out = policy.act(obs)
    assert out.grasp is not None
    assert out.debug["qualities"][0] > 0.9
    g = out.grasp
    assert g.approach_world[2] < -0.8  # top-down-ish
    objects = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], obs["segmentation"] > 0)
    horizontal = np.linalg.norm(objects[:, :2] - g.position_world_m[:2], axis=1)
    assert horizontal.min() < 0.01  # above an object
    assert 0.0 < g.position_world_m[2] < objects[horizontal < 0.02, 2].max() + 0.01
    assert out.points_world_m.ndim == 2 and out.points_world_m.shape[1] == 3 and len(out.points_world_m) > 100


@pytest.mark.parametrize("correct", [True, False])
def test_vgn_table_scale_fuses_the_corrected_depth(argument_spy, correct):
    """``vgn-table-scale`` divides the depth by its scale error on the table before the TSDF;
    ``vgn`` (the published pipeline) fuses it as measured."""
    import gymnasium as gym

    import policy.vgn as vgn

    env = gym.make("ZeroGraspPick-v0", num_objects=1, width=160, height=120)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    seen = argument_spy(vgn, "workspace_tsdf")
    policy = VGNPolicy(config=vgn.VGNConfig(table_depth_scale=correct), network=VGNNetwork())
    policy.act({**obs, "depth": (obs["depth"] * 1.03).astype(np.float32)})
    valid = obs["depth"] > 0
    error_m = np.abs(seen[0] - obs["depth"])[valid].max()
    assert (error_m < 2e-3) if correct else (error_m > 0.01)


def test_vgn_table_scale_is_registered_with_the_correction_on(saved_state, monkeypatch):
    from zerograsp_env.policies import make_policy

    tmp, state = saved_state
    torch.save(state, tmp / "w.pth")
    monkeypatch.setenv(WEIGHTS_ENV_VAR, str(tmp / "w.pth"))
    published, calibrated = make_policy("vgn"), make_policy("vgn-table-scale")
    assert (published.name, published.config.table_depth_scale) == ("vgn", False)
    assert (calibrated.name, calibrated.config.table_depth_scale) == ("vgn-table-scale", True)
