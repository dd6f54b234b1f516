"""Reconstruction quality on unseen objects: CD [mm], F1@1cm and NC, next to "observed points only".

Example::

    python -m policy.evaluate_reconstruction --data ~/.cache/zerograsp/datasets/zg --split test --json runs/recon.json

For every (scene, view) of the split, every visible object is reconstructed by the network
(prior mean) and compared with its complete ground-truth surface (camera frame). The trivial
baseline "observed points only" uses the object's masked depth points with normals estimated
from them. Results are averaged over objects, overall and per family.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["evaluate_reconstruction", "main"]


def evaluate_reconstruction(data: str, split: str = "test", weights: str | None = None, max_items: int | None = None,
                            progress: bool = True) -> dict:
    """Metrics of the network (``weights``, default the shipped ones) and of the observed points."""
    import torch
    from tqdm import tqdm

    from policy.data.dataset import GraspSceneDataset
    from policy.metrics import reconstruction_metrics
    from policy.model import estimate_normals
    from policy.weights import load_model

    model = load_model(weights)
    ds = GraspSceneDataset(data, split)
    n = len(ds) if max_items is None else min(max_items, len(ds))
    per = {"zerograsp": [], "observed": []}
    fam: dict[str, dict[str, list]] = defaultdict(lambda: {"zerograsp": [], "observed": []})
    for i in tqdm(range(n), desc=f"reconstruction {split}", disable=not progress):
        item = ds[i]
        if not item["objects"]:
            continue
        preds = model.predict([item])[0]
        for pred, obj in zip(preds, item["objects"]):
            gt, gt_n = obj["surface_points"], obj["surface_normals"]
            obs = obj["partial_points"]
            obs_n = estimate_normals(torch.from_numpy(obs), model.config.normal_knn).numpy()
            rows = {"observed": reconstruction_metrics(obs, obs_n, gt, gt_n)}
            if len(pred["points_m"]):
                rows["zerograsp"] = reconstruction_metrics(pred["points_m"], pred["normals"], gt, gt_n)
            else:  # nothing reconstructed: F1 and NC 0, CD undefined (counted as the worst seen)
                rows["zerograsp"] = None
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

    return {
        "split": split,
        "items": n,
        "zerograsp": summary(per["zerograsp"]),
        "observed_points_only": summary(per["observed"]),
        "per_family": {f: {"zerograsp": summary(v["zerograsp"]), "observed_points_only": summary(v["observed"])} for f, v in sorted(fam.items())},
    }


def main(argv: list[str] | None = None) -> int:
    import zerograsp_env  # noqa: F401
    from zerograsp_env.errors import ZeroGraspError

    p = argparse.ArgumentParser(prog="python -m policy.evaluate_reconstruction", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--weights", default=None, help="safetensors file (default: the shipped weights)")
    p.add_argument("--max-items", type=int, default=None)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        res = evaluate_reconstruction(args.data, args.split, args.weights, args.max_items)
    except ZeroGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    z, o = res["zerograsp"], res["observed_points_only"]
    print(f"{'method':<24} {'objects':>7} {'CD [mm]':>8} {'F1@1cm':>7} {'NC':>6}")
    for name, r in (("zerograsp", z), ("observed points only", o)):
        print(f"{name:<24} {r['objects']:>7} {r['chamfer_mm']:>8.2f} {r['f1']:>7.2f} {r['normal_consistency']:>6.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
