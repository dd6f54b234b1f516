"""Shared fixtures: headless rendering and heavy models loaded once per session."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

import zerograsp_env  # noqa: E402,F401  (registers the env, loads pinocchio first)


@pytest.fixture(scope="session")
def ik():
    from zerograsp_env.ik import PandaIK

    return PandaIK()


@pytest.fixture(scope="session")
def box_dir(tmp_path_factory):
    """A folder holding one 5 cm cube (metric OBJ)."""
    d = tmp_path_factory.mktemp("box_objects")
    trimesh.creation.box([0.05, 0.05, 0.05]).export(d / "cube.obj")
    return d


@pytest.fixture()
def rng():
    return np.random.default_rng(0)
