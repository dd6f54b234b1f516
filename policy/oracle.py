"""``oracle``: antipodal grasps on the TRUE object meshes (privileged simulator state).

The oracle reads the simulator's ground-truth meshes and poses through
``ZeroGraspPickEnv.privileged_objects()``, which no real robot has. It exists to measure the
execution stack (IK, trajectories, physics) alone: its failures are failures of execution,
not of perception.

Algorithm: sample surface points of every remaining object; cast a ray inwards along the
negated normal to find the opposite surface; keep antipodal pairs (both normals within the
friction cone of the closing line, width below the hand's opening); for each pair try
approach directions perpendicular to the closing line, preferring top-down ones, and TCP
depths measured from where the hand meets the object (so tall objects are grasped near their
top instead of at their centre, where the hand does not fit); reject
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

#: Half the width of a finger pad across the closing line [m] (the pads are 18.5 x 15.2 mm):
#: the slab the fingers sweep on the approach.
_PAD_HALF_WIDTH_M = 0.01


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
        max_candidates_per_object: Best-scored candidates per object (of those clear of the
            table) kept for the collision check with every object.
        grasp_depths_m: How deep the TCP goes past the object's entry surface along the
            approach, tried for every pair and approach [m]: the TCP sits ``depth`` past the
            point where the hand meets the object (its farthest extent against the approach
            from the pair's centre), or at the pair's centre when that is shallower. A pair
            halfway up a tall box is thus grasped near its top, where the hand fits.
        max_ik_checks: Candidates checked with IK and full line plans (best first) before
            giving up.
    """

    surface_samples: int = 150
    collision_points: int = 1500
    friction_coefficient: float = 0.4
    max_width_m: float = 0.074
    width_margin_m: float = 0.012
    approach_angles: int = 7
    max_candidates_per_object: int = 150
    grasp_depths_m: tuple[float, ...] = (0.006, 0.012, 0.022, 0.032)
    max_ik_checks: int = 15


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
        self._reach = ReachabilityChecker()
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

        parts = []
        no_points = np.zeros((0, 3))
        for obj, mesh in zip(objects, meshes):
            p, r, w, s = (np.array(v) for v in self._object_candidates(mesh, obj.T_world_object[:3, 3]))
            if len(p) == 0:
                continue
            # the table alone first (cheap), then this object's best ones
            table_free = ~check_grasps(p, r, np.minimum(w + cfg.width_margin_m, MAX_OPENING_M), no_points,
                                       min_points_between_fingers=0).collides
            keep = np.nonzero(table_free)[0]
            keep = keep[np.argsort(-s[keep], kind="stable")[: cfg.max_candidates_per_object]]
            parts.append((p[keep], r[keep], w[keep], s[keep]))
        if not parts:
            return PolicyOutput(None, points_world_m=scene_pts)
        P, R, W, S = (np.concatenate(v) for v in zip(*parts))
        order = np.argsort(-S, kind="stable")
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
                                                             twin_free=twin_free, robot=obs.get("robot", "panda"))
        rejected += [(g, "ik_unreachable") for g in unreachable]
        return PolicyOutput(chosen, candidates=candidates[:50], rejected=rejected, points_world_m=scene_pts)

    def _object_candidates(self, mesh: trimesh.Trimesh, com_world: np.ndarray):
        cfg = self.config
        pts, face_idx = trimesh.sample.sample_surface(mesh, cfg.surface_samples, seed=int(self._rng.integers(1 << 31)))
        normals = mesh.face_normals[face_idx]
        origins = pts - normals * 1e-4
        locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, -normals, multiple_hits=False)
        cos_cone = np.cos(np.arctan(cfg.friction_coefficient))
        vertices = np.asarray(mesh.vertices)
        empty = ([], [], [], [])
        if len(locs) == 0:
            return empty
        p = pts[ray_idx]
        span = locs - p
        width = np.linalg.norm(span, axis=1)
        keep = (width > 0.004) & (width < cfg.max_width_m)
        y = span / np.maximum(width, 1e-12)[:, None]
        antipodal = np.minimum(-np.einsum("ij,ij->i", normals[ray_idx], y),
                               np.einsum("ij,ij->i", mesh.face_normals[tri_idx], y))
        keep &= antipodal >= cos_cone
        # approaches perpendicular to y; the most top-down one first
        down = np.array([0.0, 0.0, -1.0])
        a0 = down + y[:, 2:3] * y  # down minus its component along y (down . y = -y_z)
        norm_a0 = np.linalg.norm(a0, axis=1)
        keep &= norm_a0 >= 1e-3  # closing line vertical: no top-down approach
        if not np.any(keep):
            return empty
        y, width, antipodal = y[keep], width[keep], antipodal[keep]
        center = 0.5 * (p[keep] + locs[keep])
        a0 = a0[keep] / norm_a0[keep][:, None]
        b0 = np.cross(y, a0)
        k = np.arange(cfg.approach_angles)
        ang = (k - cfg.approach_angles // 2) * (np.pi / cfg.approach_angles) * 0.9
        # (pairs, angles, 3) approach directions
        x = np.cos(ang)[None, :, None] * a0[:, None, :] + np.sin(ang)[None, :, None] * b0[:, None, :]
        pair, angle = np.nonzero(x[:, :, 2] <= -0.2)  # the approach must point downwards
        x = x[pair, angle]
        y, width, antipodal, center = y[pair], width[pair], antipodal[pair], center[pair]
        topdown = -x[:, 2]
        off = com_world - center
        lateral = np.linalg.norm(off - np.einsum("ij,ij->i", off, x)[:, None] * x, axis=1)  # off the approach line
        score = topdown + 0.5 * antipodal + 1.0 * np.exp(-lateral / 0.03)
        # Where the fingers meet the object: its farthest extent against the approach from the
        # centre, among the vertices in the fingers' path (the slab between and under the pads).
        d = vertices[None, :, :] - center[:, None, :]  # (C, V, 3)
        z = np.cross(x, y)
        in_path = ((np.abs(np.einsum("cvk,ck->cv", d, y)) <= 0.5 * width[:, None] + _PAD_HALF_WIDTH_M)
                   & (np.abs(np.einsum("cvk,ck->cv", d, z)) <= _PAD_HALF_WIDTH_M))
        entry = np.max(np.where(in_path, np.einsum("cvk,ck->cv", d, -x), 0.0), axis=1)
        out_p, out_r, out_w, out_s = [], [], [], []
        # the same grasp turned 180 deg about the approach may suit the wrist better
        for sign in (1.0, -1.0):
            yy = sign * y
            R = np.stack([x, yy, np.cross(x, yy)], axis=2)  # columns x, y, z
            for depth in cfg.grasp_depths_m:
                shift = np.maximum(0.0, entry - depth)
                out_p += list(center - shift[:, None] * x)
                out_r += list(R)
                out_w += list(width)
                out_s += list(score + 3.0 * np.minimum(depth, entry))  # deeper holds better
        return out_p, out_r, out_w, out_s
