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
from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

VARIANTS: dict[str, tuple[DepthSegmentationConfig, bool]] = {
    "depth (default)": (DepthSegmentationConfig(), False),
    "depth, no crease split": (DepthSegmentationConfig(crease_ratio=None), False),
    "depth + colour (rgb)": (DepthSegmentationConfig(), True),
}


@dataclasses.dataclass(frozen=True)
class SegmentationQualityConfig:
    """Settings of the comparison (one command-line option each).

    Attributes:
        seeds: Number of env resets (one image each).
        first_seed: Seed of the first reset.
        width, height: Image size [px].
        depth_noise: Stereo-like depth noise in the env.
        object_dir: Mesh folder instead of the built-in objects.
        library_test: Use the object library's test split.
        min_visible: Objects are counted from this many visible pixels (at 640x480, scaled).
    """

    seeds: int = 20
    first_seed: int = 0
    width: int = 640
    height: int = 480
    depth_noise: bool = False
    object_dir: str | None = None
    library_test: bool = False
    min_visible: int = 100

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ZeroGraspError(f"--seeds must be >= 1, got {self.seeds}")
        if self.object_dir and self.library_test:
            raise ZeroGraspError("give --object-dir or --library-test, not both")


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


@command
def main(argv: list[str] | None = None) -> int:
    parser = config_parser(SegmentationQualityConfig, prog="segmentation_quality.py",
                           description=__doc__.split("\n")[0])
    cfg = config_from_args(SegmentationQualityConfig, parser.parse_args(argv))

    tmp = None
    object_dir = Path(cfg.object_dir) if cfg.object_dir else None
    if cfg.library_test:
        from policy.data.library import ObjectLibrary

        tmp = tempfile.TemporaryDirectory(prefix="zg_library_")
        ObjectLibrary().export(tmp.name, split="test")
        object_dir = Path(tmp.name) / "test"
    env = gym.make(
        "ZeroGraspPick-v0", object_dir=object_dir, depth_noise=cfg.depth_noise, width=cfg.width, height=cfg.height
    )
    min_visible = max(1, round(cfg.min_visible * cfg.width * cfg.height / (640 * 480)))
    tallies = {name: Tally() for name in VARIANTS}
    n_objects = 0
    try:
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.seeds):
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

    source = "library test split" if cfg.library_test else (str(object_dir) if object_dir else "built-in objects")
    print(
        f"{cfg.seeds} scenes (seeds {cfg.first_seed}..{cfg.first_seed + cfg.seeds - 1}), {source}, "
        f"{cfg.width}x{cfg.height}, depth noise {'on' if cfg.depth_noise else 'off'}, "
        f"{n_objects} objects with >= {min_visible} visible px"
    )
    print(
        f"{'variant':24s} {'objs':>5s} {'meanIoU':>8s} {'>=0.5':>7s} {'>=0.7':>7s} {'over':>5s} {'under':>6s} "
        f"{'spur.':>6s} {'ms/img':>8s} {'median':>7s}"
    )
    for name, tally in tallies.items():
        print(tally.row(name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
