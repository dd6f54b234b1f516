"""How good are instance masks from depth alone? Compare them with the simulator's segmentation.

For each seed, one ``ZeroGraspPick-v0`` reset; the masks of :func:`segment_instances` (from
``obs["depth"]``, plus ``obs["rgb"]`` for the colour variant) are matched against
``obs["segmentation"]``. Per variant it prints, over all objects with at least
``--min-visible`` visible pixels (at 640 x 480, scaled with the image):

* mean best-match IoU per object, and the fractions matched at IoU >= 0.5 and >= 0.7;
* over-segmentation: objects split into >= 2 predicted masks (each mostly inside the object
  and covering >= 10 % of it);
* under-segmentation: predicted masks covering >= 20 % of each of >= 2 objects (merges);
* spurious masks (no object holds the majority of their pixels);
* time per image (wall clock of ``segment_instances`` alone).

Usage::

    python examples/segmentation_quality.py                     # seeds 0..19, built-in objects
    python examples/segmentation_quality.py --depth-noise       # stereo-like depth noise
    python examples/segmentation_quality.py --library-test      # test split of the object library

``--library-test`` exports the procedural library's test split to a temporary folder and uses it
as ``object_dir``; on a fresh machine its first run also computes the CoACD decompositions.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import gymnasium as gym
import numpy as np

import zerograsp_env  # noqa: F401  (registers the env)
from policy.instance_segmentation import (
    DepthSegmentationConfig,
    instance_iou,
    segment_instances,
)

VARIANTS: dict[str, tuple[DepthSegmentationConfig, bool]] = {
    "depth (default)": (DepthSegmentationConfig(), False),
    "depth, no crease split": (DepthSegmentationConfig(crease_ratio=None), False),
    "depth + colour (rgb)": (DepthSegmentationConfig(), True),
}


@dataclasses.dataclass
class Tally:
    best_ious: list[float] = dataclasses.field(default_factory=list)
    over: int = 0
    under: int = 0
    spurious: int = 0
    masks: int = 0
    times_s: list[float] = dataclasses.field(default_factory=list)

    def add(self, pred: np.ndarray, truth: np.ndarray, min_visible: int) -> None:
        iou = instance_iou(pred, truth)  # (G, P)
        G, P = iou.shape
        visible = np.bincount(truth.ravel(), minlength=G + 1)[1:]
        pred_px = np.bincount(pred.ravel(), minlength=P + 1)[1:]
        # intersections from the IoU: |g & p| = iou * (|g| + |p|) / (1 + iou)
        inter = iou * (visible[:, None] + pred_px[None, :]) / (1.0 + iou)
        counted = visible >= min_visible
        self.best_ious += list(iou.max(axis=1, initial=0.0)[counted])
        owner = inter.argmax(axis=0) if G else np.zeros(P, int)  # object holding most of each mask
        mostly = inter[owner, np.arange(P)] > 0.5 * pred_px if G else np.zeros(P, bool)
        for g in np.flatnonzero(counted):
            parts = mostly & (owner == g) & (inter[g] >= 0.1 * visible[g])
            self.over += int(parts.sum() >= 2)
        covers = inter >= 0.2 * np.maximum(visible[:, None], 1)
        self.under += int(((covers & counted[:, None]).sum(axis=0) >= 2).sum())
        self.spurious += int((~mostly).sum())
        self.masks += P

    def row(self, name: str) -> str:
        b = np.asarray(self.best_ious)
        t = np.asarray(self.times_s) * 1e3
        return (
            f"{name:24s} {len(b):5d} {b.mean():8.3f} {np.mean(b >= 0.5):7.3f} {np.mean(b >= 0.7):7.3f} "
            f"{self.over:5d} {self.under:6d} {self.spurious:6d} {t.mean():8.1f} {np.median(t):7.1f}"
        )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="number of env resets")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--depth-noise", action="store_true", help="stereo-like depth noise in the env")
    ap.add_argument("--object-dir", type=Path, default=None, help="mesh folder instead of the built-in set")
    ap.add_argument("--library-test", action="store_true", help="use the object library's test split")
    ap.add_argument("--min-visible", type=int, default=100, help="objects counted from this many px (640x480)")
    args = ap.parse_args(argv)

    tmp = None
    object_dir = args.object_dir
    if args.library_test:
        from policy.data.library import ObjectLibrary

        tmp = tempfile.TemporaryDirectory(prefix="zg_library_")
        ObjectLibrary().export(tmp.name, split="test")
        object_dir = Path(tmp.name) / "test"
    env = gym.make(
        "ZeroGraspPick-v0", object_dir=object_dir, depth_noise=args.depth_noise, width=args.width, height=args.height
    )
    min_visible = max(1, round(args.min_visible * args.width * args.height / (640 * 480)))
    tallies = {name: Tally() for name in VARIANTS}
    n_objects = 0
    try:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            obs, _ = env.reset(seed=seed)
            truth = obs["segmentation"]
            n_objects += int((np.bincount(truth.ravel())[1:] >= min_visible).sum())
            for name, (config, use_rgb) in VARIANTS.items():
                t0 = time.perf_counter()
                pred = segment_instances(
                    obs["depth"], obs["intrinsics"], obs["cam_to_world"], config, rgb=obs["rgb"] if use_rgb else None
                )
                tallies[name].times_s.append(time.perf_counter() - t0)
                tallies[name].add(pred, truth, min_visible)
    finally:
        env.close()
        if tmp is not None:
            tmp.cleanup()

    source = "library test split" if args.library_test else (str(object_dir) if object_dir else "built-in objects")
    print(
        f"{args.seeds} scenes (seeds {args.first_seed}..{args.first_seed + args.seeds - 1}), {source}, "
        f"{args.width}x{args.height}, depth noise {'on' if args.depth_noise else 'off'}, "
        f"{n_objects} objects with >= {min_visible} visible px"
    )
    print(
        f"{'variant':24s} {'objs':>5s} {'meanIoU':>8s} {'>=0.5':>7s} {'>=0.7':>7s} {'over':>5s} {'under':>6s} "
        f"{'spur.':>6s} {'ms/img':>8s} {'median':>7s}"
    )
    for name, tally in tallies.items():
        print(tally.row(name))


if __name__ == "__main__":
    main()
