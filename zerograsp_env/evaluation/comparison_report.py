"""The comparison's report (stage: formatting): the table rows, ``comparison.md``,
``comparison.png`` and ``comparison.json`` of :func:`zerograsp_env.evaluation.compare.compare`.

Everything here is a pure function of the comparison's result dict (the summaries of
:func:`zerograsp_env.evaluation.evaluate.summarize`), so it can be checked on a canned one.

Statistics (:mod:`.statistics`; clusters = scenes, resampled with ``seed`` so every policy's CI
resamples the same scenes): per policy row the percentile bootstrap CIs of success and
first-attempt success (ratio of sums: objects picked / objects over the resampled scenes); per
pair of policies (:func:`pairwise_tests`; by default every policy against the reference, the
last policy of ``--policies``) on the objects both saw, matched by (scene, name): the paired
bootstrap difference with its CI and p-value and the exact McNemar test, for success and for
first-attempt success.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .output import write_figure, write_json, write_text
from .statistics import bootstrap_ci, mcnemar, paired_bootstrap

__all__ = [
    "CONFIDENCE",
    "RESAMPLES",
    "SEED",
    "format_markdown",
    "format_markdown_table",
    "format_pairwise_table",
    "known_graspable",
    "pairwise_tests",
    "plot_comparison",
    "reference_pairs",
    "statistics_settings",
    "table_rows",
    "write_report",
]

#: Coverage of the bootstrap CIs.
CONFIDENCE = 0.95
#: Bootstrap resamples of every CI and paired difference.
RESAMPLES = 10000
#: Seed of every bootstrap (the same for all: common random numbers over the same scenes).
SEED = 0
#: The two per-object outcomes the statistics are computed for: (key, label).
_OUTCOMES = (("success", "success"), ("first_attempt", "first-attempt"))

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


def _outcomes(summary: dict) -> dict[tuple[int, str], dict[str, bool]]:
    """``{(scene, name): {"success", "first_attempt"}}`` of one summary's objects
    (first attempt = picked by its first attempt, as in the summary's rate)."""
    return {
        (o["scene"], o["name"]): {"success": bool(o["success"]),
                                  "first_attempt": bool(o["success"]) and o["attempts"] == 1}
        for o in summary["objects"]
    }


def _by_scene(keys, values) -> list[list[float]]:
    """Per-object values grouped into per-scene lists (scenes in ascending order)."""
    scenes: dict[int, list[float]] = {}
    for (scene, _), v in sorted(zip(keys, values), key=lambda kv: kv[0]):
        scenes.setdefault(scene, []).append(float(v))
    return [scenes[k] for k in sorted(scenes)]


def _pct_interval(low: float, high: float) -> list[float] | None:
    """``[low, high]`` in percent, 1 decimal, or None when undefined (nan)."""
    if math.isnan(low) or math.isnan(high):
        return None
    return [round(100 * low, 1), round(100 * high, 1)]


def _sig(p: float) -> float | None:
    """A p-value to 3 significant digits (as the Markdown shows it), None when undefined."""
    return None if math.isnan(p) else float(f"{p:.3g}")


def table_rows(
    summaries: dict[str, dict],
    graspable: dict[tuple[int, str], bool] | None = None,
    *,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> list[dict]:
    """One row per policy with the numbers exactly as the table shows them.

    Keys: policy, objects, success_pct, first_attempt_pct (1 decimal), mean_attempts
    (2 decimals), policy_s_median, policy_s_mean (3 decimals, None if no attempt),
    top_failures (the 3 most frequent failure reasons with counts), failure_reason_counts,
    scenes (scenes with objects), success_ci_pct and first_attempt_ci_pct (``[low, high]`` of
    the percentile bootstrap CI over scenes in percent, 1 decimal; None with fewer than 2
    scenes); with ``graspable`` (:func:`known_graspable`) also graspable_objects,
    graspable_success_pct and graspable_first_attempt_pct over the known graspable objects.
    """
    rows = []
    for policy, s in summaries.items():
        outcomes = _outcomes(s)
        keys = list(outcomes)
        cis = {}
        for key, _ in _OUTCOMES:
            per_scene = _by_scene(keys, [outcomes[k][key] for k in keys])
            ci = bootstrap_ci(per_scene, confidence=confidence, resamples=resamples, seed=seed) if keys else None
            cis[f"{key}_ci_pct"] = None if ci is None else _pct_interval(ci.low, ci.high)
        cis = {"scenes": len({scene for scene, _ in keys}), **cis}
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
                **cis,
                **extra,
            }
        )
    return rows


def reference_pairs(policies) -> list[tuple[str, str]]:
    """Every policy against the reference, the last one: ``[(policy, reference), ...]``
    (empty for fewer than 2 policies)."""
    policies = list(policies)
    return [(p, policies[-1]) for p in policies[:-1]]


def statistics_settings(reference: str | None, confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                        seed: int = SEED) -> dict:
    """The ``statistics`` entry of ``comparison.json``: how the CIs and tests were computed."""
    return {"confidence": confidence, "resamples": resamples, "seed": seed, "cluster": "scene",
            "reference": reference, "pairs": "every policy against the reference (the last policy)"}


def pairwise_tests(
    summaries: dict[str, dict],
    pairs: list[tuple[str, str]] | None = None,
    *,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> list[dict]:
    """Paired tests of two policies on the objects both saw, matched by (scene, name).

    Args:
        summaries: ``{policy: evaluate summary}``.
        pairs: ``[(policy, reference), ...]``; default :func:`reference_pairs` (every policy
            against the last one).
        confidence, resamples, seed: Of the paired bootstrap (:func:`.statistics.paired_bootstrap`,
            clusters = scenes).

    Returns:
        One dict per pair: policy, reference, objects (matched), scenes, unmatched (objects
        only one of the two saw; 0 when compare ran them on the same scenes), and per outcome
        (``success``, ``first_attempt``): ``diff_pct`` (policy - reference in percentage
        points, 1 decimal), ``diff_ci_pct`` (``[low, high]``, None with fewer than 2 scenes),
        ``bootstrap_p`` (None with fewer than 2 scenes), ``b01`` (policy failed, reference
        succeeded), ``b10`` (policy succeeded, reference failed), ``mcnemar_p`` (exact); p-values
        to 3 significant digits.
    """
    pairs = reference_pairs(summaries) if pairs is None else pairs
    outcomes = {p: _outcomes(s) for p, s in summaries.items()}
    result = []
    for a, b in pairs:
        oa, ob = outcomes[a], outcomes[b]
        keys = sorted(set(oa) & set(ob))
        entry = {"policy": a, "reference": b, "objects": len(keys), "scenes": len({scene for scene, _ in keys}),
                 "unmatched": len(set(oa) ^ set(ob))}
        for key, _ in _OUTCOMES:
            va, vb = [oa[k][key] for k in keys], [ob[k][key] for k in keys]
            test = mcnemar(va, vb)
            stats = {"diff_pct": None, "diff_ci_pct": None, "bootstrap_p": None}
            if keys:
                d = paired_bootstrap(_by_scene(keys, va), _by_scene(keys, vb), confidence=confidence,
                                     resamples=resamples, seed=seed)
                stats = {"diff_pct": round(100 * d.estimate, 1), "diff_ci_pct": _pct_interval(d.low, d.high),
                         "bootstrap_p": _sig(d.p_value)}
            entry[key] = {**stats, "b01": test.b01, "b10": test.b10, "mcnemar_p": _sig(test.p_value)}
        result.append(entry)
    return result


def _fmt_s(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _fmt_ci(ci) -> str:
    return "n/a" if ci is None else f"[{ci[0]:.1f}, {ci[1]:.1f}]"


def _fmt_p(p) -> str:
    return "n/a" if p is None else f"{p:.3g}"


def _ci_label(confidence: float) -> str:
    return f"{100 * confidence:g} % CI"


def format_markdown_table(rows: list[dict], confidence: float = CONFIDENCE) -> str:
    """The comparison table as Markdown (one row per policy); the CI columns come last."""
    graspable = bool(rows) and "graspable_objects" in rows[0]
    cis = bool(rows) and "success_ci_pct" in rows[0]
    header, rule = _TABLE_HEADER, "|---|---|---|---|---|---|---|"
    if graspable:
        header = header.replace("| mean attempts", "| known graspable: objects / success % / first-attempt % | mean attempts")
        rule += "---|"
    if cis:
        header += f" success {_ci_label(confidence)} | first-attempt {_ci_label(confidence)} |"
        rule += "---|---|"
    lines = [header, rule]
    for r in rows:
        g = (f"{r['graspable_objects']} / {r['graspable_success_pct']:.1f} / {r['graspable_first_attempt_pct']:.1f} | "
             if graspable else "")
        c = f" {_fmt_ci(r['success_ci_pct'])} | {_fmt_ci(r['first_attempt_ci_pct'])} |" if cis else ""
        lines.append(
            f"| `{r['policy']}` | {r['objects']} | {r['success_pct']:.1f} | {r['first_attempt_pct']:.1f} | {g}"
            f"{r['mean_attempts']:.2f} | {_fmt_s(r['policy_s_median'])} / {_fmt_s(r['policy_s_mean'])} | "
            f"{r['top_failures']} |{c}"
        )
    return "\n".join(lines)


def format_pairwise_table(pairwise: list[dict], confidence: float = CONFIDENCE) -> str:
    """The pairwise tests (:func:`pairwise_tests`) as Markdown, one row per pair."""
    ci = _ci_label(confidence)
    header = "| policy | reference | paired objects / scenes |"
    rule = "|---|---|---|"
    for _, label in _OUTCOMES:
        header += (f" {label} diff pp [{ci}] | {label} p bootstrap / McNemar | "
                   f"{label} wins / losses |")
        rule += "---|---|---|"
    lines = [header, rule]
    for e in pairwise:
        line = f"| `{e['policy']}` | `{e['reference']}` | {e['objects']} / {e['scenes']} |"
        for key, _ in _OUTCOMES:
            t = e[key]
            diff = "n/a" if t["diff_pct"] is None else f"{t['diff_pct']:+.1f}"
            line += (f" {diff} {_fmt_ci(t['diff_ci_pct'])} | {_fmt_p(t['bootstrap_p'])} / {_fmt_p(t['mcnemar_p'])} | "
                     f"{t['b10']} / {t['b01']} |")
        lines.append(line)
    return "\n".join(lines)


def _pairwise_section(result: dict) -> list[str]:
    """The Markdown lines of the pairwise tests (none without them)."""
    pairwise = result.get("pairwise")
    if not pairwise:
        return []
    st = result.get("statistics") or statistics_settings(pairwise[0]["reference"])
    ci = _ci_label(st["confidence"])
    unmatched = sum(e["unmatched"] for e in pairwise)
    return [
        (f"Pairwise tests, every policy against the reference `{st['reference']}` (the last of `--policies`), "
         f"on the objects both saw, matched by scene and object name:"),
        "",
        format_pairwise_table(pairwise, st["confidence"]),
        "",
        (f"diff = policy - reference in percentage points, with its {ci}: percentile bootstrap over scenes "
         f"({st['resamples']} resamples, seed {st['seed']}; rates are objects picked / objects of the resampled "
         f"scenes, both policies on the same resample). p bootstrap = min(1, 2 (1 + #resamples on the smaller "
         f"side of 0) / (resamples + 1)), two-sided; n/a with fewer than 2 scenes. McNemar = exact two-sided "
         f"binomial test on the objects where exactly one of the two succeeded (wins = policy picked it and the "
         f"reference did not, losses = the reverse); it treats objects as independent, the bootstrap does not. "
         f"p-values are not corrected for multiple comparisons. The per-policy {ci}s use the same bootstrap."
         + (f" {unmatched} objects seen by only one policy of a pair are left out." if unmatched else "")),
        "",
    ]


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
    lines = [
        "# Closed-loop policy comparison",
        "",
        (f"{cfg['scenes']} scenes per policy (scene i: seed {cfg['seed']} + i, same scenes for every policy), "
         f"{lo}-{hi} objects per scene from {what}, up to {cfg['max_attempts']} attempts per object, "
         f"{cfg['width']}x{cfg['height']}, depth noise {'on' if cfg['depth_noise'] else 'off'}."),
        "",
        format_markdown_table(result["rows"], (result.get("statistics") or {}).get("confidence", CONFIDENCE)),
        "",
        *_pairwise_section(result),
        ("Success = the object ends in the drop bin. Mean attempts count objects that reached the bin "
         "without an attempt of their own as 0. Policy time = wall time of `policy.act` per attempt. "
         "Failure reasons count failed attempts, plus objects that left the pick area."
         + (" Known graspable = a physics-verified label grasp is collision-free and reachable at the start "
            "of the scene (`zerograsp-graspability`, labels from `" + str(cfg.get("labels")) + "`), or some "
            "policy of this table picked the object." if cfg.get("labels") else "")),
        "",
    ]
    return "\n".join(lines + run_footer(result))


def run_footer(result: dict) -> list[str]:
    """The closing Markdown lines of a run's report: its command, config and wall time (and
    which policies were reused from earlier results)."""
    reused = [p for p, v in result.get("reused", {}).items() if v]
    return [
        "Command:",
        "",
        "```bash",
        result["command"],
        "```",
        "",
        "Config:",
        "",
        "```json",
        json.dumps(result["config"], indent=1),
        "```",
        "",
        f"Wall time {result['wall_time_s']:.0f} s" + (f" (reused: {', '.join(reused)})." if reused else "."),
        "",
    ]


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
        yerr = None
        ci_key = key.replace("_pct", "_ci_pct")
        if rows and ci_key in rows[0] and any(r[ci_key] for r in rows):  # CI as error bars where defined
            yerr = np.array([[v - r[ci_key][0], r[ci_key][1] - v] if r[ci_key] else [0.0, 0.0]
                             for v, r in zip(values, rows)]).T.clip(min=0.0)
        bars = ax1.bar(x + offset, values, w, label=label, yerr=yerr, capsize=3 if yerr is not None else 0)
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
    return write_figure(path, fig)


def write_report(result: dict, out: str | Path) -> None:
    """Write ``comparison.json``, ``comparison.md`` and ``comparison.png`` into ``out``."""
    out = Path(out)
    write_json(out / "comparison.json", result, indent=1)
    write_text(out / "comparison.md", format_markdown(result))
    plot_comparison(result, out / "comparison.png")
