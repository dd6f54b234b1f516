"""GraspNet-1Billion-style grasp AP of ranked grasps against the true object models (stage:
the metric itself, on arrays; running policies over dataset items is :mod:`.grasp_ap`).

Protocol (one scene; all arrays in the WORLD frame, metres; gripper frame as in
:mod:`zerograsp_env.grasp`: x = approach, y = closing, z = x × y):

1. **Input.** The predicted grasps as GraspNet rows (N, 17) (score, width = hand opening,
   height, depth, rotation (9, row-major), translation ``t``, object id), ranked by the score in
   column 0 (ties keep the input order); the ground truth: per object its complete surface
   points (M, 3) with outward unit normals (M, 3); the table plane ``z = 0``. A grasp's TCP
   (centre between the finger pads) is ``t + (depth - PAD_HALF_LENGTH_M) * x``; its opening is
   the width clipped to [0, 0.08] m (plus ``APConfig.open_margin_m``, 0 by default).
2. **Selection.** Each grasp is attributed to the object whose true surface point is nearest to
   its TCP (policy-agnostic: the row's object-id column is ignored). Grasp-NMS per object on
   the TCPs (:func:`policy.grasp_nms.grasp_nms`: 3 cm, 30 deg, finger-swap symmetric), at most
   10 grasps per object (the best ones), then the best 50 overall by score.
3. **Success at friction mu.** A grasp succeeds when

   * it does not collide with the true models of ALL objects nor the table
     (:func:`zerograsp_env.hand.check_grasps` on every object's surface points, table at
     ``z = 0``; points between the fingers do not collide, they fill the grasp);
   * it is not empty: at least 10 surface points (of any object) lie between the fingers
     (``check_grasps``' ``empty`` flag);
   * it has two contacts on the attributed object: among its surface points in the pad region
     of the closing slab (gripper frame at the TCP: ``|x| <= pad_half_length_m`` (9.25 mm),
     ``|z| <= finger_height_m / 2``, ``|y| < opening / 2``) the LEFT contact is the point with
     the largest y (first touched by the +y finger), the RIGHT contact the point with the
     smallest y; there must be such points and ``y_left > y_right`` (two distinct sides);
   * it is force-closure at mu: with the contact line ``c`` and the outward unit normals
     ``n_left`` (at a well-placed left contact it points towards the +y finger) and
     ``n_right``, the quality ``q = min(n_left . c, -n_right . c)`` (1 for facing parallel
     faces, negative when a contact faces away) must satisfy ``q >= cos(atan(mu))``, i.e. both
     normals lie in the friction cone around the contact line. mu in (0.2, 0.4, ..., 1.2).
     ``c`` is the gripper's closing axis y by default (``APConfig.contact_line =
     "closing_axis"``): the jaws' line of action, as in GraspNet/Dex-Net, whose contacts both
     lie on the grasp axis, and as in the dataset's labels (:mod:`policy.data.object_labels`,
     step 5). ``"contact_points"`` uses ``c = unit(p_left - p_right)`` instead; with sampled
     surfaces that line is ill-conditioned: on a flat face every pad-region point is an
     extreme up to sampling noise, so ``c`` joins two arbitrary points of the two 18.5 x 20 mm
     pad patches (q = 0.92 across a randomly sampled, perfectly aligned 4 cm box), and a box
     turned slightly about the approach gets corner-to-corner contacts (q = 0.885 at 2 deg,
     0.83 at 10 deg, against 0.999 and 0.985 along the axis). On the test split's own valid
     label grasps it gives AP 22 where the axis gives 64 (first scene).

4. **Scores.** precision@k for k = 1..50 and each mu = successes among the top k / k; when
   fewer than k grasps were selected the missing ones count as FAILURES (conservative: a
   policy proposing 5 perfect grasps gets precision@50 = 0.1). AP = mean over k and mu, x100;
   AP0.8 / AP0.4 = mean over k at mu = 0.8 / 0.4, x100; per-mu APs as well. Over scenes: the
   mean of the scene values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from policy.grasp_nms import grasp_nms
from zerograsp_env.grasp import GRASPNET_ROW_SIZE
from zerograsp_env.hand import MAX_OPENING_M, PAD_HALF_LENGTH_M, HandGeometry, check_grasps

__all__ = [
    "FRICTION_COEFFICIENTS",
    "APConfig",
    "APSummary",
    "SceneGraspEvaluation",
    "attribute_grasps",
    "contact_quality",
    "evaluate_scene",
    "grasp_poses",
    "precision_at_k",
    "select_grasps",
    "summarize",
]

#: GraspNet-1Billion's friction coefficients.
FRICTION_COEFFICIENTS = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
_ORTHONORMAL_TOL = 1e-3
_CONTACT_LINES = ("closing_axis", "contact_points")


@dataclass(frozen=True)
class APConfig:
    """Parameters of the AP protocol (defaults: GraspNet-1Billion's; lengths in [m]).

    Attributes:
        friction_coefficients: The mu values of the force-closure test (AP averages over them).
        top_k: Grasps scored per scene (precision@k for k = 1..top_k).
        max_per_object: Grasps kept per object after NMS.
        nms_translation_m: Grasp-NMS translation radius (on the TCPs).
        nms_rotation_deg: Grasp-NMS rotation radius [deg].
        hand: Box model of the hand (collision test and pad region).
        table_height_m: Table plane height in the world; None skips the table test.
        table_clearance_m: Hand box corners must stay this far above the table.
        max_points_in_collision: Surface points tolerated inside the hand boxes.
        min_points_between_fingers: Fewer surface points between the fingers = empty grasp.
        open_margin_m: Added to each row's width to get the evaluated opening (the env's
            executor opens 0.01 m wider than the action width; 0 = the row width as is).
        contact_line: Direction ``c`` of the force-closure test: "closing_axis" = the gripper's
            y axis (the jaws' line of action, as in GraspNet/Dex-Net where both contacts lie on
            the grasp axis) or "contact_points" = ``unit(p_left - p_right)``.
    """

    friction_coefficients: tuple[float, ...] = FRICTION_COEFFICIENTS
    top_k: int = 50
    max_per_object: int = 10
    nms_translation_m: float = 0.03
    nms_rotation_deg: float = 30.0
    hand: HandGeometry = field(default_factory=HandGeometry)
    table_height_m: float | None = 0.0
    table_clearance_m: float = 0.003
    max_points_in_collision: int = 0
    min_points_between_fingers: int = 10
    open_margin_m: float = 0.0
    contact_line: str = "closing_axis"

    def __post_init__(self) -> None:
        if self.contact_line not in _CONTACT_LINES:
            raise ValueError(f"contact_line: expected one of {_CONTACT_LINES}, found {self.contact_line!r}")
        if self.top_k < 1 or self.max_per_object < 1:
            raise ValueError(f"top_k and max_per_object must be >= 1, found {self.top_k}, {self.max_per_object}")
        if not self.friction_coefficients:
            raise ValueError("friction_coefficients: expected at least one mu, found none")


@dataclass
class SceneGraspEvaluation:
    """The AP evaluation of one scene. K = selected grasps (<= top_k), F = friction coefficients.

    Attributes:
        selected_index: (K,) int64 indices into the input rows, best first.
        rows: (K, 17) the selected GraspNet rows (world frame), best first.
        tcp_positions_m: (K, 3) their TCPs [m].
        object_index: (K,) int64 attributed object (index into the ground-truth list).
        collides: (K,) bool, collides with an object or the table.
        empty: (K,) bool, fewer than ``min_points_between_fingers`` points between the fingers.
        has_contacts: (K,) bool, both pad contacts found on the attributed object.
        quality: (K,) float64 force-closure quality q (NaN without contacts).
        success: (K, F) bool, success per friction coefficient.
        precision_at_k: (top_k, F) float64 precision@k (k = 1..top_k) per mu, in [0, 1].
        friction_coefficients: (F,) float64.
        ap_per_mu: (F,) float64 mean over k of precision@k, x100.
        ap: Mean over k and mu, x100.
        ap_08: AP at mu = 0.8 (NaN if 0.8 is not evaluated), x100.
        ap_04: AP at mu = 0.4 (NaN if 0.4 is not evaluated), x100.
        num_input: Rows given.
        num_after_nms: Rows left after grasp-NMS (before the per-object and top-k caps).
    """

    selected_index: np.ndarray
    rows: np.ndarray
    tcp_positions_m: np.ndarray
    object_index: np.ndarray
    collides: np.ndarray
    empty: np.ndarray
    has_contacts: np.ndarray
    quality: np.ndarray
    success: np.ndarray
    precision_at_k: np.ndarray
    friction_coefficients: np.ndarray
    ap_per_mu: np.ndarray
    ap: float
    ap_08: float
    ap_04: float
    num_input: int
    num_after_nms: int

    def failure_reasons(self) -> list[str]:
        """(K,) why each selected grasp fails at the largest mu: "collision", "empty",
        "no_contact", "friction", or "ok"."""
        out = []
        for i in range(len(self.selected_index)):
            if self.collides[i]:
                out.append("collision")
            elif self.empty[i]:
                out.append("empty")
            elif not self.has_contacts[i]:
                out.append("no_contact")
            elif not self.success[i, -1]:
                out.append("friction")
            else:
                out.append("ok")
        return out

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-grasp arrays except successes per mu)."""
        reasons = self.failure_reasons()
        return {
            "ap": self.ap,
            "ap_08": self.ap_08,
            "ap_04": self.ap_04,
            "ap_per_mu": {f"{m:g}": float(a) for m, a in zip(self.friction_coefficients, self.ap_per_mu)},
            "num_input": self.num_input,
            "num_after_nms": self.num_after_nms,
            "num_evaluated": len(self.selected_index),
            "successes_per_mu": {f"{m:g}": int(s) for m, s in zip(self.friction_coefficients, self.success.sum(axis=0))},
            "failure_reasons": {r: reasons.count(r) for r in ("ok", "collision", "empty", "no_contact", "friction")},
        }


@dataclass
class APSummary:
    """Scene-averaged AP (each value the mean of the scene values).

    Attributes:
        ap, ap_08, ap_04: x100.
        ap_per_mu: (F,) x100.
        precision_at_k: (top_k, F) mean precision@k.
        friction_coefficients: (F,).
        num_scenes: Scenes averaged.
    """

    ap: float
    ap_08: float
    ap_04: float
    ap_per_mu: np.ndarray
    precision_at_k: np.ndarray
    friction_coefficients: np.ndarray
    num_scenes: int

    def to_dict(self) -> dict:
        return {
            "ap": self.ap,
            "ap_08": self.ap_08,
            "ap_04": self.ap_04,
            "ap_per_mu": {f"{m:g}": float(a) for m, a in zip(self.friction_coefficients, self.ap_per_mu)},
            "precision_at_k": self.precision_at_k.tolist(),
            "num_scenes": self.num_scenes,
        }


# ------------------------------------------------------------------------------ geometry
def _check_rows(rows: np.ndarray) -> np.ndarray:
    g = np.asarray(rows, dtype=float)
    if g.ndim == 1 and g.size == 0:
        g = g.reshape(0, GRASPNET_ROW_SIZE)
    if g.ndim != 2 or g.shape[1] != GRASPNET_ROW_SIZE:
        raise ValueError(f"grasp rows: expected shape (N, {GRASPNET_ROW_SIZE}), found {np.shape(rows)}")
    if not np.all(np.isfinite(g[:, :16])):
        bad = np.flatnonzero(~np.all(np.isfinite(g[:, :16]), axis=1))
        raise ValueError(f"grasp rows: expected finite values, found NaN/Inf in rows {bad[:10].tolist()}")
    return g


def grasp_poses(rows: np.ndarray, open_margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TCPs, gripper frames and openings of GraspNet rows.

    Args:
        rows: (N, 17) GraspNet rows (world frame).
        open_margin_m: Added to the width before clipping to [0, 0.08] m.

    Returns:
        tcp (N, 3) [m] = ``t + (depth - PAD_HALF_LENGTH_M) * x``; rotations (N, 3, 3) (columns
        approach, closing, normal); openings (N,) [m].

    Raises:
        ValueError: Not (N, 17), non-finite values, or rotations that are not proper
            orthonormal (tolerance 1e-3).
    """
    g = _check_rows(rows)
    R = g[:, 4:13].reshape(-1, 3, 3)
    if len(R):
        err = np.abs(np.einsum("nki,nkj->nij", R, R) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero((err > _ORTHONORMAL_TOL) | (np.linalg.det(R) < 0))
        if len(bad):
            raise ValueError(
                f"grasp rows: expected proper orthonormal rotations (columns approach, closing, normal), "
                f"found {len(bad)} that are not, e.g. row {int(bad[0])}"
            )
    tcp = g[:, 13:16] + (g[:, 3:4] - PAD_HALF_LENGTH_M) * R[:, :, 0]
    opening = np.clip(g[:, 1] + open_margin_m, 0.0, MAX_OPENING_M)
    return tcp, R, opening


def _check_objects(object_points: Sequence[np.ndarray], object_normals: Sequence[np.ndarray] | None):
    pts = [np.asarray(p, dtype=float) for p in object_points]
    for i, p in enumerate(pts):
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"object_points[{i}]: expected shape (M, 3), found {p.shape}")
    if object_normals is None:
        return pts, None
    nrm = [np.asarray(n, dtype=float) for n in object_normals]
    if len(nrm) != len(pts):
        raise ValueError(f"object_normals: expected {len(pts)} arrays (one per object), found {len(nrm)}")
    for i, (p, n) in enumerate(zip(pts, nrm)):
        if n.shape != p.shape:
            raise ValueError(f"object_normals[{i}]: expected shape {p.shape} (as its points), found {n.shape}")
    return pts, nrm


def attribute_grasps(tcp_m: np.ndarray, object_points: Sequence[np.ndarray]) -> np.ndarray:
    """(N,) int64 index of the object whose surface point is nearest to each TCP (-1: no objects).

    Args:
        tcp_m: (N, 3) TCP positions [m].
        object_points: Per object its surface points (M_i, 3), same frame.
    """
    tcp = np.asarray(tcp_m, dtype=float)
    if tcp.ndim != 2 or tcp.shape[1] != 3:
        raise ValueError(f"tcp_m: expected shape (N, 3), found {tcp.shape}")
    pts, _ = _check_objects(object_points, None)
    sizes = [len(p) for p in pts]
    if len(tcp) == 0 or sum(sizes) == 0:
        return np.full(len(tcp), -1, dtype=np.int64)
    owner = np.repeat(np.arange(len(pts)), sizes)
    _, idx = cKDTree(np.concatenate(pts)).query(tcp, k=1)
    return owner[idx].astype(np.int64)


def select_grasps(
    tcp_m: np.ndarray, rotations: np.ndarray, scores: np.ndarray, object_index: np.ndarray, config: APConfig = APConfig()
) -> tuple[np.ndarray, int]:
    """Grasp-NMS per object, at most ``max_per_object`` per object, then the best ``top_k``.

    Args:
        tcp_m: (N, 3) TCPs [m]; rotations: (N, 3, 3); scores: (N,); object_index: (N,).

    Returns:
        (K,) int64 indices, best score first (ties: input order), and the count after NMS.
    """
    keep = grasp_nms(tcp_m, rotations, scores, object_index, config.nms_translation_m, config.nms_rotation_deg)
    per_object: dict[int, int] = {}
    out = []
    for i in keep:
        o = int(np.asarray(object_index)[i])
        if per_object.get(o, 0) >= config.max_per_object:
            continue
        per_object[o] = per_object.get(o, 0) + 1
        out.append(int(i))
        if len(out) >= config.top_k:
            break
    return np.asarray(out, dtype=np.int64), len(keep)


def contact_quality(
    tcp_m: np.ndarray,
    rotations: np.ndarray,
    openings_m: np.ndarray,
    points_m: np.ndarray,
    normals: np.ndarray,
    hand: HandGeometry | None = None,
    contact_line: str = "closing_axis",
) -> tuple[np.ndarray, np.ndarray]:
    """Force-closure quality of G grasps on ONE object's surface (see the module docstring, 3).

    Args:
        tcp_m: (G, 3) TCPs [m]; rotations: (G, 3, 3) gripper frames; openings_m: (G,) [m].
        points_m: (M, 3) the object's surface points [m]; normals: (M, 3) outward normals.
        hand: Pad size (``pad_half_length_m``, ``finger_height_m``); default :class:`HandGeometry`.
        contact_line: "closing_axis" (c = gripper y) or "contact_points" (c = unit(p_left - p_right)).

    Returns:
        quality (G,) float64 ``min(n_left . c, -n_right . c)`` (NaN without contacts) and
        has_contacts (G,) bool.
    """
    P = np.asarray(tcp_m, dtype=float).reshape(-1, 3)
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    W = np.broadcast_to(np.asarray(openings_m, dtype=float), (len(P),))
    if contact_line not in _CONTACT_LINES:
        raise ValueError(f"contact_line: expected one of {_CONTACT_LINES}, found {contact_line!r}")
    hand = HandGeometry() if hand is None else hand
    pts, nrm = _check_objects([points_m], [normals])
    pts, nrm = pts[0], nrm[0]
    if len(R) != len(P):
        raise ValueError(f"rotations: expected ({len(P)}, 3, 3), found {np.shape(rotations)}")
    quality = np.full(len(P), np.nan)
    has = np.zeros(len(P), dtype=bool)
    if len(P) == 0 or len(pts) == 0:
        return quality, has
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = nrm / np.maximum(ln, 1e-12)
    tree = cKDTree(pts)
    hx, hz = hand.pad_half_length_m, hand.finger_height_m / 2
    radii = np.sqrt(hx**2 + hz**2 + (W / 2) ** 2) + 1e-9
    for g, idx in enumerate(tree.query_ball_point(P, radii)):
        if len(idx) < 2:
            continue
        idx = np.sort(np.asarray(idx))  # deterministic tie-breaking: the lowest point index
        q = (pts[idx] - P[g]) @ R[g]  # gripper frame
        inside = (np.abs(q[:, 0]) <= hx) & (np.abs(q[:, 2]) <= hz) & (np.abs(q[:, 1]) < W[g] / 2)
        if inside.sum() < 2:
            continue
        sel, y = idx[inside], q[inside, 1]
        li, ri = sel[np.argmax(y)], sel[np.argmin(y)]
        if not y.max() > y.min():
            continue
        if contact_line == "closing_axis":
            c = R[g][:, 1] / np.linalg.norm(R[g][:, 1])
        else:
            c = pts[li] - pts[ri]
            c /= np.linalg.norm(c)
        quality[g] = min(float(nrm[li] @ c), float(-nrm[ri] @ c))
        has[g] = True
    return quality, has


def precision_at_k(success: np.ndarray, top_k: int = 50) -> np.ndarray:
    """(top_k, F) precision@k of a ranked (K, F) success matrix; missing grasps count as failures."""
    s = np.asarray(success, dtype=bool)
    if s.ndim != 2:
        raise ValueError(f"success: expected shape (K, F), found {s.shape}")
    padded = np.zeros((top_k, s.shape[1]))
    n = min(top_k, len(s))
    padded[:n] = s[:n]
    return np.cumsum(padded, axis=0) / np.arange(1, top_k + 1)[:, None]


def _mu_ap(ap_per_mu: np.ndarray, mus: np.ndarray, mu: float) -> float:
    hit = np.flatnonzero(np.isclose(mus, mu))
    return float(ap_per_mu[hit[0]]) if len(hit) else float("nan")


def evaluate_scene(
    rows: np.ndarray,
    object_points: Sequence[np.ndarray],
    object_normals: Sequence[np.ndarray],
    config: APConfig = APConfig(),
) -> SceneGraspEvaluation:
    """AP of one scene's ranked grasps (module docstring, steps 1-4).

    Args:
        rows: (N, 17) predicted GraspNet rows in the world frame (N may be 0).
        object_points: Per object (M_i, 3) complete true surface points [m], world frame.
        object_normals: Per object (M_i, 3) outward unit normals, world frame.
        config: Protocol parameters.

    Raises:
        ValueError: Bad shapes (expected vs found), non-finite rows, non-orthonormal rotations.
    """
    g = _check_rows(rows)
    pts, nrm = _check_objects(object_points, object_normals)
    tcp, R, opening = grasp_poses(g, config.open_margin_m)
    obj = attribute_grasps(tcp, pts)
    sel, n_nms = select_grasps(tcp, R, g[:, 0], obj, config)
    tcp, R, opening, obj = tcp[sel], R[sel], opening[sel], obj[sel]
    K = len(sel)
    mus = np.asarray(config.friction_coefficients, dtype=float)
    collides = np.zeros(K, dtype=bool)
    empty = np.ones(K, dtype=bool)
    quality = np.full(K, np.nan)
    has = np.zeros(K, dtype=bool)
    if K:
        all_pts = np.concatenate(pts) if pts else np.zeros((0, 3))
        cr = check_grasps(
            tcp, R, opening, all_pts, hand=config.hand, table_height_m=config.table_height_m,
            table_clearance_m=config.table_clearance_m, max_points_in_collision=config.max_points_in_collision,
            min_points_between_fingers=config.min_points_between_fingers,
        )
        collides, empty = cr.collides.copy(), cr.empty.copy()
        for o in np.unique(obj[obj >= 0]):
            m = np.flatnonzero(obj == o)
            quality[m], has[m] = contact_quality(
                tcp[m], R[m], opening[m], pts[o], nrm[o], config.hand, config.contact_line
            )
    ok = ~collides & ~empty & has
    thresholds = np.cos(np.arctan(mus))
    with np.errstate(invalid="ignore"):
        success = ok[:, None] & (np.nan_to_num(quality, nan=-np.inf)[:, None] >= thresholds[None, :])
    prec = precision_at_k(success, config.top_k)
    ap_per_mu = 100.0 * prec.mean(axis=0)
    return SceneGraspEvaluation(
        selected_index=sel,
        rows=g[sel],
        tcp_positions_m=tcp,
        object_index=obj,
        collides=collides,
        empty=empty,
        has_contacts=has,
        quality=quality,
        success=success,
        precision_at_k=prec,
        friction_coefficients=mus,
        ap_per_mu=ap_per_mu,
        ap=float(ap_per_mu.mean()),
        ap_08=_mu_ap(ap_per_mu, mus, 0.8),
        ap_04=_mu_ap(ap_per_mu, mus, 0.4),
        num_input=len(g),
        num_after_nms=n_nms,
    )


def summarize(evaluations: Sequence[SceneGraspEvaluation]) -> APSummary:
    """Mean over scenes of AP, AP0.8, AP0.4, per-mu AP and precision@k (NaN for no scenes).

    Raises:
        ValueError: Scenes evaluated with different friction coefficients or top_k.
    """
    if not evaluations:
        return APSummary(float("nan"), float("nan"), float("nan"), np.zeros(0), np.zeros((0, 0)), np.zeros(0), 0)
    mus = evaluations[0].friction_coefficients
    shape = evaluations[0].precision_at_k.shape
    for e in evaluations:
        if e.precision_at_k.shape != shape or not np.allclose(e.friction_coefficients, mus):
            raise ValueError(f"evaluations: expected precision_at_k {shape} at mu {mus.tolist()}, found "
                             f"{e.precision_at_k.shape} at mu {e.friction_coefficients.tolist()}")
    return APSummary(
        ap=float(np.mean([e.ap for e in evaluations])),
        ap_08=float(np.mean([e.ap_08 for e in evaluations])),
        ap_04=float(np.mean([e.ap_04 for e in evaluations])),
        ap_per_mu=np.mean([e.ap_per_mu for e in evaluations], axis=0),
        precision_at_k=np.mean([e.precision_at_k for e in evaluations], axis=0),
        friction_coefficients=mus.copy(),
        num_scenes=len(evaluations),
    )
