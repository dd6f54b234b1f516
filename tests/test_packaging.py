"""The wheel: every package, the shipped weights, the policy entry points and the commands.

The wheel is built once for the module (``pip wheel --no-deps --no-build-isolation``, a few
seconds) from a copy of the project files, so the build never writes into the working tree.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("zerograsp_env", "zerograsp_env.evaluation", "policy", "policy.data", "policy.model")
POLICIES = {
    "oracle", "geometric", "zerograsp", "zerograsp-large", "zerograsp-network-only", "zerograsp-depth-masks", "zerograsp-no-refine",
    "zerograsp-no-collision", "zerograsp-depth-collision", "zerograsp-no-table-scale", "zerograsp-no-cvae", "zerograsp-no-multi-object",
    "zerograsp-no-occlusion", "octree-unet", "vgn", "vgn-table-scale",
}
#: Files the env and the policies read from their own package at run time (not Python code).
RUNTIME_DATA = ("policy/weights/zerograsp.safetensors", "policy/weights/zerograsp_large.safetensors",
                "policy/weights/octree_unet.safetensors", "policy/weights/zerograsp_no_cvae.safetensors",
                "policy/weights/zerograsp_no_multi_object.safetensors",
                "policy/weights/zerograsp_no_occlusion.safetensors")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for package in ("zerograsp_env", "policy"):
        shutil.copytree(ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(out)],
        capture_output=True, text=True, timeout=300, cwd=src,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (path,) = out.glob("zerograsp_sim-*.whl")
    with zipfile.ZipFile(path) as z:
        yield z


def _dist_info(wheel: zipfile.ZipFile, name: str) -> str:
    (member,) = [n for n in wheel.namelist() if n.endswith(f".dist-info/{name}")]
    return wheel.read(member).decode()


def test_every_package_is_in_the_wheel(wheel):
    names = set(wheel.namelist())
    for package in PACKAGES:
        assert package.replace(".", "/") + "/__init__.py" in names, package
    # and every module of the source tree
    for py in [*ROOT.glob("zerograsp_env/**/*.py"), *ROOT.glob("policy/**/*.py")]:
        assert py.relative_to(ROOT).as_posix() in names, py


def test_the_shipped_weights_are_in_the_wheel_byte_for_byte(wheel):
    for name in RUNTIME_DATA:
        assert wheel.read(name) == (ROOT / name).read_bytes(), name


def test_the_runtime_data_list_covers_the_package_files(wheel):
    """Every non-Python file inside the packages is run-time data that must ship."""
    found = sorted(
        p.relative_to(ROOT).as_posix()
        for package in ("zerograsp_env", "policy")
        for p in (ROOT / package).rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    )
    assert found == sorted(RUNTIME_DATA)


def test_entry_points_register_the_policies_and_the_commands(wheel):
    entry_points = configparser.ConfigParser()
    entry_points.optionxform = str  # keep the names' case
    entry_points.read_string(_dist_info(wheel, "entry_points.txt"))
    assert set(entry_points["zerograsp_env.policies"]) == POLICIES
    scripts = dict(entry_points["console_scripts"])
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == declared
    for name in ("zerograsp-evaluate", "zerograsp-library", "zerograsp-generate", "zerograsp-preview",
                 "zerograsp-label-quality", "zerograsp-train", "zerograsp-export-weights"):
        assert name in scripts, name
    names = set(wheel.namelist())
    for target in [*scripts.values(), *entry_points["zerograsp_env.policies"].values()]:
        module = target.split(":")[0]
        assert module.replace(".", "/") + ".py" in names, target  # each points into the wheel
