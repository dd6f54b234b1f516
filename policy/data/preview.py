"""Picture of generated scenes with their valid grasps drawn as gripper glyphs.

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
        scenes: Scenes drawn (first view each), picked at random.
        grasps_per_scene: Valid grasps drawn per scene, picked at random.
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
    """Draw ``scenes`` scenes (first view) with up to ``grasps_per_scene`` valid grasps each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zerograsp_env.camera import project_points
    from zerograsp_env.grasp import Grasp, actions_from_graspnet_array
    from zerograsp_env.drawing import gripper_line_strips

    from .dataset import SceneIndex

    index = SceneIndex(data, split)
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(index), size=min(scenes, len(index)), replace=False)
    cols = min(2, len(picks))
    rows = int(np.ceil(len(picks) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.4 * cols, 4.8 * rows), squeeze=False)
    cmap = plt.get_cmap("coolwarm")
    for ax, i in zip(axes.reshape(-1), picks):
        scene = index.load_scene(int(i))
        view = scene["views"][0]
        ax.imshow(view["rgb"])
        rows_g = scene["grasp_rows"]
        if len(rows_g):
            sel = rng.choice(len(rows_g), size=min(grasps_per_scene, len(rows_g)), replace=False)
            for row in rows_g[sel]:
                g = Grasp.from_action(actions_from_graspnet_array(row[None])[0])
                color = cmap(float(np.clip(row[0], 0, 1)))
                for strip in gripper_line_strips(g):
                    uv, z = project_points(strip, view["intrinsics"], view["cam_to_world"])
                    if np.all(z > 0):
                        ax.plot(uv[:, 0], uv[:, 1], color=color, linewidth=1.2)
        ax.set_title(
            f"scene {scene['scene_index']}: {len(scene['object_ids'])} objects, {len(rows_g)} valid grasps",
            fontsize=9,
        )
        ax.set_xlim(0, view["rgb"].shape[1])
        ax.set_ylim(view["rgb"].shape[0], 0)
        ax.axis("off")
    for ax in axes.reshape(-1)[len(picks):]:
        ax.axis("off")
    fig.suptitle("Generated scenes; grasps coloured by force-closure quality (blue low, red high)", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    buf = io.BytesIO()
    fig.savefig(buf, format=out.suffix.lstrip(".") or "png", dpi=110)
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
