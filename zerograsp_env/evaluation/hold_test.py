"""Hold test: does a grasped object stay put in the simulated hand? (``python -m
zerograsp_env.evaluation.hold_test``)

Isolates the physics of holding from the policy. One object lies alone on the table of the arm
cell (:class:`~zerograsp_env.simulation.CellSimulation`, upright in its file frame, settled).
A grasp is computed from the TRUE mesh (privileged): top-down, closing across the narrower
horizontal side of the object's minimum-area footprint rectangle, pads centred on those two
faces, the TCP ``grasp_depth_m`` below the object's top. The arm executes it with the
executor's own planner and closing (:class:`~zerograsp_env.executor.GraspExecutor`), then:

1. ``lift``: 0.2 m straight up, then 0.2 s still (the executor's lift);
2. ``carry``: a joint motion to above the drop bin at the lift height, at the planner's
   velocity / acceleration / jerk limits (50 % / 30 % of the Panda's datasheet);
3. ``shake``: joints 1 and 7 swung +-0.5 rad, joints 5 and 6 tilted +-0.4 rad, at the same
   limits (``shake_cycles`` times);
4. ``hold``: 0.5 s still.

Measured (sampled every 10 ms): the object pose relative to the TCP (slide = translation of
the object's centre of mass in the TCP frame since the end of the squeeze [mm], rotation
[deg]), the number of contacts of each pad with the object, the pad's normal force [N] and its
friction use (tangential / (mu x normal) resultant of its contacts; 1 = at the Coulomb limit).
An object that touches both pads at the end, and never lost a pad for 50 ms or more, is
``held``.

Variants (``--variants``, see :data:`VARIANTS`) change one simulation setting on the compiled
model (or, for the hull variants, the object's collision geometry): hull resolution, pad size,
contact dimension, friction, solref, cone, impratio, noslip iterations, timestep, object mass.
A grasp that is impossible for the hand (narrow side above 0.08 m - 2 mm) is reported as
``too_wide`` and not executed. ``--closing-angle-deg`` with ``--corner-chord-m`` turns the grasp
into a corner-cutting one (pads on two adjacent faces, as the policies' slipped grasps): by
Coulomb's law it can only hold while both pad contacts see the grasp line within the friction
cone, i.e. while max(angle, 90 deg - angle) < atan(mu) = 50.2 deg for the pads' mu = 1.2.

Units: metres, kilograms, seconds, newtons in the API; the printed table and JSON use mm, deg
and N as named in the keys.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import PhysicsError, ZeroGraspError
from zerograsp_env.executor import ExecutionConfig, ExecutionResult, GraspExecutor
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import MAX_OPENING_M
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.scene import CellLayout
from zerograsp_env.simulation import CellSimulation
from zerograsp_env.trajectory import CartesianPathError, plan_joint_motion

__all__ = [
    "HoldTestConfig",
    "HoldVariant",
    "HoldResult",
    "VARIANTS",
    "apply_variant",
    "hold_test",
    "narrow_side_grasp",
    "run_hold_tests",
]

_PADS = ("panda_leftfinger_pad", "panda_rightfinger_pad")


@dataclass(frozen=True)
class HoldVariant:
    """One simulation setting of the hold test (None = leave the model's value).

    Attributes:
        name: Label in the table.
        hulls: Object collision geometry: ``asset`` (as loaded: the URDF's collision mesh or
            CoACD), ``hull`` (one convex hull of the true surface, all its vertices) or
            ``obb`` (the 8-corner minimum-volume oriented box of the true surface).
        pad_scale: Factor on the pad's two face half-sizes (its thickness kept).
        pad_condim: condim of the pads (they have priority, so it is the contacts' condim).
        pad_friction: (sliding, torsional [m], rolling [m]) friction of the pads.
        pad_solref: (timeconst [s], dampratio) of the pads.
        pad_solimp: (dmin, dmax, width [m], midpoint, power) of the pads.
        cone: ``elliptic`` or ``pyramidal``.
        impratio: Ratio of frictional to normal constraint impedance.
        noslip_iterations: Noslip solver iterations (0 = off).
        timestep_s: Physics timestep [s].
        mass_scale: Factor on the object's mass and inertia.
        multiccd: Multiple contact points for flat convex-convex contacts (MuJoCo >= 3.2
            enables it by default).
    """

    name: str = "current"
    hulls: str = "asset"
    pad_scale: float = 1.0
    pad_condim: int | None = None
    pad_friction: tuple[float, float, float] | None = None
    pad_solref: tuple[float, float] | None = None
    pad_solimp: tuple[float, float, float, float, float] | None = None
    cone: str | None = None
    impratio: float | None = None
    noslip_iterations: int | None = None
    timestep_s: float | None = None
    mass_scale: float = 1.0
    multiccd: bool | None = None


#: The named variants of ``--variants`` (``current`` = the model as built).
VARIANTS: dict[str, HoldVariant] = {
    v.name: v
    for v in (
        HoldVariant(),
        HoldVariant(name="hull", hulls="hull"),
        HoldVariant(name="obb", hulls="obb"),
        HoldVariant(name="pad_x0.5", pad_scale=0.5),
        HoldVariant(name="pad_x1.5", pad_scale=1.5),
        HoldVariant(name="condim4", pad_condim=4),
        HoldVariant(name="condim3", pad_condim=3),
        HoldVariant(name="torsion0.02", pad_friction=(1.2, 0.02, 0.0001)),
        HoldVariant(name="mu0.6", pad_friction=(0.6, 0.005, 0.0001)),
        HoldVariant(name="solref0.02", pad_solref=(0.02, 1.0)),
        HoldVariant(name="solimp_hard", pad_solimp=(0.99, 0.999, 0.0005, 0.5, 2.0)),
        HoldVariant(name="pyramidal", cone="pyramidal"),
        HoldVariant(name="impratio1", impratio=1.0),
        HoldVariant(name="impratio100", impratio=100.0),
        HoldVariant(name="noslip10", noslip_iterations=10),
        HoldVariant(name="dt1ms", timestep_s=0.001),
        HoldVariant(name="no_multiccd", multiccd=False),
        HoldVariant(name="mass_x0.25", mass_scale=0.25),
        HoldVariant(name="mass_x3", mass_scale=3.0),
    )
}


@dataclass(frozen=True)
class HoldTestConfig:
    """Which objects, which variants, and the grasp of the hold test.

    Attributes:
        object_dir: Folder of URDF or mesh files (metric).
        objects: Object names (file stems) to test; empty = every object of the folder.
        variants: Names of :data:`VARIANTS` to run, or ``all``.
        grasp_depth_m: TCP (pad centre) distance below the object's top [m], at most half the
            object's height.
        shake_cycles: Swings of the shake phase.
        object_scale: Uniform scale of the objects (1 = as in the file; mass kept).
        closing_angle_deg: Closing direction turned this far (about the vertical) from the
            footprint's narrow axis [deg]; 0 = pads centred on the two narrow-side faces.
        corner_chord_m: With a closing angle: the grasp line is shifted from the footprint
            centre towards a corner until its chord through the footprint is this long [m],
            so the pads land on two ADJACENT faces (a corner-cutting grasp, as the policies'
            slipped ones); None keeps the line through the centre.
    """

    object_dir: str = ""
    objects: tuple[str, ...] = ()
    variants: tuple[str, ...] = ("current",)
    grasp_depth_m: float = 0.03
    shake_cycles: int = 2
    object_scale: float = 1.0
    closing_angle_deg: float = 0.0
    corner_chord_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))
        object.__setattr__(self, "variants", tuple(self.variants))
        unknown = [v for v in self.variants if v != "all" and v not in VARIANTS]
        if unknown:
            raise ZeroGraspError(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}, all")
        if not self.grasp_depth_m > 0.0 or self.shake_cycles < 0 or not self.object_scale > 0.0:
            raise ZeroGraspError("grasp_depth_m and object_scale must be > 0, shake_cycles >= 0")


@dataclass
class HoldResult:
    """Outcome of one hold test (lengths in mm, angles in deg, forces in N).

    Attributes:
        object: Object name.
        variant: Variant name.
        status: ``held`` (touches both pads at the end and never lost a pad for 50 ms or
            more), ``dropped`` (it did), ``empty``
            (nothing between the pads after closing), ``too_wide``, ``unreachable`` or
            ``physics_error``.
        mass_kg: Object mass [kg] as simulated.
        width_mm: Length of the grasp line inside the footprint [mm] (the narrow side for
            a face-centred grasp).
        dropped_in: Phase in which a pad first lost the object for 50 ms (None if held).
        slide_mm: Final slide of the object in the TCP frame since the squeeze [mm]
            (per phase end: ``phase_slide_mm``).
        max_slide_mm: Largest slide seen while both pads touched [mm].
        max_rotation_deg: Largest in-hand rotation while both pads touched [deg].
        phase_slide_mm: {phase: slide at its end [mm]}.
        slide_vector_mm: Final slide as (approach, closing, normal) components in the
            gripper frame (GraspNet axes, :mod:`zerograsp_env.grasp`) [mm].
        contacts_min: (left, right) fewest contacts of each pad with the object after the
            squeeze while held.
        contacts_mean: (left, right) mean contact counts.
        normal_force_mean_n: (left, right) mean pad normal force while held [N].
        friction_use_max: Largest friction use of a pad while held: |tangential resultant| /
            (mu x normal resultant) of its contacts (1 = at the Coulomb limit).
        trace: Samples every 10 ms: (t [s], phase, slide [mm], rotation [deg], n_left,
            n_right, F_left [N], F_right [N], friction use).
    """

    object: str
    variant: str
    status: str
    mass_kg: float = 0.0
    width_mm: float = 0.0
    dropped_in: str | None = None
    slide_mm: float = float("nan")
    max_slide_mm: float = float("nan")
    max_rotation_deg: float = float("nan")
    phase_slide_mm: dict = field(default_factory=dict)
    slide_vector_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    contacts_min: tuple[int, int] = (0, 0)
    contacts_mean: tuple[float, float] = (0.0, 0.0)
    normal_force_mean_n: tuple[float, float] = (0.0, 0.0)
    friction_use_max: float = float("nan")
    trace: list = field(default_factory=list)


# ------------------------------------------------------------------------------- variants
def _variant_asset(asset: ObjectAsset, variant: HoldVariant) -> ObjectAsset:
    """The asset with the variant's collision geometry and mass."""
    if variant.hulls == "asset":
        hulls = asset.hulls_m
    elif variant.hulls == "hull":
        hulls = (np.asarray(trimesh.Trimesh(asset.vertices_m, asset.faces).convex_hull.vertices),)
    elif variant.hulls == "obb":
        to_world, extents = trimesh.bounds.oriented_bounds(asset.vertices_m)
        corners = trimesh.bounds.corners(np.array([-extents / 2, extents / 2]))
        inv = np.linalg.inv(to_world)
        hulls = ((inv[:3, :3] @ corners.T).T + inv[:3, 3],)
    else:
        raise ZeroGraspError(f"unknown hulls mode {variant.hulls!r} (asset, hull, obb)")
    return dataclasses.replace(
        asset,
        hulls_m=tuple(np.asarray(h, dtype=np.float64) for h in hulls),
        mass_kg=asset.mass_kg * variant.mass_scale,
        inertia_kg_m2=np.asarray(asset.inertia_kg_m2) * variant.mass_scale,
    )


def apply_variant(sim: CellSimulation, variant: HoldVariant) -> None:
    """Change the compiled model of ``sim`` as ``variant`` says (pads, options)."""
    m = sim.model
    for name in _PADS:
        g = m.geom(name).id
        if variant.pad_scale != 1.0:
            # pad box: z (along the finger) and the face axis across it are the contact face;
            # the smallest half-size is the thickness along the closing direction.
            size = m.geom_size[g].copy()
            face = np.argsort(size)[1:]
            size[face] *= variant.pad_scale
            m.geom_size[g] = size
            m.geom_aabb[g, 3:] = size
            m.geom_rbound[g] = float(np.linalg.norm(size))
        if variant.pad_condim is not None:
            m.geom_condim[g] = variant.pad_condim
        if variant.pad_friction is not None:
            m.geom_friction[g] = variant.pad_friction
        if variant.pad_solref is not None:
            m.geom_solref[g] = variant.pad_solref
        if variant.pad_solimp is not None:
            m.geom_solimp[g] = variant.pad_solimp
    if variant.cone is not None:
        m.opt.cone = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}[variant.cone]
    if variant.impratio is not None:
        m.opt.impratio = variant.impratio
    if variant.noslip_iterations is not None:
        m.opt.noslip_iterations = variant.noslip_iterations
    if variant.timestep_s is not None:
        m.opt.timestep = variant.timestep_s
    if variant.multiccd is not None:
        bit = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
        m.opt.disableflags = (m.opt.disableflags & ~bit) if variant.multiccd else (m.opt.disableflags | bit)


# ---------------------------------------------------------------------------------- grasp
def _chord(half: np.ndarray, point: np.ndarray, direction: np.ndarray) -> tuple[float, float]:
    """Parameters (t0, t1) where the line ``point + t direction`` enters and leaves the
    rectangle ``|x| <= half`` (t0 > t1 when it misses)."""
    t0, t1 = -np.inf, np.inf
    for k in range(2):
        if abs(direction[k]) < 1e-12:
            if abs(point[k]) > half[k]:
                return 1.0, 0.0
            continue
        a, b = sorted(((-half[k] - point[k]) / direction[k], (half[k] - point[k]) / direction[k]))
        t0, t1 = max(t0, a), min(t1, b)
    return t0, t1


def narrow_side_grasp(vertices_world_m: np.ndarray, depth_m: float, closing_angle_deg: float = 0.0,
                      corner_chord_m: float | None = None) -> tuple[Grasp, float, float]:
    """Top-down grasp across the narrow side of the footprint of an upright object.

    Args:
        vertices_world_m: (V, 3) true surface vertices in the world [m].
        depth_m: TCP distance below the object's top [m] (capped at half its height).
        closing_angle_deg: Closing direction turned from the narrow axis about the vertical
            [deg] (see :class:`HoldTestConfig`).
        corner_chord_m: Shift the grasp line towards a corner until its chord through the
            footprint rectangle is this long [m]; None = through the centre.

    Returns:
        ``(grasp, chord_m, wide_width_m)``: the grasp (width = chord + 1 cm, at most 0.08 m;
        the executor opens 1 cm more, capped at 0.08 m), the length of the grasp line inside
        the footprint (the narrow side for angle 0) and the footprint's wide side [m].
    """
    v = np.asarray(vertices_world_m, dtype=float)
    to_frame, size = trimesh.bounds.oriented_bounds_2D(v[:, :2])
    R2 = to_frame[:2, :2]  # rows = rectangle axes in the world xy plane
    k = int(np.argmin(size))
    centre2 = np.linalg.inv(to_frame)[:2, 2]
    half = np.array([size[k], size[1 - k]]) / 2.0  # (narrow, wide) half sides
    th = np.radians(closing_angle_deg)
    d = np.array([np.cos(th), np.sin(th)])  # closing in the (narrow, wide) rectangle frame
    n = np.array([-d[1], d[0]])
    p = np.zeros(2)
    t0, t1 = _chord(half, p, d)
    if corner_chord_m is not None and closing_angle_deg != 0.0:
        # move the line along -n (towards the corner (+narrow, -wide) side) until the chord fits
        lo, hi = 0.0, float(np.linalg.norm(half))
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            a, b = _chord(half, -mid * n, d)
            lo, hi = (mid, hi) if b - a > corner_chord_m else (lo, mid)
        p = -lo * n
        t0, t1 = _chord(half, p, d)
    mid2 = p + 0.5 * (t0 + t1) * d
    axes = np.stack([R2[k], R2[1 - k]])  # rows: narrow, wide axis in world xy
    closing = np.r_[d @ axes, 0.0]
    centre2 = centre2 + mid2 @ axes
    chord = float(t1 - t0)
    top, bottom = float(v[:, 2].max()), float(v[:, 2].min())
    z = top - min(depth_m, 0.5 * (top - bottom))
    approach = np.array([0.0, 0.0, -1.0])
    rot = np.column_stack([approach, closing, np.cross(approach, closing)])
    width = float(min(MAX_OPENING_M, chord + 0.01))
    return Grasp(np.r_[centre2, z], rot, width), chord, float(size[1 - k])


# ------------------------------------------------------------------------------- the test
class _Probe:
    """Samples the object's pose in the TCP frame and the pad contacts while stepping."""

    def __init__(self, sim: CellSimulation, obj: int, every_s: float = 0.01):
        self.sim, self.obj = sim, obj
        m = sim.model
        self.pads = [m.geom(n).id for n in _PADS]
        self.obj_geoms = set(sim._objects[obj].geom_ids.tolist())
        self.every = max(1, int(round(every_s / m.opt.timestep)))
        self.k = 0
        self.ref: np.ndarray | None = None
        self.phase = "approach"
        self.trace: list = []
        self.dropped_in: str | None = None
        self.lost_samples = 0

    def rel(self) -> np.ndarray:
        return np.linalg.inv(self.sim.tcp_pose()) @ self.sim.object_pose(self.obj)

    def pads_state(self) -> tuple[list[int], list[float], float]:
        """Contacts per pad, normal force per pad [N] and the friction use: the larger, over the
        two pads, of |resultant tangential force| / (mu |resultant force along the closing
        axis|) of the pad's contacts (1 = the pad as a whole is at its Coulomb limit)."""
        m, d = self.sim.model, self.sim.data
        n, F = [0, 0], [0.0, 0.0]
        total = [np.zeros(3), np.zeros(3)]
        f = np.zeros(6)
        for i, c in enumerate(d.contact[: d.ncon]):
            for side, pad in enumerate(self.pads):
                if (c.geom1 == pad and c.geom2 in self.obj_geoms) or (c.geom2 == pad and c.geom1 in self.obj_geoms):
                    mujoco.mj_contactForce(m, d, i, f)
                    n[side] += 1
                    F[side] += float(f[0])
                    total[side] += c.frame.reshape(3, 3).T @ f[:3]  # world frame (sign irrelevant)
        closing = self.sim.tcp_pose()[:3, 1]
        use = 0.0
        for side, pad in enumerate(self.pads):
            fn = abs(float(total[side] @ closing))
            ft = float(np.linalg.norm(total[side] - (total[side] @ closing) * closing))
            if n[side]:
                use = max(use, ft / max(m.geom_friction[pad, 0] * fn, 1e-9))
        return n, F, use

    def slide(self) -> tuple[float, float]:
        """(slide [mm], rotation [deg]) since the reference."""
        T = self.rel()
        dp = T[:3, 3] - self.ref[:3, 3]
        dR = self.ref[:3, :3].T @ T[:3, :3]
        ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
        return float(np.linalg.norm(dp) * 1000.0), float(ang)

    def step(self) -> None:
        self.sim.step()
        self.k += 1
        if self.ref is None or self.k % self.every:
            return
        n, F, use = self.pads_state()
        s, a = self.slide()
        self.trace.append((round(float(self.sim.data.time), 3), self.phase, round(s, 2), round(a, 2),
                           n[0], n[1], round(F[0], 1), round(F[1], 1), round(use, 3)))
        # lost = a pad without contact for 50 ms (5 samples), not a one-sample chatter
        self.lost_samples = self.lost_samples + 1 if min(n) == 0 else 0
        if self.dropped_in is None and self.lost_samples >= 5:
            self.dropped_in = self.phase


def hold_test(asset: ObjectAsset, variant: HoldVariant, executor: GraspExecutor,
              config: HoldTestConfig = HoldTestConfig()) -> HoldResult:
    """Run the hold test of one object under one variant (see the module docstring)."""
    asset = _variant_asset(asset, variant)
    res = HoldResult(object=asset.name, variant=variant.name, status="held", mass_kg=float(asset.mass_kg))
    layout = CellLayout()
    sim = CellSimulation(layout, [asset])
    apply_variant(sim, variant)
    mujoco.mj_setConst(sim.model, sim.data)
    zmin = float(asset.vertices_m[:, 2].min())
    sim.set_object_pose(0, np.array([*layout.pick_center_m, -zmin + 0.002]), np.array([1.0, 0, 0, 0]))
    dt = sim.model.opt.timestep
    sim.step(int(round(0.5 / dt)))
    T = sim.object_pose(0)
    verts = asset.vertices_m @ T[:3, :3].T + T[:3, 3]
    grasp, narrow, _ = narrow_side_grasp(verts, config.grasp_depth_m, config.closing_angle_deg,
                                         config.corner_chord_m)
    res.width_mm = round(narrow * 1000.0, 1)
    if narrow > MAX_OPENING_M - 0.002:
        res.status = "too_wide"
        return res

    ex = executor
    ex._sim, ex._res = sim, ExecutionResult()
    probe = _Probe(sim, 0)
    ex._step = probe.step  # every executor motion samples the probe
    cfg = ex.config
    try:
        plan = ex.plan_approach(sim.arm_qpos_rad, grasp, dt_s=dt)
        if plan is None:
            res.status = "unreachable"
            return res
        sim.set_finger_target(min(MAX_OPENING_M, grasp.width_m + cfg.open_margin_m) / 2.0)
        for traj in plan:
            ex._track(traj)
        probe.phase = "close"
        ex._close()
        if 0 not in sim.held_objects():
            res.status = "empty"
            return res
        probe.ref = probe.rel()
        phase_ends = {}

        probe.phase = "lift"
        T_lift = sim.tcp_pose()
        T_lift[2, 3] += cfg.lift_height_m
        ex._track(ex._plan_line(sim.arm_qpos_rad, T_lift, cfg.lift_speed_m_s))
        ex._hold(0.2)
        phase_ends["lift"] = probe.slide()[0]

        probe.phase = "carry"
        T_carry = np.array(T_lift)
        T_carry[:2, 3] = layout.bin_center_m
        sol = ex.ik.solve(T_carry, q_seed_rad=sim.arm_qpos_rad, rng=np.random.default_rng(0))
        if sol.success:
            ex._track(plan_joint_motion(sim.arm_qpos_rad, sol.q_rad, cfg.joint_limits, dt_s=dt))
        phase_ends["carry"] = probe.slide()[0]

        probe.phase = "shake"
        q0 = sim.arm_qpos_rad
        for k in range(config.shake_cycles):
            for joints, amp in (((0, 6), 0.5), ((4, 5), 0.4)):
                for sign in (1.0, -1.0):
                    q = q0.copy()
                    q[list(joints)] += sign * amp
                    q = np.clip(q, ex.ik.lower_limits_rad, ex.ik.upper_limits_rad)
                    ex._track(plan_joint_motion(sim.arm_qpos_rad, q, cfg.joint_limits, dt_s=dt))
        ex._track(plan_joint_motion(sim.arm_qpos_rad, q0, cfg.joint_limits, dt_s=dt))
        phase_ends["shake"] = probe.slide()[0]

        probe.phase = "hold"
        ex._hold(0.5)
        phase_ends["hold"] = probe.slide()[0]
    except PhysicsError:
        res.status = "physics_error"
        return res
    except CartesianPathError:  # the straight lift crosses a singularity from this pose
        res.status = "unreachable"
        return res
    finally:
        res.trace = probe.trace
        del ex._step  # back to the class method

    held = [r for r in probe.trace if min(r[4], r[5]) > 0]
    res.dropped_in = probe.dropped_in
    res.status = "held" if 0 in sim.held_objects() and probe.dropped_in is None else "dropped"
    if res.status == "dropped" and probe.dropped_in is None:
        res.dropped_in = "hold"
    res.phase_slide_mm = {k: round(v, 2) for k, v in phase_ends.items()}
    res.slide_mm = round(probe.slide()[0], 2)
    d_tcp = (probe.rel()[:3, 3] - probe.ref[:3, 3]) * 1000.0  # TCP frame: z approach, y closing
    res.slide_vector_mm = (round(float(d_tcp[2]), 2), round(float(d_tcp[1]), 2), round(float(-d_tcp[0]), 2))
    if held:
        arr = np.array([r[2:] for r in held], dtype=float)
        res.max_slide_mm = round(float(arr[:, 0].max()), 2)
        res.max_rotation_deg = round(float(arr[:, 1].max()), 2)
        res.contacts_min = (int(arr[:, 2].min()), int(arr[:, 3].min()))
        res.contacts_mean = (round(float(arr[:, 2].mean()), 2), round(float(arr[:, 3].mean()), 2))
        res.normal_force_mean_n = (round(float(arr[:, 4].mean()), 1), round(float(arr[:, 5].mean()), 1))
        res.friction_use_max = round(float(arr[:, 6].max()), 3)
    return res


def _load_objects(config: HoldTestConfig) -> list[ObjectAsset]:
    from zerograsp_env.objects import ObjectLoadConfig, find_mesh_files, load_object_asset
    from zerograsp_env.urdf_objects import find_urdf_files, load_urdf_object_asset

    if not config.object_dir:
        raise ZeroGraspError("--object-dir is required")
    files = find_urdf_files(config.object_dir)
    urdf = bool(files)
    if not urdf:
        files = find_mesh_files(config.object_dir)
    by_name = {Path(f).stem: f for f in files}
    names = list(config.objects) or sorted(by_name)
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ZeroGraspError(f"objects not in {config.object_dir!r}: {missing}")
    assets = []
    for n in names:
        a = load_urdf_object_asset(by_name[n]) if urdf else load_object_asset(by_name[n], ObjectLoadConfig(scale="keep"))
        if config.object_scale != 1.0:
            s = config.object_scale
            a = dataclasses.replace(
                a, vertices_m=a.vertices_m * s, hulls_m=tuple(h * s for h in a.hulls_m),
                inertia_kg_m2=np.asarray(a.inertia_kg_m2) * s * s,
            )
        assets.append(a)
    return assets


def run_hold_tests(config: HoldTestConfig, progress: bool = True) -> list[HoldResult]:
    """Every object x every variant of ``config``."""
    from zerograsp_env.ik import PandaIK

    variants = list(VARIANTS) if "all" in config.variants else list(config.variants)
    executor = GraspExecutor(PandaIK(), ExecutionConfig())
    out = []
    for asset in _load_objects(config):
        for v in variants:
            r = hold_test(asset, VARIANTS[v], executor, config)
            if progress:
                print(format_row(r), file=sys.stderr, flush=True)
            out.append(r)
    return out


_HEADER = (f"{'object':28s} {'variant':12s} {'status':9s} {'kg':>5s} {'w mm':>5s} {'lift':>6s} {'carry':>6s} "
           f"{'shake':>6s} {'hold':>6s} {'max mm':>6s} {'max deg':>7s} {'nL/nR min':>9s} {'F L/R N':>11s} {'fric':>5s}"
           f"  dropped_in")


def format_row(r: HoldResult) -> str:
    """One line of the table (slides in mm at the end of each phase)."""
    ph = [r.phase_slide_mm.get(p, float("nan")) for p in ("lift", "carry", "shake", "hold")]
    return (f"{r.object[:28]:28s} {r.variant[:12]:12s} {r.status:9s} {r.mass_kg:5.2f} {r.width_mm:5.1f} "
            + " ".join(f"{x:6.1f}" for x in ph)
            + f" {r.max_slide_mm:6.1f} {r.max_rotation_deg:7.1f} {r.contacts_min[0]:>4d}/{r.contacts_min[1]:<4d}"
            f" {r.normal_force_mean_n[0]:5.1f}/{r.normal_force_mean_n[1]:<5.1f} {r.friction_use_max:5.2f}"
            f"  {r.dropped_in or ''}")


def format_table(results: list[HoldResult]) -> str:
    """The printed table: one row per object and variant."""
    return "\n".join([_HEADER, *(format_row(r) for r in results)])


@command
def main(argv: list[str] | None = None) -> int:
    parser = config_parser(HoldTestConfig, prog="zerograsp-hold-test",
                           description="Hold test: grasp one object across its narrow side, lift, carry, shake.")
    parser.add_argument("--json", default=None, metavar="FILE.json", help="write results (with traces) here")
    parser.add_argument("--no-trace", action="store_true", help="leave the 10 ms traces out of the JSON")
    parser.add_argument("--quiet", action="store_true", help="no per-row progress on stderr")
    args = parser.parse_args(argv)
    config = config_from_args(HoldTestConfig, args)
    results = run_hold_tests(config, progress=not args.quiet)
    print(format_table(results))
    if args.json:
        from .output import write_json

        rows = [dataclasses.asdict(r) for r in results]
        if args.no_trace:
            for r in rows:
                r.pop("trace")
        write_json(args.json, {"config": dataclasses.asdict(config), "results": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
