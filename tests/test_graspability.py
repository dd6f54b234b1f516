"""A priori graspability from physics-verified label grasps (zerograsp_env.evaluation.graspability)."""

from dataclasses import dataclass

import numpy as np
import pytest
import trimesh

import zerograsp_env.evaluation.graspability as graspability_mod
from zerograsp_env.cli import config_from_args
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.graspability import (
    GraspabilityRunConfig,
    build_parser,
    load_label_records,
    main,
    scene_graspability,
)

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
PAD_HALF = 0.00925


@dataclass
class _Asset:
    vertices_m: np.ndarray
    faces: np.ndarray


@dataclass
class _Obj:
    label: int
    name: str
    asset: _Asset
    T_world_object: np.ndarray


def _box(label, name, size, center):
    m = trimesh.creation.box(extents=size)
    T = np.eye(4)
    T[:3, 3] = center
    return _Obj(label, name, _Asset(np.asarray(m.vertices), np.asarray(m.faces)), T)


def _record(tcps_object, physics_ok, width=0.04, depth=0.02):
    """Top-down label grasps with the TCP at ``tcps_object`` (object frame)."""
    tcps = np.asarray(tcps_object, dtype=float)
    g = len(tcps)
    R = np.repeat(TOP_DOWN[None], g, axis=0)
    centers = tcps - (depth - PAD_HALF) * R[:, :, 0]
    return {
        "grasp_centers_m": centers, "grasp_rotations": R, "grasp_widths_m": np.full(g, width),
        "grasp_depths_m": np.full(g, depth), "grasp_quality": np.linspace(1.0, 0.5, g),
        "grasp_min_friction": np.full(g, 0.2), "grasp_point_index": np.zeros(g, np.int64),
        "grasp_physics_ok": np.asarray(physics_ok, dtype=np.int8),
    }


def test_free_verified_reachable_grasp_makes_an_object_graspable():
    cube = _box(1, "cube", (0.04, 0.04, 0.06), (0.5, 0.0, 0.03))
    records = {"cube": _record([[0.0, 0.0, 0.01], [0.0, 0.0, 0.0]], [1, 0])}
    (res,) = scene_graspability([cube], records, lambda g: True)
    assert res.graspable and res.label_grasps == 1 and res.free_grasps == 1
    (res,) = scene_graspability([cube], records, lambda g: False)
    assert not res.graspable and res.free_grasps == 1


def test_unverified_or_blocked_grasps_do_not_count():
    cube = _box(1, "cube", (0.04, 0.04, 0.06), (0.5, 0.0, 0.03))
    wall = _box(2, "wall", (0.02, 0.04, 0.12), (0.5, 0.035, 0.06))  # where the left finger goes
    records = {"cube": _record([[0.0, 0.0, 0.01]], [1]), "wall": _record([[0.0, 0.0, 0.0]], [0])}
    cube_res, wall_res = scene_graspability([cube, wall], records, lambda g: True)
    assert cube_res.label_grasps == 1 and cube_res.free_grasps == 0 and not cube_res.graspable
    assert wall_res.label_grasps == 0 and not wall_res.graspable


def test_a_label_into_the_table_is_backed_off_while_the_object_stays_between_the_pads():
    flat = _box(1, "flat", (0.04, 0.04, 0.02), (0.5, 0.0, 0.01))
    records = {"flat": _record([[0.0, 0.0, 0.0]], [1])}  # TCP at 1 cm: fingertips 0.75 mm above the table
    (res,) = scene_graspability([flat], records, lambda g: True)
    assert res.graspable
    seen = []
    scene_graspability([flat], records, lambda g: seen.append(g.position_world_m[2]) or True)
    assert seen and seen[0] > 0.0125 - 1e-9  # the grasp handed to IK clears the table


def test_missing_record_is_reported_by_name(tmp_path):
    with pytest.raises(ZeroGraspError, match="plate_0001"):
        load_label_records(tmp_path, ["plate_0001"])
    cube = _box(1, "cube", (0.04, 0.04, 0.06), (0.5, 0.0, 0.03))
    with pytest.raises(ZeroGraspError, match="cube"):
        scene_graspability([cube], {}, lambda g: True)


def test_cli_resolves_the_objects_and_tests_the_scenes_of_its_config(tmp_path, monkeypatch, capsys):
    seen = {}

    def fake_resolve(spec, object_scale, workers, progress):
        seen["objects"] = (spec, object_scale, workers)
        return str(tmp_path), "normalize", {"source": "folder"}

    def fake_scenes(eval_cfg, labels_dir, progress=True):
        seen["eval"], seen["labels"] = eval_cfg, labels_dir
        return {"scenes": [{"scene": 0, "objects": [{"name": "x", "graspable": False, "label_grasps": 3,
                                                     "free_grasps": 0, "reachable": False}]}],
                "graspable": 0, "objects": 1}

    monkeypatch.setattr(graspability_mod, "resolve_objects", fake_resolve)
    monkeypatch.setattr(graspability_mod, "graspability_for_scenes", fake_scenes)
    js = tmp_path / "g.json"
    argv = ["--labels", "/zg", "--objects", str(tmp_path), "--object-scale", "normalize", "--scenes", "2",
            "--seed", "5", "--objects-per-scene", "2-3", "--width", "320", "--height", "240", "--json", str(js), "--quiet"]
    assert main(argv) == 0
    assert seen["objects"] == (str(tmp_path), "normalize", 2) and seen["labels"] == "/zg"
    e = seen["eval"]
    assert (e.scenes, e.seed, e.objects_per_scene, e.width, e.height) == (2, 5, (2, 3), 320, 240)
    assert (e.object_dir, e.object_scale) == (str(tmp_path), "normalize")
    out = capsys.readouterr().out
    assert "x" in out and "not graspable" in out and "0 of 1 objects graspable" in out
    assert js.is_file() and '"graspable": 0' in js.read_text()


def test_cli_without_labels_is_one_line_and_exit_2(capsys):
    assert main(["--objects", "builtin"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--labels" in err[0]
    assert config_from_args(GraspabilityRunConfig, build_parser().parse_args(["--labels", "/zg"])).objects == "test"
