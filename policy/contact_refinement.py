"""Contact-based refinement of grasp width and depth on a reconstructed surface (paper Sec. 3.3).

Gripper frame (GraspNet convention, origin at the TCP = centre between the finger pads):
x = approach, y = closing, z = x × y. For every grasp the reconstructed points of its object
inside the closing slab (``|z| <= finger_height / 2``, ``|y| <= width / 2 + max_gap``, ``x``
within ``max_depth_shift`` of the pads) are the candidates for contact:

* side shift (not in the paper; ``max_side_shift_m``): first the TCP moves along z, by at most
  20 mm, to the middle of the object's extent between the fingers (within ``side_window_m``),
  so that a grasp decoded off a can's axis closes across it, on contacts facing the fingers;
  on the dev rounds this raised GSR by 4.9 points [2.1, 7.7], on the test sets it was level
  (+1.2 packed, +3.5 pile; docs/clutter_removal.md);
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
* alignment (not in the paper; ``max_align_rad``, with normals): the grasp turns about its
  approach, by at most 20 deg, so that its closing axis meets the two contacts' median
  normals; :attr:`RefinedGrasps.rotations` holds the turned frames, and a second refinement
  in them measures width, depth and quality again (:class:`policy.zerograsp.ZeroGraspPolicy`
  does both);
* contact quality (when the reconstruction's normals are given): the force-closure measure of
  the dataset's labels, ``q = min(n_L . y, -n_R . y)`` with the median outward normals of the
  two contact bands; a grasp whose ``q`` is below ``min_quality`` is ``not_antipodal``.

Everything is vectorised: the points of a grasp's object are moved into the frames of all its
grasps at once (in chunks of ``max_pairs`` grasp-point pairs); lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from zerograsp_env.hand import HandGeometry

__all__ = ["ContactRefinementConfig", "RefinedGrasps", "masked_row_median", "refine_grasps"]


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
        min_quality: Contact quality below this: ``not_antipodal`` (with normals only). 0.5 is
            60 deg off the closing axis; the pads' friction cone (mu = 1.2) ends at 0.64. On the
            arm cell's dev scenes (2026-12-25) 0.64 and 0.75 lost objects (-1.4 / -4.2 points):
            objects whose only grasps are poor then get the fallback grasp instead.
        max_side_shift_m: Largest move of the TCP along the pads' face normal z (0 = off). The
            object's points between the fingers within ``side_window_m`` of the TCP along z
            give its extent there; the TCP moves to the middle of it before the contacts are
            found, so that the pads close across a round object's axis, not off it.
        side_window_m: Half-width along z of the window that measures that extent.
        max_align_rad: With normals, the largest turn [rad] of a grasp about its approach that
            brings the closing direction onto the contacts' median normals (0 = off; see
            :attr:`RefinedGrasps.rotations`). 20 deg: on the dev rounds of 2026-12-25 it cleared
            more objects than none (DR +1.9 / +3.4 points, packed / pile) at a level GSR; 35 deg
            cleared fewer than 20.
        hand: Finger geometry (height of the slab, pad length).
    """

    min_gap_m: float = 0.0025
    max_gap_m: float = 0.010
    max_depth_shift_m: float = 0.015
    contact_band_m: float = 0.003
    max_span_m: float = 0.074
    min_points: int = 10
    min_quality: float = 0.5
    max_side_shift_m: float = 0.02
    side_window_m: float = 0.05
    max_align_rad: float = 0.35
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
        rotations: (G, 3, 3) gripper frames: the input ones, or with ``max_align_rad`` and
            normals, each turned about its approach x by the angle (clamped) that takes the
            closing axis y onto the contacts' median normals in the y-z plane. The other
            fields describe the input frames: refine again with these to re-measure.
    """

    positions_m: np.ndarray
    widths_m: np.ndarray
    contact_span_m: np.ndarray
    depth_shift_m: np.ndarray
    center_shift_m: np.ndarray
    points_in_slab: np.ndarray
    quality: np.ndarray
    reason: np.ndarray
    rotations: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(G,) bool: refinement found contacts on both sides and the width fits."""
        return self.reason == ""


def masked_row_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of the selected entries of every row, as ``np.ma.median`` computes it.

    Same values as ``np.ma.median(np.ma.masked_array(values, ~mask), axis=1).filled(np.nan)``
    (the middle value of the sorted selection, or the mean of the two middle ones), but only
    the selected entries are sorted (one ``lexsort`` by row, then value), which is many times
    faster when the selection is sparse, as the contact bands are.

    Args:
        values: (R, C) float array.
        mask: (R, C) bool, True = entry takes part.

    Returns:
        (R,) float64 medians; nan for a row without selected entries or with a selected nan.
    """
    values = np.asarray(values, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if values.ndim != 2 or mask.shape != values.shape:
        raise ValueError(f"values / mask: expected the same (R, C) shape, found {values.shape} and {mask.shape}")
    flat = np.flatnonzero(mask)  # row-major: grouped by row
    rows = flat // max(values.shape[1], 1)
    v = values.reshape(-1)[flat]
    v = v[np.lexsort((v, rows))]  # by row, then value (nan last)
    counts = np.bincount(rows, minlength=len(values))
    starts = np.cumsum(counts) - counts
    out = np.full(len(values), np.nan)
    ok = counts > 0
    lo, hi = (starts + (counts - 1) // 2)[ok], (starts + counts // 2)[ok]
    out[ok] = (0.0 + v[lo] + v[hi]) / 2.0  # numpy's sum starts at +0.0 (the sign of a zero median)
    out[rows[np.isnan(v)]] = np.nan  # a selected nan makes the median nan (rows is sorted: rows of v)
    return out


def refine_grasps(
    positions_m: np.ndarray,
    rotations: np.ndarray,
    widths_m: np.ndarray,
    object_points_m: np.ndarray | list[np.ndarray],
    object_index: np.ndarray | None = None,
    config: ContactRefinementConfig = ContactRefinementConfig(),
    object_normals: np.ndarray | list[np.ndarray] | None = None,
    max_pairs: int = 200_000,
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
        max_pairs: Grasp-point pairs held in memory at once.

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
    out_P, out_W, out_R = P.copy(), W.copy(), R.copy()
    span = np.full(G, np.nan)
    dshift, cshift = np.zeros(G), np.zeros(G)
    n_slab = np.zeros(G, dtype=np.int64)
    quality = np.full(G, np.nan)
    reason = np.full(G, "empty", dtype=object)
    half_h = hand.finger_height_m / 2
    x_lo = -hand.pad_half_length_m - cfg.max_depth_shift_m
    x_hi = hand.pad_half_length_m + cfg.max_depth_shift_m
    for k, cloud in enumerate(clouds):
        members = np.flatnonzero(idx == k)
        if len(members) == 0 or len(cloud) == 0:
            continue
        for sel in np.array_split(members, min(len(members), int(np.ceil(len(members) * len(cloud) / max_pairs)))):
            Rg = R[sel]
            # (g, N) coordinates of the points in the grasps' frames, one matrix product per axis
            qx, qy, qz = ((cloud @ Rg[:, :, c].T).T - np.einsum("gk,gk->g", P[sel], Rg[:, :, c])[:, None] for c in range(3))
            jaws = (np.abs(qy) <= W[sel][:, None] / 2 + cfg.max_gap_m) & (qx >= x_lo) & (qx <= x_hi)
            side = np.zeros(len(sel))
            if cfg.max_side_shift_m > 0:  # centre the pads on the object's extent along z
                between = jaws & (np.abs(qz) <= cfg.side_window_m)
                has = between.any(1)
                z_hi, z_lo = np.where(between, qz, -np.inf).max(1), np.where(between, qz, np.inf).min(1)
                z_mid = 0.5 * (np.where(has, z_hi, 0.0) + np.where(has, z_lo, 0.0))
                side = np.clip(z_mid, -cfg.max_side_shift_m, cfg.max_side_shift_m)
                qz = qz - side[:, None]
            inside = jaws & (np.abs(qz) <= half_h)
            n_slab[sel] = inside.sum(1)
            ok = n_slab[sel] >= cfg.min_points
            sel, qx, qy, inside, Rg, side = sel[ok], qx[ok], qy[ok], inside[ok], Rg[ok], side[ok]
            if not len(sel):
                continue
            y_left = np.where(inside, qy, -np.inf).max(1)
            y_right = np.where(inside, qy, np.inf).min(1)
            in_l = inside & (qy >= y_left[:, None] - cfg.contact_band_m)
            in_r = inside & (qy <= y_right[:, None] + cfg.contact_band_m)
            z_contact = 0.5 * ((qx * in_l).sum(1) / in_l.sum(1) + (qx * in_r).sum(1) / in_r.sum(1))
            if normals is not None:  # outward normals: +y at the left contact, -y at the right one
                ny = Rg[:, :, 1] @ normals[k].T  # (g, N) normals . y
                left_q = masked_row_median(ny, in_l)
                right_q = masked_row_median(-ny, in_r)
                quality[sel] = np.minimum(left_q, right_q)
                if cfg.max_align_rad > 0:  # the angle of each contact's normal from +-y, about x
                    nz = Rg[:, :, 2] @ normals[k].T
                    turn = 0.5 * (np.arctan2(masked_row_median(nz, in_l), left_q)
                                  + np.arctan2(-masked_row_median(nz, in_r), right_q))
                    turn = np.clip(np.nan_to_num(turn), -cfg.max_align_rad, cfg.max_align_rad)
                    c, s_ = np.cos(turn)[:, None], np.sin(turn)[:, None]
                    out_R[sel, :, 1] = c * Rg[:, :, 1] + s_ * Rg[:, :, 2]
                    out_R[sel, :, 2] = c * Rg[:, :, 2] - s_ * Rg[:, :, 1]
            s = y_left - y_right
            centre = 0.5 * (y_left + y_right)
            gap = 0.5 * (W[sel] - s)  # dW after re-centring (equal on both sides)
            width = s + 2.0 * np.clip(gap, cfg.min_gap_m, cfg.max_gap_m)
            shift = np.clip(z_contact, -cfg.max_depth_shift_m, cfg.max_depth_shift_m)
            out_P[sel] = P[sel] + centre[:, None] * Rg[:, :, 1] + shift[:, None] * Rg[:, :, 0] + side[:, None] * Rg[:, :, 2]
            out_W[sel], span[sel], dshift[sel], cshift[sel] = width, s, shift, centre
            reason[sel] = np.where(s > cfg.max_span_m, "too_wide", np.where(quality[sel] < cfg.min_quality, "not_antipodal", ""))
    return RefinedGrasps(out_P, out_W, span, dshift, cshift, n_slab, quality, reason, out_R)
