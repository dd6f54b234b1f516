"""Per-object ground truth in the OBJECT frame: surface, SDF and analytic grasp labels.

Computed once per :class:`~zerograsp_env.objects.ObjectAsset` and reused by every scene the
object appears in (a scene only applies the object's pose with :meth:`GraspSet.transformed`).

Surface and SDF (:func:`surface_ground_truth`): area-weighted surface samples with their face
normals (outward), and SDF samples near the surface (gaussian offsets along the normals) plus
uniform samples in the expanded bounding box, signed NEGATIVE INSIDE.

Grasps (:func:`sample_grasp_candidates`), following the ZeroGrasp-11B recipe (surface points,
views x in-plane angles x depths, collision filter, force-closure quality), made efficient by
sampling contact PAIRS first instead of a 300-view grid around every point:

1. At a grasp point ``p`` (a subset of the dense surface points) with outward normal ``n``
   the closing direction is ``y = -n`` (the finger at ``p`` pushes along ``-n``). A ray from
   ``p`` along ``-n`` finds the opposite contact ``q`` (first hit, i.e. the other side of the
   wall); ``span = |q - p|``, contact centre ``c = (p + q) / 2``. Each antipodal pair thus costs
   one ray, and every surviving grasp has both contacts on the object by construction.
2. Approach directions: ``angles`` directions perpendicular to ``y``, ``x_k = cos(a_k) a + sin(a_k)
   b`` with ``a_k = phase + 2 pi k / angles`` (a random phase per point). GraspNet's 12 in-plane
   angles ``k pi / 12`` turn the gripper about its APPROACH axis, where the two-finger symmetry
   makes half a turn enough; here the turn is about the CLOSING axis, where approaching from
   ``x`` and from ``-x`` are different grasps, so the full circle is covered.
3. Depth, in the GraspNet convention (fingertips at ``t + depth * x``; ``t`` = centre between
   the fingertips at depth 0): ``t`` is put where the fingertips first touch the object when
   they descend along ``x`` through ``c``: ``t = c + s x`` with ``s`` the smallest approach
   coordinate (relative to ``c``) of the object's surface points inside the closing slab
   (``|y| < opening / 2``, ``|z| <= finger height / 2``), so ``s <= 0`` and ``t`` lies on the
   approach-side surface as in GraspNet. With depth ``d`` the contacts lie ``d + s`` behind the
   fingertips. The Panda touches only with its 18.5 mm rubber pads at the tips (the finger is
   recessed behind them), so a depth is kept only if the contacts lie on the pads, at least
   ``pad_edge_margin_m`` from either pad edge: ``margin <= d + s <= pad_length - margin``. Each
   (point, approach) keeps 1-2 of the 4 depths; a grasp whose contacts lie deeper than the
   largest depth allows (e.g. the far end of a long object) has none.
4. Collision: the hand boxes of :class:`~zerograsp_env.hand.HandGeometry` (opening =
   ``span + width_margin_m``) against the object's own dense surface points, no table. The test
   is fused with step 3, which already has every point in the (point, approach) frame: per box,
   the frontmost point inside the box's cross-section decides for all depths at once. It flags
   every grasp that :func:`~zerograsp_env.hand.check_grasps` (``max_points_in_collision=0``)
   flags, plus those with points behind a box's back face (conservative: on the built-in
   objects the kept sets are identical but for ~1 % of the grasps of the ring, cup and
   dumbbell, with surface points in the 2.4 mm strip between the pad plane and the finger body
   behind a pad); about 7x faster than calling it on the ~4000 (point, approach, depth) grasps
   of a 5 cm cube with 4096 points.
5. Force closure: quality ``q = min(n_L . c_LR, n_R . c_LR)`` with ``c_LR = y`` the unit contact
   line from ``p`` to ``q``, ``n_L = -n_p`` (inward at ``p``) and ``n_R = n_q`` (outward at
   ``q``), so that ``q = 1`` for facing parallel faces, clipped to [0, 1];
   the grasp is force-closure at friction ``mu`` iff ``q >= cos(atan(mu))`` (both normals inside
   the friction cone of the contact line). ``min_friction`` = smallest ``mu`` of
   ``friction_coefficients`` that passes. Only grasps passing at the largest ``mu`` are kept.

All arrays are in the object frame (origin at the centre of mass), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import GRASPNET_ROW_SIZE
from zerograsp_env.hand import MAX_OPENING_M, PAD_HALF_LENGTH_M, HandGeometry
from zerograsp_env.objects import ObjectAsset

__all__ = [
    "ObjectLabelConfig",
    "GraspSet",
    "ObjectGroundTruth",
    "sample_surface",
    "signed_distance_m",
    "surface_ground_truth",
    "sample_grasp_candidates",
    "object_ground_truth",
]

#: GraspNet's gripper "height" column (finger size along z) [m].
_GRASPNET_HEIGHT_M = 0.02
#: Grasp points processed at once (memory: chunk x angles x N floats per array).
_CHUNK = 16
#: Rays start this far inside the surface so they do not hit their own triangle [m].
_RAY_OFFSET_M = 1e-5


@dataclass(frozen=True)
class ObjectLabelConfig:
    """How object labels are sampled.

    Attributes:
        surface_points: Dense surface samples (points + normals). 4096 points space about
            sqrt(area / N): 1.7 mm on a 5 cm cube, 4 mm on a 10x10x4 cm box, 8 mm on a 20 cm
            cube (use more for objects that large and 1 cm F1).
        sdf_samples: SDF samples per object.
        sdf_band_m: Near-surface SDF samples are offset along the normal by N(0, band / 2)
            clipped to +-band [m]; the box samples cover the bounding box grown by the band.
        sdf_near_fraction: Share of SDF samples near the surface (the rest uniform in the box).
        grasp_points: Surface points (a subset of the dense ones) where grasps are sampled.
        angles: Approach directions per point, evenly spaced about the closing axis.
        depths_m: GraspNet depths tried [m] (fingertips at ``t + depth * approach``).
        friction_coefficients: Friction coefficients of the force-closure test (AP protocol).
        max_width_m: Hand opening [m]; spans above ``max_width_m - width_margin_m`` are dropped.
        min_width_m: Spans below this are dropped (ray grazing its own surface) [m].
        width_margin_m: Opening beyond the span for the collision check [m] (5 mm per side).
        pad_edge_margin_m: Contacts must lie this far inside the pad's ends [m].
        hand: Box model of the hand for the collision check.
    """

    surface_points: int = 16384
    sdf_samples: int = 4096
    sdf_band_m: float = 0.02
    sdf_near_fraction: float = 0.75
    grasp_points: int = 256
    angles: int = 12
    depths_m: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)
    friction_coefficients: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    max_width_m: float = MAX_OPENING_M
    min_width_m: float = 0.001
    width_margin_m: float = 0.01
    pad_edge_margin_m: float = 0.002
    hand: HandGeometry = field(default_factory=HandGeometry)

    def __post_init__(self) -> None:
        for name in ("surface_points", "sdf_samples", "grasp_points", "angles"):
            if getattr(self, name) < 1:
                raise ZeroGraspError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.depths_m or min(self.depths_m) <= 0.0:
            raise ZeroGraspError(f"depths_m must be positive depths [m], got {self.depths_m}")
        if not self.friction_coefficients or min(self.friction_coefficients) <= 0.0:
            raise ZeroGraspError(
                f"friction_coefficients must be positive, got {self.friction_coefficients}"
            )
        if not 0.0 < self.sdf_near_fraction <= 1.0 or self.sdf_band_m <= 0.0:
            raise ZeroGraspError(
                f"need 0 < sdf_near_fraction <= 1 and sdf_band_m > 0, got "
                f"{self.sdf_near_fraction}, {self.sdf_band_m}"
            )
        if not 0.0 <= self.min_width_m < self.max_width_m - self.width_margin_m:
            raise ZeroGraspError(
                f"need 0 <= min_width_m < max_width_m - width_margin_m, got {self.min_width_m}, "
                f"{self.max_width_m}, {self.width_margin_m}"
            )
        if not 0.0 <= self.pad_edge_margin_m < self.hand.pad_half_length_m:
            raise ZeroGraspError(
                f"pad_edge_margin_m must be in [0, {self.hand.pad_half_length_m}), got "
                f"{self.pad_edge_margin_m}"
            )


@dataclass
class GraspSet:
    """G parallel-jaw grasps in one frame (the object frame unless transformed).

    Attributes:
        centers_m: (G, 3) float64 GraspNet grasp points ``t`` [m] (NOT the TCP): centre between
            the fingertips at depth 0; see :meth:`tcp_positions`.
        rotations: (G, 3, 3) float64 gripper frames; columns x approach, y closing, z = x × y.
        widths_m: (G,) float64 contact span, distance between the two contacts [m] (the hand
            opening before closing must be larger, see :meth:`to_graspnet_rows`).
        depths_m: (G,) float64 GraspNet depth [m]: fingertips at ``t + depth * x``.
        quality: (G,) float64 ``min(n_L . c_LR, n_R . c_LR)`` in [0, 1] (1 = facing contacts).
        min_friction: (G,) float64 smallest friction coefficient of the config at which the
            grasp is force-closure; inf if none.
        point_index: (G,) int64 index of the surface point (``ObjectGroundTruth.points_m``)
            the grasp was sampled from.
        physics_ok: (G,) int8 physics validation: 1 held, 0 dropped, -1 not validated.
    """

    centers_m: np.ndarray
    rotations: np.ndarray
    widths_m: np.ndarray
    depths_m: np.ndarray
    quality: np.ndarray
    min_friction: np.ndarray
    point_index: np.ndarray
    physics_ok: np.ndarray

    def __post_init__(self) -> None:
        g = len(self.centers_m)
        expected = {
            "centers_m": (g, 3), "rotations": (g, 3, 3), "widths_m": (g,), "depths_m": (g,),
            "quality": (g,), "min_friction": (g,), "point_index": (g,), "physics_ok": (g,),
        }
        for name, shape in expected.items():
            found = np.shape(getattr(self, name))
            if found != shape:
                raise ValueError(f"GraspSet.{name}: expected shape {shape}, found {found}")

    def __len__(self) -> int:
        return len(self.centers_m)

    @staticmethod
    def empty() -> "GraspSet":
        """A set of zero grasps."""
        return GraspSet(
            np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0), np.zeros(0),
            np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int8),
        )

    def subset(self, mask_or_index: np.ndarray) -> "GraspSet":
        """The grasps selected by a boolean mask (G,) or an index array."""
        k = np.asarray(mask_or_index)
        return GraspSet(
            self.centers_m[k], self.rotations[k], self.widths_m[k], self.depths_m[k],
            self.quality[k], self.min_friction[k], self.point_index[k], self.physics_ok[k],
        )

    def transformed(self, T: np.ndarray) -> "GraspSet":
        """The same grasps in another frame: ``T`` (4, 4) maps this frame to the new one."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T: expected shape (4, 4), found {T.shape}")
        R, p = T[:3, :3], T[:3, 3]
        return GraspSet(
            self.centers_m @ R.T + p, np.einsum("ij,gjk->gik", R, self.rotations),
            self.widths_m.copy(), self.depths_m.copy(), self.quality.copy(),
            self.min_friction.copy(), self.point_index.copy(), self.physics_ok.copy(),
        )

    def tcp_positions(self) -> np.ndarray:
        """(G, 3) TCP positions [m] (centre between the pads): ``t + (depth - PAD_HALF_LENGTH_M) x``."""
        return self.centers_m + (self.depths_m - PAD_HALF_LENGTH_M)[:, None] * self.rotations[:, :, 0]

    def openings_m(self, width_margin_m: float = 0.01) -> np.ndarray:
        """(G,) hand opening before closing [m]: span + margin, at most ``MAX_OPENING_M``."""
        return np.minimum(self.widths_m + width_margin_m, MAX_OPENING_M)

    def to_graspnet_rows(
        self, object_id: int, score: np.ndarray | None = None, width_margin_m: float = 0.01
    ) -> np.ndarray:
        """GraspNet-1Billion rows (G, 17) float64.

        Layout: score, width, height (0.02), depth, rotation (9, row-major), t (3), object id.
        ``width`` is the hand OPENING (:meth:`openings_m`), as in GraspNet and the env action,
        so :func:`zerograsp_env.grasp.actions_from_graspnet_array` turns a row into an action
        that opens the hand ``width_margin_m`` wider than the contacts (0 = the span itself).

        Args:
            object_id: Written in the last column.
            score: (G,) scores; default ``quality``.
            width_margin_m: Opening beyond the contact span [m].
        """
        s = self.quality if score is None else np.asarray(score, dtype=float)
        if s.shape != (len(self),):
            raise ValueError(f"score: expected shape ({len(self)},), found {s.shape}")
        rows = np.zeros((len(self), GRASPNET_ROW_SIZE))
        rows[:, 0] = s
        rows[:, 1] = self.openings_m(width_margin_m)
        rows[:, 2] = _GRASPNET_HEIGHT_M
        rows[:, 3] = self.depths_m
        rows[:, 4:13] = self.rotations.reshape(-1, 9)
        rows[:, 13:16] = self.centers_m
        rows[:, 16] = object_id
        return rows


@dataclass
class ObjectGroundTruth:
    """Everything the dataset stores per object, in the object frame.

    Attributes:
        points_m: (N, 3) float32 surface points [m].
        normals: (N, 3) float32 unit outward normals.
        sdf_points_m: (M, 3) float32 SDF query points [m].
        sdf_m: (M,) float32 signed distance [m], negative inside.
        grasps: Analytic grasp candidates (collision-free, force-closure at the largest mu).
    """

    points_m: np.ndarray
    normals: np.ndarray
    sdf_points_m: np.ndarray
    sdf_m: np.ndarray
    grasps: GraspSet


def sample_surface(
    asset: ObjectAsset, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples: points (count, 3) float64 [m] and face normals (count, 3)."""
    mesh = asset.trimesh()
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(1 << 31)))
    return np.asarray(points, dtype=float), np.asarray(mesh.face_normals[face_index], dtype=float)


def signed_distance_m(asset: ObjectAsset, points_m: np.ndarray) -> np.ndarray:
    """(M,) float64 signed distance [m] of (M, 3) points to the surface, NEGATIVE inside.

    trimesh returns positive inside; the sign is flipped here. Inside/outside comes from ray
    tests, so it is only meaningful for closed surfaces.
    """
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    return -np.asarray(trimesh.proximity.signed_distance(asset.trimesh(), pts), dtype=float)


def surface_ground_truth(
    asset: ObjectAsset, config: ObjectLabelConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Surface points, normals, SDF points and SDF of an object (object frame).

    Returns:
        points (N, 3), normals (N, 3), sdf_points (M, 3), sdf (M,), all float32, [m]; the SDF
        is negative inside (trimesh's positive-inside sign flipped).
    """
    points, normals = sample_surface(asset, config.surface_points, rng)
    m = config.sdf_samples
    n_near = int(round(m * config.sdf_near_fraction))
    band = config.sdf_band_m
    pick = rng.integers(0, len(points), n_near)
    offsets = np.clip(rng.normal(0.0, band / 2, n_near), -band, band)
    near = points[pick] + offsets[:, None] * normals[pick]
    lo = asset.vertices_m.min(axis=0) - band
    hi = asset.vertices_m.max(axis=0) + band
    box = rng.uniform(lo, hi, (m - n_near, 3))
    sdf_points = np.concatenate([near, box])
    sdf = signed_distance_m(asset, sdf_points)
    f32 = np.float32
    return points.astype(f32), normals.astype(f32), sdf_points.astype(f32), sdf.astype(f32)


def sample_grasp_candidates(
    asset: ObjectAsset,
    config: ObjectLabelConfig,
    rng: np.random.Generator,
    surface: tuple[np.ndarray, np.ndarray] | None = None,
) -> GraspSet:
    """Analytic grasp candidates of one object (object frame); algorithm in the module docstring.

    Args:
        asset: The object.
        config: Sampling parameters.
        rng: Source of randomness (grasp points, approach phases; surface if not given).
        surface: Dense (points (N, 3), outward normals (N, 3)) [m] from
            :func:`surface_ground_truth`; they are the collision obstacles and the grasp points
            are drawn from them (``point_index`` indexes them). Sampled here if None.

    Returns:
        The grasps that passed the collision and force-closure tests, ``physics_ok = -1``.
    """
    if surface is None:
        surface = sample_surface(asset, config.surface_points, rng)
    points = np.asarray(surface[0], dtype=float)
    normals = np.asarray(surface[1], dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"surface: expected two (N, 3) arrays, found {points.shape}, {normals.shape}")
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    mesh = asset.trimesh()
    hand = config.hand

    # 1. Antipodal contact pairs: one inward ray per grasp point.
    index = rng.choice(len(points), size=min(config.grasp_points, len(points)), replace=False)
    p, n_p = points[index], normals[index]
    locations, ray_id, tri_id = mesh.ray.intersects_location(
        p - _RAY_OFFSET_M * n_p, -n_p, multiple_hits=False
    )
    if len(ray_id) == 0:
        return GraspSet.empty()
    index, p, n_p = index[ray_id], p[ray_id], n_p[ray_id]
    q = np.asarray(locations, dtype=float)
    n_q = np.asarray(mesh.face_normals[tri_id], dtype=float)
    span = np.linalg.norm(q - p, axis=1)
    keep = (span >= config.min_width_m) & (span <= config.max_width_m - config.width_margin_m)
    y = -n_p
    # q = min(n_L . c_LR, n_R . c_LR) with c_LR = y: the outward normal at p is -y ideally.
    quality = np.clip(np.minimum(-(n_p * y).sum(1), (n_q * y).sum(1)), 0.0, 1.0)
    mu = np.sort(np.asarray(config.friction_coefficients, dtype=float))
    keep &= quality >= np.cos(np.arctan(mu[-1]))
    index, p, q, y, span, quality = index[keep], p[keep], q[keep], y[keep], span[keep], quality[keep]
    P = len(p)
    if P == 0:
        return GraspSet.empty()
    centre = 0.5 * (p + q)

    # 2. Approach directions perpendicular to y, a random phase per point.
    ref = np.eye(3)[np.argmin(np.abs(y), axis=1)]
    a = ref - (ref * y).sum(1, keepdims=True) * y
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(y, a)
    K = config.angles
    phi = rng.uniform(0.0, 2 * np.pi / K, P)[:, None] + 2 * np.pi * np.arange(K)[None, :] / K
    x = np.cos(phi)[..., None] * a[:, None] + np.sin(phi)[..., None] * b[:, None]  # (P, K, 3)
    z = np.cross(x, np.broadcast_to(y[:, None], x.shape))

    # 3.+4. Per (point, approach), from the dense points in the contact frame (u along x, v along
    # y, w along z, origin c): the grasp point offset s, and for every hand box j the frontmost
    # point of its footprint (the points whose (v, w) fall inside the box's cross-section).
    opening = span + config.width_margin_m
    boxes = np.stack([hand.boxes(o) for o in opening])  # (P, B, 2, 3) in the TCP frame (B = 6)
    n_box = boxes.shape[1]
    s = np.empty((P, K))
    front = np.empty((P, n_box, K))
    for i0 in range(0, P, _CHUNK):
        i1 = min(P, i0 + _CHUNK)
        rel = points[None] - centre[i0:i1, None]  # (c, N, 3)
        u = np.einsum("cnj,ckj->ckn", rel, x[i0:i1])  # (c, K, N)
        w = np.einsum("cnj,ckj->ckn", rel, z[i0:i1])  # (c, K, N)
        v = np.einsum("cnj,cj->cn", rel, y[i0:i1])[:, None, :]  # (c, 1, N)
        slab = (np.abs(v) < opening[i0:i1, None, None] / 2) & (np.abs(w) <= hand.finger_height_m / 2)
        s[i0:i1] = np.min(np.where(slab, u, np.inf), axis=2)
        b = boxes[i0:i1, :, :, None, None, :]  # (c, B, 2, 1, 1, 3)
        for j in range(n_box):
            lo, hi = b[:, j, 0], b[:, j, 1]  # (c, 1, 1, 3)
            fp = (v >= lo[..., 1]) & (v <= hi[..., 1]) & (w >= lo[..., 2]) & (w <= hi[..., 2])
            front[i0:i1, j] = np.min(np.where(fp, u, np.inf), axis=2)
    s = np.minimum(s, 0.0)  # the contact centre itself is on the object (inf only if no point)
    depths = np.asarray(config.depths_m, dtype=float)
    behind_tip = depths[None, None, :] + s[..., None]  # (P, K, D): contacts behind the tips
    pad = 2 * hand.pad_half_length_m
    ok = (behind_tip >= config.pad_edge_margin_m) & (behind_tip <= pad - config.pad_edge_margin_m)
    # The TCP lies at u = a = s + d - pad_half; box j spans u <= a + its front face. A footprint
    # point not beyond the front face collides (as check_grasps with max_points_in_collision=0,
    # except that points behind a box's back face also count: conservative; behind the finger
    # body and the palm those points lie in the palm / wrist boxes anyway, behind a pad in the
    # finger body box unless they are within finger_body_inset_m of the pad plane).
    a_tcp = behind_tip - hand.pad_half_length_m  # (P, K, D)
    front_face = boxes[:, :, 1, 0]  # (P, B)
    hits = front[:, :, :, None] <= a_tcp[:, None] + front_face[:, :, None, None]  # (P, B, K, D)
    ok &= ~hits.any(axis=1)
    ip, ik, idp = np.nonzero(ok)
    if len(ip) == 0:
        return GraspSet.empty()
    X = x[ip, ik]
    R = np.stack([X, y[ip], z[ip, ik]], axis=2)  # columns x, y, z
    t = centre[ip] + s[ip, ik, None] * X
    d = depths[idp]

    # 5. Force closure per friction coefficient.
    qual = quality[ip]
    passes = qual[:, None] >= np.cos(np.arctan(mu))[None, :]
    min_friction = np.where(passes.any(1), mu[np.argmax(passes, axis=1)], np.inf)
    return GraspSet(
        centers_m=t, rotations=R, widths_m=span[ip], depths_m=d, quality=qual,
        min_friction=min_friction, point_index=index[ip].astype(np.int64),
        physics_ok=np.full(len(ip), -1, dtype=np.int8),
    )


def object_ground_truth(
    asset: ObjectAsset,
    config: ObjectLabelConfig = ObjectLabelConfig(),
    rng: np.random.Generator | None = None,
) -> ObjectGroundTruth:
    """Surface, SDF and analytic grasps of one object (object frame); seeded by ``rng``."""
    rng = np.random.default_rng(0) if rng is None else rng
    points, normals, sdf_points, sdf = surface_ground_truth(asset, config, rng)
    grasps = sample_grasp_candidates(asset, config, rng, surface=(points, normals))
    return ObjectGroundTruth(points, normals, sdf_points, sdf, grasps)
