"""End-to-end dataset generation on tiny settings: contents, labels, resume, determinism."""

import dataclasses

import numpy as np
import pytest

from policy.data.dataset import GraspSceneDataset, SceneIndex
from policy.data.generate import generate, scene_plan
from policy.data.object_sets import ObjectSet
from policy.data.shards import Manifest, read_npz
from zerograsp_env.hand import check_grasps
from zerograsp_env.camera import depth_to_points_world
from zerograsp_env.errors import ZeroGraspError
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
    index = SceneIndex(root, "train")
    assert [index.load_scene(i)["kind"] for i in range(4)] == ["cell", "pile", "packed", "cell"]
    for i in range(4):
        views = index.load_scene(i)["views"]
        assert [str(v["camera"]) for v in views] == ["cell", "side"]
        assert views[0]["depth"].shape == (240, 320) and views[1]["depth"].shape == (480, 640)
        for v in views:  # clean and noisy depth of the same pixels
            seen = v["depth"] > 0
            assert seen.mean() > 0.5 and not np.array_equal(v["depth"], v["depth_noisy"])


def test_executed_negatives_are_stored_beside_the_positives(dataset):
    """Object records keep every try with its outcome; scenes keep which tries are clear, so a
    scene's negatives are the clear tries that failed."""
    root, _ = dataset
    index = SceneIndex(root, "train")
    positives = negatives = 0
    for i in range(len(index)):
        scene = index.load_scene(i)
        for k, oid in enumerate(scene["object_ids"]):
            rec = index.object_record(oid)
            assert set(np.unique(rec["grasp_outcome"])) <= {0, 1, 2, 3}
            np.testing.assert_array_equal(rec["grasp_physics_ok"] == 1, rec["grasp_outcome"] == 0)
            clear, ok = scene["objects"][k]["clear"], rec["grasp_physics_ok"] == 1
            assert clear.shape == ok.shape
            np.testing.assert_array_equal(scene["objects"][k]["valid_index"], np.nonzero(clear & ok)[0])
            positives += int((clear & ok).sum())
            negatives += int((clear & ~ok).sum())
    assert positives > 0 and negatives > 0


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
    """A scene's positives keep the hand clear of the table and the OTHER objects (contact with
    the grasped object itself was judged by the executed try) and hold the object between the
    fingers."""
    root, _ = dataset
    index = SceneIndex(root, "train")
    total = 0
    for i in range(len(index)):
        scene = index.load_scene(i)
        rows = scene["grasp_rows"]
        total += len(rows)
        clouds = {}
        for k, oid in enumerate(scene["object_ids"]):
            if scene["placed"][k]:
                rec = index.object_record(oid)
                T = scene["poses"][k]
                clouds[k] = rec["points_m"] @ T[:3, :3].T + T[:3, 3]
        for row, action in zip(rows, actions_from_graspnet_array(rows)):
            g = Grasp.from_action(action)
            k = int(row[16])
            others = np.concatenate([c for j, c in clouds.items() if j != k] or [np.zeros((0, 3))])
            args = (g.position_world_m[None], g.rotation_world[None], np.array([g.width_m]))
            assert not check_grasps(*args, others, min_points_between_fingers=0).collides[0]
            assert not check_grasps(*args, clouds[k], min_points_between_fingers=1).empty[0]
    assert total > 0


def test_torch_style_dataset_items(dataset):
    root, _ = dataset
    ds = GraspSceneDataset(root, "train")
    assert len(ds) == 4 * 2  # two views (cameras) per scene
    item = ds[0]
    assert item["objects"], "no visible objects"
    for o in item["objects"]:
        assert o["partial_points"].shape[1] == 3 and o["surface_points"].shape == o["surface_normals"].shape
        assert o["point_labels"].shape == (len(o["surface_points"]), 13)
        # camera frame: objects lie in front of the camera
        assert np.all(o["surface_points"][:, 2] > 0.2)
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_dataset_items_undo_the_depth_scale_error_of_the_noisy_views(dataset):
    """The side view's dex noise scales the whole depth map; the items divide it out on the
    table, as the policies do, so the noisy points lie where the clean ones do."""
    root, _ = dataset
    corrected, raw = GraspSceneDataset(root, "train"), GraspSceneDataset(root, "train", table_depth_scale=False)
    clean = GraspSceneDataset(root, "train", noisy_depth=False)
    errors = {"corrected": [], "raw": []}
    for i in range(len(clean)):
        ref = {o["label"]: o["partial_points"].mean(axis=0) for o in clean[i]["objects"]}
        for name, ds in (("corrected", corrected), ("raw", raw)):
            for o in ds[i]["objects"]:
                if o["label"] in ref:
                    errors[name].append(np.linalg.norm(o["partial_points"].mean(axis=0) - ref[o["label"]]))
    assert len(errors["raw"]) == len(errors["corrected"]) > 4
    assert np.max(errors["raw"]) > 0.01  # some view is off by more than 1 cm as measured
    assert np.mean(errors["corrected"]) < 0.5 * np.mean(errors["raw"])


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
    objects = ObjectSet(config.object_set)
    used = sorted({i for s in range(scenes) for i in scene_plan(config, objects, "train", s)[1]})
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


def test_label_quality_executes_positives_and_negatives_with_hand_and_arm(dataset):
    from zerograsp_env.evaluation.label_quality import measure_label_quality

    root, _ = dataset
    res = measure_label_quality(root, "train", grasps=2, robots=("hand", "panda"), seed=0, progress=False)
    for robot in ("hand", "panda"):
        for cls in ("positives", "negatives"):
            r = res[robot][cls]
            assert r["executed"] == 2 and sum(r["outcomes"].values()) == 2
            assert r["success_rate"] == round(r["outcomes"].get("success", 0) / 2, 4)
        assert sum(v["executed"] for v in res[robot]["negatives"]["success_rate_by_label"].values()) == 2
    assert res["panda"]["unreachable_skipped"] >= 0 and "unreachable_skipped" not in res["hand"]


def test_label_quality_fails_tries_that_close_on_air(dataset, tmp_path):
    """Every try moved 15 cm back along its approach (the fingers close before the object) comes
    out as an empty grasp, positives included."""
    import shutil

    from policy.data.shards import write_npz_atomic
    from zerograsp_env.evaluation.label_quality import measure_label_quality

    root, _ = dataset
    bad = tmp_path / "moved_back"
    shutil.copytree(root, bad)
    for path in (bad / "objects").glob("*.npz"):
        arrays = read_npz(path)
        arrays["grasp_centers_m"] = arrays["grasp_centers_m"] - 0.15 * arrays["grasp_rotations"][:, :, 0]
        write_npz_atomic(path, arrays)
    res = measure_label_quality(bad, "train", grasps=2, robots=("hand",), seed=0, progress=False)
    assert res["hand"]["positives"]["outcomes"] == {"empty_grasp": 2}
    assert res["hand"]["positives"]["success_rate"] == 0.0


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
