"""The repeat penalty's one definition (policy.memory): TCP distance, finger-swap-symmetric
rotation angle, one factor per repeated attempt."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from policy.memory import RepeatConfig, RepeatMemory
from zerograsp_env.grasp import FINGER_SWAP, Grasp

DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # approach -z, closing +y
CFG = RepeatConfig(distance_m=0.02, angle_deg=30.0, penalty=0.5)


def _about_approach(deg: float) -> np.ndarray:
    """DOWN turned by ``deg`` about its approach axis."""
    return DOWN @ Rotation.from_euler("x", deg, degrees=True).as_matrix()


def _memory(*grasps: Grasp) -> RepeatMemory:
    m = RepeatMemory(CFG)
    for g in grasps:
        m.remember(g)
    return m


def test_a_repeat_is_near_in_position_and_in_rotation():
    m = _memory(Grasp(np.zeros(3), DOWN, 0.05))
    P = np.array([[0.0, 0.0, 0.0], [0.019, 0.0, 0.0], [0.021, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    R = np.stack([DOWN, DOWN, DOWN, _about_approach(29.0), _about_approach(31.0)])
    np.testing.assert_array_equal(m.repeats(P, R)[:, 0], [True, True, False, True, False])


def test_the_angle_is_finger_swap_symmetric_and_not_only_the_approach():
    m = _memory(Grasp(np.zeros(3), DOWN, 0.05))
    P = np.zeros((3, 3))
    # the same grasp with the fingers swapped repeats it; the same approach turned 90 deg does not
    R = np.stack([DOWN @ FINGER_SWAP, _about_approach(180.0 - 10.0), _about_approach(90.0)])
    np.testing.assert_array_equal(m.repeats(P, R)[:, 0], [True, True, False])


def test_the_penalty_applies_once_per_repeated_attempt():
    a = Grasp(np.zeros(3), DOWN, 0.05)
    b = Grasp(np.array([0.01, 0.0, 0.0]), DOWN @ FINGER_SWAP, 0.05)
    m = _memory(a, b)
    P = np.array([[0.005, 0.0, 0.0], [0.025, 0.0, 0.0], [0.5, 0.0, 0.0]])  # near both, near b only, far
    scores, repeats = m.penalise(np.ones(3), P, np.stack([DOWN] * 3))
    np.testing.assert_array_equal(repeats, [2, 1, 0])
    np.testing.assert_allclose(scores, [0.25, 0.5, 1.0])
    assert len(m) == 2
    m.reset()
    assert len(m) == 0
    scores, repeats = m.penalise(np.ones(3), P, np.stack([DOWN] * 3))
    np.testing.assert_array_equal(scores, 1.0)
    assert repeats.tolist() == [0, 0, 0]


def test_remember_copies_the_grasp():
    pos = np.zeros(3)
    m = _memory(Grasp(pos, DOWN, 0.05))
    pos[0] = 1.0  # the caller's array changes afterwards
    assert m.repeats(np.zeros((1, 3)), DOWN[None])[0, 0]


@pytest.mark.parametrize("n", [0, 4])
def test_empty_candidates(n):
    m = _memory(*[Grasp(np.zeros(3), DOWN, 0.05)] * n)
    scores, repeats = m.penalise(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)))
    assert scores.shape == (0,) and repeats.shape == (0,)
