"""Reconstruction quality on unseen objects: CD [mm], F1@1cm and NC, next to "observed points
only" (stage: the networks' reconstructions on dataset scenes or on env scenes),
``zerograsp-reconstruction``.

Examples::

    zerograsp-reconstruction --data ~/.cache/zerograsp/datasets/zg --split test --json runs/recon.json
    zerograsp-reconstruction --scene packed --object-dir .../clutter-objects/packed/test --rounds 50 \\
        --json runs/recon_packed.json

Two modes, exactly one of ``--data`` and ``--scene``:

* ``--data DIR`` (:func:`evaluate_reconstruction`): every (scene, view) of the dataset split;
  ground truth from the dataset's object records.
* ``--scene pile|packed`` (:func:`evaluate_env_reconstruction`): ``--rounds`` scenes of
  ``ZeroGraspClutterRemoval-v0`` with the objects of ``--object-dir`` (default the env's
  built-in set), round ``r`` reset with the clutter-removal seed ``seed * 1_000_000 + r``; the
  network input comes from the observation (the env's segmentation, ``--depth-noise`` as the
  benchmark), the ground truth from the env's PRIVILEGED object meshes and poses (evaluation
  only; policies never see them), see :func:`env_object_ground_truth`.

Every visible object is reconstructed by each network (by default the shipped ``zerograsp`` and
``octree-unet`` weights; prior mean) and compared with its complete ground-truth surface, both
in the camera frame (OpenCV axes: x right, y down, z forward) [m]. The trivial baseline
"observed points only" uses the object's masked depth points with normals estimated from them.
Results are averaged over objects, overall and per family (dataset: object family; env: object
name). Every method is compared with the first network on the same objects: the paired
difference of F1 and of CD with a 95 % percentile-bootstrap interval and p-value, resampling
the scenes (dataset items or env rounds; :func:`zerograsp_env.evaluation.statistics.paired_bootstrap`).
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

__all__ = ["ReconstructionConfig", "build_parser", "default_models", "env_object_ground_truth",
           "evaluate_env_reconstruction", "evaluate_reconstruction", "main", "markdown_table", "parse_weights",
           "plot_examples"]


@dataclass(frozen=True)
class ReconstructionConfig:
    """One ``zerograsp-reconstruction`` run: dataset scenes (``data``) or env scenes (``scene``).

    Attributes:
        data: Dataset folder (dataset mode); exactly one of data and scene is required.
        split: Split to evaluate (the test split holds objects never seen in training; dataset mode).
        weights: Weights to evaluate as [NAME=]FILE (the name defaults to the file's stem);
            empty: the shipped zerograsp and octree-unet weights.
        max_items: Evaluate only the first (scene, view) items (none: all; dataset mode).
        scene: Env mode: pile or packed scenes of ZeroGraspClutterRemoval-v0.
        object_dir: Env mode: folder of URDF (or mesh) objects, e.g. .../clutter-objects/packed/test;
            none for the env's built-in objects.
        rounds: Env mode: scenes to evaluate (one reset each).
        seed: Env mode: round r resets the env with seed * 1000000 + r (as zerograsp-clutter-removal).
        depth_noise: Env mode: GIGA's "dex" depth noise in the observations (as the benchmark).
        table_depth_scale: Env mode: divide the depth by its global scale error, measured on the
            table (:func:`policy.support_plane.table_corrected_depth`), before anything reads it,
            as the ``zerograsp`` policy does.
    """

    data: str | None = None
    split: str = "test"
    weights: tuple[str, ...] = ()
    max_items: int | None = None
    scene: str | None = None
    object_dir: str | None = None
    rounds: int = 50
    seed: int = 0
    depth_noise: bool = True
    table_depth_scale: bool = True

    def __post_init__(self) -> None:
        from zerograsp_env.clutter_removal_v0 import SCENES

        from .clutter_removal import ROUND_SEED_STRIDE

        if not self.data and not self.scene:
            raise ZeroGraspError("data or scene: one is required (--data DIR for dataset scenes, "
                                 "or --scene pile|packed for env scenes)")
        if self.data and self.scene:
            raise ZeroGraspError(f"data and scene: give only one (--data DIR or --scene pile|packed), "
                                 f"got data {self.data!r} and scene {self.scene!r}")
        if self.max_items is not None and self.max_items < 1:
            raise ZeroGraspError(f"max_items must be >= 1 or none, got {self.max_items}")
        if self.scene:
            if self.scene not in SCENES:
                raise ZeroGraspError(f"unknown scene {self.scene!r}; valid: {', '.join(SCENES)}")
            if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or not 1 <= self.rounds <= ROUND_SEED_STRIDE:
                raise ZeroGraspError(f"rounds must be an integer within 1..{ROUND_SEED_STRIDE}, got {self.rounds!r}")
            if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
                raise ZeroGraspError(f"seed must be an integer >= 0, got {self.seed!r}")
            if self.max_items is not None:
                raise ZeroGraspError("max_items applies to dataset scenes (--data); env scenes take --rounds")
        elif self.object_dir is not None:
            raise ZeroGraspError("object_dir applies to env scenes: it needs --scene pile|packed")
        if self.object_dir is not None and not Path(self.object_dir).is_dir():
            raise ZeroGraspError(f"object_dir {self.object_dir!r} is not a folder")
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


def _load_models(weights: str | dict[str, str] | None) -> tuple[dict[str, str], dict]:
    """``({name: file}, {name: network})`` of a weights file (``zerograsp``), ``{name: file}`` or
    None (:func:`default_models`)."""
    from policy.weights import load_model

    if weights is None:
        weights = default_models()
    elif not isinstance(weights, dict):
        weights = {"zerograsp": str(weights)}
    return dict(weights), {name: load_model(path) for name, path in weights.items()}


class _Scores:
    """Per-object metrics of every method, overall and per family, and their summaries.

    Both modes score an object with :meth:`add`: the observed points (normals estimated from
    them with ``knn`` neighbours) and each network's reconstruction against the ground truth,
    all in one frame [m].
    """

    def __init__(self, methods, knn: int):
        self.names = [*methods, "observed_points_only"]
        self.knn = knn
        self.per: dict[str, list] = {k: [] for k in self.names}
        self.fam: dict[str, dict[str, list]] = defaultdict(lambda: {k: [] for k in self.names})
        self.scene_of_object: list[int] = []

    def add(self, family: str, observed, gt, gt_normals, predictions: dict[str, dict], scene: int = 0) -> None:
        """Score one object.

        Args:
            family: Group of the per-family summary.
            observed: (P, 3) observed points [m].
            gt, gt_normals: (N, 3) ground-truth surface points [m] and unit normals.
            predictions: ``{method: {"points_m" (M, 3), "normals" (M, 3)}}`` (the network's
                output for this object).
            scene: The scene the object was seen in (the cluster of the paired bootstrap).
        """
        import torch

        from policy.metrics import reconstruction_metrics
        from policy.model import estimate_normals

        obs_n = estimate_normals(torch.from_numpy(np.ascontiguousarray(observed)), self.knn).numpy()
        rows = {"observed_points_only": reconstruction_metrics(observed, obs_n, gt, gt_normals)}
        for name, pred in predictions.items():
            # nothing reconstructed: F1 and NC 0, CD undefined (counted as the worst seen)
            rows[name] = (reconstruction_metrics(pred["points_m"], pred["normals"], gt, gt_normals)
                          if len(pred["points_m"]) else None)
        for k, m in rows.items():
            vals = (np.nan, 0.0, 0.0) if m is None else (m.chamfer_mm, m.f1, m.normal_consistency)
            self.per[k].append(vals)
            self.fam[family][k].append(vals)
        self.scene_of_object.append(int(scene))

    @staticmethod
    def _rows(rows: list) -> np.ndarray:
        """(N, 3) CD [mm], F1, NC per object; an undefined CD (nothing reconstructed) is the
        worst CD of the same method."""
        r = np.array(rows, dtype=float).reshape(-1, 3)
        cd = r[:, 0]
        r[:, 0] = np.where(np.isfinite(cd), cd, np.nanmax(cd) if np.isfinite(cd).any() else np.nan)
        return r

    @classmethod
    def summary(cls, rows: list) -> dict:
        r = cls._rows(rows)
        return {"objects": len(r), "chamfer_mm": round(float(np.mean(r[:, 0])), 3), "f1": round(float(r[:, 1].mean()), 2),
                "normal_consistency": round(float(r[:, 2].mean()), 2)}

    def paired(self) -> dict:
        """``{"reference": first method, method: {"f1": ..., "chamfer_mm": ...}}``: every other
        method minus the first on the same objects (:class:`PairedBootstrap` dicts, scenes
        resampled)."""
        from .statistics import paired_bootstrap

        ref = self.names[0]
        scenes = np.asarray(self.scene_of_object, dtype=int)
        groups = [np.flatnonzero(scenes == s) for s in np.unique(scenes)]
        base = self._rows(self.per[ref])
        out: dict = {"reference": ref}
        for name in self.names[1:]:
            rows = self._rows(self.per[name])
            out[name] = {metric: paired_bootstrap([rows[g, col] for g in groups], [base[g, col] for g in groups]).to_dict()
                         for metric, col in (("f1", 1), ("chamfer_mm", 0))} if len(groups) else {}
        return out

    def result(self) -> dict:
        """``{"methods": {name: summary}, name: summary..., "per_family": {family: {name: summary}},
        "paired": :meth:`paired`}``."""
        methods = {k: self.summary(v) for k, v in self.per.items()}
        return {"methods": methods, **methods,
                "per_family": {f: {k: self.summary(v[k]) for k in self.names} for f, v in sorted(self.fam.items())},
                "paired": self.paired()}


def evaluate_reconstruction(data: str, split: str = "test", weights: str | dict[str, str] | None = None,
                            max_items: int | None = None, progress: bool = True) -> dict:
    """Metrics of one or several networks and of the observed points, per object (dataset scenes).

    Args:
        data: Dataset folder.
        split: Split to evaluate (the test split holds objects never seen in training).
        weights: A weights file (reported as ``zerograsp``), ``{name: file}``, or None for
            :func:`default_models`.
        max_items: Evaluate only the first (scene, view) items.

    Returns:
        ``{"split", "items", "methods": {name: summary}, "per_family": {family: {name: summary}}}``
        plus each summary at the top level under its name (``observed_points_only`` too);
        a summary is ``{"objects", "chamfer_mm", "f1", "normal_consistency"}`` (CD in [mm], F1
        at 1 cm and NC as :func:`policy.metrics.reconstruction_metrics` gives them), all
        metrics in the camera frame; ``paired``: every other method against the first network on
        the same objects, ``{"reference": name, method: {"f1": d, "chamfer_mm": d}}`` with ``d``
        a :class:`~zerograsp_env.evaluation.statistics.PairedBootstrap` dict (method minus
        reference, (scene, view) items resampled).
    """
    from tqdm import tqdm

    from policy.data.dataset import GraspSceneDataset

    weights, models = _load_models(weights)
    scores = _Scores(models, next(iter(models.values())).config.normal_knn)
    ds = GraspSceneDataset(data, split)
    n = len(ds) if max_items is None else min(max_items, len(ds))
    for i in tqdm(range(n), desc=f"reconstruction {split}", disable=not progress):
        item = ds[i]
        if not item["objects"]:
            continue
        preds = {name: m.predict([item])[0] for name, m in models.items()}
        for j, obj in enumerate(item["objects"]):
            scores.add(obj["family"], obj["partial_points"], obj["surface_points"], obj["surface_normals"],
                       {name: p[j] for name, p in preds.items()}, scene=i)
    res = scores.result()
    return {"split": split, "items": n, "weights": weights, "methods": res.pop("methods"), **res}


def env_object_ground_truth(env, obs: dict, scene: dict, rng: np.random.Generator) -> list[dict]:
    """The complete ground-truth surface of every object of a network input, camera frame.

    Uses the PRIVILEGED ``env.unwrapped.privileged_objects()`` (true meshes and poses; for
    evaluation only, policies never see it), matched to ``scene["objects"]`` by segmentation
    label. Each object's visual mesh (``ObjectAsset.vertices_m`` / ``faces``, the mesh that is
    rendered; scaled as in the scene) is sampled as the dataset's ground truth
    (:func:`policy.data.object_labels.sample_surface`, ``ObjectLabelConfig().surface_points``
    points) and moved object -> world (``T_world_object``) -> camera (the inverse of
    ``obs["cam_to_world"]``, OpenCV axes: x right, y down, z forward).

    Args:
        env: A reset ``ZeroGraspClutterRemoval-v0`` (or ``ZeroGraspPick-v0``) env.
        obs: Its current observation (``cam_to_world`` (4, 4), world frame [m]).
        scene: :func:`policy.observation.scene_from_observation` of ``obs``.
        rng: Generator of the surface samples.

    Returns:
        One dict per matched object, in ``scene["objects"]`` order: ``index`` (position in
        ``scene["objects"]``), ``label``, ``name`` (the object's name without the ``#k`` suffix of
        repeated objects), ``partial_points`` (P, 3) the observed points, ``surface_points``
        (N, 3) float32 [m], ``surface_normals`` (N, 3) float32 unit outward, ``T_cam_object``
        (4, 4); all in the camera frame.
    """
    from policy.data.object_labels import ObjectLabelConfig, sample_surface

    count = ObjectLabelConfig().surface_points
    T_cam_world = np.linalg.inv(np.asarray(obs["cam_to_world"], dtype=float))
    truth = {int(o.label): o for o in env.unwrapped.privileged_objects()}
    out = []
    for j, obj in enumerate(scene["objects"]):
        true = truth.get(int(obj["label"]))
        if true is None:
            continue
        T = T_cam_world @ np.asarray(true.T_world_object, dtype=float)  # object -> camera
        R, t = T[:3, :3], T[:3, 3]
        pts, nrm = sample_surface(true.asset, count, rng)
        out.append({"index": j, "label": int(obj["label"]), "name": true.name.split("#")[0],
                    "partial_points": obj["partial_points"],
                    "surface_points": (pts @ R.T + t).astype(np.float32),
                    "surface_normals": (nrm @ R.T).astype(np.float32), "T_cam_object": T})
    return out


def evaluate_env_reconstruction(scene: str, object_dir: str | None, rounds: int = 50, seed: int = 0,
                                weights: str | dict[str, str] | None = None, depth_noise: bool = True,
                                table_depth_scale: bool = True, progress: bool = True) -> dict:
    """Metrics of one or several networks and of the observed points, per object (env scenes).

    One ``ZeroGraspClutterRemoval-v0`` env is made; round ``r`` resets it with
    :func:`~zerograsp_env.evaluation.clutter_removal.round_seed` ``(seed, r)`` (the same scenes
    as ``zerograsp-clutter-removal`` with that seed), builds the network input from the
    observation (:func:`policy.observation.scene_from_observation`: the env's segmentation,
    camera frame), reconstructs every object with each network (prior mean) and scores it
    against :func:`env_object_ground_truth`. Deterministic given the arguments.

    Args:
        scene: ``"pile"`` or ``"packed"``.
        object_dir: Folder of URDF (or mesh) objects; None for the env's built-in objects.
        rounds: Scenes to evaluate.
        seed: Round ``r`` uses the env seed ``seed * 1_000_000 + r``.
        weights: A weights file (reported as ``zerograsp``), ``{name: file}``, or None for
            :func:`default_models`.
        depth_noise: GIGA's "dex" depth noise in the observations.
        table_depth_scale: Divide the observed depth by its scale error measured on the table
            (the ``zerograsp`` policy's default; the env's segmentation gives the background),
            so that the networks and "observed points only" see what the policy sees.
        progress: A progress bar over the rounds.

    Returns:
        As :func:`evaluate_reconstruction` (``methods``, each summary under its name,
        ``per_family`` grouped by object name, ``paired`` with the rounds resampled, metrics in
        the camera frame: CD [mm], F1 at 1 cm, NC), with ``scene``, ``object_dir``, ``rounds``, ``seed``, ``depth_noise``,
        ``table_depth_scale``, ``items`` (rounds) and ``weights`` in place of ``split``.
    """
    import gymnasium as gym
    from tqdm import tqdm

    from policy.observation import scene_from_observation
    from policy.support_plane import table_corrected_depth

    from .clutter_removal import round_seed

    weights, models = _load_models(weights)
    scores = _Scores(models, next(iter(models.values())).config.normal_knn)
    # the env is registered by the zerograsp_env package (imported with this module)
    env = gym.make("ZeroGraspClutterRemoval-v0", scene=scene, object_dir=object_dir, depth_noise=depth_noise)
    try:
        for r in tqdm(range(rounds), desc=f"reconstruction {scene}", disable=not progress):
            rs = round_seed(seed, r)
            obs, _ = env.reset(seed=rs)
            if table_depth_scale:
                obs = {**obs, "depth": table_corrected_depth(obs["depth"], obs["intrinsics"], obs["cam_to_world"],
                                                             0.0, obs["segmentation"] == 0)}
            net_scene = scene_from_observation(obs)
            if not net_scene["objects"]:
                continue
            truth = env_object_ground_truth(env, obs, net_scene, np.random.default_rng(rs))
            preds = {name: m.predict([net_scene])[0] for name, m in models.items()}
            for obj in truth:
                scores.add(obj["name"], obj["partial_points"], obj["surface_points"], obj["surface_normals"],
                           {name: p[obj["index"]] for name, p in preds.items()}, scene=r)
    finally:
        env.close()
    res = scores.result()
    return {"scene": scene, "object_dir": object_dir, "rounds": rounds, "seed": seed, "depth_noise": depth_noise,
            "table_depth_scale": table_depth_scale, "items": rounds, "weights": weights,
            "methods": res.pop("methods"), **res}


def _difference(d: dict | None) -> str:
    """``+1.23 [+0.10, +2.40], p 0.031`` of a PairedBootstrap dict (``-`` when absent)."""
    if not d:
        return "-"
    if d.get("low") is None:
        return f"{d['estimate']:+.2f}"
    return f"{d['estimate']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}], p {d['p_value']:.3g}"


def markdown_table(res: dict) -> str:
    """The overall and per-family metrics as a Markdown table; with ``paired``, each method's
    F1 and CD difference from the first network [95 % CI] and p-value."""
    paired = res.get("paired") or {}
    ref = paired.get("reference")
    head = "| method | objects | CD [mm] | F1@1cm | NC |"
    if ref:
        head += f" F1 - {ref} [95 % CI], p | CD - {ref} [mm] [95 % CI], p |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in res["methods"].items():
        row = f"| {name} | {r['objects']} | {r['chamfer_mm']:.2f} | {r['f1']:.2f} | {r['normal_consistency']:.2f} |"
        if ref:
            d = paired.get(name) or {}
            row += f" {_difference(d.get('f1'))} | {_difference(d.get('chamfer_mm'))} |"
        lines.append(row)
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
                   help="also draw 4 objects: observed / reconstructed / true (dataset mode)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    specs = tuple(w.strip() for arg in (args.weights or ()) for w in arg.split(",") if w.strip())
    cfg = config_from_args(ReconstructionConfig, args, weights=specs)
    weights = parse_weights(cfg.weights)
    if cfg.scene:
        if args.figure:
            raise ZeroGraspError("--figure draws dataset objects: it needs --data")
        res = evaluate_env_reconstruction(cfg.scene, cfg.object_dir, cfg.rounds, cfg.seed, weights,
                                          depth_noise=cfg.depth_noise, table_depth_scale=cfg.table_depth_scale,
                                          progress=not args.quiet)
    else:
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
