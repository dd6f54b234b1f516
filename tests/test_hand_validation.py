"""Physics validation of grasps with a free Panda hand (policy/data/hand_validation.py)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from policy.data.hand_validation import HandValidationConfig, HandValidator
from policy.data.object_labels import GraspSet, ObjectLabelConfig, sample_grasp_candidates
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.objects import ObjectLoadConfig, make_object_asset

# Top-down grasps: approach -z (world down), closing along y; z = x cross y = +x.
_R_TOP = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def _box(extents_m, mass_kg: float, name: str):
    ext = np.asarray(extents_m, dtype=float)
    config = ObjectLoadConfig(density_kg_m3=mass_kg / np.prod(ext))
    return make_object_asset(trimesh.creation.box(ext), name=name, source="test", config=config)


def _top_grasps(xy_m, top_z_m: float, span_m: float, depth_m: float) -> GraspSet:
    """Top-down grasps whose grasp point t lies on the top face z = top_z_m at (x, y)."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
    n = len(xy)
    return GraspSet(
        centers_m=np.column_stack([xy, np.full(n, top_z_m)]),
        rotations=np.repeat(_R_TOP[None], n, axis=0),
        widths_m=np.full(n, span_m), depths_m=np.full(n, depth_m), quality=np.ones(n),
        min_friction=np.full(n, 0.2), point_index=np.zeros(n, np.int64),
        physics_ok=np.full(n, -1, np.int8),
    )


@pytest.fixture(scope="module")
def cube():
    asset = _box([0.05] * 3, 0.2, "cube_200g")
    return asset, HandValidator(asset)


def test_centred_top_grasp_of_a_cube_holds(cube):
    asset, validator = cube
    assert asset.mass_kg == pytest.approx(0.2)
    # Fingertips 2 cm below the top face, contacts on the pads.
    g = _top_grasps([0.0, 0.0], 0.025, 0.05, 0.02)
    assert validator.diagnose(g) == ["held"]
    assert validator.validate(g).tolist() == [True]


def test_empty_grasp_beside_the_cube_fails(cube):
    _, validator = cube
    # Same grasp moved 6.5 cm along the gripper z axis: the fingers close 3 cm beside the cube.
    g = _top_grasps([0.065, 0.0], 0.025, 0.05, 0.02)
    assert validator.diagnose(g) == ["lost_contact"]


def test_hand_inside_the_object_is_rejected(cube):
    _, validator = cube
    g = _top_grasps([0.0, 0.0], 0.025, 0.03, 0.02)  # opening 4 cm on a 5 cm cube
    assert validator.diagnose(g) == ["penetrates"]


def test_heavy_plate_held_at_its_corner_by_the_fingertips_fails():
    # 1 kg, 12 x 4 x 12 cm plate, grasped from the top across its 4 cm thickness.
    plate = _box([0.12, 0.04, 0.12], 1.0, "plate_1kg")
    validator = HandValidator(plate)
    centred = _top_grasps([0.0, 0.0], 0.06, 0.04, 0.015)
    # At the plate's end (the pad overlaps 9 mm of it), only 5 mm deep: a fingertip grasp
    # 6 cm beside and 6 cm above the centre of mass.
    corner = _top_grasps([0.06, 0.0], 0.06, 0.04, 0.005)
    assert validator.diagnose(centred) == ["held"]
    assert validator.diagnose(corner) != ["held"]


def test_analytic_cube_candidates_mostly_hold_and_results_are_deterministic(cube):
    asset, validator = cube
    cfg = ObjectLabelConfig(grasp_points=16, angles=4)
    g = sample_grasp_candidates(asset, cfg, np.random.default_rng(0))
    g = g.subset(np.arange(min(len(g), 24)))
    first = validator.validate(g)
    assert first.mean() >= 0.8
    again = HandValidator(asset).validate(g)  # a fresh model gives the same answers
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, validator.validate(g))  # and so does the same one


def test_config_errors_name_the_bad_value():
    with pytest.raises(ZeroGraspError, match="swing_axis"):
        HandValidationConfig(swing_axis="w")
    with pytest.raises(ZeroGraspError, match="close_force_n"):
        HandValidationConfig(close_force_n=0.0)
