"""``oracle``: antipodal grasps on the TRUE object meshes (privileged simulator state).

The oracle reads the simulator's ground-truth meshes and poses through
``ZeroGraspPickEnv.privileged_objects()``, which no real robot has. It exists to measure the
execution stack (IK, trajectories, physics) alone: its failures are failures of execution,
not of perception.

Algorithm: sample surface points of every remaining object; cast a ray inwards along the
negated normal to find the opposite surface; keep antipodal pairs (both normals within the
friction cone of the closing line, width below the hand's opening); for each pair try
approach directions perpendicular to the closing line, preferring top-down ones; reject
grasps whose hand boxes hold points of any object or dip into the table
(:func:`zerograsp_env.hand.check_grasps`); rank by (top-down-ness, antipodality, closeness to
the centre of mass); return the best one the executor can plan
(:meth:`zerograsp_env.reachability.ReachabilityChecker.first_reachable`, with full line plans
of the approach and the lift for every candidate tried).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M, check_grasps
from zerograsp_env.policies import PolicyOutput
from zerograsp_env.reachability import ReachabilityChecker

__all__ = ["OracleConfig", "OraclePolicy"]


@dataclass(frozen=True)
class OracleConfig:
    """Oracle sampling parameters.

    Attributes:
        surface_samples: Surface points sampled per object for antipodal pairs.
        collision_points: Points sampled per object for the collision check.
        friction_coefficient: Antipodal test: both normals within atan(mu) of the closing line.
        max_width_m: Widest object span accepted [m] (the hand opens to ``MAX_OPENING_M``).
        width_margin_m: Opening beyond the measured span for the collision check [m].
        approach_angles: Approach directions tried per antipodal pair.
        max_candidates: Best-scored candidates kept for the collision check.
        backoffs_m: TCP offsets back along the approach tried for every pair [m].
        max_ik_checks: Candidates checked with IK and full line plans (best first) before
            giving up.
        line_check_dt_s: Sample spacing of those line plans [s] (as for the other policies:
            coarser than the executor's 2 ms step, much faster, rarely different).
    """

    surface_samples: int = 150
    collision_points: int = 1500
    friction_coefficient: float = 0.4
    max_width_m: float = 0.074
    width_margin_m: float = 0.012
    approach_angles: int = 7
    max_candidates: int = 400
    backoffs_m: tuple[float, ...] = (0.0, 0.006, 0.012)
    max_ik_checks: int = 15
    line_check_dt_s: float = 0.01


class OraclePolicy:
    """Privileged antipodal grasp sampler; see the module docstring.

    The one privileged policy: :meth:`act` takes the simulator's ground truth
    (``ZeroGraspPickEnv.privileged_objects()``) as an explicit argument.

    Args:
        config: Sampling parameters.
        seed: Seed of the sampling.
    """

    name = "oracle"
    privileged = True

    def __init__(self, config: OracleConfig = OracleConfig(), seed: int = 0):
        self.config = config
        self._reach = ReachabilityChecker(line_check_dt_s=config.line_check_dt_s)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """New episode: reseed the sampling (``seed`` None: 0)."""
        self._rng = np.random.default_rng(0 if seed is None else seed)

    def act(self, obs: dict, ground_truth: list) -> PolicyOutput:
        """Choose a grasp on the true meshes.

        Args:
            obs: The observation (only ``robot_qpos`` is read, as the IK seed).
            ground_truth: ``ZeroGraspPickEnv.privileged_objects()``: per remaining object its
                asset (true mesh) and ``T_world_object`` (4, 4).
        """
        cfg = self.config
        objects = ground_truth
        meshes = []
        for o in objects:
            m = trimesh.Trimesh(o.asset.vertices_m, o.asset.faces, process=False)
            m.apply_transform(o.T_world_object)
            meshes.append(m)
        scene_pts = np.concatenate(
            [trimesh.sample.sample_surface(m, cfg.collision_points, seed=int(self._rng.integers(1 << 31)))[0] for m in meshes]
        ) if meshes else np.zeros((0, 3))

        cand_pos, cand_rot, cand_w, cand_score = [], [], [], []
        for obj, mesh in zip(objects, meshes):
            p, r, w, s = self._object_candidates(mesh, obj.T_world_object[:3, 3])
            cand_pos += p
            cand_rot += r
            cand_w += w
            cand_score += s
        if not cand_pos:
            return PolicyOutput(None, points_world_m=scene_pts)
        P, R, W, S = np.array(cand_pos), np.array(cand_rot), np.array(cand_w), np.array(cand_score)
        order = np.argsort(-S, kind="stable")[: cfg.max_candidates]
        P, R, W, S = P[order], R[order], W[order], S[order]
        opening = np.minimum(W + cfg.width_margin_m, MAX_OPENING_M)
        coll = check_grasps(P, R, opening, scene_pts, min_points_between_fingers=1)
        rejected = [(Grasp(P[i], R[i], float(W[i]), float(S[i])), "collision") for i in np.nonzero(coll.collides)[0][:30]]
        free = np.nonzero(~coll.collides & ~coll.empty)[0]
        candidates = [Grasp(P[i], R[i], float(opening[i]), float(S[i])) for i in free]
        q_now = np.asarray(obs["robot_qpos"], dtype=float)[:7]
        def twin_free(g: Grasp) -> bool:  # the hand is not symmetric under the finger swap
            return not check_grasps(g.position_world_m[None], g.rotation_world[None], [g.width_m], scene_pts,
                                    min_points_between_fingers=1).collides[0]

        _, chosen, unreachable = self._reach.first_reachable(candidates, q_now, cfg.max_ik_checks, cfg.max_ik_checks,
                                                             twin_free=twin_free)
        rejected += [(g, "ik_unreachable") for g in unreachable]
        return PolicyOutput(chosen, candidates=candidates[:50], rejected=rejected, points_world_m=scene_pts)

    def _object_candidates(self, mesh: trimesh.Trimesh, com_world: np.ndarray):
        cfg = self.config
        pts, face_idx = trimesh.sample.sample_surface(mesh, cfg.surface_samples, seed=int(self._rng.integers(1 << 31)))
        normals = mesh.face_normals[face_idx]
        origins = pts - normals * 1e-4
        locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, -normals, multiple_hits=False)
        cos_cone = np.cos(np.arctan(cfg.friction_coefficient))
        out_p, out_r, out_w, out_s = [], [], [], []
        for loc, ri, ti in zip(locs, ray_idx, tri_idx):
            p = pts[ri]
            span = loc - p
            width = float(np.linalg.norm(span))
            if not 0.004 < width < cfg.max_width_m:
                continue
            y = span / width
            n1, n2 = normals[ri], mesh.face_normals[ti]
            antipodal = min(-n1 @ y, n2 @ y)
            if antipodal < cos_cone:
                continue
            center = 0.5 * (p + loc)
            # approaches perpendicular to y; the most top-down one first
            down = np.array([0.0, 0.0, -1.0])
            a0 = down - (down @ y) * y
            if np.linalg.norm(a0) < 1e-3:
                continue  # closing line vertical: no top-down approach
            a0 /= np.linalg.norm(a0)
            b0 = np.cross(y, a0)
            for k in range(cfg.approach_angles):
                ang = (k - cfg.approach_angles // 2) * (np.pi / cfg.approach_angles) * 0.9
                x = np.cos(ang) * a0 + np.sin(ang) * b0
                if x[2] > -0.2:  # approach must point downwards
                    continue
                topdown = -x[2]
                centred = np.exp(-np.linalg.norm(center - com_world) / 0.03)
                score = topdown + 0.5 * antipodal + 1.0 * centred
                # the same grasp turned 180 deg about the approach may suit the wrist better;
                # backing off along the approach clears the table for flat objects
                for yy in (y, -y):
                    for back in cfg.backoffs_m:
                        out_p.append(center - back * x)
                        out_r.append(np.column_stack([x, yy, np.cross(x, yy)]))
                        out_w.append(width)
                        out_s.append(score - 10.0 * back)
        return out_p, out_r, out_w, out_s
