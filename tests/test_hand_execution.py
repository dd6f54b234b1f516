"""The free-floating Panda hand of the clutter-removal protocol: model and executor."""

import mujoco
import numpy as np
import pytest
import trimesh

from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.hand_execution import FloatingHandConfig, FloatingHandExecutor, FloatingHandSimulation
from zerograsp_env.hand_robot import DRIVE_JOINT_NAMES, build_floating_hand_spec
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.robot import FINGER_ACTUATOR, MAX_FINGER_FORCE_N, build_robot_spec
from zerograsp_env.robot_description import FINGER_JOINT_NAMES

BOX_M = 0.05
FAR = (0.3, 0.3, BOX_M / 2)  # where the second box stays when not in use


def _box_asset(name: str, size_m: float | tuple = BOX_M, density: float = 1000.0) -> ObjectAsset:
    """A box object built directly (its single hull is the box; no decomposition); ``size_m``:
    the cube's edge, or the (3,) extents along the object's x, y, z."""
    extents = np.broadcast_to(np.asarray(size_m, dtype=float), (3,))
    mesh = trimesh.creation.box(extents)

    def ro(a):
        a.setflags(write=False)
        return a

    mass = density * float(np.prod(extents))
    sq = extents**2
    return ObjectAsset(
        name=name,
        vertices_m=ro(np.array(mesh.vertices, dtype=float)),
        faces=ro(np.array(mesh.faces, dtype=np.int32)),
        hulls_m=(ro(np.array(mesh.vertices, dtype=float)),),
        mass_kg=mass,
        inertia_kg_m2=ro(np.diag([sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1]]) * mass / 12.0),
        rgba=ro(np.array([0.8, 0.2, 0.2, 1.0])),
        source=f"test:{name}",
    )


def _tilted_grasp(position, tilt_deg: float, width: float = BOX_M) -> Grasp:
    """Approach tilted ``tilt_deg`` from pointing down, towards +x; closing along world y."""
    a = np.radians(tilt_deg)
    x = np.array([np.sin(a), 0.0, -np.cos(a)])
    y = np.array([0.0, 1.0, 0.0])
    return Grasp(np.array(position, dtype=float), np.column_stack([x, y, np.cross(x, y)]), width)


def _run(grasp: Grasp, second_box=FAR, config: FloatingHandConfig = FloatingHandConfig()):
    """Fresh scene: box 0 at the origin on the table, box 1 at ``second_box``; run ``grasp``."""
    sim = FloatingHandSimulation([_box_asset("a"), _box_asset("b")])
    sim.set_object_pose(0, [0.0, 0.0, BOX_M / 2], [1, 0, 0, 0])
    sim.set_object_pose(1, second_box, [1, 0, 0, 0])
    sim.step(100)  # settle on the table
    start = [sim.object_position(i) for i in range(2)]
    result = FloatingHandExecutor(config).execute(sim, grasp)
    return sim, result, start


@pytest.fixture(scope="module")
def arm_model():
    return build_robot_spec().compile()


@pytest.fixture(scope="module")
def hand_model():
    return build_floating_hand_spec().compile()


@pytest.fixture(scope="module")
def top_down_success():
    return _run(_tilted_grasp([0.0, 0.0, BOX_M / 2], 0.0))


def _body_geoms(model, body_name):
    body = model.body(body_name).id
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]


def test_fingers_and_pads_are_the_arms(arm_model, hand_model):
    a, h = arm_model, hand_model
    for body in ("panda_hand", "panda_leftfinger", "panda_rightfinger"):
        ga, gh = _body_geoms(a, body), _body_geoms(h, body)
        assert len(ga) == len(gh) > 0
        for i, j in zip(ga, gh):
            for attr in ("geom_type", "geom_size", "geom_friction", "geom_condim", "geom_solref",
                         "geom_solimp", "geom_priority", "geom_contype", "geom_conaffinity",
                         "geom_group", "geom_pos", "geom_quat"):
                np.testing.assert_array_equal(
                    getattr(a, attr)[i], getattr(h, attr)[j], err_msg=f"{body} {attr}"
                )
        np.testing.assert_allclose(a.body(body).mass, h.body(body).mass)
        np.testing.assert_allclose(a.body(body).inertia, h.body(body).inertia)
        assert h.body_gravcomp[h.body(body).id] == a.body_gravcomp[a.body(body).id] == 1.0
    for pad in ("panda_leftfinger_pad", "panda_rightfinger_pad"):
        np.testing.assert_array_equal(a.geom(pad).size, h.geom(pad).size)
        np.testing.assert_array_equal(a.geom(pad).friction, h.geom(pad).friction)
    for name in FINGER_JOINT_NAMES:
        np.testing.assert_array_equal(a.joint(name).range, h.joint(name).range)
        np.testing.assert_array_equal(a.joint(name).armature, h.joint(name).armature)
        np.testing.assert_array_equal(a.joint(name).solref, h.joint(name).solref)
    fa, fh = a.actuator(FINGER_ACTUATOR), h.actuator(FINGER_ACTUATOR)
    np.testing.assert_array_equal(fa.forcerange, fh.forcerange)
    np.testing.assert_array_equal(fh.forcerange, [-2 * MAX_FINGER_FORCE_N, 2 * MAX_FINGER_FORCE_N])
    for attr in ("ctrlrange", "gainprm", "biasprm", "trntype"):
        np.testing.assert_array_equal(getattr(fa, attr), getattr(fh, attr))
    np.testing.assert_array_equal(a.equality("finger_coupling").solref, h.equality("finger_coupling").solref)
    # the TCP sits where it does on the arm's hand
    np.testing.assert_array_equal(a.body("panda_hand_tcp").pos, h.body("panda_hand_tcp").pos)


def test_drive_is_six_servoed_joints(hand_model):
    h = hand_model
    types = [h.joint(n).type for n in DRIVE_JOINT_NAMES]
    assert types == [mujoco.mjtJoint.mjJNT_SLIDE] * 3 + [mujoco.mjtJoint.mjJNT_HINGE] * 3
    for n in DRIVE_JOINT_NAMES:
        act = h.actuator(n)
        assert act.trnid[0] == h.joint(n).id and act.gainprm[0] > 0 and act.forcerange[1] > 0
    assert h.nmocap == 0  # no kinematic (teleported) bodies
    # the gravity-compensated, servoed hand holds its keyframe pose
    data = mujoco.MjData(h)
    mujoco.mj_resetDataKeyframe(h, data, h.key("open").id)
    mujoco.mj_forward(h, data)
    tcp = data.site("tcp").xpos.copy()
    for _ in range(500):
        mujoco.mj_step(h, data)
    np.testing.assert_allclose(data.site("tcp").xpos, tcp, atol=1e-4)
    np.testing.assert_allclose(data.qpos[-2:], MAX_OPENING_M / 2, atol=1e-4)


def test_top_down_grasp_lifts_the_box(top_down_success):
    sim, result, start = top_down_success
    assert result.success and result.failure_reason is None
    assert result.grasped_object == 0 and result.reached_grasp
    assert result.opening_m == pytest.approx(BOX_M, abs=0.002)
    lift = sim.object_position(0) - start[0]
    np.testing.assert_allclose(lift, [0.0, 0.0, 0.10], atol=0.005)
    np.testing.assert_allclose(sim.tcp_pose()[:3, 3], [0.0, 0.0, BOX_M / 2 + 0.10], atol=0.005)
    np.testing.assert_allclose(result.retreat_direction, [0, 0, 1], atol=1e-12)


def test_pads_hold_a_light_thin_box_at_its_thickness():
    # a 14 mm x 5 cm x 5 cm box of 300 kg/m^3 (10.5 g) standing on edge, grasped across its
    # thickness: the 70 N squeeze must not push the pads millimetres into it. With MuJoCo's
    # default contact impedance they sank ~3 mm on each side and the fingers closed to 7.8 mm,
    # under the protocol's 8 mm success opening, with the box lifted between them.
    thickness = 0.014
    sim = FloatingHandSimulation([_box_asset("slab", (0.05, thickness, 0.05), density=300.0), _box_asset("b")])
    sim.set_object_pose(0, [0.0, 0.0, 0.025], [1, 0, 0, 0])
    sim.set_object_pose(1, FAR, [1, 0, 0, 0])
    sim.step(100)
    start = sim.object_position(0)
    result = FloatingHandExecutor().execute(sim, _tilted_grasp([0.0, 0.0, 0.025], 0.0, width=0.03))
    assert result.success and result.grasped_object == 0
    assert thickness - 0.0015 <= result.opening_m <= thickness + 0.0005
    assert sim.object_position(0)[2] - start[2] > 0.08


def test_approach_into_a_second_box_aborts_without_allow_contact(top_down_success):
    # box 1 stands beside box 0, under the left finger's path (the fingers open to 6 cm)
    sim, result, start = _run(_tilted_grasp([0.0, 0.0, BOX_M / 2], 0.0), second_box=(0.0, 0.072, BOX_M / 2),
                              config=FloatingHandConfig(allow_contact=False))
    assert not result.success and result.failure_reason == "collision"
    assert not result.reached_grasp and result.grasped_object is None
    assert result.collision_geoms[0].startswith("panda_leftfinger")
    assert result.collision_geoms[1].startswith("object_1")
    # stopped on the top of box 1 (fingertips 9.5 mm beyond the TCP), well above the grasp
    assert sim.tcp_pose()[2, 3] > BOX_M / 2 + 0.01
    assert np.linalg.norm(sim.object_position(1) - start[1]) < 0.003
    assert np.linalg.norm(sim.object_position(0) - start[0]) < 0.003
    assert result.sim_steps < top_down_success[1].sim_steps


def test_contact_on_the_approach_stops_the_hand_which_closes_there():
    # the benchmark's rule (allow_contact, the default): the same approach stops on box 1 and
    # the fingers close there, higher up box 0 than planned
    sim, result, start = _run(_tilted_grasp([0.0, 0.0, BOX_M / 2], 0.0), second_box=(0.0, 0.072, BOX_M / 2))
    assert not result.reached_grasp and result.collision_geoms[1].startswith("object_1")
    assert result.failure_reason is None and result.success and result.grasped_object == 0
    assert sim.object_position(0)[2] - start[0][2] > 0.08  # box 0 came up with the retreat
    assert np.linalg.norm(sim.object_position(1) - start[1]) < 0.003


def test_contact_at_the_pregrasp_is_a_collision():
    # a narrow grasp below the table top: at the pre-grasp (TCP 4 cm high, fingers 3 cm apart)
    # the fingertips are already inside the 5 cm box
    sim, result, _ = _run(_tilted_grasp([0.0, 0.0, -0.01], 0.0, width=0.02))
    assert result.failure_reason == "collision" and not result.reached_grasp
    assert result.collision_geoms[1].startswith("object_0")
    assert result.sim_steps == round(FloatingHandExecutor().config.stop_time_s / sim.model.opt.timestep)


def test_grasp_beside_the_box_is_empty():
    sim, result, start = _run(_tilted_grasp([0.0, 0.1, BOX_M / 2], 0.0))
    assert result.reached_grasp and not result.success
    assert result.failure_reason == "empty_grasp" and result.grasped_object is None
    assert result.opening_m < 0.1 * MAX_OPENING_M
    assert np.linalg.norm(sim.object_position(0) - start[0]) < 1e-3


def test_tilted_approach_retreats_straight_up():
    grasp = _tilted_grasp([-0.005, 0.0, BOX_M / 2], 70.0)
    ex = FloatingHandExecutor()
    np.testing.assert_allclose(ex.retreat_direction(grasp), [0, 0, 1])
    np.testing.assert_allclose(ex.retreat_direction(_tilted_grasp([0, 0, 0], 30.0)),
                               -_tilted_grasp([0, 0, 0], 30.0).approach_world)
    sim, result, start = _run(grasp)
    assert result.success and result.grasped_object == 0
    np.testing.assert_allclose(sim.tcp_pose()[:3, 3], grasp.position_world_m + [0, 0, 0.10], atol=0.005)
    np.testing.assert_allclose(sim.object_position(0) - start[0], [0, 0, 0.10], atol=0.005)


def test_deterministic(top_down_success):
    sim_a, res_a, _ = top_down_success
    sim_b, res_b, _ = _run(_tilted_grasp([0.0, 0.0, BOX_M / 2], 0.0))
    assert (res_a.success, res_a.failure_reason, res_a.grasped_object, res_a.sim_steps) == (
        res_b.success, res_b.failure_reason, res_b.grasped_object, res_b.sim_steps)
    assert res_a.opening_m == res_b.opening_m
    np.testing.assert_array_equal(sim_a.data.qpos, sim_b.data.qpos)


def test_drive_joints_reproduce_any_tcp_pose(hand_model):
    from scipy.spatial.transform import Rotation

    from zerograsp_env.hand_robot import drive_qpos_from_tcp_pose

    data = mujoco.MjData(hand_model)
    rotations = list(Rotation.random(20, random_state=1).as_matrix())
    rotations.append(np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]))  # the singularity
    for k, R in enumerate(rotations):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [0.1 * k, -0.2, 0.3]
        data.qpos[:6] = drive_qpos_from_tcp_pose(T)
        mujoco.mj_kinematics(hand_model, data)
        np.testing.assert_allclose(data.site("tcp").xpos, T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.site("tcp").xmat.reshape(3, 3), R, atol=1e-9)
