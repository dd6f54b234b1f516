"""The MuJoCo Panda and the Pinocchio Panda are one kinematic model."""

import mujoco
import numpy as np
import pytest

from zerograsp_env.robot import MAX_FINGER_FORCE_N, build_robot_spec
from zerograsp_env.robot_description import ARM_JOINT_NAMES, HOME_QPOS_RAD, panda_urdf_path


@pytest.fixture(scope="module")
def model():
    return build_robot_spec().compile()


def test_urdf_comes_from_example_robot_data():
    path = panda_urdf_path()
    assert path.name == "panda.urdf" and "example-robot-data" in str(path)


def test_tcp_forward_kinematics_agree(model, ik):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    lo, hi = ik.lower_limits_rad, ik.upper_limits_rad
    for _ in range(25):
        q = rng.uniform(lo, hi)
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        T_pin = ik.forward(q)
        site = data.site("tcp")
        np.testing.assert_allclose(site.xpos, T_pin[:3, 3], atol=1e-6)
        np.testing.assert_allclose(site.xmat.reshape(3, 3), T_pin[:3, :3], atol=1e-6)


def test_joint_limits_agree(model, ik):
    for i, name in enumerate(ARM_JOINT_NAMES):
        np.testing.assert_allclose(model.joint(name).range, [ik.lower_limits_rad[i], ik.upper_limits_rad[i]])


def test_home_keyframe_holds_still(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(500):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[:7], HOME_QPOS_RAD, atol=2e-3)


def test_grip_force_is_bounded(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    data.ctrl[model.actuator("fingers").id] = -0.01  # squeeze on nothing: saturates
    for _ in range(200):
        mujoco.mj_step(model, data)
    tendon_force = abs(data.actuator_force[model.actuator("fingers").id])
    assert tendon_force / 2 == pytest.approx(MAX_FINGER_FORCE_N, rel=1e-6)
    # the fingers stop at their joint limit instead of passing through each other
    assert data.qpos[7] > -1e-3 and data.qpos[8] > -1e-3
