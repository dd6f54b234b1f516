"""Read generated shards: a numpy scene index and a torch ``Dataset`` for the network.

:class:`SceneIndex` lists the scenes of a split and loads one as numpy arrays (no torch
needed). :class:`GraspSceneDataset` yields one sample per (scene, view) with, per object, what
the ZeroGrasp network consumes and regresses, all in the CAMERA frame (OpenCV axes, metres):

* ``partial_points`` (P, 3): the object's masked depth points (noisy or clean depth),
* ``partial_colors`` (P, 3) in [0, 1],
* ``surface_points`` / ``surface_normals`` (N, 3): the complete surface (ground truth),
* ``sdf_points`` (M, 3) / ``sdf`` (M,): signed distance samples near the surface,
* ``point_labels`` (N, 13): per surface point grasp label (``scenes.POINT_LABEL_FIELDS``;
  approach and closing directions rotated into the camera frame),
* ``visible_fraction``, ``object_id``, ``family``,

plus the image-level ``rgb``, ``depth``, ``segmentation``, ``intrinsics``, ``cam_to_world`` and
``grasp_rows`` (G, 17) GraspNet rows in the camera frame. Objects that were not placed or are
not visible in the view (fewer than ``min_visible_pixels``) are left out.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from zerograsp_env.camera import depth_to_points_camera, transform_points
from zerograsp_env.errors import ZeroGraspError

from ..support_plane import table_corrected_depth
from .object_store import load_object_record
from .shards import Manifest, read_npz

__all__ = ["SceneIndex", "GraspSceneDataset", "collate_scenes"]


class SceneIndex:
    """The scenes of one split of a generated dataset.

    Args:
        root: Dataset directory (with ``manifest.json``).
        split: "train", "val" or "test".
    """

    def __init__(self, root: str | Path, split: str):
        self.root = Path(root)
        manifest = Manifest(self.root)
        if "config" not in manifest.data:
            raise ZeroGraspError(f"{self.root} has no manifest.json: not a generated dataset")
        shards = manifest.shards(split)
        if not shards:
            raise ZeroGraspError(f"{self.root} has no shards for split {split!r}; found splits {list(manifest.data.get('shards', {}))}")
        self.split = split
        self.config = manifest.data["config"]
        self.views = len(self.config["scene"]["cameras"])
        self._entries = [(name, j) for name in sorted(shards) for j in range(len(shards[name]["scenes"]))]
        self._load_shard = lru_cache(maxsize=2)(lambda name: read_npz(self.root / split / name))
        self._load_object = lru_cache(maxsize=512)(lambda oid: load_object_record(self.root, oid))

    def __len__(self) -> int:
        return len(self._entries)

    def load_scene(self, i: int) -> dict:
        """Scene ``i`` as numpy arrays: kind, poses, placed, object_ids, grasp_rows (world), views
        (each with its ``camera`` name), objects (per object: valid_index of the scene's
        positives, clear mask of its tries, point_labels)."""
        name, j = self._entries[i]
        z = self._load_shard(name)
        p = f"s{j:03d}/"
        ids = [str(x) for x in z[p + "object_ids"]]
        scene = {
            "scene_index": int(z[p + "scene_index"]),
            "object_ids": ids,
            "families": [str(x) for x in z[p + "families"]],
            "poses": z[p + "poses"],
            "placed": z[p + "placed"],
            "kind": str(z[p + "kind"]),
            "grasp_rows": z[p + "grasp_rows"].astype(np.float64),
            "objects": [
                {"valid_index": z[p + f"o{k}/valid_index"], "clear": z[p + f"o{k}/clear"],
                 "point_labels": z[p + f"o{k}/point_labels"].astype(np.float32)}
                for k in range(len(ids))
            ],
            "views": [],
        }
        for v in range(self.views):
            keys = [k for k in z if k.startswith(p + f"v{v}/")]
            scene["views"].append({k.split("/")[-1]: z[k] for k in keys})
        return scene

    def object_record(self, object_id: str) -> dict:
        """The stored per-object ground truth (object frame)."""
        return self._load_object(object_id)


class GraspSceneDataset(Dataset):
    """Torch dataset over (scene, view) pairs of a split (see the module docstring).

    Args:
        root: Dataset directory.
        split: Split name.
        noisy_depth: Use the noisy depth (True: stereo-like for the cell camera, dex for the
            side view) or the clean one.
        max_partial_points: Subsample each object's observed points to at most this many.
        min_visible_pixels: Skip objects with fewer visible pixels in the view.
        seed: Seed of the subsampling (deterministic per item).
        table_depth_scale: Divide the noisy depth by its global scale error measured on the
            table, as the policies do (:func:`policy.support_plane.depth_scale_from_table`),
            so that the network trains on the inputs it sees in the loop.
    """

    def __init__(self, root, split="train", noisy_depth=True, max_partial_points=2048, min_visible_pixels=50, seed=0,
                 table_depth_scale=True):
        self.index = SceneIndex(root, split)
        self.noisy_depth = noisy_depth
        self.table_depth_scale = table_depth_scale
        self.max_partial_points = max_partial_points
        self.min_visible_pixels = min_visible_pixels
        self.seed = seed

    def __len__(self) -> int:
        return len(self.index) * self.index.views

    def __getitem__(self, item: int) -> dict:
        if not 0 <= item < len(self):
            raise IndexError(f"item {item} outside [0, {len(self)})")
        scene = self.index.load_scene(item // self.index.views)
        view = scene["views"][item % self.index.views]
        rng = np.random.default_rng([self.seed, item])
        K, cam_to_world = view["intrinsics"], view["cam_to_world"]
        T_cam_world = np.linalg.inv(cam_to_world)
        depth = view["depth_noisy"] if self.noisy_depth else view["depth"]
        seg = view["segmentation"]
        if self.noisy_depth and self.table_depth_scale:
            depth = table_corrected_depth(depth, K, cam_to_world, 0.0, seg == 0)
        objects = []
        for k, oid in enumerate(scene["object_ids"]):
            mask = (seg == k + 1) & (depth > 0)
            if not scene["placed"][k] or mask.sum() < self.min_visible_pixels:
                continue
            pts = depth_to_points_camera(depth, K, mask)
            cols = view["rgb"][mask].astype(np.float32) / 255.0
            if len(pts) > self.max_partial_points:
                sel = rng.choice(len(pts), self.max_partial_points, replace=False)
                pts, cols = pts[sel], cols[sel]
            rec = self.index.object_record(oid)
            T = T_cam_world @ scene["poses"][k]  # object -> camera
            R, t = T[:3, :3], T[:3, 3]
            labels = scene["objects"][k]["point_labels"].copy()
            labels[:, 4:7] = labels[:, 4:7] @ R.T  # approach
            labels[:, 7:10] = labels[:, 7:10] @ R.T  # closing
            objects.append(
                {
                    "object_id": oid,
                    "family": scene["families"][k],
                    "label": k + 1,
                    "visible_fraction": float(view["visible_fraction"][k]),
                    "partial_points": pts.astype(np.float32),
                    "partial_colors": cols,
                    "surface_points": (rec["points_m"] @ R.T + t).astype(np.float32),
                    "surface_normals": (rec["normals"] @ R.T).astype(np.float32),
                    "sdf_points": (rec["sdf_points_m"] @ R.T + t).astype(np.float32),
                    "sdf": rec["sdf_m"].astype(np.float32),
                    "point_labels": labels,
                    "T_cam_object": T,
                }
            )
        rows = scene["grasp_rows"].copy()
        if len(rows):
            rot = rows[:, 4:13].reshape(-1, 3, 3)
            rows[:, 4:13] = np.einsum("ij,gjk->gik", T_cam_world[:3, :3], rot).reshape(-1, 9)
            rows[:, 13:16] = transform_points(rows[:, 13:16], T_cam_world)
        return {
            "scene_index": scene["scene_index"],
            "rgb": view["rgb"],
            "depth": depth,
            "segmentation": seg,
            "intrinsics": K,
            "cam_to_world": cam_to_world,
            "grasp_rows": rows,
            "objects": objects,
        }


def collate_scenes(batch: list[dict]) -> list[dict]:
    """Collate for ``torch.utils.data.DataLoader``: scenes have varying objects, keep a list."""
    return list(batch)
