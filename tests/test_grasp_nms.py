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


def _random_candidates(rng, n, objects=3):
    """n candidates with tied scores; ``depths_m`` holds each one's index (read by the finishers)."""
    from policy.grasp_decoding import GraspCandidates

    return GraspCandidates(rng.uniform(-0.05, 0.05, (n, 3)), Rotation.random(n, random_state=rng).as_matrix(),
                           rng.uniform(0.02, 0.07, n), np.arange(n, dtype=float), rng.uniform(0, 1, n).round(2),
                           rng.integers(0, objects, n))


def _finisher(rng, n, calls):
    """Drops a random 70 % and lowers a part of the rest by a random factor, as a collision check would."""
    drop, factor = rng.uniform(size=n) < 0.7, rng.uniform(0.05, 1.0, n)
    factor[rng.uniform(size=n) < 0.3] = 1.0

    def finish(c):
        calls.append(len(c))
        ident = c.depths_m.astype(int)
        kept = ~drop[ident]
        out = c.subset(kept)
        out.scores = out.scores * factor[ident[kept]]
        return kept, out

    return finish


def test_ranked_grasps_on_demand_equal_nms_over_every_finished_candidate():
    from policy.grasp_nms import RankedGrasps

    settled_early = 0
    for trial in range(30):
        rng = np.random.default_rng(trial)
        n = int(rng.integers(1, 300))
        cand = _random_candidates(rng, n)
        calls: list[int] = []
        finish = _finisher(np.random.default_rng(100 + trial), n, calls)
        _, done = finish(cand.subset(np.arange(n)))  # reference: every candidate finished, then NMS
        ref = done.subset(grasp_nms(done.positions_m, done.rotations, done.scores, done.object_index, max_keep=40))
        calls.clear()
        ranking = RankedGrasps(cand, finish, max_keep=40, chunk=16)
        if len(ref):
            first = ranking[0]
            np.testing.assert_array_equal(first.position_world_m, ref.positions_m[0])
            settled_early += ranking.finished < n
        got = ranking.all()
        np.testing.assert_array_equal(got.depths_m, ref.depths_m)  # the same candidates in the same order
        np.testing.assert_array_equal(got.scores, ref.scores)
        assert sum(calls) == ranking.finished <= n and all(c <= 16 for c in calls)
    assert settled_early >= 10  # the first grasp usually needs only part of the candidates


def test_ranked_grasps_finish_only_what_the_first_grasp_needs():
    from policy.grasp_decoding import GraspCandidates
    from policy.grasp_nms import RankedGrasps

    rng = np.random.default_rng(0)
    cand = _random_candidates(rng, 200)
    cand.scores = np.linspace(1.0, 0.01, 200)  # every candidate survives unchanged: the first chunk settles grasp 0
    calls = []

    def finish(c):
        calls.append(len(c))
        return np.ones(len(c), bool), c

    ranking = RankedGrasps(cand, finish, max_keep=60, chunk=32)
    assert ranking[0].score == pytest.approx(1.0)
    assert calls == [32]
    assert next(iter(ranking)).score == pytest.approx(1.0)
    assert len(ranking) == len(grasp_nms(cand.positions_m, cand.rotations, cand.scores, cand.object_index, max_keep=60))
    assert len(list(ranking)) == len(ranking)  # iteration stops at the end of the ranking
    with pytest.raises(IndexError):
        ranking[len(ranking)]
    # a finish that raises a score breaks the bound the ranking relies on: refused
    bad = RankedGrasps(cand, lambda c: (np.ones(len(c), bool), GraspCandidates(
        c.positions_m, c.rotations, c.widths_m, c.depths_m, c.scores + 0.1, c.object_index)), max_keep=5)
    with pytest.raises(ValueError, match="raised a score"):
        bad[0]
    with pytest.raises(ValueError, match=">= 0"):
        RankedGrasps(GraspCandidates(cand.positions_m, cand.rotations, cand.widths_m, cand.depths_m, -cand.scores,
                                     cand.object_index), finish, max_keep=5)


def test_ranked_grasps_break_ties_by_candidate_order_as_grasp_nms():
    from policy.grasp_decoding import GraspCandidates
    from policy.grasp_nms import RankedGrasps

    # candidate 1 scores highest before finish and 0.5 after it; candidate 0 scores 0.5 before and
    # after: tied at 0.5, the earlier candidate comes first, so grasp 0 cannot settle before candidate 0 is finished
    cand = GraspCandidates(np.array([[0.0, 0, 0], [0.5, 0, 0]]), np.stack([np.eye(3)] * 2), np.full(2, 0.05),
                           np.array([0.0, 1.0]), np.array([0.5, 1.0]), np.zeros(2, np.int64))

    def finish(c):
        out = c.subset(np.arange(len(c)))
        out.scores = np.where(c.depths_m == 1.0, 0.5, c.scores)
        return np.ones(len(c), bool), out

    ranking = RankedGrasps(cand, finish, max_keep=5, chunk=1)
    assert ranking[0].position_world_m[0] == 0.0 and ranking.finished == 2
    keep = grasp_nms(cand.positions_m, cand.rotations, np.array([0.5, 0.5]), max_keep=5)
    assert keep.tolist() == [0, 1]
