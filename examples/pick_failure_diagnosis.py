"""Why do attempts fail in the arm cell? Ground truth at every attempt of a policy in ``ZeroGraspPick-v0``.

The scenes and rules of ``zerograsp-evaluate`` / ``zerograsp-compare`` (the Panda, the cell
camera, up to 3 attempts per object; a policy that finds nothing gets the evaluation's fallback
grasp). For every attempt this records how it ended (for a slip: in the lift, or on the way to
the bin), whether the grasp was a fallback (the policy's own, ``debug["fallback"]``, or the
evaluation's), and the TRUE surface of the attempted object at the executed grasp
(:mod:`zerograsp_env.evaluation.grasp_truth`): samples between the pads, the contacts'
force-closure quality ``min(n_L . y, -n_R . y)``, the span between the contacts and the overlap
from the fingertips. For policies that report reconstructions (``zerograsp``) it measures the
same quality on the policy's reconstruction of its target, the estimate the policy ranked by.

On 40 scenes of the packed training objects (seed 1000, 2026-12-25, ``zerograsp`` with
``contact_quality_power=1``, the default then; docs/results.md) 32 of its 176 attempts were
fallbacks (7 succeeded): boxes lying flat whose footprint is wider than the 80 mm opening on
both sides, which no parallel-jaw grasp from above can hold. Grasps whose reconstructed contact
quality was below 0.64 (outside the pads' friction cone, mu = 1.2) succeeded 5 of 16 times, the
others 91 %. Run::

    python examples/pick_failure_diagnosis.py --policy zerograsp \\
        --object-dir DIR/clutter-objects/packed/train --seed 1000 --scenes 40 --json pick.json

The ground truth is read for analysis only (``privileged_objects``); the policy sees only the
observation.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict

import numpy as np
from tqdm import tqdm

from zerograsp_env.evaluation.evaluate import EvalConfig, make_env
from zerograsp_env.evaluation.grasp_truth import TrueSurfaces, column, measure_grasp, success_by_band
from zerograsp_env.grasp import Grasp
from zerograsp_env.policies import decide, fallback_grasp, is_privileged, make_policy

#: Contact quality at the edge of the pads' friction cone: cos(atan(1.2)).
CONE_EDGE_QUALITY = 0.64


def _stage(execution) -> str | None:
    """Where an attempt lost its object: ``"lift"`` (held after closing, not after the lift),
    ``"carry"`` (held after the lift, not delivered), else None."""
    if execution is None or not getattr(execution, "held_after_close", None):
        return None
    return "carry" if execution.held_after_lift else "lift"


def diagnose(policy_name: str, object_dir: str | None, seed: int, scenes: int) -> list[dict]:
    """One row per attempt with a grasp: ``scene`` (its seed), ``object`` (the env's
    attribution), ``success``, ``reason`` (failure reason or None), ``slip_stage`` (see
    :func:`_stage`, for slips), ``fallback``, ``width_m``, ``tilt_deg`` (approach from straight
    down), ``score``, ``mass_kg``, the true measures ``true_between``, ``true_quality``,
    ``true_span_m``, ``true_overlap_m`` of the attempted object, and, where the policy reports
    reconstructions, ``recon_quality`` / ``recon_span_m`` on its target's reconstruction."""
    env = make_env(EvalConfig(policy=policy_name, scenes=scenes, seed=seed, object_dir=object_dir))
    policy = make_policy(policy_name)
    surfaces = TrueSurfaces()
    rows: list[dict] = []
    try:
        for s in tqdm(range(scenes), desc=policy_name, unit="scene"):
            obs, info = env.reset(seed=seed + s)
            policy.reset(seed + s)
            done = False
            while not done:
                truth = env.unwrapped.privileged_objects()
                d = decide(policy, obs, truth if is_privileged(policy) else None)
                out, action = d.output, d.action
                fallback = bool((out.debug or {}).get("fallback"))
                if d.error is None and out.grasp is None:  # as zerograsp-evaluate: the fallback grasp
                    g = fallback_grasp(obs)
                    if g is not None:
                        out.grasp, action, fallback = g, g.to_action(), True
                grasp = Grasp.from_action(action) if d.error is None and np.all(np.isfinite(action)) else None
                true, recon = {}, {}
                if grasp is not None:
                    for o in truth:
                        true[o.name] = dict(measure_grasp(grasp, *surfaces.world(o)), mass_kg=float(o.asset.mass_kg))
                    target = (out.debug or {}).get("target_label")
                    for rec in out.reconstructions or []:
                        if rec.get("label") == target and not fallback:
                            recon = measure_grasp(grasp, rec["points_world_m"], rec.get("normals_world"))
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                a = info["attempt"]
                if a is None or grasp is None:
                    continue
                t = true.get(a["object"], {})
                approach = grasp.approach_world / np.linalg.norm(grasp.approach_world)
                rows.append({
                    "scene": seed + s, "object": a["object"], "success": bool(a["success"]),
                    "reason": a["failure_reason"],
                    "slip_stage": _stage(env.unwrapped.last_execution) if a["failure_reason"] == "slipped" else None,
                    "fallback": fallback, "width_m": float(grasp.width_m),
                    "tilt_deg": float(np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0)))),
                    "score": None if out.grasp is None or out.grasp.score is None else float(out.grasp.score),
                    "mass_kg": t.get("mass_kg"), "true_between": t.get("between", 0), "true_quality": t.get("quality"),
                    "true_span_m": t.get("span_m"), "true_overlap_m": t.get("overlap_m"),
                    "recon_quality": recon.get("quality"), "recon_span_m": recon.get("span_m"),
                })
    finally:
        env.close()
    return rows


def summary(rows: list[dict]) -> str:
    """Outcomes of the fallback and the other attempts, where slips happen, and success by the
    true and the reconstructed contact quality."""
    lines = []
    for label, group in (("fallback grasps", [r for r in rows if r["fallback"]]),
                         ("policy's grasps", [r for r in rows if not r["fallback"]])):
        c = Counter(r["reason"] or "success" for r in group)
        lines.append(f"{label}: {len(group)} attempts, " + ", ".join(f"{k} {v}" for k, v in c.most_common()))
    stages = Counter(r["slip_stage"] for r in rows if r["reason"] == "slipped")
    lines.append("slips: " + (", ".join(f"in the {k} {v}" for k, v in stages.most_common()) or "none"))
    own = [r for r in rows if not r["fallback"]]
    ok = np.array([r["success"] for r in own], dtype=bool)
    bands = ((-1.0, CONE_EDGE_QUALITY), (CONE_EDGE_QUALITY, 0.9), (0.9, 1.01))

    def label(lo, hi):
        return f"[{lo:5.2f}, {min(hi, 1.0):4.2f}]"

    for key, what in (("true_quality", "the true contacts' quality"),
                      ("recon_quality", "the quality on the policy's reconstruction")):
        q = column(own, key)
        if np.isfinite(q).any():
            lines.append(f"policy's grasps, success by {what} (cone edge {CONE_EDGE_QUALITY}):")
            lines += success_by_band(q, ok, bands, label)
    by_object = defaultdict(Counter)
    for r in rows:
        by_object[r["object"]][r["reason"] or "success"] += 1
    worst = sorted(by_object.items(), key=lambda kv: kv[1]["success"] - sum(kv[1].values()))[:5]
    lines.append("objects with the most failed attempts: " + "; ".join(
        f"{name} " + ", ".join(f"{k} {v}" for k, v in c.most_common()) for name, c in worst if sum(c.values()) > c["success"]))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="zerograsp")
    parser.add_argument("--object-dir", default=None, help="Object folder (default: the env's built-in set)")
    parser.add_argument("--seed", type=int, default=1000, help="Seed of scene 0 (scene i: seed + i)")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--json", default=None, help="Write the rows here")
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error(f"--scenes must be >= 1, found {args.scenes}")
    rows = diagnose(args.policy, args.object_dir, args.seed, args.scenes)
    print(summary(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
