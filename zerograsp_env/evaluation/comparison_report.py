"""The comparison's report (stage: formatting): the table rows, ``comparison.md``,
``comparison.png`` and ``comparison.json`` of :func:`zerograsp_env.evaluation.compare.compare`.

Everything here is a pure function of the comparison's result dict (the summaries of
:func:`zerograsp_env.evaluation.evaluate.summarize`), so it can be checked on a canned one.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

from zerograsp_env.cache import atomic_write_bytes

from .output import write_json, write_text

__all__ = [
    "format_markdown",
    "format_markdown_table",
    "known_graspable",
    "plot_comparison",
    "table_rows",
    "write_report",
]

_TABLE_HEADER = (
    "| policy | objects | success % | first-attempt % | mean attempts | policy s/attempt (median / mean) "
    "| top failure reasons |"
)


def known_graspable(graspability: dict, summaries: dict[str, dict]) -> dict[tuple[int, str], bool]:
    """Objects known to be graspable: ``{(scene, name): bool}`` for every object of the scenes.

    Known graspable = a physics-verified label grasp is free and reachable at the start of the
    scene (:mod:`zerograsp_env.evaluation.graspability`), or some policy of this comparison put
    the object in the bin. The label test alone misses objects (only a few hundred label grasps
    per object are physics-verified, sampled without the table), hence the union; objects
    outside the set are the ones that neither the labels nor any policy could pick.
    """
    known = {(s["scene"], o["name"]): bool(o["graspable"]) for s in graspability["scenes"] for o in s["objects"]}
    for summary in summaries.values():
        for o in summary["objects"]:
            key = (o["scene"], o["name"])
            known[key] = known.get(key, False) or bool(o["success"])
    return known


def _top_failures(counts: dict[str, int], k: int = 3) -> str:
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[:k]
    return ", ".join(f"{name} {n}" for name, n in ranked) if ranked else "-"


def _round(value, digits: int):
    return None if value is None else round(float(value), digits)


def table_rows(summaries: dict[str, dict], graspable: dict[tuple[int, str], bool] | None = None) -> list[dict]:
    """One row per policy with the numbers exactly as the table shows them.

    Keys: policy, objects, success_pct, first_attempt_pct (1 decimal), mean_attempts
    (2 decimals), policy_s_median, policy_s_mean (3 decimals, None if no attempt),
    top_failures (the 3 most frequent failure reasons with counts), failure_reason_counts;
    with ``graspable`` (:func:`known_graspable`) also graspable_objects,
    graspable_success_pct and graspable_first_attempt_pct over the known graspable objects.
    """
    rows = []
    for policy, s in summaries.items():
        extra = {}
        if graspable is not None:
            sel = [o for o in s["objects"] if graspable.get((o["scene"], o["name"]), False)]
            n = max(1, len(sel))
            extra = {
                "graspable_objects": len(sel),
                "graspable_success_pct": round(100 * sum(bool(o["success"]) for o in sel) / n, 1),
                "graspable_first_attempt_pct": round(
                    100 * sum(bool(o["success"]) and o["attempts"] == 1 for o in sel) / n, 1),
            }
        rows.append(
            {
                "policy": policy,
                "objects": int(s["num_objects"]),
                "success_pct": round(100 * s["success_rate"], 1),
                "first_attempt_pct": round(100 * s["first_attempt_success_rate"], 1),
                "mean_attempts": round(s["mean_attempts"], 2),
                "policy_s_median": _round(s.get("policy_time_per_attempt_s"), 3),
                "policy_s_mean": _round(s.get("policy_time_per_attempt_mean_s"), 3),
                "top_failures": _top_failures(s.get("failure_reason_counts", {})),
                "failure_reason_counts": dict(s.get("failure_reason_counts", {})),
                **extra,
            }
        )
    return rows


def _fmt_s(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def format_markdown_table(rows: list[dict]) -> str:
    """The comparison table as Markdown (one row per policy)."""
    graspable = bool(rows) and "graspable_objects" in rows[0]
    header, rule = _TABLE_HEADER, "|---|---|---|---|---|---|---|"
    if graspable:
        header = header.replace("| mean attempts", "| known graspable: objects / success % / first-attempt % | mean attempts")
        rule += "---|"
    lines = [header, rule]
    for r in rows:
        g = (f"{r['graspable_objects']} / {r['graspable_success_pct']:.1f} / {r['graspable_first_attempt_pct']:.1f} | "
             if graspable else "")
        lines.append(
            f"| `{r['policy']}` | {r['objects']} | {r['success_pct']:.1f} | {r['first_attempt_pct']:.1f} | {g}"
            f"{r['mean_attempts']:.2f} | {_fmt_s(r['policy_s_median'])} / {_fmt_s(r['policy_s_mean'])} | "
            f"{r['top_failures']} |"
        )
    return "\n".join(lines)


def format_markdown(result: dict) -> str:
    """``comparison.md``: title, table, the command, objects and config."""
    cfg = result["config"]
    objects = result["objects"]
    if objects["source"] == "library":
        what = (f"object library `{objects['split']}` split ({objects['num_files']} objects, "
                f"library key `{objects['library_key']}`, `{objects['dir']}`)")
    elif objects["source"] == "builtin":
        what = "the env's built-in objects"
    else:
        what = f"mesh folder `{objects['dir']}` (scale `{cfg['object_scale']}`)"
    lo, hi = cfg["objects_per_scene"]
    reused = [p for p, r in result["reused"].items() if r]
    lines = [
        "# Closed-loop policy comparison",
        "",
        (f"{cfg['scenes']} scenes per policy (scene i: seed {cfg['seed']} + i, same scenes for every policy), "
         f"{lo}-{hi} objects per scene from {what}, up to {cfg['max_attempts']} attempts per object, "
         f"{cfg['width']}x{cfg['height']}, depth noise {'on' if cfg['depth_noise'] else 'off'}."),
        "",
        format_markdown_table(result["rows"]),
        "",
        ("Success = the object ends in the drop bin. Mean attempts count objects that reached the bin "
         "without an attempt of their own as 0. Policy time = wall time of `policy.act` per attempt. "
         "Failure reasons count failed attempts, plus objects that left the pick area."
         + (" Known graspable = a physics-verified label grasp is collision-free and reachable at the start "
            "of the scene (`zerograsp-graspability`, labels from `" + str(cfg.get("labels")) + "`), or some "
            "policy of this table picked the object." if cfg.get("labels") else "")),
        "",
        "Command:",
        "",
        "```bash",
        result["command"],
        "```",
        "",
        "Config:",
        "",
        "```json",
        json.dumps(cfg, indent=1),
        "```",
        "",
        f"Wall time {result['wall_time_s']:.0f} s" + (f" (reused: {', '.join(reused)})." if reused else "."),
        "",
    ]
    return "\n".join(lines)


def plot_comparison(result: dict, path: str | Path) -> Path:
    """``comparison.png``: success and first-attempt success per policy; policy time per attempt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = result["rows"]
    names = [r["policy"] for r in rows]
    x = np.arange(len(rows))
    graspable = bool(rows) and "graspable_objects" in rows[0]
    w = 0.27 if graspable else 0.38
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(max(9.0, 1.6 * len(rows) + 5.0), 4.2), constrained_layout=True)
    series = [("success_pct", "success"), ("first_attempt_pct", "first attempt")]
    if graspable:
        series.append(("graspable_success_pct", f"success, known graspable ({rows[0]['graspable_objects']})"))
    for j, (key, label) in enumerate(series):
        offset = (j - (len(series) - 1) / 2) * w
        values = [r[key] for r in rows]
        bars = ax1.bar(x + offset, values, w, label=label)
        ax1.bar_label(bars, fmt="%.0f", fontsize=8)
    ax1.set_ylim(0, 110)
    ax1.set_ylabel("objects [%]")
    ax1.set_title(f"success ({rows[0]['objects'] if rows else 0} objects, {result['config']['scenes']} scenes)")
    ax1.legend(loc="lower right", fontsize=8)
    for offset, key, label in ((-w / 2, "policy_s_median", "median"), (w / 2, "policy_s_mean", "mean")):
        values = [r[key] or 0.0 for r in rows]
        bars = ax2.bar(x + offset, values, w, label=label)
        ax2.bar_label(bars, fmt="%.2f", fontsize=8)
    ax2.set_ylabel("policy time per attempt [s]")
    ax2.set_title("policy time per attempt")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.grid(axis="y", alpha=0.3)
    png = io.BytesIO()
    try:
        fig.savefig(png, format="png", dpi=120)
    finally:
        plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, png.getvalue())
    return path


def write_report(result: dict, out: str | Path) -> None:
    """Write ``comparison.json``, ``comparison.md`` and ``comparison.png`` into ``out``."""
    out = Path(out)
    write_json(out / "comparison.json", result, indent=1)
    write_text(out / "comparison.md", format_markdown(result))
    plot_comparison(result, out / "comparison.png")
