"""Grasp AP of registered policies on dataset scenes (stage: running policies over the items
of a generated split, and the command line), ``zerograsp-grasp-ap``.

Example::

    zerograsp-grasp-ap --data ~/.cache/zerograsp/datasets/zg --split test \\
        --policies geometric --scenes 20 --json runs/grasp_ap.json --markdown runs/grasp_ap.md

The metric itself (GraspNet-1Billion's protocol on arrays) is :mod:`.grasp_ap_metric`. The
command evaluates policies found through the registry (:func:`zerograsp_env.policies.make_policy`)
on the first N (scene, view) items of a generated split: the observation is rebuilt from the
item (noisy depth by default, the robot at home), the ground truth is every PLACED object of the
scene (visible in the view or not) moved from the camera to the world frame with
``cam_to_world``. A policy is asked for its ranked grasps with :func:`ranked_rows`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np

from zerograsp_env.camera import transform_points
from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import GRASPNET_ROW_SIZE, graspnet_array_from_grasps

from .evaluate import check_run_fields
from .grasp_ap_metric import APConfig, SceneGraspEvaluation, evaluate_scene, summarize
from .output import write_json, write_text

__all__ = [
    "GraspAPRunConfig",
    "build_parser",
    "evaluate_items",
    "ground_truth_from_item",
    "home_robot_qpos",
    "main",
    "markdown_table",
    "observation_from_item",
    "ranked_rows",
]


# -------------------------------------------------------------------------------- policies
def ranked_rows(policy, obs: dict) -> np.ndarray:
    """The policy's ranked grasps as world-frame GraspNet rows (N, 17), best first.

    Uses ``policy.rank_grasps(obs)`` when the policy has it; otherwise ``policy.act(obs)`` and
    its ``candidates`` (list of :class:`~zerograsp_env.grasp.Grasp`, best first, TCP
    convention), or ``[output.grasp]`` when there are no candidates but a grasp, converted with
    :func:`zerograsp_env.grasp.graspnet_array_from_grasps` (depth 0.02 m, object id -1). Rows
    without a score ranking (all scores equal) keep the given order in :func:`~.grasp_ap_metric.evaluate_scene`.

    Raises:
        ValueError: ``rank_grasps`` returned something that is not (N, 17).
    """
    rank = getattr(policy, "rank_grasps", None)
    if callable(rank):
        rows = np.asarray(rank(obs), dtype=float)
        if rows.size == 0:
            return np.zeros((0, GRASPNET_ROW_SIZE))
        if rows.ndim != 2 or rows.shape[1] != GRASPNET_ROW_SIZE:
            raise ValueError(f"{getattr(policy, 'name', policy)}.rank_grasps: expected shape (N, 17), found {rows.shape}")
        return rows
    out = policy.act(obs)
    grasps = list(out.candidates) if out.candidates else ([out.grasp] if out.grasp is not None else [])
    if not grasps:
        return np.zeros((0, GRASPNET_ROW_SIZE))
    return graspnet_array_from_grasps(grasps)


# ------------------------------------------------------------------------------- dataset
def home_robot_qpos() -> np.ndarray:
    """(9,) the robot's home configuration: 7 arm joints [rad] + 2 finger joints (open) [m]."""
    from zerograsp_env.hand import MAX_OPENING_M
    from zerograsp_env.robot_description import HOME_QPOS_RAD

    return np.concatenate([HOME_QPOS_RAD, [MAX_OPENING_M / 2, MAX_OPENING_M / 2]]).astype(np.float64)


def observation_from_item(item: dict) -> dict:
    """A ``ZeroGraspPick-v0``-like observation from a :class:`GraspSceneDataset` item.

    Keys: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 [m], ``segmentation`` (H, W) int32
    (label k + 1 = the scene's object k, as in the env), ``intrinsics`` (3, 3),
    ``cam_to_world`` (4, 4) and ``robot_qpos`` (9,) = the home configuration.
    """
    return {
        "rgb": np.asarray(item["rgb"], dtype=np.uint8),
        "depth": np.asarray(item["depth"], dtype=np.float32),
        "segmentation": np.asarray(item["segmentation"]).astype(np.int32),
        "intrinsics": np.asarray(item["intrinsics"], dtype=np.float64),
        "cam_to_world": np.asarray(item["cam_to_world"], dtype=np.float64),
        "robot_qpos": home_robot_qpos(),
    }


def ground_truth_from_item(item: dict) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per object of the item its surface points (M, 3) [m] and outward normals (M, 3), moved
    from the camera to the world frame with ``cam_to_world``."""
    C = np.asarray(item["cam_to_world"], dtype=float)
    if C.shape != (4, 4):
        raise ValueError(f"cam_to_world: expected shape (4, 4), found {C.shape}")
    pts = [transform_points(o["surface_points"], C) for o in item["objects"]]
    nrm = [np.asarray(o["surface_normals"], dtype=float) @ C[:3, :3].T for o in item["objects"]]
    return pts, nrm


def evaluate_items(
    items: Iterable[dict],
    policies: dict,
    config: APConfig = APConfig(),
    seed: int = 0,
    progress: bool = True,
    total: int | None = None,
) -> dict:
    """Evaluate policies on dataset items; each item is loaded once and shown to every policy.

    Args:
        items: :class:`GraspSceneDataset`-like items (``rgb``, ``depth``, ``segmentation``,
            ``intrinsics``, ``cam_to_world``, ``objects`` with camera-frame surfaces).
        policies: ``{name: policy}``; each is reset with ``seed`` before every item.
        config: Protocol parameters.
        seed: Policy seed.
        progress: tqdm bar over the items.
        total: Item count for the bar.

    Returns:
        ``{name: {"summary": APSummary dict + timings, "scenes": [per-scene dicts]}}``.
    """
    from tqdm import tqdm

    evals: dict[str, list[SceneGraspEvaluation]] = {n: [] for n in policies}
    scenes: dict[str, list[dict]] = {n: [] for n in policies}
    for i, item in enumerate(tqdm(items, total=total, desc="grasp AP", unit="scene", disable=not progress)):
        obs = observation_from_item(item)
        pts, nrm = ground_truth_from_item(item)
        for name, policy in policies.items():
            policy.reset(seed)
            t0 = time.perf_counter()
            rows = ranked_rows(policy, obs)
            t1 = time.perf_counter()
            ev = evaluate_scene(rows, pts, nrm, config)
            t2 = time.perf_counter()
            evals[name].append(ev)
            d = {"item": i, "scene_index": int(item.get("scene_index", -1)), "num_objects": len(pts)}
            d.update(ev.to_dict())
            d.update({"policy_time_s": t1 - t0, "eval_time_s": t2 - t1})
            scenes[name].append(d)
    out = {}
    for name in policies:
        s = summarize(evals[name]).to_dict()
        sc = scenes[name]
        s["mean_grasps_per_scene"] = float(np.mean([d["num_input"] for d in sc])) if sc else float("nan")
        s["mean_evaluated_per_scene"] = float(np.mean([d["num_evaluated"] for d in sc])) if sc else float("nan")
        s["policy_time_per_scene_s"] = float(np.mean([d["policy_time_s"] for d in sc])) if sc else float("nan")
        s["eval_time_per_scene_s"] = float(np.mean([d["eval_time_s"] for d in sc])) if sc else float("nan")
        out[name] = {"summary": s, "scenes": sc}
    return out


def markdown_table(results: dict) -> str:
    """Markdown table of :func:`evaluate_items` results, one row per policy."""
    lines = [
        "| policy | AP | AP0.8 | AP0.4 | scenes | mean grasps per scene | time per scene s | eval time per scene s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        s = r["summary"]
        lines.append(
            f"| {name} | {s['ap']:.2f} | {s['ap_08']:.2f} | {s['ap_04']:.2f} | {s['num_scenes']} | "
            f"{s['mean_grasps_per_scene']:.1f} | {s['policy_time_per_scene_s']:.2f} | {s['eval_time_per_scene_s']:.2f} |"
        )
    return "\n".join(lines)


def _config_dict(config: APConfig) -> dict:
    d = asdict(config)
    d["friction_coefficients"] = list(config.friction_coefficients)
    return d


@dataclass(frozen=True)
class GraspAPRunConfig:
    """One ``zerograsp-grasp-ap`` run.

    Attributes:
        data: Generated dataset folder (with manifest.json); required.
        split: Split of the dataset.
        policies: Policy names (see zerograsp_env.policies.policy_names, or module:Class), in
            table order.
        scenes: First N (scene, view) items of the split.
        clean_depth: Show the policies the clean depth instead of the noisy one.
        open_margin: Added to each grasp width [m] (APConfig.open_margin_m).
        seed: Policy seed (every policy is reset with it before every item).
    """

    data: str | None = None
    split: str = "test"
    policies: tuple[str, ...] = ("geometric",)
    scenes: int = 20
    clean_depth: bool = False
    open_margin: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("data: a generated dataset folder is required (--data DIR)")
        names = (self.policies,) if isinstance(self.policies, str) else self.policies
        object.__setattr__(self, "policies", tuple(dict.fromkeys(n.strip() for n in names if n.strip())))
        if not self.policies:
            raise ZeroGraspError("policies: expected at least one policy name")
        check_run_fields(self)


def build_parser():
    """The ``zerograsp-grasp-ap`` command line: every :class:`GraspAPRunConfig` field, plus
    ``--json FILE.json``, ``--markdown FILE.md`` and ``--quiet`` (``--no-progress``)."""
    p = config_parser(GraspAPRunConfig, prog="zerograsp-grasp-ap",
                      description="GraspNet-style grasp AP of registered policies on dataset scenes.")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write everything here")
    p.add_argument("--markdown", default=None, metavar="FILE.md", help="write the table here")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    import zerograsp_env  # noqa: F401  (registers the env, loads pinocchio first)
    from zerograsp_env.policies import check_policy_name, make_policy

    from policy.data.dataset import GraspSceneDataset

    args = build_parser().parse_args(argv)
    run = config_from_args(GraspAPRunConfig, args)
    for name in run.policies:
        check_policy_name(name)
    config = APConfig(open_margin_m=run.open_margin)
    policies = {n: make_policy(n) for n in run.policies}
    # min_visible_pixels=0: every placed object is ground truth, seen in this view or not.
    ds = GraspSceneDataset(run.data, run.split, noisy_depth=not run.clean_depth, min_visible_pixels=0)
    n = min(run.scenes, len(ds))
    results = evaluate_items((ds[i] for i in range(n)), policies, config, seed=run.seed,
                             progress=not args.quiet, total=n)
    table = markdown_table(results)
    print(table)
    if args.markdown:
        write_text(args.markdown, table + "\n")
    if args.json:
        doc = {"data": str(run.data), "split": run.split, "scenes": n, "noisy_depth": not run.clean_depth,
               "seed": run.seed, "config": _config_dict(config), "policies": results}
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
