"""Hold test: a box grasped across its narrow side by the arm stays in the hand through lift,
carry and shake; a corner-cutting grasp of the same box (pads on adjacent faces) does not."""

import numpy as np
import pytest
import trimesh

from zerograsp_env.evaluation.hold_test import VARIANTS, HoldTestConfig, hold_test, narrow_side_grasp
from zerograsp_env.executor import GraspExecutor
from zerograsp_env.objects import ObjectLoadConfig, make_object_asset


@pytest.fixture(scope="module")
def heavy_box():
    """A 6 x 10 x 12 cm box of 0.75 kg (the weight of the packed set's 'pop_secret_butter')."""
    box = trimesh.creation.box([0.06, 0.10, 0.12])
    return make_object_asset(box, "box", "test", ObjectLoadConfig(density_kg_m3=0.75 / (0.06 * 0.10 * 0.12)))


def test_narrow_side_grasp_centres_the_pads_on_the_faces():
    box = trimesh.creation.box([0.06, 0.10, 0.12])
    R = trimesh.transformations.rotation_matrix(0.5, [0, 0, 1])[:3, :3]
    verts = box.vertices @ R.T + [0.5, 0.0, 0.06]
    grasp, chord, wide = narrow_side_grasp(verts, depth_m=0.03)
    np.testing.assert_allclose([chord, wide], [0.06, 0.10], atol=1e-6)
    np.testing.assert_allclose(grasp.position_world_m, [0.5, 0.0, 0.09], atol=1e-6)
    assert abs(abs(grasp.closing_world @ R[:, 0]) - 1.0) < 1e-6  # closing along the 6 cm side
    np.testing.assert_allclose(grasp.approach_world, [0, 0, -1])


def test_box_stays_in_the_hand_through_lift_carry_and_shake(heavy_box, ik):
    res = hold_test(heavy_box, VARIANTS["current"], GraspExecutor(ik), HoldTestConfig(shake_cycles=1))
    assert res.status == "held" and res.dropped_in is None
    assert res.max_slide_mm < 10.0  # mm, object centre in the TCP frame since the squeeze
    assert res.max_rotation_deg < 5.0
    assert min(res.contacts_min) >= 1
    np.testing.assert_allclose(res.normal_force_mean_n, [70.0, 70.0], atol=3.0)  # the grip force


def test_corner_cutting_grasp_of_the_box_is_lost(heavy_box, ik):
    """Pads on two adjacent faces (closing 60 deg off the narrow axis, 5 cm chord across a
    vertical edge): the contact on the narrow face sees the grasp line 60 deg off its normal,
    outside the pads' friction cone (atan 1.2 = 50 deg), so the box is squeezed out."""
    cfg = HoldTestConfig(shake_cycles=1, closing_angle_deg=60.0, corner_chord_m=0.05)
    res = hold_test(heavy_box, VARIANTS["current"], GraspExecutor(ik), cfg)
    assert res.status == "dropped"
