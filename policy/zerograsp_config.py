"""Parameters of the ``zerograsp`` policy (:class:`policy.zerograsp.ZeroGraspPolicy`).

One frozen dataclass for every stage of its pipeline: mask source, network input, decoding,
contact refinement, collision and shape-sample checks, re-planning memory, grasp-NMS and the
reachability choice. Lengths in metres, angles in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from zerograsp_env.errors import ZeroGraspError

from .contact_refinement import ContactRefinementConfig
from .memory import RepeatConfig

__all__ = ["COLLISION_MODES", "MASK_SOURCES", "ZeroGraspConfig"]

MASK_SOURCES = ("sim", "depth")
COLLISION_MODES = ("reconstruction", "depth", "none")


@dataclass(frozen=True)
class ZeroGraspConfig:
    """Parameters of :class:`ZeroGraspPolicy` (lengths [m], angles [deg]).

    Attributes:
        weights: Weights file (default ``policy/weights/zerograsp.safetensors``).
        masks: ``"sim"`` (masks given with the observation) or ``"depth"`` (own segmentation).
        refine: Contact-based refinement of width and depth.
        collision: ``"reconstruction"`` (+ subsampled observed points), ``"depth"`` (observed
            points only) or ``"none"``.
        num_shape_samples: Extra CVAE shape samples for the stability score (0: off, the
            default: on the dev rounds 2 samples were level with none, -0.6 GSR points
            [-2.0, +0.6] over 160 rounds, at 0.1 s a decision; ignored by networks without a
            CVAE, and unless ``collision="reconstruction"``).
        stability_weight: ``w`` of the stability factor (a hand-made factor, 0 = off).
        max_points_per_object: Observed points per object fed to the network (subsampled).
        min_object_pixels: Smaller masks are ignored.
        grasps_per_object: Decoded surface points per object, best score first. More gives
            grasps on more objects: on 20 val scenes 256 gave 70 of 81 objects a grasp after the
            checks, against 45 with 64 (precision@1 0.59 against 0.41). The clutter-removal
            development rounds were level (+0.5 / -1.0 GSR points), and each decision took 0.04 s
            longer, so the default stays at 64.
        contact_quality: Multiply the score by the contacts' force-closure quality ``q`` from
            the reconstructed normals, raised to ``contact_quality_power``, and reject grasps
            below ``refinement.min_quality`` (a hand-made factor beyond the network; off in
            ``zerograsp-network-only``).
        contact_quality_power: ``k`` of the factor ``q ** k`` (0: rejection only). On the dev
            rounds of 2026-12-25 (fourth session; 100 per scene type, train objects), against
            ``k = 1``: ``k = 4`` gave +3.0 GSR points [+0.9, +5.3] (p 0.003) on packed and -0.3
            (p 0.75) on pile, DR +1.9 / -1.2 (p 0.20 / 0.20); ``k = 2`` gave +1.2 / +0.6 (p 0.15 /
            0.37); ``k = 16`` lost pile DR (-4.2, p 0.018).
        extra_depth_m: After the contact refinement, the TCP goes this much deeper along the
            approach (with ``refine``). The refinement centres the pads on the contacts' mean
            depth; on a box's rim or a can's lid that leaves only the pads' tips on the object,
            and such grasps close empty (measured: their pads' true contact normals lie 50-65
            deg off the closing axis, against 15-25 deg for successes). The collision
            back-offs take the TCP back where the hand would meet the table or a neighbour.
        min_score: Decoded grasps scoring below this are dropped.
        observed_stride: Every n-th observed point joins the reconstruction as obstacle.
        collision_backoffs_m: TCP offsets back along the approach tried, in order, for a
            colliding grasp; the first collision-free one with the object still between the
            pads is kept (table dips, palm on a tall neighbour) [m].
        backoff_penalty_per_m: Score factor ``1 - penalty * backoff`` (deeper is better; a
            hand-made factor, 0 = off).
        full_overlap_m: Score factor ``min(1, overlap / full_overlap_m)``, with ``overlap`` how
            far the target's reconstruction reaches between the fingers from the fingertips
            back (:func:`zerograsp_env.hand.pad_overlap_m`) at the collision-checked TCP (a
            hand-made factor, 0 = off). On 40 dev rounds per scene type (2026-12-25), grasps
            with less than 10 mm of the object between the pads succeeded 36 % of the time
            (22 grasps), the others 89 %; the policy's estimate of that overlap correlated
            0.93 / 0.99 (packed / pile) with the true surface's. On 100 dev rounds per scene
            type, 12 / 16 / 20 / 24 mm gave +0.7 / +1.4 / +1.2 / +1.7 GSR points on pile
            (16 mm: p 0.063, DR +1.0, p 0.057) and +0.2 on packed (one round changed) against
            none: inside the noise, never below; 16 mm has the best DR.
        depth_voxel_m: Voxel size of the observed obstacle cloud with ``collision="depth"``.
        max_points_in_collision: Obstacle points tolerated inside the hand boxes.
        min_points_between_fingers: Fewer points between the fingers = empty grasp.
        table_height_m: Height of the table plane in the world frame (calibration).
        table_depth_scale: Divide the depth map by its global scale error, measured on the
            table of known height (:func:`policy.support_plane.depth_scale_from_table`) before
            anything reads it. GIGA's dex noise scales the whole image by one draw of std 3 %
            (2 cm at 0.7 m); on clean depth the factor is 1 to 0.05 %.
        nms_translation_m, nms_rotation_deg: Grasp-NMS radii.
        max_ranked: Grasps kept after NMS.
        max_ik_checks: Ranked grasps tried with IK in :meth:`ZeroGraspPolicy.act`.
        max_line_checks: Of those, this many get full line plans (the rest spot checks).
        repeat_distance_m, repeat_angle_deg, repeat_penalty: A grasp whose TCP lies within
            ``repeat_distance_m`` of an earlier attempt of the episode and whose gripper frame
            is within ``repeat_angle_deg`` of it (finger-swap symmetric) has its score
            multiplied by ``repeat_penalty`` per such attempt (:mod:`policy.memory`).
        threads: torch CPU threads (None: torch's default).
        refinement: Gaps and limits of the contact refinement.
    """

    weights: str | None = None
    masks: str = "sim"
    refine: bool = True
    collision: str = "reconstruction"
    num_shape_samples: int = 0
    stability_weight: float = 0.5
    max_points_per_object: int = 2048
    min_object_pixels: int = 50
    grasps_per_object: int = 64
    contact_quality: bool = True
    contact_quality_power: float = 4.0
    extra_depth_m: float = 0.01
    min_score: float = 0.0
    observed_stride: int = 5
    collision_backoffs_m: tuple[float, ...] = (0.0, 0.005, 0.01, 0.015, 0.02)
    backoff_penalty_per_m: float = 20.0
    full_overlap_m: float = 0.016
    depth_voxel_m: float = 0.004
    max_points_in_collision: int = 2
    min_points_between_fingers: int = 10
    table_height_m: float = 0.0
    table_depth_scale: bool = True
    nms_translation_m: float = 0.03
    nms_rotation_deg: float = 30.0
    max_ranked: int = 60
    max_ik_checks: int = 30
    max_line_checks: int = 6
    repeat_distance_m: float = 0.02
    repeat_angle_deg: float = 30.0
    repeat_penalty: float = 0.3
    threads: int | None = None
    refinement: ContactRefinementConfig = field(default_factory=ContactRefinementConfig)

    def __post_init__(self) -> None:
        if self.masks not in MASK_SOURCES:
            raise ZeroGraspError(f"masks must be one of {list(MASK_SOURCES)}, found {self.masks!r}")
        if self.collision not in COLLISION_MODES:
            raise ZeroGraspError(f"collision must be one of {list(COLLISION_MODES)}, found {self.collision!r}")
        if self.num_shape_samples < 0:
            raise ZeroGraspError(f"num_shape_samples must be >= 0, found {self.num_shape_samples}")
        # the ranking settles on demand because these factors only lower a score (policy.grasp_nms.RankedGrasps)
        for name in ("stability_weight", "repeat_penalty"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ZeroGraspError(f"{name} must lie in [0, 1], found {getattr(self, name)}")
        if self.contact_quality_power < 0:
            raise ZeroGraspError(f"contact_quality_power must be >= 0, found {self.contact_quality_power}")
        if self.full_overlap_m < 0:
            raise ZeroGraspError(f"full_overlap_m must be >= 0, found {self.full_overlap_m}")
        if self.backoff_penalty_per_m < 0:
            raise ZeroGraspError(f"backoff_penalty_per_m must be >= 0, found {self.backoff_penalty_per_m}")

    @property
    def repeat(self) -> RepeatConfig:
        """The repeat penalty of :class:`policy.memory.RepeatMemory` from the ``repeat_*`` settings."""
        return RepeatConfig(self.repeat_distance_m, self.repeat_angle_deg, self.repeat_penalty)
