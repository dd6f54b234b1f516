"""Parameters of the ``geometric`` policy (:class:`policy.geometric.GeometricPolicy`).

Shared by its stages: candidate sampling and slab measurement (:mod:`policy.geometric_candidates`),
scoring, collision filtering and reachability (:mod:`policy.geometric`).
"""

from __future__ import annotations

from dataclasses import dataclass

from zerograsp_env.hand import MAX_OPENING_M

from .memory import RepeatConfig

__all__ = ["GeometricConfig"]


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of :class:`GeometricPolicy` (lengths in [m], angles in [deg]).

    Attributes:
        num_samples_per_object: Grasp seed points sampled per object.
        voxel_size_m: Voxel size of the per-object clouds.
        collision_voxel_size_m: Voxel size of the obstacle cloud.
        max_object_points: Larger per-object clouds get coarser voxels (then are subsampled)
            down to this many points.
        min_object_pixels: Masks smaller than this (at 640 px width, scaled by area) are skipped.
        num_inplane_angles: Closing directions per approach, over 180 deg.
        tilt_angles_deg: Tilts from vertical of the extra approach directions.
        num_tilt_azimuths: Azimuths of the tilted approach directions.
        max_normal_tilt_deg: The negated-normal approach is used only this close to vertical.
        depth_offsets_m: TCP depths below the top of the grasped part, along the approach.
        ideal_depth_range_m: The depth score peaks when the TCP reaches halfway down the
            part's observed extent along the approach (to its first gap), clipped to this range.
        min_pad_overlap_m: The pads must overlap this much of that extent (80 % of a shorter one).
        friction_coefficient: mu of the antipodal test (cone half angle atan(mu)).
        width_margin_m: Commanded width = object extent + this (the executor adds 1 cm).
        max_width_m: Largest commanded width.
        max_object_width_m: Largest object extent accepted (clearance to the hand's
            ``MAX_OPENING_M`` opening).
        hidden_side_margin_m: Extra extent assumed on a closing side hidden from the camera.
        min_tcp_height_m: Lowest TCP height above the table.
        table_clearance_m: Hand box corners stay this far above the table.
        gap_bin_m: Bin size along the closing direction for the connected-part search.
        gap_bins: Empty bins that separate two parts (a finger must fit in the gap).
        contact_band_m: Points this close to an extreme count as its contact.
        silhouette_band_m: The closing extremes are also measured this far beyond the finger
            slab, on both sides: their slope is the contact's tilt about the approach.
        unknown_contact_score: Antipodal score of a contact side without observed normals.
        max_points_in_collision: Obstacle points tolerated inside the hand boxes (noise).
        min_points_between_fingers: Fewer obstacle points in the closing region = empty.
        occlusion_tolerance_m: Depth tolerance of the free-space test.
        occlusion_thickness_m: A finger sample less than this behind an observed surface is
            taken as inside a hidden part of it.
        max_blocked_samples: Finger samples tolerated in hidden parts.
        nms_distance_m: Grasp-NMS translation radius.
        nms_angle_deg: Grasp-NMS rotation radius.
        max_collision_checks: Candidates (best first, all objects) collision-checked.
        max_ik_checks: Collision-free candidates (best first) tried with IK.
        max_line_checks: Candidates whose approach and lift lines are planned in full (the
            executor's planner); later ones only get IK at a few poses of the lines.
        repeat_distance_m, repeat_angle_deg, repeat_penalty: A candidate whose TCP lies within
            ``repeat_distance_m`` of an earlier attempt of the episode and whose gripper frame
            is within ``repeat_angle_deg`` of it (finger-swap symmetric) has its score
            multiplied by ``repeat_penalty`` per such attempt (:mod:`policy.memory`).
        num_candidates_out: Candidates returned for display.
        num_rejected_out: Rejected grasps returned per reason for display.
        table_depth_scale: Divide the depth map by its global scale error, measured on the
            table (world z = 0) as :class:`~policy.zerograsp_config.ZeroGraspConfig` does
            (:func:`policy.support_plane.depth_scale_from_table`).
    """

    num_samples_per_object: int = 150
    voxel_size_m: float = 0.003
    collision_voxel_size_m: float = 0.004
    max_object_points: int = 400
    min_object_pixels: int = 40
    num_inplane_angles: int = 12
    tilt_angles_deg: tuple[float, ...] = (20.0, 40.0)
    num_tilt_azimuths: int = 8
    max_normal_tilt_deg: float = 60.0
    depth_offsets_m: tuple[float, ...] = (0.01, 0.02, 0.03)
    ideal_depth_range_m: tuple[float, float] = (0.008, 0.025)
    min_pad_overlap_m: float = 0.012
    friction_coefficient: float = 0.5
    width_margin_m: float = 0.01
    max_width_m: float = MAX_OPENING_M
    max_object_width_m: float = 0.074
    hidden_side_margin_m: float = 0.012
    min_tcp_height_m: float = 0.015
    table_clearance_m: float = 0.004
    gap_bin_m: float = 0.004
    gap_bins: int = 3
    contact_band_m: float = 0.004
    silhouette_band_m: float = 0.008
    unknown_contact_score: float = 0.5
    max_points_in_collision: int = 1
    min_points_between_fingers: int = 8
    occlusion_tolerance_m: float = 0.004
    occlusion_thickness_m: float = 0.012
    max_blocked_samples: int = 2
    nms_distance_m: float = 0.008
    nms_angle_deg: float = 15.0
    max_collision_checks: int = 120
    max_ik_checks: int = 40
    max_line_checks: int = 6
    repeat_distance_m: float = 0.015
    repeat_angle_deg: float = 25.0
    repeat_penalty: float = 0.5
    num_candidates_out: int = 50
    num_rejected_out: int = 20
    table_depth_scale: bool = True

    @property
    def repeat(self) -> RepeatConfig:
        """The repeat penalty of :class:`policy.memory.RepeatMemory` from the ``repeat_*`` settings."""
        return RepeatConfig(self.repeat_distance_m, self.repeat_angle_deg, self.repeat_penalty)
