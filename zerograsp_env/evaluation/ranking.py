"""Does a policy's own score rank its grasps? Executed precision@k and AUC on held-out scenes.

Example (``zerograsp-ranking``, or ``python -m zerograsp_env.evaluation.ranking``)::

    zerograsp-ranking --data data/zg13 --split val --policies geometric,zerograsp --scenes 20 \\
        --top-k 10 --json runs/ranking.json --plot runs/ranking.png

For each of the first ``scenes`` scenes of a generated split (:class:`policy.data.dataset.SceneIndex`)
and each policy found by name through the registry (:func:`zerograsp_env.policies.make_policy`):

1. The observation of one view (``camera``, default the ``side`` camera; noisy depth unless
   ``--clean-depth``) is rebuilt as in ``zerograsp-grasp-ap``
   (:func:`~.grasp_ap.observation_from_item`: rgb, depth [m], segmentation (label k + 1 =
   the scene's object k), intrinsics [px], cam_to_world (OpenCV camera axes to world, m), the
   arm at home in ``robot_qpos``).
2. The policy is reset with ``seed`` and asked for its ranked grasps,
   ``policy.rank_grasps(obs) -> (G, 17)`` world-frame GraspNet rows (col 0 score, 1 width [m],
   3 depth [m], 4:13 rotation row-major, 13:16 grasp point [m], col 16 the segmentation label
   of the object the grasp is on). A policy without ``rank_grasps`` is refused. Rows are
   ordered by decreasing score (stable: ties keep the policy's order); rows whose label is not
   one of the scene's objects are dropped (counted in ``rows_without_object``).
3. The objects of a scene are the same for every policy: the placed objects with at least
   ``min_visible_pixels`` pixels of valid depth in the view. Per object, the policy's top
   ``top_k`` grasps are each executed with the free-floating hand in the scene rebuilt at its
   stored poses, restored to that state before every try (the machinery of
   ``zerograsp-label-quality``: :func:`~.label_quality.hand_simulation`,
   :func:`~.label_quality.hand_outcome`). Success = the object the grasp was aimed at is in
   the hand after the retreat.

Reported per policy:

* ``precision_at_1``: fraction of objects whose top-1 grasp succeeds (an object the policy
  gives no grasp counts as a failure), with a 95 % bootstrap CI over scenes
  (:func:`~.statistics.bootstrap_ci`);
* ``precision_at_k``: mean over objects of the success fraction of its top ``min(k, n)``
  grasps (``n`` = grasps the policy gave that object; 0 for an object without any), same CI;
* ``auc``: ROC AUC of the score against the executed outcome over all executed grasps,
  ``U / (n_success n_fail)`` of :func:`scipy.stats.mannwhitneyu` (ties count 1/2; ``None``
  without both outcomes);
* ``auc_within_object``: the mean of that AUC per object, over the objects whose executed
  grasps have both outcomes (the pooled AUC also rewards scoring easy objects higher);
* ``reliability``: success rate per score bin (see :func:`reliability`), drawn by ``--plot``;
* ``paired``: for each pair of policies, precision@1 on the same objects compared with a paired
  bootstrap over scenes (:func:`~.statistics.paired_bootstrap`) and an exact McNemar test per
  object (:func:`~.statistics.mcnemar`).

Everything is deterministic given ``seed`` (policy seed and bootstrap seed).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from ..cli import command, config_from_args, config_parser
from ..errors import PhysicsError, ZeroGraspError
from .statistics import bootstrap_ci, mcnemar, paired_bootstrap

__all__ = [
    "PLOT_SCALES",
    "RankingConfig",
    "build_parser",
    "execute_rankings",
    "main",
    "make_ranking_policies",
    "markdown_table",
    "measure_ranking",
    "paired_comparison",
    "plot_reliability",
    "reliability",
    "scene_objects",
    "summarize_policy",
]

#: Score axes of the reliability plot: ``auto`` = ``raw`` when every policy's scores lie in
#: [0, 1], else ``percentile``.
PLOT_SCALES = ("auto", "raw", "percentile")
#: Bins of the reliability table / plot.
RELIABILITY_BINS = 10


@dataclass(frozen=True)
class RankingConfig:
    """One ``zerograsp-ranking`` run: does each policy's own score rank its executed grasps.

    Attributes:
        data: Dataset directory (required; zerograsp-generate --out).
        split: Dataset split (held-out scenes: ``val``).
        policies: Policy names (see zerograsp_env.policies.policy_names, or module:Class); each
            needs ``rank_grasps(obs)``.
        scenes: First N scenes of the split (all of them if the split has fewer).
        top_k: Grasps executed per object (the k of precision@k).
        camera: The view the policies see (a camera of the dataset: ``cell`` or ``side``).
        clean_depth: Show the policies the clean depth instead of the noisy one.
        min_visible_pixels: An object counts when it has at least this many pixels of valid
            depth in the view.
        plot_scale: Score axis of the reliability plot: raw scores, their rank percentiles
            within each policy, or auto (raw if every policy's scores lie in [0, 1]).
        seed: Policy seed (every policy is reset with it before every scene) and bootstrap seed.
    """

    data: str | None = None
    split: str = "val"
    policies: tuple[str, ...] = ("geometric",)
    scenes: int = 20
    top_k: int = 10
    camera: str = "side"
    clean_depth: bool = False
    min_visible_pixels: int = 50
    plot_scale: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.data:
            raise ZeroGraspError("--data DIR is required (a generated dataset)")
        names = (self.policies,) if isinstance(self.policies, str) else self.policies
        object.__setattr__(self, "policies", tuple(dict.fromkeys(n.strip() for n in names if n.strip())))
        if not self.policies:
            raise ZeroGraspError("--policies: expected at least one policy name")
        for name in ("scenes", "top_k", "min_visible_pixels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ZeroGraspError(f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}")
        if self.plot_scale not in PLOT_SCALES:
            raise ZeroGraspError(f"--plot-scale must be one of {list(PLOT_SCALES)}, got {self.plot_scale!r}")


# -------------------------------------------------------------------------------- policies
def make_ranking_policies(names) -> dict:
    """``{name: policy}`` for the registered policy names, each with ``rank_grasps``.

    Raises:
        ZeroGraspError: An unknown name (the message lists the installed ones) or a policy
            without ``rank_grasps(obs)`` (e.g. ``oracle``, ``vgn``: they only ``act``).
    """
    from zerograsp_env.policies import check_policy_name, make_policy

    for name in names:
        check_policy_name(name)  # before building any (some load weights)
    policies = {}
    for name in names:
        policy = make_policy(name)
        _check_ranking_policy(name, policy)
        policies[name] = policy
    return policies


def _check_ranking_policy(name: str, policy) -> None:
    if not callable(getattr(policy, "rank_grasps", None)):
        raise ZeroGraspError(f"policy {name!r} has no rank_grasps(obs) -> (G, 17) rows (it only acts), so its "
                             "grasps have no ranking to evaluate; policies with it: geometric, zerograsp and its "
                             "variants")


# ---------------------------------------------------------------------------------- scenes
def _check_camera(index, camera: str) -> None:
    cameras = [str(c) for c in index.config["scene"]["cameras"]]
    if camera not in cameras:
        raise ZeroGraspError(f"--camera {camera!r} is not a camera of {index.root}; its cameras: {cameras}")


def _view(index, scene: dict, camera: str) -> dict:
    cameras = [str(v["camera"]) for v in scene["views"]]
    if camera not in cameras:
        raise ZeroGraspError(f"--camera {camera!r} is not a camera of {index.root}; its cameras: {cameras}")
    return scene["views"][cameras.index(camera)]


def scene_objects(scene: dict, view: dict, depth: np.ndarray, min_visible_pixels: int) -> list[int]:
    """Indices k of the scene's placed objects with >= ``min_visible_pixels`` pixels of the
    view's segmentation label k + 1 that have valid depth (> 0) in ``depth`` (H, W) [m]."""
    seg = np.asarray(view["segmentation"])
    valid = np.asarray(depth) > 0
    labels, counts = np.unique(seg[valid], return_counts=True)
    visible = dict(zip(labels.tolist(), counts.tolist()))
    return [k for k in range(len(scene["object_ids"]))
            if scene["placed"][k] and visible.get(k + 1, 0) >= min_visible_pixels]


def _ordered_rows(policy, obs: dict) -> np.ndarray:
    """The policy's rows (G, 17), by decreasing score (stable), checked finite."""
    from .grasp_ap import ranked_rows

    rows = ranked_rows(policy, obs)
    if len(rows) and not np.all(np.isfinite(rows)):
        raise ValueError(f"{getattr(policy, 'name', policy)}.rank_grasps returned non-finite rows")
    return rows[np.argsort(-rows[:, 0], kind="stable")] if len(rows) else rows


def execute_rankings(data, policies: dict, split: str = "val", scenes: int = 20, top_k: int = 10,
                     camera: str = "side", noisy_depth: bool = True, min_visible_pixels: int = 50, seed: int = 0,
                     progress: bool = True) -> dict:
    """Ask each policy for its ranked grasps on the first ``scenes`` scenes and execute the
    top ``top_k`` per object with the floating hand (see the module docstring).

    Args:
        data: Dataset directory.
        policies: ``{name: policy}``, each with ``rank_grasps(obs) -> (G, 17)``.
        split, scenes, top_k, camera, min_visible_pixels, seed: As in :class:`RankingConfig`.
        noisy_depth: Show the noisy depth (else the clean one).
        progress: tqdm bar over the scenes.

    Returns:
        ``{"scenes": [per scene {"scene", "scene_index", "objects": [k, ...],
        "object_ids": [...]}], "policies": {name: {"rows": [per executed grasp {"scene",
        "object", "rank", "score", "success", "outcome"}], "rows_without_object",
        "policy_time_s", "execution_time_s"}}}``; ``scene`` is the position in the split,
        ``object`` the scene's object index k (label k + 1), ``rank`` 1-based within the
        object's grasps of that policy.

    Raises:
        ZeroGraspError: Bad dataset folder or split, a camera the dataset lacks, a policy
            without ``rank_grasps``.
    """
    from policy.data.dataset import SceneIndex
    from tqdm import tqdm

    from ..grasp import Grasp, actions_from_graspnet_array
    from ..hand_execution import FloatingHandExecutor
    from .grasp_ap import observation_from_item
    from .label_quality import hand_outcome, hand_simulation, scene_asset_loader

    for name, policy in policies.items():
        _check_ranking_policy(name, policy)
    index = SceneIndex(data, split)  # checks the folder and the split (clear errors)
    _check_camera(index, camera)
    n_scenes = min(int(scenes), len(index))
    if n_scenes < 1:
        raise ZeroGraspError(f"{data}: split {split!r} has no scenes")
    assets_of = scene_asset_loader(index)
    executor = FloatingHandExecutor()
    out_scenes = []
    out = {n: {"rows": [], "rows_without_object": 0, "policy_time_s": 0.0, "execution_time_s": 0.0}
           for n in policies}
    for s in tqdm(range(n_scenes), desc="ranking", unit="scene", disable=not progress):
        scene = index.load_scene(s)
        view = _view(index, scene, camera)
        depth = view["depth_noisy"] if noisy_depth else view["depth"]
        obs = observation_from_item({**view, "depth": depth})
        objects = scene_objects(scene, view, depth, min_visible_pixels)
        out_scenes.append({"scene": s, "scene_index": int(scene["scene_index"]), "objects": objects,
                           "object_ids": [scene["object_ids"][k] for k in objects]})
        if not objects:
            continue
        sim = None
        for name, policy in policies.items():
            policy.reset(seed)
            t0 = time.perf_counter()
            rows = _ordered_rows(policy, obs)
            out[name]["policy_time_s"] += time.perf_counter() - t0
            labels = np.rint(rows[:, 16]).astype(int) if len(rows) else np.zeros(0, int)
            out[name]["rows_without_object"] += int(np.count_nonzero(~np.isin(labels, [k + 1 for k in objects])))
            t0 = time.perf_counter()
            for k in objects:
                top = rows[labels == k + 1][:top_k]
                if len(top) and sim is None:
                    sim = hand_simulation(assets_of(scene), scene)
                    state = sim.get_state()
                for rank, row in enumerate(top, start=1):
                    sim.set_state(state)
                    try:
                        grasp = Grasp.from_action(actions_from_graspnet_array(row[None])[0])
                    except ValueError:  # an action the env would refuse (e.g. not a rotation)
                        outcome, ok = "invalid_grasp", False
                    else:
                        try:
                            outcome, ok = hand_outcome(executor, sim, k, grasp)
                        except PhysicsError:
                            outcome, ok = "physics_error", False
                    out[name]["rows"].append({"scene": s, "object": int(k), "rank": rank, "score": float(row[0]),
                                              "success": bool(ok), "outcome": outcome})
            out[name]["execution_time_s"] += time.perf_counter() - t0
    return {"scenes": out_scenes, "policies": out}


# --------------------------------------------------------------------------------- figures
def _per_object(rows: list[dict], scenes: list[dict], top_k: int) -> tuple[list[list[float]], list[list[float]]]:
    """Per scene with objects, per object (in order): top-1 success and top-``min(k, n)``
    success fraction (0 for an object without grasps)."""
    by_object: dict[tuple[int, int], list[dict]] = {}
    for r in rows:
        by_object.setdefault((r["scene"], r["object"]), []).append(r)
    p1, pk = [], []
    for sc in scenes:
        if not sc["objects"]:
            continue
        a, b = [], []
        for k in sc["objects"]:
            got = sorted(by_object.get((sc["scene"], k), []), key=lambda r: r["rank"])[:top_k]
            a.append(float(bool(got) and got[0]["success"]))
            b.append(float(np.mean([r["success"] for r in got])) if got else 0.0)
        p1.append(a)
        pk.append(b)
    return p1, pk


def _percentiles(scores) -> np.ndarray:
    """Rank percentiles in (0, 1] of ``scores`` (average ranks for ties)."""
    from scipy.stats import rankdata

    scores = np.asarray(scores, dtype=float)
    return rankdata(scores) / len(scores) if len(scores) else scores


def reliability(scores, success, scale: str = "raw", bins: int = RELIABILITY_BINS) -> list[dict]:
    """Empirical success rate per score bin.

    Args:
        scores: (N,) the policy's scores of its executed grasps.
        success: (N,) their outcomes.
        scale: ``raw``: ``bins`` uniform bins over [0, 1] (scores outside are clipped into the
            end bins); ``percentile``: the scores' rank percentiles within this policy, in
            ``bins`` uniform bins (= quantile bins of the scores).
        bins: Number of bins.

    Returns:
        Per non-empty bin ``{"low", "high", "mean_x", "success_rate", "count"}`` (``low`` /
        ``high`` / ``mean_x`` on the chosen axis).
    """
    x = np.asarray(scores, dtype=float) if scale == "raw" else _percentiles(scores)
    y = np.asarray(success, dtype=float)
    which = np.clip(np.floor(x * bins - 1e-9 * (scale != "raw")).astype(int), 0, bins - 1)
    out = []
    for b in range(bins):
        m = which == b
        if m.any():
            out.append({"low": b / bins, "high": (b + 1) / bins, "mean_x": round(float(x[m].mean()), 4),
                        "success_rate": round(float(y[m].mean()), 4), "count": int(m.sum())})
    return out


def summarize_policy(rows: list[dict], scenes: list[dict], top_k: int, seed: int = 0) -> dict:
    """Figures of one policy from its executed rows (see :func:`execute_rankings`).

    Returns:
        ``objects``, ``objects_with_grasps``, ``grasps_executed``, ``grasp_success_rate``,
        ``precision_at_1`` / ``precision_at_k`` (:class:`~.statistics.BootstrapCI` dicts over
        scenes), ``top_k``, ``auc`` (pooled over all executed grasps), ``auc_within_object``
        (the mean AUC of the objects whose executed grasps have both outcomes, so the ranking
        among one object's grasps, not which objects are easy; ``None`` without such an object),
        ``objects_with_both_outcomes``, ``outcomes``.
    """
    p1, pk = _per_object(rows, scenes, top_k)
    if not p1:
        raise ZeroGraspError("no scene has a visible object: nothing to rank (lower --min-visible-pixels?)")
    from policy.metrics import grouped_auc

    success = [r["success"] for r in rows]
    objects = np.array([f"{r['scene']}/{r['object']}" for r in rows], dtype=str)
    split = grouped_auc(np.array([r["score"] for r in rows], dtype=float), np.array(success, dtype=bool), objects)
    return {
        "objects": int(sum(len(a) for a in p1)),
        "objects_with_grasps": len(set(objects.tolist())),
        "grasps_executed": len(rows),
        "grasp_success_rate": round(float(np.mean(success)), 4) if rows else None,
        "precision_at_1": bootstrap_ci(p1, seed=seed).to_dict(),
        "precision_at_k": bootstrap_ci(pk, seed=seed).to_dict(),
        "top_k": int(top_k),
        "auc": split["auc"] if np.isfinite(split["auc"]) else None,  # None (JSON null) without both outcomes
        "auc_within_object": round(split["within"], 4) if np.isfinite(split["within"]) else None,
        "objects_with_both_outcomes": split["groups_with_both"],
        "outcomes": dict(Counter(r["outcome"] for r in rows)),
    }


def paired_comparison(rows_a: list[dict], rows_b: list[dict], scenes: list[dict], seed: int = 0) -> dict:
    """Precision@1 of policy a minus policy b on the same objects: ``bootstrap`` (paired
    bootstrap over scenes: estimate, CI, p-value) and ``mcnemar`` (exact test per object)."""
    a, _ = _per_object(rows_a, scenes, 1)
    b, _ = _per_object(rows_b, scenes, 1)
    return {
        "bootstrap": paired_bootstrap(a, b, seed=seed).to_dict(),
        "mcnemar": mcnemar([v for c in a for v in c], [v for c in b for v in c]).to_dict(),
    }


def _plot_scale(results: dict, scale: str) -> str:
    if scale != "auto":
        return scale
    scores = [r["score"] for res in results.values() for r in res["rows"]]
    return "raw" if all(0.0 <= s <= 1.0 for s in scores) else "percentile"


def measure_ranking(cfg: RankingConfig, policies: dict | None = None, progress: bool = True) -> dict:
    """Run :func:`execute_rankings` for ``cfg`` and summarise it.

    Args:
        cfg: The run.
        policies: ``{name: policy}`` to use instead of building ``cfg.policies`` by name
            (:func:`make_ranking_policies`).
        progress: tqdm bar over the scenes.

    Returns:
        The run's settings, ``plot_scale`` (the resolved one), per policy under ``policies``
        its :func:`summarize_policy` figures with ``reliability``, ``seconds_per_scene``
        (policy and execution) and ``rows`` (the executed grasps), and ``paired``: per pair
        ``{"a", "b", ...}`` of :func:`paired_comparison`.
    """
    from policy.data.dataset import SceneIndex
    from zerograsp_env.policies import check_policy_name

    t0 = time.perf_counter()
    for name in (cfg.policies if policies is None else ()):
        check_policy_name(name)
    for name, policy in (policies or {}).items():
        _check_ranking_policy(name, policy)
    _check_camera(SceneIndex(cfg.data, cfg.split), cfg.camera)  # before loading any weights
    if policies is None:
        policies = make_ranking_policies(cfg.policies)
    raw = execute_rankings(cfg.data, policies, cfg.split, cfg.scenes, cfg.top_k, cfg.camera, not cfg.clean_depth,
                           cfg.min_visible_pixels, cfg.seed, progress)
    scenes = raw["scenes"]
    scale = _plot_scale(raw["policies"], cfg.plot_scale)
    out = {"data": str(cfg.data), "split": cfg.split, "camera": cfg.camera, "noisy_depth": not cfg.clean_depth,
           "scenes": len(scenes), "top_k": cfg.top_k, "min_visible_pixels": cfg.min_visible_pixels, "seed": cfg.seed,
           "plot_scale": scale, "policies": {}, "paired": [], "scene_objects": scenes}
    for name, res in raw["policies"].items():
        rows = res["rows"]
        summary = summarize_policy(rows, scenes, cfg.top_k, cfg.seed)
        summary["rows_without_object"] = res["rows_without_object"]
        summary["reliability"] = reliability([r["score"] for r in rows], [r["success"] for r in rows], scale)
        summary["policy_seconds_per_scene"] = round(res["policy_time_s"] / len(scenes), 3)
        summary["execution_seconds_per_scene"] = round(res["execution_time_s"] / len(scenes), 3)
        summary["rows"] = rows
        out["policies"][name] = summary
    for a, b in combinations(list(raw["policies"]), 2):
        out["paired"].append({"a": a, "b": b, **paired_comparison(raw["policies"][a]["rows"],
                                                                   raw["policies"][b]["rows"], scenes, cfg.seed)})
    out["wall_seconds"] = round(time.perf_counter() - t0, 2)
    return out


# ---------------------------------------------------------------------------------- output
def _ci(d: dict) -> str:
    lo, hi = d["low"], d["high"]
    return f"{d['estimate']:.3f} [{lo:.3f}, {hi:.3f}]" if lo is not None else f"{d['estimate']:.3f}"


def markdown_table(result: dict) -> str:
    """Markdown table of :func:`measure_ranking`'s result: one row per policy, then the pairs."""
    k = result["top_k"]
    lines = [f"| policy | P@1 [95 % CI] | P@{k} [95 % CI] | AUC | AUC within object (objects) | objects | "
             "with grasps | grasps | policy s/scene | execution s/scene |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in result["policies"].items():
        auc = "-" if s["auc"] is None else f"{s['auc']:.3f}"
        within = "-" if s["auc_within_object"] is None else f"{s['auc_within_object']:.3f}"
        lines.append(f"| {name} | {_ci(s['precision_at_1'])} | {_ci(s['precision_at_k'])} | {auc} | "
                     f"{within} ({s['objects_with_both_outcomes']}) | {s['objects']} | "
                     f"{s['objects_with_grasps']} | {s['grasps_executed']} | {s['policy_seconds_per_scene']:.2f} | "
                     f"{s['execution_seconds_per_scene']:.2f} |")
    for p in result["paired"]:
        bs, mc = p["bootstrap"], p["mcnemar"]
        pb = "-" if bs["p_value"] is None else f"{bs['p_value']:.3g}"
        lines.append(f"\nP@1 {p['a']} - {p['b']}: {_ci(bs)}, bootstrap p = {pb}; McNemar {mc['b10']}:{mc['b01']} "
                     f"discordant objects, p = {mc['p_value']:.3g}")
    return "\n".join(lines)


def plot_reliability(result: dict, path: str | Path) -> Path:
    """Reliability plot: success rate per score bin, one line per policy, counts at the points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .output import write_figure

    raw = result["plot_scale"] == "raw"
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for name, s in result["policies"].items():
        rel = s["reliability"]
        if not rel:
            continue
        x, y = [b["mean_x"] for b in rel], [b["success_rate"] for b in rel]
        line, = ax.plot(x, y, marker="o", label=f"{name} (AUC {'-' if s['auc'] is None else format(s['auc'], '.2f')})")
        for b in rel:
            ax.annotate(str(b["count"]), (b["mean_x"], b["success_rate"]), textcoords="offset points",
                        xytext=(0, 5), ha="center", fontsize=7, color=line.get_color())
    if raw:
        ax.plot([0, 1], [0, 1], color="0.7", linestyle="--", linewidth=1, label="calibrated")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.08)
    ax.set_xlabel("score (raw)" if raw else "score rank percentile within the policy")
    ax.set_ylabel("executed success rate (floating hand)")
    how = f"raw score, {RELIABILITY_BINS} uniform bins" if raw else \
        f"score rank percentile, {RELIABILITY_BINS} quantile bins"
    ax.set_title(f"Reliability: top-{result['top_k']} grasps per object, {result['scenes']} {result['split']} "
                 f"scenes\n({how}; numbers = grasps per bin)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return write_figure(path, fig)


def build_parser():
    """The ``zerograsp-ranking`` parser: :class:`RankingConfig`, ``--json``, ``--plot``, ``--quiet``."""
    p = config_parser(RankingConfig, prog="zerograsp-ranking", description=__doc__.split("\n")[0],
                      choices={"split": ("train", "val", "test"), "plot_scale": PLOT_SCALES})
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the figures and every executed grasp here")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="write the reliability plot here")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-ranking --data DIR [--policies a,b] [--scenes 20] [--top-k 10] [--json F] [--plot F]``."""
    from .output import write_json

    args = build_parser().parse_args(argv)
    cfg = config_from_args(RankingConfig, args)
    result = measure_ranking(cfg, progress=not args.quiet)
    print(markdown_table(result))
    if args.json:
        write_json(args.json, result)
    if args.plot:
        plot_reliability(result, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
