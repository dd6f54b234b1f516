"""Executed grasp labels: candidate grasps tried with the free-floating hand, positives and negatives.

As VGN and GIGA label their data, every label here is the outcome of a simulated grasp, not of
a geometric test. Per object (all stored arrays in the OBJECT frame, origin at the centre of
mass, metres):

1. Rest poses (:func:`rest_poses`): the object alone in the cell
   (:class:`~zerograsp_env.hand_execution.FloatingHandSimulation`, table top at z = 0) is
   dropped ``rest_poses`` times from uniformly random orientations and settles; each rest state
   is kept for the tries.
2. Candidates (:func:`sample_candidates`), world frame, around dense surface points whose
   normal does not face the table, two samplers mixed ``antipodal_fraction`` : rest:

   * ``antipodal``: the closing axis is the inward normal tilted by up to
     ``antipodal_tilt_deg``; a ray along it finds the opposite wall (span <= 0.07 m); the
     approach is uniform about the closing axis; the TCP sits at the contacts' midpoint, moved
     by ``antipodal_offset_range_m`` along the approach (+ = deeper);
   * ``normal`` (VGN's sampler): the approach is the inward normal tilted by up to
     ``normal_tilt_deg``, the in-plane angle uniform, the TCP ``normal_depth_range_m`` past the
     surface point along the approach.

   Candidates whose hand (the box model of :mod:`zerograsp_env.hand`) would cut the table are
   dropped before execution: they could only fail, and the scene labels re-test every grasp
   against the table and the other objects anyway.
3. Execution (:func:`execute_object_trials`): each candidate is tried with
   :class:`~zerograsp_env.hand_execution.FloatingHandExecutor` from the rest state (restored
   before every try), with the labelling rules of ``hand``: any contact on the approach is a
   ``collision`` (VGN's data generation), then close (70 N), retreat 10 cm, shake, check.
   Outcomes: :data:`OUTCOMES`.
4. Features of every try (also failures): the contacts found by rays along the closing axis
   through the TCP, the analytic quality ``min(n_L . y, n_R . y)`` and the smallest friction
   coefficient at which the grasp is force-closure (kept as features, not as the label); the
   GraspNet grasp point ``t`` = where the TCP's approach line enters the surface (fallback: the
   sampled point), ``depth`` = fingertips past ``t``; the anchor = the nearest dense surface
   point to ``t``. The commanded opening is ``min(span + open_margin_m, 0.08)`` when both
   contacts are found, else 0.08 m; :class:`GraspSet` widths are ``opening - 0.01`` so that
   :meth:`GraspSet.openings_m` gives back the executed opening.

Everything is deterministic given the seed (the simulation is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from zerograsp_env.errors import PhysicsError, ZeroGraspError
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M, PAD_HALF_LENGTH_M, check_grasps
from zerograsp_env.hand_execution import FloatingHandConfig, FloatingHandExecutor, FloatingHandSimulation
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.scene import CellLayout

from .object_labels import GraspSet

__all__ = [
    "KINDS",
    "OUTCOMES",
    "ExecutedLabelConfig",
    "ObjectTrials",
    "execute_object_trials",
    "grasp_features",
    "rest_poses",
    "sample_candidates",
]

#: Outcome codes of a try (index = stored int8 code); only "success" is a positive.
OUTCOMES = ("success", "collision", "empty_grasp", "slipped")
#: Candidate samplers (index = stored int8 code).
KINDS = ("antipodal", "normal")
#: The GraspSet width is the opening minus this (its ``openings_m`` default margin).
_WIDTH_MARGIN_M = 0.01
_MAX_SPAN_M = 0.07
_RAY_REACH_M = 0.06


def _labelling_hand() -> FloatingHandConfig:
    return FloatingHandConfig(allow_contact=False, shake_angle_deg=45.0, shake_swings=2)


@dataclass(frozen=True)
class ExecutedLabelConfig:
    """How candidate grasps of one object are sampled and executed (metres, degrees, seconds).

    Attributes:
        rest_poses: Random drops onto the table per object; one rest state each.
        candidates_per_pose: Executed candidates per rest pose.
        antipodal_fraction: Share of candidates from the antipodal sampler (rest: normal).
        antipodal_tilt_deg: Largest tilt of the closing axis from the inward normal.
        antipodal_offset_range_m: (min, max) TCP offset from the contacts' midpoint along the
            approach (+ = deeper).
        normal_tilt_deg: Largest tilt of the approach from the inward normal.
        normal_depth_range_m: (min, max) TCP distance past the surface point along the approach.
        open_margin_m: Commanded opening = contact span + this (at most 0.08 m).
        drop_height_m: Gap between the table and the object's bounding sphere at the drop.
        settle_timeout_s: Longest settling time of a drop.
        max_sampling_rounds: Rounds of rejection sampling per pose before giving up.
        friction_coefficients: Friction coefficients of the force-closure feature.
        hand: The floating hand's protocol (default: approach contacts fail, 45 deg shake).
    """

    rest_poses: int = 2
    candidates_per_pose: int = 32
    antipodal_fraction: float = 0.75
    antipodal_tilt_deg: float = 10.0
    antipodal_offset_range_m: tuple[float, float] = (-0.015, 0.015)
    normal_tilt_deg: float = 20.0
    normal_depth_range_m: tuple[float, float] = (-0.01, 0.03)
    open_margin_m: float = 0.03
    drop_height_m: float = 0.03
    settle_timeout_s: float = 3.0
    max_sampling_rounds: int = 30
    friction_coefficients: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    hand: FloatingHandConfig = field(default_factory=_labelling_hand)

    def __post_init__(self) -> None:
        if self.rest_poses < 1 or self.candidates_per_pose < 1:
            raise ZeroGraspError(
                f"rest_poses and candidates_per_pose must be >= 1, got {self.rest_poses}, {self.candidates_per_pose}"
            )
        if not 0.0 <= self.antipodal_fraction <= 1.0:
            raise ZeroGraspError(f"antipodal_fraction must lie in [0, 1], got {self.antipodal_fraction}")
        for name in ("antipodal_offset_range_m", "normal_depth_range_m"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ZeroGraspError(f"{name} must be (min, max) with min <= max, got {(lo, hi)}")


@dataclass
class ObjectTrials:
    """The executed tries of one object (object frame).

    Attributes:
        grasps: The tried grasps; ``physics_ok`` = 1 success, 0 failure (never -1).
        outcome: (G,) int8 index into :data:`OUTCOMES`.
        kind: (G,) int8 index into :data:`KINDS`.
        pose_index: (G,) int16 rest pose the try started from.
        closed_width_m: (G,) finger opening at the success check [m] (0 where it failed early).
        rest_poses: (P, 4, 4) ``T_world_object`` of the rest poses (table top at z = 0).
    """

    grasps: GraspSet
    outcome: np.ndarray
    kind: np.ndarray
    pose_index: np.ndarray
    closed_width_m: np.ndarray
    rest_poses: np.ndarray

    @property
    def success_fraction(self) -> float:
        """Fraction of tries that succeeded (nan without tries)."""
        return float(np.mean(self.outcome == 0)) if len(self.outcome) else math.nan


def rest_poses(sim: FloatingHandSimulation, count: int, rng: np.random.Generator,
               config: ExecutedLabelConfig = ExecutedLabelConfig()) -> list[np.ndarray]:
    """Drop object 0 of ``sim`` ``count`` times onto the pick area's centre; the rest states.

    Returns:
        ``count`` full physics states (:meth:`~zerograsp_env.simulation.SimulationBase.get_state`)
        with the object at rest and the hand parked.
    """
    asset = sim.objects[0]
    radius = float(np.max(np.linalg.norm(asset.vertices_m, axis=1)))
    centre = np.asarray(sim.layout.pick_center_m, dtype=float)
    states = []
    for _ in range(count):
        quat_xyzw = Rotation.random(random_state=rng).as_quat()
        sim.park_hand()
        sim.set_object_pose(0, np.array([centre[0], centre[1], radius + config.drop_height_m]), np.roll(quat_xyzw, 1))
        sim.step(50)  # let it start falling: at_rest() holds for a body released at zero speed
        sim.settle([0], config.settle_timeout_s)
        states.append(sim.get_state())
    return states


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _random_perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) random unit vectors perpendicular to the unit rows of ``v`` (N, 3)."""
    t = rng.normal(size=v.shape)
    return _unit(t - np.sum(t * v, axis=1, keepdims=True) * v)


def _tilted(v: np.ndarray, max_rad: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) the unit rows of ``v`` tilted by a uniform angle in [0, max_rad] in a random direction."""
    angle = rng.uniform(0.0, max_rad, size=(len(v), 1))
    return np.cos(angle) * v + np.sin(angle) * _random_perpendicular(v, rng)


def _first_hits(mesh, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit of each ray: (N,) hit mask, (N, 3) points (nan where none), (N, 3) face normals."""
    n = len(origins)
    hit = np.zeros(n, dtype=bool)
    points = np.full((n, 3), np.nan)
    normals = np.full((n, 3), np.nan)
    if n == 0:
        return hit, points, normals
    loc, ray, tri = mesh.ray.intersects_location(origins, directions, multiple_hits=False)
    if len(ray):
        hit[ray] = True
        points[ray] = loc
        normals[ray] = mesh.face_normals[tri]
    return hit, points, normals


def grasp_features(mesh, tcp_m: np.ndarray, rotations: np.ndarray, friction_coefficients=(0.2, 0.4, 0.6, 0.8, 1.0, 1.2)) -> dict:
    """Analytic features of G grasps on one mesh (all in the mesh's frame).

    Args:
        mesh: ``trimesh.Trimesh`` of the object, in the same frame as the grasps.
        tcp_m: (G, 3) TCP positions [m].
        rotations: (G, 3, 3) gripper frames (columns approach x, closing y, z).
        friction_coefficients: Coefficients of the force-closure test.

    Returns:
        ``span_m`` (G,) distance between the contacts (nan if a ray misses), ``quality`` (G,)
        ``min(n_L . y, n_R . y)`` clipped to [0, 1] with inward ``n_L`` at the -y contact and
        outward ``n_R`` at the +y contact (0 if a ray misses), ``min_friction`` (G,) (inf if
        none passes), ``entry_m`` (G, 3) where the approach line through the TCP enters the
        surface (nan if it misses).
    """
    tcp = np.asarray(tcp_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    x, y = R[:, :, 0], R[:, :, 1]
    hit_l, p_l, n_l = _first_hits(mesh, tcp - _RAY_REACH_M * y, y)  # the -y contact, seen from outside
    hit_r, p_r, n_r = _first_hits(mesh, tcp + _RAY_REACH_M * y, -y)
    both = hit_l & hit_r
    span = np.where(both, np.linalg.norm(p_r - p_l, axis=1), np.nan)
    with np.errstate(invalid="ignore"):
        q = np.minimum(np.sum(-n_l * y, axis=1), np.sum(n_r * y, axis=1))
    quality = np.where(both, np.clip(np.nan_to_num(q), 0.0, 1.0), 0.0)
    mus = np.sort(np.asarray(friction_coefficients, dtype=float))
    passes = quality[:, None] >= np.cos(np.arctan(mus))[None, :]
    min_friction = np.where(passes.any(1), mus[np.argmax(passes, axis=1)], np.inf)
    _, entry, _ = _first_hits(mesh, tcp - 0.15 * x, x)
    return {"span_m": span, "quality": quality, "min_friction": min_friction, "entry_m": entry}


def sample_candidates(
    mesh_world, points_world_m: np.ndarray, normals_world: np.ndarray, count: int,
    rng: np.random.Generator, config: ExecutedLabelConfig = ExecutedLabelConfig(), table_height_m: float = 0.0,
) -> dict:
    """``count`` table-clear candidate grasps around surface points (world frame).

    Args:
        mesh_world: ``trimesh.Trimesh`` of the object at rest (world frame).
        points_world_m: (N, 3) dense surface points [m]; normals_world (N, 3) outward.
        count: Candidates wanted (fewer if rejection sampling runs out of rounds).
        rng: Random source.
        config: Sampler settings.
        table_height_m: Table plane z [m].

    Returns:
        ``tcp_m`` (G, 3), ``rotations`` (G, 3, 3), ``opening_m`` (G,), ``point`` (G,) index of
        the sampled surface point, ``kind`` (G,) int8 (:data:`KINDS`), their
        :func:`grasp_features` ``quality``, ``min_friction`` and ``entry_m``, ``sampled`` (how many
        were drawn in all).
    """
    pts, nrm = np.asarray(points_world_m, float), _unit(np.asarray(normals_world, float))
    usable = np.nonzero(nrm[:, 2] > -0.5)[0]  # not the underside, which rests on the table
    out = {k: [] for k in ("tcp_m", "rotations", "opening_m", "point", "kind", "quality", "min_friction", "entry_m")}
    n_have, drawn = 0, 0
    n_anti_target = int(round(count * config.antipodal_fraction))
    n_anti = 0
    for _ in range(config.max_sampling_rounds):
        if n_have >= count or len(usable) == 0:
            break
        m = 4 * (count - n_have) + 8
        idx = usable[rng.integers(len(usable), size=m)]
        p, n = pts[idx], nrm[idx]
        anti = rng.random(m) < (config.antipodal_fraction if n_anti < n_anti_target else 0.0)
        if n_have - n_anti >= count - n_anti_target:
            anti[:] = True
        drawn += m
        # antipodal: closing along the (tilted) inward normal, opposite wall by a ray
        y_a = _tilted(-n, math.radians(config.antipodal_tilt_deg), rng)
        hit, q, _ = _first_hits(mesh_world, p + 1e-4 * y_a, y_a)
        span = np.linalg.norm(np.nan_to_num(q) - p, axis=1)
        ok_a = hit & (span > 0.002) & (span <= _MAX_SPAN_M)
        x_a = _random_perpendicular(y_a, rng)
        tcp_a = 0.5 * (p + np.nan_to_num(q)) + rng.uniform(*config.antipodal_offset_range_m, size=(m, 1)) * x_a
        # normal: approach along the (tilted) inward normal, in-plane angle uniform
        x_n = _tilted(-n, math.radians(config.normal_tilt_deg), rng)
        y_n = _random_perpendicular(x_n, rng)
        tcp_n = p + rng.uniform(*config.normal_depth_range_m, size=(m, 1)) * x_n
        x = np.where(anti[:, None], x_a, x_n)
        y = np.where(anti[:, None], y_a, y_n)
        R = np.stack([x, y, np.cross(x, y)], axis=2)
        tcp = np.where(anti[:, None], tcp_a, tcp_n)
        feats = grasp_features(mesh_world, tcp, R, config.friction_coefficients)
        opening = np.where(np.isfinite(feats["span_m"]),
                           np.minimum(np.nan_to_num(feats["span_m"]) + config.open_margin_m, MAX_OPENING_M), MAX_OPENING_M)
        keep = np.where(anti, ok_a, True)
        keep &= ~check_grasps(tcp, R, opening, np.zeros((0, 3)), table_height_m=table_height_m).collides
        for i in np.nonzero(keep)[0]:
            if n_have >= count:
                break
            if anti[i] and n_anti >= n_anti_target:
                continue
            if not anti[i] and n_have - n_anti >= count - n_anti_target:
                continue
            out["tcp_m"].append(tcp[i])
            out["rotations"].append(R[i])
            out["opening_m"].append(opening[i])
            out["point"].append(idx[i])
            out["kind"].append(0 if anti[i] else 1)
            for key in ("quality", "min_friction", "entry_m"):
                out[key].append(feats[key][i])
            n_have += 1
            n_anti += int(anti[i])
    return {
        "tcp_m": np.array(out["tcp_m"]).reshape(-1, 3),
        "rotations": np.array(out["rotations"]).reshape(-1, 3, 3),
        "opening_m": np.array(out["opening_m"], dtype=float),
        "point": np.array(out["point"], dtype=np.int64),
        "kind": np.array(out["kind"], dtype=np.int8),
        "quality": np.array(out["quality"], dtype=float),
        "min_friction": np.array(out["min_friction"], dtype=float),
        "entry_m": np.array(out["entry_m"], dtype=float).reshape(-1, 3),
        "sampled": drawn,
    }


def execute_object_trials(
    asset: ObjectAsset,
    points_m: np.ndarray,
    normals: np.ndarray,
    rng: np.random.Generator,
    config: ExecutedLabelConfig = ExecutedLabelConfig(),
    layout: CellLayout = CellLayout(),
) -> ObjectTrials:
    """Sample and execute candidate grasps of one object in its rest poses (module docstring).

    Args:
        asset: The object.
        points_m: (N, 3) dense surface points in the object frame [m] (the anchors).
        normals: (N, 3) their outward normals.
        rng: Random source (rest poses, candidates).
        config: Sampling and execution settings.
        layout: The cell (table top at z = 0).

    Returns:
        The tries, in the object frame.
    """
    points = np.asarray(points_m, dtype=float)
    normals = _unit(np.asarray(normals, dtype=float))
    tree = cKDTree(points)
    sim = FloatingHandSimulation([asset], layout)
    executor = FloatingHandExecutor(config.hand)
    states = rest_poses(sim, config.rest_poses, rng, config)
    rows = {k: [] for k in ("centers", "rotations", "widths", "depths", "quality", "min_friction", "point",
                            "outcome", "kind", "pose", "closed")}
    poses = []
    for k, state in enumerate(states):
        sim.set_state(state)
        T = sim.object_pose(0)
        poses.append(T)
        mesh_world = asset.trimesh().copy()
        mesh_world.apply_transform(T)
        pw, nw = points @ T[:3, :3].T + T[:3, 3], normals @ T[:3, :3].T
        cand = sample_candidates(mesh_world, pw, nw, config.candidates_per_pose, rng, config)
        if len(cand["tcp_m"]) == 0:
            continue
        x = cand["rotations"][:, :, 0]
        entry = cand["entry_m"]
        # the grasp point t: the approach line's entry into the surface if it lies within the
        # fingers' reach of the TCP, else the sampled point moved onto the TCP's approach line
        reach = np.sum((cand["tcp_m"] - np.nan_to_num(entry)) * x, axis=1)
        use_entry = np.isfinite(entry[:, 0]) & (reach > -PAD_HALF_LENGTH_M) & (reach < 0.06)
        p = pw[cand["point"]]
        on_line = cand["tcp_m"] + np.sum((p - cand["tcp_m"]) * x, axis=1, keepdims=True) * x
        t_world = np.where(use_entry[:, None], np.nan_to_num(entry), on_line)
        depth = np.sum((cand["tcp_m"] - t_world) * x, axis=1) + PAD_HALF_LENGTH_M
        for i in range(len(cand["tcp_m"])):
            sim.set_state(state)
            grasp = Grasp(cand["tcp_m"][i], cand["rotations"][i], float(cand["opening_m"][i]))
            try:
                res = executor.execute(sim, grasp)
                outcome = 0 if res.success else OUTCOMES.index(res.failure_reason)
                closed = res.opening_m if res.success else 0.0
            except PhysicsError:
                outcome, closed = OUTCOMES.index("collision"), 0.0
            rows["outcome"].append(outcome)
            rows["closed"].append(closed)
        R_obj = T[:3, :3].T @ cand["rotations"]
        t_obj = (t_world - T[:3, 3]) @ T[:3, :3]
        rows["centers"].append(t_obj)
        rows["rotations"].append(R_obj)
        rows["widths"].append(cand["opening_m"] - _WIDTH_MARGIN_M)
        rows["depths"].append(depth)
        rows["quality"].append(cand["quality"])
        rows["min_friction"].append(cand["min_friction"])
        rows["point"].append(tree.query(t_obj)[1])
        rows["kind"].append(cand["kind"])
        rows["pose"].append(np.full(len(depth), k, dtype=np.int16))
    if not rows["centers"]:
        grasps = GraspSet.empty()
        empty_i8 = np.zeros(0, np.int8)
        return ObjectTrials(grasps, empty_i8, empty_i8.copy(), np.zeros(0, np.int16), np.zeros(0), np.stack(poses))
    outcome = np.array(rows["outcome"], dtype=np.int8)
    grasps = GraspSet(
        np.concatenate(rows["centers"]), np.concatenate(rows["rotations"]), np.concatenate(rows["widths"]),
        np.concatenate(rows["depths"]), np.concatenate(rows["quality"]), np.concatenate(rows["min_friction"]),
        np.concatenate(rows["point"]).astype(np.int64), (outcome == 0).astype(np.int8),
    )
    return ObjectTrials(grasps, outcome, np.concatenate(rows["kind"]), np.concatenate(rows["pose"]),
                        np.array(rows["closed"], dtype=float), np.stack(poses))
