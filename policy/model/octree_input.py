"""Per-object octrees in and out of the network: the bottom layer of :mod:`policy.model`.

Every object lives in its own cube of edge ``config.cube_size_m`` centred on the centre of the
bounding box of its observed (partial) points; the cube is axis-aligned with the CAMERA frame
(OpenCV axes), so a point maps to normalised coordinates by

    p_norm = (p_cam_m - center_m) / half_size_m          (strictly inside [-1, 1])

and an ocnn node key ``(x, y, z)`` at level ``d`` has the camera-frame centre
``center_m + half_size_m * ((xyz + 0.5) * 2**(1 - d) - 1)``.

* Input octree (from the object's masked depth points): per finest voxel the ocnn input feature
  ``"NLF"`` = [normal estimated from the depth points (PCA of the k nearest neighbours,
  oriented towards the camera) (3), local coordinates of the mean point within the voxel in
  [-0.5, 0.5] (3), rgb in [0, 1] (3)] -> 9 channels.
* Target octree (from the complete surface ``surface_points`` / ``surface_normals``): occupancy
  of every node at every level from ``latent_depth`` to ``depth``, and per non-empty finest voxel
  the SDF (voxel units), the normal, the graspness (evidence-weighted mean of the surface points'
  executed graspness) and the grasp attributes of the voxel's best point (highest executed
  ``best_score``, :data:`policy.data.scenes.POINT_LABEL_FIELDS`).

Objects of several scenes are merged into one ocnn batch (``ocnn.octree.merge_octrees``), in scene
order; :class:`OctreeBatch` keeps the per-object normalisation to map predictions back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import ocnn
import torch
import torch.nn.functional as F
from ocnn.octree import Octree, Points
from scipy.spatial import cKDTree

from zerograsp_env.errors import ZeroGraspError

from .config import ModelConfig

#: Columns of a per-point grasp label: ``len(policy.data.scenes.POINT_LABEL_FIELDS)`` (graspness,
#: evidence, best_score, quality, approach (3), closing (3), depth, width, min_friction; the
#: data layer sits above the model, so the count is repeated here and tested to match).
POINT_LABEL_COLUMNS = 13

__all__ = [
    "INPUT_CHANNELS",
    "INPUT_FEATURE",
    "TARGET_CHANNELS",
    "TARGET_FEATURE",
    "OctreeBatch",
    "SceneImage",
    "build_batch",
    "build_input_octree",
    "build_target_octree",
    "estimate_normals",
    "grow_octree",
    "node_centers_m",
    "object_center_m",
    "smallest_eigenvectors",
    "target_features",
]

#: ocnn input feature of the input octree: normal (3), local coordinates (3), rgb (3).
INPUT_FEATURE, INPUT_CHANNELS = "NLF", 9
#: ocnn input feature of the target octree (posterior encoder): normal (3), local coords (3);
#: :func:`target_features` appends the grasp targets to it (TARGET_CHANNELS in all).
TARGET_FEATURE = "NL"
#: Grasp targets the posterior sees per finest voxel: graspness, known (evidence > 0),
#: grasp_mask, quality, approach (3), closing (3), depth, width.
GRASP_TARGET_CHANNELS = 12
TARGET_CHANNELS = 6 + GRASP_TARGET_CHANNELS
#: Normalised points must lie in (-_LIMIT, _LIMIT) (ocnn: strictly inside [-1, 1]).
_LIMIT = 0.999


@dataclass
class SceneImage:
    """The image-level inputs of one scene (3D occlusion fields, image features).

    Attributes:
        depth_m: (H, W) float32 z-depth [m], 0 where unknown.
        segmentation: (H, W) int64 instance labels (0 = background / table).
        intrinsics: (3, 3) float64 camera matrix K.
        rgb: (3, H, W) float32 colour in [0, 1] for a model with ``use_image``, else None.
    """

    depth_m: torch.Tensor
    segmentation: torch.Tensor
    intrinsics: torch.Tensor
    rgb: torch.Tensor | None = None

    def to(self, device) -> SceneImage:
        """The image on ``device``."""
        return SceneImage(self.depth_m.to(device), self.segmentation.to(device), self.intrinsics.to(device),
                          None if self.rgb is None else self.rgb.to(device))


@dataclass
class OctreeBatch:
    """The objects of one or several scenes as merged ocnn octrees.

    Objects are ordered by scene; object ``i`` is batch index ``i`` of both octrees.

    Attributes:
        octree_in: Input octree (levels 0..depth, full up to latent_depth, neighbours built).
        octree_gt: Target octree, or None (inference).
        targets: None, or ``occupancy`` {level: (nnum_gt[level],) float32 in {0, 1}} and, per
            non-empty finest node of ``octree_gt`` (M nodes, in node order): ``sdf`` (M,) voxel
            units, ``normal`` (M, 3), ``graspness`` (M,) in [0, 1], ``grasp_evidence`` (M,)
            mean kernel weight of the tries near the voxel's points (0 = unknown),
            ``grasp_mask`` (M,) bool a successful try's grasp is the voxel's target,
            ``quality`` (M,) its neighbourhood success rate, ``approach`` (M, 3), ``closing``
            (M, 3) unit vectors (zero outside ``grasp_mask``),
            ``depth`` (M,) = depth_m / depth_scale_m, ``width`` (M,) = width_m / width_scale_m.
        centers_m: (O, 3) float32 cube centres in the camera frame [m].
        labels: (O,) int64 segmentation label of each object.
        scene_index: (O,) int64 index of each object's scene in ``images``.
        images: One :class:`SceneImage` per scene.
        object_ids: (O,) object ids (or "" where unknown).
        half_size_m: Half the cube edge [m].
    """

    octree_in: Octree
    octree_gt: Octree | None
    targets: dict | None
    centers_m: torch.Tensor
    labels: torch.Tensor
    scene_index: torch.Tensor
    images: list[SceneImage]
    object_ids: list[str]
    half_size_m: float

    @property
    def num_objects(self) -> int:
        return int(self.centers_m.shape[0])

    @property
    def num_scenes(self) -> int:
        return len(self.images)

    def to(self, device) -> OctreeBatch:
        """The batch on ``device`` (octrees, targets and images)."""
        def mv(x):
            if isinstance(x, dict):
                return {k: mv(v) for k, v in x.items()}
            return x.to(device)
        return OctreeBatch(
            self.octree_in.to(device), None if self.octree_gt is None else self.octree_gt.to(device),
            None if self.targets is None else mv(self.targets), self.centers_m.to(device),
            self.labels.to(device), self.scene_index.to(device),
            [im.to(device) for im in self.images],
            list(self.object_ids), self.half_size_m,
        )


def object_center_m(partial_points_m: np.ndarray) -> np.ndarray:
    """(3,) centre of the bounding box of an object's observed points (camera frame) [m]."""
    p = np.asarray(partial_points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"partial_points: expected shape (P>0, 3), found {p.shape}")
    return 0.5 * (p.min(0) + p.max(0))


def smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of symmetric 3 x 3 matrices, in closed form.

    The eigenvalue comes from the trigonometric solution of the characteristic cubic; its
    eigenvector is the longest cross product of two rows of ``cov - lambda I`` (both rows are
    orthogonal to it). Four times faster than a batched LAPACK ``eigh`` on 3 x 3 matrices.
    Where the smallest eigenvalue is (nearly) repeated the eigenvector is not unique and the
    cross products vanish: those matrices fall back to ``numpy.linalg.eigh``.

    Args:
        cov: (P, 3, 3) symmetric matrices (float64).

    Returns:
        (P, 3) float64 unit vectors (sign arbitrary).
    """
    c = np.asarray(cov, dtype=np.float64)
    a00, a11, a22, a01, a02, a12 = c[:, 0, 0], c[:, 1, 1], c[:, 2, 2], c[:, 0, 1], c[:, 0, 2], c[:, 1, 2]
    q = (a00 + a11 + a22) / 3
    p = np.sqrt(((a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2 * (a01 ** 2 + a02 ** 2 + a12 ** 2)) / 6)
    ps = np.where(p > 0, p, 1.0)
    b00, b11, b22, b01, b02, b12 = (a00 - q) / ps, (a11 - q) / ps, (a22 - q) / ps, a01 / ps, a02 / ps, a12 / ps
    det = b00 * (b11 * b22 - b12 ** 2) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    lam = q + 2 * p * np.cos(np.arccos(np.clip(det / 2, -1.0, 1.0)) / 3 + 2 * np.pi / 3)  # smallest root
    m = c - lam[:, None, None] * np.eye(3)
    cands = np.stack([np.cross(m[:, 0], m[:, 1]), np.cross(m[:, 0], m[:, 2]), np.cross(m[:, 1], m[:, 2])], 1)
    norm2 = np.einsum("pkj,pkj->pk", cands, cands)
    best = norm2.argmax(1)
    rows = np.arange(len(c))
    v, n2 = cands[rows, best], norm2[rows, best]
    # |cross| ~ (gap between the eigenvalues)^2: relative to p^2, below 1e-10 the direction is noise
    bad = ~(n2 > 1e-10 * p ** 4)
    v = v / np.sqrt(np.where(bad, 1.0, n2))[:, None]
    if bad.any():
        v[bad] = np.linalg.eigh(c[bad])[1][..., 0]
    return v


def estimate_normals(points_m: torch.Tensor, k: int) -> torch.Tensor:
    """Unit normals of an observed point cloud, oriented towards the camera.

    PCA of the ``k`` nearest neighbours (found with a KD-tree; smallest eigenvector of their
    covariance, :func:`smallest_eigenvectors`); the sign makes ``n . (0 - p) >= 0`` (the camera
    sits at the origin of the camera frame).

    Args:
        points_m: (P, 3) points in the camera frame [m].
        k: Neighbours per point (clipped to P).

    Returns:
        (P, 3) float32 normals.
    """
    pts = points_m.to(torch.float64).numpy()
    n_pts = pts.shape[0]
    if n_pts < 3:
        return F.normalize(-torch.from_numpy(pts), dim=1).float()
    k = min(k, n_pts)
    _, nn_idx = cKDTree(pts).query(pts, k=k, workers=-1)
    nn_idx = np.asarray(nn_idx, dtype=np.int64).reshape(n_pts, k)
    # neighbours as (3, k, P): the sums over the k neighbours are contiguous vector adds, in
    # neighbour order (the values of ``nb.mean(1)`` and ``einsum("pki,pkj->pij")`` on (P, k, 3))
    nb = np.ascontiguousarray(pts.T)[:, nn_idx.T]
    nb -= nb.sum(1, keepdims=True) / k
    cov = np.empty((n_pts, 3, 3))
    for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        cov[:, i, j] = cov[:, j, i] = (nb[i] * nb[j]).sum(0)
    n = smallest_eigenvectors(cov)
    away = np.einsum("pi,pi->p", n, pts) > 0
    n[away] = -n[away]
    return torch.from_numpy(n.astype(np.float32))


def _normalise(points_m: np.ndarray, center_m: np.ndarray, half_size_m: float) -> tuple[torch.Tensor, np.ndarray]:
    """Normalised points (K, 3) float32 strictly inside [-1, 1] and the kept mask (N,)."""
    p = (np.asarray(points_m, dtype=np.float64) - center_m) / half_size_m
    keep = np.all(np.abs(p) < _LIMIT, axis=1)
    return torch.from_numpy(p[keep].astype(np.float32)), keep


def build_input_octree(partial_points_m: np.ndarray, partial_colors: np.ndarray | None, center_m: np.ndarray, config: ModelConfig) -> Octree:
    """Single-object input octree (batch size 1, not yet merged, no neighbours).

    Args:
        partial_points_m: (P, 3) observed points in the camera frame [m].
        partial_colors: (P, 3) rgb in [0, 1], or None (zeros).
        center_m: (3,) cube centre [m].
        config: Model configuration (cube size, levels, normal_knn).
    """
    pts = np.asarray(partial_points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"partial_points: expected shape (P, 3), found {pts.shape}")
    cols = np.zeros_like(pts) if partial_colors is None else np.asarray(partial_colors, dtype=np.float64)
    if cols.shape != pts.shape:
        raise ValueError(f"partial_colors: expected shape {pts.shape}, found {cols.shape}")
    p_norm, keep = _normalise(pts, center_m, config.half_size_m)
    if len(p_norm) == 0:
        raise ZeroGraspError(f"no observed point lies inside the {config.cube_size_m} m cube")
    normals = estimate_normals(torch.from_numpy(pts[keep]), config.normal_knn)
    points = Points(p_norm, normals=normals, features=torch.from_numpy(cols[keep].astype(np.float32)))
    octree = Octree(config.depth, config.latent_depth, batch_size=1)
    octree.build_octree(points)
    return octree


def build_target_octree(surface_points_m: np.ndarray, surface_normals: np.ndarray, point_labels: np.ndarray | None,
                        center_m: np.ndarray, config: ModelConfig) -> tuple[Octree, dict]:
    """Single-object target octree and the per non-empty finest voxel targets.

    Args:
        surface_points_m: (N, 3) complete surface points in the camera frame [m].
        surface_normals: (N, 3) outward unit normals (camera frame).
        point_labels: (N, 13) per point grasp labels (``policy.data.scenes.POINT_LABEL_FIELDS``),
            or None (no grasp targets: graspness 0).
        center_m: (3,) cube centre [m].
        config: Model configuration.

    Returns:
        The octree and the finest targets (see :class:`OctreeBatch`; no ``occupancy``).
    """
    sp = np.asarray(surface_points_m, dtype=np.float64)
    sn = np.asarray(surface_normals, dtype=np.float32)
    if sp.ndim != 2 or sp.shape[1] != 3 or sn.shape != sp.shape:
        raise ValueError(f"surface_points / surface_normals: expected shape (N, 3) twice, found {sp.shape} and {sn.shape}")
    width = POINT_LABEL_COLUMNS
    labels = np.zeros((len(sp), width), np.float32) if point_labels is None else np.asarray(point_labels, dtype=np.float32)
    if labels.shape != (len(sp), width):
        raise ValueError(f"point_labels: expected shape ({len(sp)}, {width}), found {labels.shape}")
    p_norm, keep = _normalise(sp, center_m, config.half_size_m)
    if len(p_norm) == 0:
        raise ZeroGraspError(f"no surface point lies inside the {config.cube_size_m} m cube around the observed points")
    octree = Octree(config.depth, config.latent_depth, batch_size=1)
    idx = octree.build_octree(Points(p_norm, normals=torch.from_numpy(sn[keep])))  # (K,) point -> voxel
    return octree, _finest_targets(octree, idx, torch.from_numpy(labels[keep]), config)


def _finest_targets(octree: Octree, idx: torch.Tensor, labels: torch.Tensor, config: ModelConfig) -> dict:
    """Per non-empty finest voxel targets from the surface points in it (see OctreeBatch)."""
    d = config.depth
    m = int(octree.nnum_nempty[d])
    x, y, z, _ = octree.xyzb(d, nempty=True)
    center = torch.stack([x, y, z], 1).float() + 0.5  # (M, 3) octree units [0, 2^d]
    normal = octree.normals[d]  # (M, 3) normalised sum
    sdf = ((center - octree.points[d]) * normal).sum(1)  # (M,) surface point = centre - n * sdf

    def vsum(v):  # (K, C) -> (M, C) sum per voxel
        return torch.zeros(m, v.shape[1]).index_add_(0, idx, v)

    # per voxel: graspness = evidence-weighted mean of the points' graspness; the grasp
    # attributes are those of the point whose best grasp scored highest (executed outcome),
    # never an average of different grasps
    evidence = labels[:, 1]
    e_sum = vsum(evidence[:, None])[:, 0]
    graspness = vsum((labels[:, 0] * evidence)[:, None])[:, 0] / e_sum.clamp(min=1e-12)
    score = labels[:, 2]
    best = torch.full((m,), -1.0).scatter_reduce(0, idx, score, "amax")
    order = torch.arange(len(idx))
    is_best = (score == best[idx]) & (score > 0)
    pick = torch.full((m,), -1, dtype=torch.long).scatter_reduce(0, idx, torch.where(is_best, order, -1), "amax")
    has = pick >= 0
    src = labels[pick.clamp(min=0)]
    mask = has.float()
    return {
        "sdf": sdf.float(),
        "normal": normal.float(),
        "graspness": torch.where(e_sum > 0, graspness, torch.zeros_like(graspness)),
        "grasp_evidence": e_sum / vsum(torch.ones(len(idx), 1))[:, 0],
        "grasp_mask": has,
        "quality": src[:, 2] * mask,
        "approach": F.normalize(src[:, 4:7], dim=1) * mask[:, None],
        "closing": F.normalize(src[:, 7:10], dim=1) * mask[:, None],
        "depth": (src[:, 10] * mask / config.depth_scale_m).clamp(0, 1),
        "width": (src[:, 11] * mask / config.width_scale_m).clamp(0, 1),
    }


def target_features(octree_gt: Octree, targets: dict, depth: int) -> torch.Tensor:
    """(nnum[depth], TARGET_CHANNELS) input of the posterior's target encoder: the ocnn feature
    ``TARGET_FEATURE`` of every finest node and the grasp targets of the non-empty ones (zeros
    elsewhere), so that the posterior E(z | x, y) sees the grasps as well as the shape."""
    geometry = octree_gt.get_input_feature(TARGET_FEATURE, nempty=False)
    grasp = torch.cat([
        targets["graspness"][:, None], (targets["grasp_evidence"] > 0).to(geometry.dtype)[:, None],
        targets["grasp_mask"].to(geometry.dtype)[:, None], targets["quality"][:, None], targets["approach"],
        targets["closing"], targets["depth"][:, None], targets["width"][:, None],
    ], 1).to(geometry.dtype)
    full = geometry.new_zeros(geometry.shape[0], GRASP_TARGET_CHANNELS)
    full[octree_gt.nempty_mask(depth)] = grasp
    return torch.cat([geometry, full], 1)


def _neighbours_by_parent(octree: Octree, depth: int) -> None:
    """Set ``octree.neighs[depth]`` from the parent level, as ``Octree.construct_neigh_by_parent``.

    The same (nnum[depth], 27) int64 indices (-1 = no neighbour), computed with numpy: the
    parent's neighbours are mapped to their first child (N, 27) before the expansion to the
    (N, 8, 27) children, and numpy's single-threaded gathers avoid the cost of torch's
    intra-op threads on these small arrays (several times faster on 2 busy cores).
    """
    child_p = octree.children[depth - 1].numpy()  # (nnum[depth-1],) int32, -1 = leaf
    neigh_p = octree.neighs[depth - 1].numpy()[child_p >= 0]  # (N, 27) of the non-empty parents
    first = np.where(neigh_p < 0, -8, child_p[neigh_p].astype(np.int64) * 8)  # -8: none (or a leaf: -1 * 8)
    neigh = first[:, octree.lut_parent.numpy()] + octree.lut_child.numpy()  # (N, 8, 27); < 0: none
    np.maximum(neigh, -1, out=neigh)
    octree.neighs[depth] = torch.from_numpy(neigh.reshape(-1, 27))


def _construct_neigh(octree: Octree, depth: int) -> None:
    """``octree.construct_neigh(depth)``, by :func:`_neighbours_by_parent` where ocnn would
    derive a sparse level from its parent on a CPU (the same indices)."""
    if depth <= octree.full_depth or octree.neighs[depth - 1] is None or torch.device(octree.device).type != "cpu":
        octree.construct_neigh(depth)
    else:
        _neighbours_by_parent(octree, depth)


def grow_octree(octree: Octree, depth: int) -> None:
    """``octree.octree_grow(depth)`` with the new level's neighbours from :func:`_construct_neigh`."""
    octree.octree_grow(depth, update_neigh=False)
    _construct_neigh(octree, depth)


def _merge(octrees: list[Octree]) -> Octree:
    """One batch of ``octrees`` with the 3 x 3 x 3 neighbours of every level (as
    ``Octree.construct_all_neigh``, by :func:`_construct_neigh`)."""
    octree = ocnn.octree.merge_octrees(octrees)
    for d in range(max(1, octree.start_depth), octree.depth + 1):
        _construct_neigh(octree, d)
    return octree


def build_batch(scenes: Sequence[dict], config: ModelConfig, with_targets: bool = True) -> OctreeBatch:
    """Merge the objects of ``scenes`` into one :class:`OctreeBatch`.

    Args:
        scenes: Items of :class:`policy.data.dataset.GraspSceneDataset` (or dicts with at least
            ``depth`` (H, W) [m], ``segmentation`` (H, W), ``intrinsics`` (3, 3), ``rgb``
            (H, W, 3) uint8 (needed by ``config.use_image``) and ``objects``,
            each with ``partial_points`` (P, 3) [m], ``label`` and optionally ``partial_colors``,
            ``object_id``; with targets also ``surface_points``, ``surface_normals`` and
            ``point_labels``).
        config: Model configuration.
        with_targets: Also build the target octree and targets.

    Raises:
        ZeroGraspError: No object in any scene, or an object without points inside its cube.
    """
    octs_in, octs_gt, finest, centers, labels, scene_index, images, ids = [], [], [], [], [], [], [], []
    for s, scene in enumerate(scenes):
        depth = np.asarray(scene["depth"], dtype=np.float32)
        seg = np.asarray(scene["segmentation"])
        if seg.shape != depth.shape:
            raise ValueError(f"segmentation: expected shape {depth.shape}, found {seg.shape}")
        rgb = None
        if config.use_image:  # the image is converted only for a model that reads it
            if scene.get("rgb") is None:
                raise ZeroGraspError("the model uses image features (use_image) but a scene dict has no 'rgb'")
            rgb = np.asarray(scene["rgb"])
            if rgb.shape != depth.shape + (3,):
                raise ValueError(f"rgb: expected shape {depth.shape + (3,)}, found {rgb.shape}")
            rgb = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0)
        images.append(SceneImage(torch.from_numpy(depth), torch.from_numpy(seg.astype(np.int64)),
                                 torch.as_tensor(np.asarray(scene["intrinsics"], dtype=np.float64)), rgb))
        for obj in scene["objects"]:
            c = object_center_m(obj["partial_points"])
            octs_in.append(build_input_octree(obj["partial_points"], obj.get("partial_colors"), c, config))
            if with_targets:
                o, t = build_target_octree(obj["surface_points"], obj["surface_normals"], obj.get("point_labels"), c, config)
                octs_gt.append(o)
                finest.append(t)
            centers.append(c)
            labels.append(int(obj["label"]))
            scene_index.append(s)
            ids.append(str(obj.get("object_id", "")))
    if not octs_in:
        raise ZeroGraspError(f"no object in the {len(scenes)} scene(s): nothing to build")
    octree_gt, targets = None, None
    if with_targets:
        octree_gt = _merge(octs_gt)
        targets = {k: torch.cat([t[k] for t in finest]) for k in finest[0]}
        targets["occupancy"] = {d: octree_gt.nempty_mask(d).float() for d in range(config.latent_depth, config.depth + 1)}
    return OctreeBatch(
        octree_in=_merge(octs_in), octree_gt=octree_gt, targets=targets,
        centers_m=torch.tensor(np.array(centers), dtype=torch.float32),
        labels=torch.tensor(labels, dtype=torch.long), scene_index=torch.tensor(scene_index, dtype=torch.long),
        images=images, object_ids=ids, half_size_m=config.half_size_m,
    )


def node_centers_m(octree: Octree, depth: int, centers_m: torch.Tensor, half_size_m: float, nempty: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame centres of the nodes of one level.

    Args:
        octree: A merged octree (batch index = object index).
        depth: Octree level.
        centers_m: (O, 3) cube centres [m].
        half_size_m: Half the cube edge [m].
        nempty: Only the non-empty nodes.

    Returns:
        (N, 3) float32 centres [m] and (N,) int64 object index of each node.
    """
    x, y, z, b = octree.xyzb(depth, nempty)
    xyz = torch.stack([x, y, z], 1).to(centers_m.dtype) + 0.5
    return centers_m[b] + half_size_m * (xyz * 2.0 ** (1 - depth) - 1.0), b.long()
