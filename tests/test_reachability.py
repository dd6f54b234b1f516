"""ReachabilityChecker.first_reachable: the one best-first IK selection of every policy."""

from __future__ import annotations

import numpy as np
import pytest

from zerograsp_env.grasp import FINGER_SWAP, Grasp
from zerograsp_env.reachability import ReachabilityChecker
from zerograsp_env.robot import HOME_QPOS_RAD

TOP_DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def checker():
    return ReachabilityChecker()


def _grasps(n):
    return [Grasp(np.array([0.4 + 0.01 * i, 0.0, 0.05]), TOP_DOWN, 0.05, 1.0 - 0.1 * i) for i in range(n)]


class _Recorder:
    """Stands in for ``reachable``: records (index, full) calls; reachable from index ``ok``."""

    def __init__(self, grasps, ok):
        self.grasps, self.ok, self.calls = grasps, ok, []

    def __call__(self, grasp, q_now_rad, full=True, twin_free=None):
        i = next(k for k, g in enumerate(self.grasps) if g is grasp)
        self.calls.append((i, full))
        return grasp if self.ok is not None and i >= self.ok else None


def test_first_reachable_tries_best_first_with_full_plans_for_the_first_few(checker, monkeypatch):
    grasps = _grasps(6)
    rec = _Recorder(grasps, ok=4)
    monkeypatch.setattr(checker, "reachable", rec)
    index, chosen, unreachable = checker.first_reachable(grasps, HOME_QPOS_RAD, max_checks=5, max_full_checks=2)
    assert index == 4 and chosen is grasps[4]
    assert unreachable == grasps[:4]
    assert rec.calls == [(0, True), (1, True), (2, False), (3, False), (4, False)]


def test_first_reachable_gives_up_after_max_checks(checker, monkeypatch):
    grasps = _grasps(6)
    rec = _Recorder(grasps, ok=None)
    monkeypatch.setattr(checker, "reachable", rec)
    assert checker.first_reachable(grasps, HOME_QPOS_RAD, max_checks=3) == (None, None, grasps[:3])
    assert rec.calls == [(0, True), (1, True), (2, True)]  # no max_full_checks: all full
    assert checker.first_reachable([], HOME_QPOS_RAD, 3, 1) == (None, None, [])


def test_first_reachable_with_real_ik(checker):
    far = Grasp(np.array([1.6, 0.0, 0.05]), TOP_DOWN, 0.05)  # out of the arm's reach
    near = Grasp(np.array([0.5, 0.0, 0.05]), TOP_DOWN, 0.05)
    index, chosen, unreachable = checker.first_reachable([far, near], np.concatenate([HOME_QPOS_RAD, [0.04, 0.04]]), 5, 5)
    assert index == 1 and unreachable == [far]
    np.testing.assert_allclose(chosen.position_world_m, near.position_world_m)
    # the grasp itself or its finger-swapped twin, whichever the arm reaches more directly
    assert any(np.allclose(chosen.rotation_world, R) for R in (near.rotation_world, near.rotation_world @ FINGER_SWAP))


def test_an_unchecked_twin_is_used_only_when_the_caller_says_it_is_free(checker):
    """The hand is not symmetric under the finger swap: a twin must pass the caller's test."""
    # Wherever IK prefers the twin, a vetoed twin must not come back: only the grasp itself.
    q = np.concatenate([HOME_QPOS_RAD, [0.04, 0.04]])
    seen = []

    def veto(twin):
        seen.append(twin)
        return False

    for y in (0.0, 0.2, -0.2, 0.35, -0.35):
        g = Grasp(np.array([0.45, y, 0.05]), TOP_DOWN, 0.05)
        free = checker.reachable(g, q, full=False)
        vetoed = checker.reachable(g, q, full=False, twin_free=veto)
        if free is not None and not np.allclose(free.rotation_world, g.rotation_world):
            # the twin was preferred; with the veto only the grasp itself may come back
            assert vetoed is None or np.allclose(vetoed.rotation_world, g.rotation_world)
        assert vetoed is None or np.allclose(vetoed.rotation_world, g.rotation_world)
    assert seen and all(np.allclose(t.rotation_world, TOP_DOWN @ FINGER_SWAP) for t in seen)


# Grasps whose end poses IK reaches but whose approach or lift line the executor cannot follow
# (found by a random search): the spot check accepts them, full line plans refuse them. With
# 100 ms spacing the third one passes too.
LINE_DECIDES = [([0.644, -0.004, 0.049], [-1.191, -1.2, 1.03]), ([0.279, -0.112, 0.0], [-0.385, -0.231, 0.116]),
                ([0.329, -0.31, 0.22], [-0.632, 1.223, -1.326]), ([0.26, -0.061, 0.087], [-0.372, 0.955, 0.014])]


def test_the_default_line_spacing_answers_as_the_executors_2_ms_spacing():
    """The coarse line plans (40 ms) accept and refuse the same grasps as plans at the executor's
    physics step: grasps whose lines decide, and tilted grasps over the pick area and beyond."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    q = np.concatenate([HOME_QPOS_RAD, [0.04, 0.04]])
    coarse, fine = ReachabilityChecker(), ReachabilityChecker(line_check_dt_s=0.002)
    assert coarse.line_check_dt_s == pytest.approx(0.04)
    grasps = [Grasp(np.array(p), Rotation.from_rotvec(r).as_matrix() @ TOP_DOWN, 0.05) for p, r in LINE_DECIDES]
    for g in grasps:
        assert coarse.reachable(g, q, full=False) is not None  # the end poses are reachable
    for _ in range(10):
        tilt = Rotation.from_rotvec(rng.uniform(-1.0, 1.0, 3) * np.radians(55)).as_matrix()
        grasps.append(Grasp(np.array([rng.uniform(0.3, 0.85), rng.uniform(-0.45, 0.45), rng.uniform(0.02, 0.12)]),
                            tilt @ TOP_DOWN, 0.05))
    answers = []
    for g in grasps:
        a, b = coarse.reachable(g, q), fine.reachable(g, q)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_allclose(a.rotation_world, b.rotation_world)
        answers.append(a is not None)
    assert not any(answers[: len(LINE_DECIDES)]) and any(answers)
