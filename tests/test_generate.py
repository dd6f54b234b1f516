"""End-to-end dataset generation on tiny settings: contents, labels, resume, determinism."""

import dataclasses

import numpy as np
import pytest

from policy.data.dataset import GraspSceneDataset, SceneIndex
from policy.data.generate import generate, scene_plan
from policy.data.library import ObjectLibrary
from policy.data.shards import Manifest, read_npz
from zerograsp_env.hand import check_grasps
from zerograsp_env.camera import depth_to_points_world
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.executor import FAILURE_REASONS
from zerograsp_env.grasp import Grasp, actions_from_graspnet_array



@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


def test_manifest_and_shards(dataset, tiny_data_config):
    root, stats = dataset
    assert stats["scenes"] == 4 and stats["shards"] == 2
    assert sorted(p.name for p in (root / "train").glob("*.npz")) == ["shard_00000.npz", "shard_00001.npz"]
    assert Manifest(root).shards("val")  # the val split lives beside it
    assert not list((root / "train").glob("*.tmp"))
    assert Manifest(root).data["config"] == tiny_data_config.as_dict()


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


def test_interrupted_generation_resumes_without_duplicates(dataset, tmp_path, tiny_data_config):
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
    stats = generate(copy, 4, "train", tiny_data_config, workers=1, backend="local", progress=False)
    assert stats["shards_written_now"] == 2 and stats["objects_computed_now"] == 0
    assert stats["scenes"] == 4
    for name in ("shard_00000.npz", "shard_00001.npz"):
        a, b = read_npz(root / "train" / name), read_npz(copy / "train" / name)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    again = generate(copy, 4, "train", tiny_data_config, workers=1, backend="local", progress=False)
    assert again["shards_written_now"] == 0


def _copy_object_records_but(root, out, config, scenes: int, recompute: int) -> list[str]:
    """Copy the object records of ``root`` to ``out`` except ``recompute`` of those the first
    ``scenes`` train scenes use (a parallel run then recomputes only those: fast)."""
    import shutil

    shutil.copytree(root / "objects", out / "objects")
    library = ObjectLibrary(config.library)
    used = sorted({i for s in range(scenes) for i in scene_plan(config, library, "train", s)})
    names = [f"{object_id}.npz" for object_id in used[:recompute]]
    for name in names:
        (out / "objects" / name).unlink()
    return names


def _assert_same_files(a_root, b_root, names) -> None:
    for name in names:
        a, b = read_npz(a_root / name), read_npz(b_root / name)
        assert a.keys() == b.keys(), name
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_parallel_workers_give_the_same_data(dataset, tmp_path, tiny_data_config):
    """Two worker processes write the same shards and object records as one (two records are
    recomputed, one per worker; the others are copied from the serial run)."""
    root, _ = dataset
    recomputed = _copy_object_records_but(root, tmp_path, tiny_data_config, scenes=4, recompute=2)
    stats = generate(tmp_path, 4, "train", tiny_data_config, workers=2, backend="local", progress=False)
    assert stats["objects_computed_now"] == 2
    _assert_same_files(root, tmp_path, ["train/shard_00000.npz", "train/shard_00001.npz",
                                        *(f"objects/{n}" for n in recomputed)])


def test_resuming_with_other_settings_is_refused(dataset, tiny_data_config):
    root, _ = dataset
    other = dataclasses.replace(tiny_data_config, seed=2)
    with pytest.raises(ZeroGraspError, match="different configuration"):
        generate(root, 4, "train", other, progress=False)


def test_ray_backend_gives_the_same_data(dataset, tmp_path, tiny_data_config, ray_session):
    root, _ = dataset
    recomputed = _copy_object_records_but(root, tmp_path, tiny_data_config, scenes=2, recompute=1)
    stats = generate(tmp_path, 2, "train", tiny_data_config, workers=2, backend="ray", progress=False)
    assert stats["objects_computed_now"] == 1
    _assert_same_files(root, tmp_path, ["train/shard_00000.npz", *(f"objects/{n}" for n in recomputed)])


def test_label_quality_check_executes_stored_grasps(dataset):
    from policy.data.label_quality import measure_label_quality

    root, _ = dataset
    res = measure_label_quality(root, "train", grasps=3, seed=0, progress=False)
    n, outcomes = res["executed"], res["outcomes"]
    assert n == 3 and sum(outcomes.values()) == n
    assert set(outcomes) <= {"success", *FAILURE_REASONS}
    assert res["success_rate"] == round(outcomes.get("success", 0) / n, 4)
    assert res["reachable_fraction"] == round(n / (n + res["unreachable_skipped"]), 4)


def test_label_quality_check_fails_grasps_that_close_on_air(dataset, tmp_path):
    """Stored grasps moved 15 cm up (above every object) must all come out as empty grasps."""
    import shutil

    from policy.data.label_quality import measure_label_quality
    from policy.data.shards import write_npz_atomic

    root, _ = dataset
    bad = tmp_path / "lifted"
    shutil.copytree(root, bad)
    for shard in (bad / "train").glob("shard_*.npz"):
        arrays = read_npz(shard)
        for key in [k for k in arrays if k.endswith("/grasp_rows")]:
            arrays[key][:, 15] += 0.15  # translation z (GraspNet row: ..., t (3), object id)
        write_npz_atomic(shard, arrays)
    res = measure_label_quality(bad, "train", grasps=2, seed=0, progress=False)
    assert res["executed"] == 2
    assert res["outcomes"] == {"empty_grasp": 2} and res["success_rate"] == 0.0


def test_preview_command_draws_scenes_with_their_grasps(dataset, tmp_path, capsys):
    from PIL import Image

    from policy.data.preview import main

    root, _ = dataset
    out = tmp_path / "preview.png"
    assert main(["--data", str(root), "--scenes", "2", "--grasps-per-scene", "5", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    with Image.open(out) as image:
        assert image.format == "PNG" and image.size[0] > 600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["preview.png"]
