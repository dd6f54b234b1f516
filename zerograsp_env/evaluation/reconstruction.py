"""Reconstruction quality on unseen objects: CD [mm], F1@1cm and NC, next to "observed points
only" (stage: the networks' reconstructions on dataset scenes), ``zerograsp-reconstruction``.

Example::

    zerograsp-reconstruction --data ~/.cache/zerograsp/datasets/zg --split test --json runs/recon.json

For every (scene, view) of the split, every visible object is reconstructed by each network
(by default the shipped ``zerograsp`` and ``octree-unet`` weights; prior mean) and compared with its complete ground-truth surface (camera frame). The trivial
baseline "observed points only" uses the object's masked depth points with normals estimated
from them. Results are averaged over objects, overall and per family.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

from .output import write_json, write_text

__all__ = ["ReconstructionConfig", "build_parser", "default_models", "evaluate_reconstruction", "main",
           "markdown_table", "parse_weights", "plot_examples"]


@dataclass(frozen=True)
class ReconstructionConfig:
    """One ``zerograsp-reconstruction`` run.

    Attributes:
        data: Dataset folder; required.
        split: Split to evaluate (the test split holds objects never seen in training).
        weights: Weights to evaluate as [NAME=]FILE (the name defaults to the file's stem);
            empty: the shipped zerograsp and octree-unet weights.
        max_items: Evaluate only the first (scene, view) items (none: all).
    """

    data: str | None = None
    split: str = "test"
    weights: tuple[str, ...] = ()
    max_items: int | None = None

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("data: a generated dataset folder is required (--data DIR)")
        if self.max_items is not None and self.max_items < 1:
            raise ZeroGraspError(f"max_items must be >= 1 or none, got {self.max_items}")
        object.__setattr__(self, "weights", tuple(self.weights))
        parse_weights(self.weights)


def parse_weights(specs) -> dict[str, str] | None:
    """``("a=x.safetensors", "y.safetensors")`` -> ``{"a": "x.safetensors", "y": "y.safetensors"}``;
    None for no specs (the default models).

    Raises:
        ZeroGraspError: An empty file name or two weights with the same name.
    """
    if not specs:
        return None
    weights: dict[str, str] = {}
    for spec in specs:
        name, _, path = spec.rpartition("=")
        if not path:
            raise ZeroGraspError(f"--weights: expected [NAME=]FILE, got {spec!r}")
        name = name or Path(path).stem
        if name in weights:
            raise ZeroGraspError(f"--weights: two weights named {name!r}")
        weights[name] = path
    return weights


def default_models() -> dict[str, str]:
    """The shipped weights that exist: ``{"zerograsp": path, "octree-unet": path}``."""
    from policy.weights import DEFAULT_WEIGHTS

    files = {"zerograsp": DEFAULT_WEIGHTS, "octree-unet": DEFAULT_WEIGHTS.with_name("octree_unet.safetensors")}
    return {k: str(v) for k, v in files.items() if v.is_file()} or {"zerograsp": str(DEFAULT_WEIGHTS)}


def evaluate_reconstruction(data: str, split: str = "test", weights: str | dict[str, str] | None = None,
                            max_items: int | None = None, progress: bool = True) -> dict:
    """Metrics of one or several networks and of the observed points, per object.

    Args:
        data: Dataset folder.
        split: Split to evaluate (the test split holds objects never seen in training).
        weights: A weights file (reported as ``zerograsp``), ``{name: file}``, or None for
            :func:`default_models`.
        max_items: Evaluate only the first (scene, view) items.

    Returns:
        ``{"split", "items", "methods": {name: summary}, "per_family": {family: {name: summary}}}``
        plus each summary at the top level under its name (``observed_points_only`` too);
        a summary is ``{"objects", "chamfer_mm", "f1", "normal_consistency"}``.
    """
    import torch
    from tqdm import tqdm

    from policy.data.dataset import GraspSceneDataset
    from policy.metrics import reconstruction_metrics
    from policy.model import estimate_normals
    from policy.weights import load_model

    if weights is None:
        weights = default_models()
    elif not isinstance(weights, dict):
        weights = {"zerograsp": str(weights)}
    models = {name: load_model(path) for name, path in weights.items()}
    knn = next(iter(models.values())).config.normal_knn
    ds = GraspSceneDataset(data, split)
    n = len(ds) if max_items is None else min(max_items, len(ds))
    names = [*models, "observed_points_only"]
    per: dict[str, list] = {k: [] for k in names}
    fam: dict[str, dict[str, list]] = defaultdict(lambda: {k: [] for k in names})
    for i in tqdm(range(n), desc=f"reconstruction {split}", disable=not progress):
        item = ds[i]
        if not item["objects"]:
            continue
        preds = {name: m.predict([item])[0] for name, m in models.items()}
        for j, obj in enumerate(item["objects"]):
            gt, gt_n = obj["surface_points"], obj["surface_normals"]
            obs = obj["partial_points"]
            obs_n = estimate_normals(torch.from_numpy(obs), knn).numpy()
            rows = {"observed_points_only": reconstruction_metrics(obs, obs_n, gt, gt_n)}
            for name, p in preds.items():
                pred = p[j]
                # nothing reconstructed: F1 and NC 0, CD undefined (counted as the worst seen)
                rows[name] = reconstruction_metrics(pred["points_m"], pred["normals"], gt, gt_n) if len(pred["points_m"]) else None
            for k, m in rows.items():
                vals = (np.nan, 0.0, 0.0) if m is None else (m.chamfer_mm, m.f1, m.normal_consistency)
                per[k].append(vals)
                fam[obj["family"]][k].append(vals)

    def summary(rows: list) -> dict:
        r = np.array(rows, dtype=float).reshape(-1, 3)
        cd = r[:, 0]
        cd = np.where(np.isfinite(cd), cd, np.nanmax(cd) if np.isfinite(cd).any() else np.nan)
        return {"objects": len(r), "chamfer_mm": round(float(np.mean(cd)), 3), "f1": round(float(r[:, 1].mean()), 2),
                "normal_consistency": round(float(r[:, 2].mean()), 2)}

    methods = {k: summary(v) for k, v in per.items()}
    return {
        "split": split,
        "items": n,
        "weights": dict(weights),
        "methods": methods,
        **methods,
        "per_family": {f: {k: summary(v[k]) for k in names} for f, v in sorted(fam.items())},
    }


def markdown_table(res: dict) -> str:
    """The overall and per-family metrics as a Markdown table."""
    lines = ["| method | objects | CD [mm] | F1@1cm | NC |", "|---|---|---|---|---|"]
    for name, r in res["methods"].items():
        lines.append(f"| {name} | {r['objects']} | {r['chamfer_mm']:.2f} | {r['f1']:.2f} | {r['normal_consistency']:.2f} |")
    names = list(res["methods"])
    lines += ["", "| family | " + " | ".join(f"{k} F1 / CD" for k in names) + " |", "|---|" + "---|" * len(names)]
    for fam, rows in res["per_family"].items():
        cells = [f"{rows[k]['f1']:.1f} / {rows[k]['chamfer_mm']:.1f}" for k in names]
        lines.append(f"| {fam} ({rows[names[0]]['objects']}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_examples(data: str, split: str, weights: dict[str, str] | None, out_png: str, num_objects: int = 4,
                  first_item: int = 0) -> None:
    """A figure of ``num_objects`` test objects: observed points, each network's reconstruction
    and the ground truth, one row per object (camera frame, seen from a common 3-D angle)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from policy.data.dataset import GraspSceneDataset
    from policy.weights import load_model

    weights = default_models() if weights is None else weights
    models = {name: load_model(path) for name, path in weights.items()}
    ds = GraspSceneDataset(data, split)
    rows = []
    i = first_item
    while len(rows) < num_objects and i < len(ds):
        item = ds[i]
        preds = {name: m.predict([item])[0] for name, m in models.items()} if item["objects"] else {}
        for j, obj in enumerate(item["objects"]):
            if len(rows) < num_objects and obj["visible_fraction"] > 0.3:
                rows.append((obj, {name: p[j]["points_m"] for name, p in preds.items()}))
        i += 2  # the next scene (2 views per scene)
    cols = ["observed", *models, "ground truth"]
    fig = plt.figure(figsize=(3.2 * len(cols), 3.0 * len(rows)))
    for r, (obj, recon) in enumerate(rows):
        clouds = [obj["partial_points"], *[recon[n] for n in models], obj["surface_points"]]
        c = obj["surface_points"].mean(0)
        half = 0.6 * float(np.ptp(obj["surface_points"], axis=0).max())
        for k, (name, pts) in enumerate(zip(cols, clouds)):
            ax = fig.add_subplot(len(rows), len(cols), r * len(cols) + k + 1, projection="3d")
            pts = np.asarray(pts)[:: max(1, len(pts) // 3000)]
            # camera frame (x right, y down, z forward) shown with y up
            ax.scatter(pts[:, 0], pts[:, 2], -pts[:, 1], s=0.5, c=-pts[:, 1], cmap="viridis")
            ax.set_xlim(c[0] - half, c[0] + half)
            ax.set_ylim(c[2] - half, c[2] + half)
            ax.set_zlim(-c[1] - half, -c[1] + half)
            ax.view_init(elev=25, azim=-120)
            ax.set_axis_off()
            ax.set_title(f"{name}" + (f"\n{obj['object_id']}" if k == 0 else ""), fontsize=8)
    fig.tight_layout()
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def build_parser():
    """The ``zerograsp-reconstruction`` command line: every :class:`ReconstructionConfig` field
    (``--weights`` repeatable, or comma-separated), plus ``--json``, ``--markdown``,
    ``--figure`` and ``--quiet``."""
    p = config_parser(ReconstructionConfig, prog="zerograsp-reconstruction",
                      description="Reconstruction quality on unseen objects: CD, F1@1cm and NC.",
                      exclude=("weights",))
    p.add_argument("--weights", action="append", default=None, metavar="[NAME=]FILE",
                   help="weights to evaluate, repeatable or comma-separated "
                        "(default: the shipped zerograsp and octree-unet weights)")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the metrics as JSON")
    p.add_argument("--markdown", default=None, metavar="FILE.md", help="write the table here")
    p.add_argument("--figure", default=None, metavar="FILE.png",
                   help="also draw 4 objects: observed / reconstructed / true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    import zerograsp_env  # noqa: F401

    args = build_parser().parse_args(argv)
    specs = tuple(w.strip() for arg in (args.weights or ()) for w in arg.split(",") if w.strip())
    cfg = config_from_args(ReconstructionConfig, args, weights=specs)
    weights = parse_weights(cfg.weights)
    res = evaluate_reconstruction(cfg.data, cfg.split, weights, cfg.max_items, progress=not args.quiet)
    table = markdown_table(res)
    print(table)
    if args.json:
        write_json(args.json, res)
    if args.markdown:
        write_text(args.markdown, table + "\n")
    if args.figure:
        plot_examples(cfg.data, cfg.split, weights, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
