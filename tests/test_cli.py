"""Command lines: the shared helper (:mod:`zerograsp_env.cli`), the data / training commands
built on it, and ``examples/custom_policy.py`` run through ``zerograsp-evaluate``."""

from __future__ import annotations

import dataclasses
import json
import runpy
import sys
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from zerograsp_env.cli import CliError, add_config_arguments, command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


# ------------------------------------------------------------------------- zerograsp_env.cli
@dataclasses.dataclass(frozen=True)
class Inner:
    """Not on the command line (a nested config)."""

    value: int = 1


@dataclasses.dataclass(frozen=True)
class Demo:
    """A demo configuration.

    Attributes:
        count: How many things there
            are, on two lines.
        ratio: A fraction (100 % is 1).
        name: A name.
        flag: A switch that is on.
        limit: An optional bound.
        objects: Objects per scene.
        sizes: Sizes [m].
        mode: One of two modes.
        width, height: Image size [px].
        inner: A nested config.
    """

    count: int = 3
    ratio: float = 0.5
    name: str = "x"
    flag: bool = True
    limit: int | None = None
    objects: tuple[int, int] = (3, 4)
    sizes: tuple[float, ...] = (0.1, 0.2)
    mode: Literal["fast", "slow"] = "fast"
    width: int = 640
    height: int = 480
    inner: Inner = dataclasses.field(default_factory=Inner)

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ZeroGraspError(f"count must be >= 0,\n got {self.count}")


def test_no_options_give_the_dataclass_defaults():
    assert config_from_args(Demo, config_parser(Demo, prog="demo").parse_args([])) == Demo()


def test_each_field_type_parses():
    args = config_parser(Demo, prog="demo").parse_args([
        "--count", "5", "--ratio", "0.25", "--name", "y", "--no-flag", "--limit", "7", "--objects", "2-5",
        "--sizes", "0.3, 0.4,", "--mode", "slow", "--height", "240",
    ])
    cfg = config_from_args(Demo, args)
    assert cfg == Demo(count=5, ratio=0.25, name="y", flag=False, limit=7, objects=(2, 5), sizes=(0.3, 0.4),
                       mode="slow", height=240)
    assert type(cfg.count) is int and type(cfg.ratio) is float and type(cfg.sizes) is tuple
    more = config_from_args(Demo, config_parser(Demo, prog="demo").parse_args(["--limit", "none", "--objects", "6"]))
    assert more.limit is None and more.objects == (6, 6)


def test_help_comes_from_the_attributes_docstring():
    text = " ".join(config_parser(Demo, prog="demo").format_help().split())
    assert text.startswith("usage: demo ")
    assert "A demo configuration." in text  # the description: the docstring's first line
    assert "--count COUNT How many things there are, on two lines. (default: 3)" in text
    assert "A fraction (100 % is 1). (default: 0.5)" in text  # a literal % survives argparse
    assert "--flag, --no-flag A switch that is on. (default: True)" in text
    assert "--objects MIN-MAX Objects per scene. (default: 3-4)" in text
    assert "--sizes A,B,... Sizes [m]. (default: 0.1,0.2)" in text
    assert text.count("Image size [px].") == 2  # "width, height:" documents both
    assert "--inner" not in text  # nested configs keep their defaults


def test_exclude_choices_and_prefixes():
    parser = config_parser(Demo, prog="demo", exclude=("ratio",), choices={"name": ("x", "y")})
    with pytest.raises(CliError, match=r"demo: unrecognized arguments: --ratio"):
        parser.parse_args(["--ratio", "0.1"])
    with pytest.raises(CliError, match=r"argument --name: invalid choice: 'z'"):
        parser.parse_args(["--name", "z"])
    with pytest.raises(CliError, match=r"argument --mode: invalid choice: 'medium'"):
        parser.parse_args(["--mode", "medium"])
    # Two configs in one parser: a prefix keeps their values apart.
    parser = config_parser(Inner, prog="demo")
    add_config_arguments(parser, Demo, exclude=("name",), dest_prefix="demo.")
    args = parser.parse_args(["--value", "2", "--count", "4"])
    assert config_from_args(Inner, args) == Inner(2)
    assert config_from_args(Demo, args, dest_prefix="demo.", name="z") == Demo(count=4, name="z")


def test_bad_values_are_one_line_cli_errors():
    parser = config_parser(Demo, prog="demo")
    for argv, message in (
        (["--count", "many"], "argument --count: invalid int value: 'many'"),
        (["--objects", "5-2"], "argument --objects: expected N or MIN-MAX with 1 <= MIN <= MAX"),
        (["--sizes", "a,b"], "argument --sizes: expected comma-separated float values"),
        (["--colour", "red"], "unrecognized arguments: --colour red"),
    ):
        with pytest.raises(CliError) as info:
            parser.parse_args(argv)
        assert message in str(info.value) and "\n" not in str(info.value)
        assert str(info.value).startswith("demo: ") and str(info.value).endswith("(see demo --help)")


@command
def _demo_main(argv=None) -> int:
    cfg = config_from_args(Demo, config_parser(Demo, prog="demo").parse_args(argv))
    if cfg.name == "missing":
        raise FileNotFoundError("no such file: missing.txt")
    if cfg.name == "value":
        raise ValueError("a bad value")
    if cfg.name == "interrupt":
        raise KeyboardInterrupt
    if cfg.name == "bug":
        raise RuntimeError("a bug, not a usage error")
    print(f"count {cfg.count}")
    return 0


def test_command_turns_errors_into_one_line_and_status_2(capsys):
    assert _demo_main(["--count", "2"]) == 0 and capsys.readouterr().out == "count 2\n"
    for argv, message in (
        (["--count", "x"], "error: demo: argument --count: invalid int value: 'x' (see demo --help)"),
        (["--count", "-1"], "error: count must be >= 0, got -1"),  # __post_init__, newline folded
        (["--name", "missing"], "error: no such file: missing.txt"),
        (["--name", "value"], "error: a bad value"),
    ):
        assert _demo_main(argv) == 2, argv
        captured = capsys.readouterr()
        assert _one_line_error(captured.err) == message and captured.out == ""
    assert _demo_main(["--name", "interrupt"]) == 130
    with pytest.raises(RuntimeError):  # anything else is a bug: the traceback stays
        _demo_main(["--name", "bug"])
    with pytest.raises(SystemExit) as exit_info:  # --help prints and exits 0
        _demo_main(["--help"])
    assert exit_info.value.code == 0 and "usage: demo" in capsys.readouterr().out


# ------------------------------------------------------------------ the data / training commands
COMMANDS = {
    "policy.data.library": "zerograsp-library",
    "policy.data.generate": "zerograsp-generate",
    "policy.data.preview": "zerograsp-preview",
    "zerograsp_env.evaluation.label_quality": "zerograsp-label-quality",
    "policy.train": "zerograsp-train",
    "policy.weights": "zerograsp-export-weights",
}


@pytest.mark.parametrize("module", sorted(COMMANDS))
def test_python_dash_m_runs_the_command_under_its_script_name(module, capsys, monkeypatch):
    """``python -m MODULE --help``, run in this process (``runpy``, as ``python -m`` does)."""
    monkeypatch.setattr(sys, "argv", [module, "--help"])
    with warnings.catch_warnings(), pytest.raises(SystemExit) as exit_info:
        warnings.simplefilter("ignore", RuntimeWarning)  # runpy: the module is imported already
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: {COMMANDS[module]} ")


@pytest.mark.parametrize("module, documented", [
    ("policy.data.generate", "--out --scenes --split --workers --backend --address"),
    ("policy.train",
     "--data --config --out --threads --steps --warmup-steps --val-every --val-scenes --resume --device"),
    ("policy.weights", "--checkpoint --out"),
    ("policy.data.preview", "--data --split --out --scenes"),
    ("zerograsp_env.evaluation.label_quality", "--data --split --grasps --robots --seed --json"),
    ("policy.data.library", "--out --workers --num-objects --seed --no-decompose --preview"),
])
def test_documented_options_exist(module, documented):
    """The options the README and the module docstrings give for each command."""
    import importlib
    import re

    options = set(re.findall(r"--[a-z][\w-]*", importlib.import_module(module).build_parser().format_help()))
    assert set(documented.split()) <= options


def test_train_and_generate_options_fill_their_configs():
    from policy.data.generate import GenerateConfig, build_parser as generate_parser, generate_config_from_args
    from policy.train import TrainCommand, TrainConfig, build_parser as train_parser

    args = train_parser().parse_args(["--data", "d", "--out", "o", "--config", "tiny", "--steps", "7",
                                      "--warmup-steps", "3", "--lr", "0.01", "--threads", "1", "--resume"])
    assert config_from_args(TrainConfig, args) == TrainConfig(steps=7, warmup_steps=3, lr=0.01)
    assert config_from_args(TrainCommand, args) == TrainCommand(data="d", out="o", config="tiny", threads=1, resume=True)
    # Defaults give the default data config (resuming a dataset compares it); options reach the nested ones.
    assert generate_config_from_args(generate_parser().parse_args(["--out", "o", "--scenes", "1"])) == GenerateConfig()
    cfg = generate_config_from_args(generate_parser().parse_args([
        "--out", "o", "--scenes", "1", "--seed", "4", "--cameras", "side", "--width", "320", "--library-size", "22",
        "--candidates-per-pose", "10", "--objects-range", "2-3", "--pile-dir", "p", "--kinds", "pile,packed"]))
    assert (cfg.seed, cfg.scene.cameras, cfg.scene.width, cfg.scene.objects_range) == (4, ("side",), 320, (2, 3))
    assert cfg.scene.kinds == ("pile", "packed") and cfg.object_set.pile_dir == "p"
    assert cfg.object_set.library.num_objects == 22 and cfg.object_set.library.seed == 0
    assert cfg.objects.trials.candidates_per_pose == 10


@pytest.mark.parametrize("module, argv, message", [
    ("policy.data.generate", ["--scenes", "2"], "error: --out DIR and --scenes N are required"),
    ("policy.data.generate", ["--out", "x", "--scenes", "2", "--backend", "mpi"], "invalid choice: 'mpi'"),
    ("policy.data.generate", ["--out", "x", "--scenes", "2", "--split", "dev"], "invalid choice: 'dev'"),
    ("policy.data.library", ["--out", "x", "--families", "box,spoon"], "families must be distinct names"),
    ("policy.data.library", ["--out", "x", "--workers", "0"], "--workers must be >= 1, got 0"),
    ("policy.data.preview", ["--data", "nowhere"], "nowhere has no manifest.json"),
    ("zerograsp_env.evaluation.label_quality", ["--data", "x", "--grasps", "0"], "--grasps must be >= 1, got 0"),
    ("policy.train", ["--data", "x"], "error: --data DIR and --out DIR are required"),
    ("policy.train", ["--data", "x", "--out", "y", "--config", "huge"], "invalid choice: 'huge'"),
    ("policy.train", ["--data", "x", "--out", "y", "--steps", "many"], "argument --steps: invalid int value"),
    ("policy.weights", ["--checkpoint", "nowhere.pt", "--out", "w.safetensors"], "nowhere.pt' does not exist"),
])
def test_bad_arguments_give_one_line_and_status_2(module, argv, message, capsys, tmp_path, monkeypatch):
    import importlib

    monkeypatch.chdir(tmp_path)
    assert importlib.import_module(module).main(argv) == 2
    captured = capsys.readouterr()
    assert message in _one_line_error(captured.err)


def test_library_command_exports_the_objects(tmp_path, capsys):
    from policy.data.library import main

    assert main(["--out", str(tmp_path), "--num-objects", "3", "--families", "box,can,composite",
                 "--no-decompose"]) == 0
    assert f"exported 3 objects to {tmp_path}" in capsys.readouterr().out
    index = json.loads((tmp_path / "library.json").read_text())
    assert index["families"] == ["box", "can", "composite"] and len(index["objects"]) == 3
    # the composite brings its boxes as its collision mesh, which is no object of its own
    assert sorted(p.name for p in tmp_path.rglob("*.obj")) == ["box_0000.obj", "can_0000.obj", "composite_0000.obj",
                                                            "composite_0000_collision.obj"]
    from zerograsp_env.objects import find_mesh_files

    assert [p.name for p in find_mesh_files(tmp_path)] == ["box_0000.obj", "can_0000.obj", "composite_0000.obj"]
    assert not list(tmp_path.rglob("*.tmp"))


def test_export_weights_command_writes_a_loadable_file(tmp_path, capsys):
    import torch

    from policy.model import ZeroGraspNet, get_config
    from policy.weights import load_model, main

    torch.manual_seed(0)
    net = ZeroGraspNet(get_config("tiny"))
    ckpt = tmp_path / "checkpoint.pt"
    torch.save({"model": net.state_dict(), "config": dataclasses.asdict(net.config), "step": 3, "elapsed_s": 1.5,
                "data": "somewhere"}, ckpt)
    out = tmp_path / "w" / "model.safetensors"
    assert main(["--checkpoint", str(ckpt), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    loaded = load_model(out)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), loaded.state_dict().values()))
    assert sorted(p.name for p in out.parent.iterdir()) == ["model.safetensors"]  # no temporary left


# ---------------------------------------------------------------- examples/custom_policy.py
@pytest.fixture()
def examples_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    yield
    sys.modules.pop("custom_policy", None)


def test_custom_policy_example_grasps_the_top_of_the_largest_object(examples_on_path):
    import gymnasium as gym

    from custom_policy import TopDownPolicy
    from zerograsp_env.camera import depth_to_points_world
    from zerograsp_env.policies import Policy, make_policy

    policy = make_policy("custom_policy:TopDownPolicy")
    assert isinstance(policy, TopDownPolicy) and isinstance(policy, Policy)
    env = gym.make("ZeroGraspPick-v0", num_objects=(2, 2), width=160, height=120)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    policy.reset(0)
    out = policy.act(obs)
    labels, counts = np.unique(obs["segmentation"][obs["segmentation"] > 0], return_counts=True)
    largest = labels[np.argmax(counts)]
    assert out.debug["object_label"] == largest
    points = depth_to_points_world(obs["depth"], obs["intrinsics"], obs["cam_to_world"], obs["segmentation"] == largest)
    g = out.grasp
    np.testing.assert_allclose(g.approach_world, [0.0, 0.0, -1.0])  # top-down
    assert abs(g.closing_world[2]) < 1e-9 and np.isclose(np.linalg.norm(g.closing_world), 1.0)
    assert points[:, :2].min(0).tolist() <= g.position_world_m[:2].tolist() <= points[:, :2].max(0).tolist()
    assert g.position_world_m[2] == pytest.approx(max(0.015, points[:, 2].max() - 0.02))
    empty = dict(obs, segmentation=np.zeros_like(obs["segmentation"]))
    assert policy.act(empty).grasp is None


def test_custom_policy_example_runs_in_zerograsp_evaluate(examples_on_path, tmp_path, capsys):
    from zerograsp_env.evaluation.evaluate import main

    js = tmp_path / "summary.json"
    assert main(["--policy", "custom_policy:TopDownPolicy", "--scenes", "1", "--objects-per-scene", "1",
                 "--width", "160", "--height", "120", "--quiet", "--json", str(js)]) == 0
    assert "policy custom_policy:TopDownPolicy" in capsys.readouterr().out
    summary = json.loads(js.read_text())
    assert summary["policy"] == "custom_policy:TopDownPolicy" and len(summary["objects"]) == 1
    assert summary["objects"][0]["attempts"] >= 1


# ------------------------------------------------------- examples/empty_grasp_diagnosis.py
def test_empty_grasp_diagnosis_finds_the_object_between_the_pads_of_every_success(examples_on_path):
    from empty_grasp_diagnosis import SUCCESS_OPENING_M, diagnose, summary

    rows = diagnose("oracle", "packed", None, seed=0, rounds=1)
    sys.modules.pop("empty_grasp_diagnosis", None)
    assert rows and all(set(r) >= {"success", "reason", "true_between", "most_between", "recon_between"} for r in rows)
    ok = [r for r in rows if r["success"]]
    assert ok, "the oracle should clear at least one object of a packed round"
    # a held object lies between the pads: its true surface samples are in the closing region
    assert all(r["true_between"] > 0 and r["most_between"] >= r["true_between"] for r in ok)
    assert all(r["recon_between"] is None and r["recon_overlap_m"] is None and r["recon_quality"] is None
               and r["observed_between"] is None for r in rows)  # no reconstruction
    # the oracle closes on its object: some of it lies between the fingers, within their length
    assert all(0.0 < r["true_overlap_m"] <= 0.0542 for r in ok)
    # the execution's record: a success held the fingers open beyond the protocol's threshold
    assert SUCCESS_OPENING_M == pytest.approx(0.008)
    assert all(r["final_opening_m"] > SUCCESS_OPENING_M for r in ok)
    assert all(isinstance(r["stopped_at_contact"], bool) for r in rows)
    assert "success" in summary(rows) and "from their tips" in summary(rows)
    empty = dict(rows[0], success=False, reason="empty_grasp", fallback=False, stopped_at_contact=False,
                 final_opening_m=0.006)
    assert "1 reached the grasp; of those 1 closed on something below the 8 mm" in summary([empty])


# ------------------------------------------------------- examples/pick_failure_diagnosis.py
def test_pick_failure_diagnosis_measures_every_attempt_of_the_arm_cell(examples_on_path):
    from types import SimpleNamespace

    from pick_failure_diagnosis import _stage, diagnose, summary

    rows = diagnose("geometric", None, seed=0, scenes=1)
    sys.modules.pop("pick_failure_diagnosis", None)
    assert rows and all(set(r) >= {"success", "reason", "fallback", "true_quality", "slip_stage", "recon_quality"}
                        for r in rows)
    ok = [r for r in rows if r["success"]]
    assert ok, "geometric should pick at least one built-in object of scene 0"
    # a delivered object was between the pads at the executed grasp, and no policy reconstruction
    assert all(r["true_between"] > 0 and r["true_span_m"] is not None for r in ok)
    assert all(r["recon_quality"] is None for r in rows)
    assert all((r["slip_stage"] is not None) == (r["reason"] == "slipped") for r in rows)
    assert all(0.0 <= r["tilt_deg"] <= 180.0 for r in rows)
    text = summary(rows)
    assert "fallback grasps:" in text and "policy's grasps:" in text and "true contacts' quality" in text
    # where a slip happened, from the executor's record of what the pads held
    assert _stage(SimpleNamespace(held_after_close=[0], held_after_lift=[])) == "lift"
    assert _stage(SimpleNamespace(held_after_close=[0], held_after_lift=[0])) == "carry"
    assert _stage(SimpleNamespace(held_after_close=[], held_after_lift=[])) is None
