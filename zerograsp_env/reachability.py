"""Can the executor carry out a grasp from the current arm configuration? (IK + line plans.)

Mirrors :class:`zerograsp_env.executor.GraspExecutor`: IK of the pre-grasp pose seeded with the
current joint configuration and of the hover pose above it, then the straight approach line to
the grasp and the vertical lift, for either of the two 180-degree-symmetric hand orientations (the fingers swapped). Policies use
it to pick the best grasp that the robot can actually reach; it reads only the robot's own
configuration (``robot_qpos``) and the executor's motion parameters, never simulator state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from zerograsp_env.executor import ExecutionConfig
from zerograsp_env.grasp import Grasp
from zerograsp_env.ik import IKConfig, PandaIK
from zerograsp_env.trajectory import CartesianPathError, plan_cartesian_line

from .grasp import FINGER_SWAP

__all__ = ["ReachabilityChecker"]


@dataclass
class ReachabilityChecker:
    """Plans (or spot-checks) the executor's motions for a grasp.

    Args:
        execution: The executor's motion parameters (pre-grasp distance, lift height, speeds).
        line_check_dt_s: Sample spacing of the line plans [s] (the executor plans at the physics
            step; a coarser spacing is much faster and rarely disagrees).
    """

    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    line_check_dt_s: float = 0.01

    def __post_init__(self) -> None:
        self.ik = PandaIK(IKConfig(num_seeds=0))

    def reachable(self, grasp: Grasp, q_now_rad: np.ndarray, full: bool = True) -> Grasp | None:
        """The grasp (or its finger-swapped twin) if the executor can plan it, else None.

        Args:
            grasp: Candidate grasp (world frame, TCP convention).
            q_now_rad: (7,) current arm joint angles [rad] (the IK seed).
            full: Plan the approach and lift lines in full with the executor's planner; else
                only solve IK locally at the middle and end poses of both lines (faster).
        """
        ex = self.execution
        q_now = np.asarray(q_now_rad, dtype=float).reshape(-1)[:7]
        twin = Grasp(grasp.position_world_m, grasp.rotation_world @ FINGER_SWAP, grasp.width_m, grasp.score)
        options = []
        for h in (grasp, twin):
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
