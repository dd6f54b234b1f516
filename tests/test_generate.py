"""End-to-end dataset generation on tiny settings: contents, labels, resume, determinism."""

import dataclasses

import numpy as np
import pytest

from policy.data.dataset import GraspSceneDataset, SceneIndex
from policy.data.generate import generate
from policy.data.shards import Manifest, read_npz
from zerograsp_env.hand import check_grasps
from zerograsp_env.camera import depth_to_points_world
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import Grasp, actions_from_graspnet_array

from conftest import TINY_DATA as TINY  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


def test_manifest_and_shards(dataset):
    root, stats = dataset
    assert stats["scenes"] == 4 and stats["shards"] == 2
    assert sorted(p.name for p in (root / "train").glob("*.npz")) == ["shard_00000.npz", "shard_00001.npz"]
    assert Manifest(root).shards("val")  # the val split lives beside it
    assert not list((root / "train").glob("*.tmp"))
    assert Manifest(root).data["config"] == TINY.as_dict()


def test_masks_and_depth_match_the_ground_truth_surfaces(dataset):
    root, _ = dataset
    index = SceneIndex(root, "train")
    from scipy.spatial import cKDTree

    for i in range(len(index)):
        scene = index.load_scene(i)
        view = scene["views"][0]
        for k, oid in enumerate(scene["object_ids"]):
            mask = view["segmentation"] == k + 1
            if mask.sum() < 30:
                continue
            rec = index.object_record(oid)
            T = scene["poses"][k]
            surface = rec["points_m"] @ T[:3, :3].T + T[:3, 3]
            pts = depth_to_points_world(view["depth"], view["intrinsics"], view["cam_to_world"], mask)
            dist, _ = cKDTree(surface).query(pts)
            # the masked depth lies on this object's true surface (point spacing ~2-4 mm)
            assert np.median(dist) < 0.003, (oid, np.median(dist))
            assert np.mean(dist < 0.006) > 0.9, oid


def test_stored_valid_grasps_are_collision_free_in_the_scene(dataset):
    root, _ = dataset
    index = SceneIndex(root, "train")
    total = 0
    for i in range(len(index)):
        scene = index.load_scene(i)
        rows = scene["grasp_rows"]
        total += len(rows)
        if not len(rows):
            continue
        clouds = []
        for k, oid in enumerate(scene["object_ids"]):
            if scene["placed"][k]:
                rec = index.object_record(oid)
                T = scene["poses"][k]
                clouds.append(rec["points_m"] @ T[:3, :3].T + T[:3, 3])
        actions = actions_from_graspnet_array(rows)
        grasps = [Grasp.from_action(a) for a in actions]
        res = check_grasps(
            np.array([g.position_world_m for g in grasps]),
            np.array([g.rotation_world for g in grasps]),
            np.array([g.width_m for g in grasps]),
            np.concatenate(clouds),
            min_points_between_fingers=1,
        )
        assert not res.collides.any()
        assert not res.empty.any()  # the target lies between the fingers
    assert total > 0


def test_torch_style_dataset_items(dataset):
    root, _ = dataset
    ds = GraspSceneDataset(root, "train")
    assert len(ds) == 4
    item = ds[0]
    assert item["objects"], "no visible objects"
    for o in item["objects"]:
        assert o["partial_points"].shape[1] == 3 and o["surface_points"].shape == o["surface_normals"].shape
        assert o["point_labels"].shape == (len(o["surface_points"]), 11)
        # camera frame: objects lie in front of the camera
        assert np.all(o["surface_points"][:, 2] > 0.2)
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_interrupted_generation_resumes_without_duplicates(dataset, tmp_path):
    root, _ = dataset
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(root, copy)
    # interruption: shard 1 never finished (absent from the manifest, a stray temp file left)
    manifest = Manifest(copy)
    del manifest.data["shards"]["train"]["shard_00001.npz"]
    manifest.save()
    (copy / "train" / "shard_00001.npz").unlink()
    (copy / "train" / "shard_00001.npz.abcd.tmp").write_bytes(b"partial")
    # and shard 0 is corrupt on disk although recorded
    good0 = (copy / "train" / "shard_00000.npz").read_bytes()
    (copy / "train" / "shard_00000.npz").write_bytes(good0[: len(good0) // 2])
    stats = generate(copy, 4, "train", TINY, workers=1, backend="local", progress=False)
    assert stats["shards_written_now"] == 2 and stats["objects_computed_now"] == 0
    assert stats["scenes"] == 4
    for name in ("shard_00000.npz", "shard_00001.npz"):
        a, b = read_npz(root / "train" / name), read_npz(copy / "train" / name)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    again = generate(copy, 4, "train", TINY, workers=1, backend="local", progress=False)
    assert again["shards_written_now"] == 0


def test_parallel_workers_give_the_same_data(dataset, tmp_path):
    root, _ = dataset
    generate(tmp_path, 4, "train", TINY, workers=2, backend="local", progress=False)
    for name in ("shard_00000.npz", "shard_00001.npz"):
        a, b = read_npz(root / "train" / name), read_npz(tmp_path / "train" / name)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_resuming_with_other_settings_is_refused(dataset):
    root, _ = dataset
    other = dataclasses.replace(TINY, seed=2)
    with pytest.raises(ZeroGraspError, match="different configuration"):
        generate(root, 4, "train", other, progress=False)


def test_ray_backend_gives_the_same_data(dataset, tmp_path):
    pytest.importorskip("ray")
    root, _ = dataset
    generate(tmp_path, 2, "train", TINY, workers=2, backend="ray", progress=False)
    a, b = read_npz(root / "train" / "shard_00000.npz"), read_npz(tmp_path / "train" / "shard_00000.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_label_quality_check_executes_stored_grasps(dataset):
    from policy.data.label_quality import measure_label_quality

    root, _ = dataset
    res = measure_label_quality(root, "train", grasps=3, seed=0, progress=False)
    assert res["executed"] == 3
    assert sum(res["outcomes"].values()) == 3 and 0.0 <= res["success_rate"] <= 1.0
    assert 0.0 < res["reachable_fraction"] <= 1.0
