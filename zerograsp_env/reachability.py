"""Can the executor carry out a grasp from the current arm configuration? (IK + line plans.)

Mirrors :class:`zerograsp_env.executor.GraspExecutor`: IK of the pre-grasp pose seeded with the
current joint configuration and of the hover pose above it, then the straight approach line to
the grasp and the vertical lift, for either of the two 180-degree-symmetric hand orientations
(the fingers swapped). Policies use it to pick the best grasp that the robot can actually reach
(:meth:`ReachabilityChecker.first_reachable`); it reads only the robot's own configuration
(``robot_qpos``) and the executor's motion parameters, never simulator state.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .executor import ExecutionConfig
from .grasp import FINGER_SWAP, Grasp
from .ik import IKConfig, PandaIK
from .trajectory import CartesianPathError, plan_cartesian_line


__all__ = ["ReachabilityChecker"]


@dataclass
class ReachabilityChecker:
    """Plans (or spot-checks) the executor's motions for a grasp.

    Args:
        execution: The executor's motion parameters (pre-grasp distance, lift height, speeds).
        line_check_dt_s: Sample spacing of the line plans [s]. The executor plans at the physics
            step (2 ms); 40 ms gave the same answer on 212 of 212 ranked `zerograsp` grasps of
            40 pick scenes (152 reachable; seeds 200-239, the first 8 grasps of each) in 10 %
            of the time.
    """

    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    line_check_dt_s: float = 0.04

    def __post_init__(self) -> None:
        self.ik = PandaIK(IKConfig(num_seeds=0))

    def reachable(self, grasp: Grasp, q_now_rad: np.ndarray, full: bool = True,
                  twin_free: Callable[[Grasp], bool] | None = None) -> Grasp | None:
        """The grasp (or its finger-swapped twin) if the executor can plan it, else None.

        Args:
            grasp: Candidate grasp (world frame, TCP convention).
            q_now_rad: (7,) current arm joint angles [rad] (the IK seed).
            full: Plan the approach and lift lines in full with the executor's planner; else
                only solve IK locally at the middle and end poses of both lines (faster).
            twin_free: Collision test of the finger-swapped twin (``R @ FINGER_SWAP``). The
                hand model is not symmetric under the swap (the wrist's cable housing bulges
                towards one finger, :mod:`zerograsp_env.hand`), so a twin the caller has not
                collision-checked is only used when ``twin_free(twin)`` is True; None allows
                it unchecked.
        """
        ex = self.execution
        q_now = np.asarray(q_now_rad, dtype=float).reshape(-1)[:7]
        twin = Grasp(grasp.position_world_m, grasp.rotation_world @ FINGER_SWAP, grasp.width_m, grasp.score)
        options = []
        for h in (grasp, twin):
            if h is twin and twin_free is not None and not twin_free(twin):
                continue
            T = h.tcp_pose_matrix()
            T_pre = ex.pregrasp_pose(h)
            pre = self.ik.solve(T_pre, q_seed_rad=q_now, num_seeds=0)
            T_hover = ex.hover_pose(T_pre)
            if pre.success and (T_hover is None or self.ik.solve_local(T_hover, pre.q_rad).success):
                options.append((float(np.linalg.norm(pre.q_rad - q_now)), h, T, pre.q_rad))
        for _, h, T, q_pre in sorted(options, key=lambda o: o[0]):
            T_lift = T.copy()
            T_lift[2, 3] += ex.lift_height_m
            if full:
                try:
                    line = plan_cartesian_line(self.ik, q_pre, T, dt_s=self.line_check_dt_s,
                                               max_speed_m_s=ex.approach_speed_m_s, joint_limits=ex.joint_limits)
                    plan_cartesian_line(self.ik, line.positions_rad[-1], T_lift, dt_s=self.line_check_dt_s,
                                        max_speed_m_s=ex.lift_speed_m_s, joint_limits=ex.joint_limits)
                except CartesianPathError:
                    continue
                return h
            q, ok = q_pre, True
            for frac in (0.5, 1.0):
                Tk = T.copy()
                Tk[:3, 3] -= (1.0 - frac) * ex.pregrasp_distance_m * h.approach_world
                r = self.ik.solve_local(Tk, q)
                ok, q = ok and r.success, r.q_rad
            for frac in (0.5, 1.0):
                Tk = T.copy()
                Tk[2, 3] += frac * ex.lift_height_m
                r = self.ik.solve_local(Tk, q)
                ok, q = ok and r.success, r.q_rad
            if ok:
                return h
        return None

    def first_reachable(
        self,
        grasps: Sequence[Grasp],
        q_now_rad: np.ndarray,
        max_checks: int | None = None,
        max_full_checks: int | None = None,
        twin_free: Callable[[Grasp], bool] | None = None,
        robot: str = "panda",
    ) -> tuple[int | None, Grasp | None, list[Grasp]]:
        """The first grasp of a best-first list that the executor can plan.

        With ``robot="hand"`` (the observation's ``robot`` entry, the free-floating hand of the
        clutter-removal protocol) every pose is reachable: the first grasp is returned as is.

        Args:
            grasps: Candidates, best first (world frame, TCP convention); iterated, never
                sliced or measured, so a lazily ranked sequence settles only what is tried.
            q_now_rad: (7,) (or (9,), fingers ignored) current joint angles [rad].
            max_checks: Try at most this many (None: all).
            max_full_checks: The first this many tried get full line plans (``full=True`` of
                :meth:`reachable`), later ones only the faster spot checks (None: all full).
            twin_free: Collision test of finger-swapped twins, see :meth:`reachable`.
            robot: ``"panda"`` (the arm: IK and line plans) or ``"hand"`` (no check).

        Returns:
            ``(index, grasp, unreachable)``: the index of the first reachable candidate and the
            grasp to execute (it or its finger-swapped twin), or ``(None, None, ...)``; and the
            candidates found unreachable before it, in order.
        """
        if robot == "hand":
            first = next(iter(grasps), None)
            return (None, None, []) if first is None else (0, first, [])
        if robot != "panda":
            raise ValueError(f"unknown robot {robot!r}; valid: 'panda', 'hand'")
        full_limit = max_checks if max_full_checks is None else max_full_checks
        unreachable: list[Grasp] = []
        for i, g in enumerate(itertools.islice(grasps, max_checks)):  # lazily: a ranking may settle on demand
            full = full_limit is None or i < full_limit
            ok = self.reachable(g, q_now_rad, full=full, twin_free=twin_free)
            if ok is not None:
                return i, ok, unreachable
            unreachable.append(g)
        return None, None, unreachable
