"""Grasp-NMS keeps the expected set."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from policy.grasp_nms import FINGER_SWAP, grasp_nms, rotation_angle_rad


def _rz(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_rotation_angle_is_symmetric_under_finger_swap():
    R = _rz(10)
    assert rotation_angle_rad(R, R @ FINGER_SWAP) == pytest.approx(0.0, abs=1e-7)
    assert rotation_angle_rad(R, R @ FINGER_SWAP, symmetric=False) == pytest.approx(np.pi)
    assert rotation_angle_rad(_rz(0), _rz(40)) == pytest.approx(np.radians(40))


def test_nms_keeps_expected_set():
    # 0: best. 1: 1 cm away, 10 deg -> suppressed by 0. 2: 1 cm away but 60 deg -> kept.
    # 3: 5 cm away, same rotation -> kept. 4: same pose as 0 but another object -> kept.
    # 5: near 3 (2 cm, 20 deg), lower score -> suppressed by 3. 6: 0's finger-swapped twin -> suppressed.
    P = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.05, 0, 0], [0, 0, 0], [0.07, 0, 0], [0, 0, 0.005]], float)
    R = np.stack([_rz(0), _rz(10), _rz(60), _rz(0), _rz(0), _rz(20), _rz(0) @ FINGER_SWAP])
    s = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.85])
    obj = np.array([0, 0, 0, 0, 1, 0, 0])
    keep = grasp_nms(P, R, s, obj)
    assert keep.tolist() == [0, 2, 3, 4]
    assert grasp_nms(P, R, s, obj, max_keep=2).tolist() == [0, 2]
    # without object ids 4 collapses onto 0
    assert 4 not in grasp_nms(P, R, s).tolist()


def test_nms_empty_and_bad_shapes():
    assert grasp_nms(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError, match="disagree"):
        grasp_nms(np.zeros((2, 3)), np.zeros((3, 3, 3)), np.zeros(2))
