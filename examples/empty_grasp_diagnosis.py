"""Why do grasps close empty? Ground truth between the pads of every executed clutter-removal grasp.

For each grasp a policy executes in ``ZeroGraspClutterRemoval-v0`` (hand mode, GIGA's side view
and "dex" depth noise), this counts the samples of each object's TRUE surface (the simulator's
meshes at their poses, 4000 evenly spaced samples per object) that lie in the hand's closing
region at the executed TCP (:func:`zerograsp_env.hand.check_grasps`, the boxes the policies
check against). An empty grasp with no true sample of its object between the pads is a
perception miss (the grasp was placed on a surface the policy believed in); one with many is a
physical failure (the pads caught an edge, the object was pushed out). For policies that report
their reconstructions (``zerograsp``) it also counts the policy's own reconstructed points of the
target between the pads, and the force-closure quality of the TRUE contacts (``true_quality``:
``min(n_L . y, -n_R . y)`` with the median true normals of the two contact bands, measured by
:func:`policy.contact_refinement.refine_grasps` on the true surface); on 40 packed dev rounds
(2026-12-25, step-3 405 weights, no alignment) grasps with ``true_quality >= 0.95`` succeeded 96 %
of the time and the others 81 %, which led to the closing-axis alignment of the contact
refinement. It also measures how far the object reaches between the fingers from their tips
(``true_overlap_m``, and ``recon_overlap_m`` on the policy's reconstruction:
:func:`zerograsp_env.hand.pad_overlap_m`), the measure of the ``zerograsp`` policy's
pad-overlap factor. Run::

    python examples/empty_grasp_diagnosis.py --policy zerograsp --scene pile \\
        --object-dir DIR/clutter-objects/pile/train --seed 9 --rounds 40 --json pile9.json

The ground truth is read for analysis only (``privileged_objects``); the policy sees only the
observation.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import zerograsp_env  # noqa: F401  (registers the envs)
from zerograsp_env.evaluation.clutter_removal import round_seed
from zerograsp_env.evaluation.grasp_truth import (TrueSurfaces, column, contact_quality, pad_overlap, points_between,
                                                  success_by_band)
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand_execution import FloatingHandConfig
from zerograsp_env.policies import decide, is_privileged, make_policy

#: The protocol's success check: the fingers must stay open wider than this [m] (10 % of 80 mm).
SUCCESS_OPENING_M = FloatingHandConfig().success_opening_m


def diagnose(policy_name: str, scene: str, object_dir: str | None, seed: int, rounds: int) -> list[dict]:
    """One row per executed grasp: ``round``, ``object`` (the env's attribution), ``success``,
    ``reason`` (failure reason or None), ``true_between`` (true samples of that object between the
    pads), ``most_between`` / ``most_between_object`` (the object with the most), ``width_m``,
    ``z_m`` (TCP height), ``score``, ``fallback`` (the policy found no valid grasp),
    ``true_quality`` and ``true_overlap_m`` (:func:`~zerograsp_env.evaluation.grasp_truth.contact_quality`
    and :func:`~zerograsp_env.evaluation.grasp_truth.pad_overlap` of the attempted object's true
    surface) and, where the policy reports reconstructions, on its target: ``recon_between``
    (reconstructed points between the pads), ``recon_overlap_m``, ``recon_quality`` (the same
    measures on the reconstruction) and ``observed_between`` (observed points between the pads);
    from the execution, ``stopped_at_contact`` (the approach stopped at the hand's first contact,
    short of the grasp) and ``final_opening_m`` (the fingers' opening at the success check: a
    grasp that closes below :data:`SUCCESS_OPENING_M` fails even with the object held)."""
    env = gym.make("ZeroGraspClutterRemoval-v0", scene=scene, object_dir=object_dir, robot="hand")
    policy = make_policy(policy_name)
    surfaces = TrueSurfaces()
    rows: list[dict] = []
    try:
        for r in tqdm(range(rounds), desc=policy_name, unit="round"):
            rs = round_seed(seed, r)
            obs, info = env.reset(seed=rs)
            policy.reset(rs)
            done = False
            while not done:
                truth = env.unwrapped.privileged_objects()
                d = decide(policy, obs, truth if is_privileged(policy) else None)
                grasp = None if d.error or not np.all(np.isfinite(d.action)) else Grasp.from_action(d.action)
                counts, quality, overlap = {}, {}, {}
                recon = recon_overlap = recon_quality = observed = None
                if grasp is not None:
                    for o in truth:
                        pts_w, nrm_w = surfaces.world(o)
                        counts[o.name] = points_between(grasp, pts_w)
                        quality[o.name] = contact_quality(grasp, pts_w, nrm_w)
                        overlap[o.name] = pad_overlap(grasp, pts_w)
                    target = (d.output.debug or {}).get("target_label")
                    for rec in d.output.reconstructions or []:
                        if rec.get("label") == target:
                            recon = points_between(grasp, rec["points_world_m"])
                            recon_overlap = pad_overlap(grasp, rec["points_world_m"])
                            if rec.get("normals_world") is not None:
                                recon_quality = contact_quality(grasp, rec["points_world_m"], rec["normals_world"])
                            if rec.get("observed_world_m") is not None:
                                observed = points_between(grasp, rec["observed_world_m"])
                obs, _, terminated, truncated, info = env.step(d.action)
                done = terminated or truncated
                a, execution = info["attempt"], env.unwrapped.last_execution
                if a is None or grasp is None:
                    continue
                most = max(counts, key=counts.get) if counts else None
                rows.append({
                    "round": r, "object": a["object"], "success": bool(a["success"]), "reason": a["failure_reason"],
                    "true_between": counts.get(a["object"], 0), "most_between": counts.get(most, 0),
                    "most_between_object": most, "width_m": float(grasp.width_m),
                    "z_m": float(grasp.position_world_m[2]), "score": float(d.output.grasp.score),
                    "recon_between": recon, "true_quality": quality.get(a["object"]),
                    "true_overlap_m": overlap.get(a["object"]), "recon_overlap_m": recon_overlap,
                    "recon_quality": recon_quality, "observed_between": observed,
                    "fallback": bool((d.output.debug or {}).get("fallback")),
                    "stopped_at_contact": execution is not None and not execution.reached_grasp,
                    "final_opening_m": None if execution is None else float(execution.opening_m),
                })
    finally:
        env.close()
    return rows


def summary(rows: list[dict]) -> str:
    """Per outcome: how many grasps, how many had no / few true samples between the pads."""
    by = defaultdict(list)
    for row in rows:
        by[row["reason"] or "success"].append(row)
    lines = ["true surface samples of the object between the pads, fraction of the grasps with",
             f"{'outcome':12s} {'grasps':>6s} {'none':>6s} {'<50':>6s} {'<200':>6s} {'median':>7s}"]
    for outcome, group in sorted(by.items(), key=lambda kv: -len(kv[1])):
        t = np.array([g["true_between"] for g in group])
        lines.append(f"{outcome:12s} {len(group):6d} {np.mean(t == 0):6.2f} {np.mean(t < 50):6.2f} "
                     f"{np.mean(t < 200):6.2f} {np.median(t):7.0f}")
    empty = [r for r in rows if r["reason"] == "empty_grasp"]
    if empty:
        fallback = [r for r in empty if r["fallback"]]
        stopped = [r for r in empty if not r["fallback"] and r["stopped_at_contact"]]
        closed = [r for r in empty if not r["fallback"] and not r["stopped_at_contact"]]
        on_something = sum((r["final_opening_m"] or 0.0) > 0.001 for r in closed)
        lines.append(f"empty grasps: {len(empty)}: {len(fallback)} fallbacks, {len(stopped)} stopped at a contact, "
                     f"{len(closed)} reached the grasp; of those {on_something} closed on something below the "
                     f"{1000 * SUCCESS_OPENING_M:.0f} mm success opening, {len(closed) - on_something} on nothing")
    q, v, est = (column(rows, k) for k in ("true_quality", "true_overlap_m", "recon_overlap_m"))
    ok = np.array([r["success"] for r in rows])
    lines.append("success by the true contacts' quality min(n_L . y, -n_R . y):")
    lines += success_by_band(q, ok, ((-1.0, 0.8), (0.8, 0.95), (0.95, 1.01)),
                              lambda lo, hi: f"[{lo:5.2f}, {min(hi, 1.0):4.2f}]")
    lines.append("success by how far the object reaches between the fingers from their tips (true surface):")
    lines += success_by_band(v, ok, ((0.0, 0.010), (0.010, 0.016), (0.016, 1.0)),
                              lambda lo, hi: f"[{1000 * lo:4.0f}, {min(1000 * hi, 99):3.0f}) mm")
    both = np.isfinite(est) & np.isfinite(v)
    if both.sum() > 2 and np.std(est[both]) > 0 and np.std(v[both]) > 0:
        lines.append(f"policy's estimate of it vs the truth: correlation {np.corrcoef(est[both], v[both])[0, 1]:.2f} "
                     f"over {both.sum()} grasps")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="zerograsp")
    parser.add_argument("--scene", default="pile", choices=["pile", "packed"])
    parser.add_argument("--object-dir", default=None, help="Object folder (default: the library's builtin set)")
    parser.add_argument("--seed", type=int, default=9, help="Seed of the rounds (round_seed(seed, r))")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--json", default=None, help="Write the rows here")
    args = parser.parse_args()
    rows = diagnose(args.policy, args.scene, args.object_dir, args.seed, args.rounds)
    print(summary(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
