"""Contact-based refinement of grasp width and depth on a reconstructed surface (paper Sec. 3.3).

Gripper frame (GraspNet convention, origin at the TCP = centre between the finger pads):
x = approach, y = closing, z = x × y. For every grasp the reconstructed points of its object
inside the closing slab (``|z| <= finger_height / 2``, ``|y| <= width / 2 + max_gap``, ``x``
within ``max_depth_shift`` of the pads) are the candidates for contact:

* contacts ``c_L`` / ``c_R``: the points closest to the left (+y) / right (-y) finger, i.e. the
  largest / smallest ``y`` of the slab; fewer than ``min_points`` slab points: ``empty``;
* the grasp is re-centred between the contacts along y (the Panda's fingers close
  symmetrically, so an off-centre object would be pushed by the first finger);
* width: with ``dW = min(D(c_L), D(c_R))`` the free gap between a finger and its contact,
  ``w <- w + 2 (clamp(dW, g_min, g_max) - dW)``, i.e. after re-centring the contact span plus
  twice the clamped gap (the paper's rule; gaps as in the authors' release, 2.5 / 10 mm,
  because the executor opens another ``open_margin_m`` wider);
* depth: the TCP moves along x to the mean approach coordinate of the two contacts, so that
  both contacts lie on the pads (``Z(c)`` of the paper, for the Panda's short pads), by at most
  ``max_depth_shift_m``;
* contact quality (when the reconstruction's normals are given): the force-closure measure of
  the dataset's labels, ``q = min(n_L . y, -n_R . y)`` with the median outward normals of the
  two contact bands; a grasp whose ``q`` is below ``min_quality`` is ``not_antipodal``.

Everything is vectorised over grasps with a KD-tree ball query per grasp; lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from zerograsp_env.hand import HandGeometry

__all__ = ["ContactRefinementConfig", "RefinedGrasps", "refine_grasps"]


@dataclass(frozen=True)
class ContactRefinementConfig:
    """Parameters of :func:`refine_grasps` [m].

    Attributes:
        min_gap_m, max_gap_m: ``g_min`` / ``g_max``: clamp of the finger-to-contact gap.
        max_depth_shift_m: Largest move of the TCP along the approach.
        contact_band_m: Points within this of an extreme (along y) count as that contact; their
            mean approach coordinate is the contact's depth.
        max_span_m: A contact span (object width between the pads) above this is ``too_wide``:
            the hand opens to ``MAX_OPENING_M`` (8 cm), so 0.074 leaves 3 mm a side, as
            ``geometric`` does.
        min_points: Fewer slab points than this: ``empty`` (the paper's 10-point rule).
        min_quality: Contact quality below this: ``not_antipodal`` (cos(atan(0.5)) = 0.89 is
            force closure at friction 0.5; with normals only).
        hand: Finger geometry (height of the slab, pad length).
    """

    min_gap_m: float = 0.0025
    max_gap_m: float = 0.010
    max_depth_shift_m: float = 0.015
    contact_band_m: float = 0.003
    max_span_m: float = 0.074
    min_points: int = 10
    min_quality: float = 0.5
    hand: HandGeometry = field(default_factory=HandGeometry)


@dataclass(frozen=True)
class RefinedGrasps:
    """Refinement of G grasps, each array of leading size G.

    Attributes:
        positions_m: (G, 3) refined TCP positions [m] (input frame).
        widths_m: (G,) refined widths [m] (the grasp width; the executor adds its margin).
        contact_span_m: (G,) distance between the contacts along y [m] (nan if empty).
        depth_shift_m: (G,) TCP move along the approach [m] (+ = deeper).
        center_shift_m: (G,) TCP move along the closing direction [m].
        points_in_slab: (G,) object points in the closing slab.
        quality: (G,) contact quality in [-1, 1] (nan without normals or contacts).
        reason: (G,) object array: "" (valid), "empty", "too_wide" or "not_antipodal".
    """

    positions_m: np.ndarray
    widths_m: np.ndarray
    contact_span_m: np.ndarray
    depth_shift_m: np.ndarray
    center_shift_m: np.ndarray
    points_in_slab: np.ndarray
    quality: np.ndarray
    reason: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(G,) bool: refinement found contacts on both sides and the width fits."""
        return self.reason == ""


def refine_grasps(
    positions_m: np.ndarray,
    rotations: np.ndarray,
    widths_m: np.ndarray,
    object_points_m: np.ndarray | list[np.ndarray],
    object_index: np.ndarray | None = None,
    config: ContactRefinementConfig = ContactRefinementConfig(),
    object_normals: np.ndarray | list[np.ndarray] | None = None,
) -> RefinedGrasps:
    """Refine G grasps against the reconstructed points of their objects.

    Args:
        positions_m: (G, 3) TCP positions [m].
        rotations: (G, 3, 3) gripper frames (columns approach, closing, normal), same frame.
        widths_m: (G,) predicted grasp widths [m].
        object_points_m: (N, 3) points of one object, or a list of (N_k, 3) per object.
        object_index: (G,) index into the list per grasp (None: one object).
        config: Gaps, depth shift, limits.
        object_normals: Outward unit normals matching ``object_points_m`` (same structure), for
            the contact quality; None skips it.

    Raises:
        ValueError: Inconsistent shapes or an object index out of range.
    """
    P = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    G = len(P)
    W = np.broadcast_to(np.asarray(widths_m, dtype=float), (G,)).copy()
    if len(R) != G:
        raise ValueError(f"rotations: expected ({G}, 3, 3), found {np.shape(rotations)}")
    clouds = [np.asarray(object_points_m, dtype=float)] if not isinstance(object_points_m, list) else [np.asarray(c, dtype=float) for c in object_points_m]
    for c in clouds:
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"object points: expected (N, 3), found {c.shape}")
    normals = None
    if object_normals is not None:
        normals = [np.asarray(object_normals, dtype=float)] if not isinstance(object_normals, list) else [np.asarray(n, dtype=float) for n in object_normals]
        if len(normals) != len(clouds) or any(n.shape != c.shape for n, c in zip(normals, clouds)):
            raise ValueError("object_normals: expected the shapes of object_points_m")
    idx = np.zeros(G, dtype=np.int64) if object_index is None else np.asarray(object_index, dtype=np.int64).reshape(-1)
    if len(idx) != G or (G and (idx.min() < 0 or idx.max() >= len(clouds))):
        raise ValueError(f"object_index: expected {G} indices in [0, {len(clouds)}), found {np.shape(object_index)}")
    cfg, hand = config, config.hand
    out_P, out_W = P.copy(), W.copy()
    span = np.full(G, np.nan)
    dshift, cshift = np.zeros(G), np.zeros(G)
    n_slab = np.zeros(G, dtype=np.int64)
    quality = np.full(G, np.nan)
    reason = np.full(G, "empty", dtype=object)
    half_h = hand.finger_height_m / 2
    x_lo = -hand.pad_half_length_m - cfg.max_depth_shift_m
    x_hi = hand.pad_half_length_m + cfg.max_depth_shift_m
    for k, cloud in enumerate(clouds):
        sel = np.flatnonzero(idx == k)
        if len(sel) == 0 or len(cloud) == 0:
            continue
        tree = cKDTree(cloud)
        radius = np.sqrt((W[sel] / 2 + cfg.max_gap_m) ** 2 + half_h**2 + max(-x_lo, x_hi) ** 2)
        balls = tree.query_ball_point(P[sel], radius)
        for g, near in zip(sel, balls):
            if not near:
                continue
            q = (cloud[near] - P[g]) @ R[g]  # (k, 3) gripper frame
            inside = (np.abs(q[:, 2]) <= half_h) & (np.abs(q[:, 1]) <= W[g] / 2 + cfg.max_gap_m) & (q[:, 0] >= x_lo) & (q[:, 0] <= x_hi)
            q = q[inside]
            ny = normals[k][np.asarray(near)[inside]] @ R[g][:, 1] if normals is not None else None  # normals . y
            n_slab[g] = len(q)
            if len(q) < cfg.min_points:
                continue
            y_left, y_right = q[:, 1].max(), q[:, 1].min()
            in_l, in_r = q[:, 1] >= y_left - cfg.contact_band_m, q[:, 1] <= y_right + cfg.contact_band_m
            z_contact = 0.5 * (q[in_l, 0].mean() + q[in_r, 0].mean())
            if ny is not None:  # outward normals: +y at the left contact, -y at the right one
                quality[g] = min(float(np.median(ny[in_l])), float(np.median(-ny[in_r])))
            s = float(y_left - y_right)
            centre = 0.5 * (y_left + y_right)
            gap = 0.5 * (W[g] - s)  # dW after re-centring (equal on both sides)
            width = s + 2.0 * float(np.clip(gap, cfg.min_gap_m, cfg.max_gap_m))
            shift = float(np.clip(z_contact, -cfg.max_depth_shift_m, cfg.max_depth_shift_m))
            out_P[g] = P[g] + centre * R[g][:, 1] + shift * R[g][:, 0]
            out_W[g], span[g], dshift[g], cshift[g] = width, s, shift, centre
            reason[g] = "too_wide" if s > cfg.max_span_m else ""
            if not reason[g] and quality[g] < cfg.min_quality:
                reason[g] = "not_antipodal"
    return RefinedGrasps(out_P, out_W, span, dshift, cshift, n_slab, quality, reason)
