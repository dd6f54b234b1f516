"""Picture of generated scenes with their valid grasps drawn as gripper glyphs.

Example::

    python -m policy.data.preview --data DIR --split train --scenes 4 --out docs/dataset_scenes.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["plot_scenes", "main"]


def plot_scenes(data: str | Path, split: str, scenes: int, out: str | Path, grasps_per_scene: int = 40, seed: int = 0) -> Path:
    """Draw ``scenes`` scenes (first view) with up to ``grasps_per_scene`` valid grasps each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zerograsp_env.camera import project_points
    from zerograsp_env.grasp import Grasp, actions_from_graspnet_array
    from zerograsp_env.recording import gripper_line_strips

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
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m policy.data.preview", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--out", default="docs/dataset_scenes.png")
    args = p.parse_args(argv)
    print(plot_scenes(args.data, args.split, args.scenes, args.out))
    return 0


if __name__ == "__main__":
    import zerograsp_env  # noqa: F401

    sys.exit(main())
