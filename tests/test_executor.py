"""Execution details: fingers hold an object through shaking; blocked approaches are collisions."""

import numpy as np
import pytest
import trimesh

from zerograsp_env.executor import ExecutionConfig, ExecutionResult, GraspExecutor
from zerograsp_env.grasp import Grasp
from zerograsp_env.objects import ObjectLoadConfig, make_object_asset
from zerograsp_env.scene import CellLayout
from zerograsp_env.simulation import CellSimulation
from zerograsp_env.trajectory import plan_joint_motion

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


@pytest.fixture()
def box_sim():
    box = trimesh.creation.box([0.05, 0.05, 0.05])
    asset = make_object_asset(box, "box", "test", ObjectLoadConfig(density_kg_m3=2400.0))  # 300 g
    sim = CellSimulation(CellLayout(), [asset])
    sim.set_object_pose(0, np.array([0.5, 0.0, 0.025]), np.array([1.0, 0, 0, 0]))
    sim.step(200)
    return sim


def test_grasped_object_survives_shaking(box_sim, ik):
    """Hold-and-shake: close on a 300 g box, lift, swing joints 1 and 7, the box stays held."""
    sim = box_sim
    ex = GraspExecutor(ik)
    ex._sim, ex._res = sim, ExecutionResult()  # drive the executor stage by stage
    grasp = Grasp(np.array([0.5, 0.0, 0.025]), TOP_DOWN, 0.06)
    plan = ex.plan_approach(sim.arm_qpos_rad, grasp)
    assert plan is not None
    sim.set_finger_target(0.035)
    for traj in plan:
        ex._track(traj)
    sim.set_finger_target(-0.01)
    ex._hold(0.5)
    T = sim.tcp_pose()
    T[2, 3] += 0.2
    ex._track(ex._plan_line(sim.arm_qpos_rad, T, 0.2))
    q0 = sim.arm_qpos_rad
    for k in range(4):  # swing +-0.5 rad on joints 1 and 7, at the planner's joint limits
        q = q0.copy()
        q[[0, 6]] += 0.5 * (-1) ** k
        ex._track(plan_joint_motion(sim.arm_qpos_rad, q, ExecutionConfig().joint_limits))
    assert sim.held_objects() == [0]
    assert sim.object_position(0)[2] > 0.15
    # the box did not slide between the pads: still centred at the TCP within 1 cm
    assert np.linalg.norm(sim.object_position(0) - sim.tcp_pose()[:3, 3]) < 0.01


def test_approach_into_the_table_is_a_collision(box_sim, ik):
    sim = box_sim
    grasp = Grasp(np.array([0.45, -0.15, -0.03]), TOP_DOWN, 0.04)  # 3 cm below the table top
    res = GraspExecutor(ik).execute(sim, grasp)
    assert res.reason == "collision"
    assert np.linalg.norm(sim.object_position(0)[:2] - [0.5, 0.0]) < 0.01  # box untouched


def test_unreachable_grasp_does_not_move_the_robot(box_sim, ik):
    sim = box_sim
    q0 = sim.arm_qpos_rad
    res = GraspExecutor(ik).execute(sim, Grasp(np.array([1.5, 0.0, 0.2]), TOP_DOWN, 0.04))
    assert res.reason == "ik_unreachable" and res.sim_steps == 0
    np.testing.assert_array_equal(sim.arm_qpos_rad, q0)


def test_fingers_close_at_the_hand_speed_and_stop_on_the_object(box_sim, ik):
    """MuJoCo's force-limited servo alone shuts the fingers at metres per second; the executor
    closes at ``close_speed_m_s`` and squeezes once a pad is blocked by the 5 cm box."""
    sim = box_sim
    ex = GraspExecutor(ik)
    ex._sim, ex._res = sim, ExecutionResult()
    for traj in ex.plan_approach(sim.arm_qpos_rad, Grasp(np.array([0.5, 0.0, 0.025]), TOP_DOWN, 0.06)):
        sim.set_finger_target(0.035)
        ex._track(traj)
    openings = []
    step = sim.step

    def recording_step(n: int = 1) -> None:
        step(n)
        openings.append(sim.finger_opening_m)

    sim.step = recording_step
    ex._close()
    speed = -np.diff(openings) / sim.model.opt.timestep
    assert speed.max() < 1.5 * ex.config.close_speed_m_s, speed.max()
    assert abs(openings[-1] - 0.05) < 0.004  # stopped on the box, not at zero
    assert sim.held_objects() == [0]


def test_low_pregrasp_is_reached_from_above(box_sim, ik):
    """A tilted grasp has a low pre-grasp: the arm goes to the hover pose above it first and
    descends nearly vertically, instead of sweeping through the scene at pre-grasp height."""
    sim = box_sim
    ex = GraspExecutor(ik)
    tilt = np.radians(50.0)
    approach = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
    R = np.column_stack([approach, [0.0, 1.0, 0.0], np.cross(approach, [0.0, 1.0, 0.0])])
    grasp = Grasp(np.array([0.5, 0.0, 0.03]), R, 0.05)
    plan = ex.plan_approach(sim.arm_qpos_rad, grasp)
    assert plan is not None and len(plan) == 3
    to_hover, down, _ = plan
    T_pre = ik.forward(down.positions_rad[-1])
    assert T_pre[2, 3] < ex.config.hover_height_m - 0.1
    hover = ik.forward(to_hover.positions_rad[-1])[:3, 3]
    np.testing.assert_allclose(hover, [*T_pre[:2, 3], ex.config.hover_height_m], atol=1e-3)
    descent = np.array([ik.forward(q)[:3, 3] for q in down.positions_rad[::20]])
    assert np.max(np.linalg.norm(descent[:, :2] - T_pre[:2, 3], axis=1)) < 0.03
