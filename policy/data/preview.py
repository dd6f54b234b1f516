"""Picture of generated scenes, every camera's view, with labelled grasps drawn as gripper glyphs:
the scene's positives (executed successes clear of the table and the other objects) in green,
its negatives (executed failures, clear) in red.

Example (``zerograsp-preview``, or ``python -m policy.data.preview``)::

    zerograsp-preview --data DIR --split train --scenes 4 --out docs/dataset_scenes.png
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

__all__ = ["PreviewConfig", "build_parser", "plot_scenes", "main"]


@dataclass(frozen=True)
class PreviewConfig:
    """What ``zerograsp-preview`` draws.

    Attributes:
        data: Dataset directory (required; zerograsp-generate --out).
        split: Dataset split (train, val, test).
        scenes: Scenes drawn (one row each, one column per camera), picked at random.
        grasps_per_scene: Positives, and as many negatives, drawn per scene, picked at random.
        seed: Seed of the picks.
        out: Output image (PNG, or any format matplotlib writes).
    """

    data: str | None = None
    split: str = "train"
    scenes: int = 4
    grasps_per_scene: int = 40
    seed: int = 0
    out: str = "docs/dataset_scenes.png"

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("--data DIR is required (a generated dataset)")
        if self.scenes < 1 or self.grasps_per_scene < 0:
            raise ZeroGraspError(f"--scenes must be >= 1 and --grasps-per-scene >= 0, got {self.scenes}, "
                                 f"{self.grasps_per_scene}")


def plot_scenes(data: str | Path, split: str, scenes: int, out: str | Path, grasps_per_scene: int = 40, seed: int = 0) -> Path:
    """Draw ``scenes`` scenes (every view) with up to ``grasps_per_scene`` positives and negatives each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zerograsp_env.camera import project_points
    from zerograsp_env.drawing import gripper_line_strips
    from zerograsp_env.grasp import Grasp, actions_from_graspnet_array

    from .dataset import SceneIndex
    from .scenes import grasp_set_from_record

    index = SceneIndex(data, split)
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(index), size=min(scenes, len(index)), replace=False)
    cols = index.views
    fig, axes = plt.subplots(len(picks), cols, figsize=(6.4 * cols, 4.8 * len(picks)), squeeze=False)
    for row_axes, i in zip(axes, picks):
        scene = index.load_scene(int(i))
        grasps = {True: [], False: []}
        for k, oid in enumerate(scene["object_ids"]):
            rec = index.object_record(oid)
            tries = grasp_set_from_record(rec)
            clear, ok = scene["objects"][k]["clear"], rec["grasp_physics_ok"] == 1
            for positive in (True, False):
                idx = np.nonzero(clear & (ok if positive else ~ok))[0]
                if len(idx):
                    grasps[positive].append(tries.subset(idx).transformed(scene["poses"][k]).to_graspnet_rows(k))
        drawn = {}
        for positive, rows in grasps.items():
            rows = np.concatenate(rows) if rows else np.zeros((0, 17))
            drawn[positive] = rows[rng.choice(len(rows), size=min(grasps_per_scene, len(rows)), replace=False)]
        for ax, view in zip(row_axes, scene["views"]):
            ax.imshow(view["rgb"])
            for positive, rows in drawn.items():
                for row in rows:
                    g = Grasp.from_action(actions_from_graspnet_array(row[None])[0])
                    for strip in gripper_line_strips(g):
                        uv, z = project_points(strip, view["intrinsics"], view["cam_to_world"])
                        if np.all(z > 0):
                            ax.plot(uv[:, 0], uv[:, 1], color="limegreen" if positive else "red", linewidth=1.0)
            n_pos, n_neg = (sum(len(r) for r in grasps[c]) for c in (True, False))
            ax.set_title(f"scene {scene['scene_index']} ({scene['kind']}, {str(view['camera'])} camera): "
                         f"{len(scene['object_ids'])} objects, {n_pos} positives, {n_neg} negatives", fontsize=9)
            ax.set_xlim(0, view["rgb"].shape[1])
            ax.set_ylim(view["rgb"].shape[0], 0)
            ax.axis("off")
    fig.suptitle("Generated scenes with executed grasp labels: positives green, negatives red", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    buf = io.BytesIO()
    fig.savefig(buf, format=out.suffix.lstrip(".") or "png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return out


def build_parser():
    """The ``zerograsp-preview`` parser: every :class:`PreviewConfig` field."""
    return config_parser(PreviewConfig, prog="zerograsp-preview", description=__doc__.split("\n")[0],
                         choices={"split": ("train", "val", "test")})


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-preview --data DIR [--split train] [--scenes 4] [--out FILE.png]``."""
    cfg = config_from_args(PreviewConfig, build_parser().parse_args(argv))
    print(plot_scenes(cfg.data, cfg.split, cfg.scenes, cfg.out, cfg.grasps_per_scene, cfg.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
