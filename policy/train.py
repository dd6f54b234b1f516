"""Train the ZeroGrasp network on a generated dataset.

Example (``zerograsp-train``, or ``python -m policy.train``)::

    zerograsp-train --data ~/.cache/zerograsp/datasets/zg --config zerograsp --out runs/train_zerograsp

Checkpoints (a plain dict: model, optimizer, config, step, elapsed time, args) are written
atomically to ``OUT/checkpoint.pt`` every ``--checkpoint-minutes`` and at the end; ``--resume``
continues from it. ``--init-weights FILE`` starts a new run from a weights file instead (the
model config stored in the file, the step counter from its provenance, a fresh optimizer whose
learning rate warms up again over ``--warmup-steps``): training carries on across machines
where only a weights file survives, not the checkpoint. ``--transfer-from FILE`` starts a new
run of ``--config`` at step 0 with every tensor that matches the file's by octree level and
shape copied (:func:`policy.weights.transfer_weights`; e.g. ``zerograsp`` from
``zerograsp-large``). Every loss term is logged to
``OUT/log.jsonl``; validation on the val split (loss terms and reconstruction CD / F1@1cm / NC) every ``--val-every`` steps; ``OUT/curves.png``
plots both. At the end the weights go to ``OUT/model.safetensors`` (copy them to
``policy/weights/`` to ship them). Runs on a GPU unchanged when one is present.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from zerograsp_env.cache import atomic_write_bytes
from zerograsp_env.cli import add_config_arguments, command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError

__all__ = ["BatchBuilder", "TrainCommand", "TrainConfig", "build_parser", "prior_spread_mm", "profile_training_step",
           "train", "validate", "main"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        steps: Optimisation steps in total (resumed runs continue to this number).
        batch_scenes: (scene, view) samples per step.
        lr: Peak learning rate of AdamW (cosine decay after a linear warm-up).
        warmup_steps: Linear warm-up steps.
        weight_decay: AdamW weight decay.
        grad_clip: Gradient norm clip.
        checkpoint_minutes: Wall-time period of checkpoints [min].
        val_every: Steps between validations.
        val_scenes: Validation samples per validation.
        log_every: Steps between log lines (terms averaged over them).
        num_workers: DataLoader worker processes.
        seed: Seed of the sample order and the network initialisation.
    """

    steps: int = 6000
    batch_scenes: int = 2
    lr: float = 1e-3
    warmup_steps: int = 200
    weight_decay: float = 1e-4
    grad_clip: float = 5.0
    checkpoint_minutes: float = 5.0
    val_every: int = 500
    val_scenes: int = 16
    log_every: int = 20
    num_workers: int = 1
    seed: int = 0


def _lr_at(cfg: TrainConfig, step: int, warm_from: int = 0) -> float:
    """Learning rate at ``step``: linear warm-up over ``cfg.warmup_steps`` from ``warm_from`` (0, or
    the step a warm-started run began at, whose optimizer state is fresh), cosine decay over
    ``cfg.steps`` (the decay's phase counts every step, so a warm start continues the curve)."""
    if step - warm_from < cfg.warmup_steps:
        peak = cfg.lr if warm_from == 0 else _lr_at(cfg, max(step, cfg.warmup_steps))
        return peak * (step - warm_from + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


def _truncate_log(log_path: Path, step: int) -> None:
    """Drop the log rows after ``step`` (a run killed between two checkpoints logged steps that
    the resumed run does again) and a last line the kill cut short."""
    if not log_path.is_file():
        return
    kept = []
    for line in log_path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if int(row.get("step", 0)) <= step:
            kept.append(line)
    atomic_write_bytes(log_path, ("\n".join(kept) + "\n" if kept else "").encode())


def _save_atomic(obj, path: Path) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def _usable(item: dict) -> bool:
    return len(item["objects"]) > 0


class BatchBuilder:
    """``collate_fn`` of the training loader: the usable items of a step as one
    :class:`~policy.model.OctreeBatch` with targets (None when no item has an object), so that
    the octrees are built in the loader's worker process while the main process trains."""

    def __init__(self, model_config):
        self.model_config = model_config

    def __call__(self, items: list[dict]):
        from policy.model import build_batch

        items = [it for it in items if _usable(it)]
        return build_batch(items, self.model_config) if items else None


@torch.no_grad()
def prior_spread_mm(model, item: dict, generator: torch.Generator, occluded_m: float = 0.01) -> tuple[float, float]:
    """How much two shapes sampled from the prior differ, on the occluded and on the visible part.

    For every object of ``item``: two reconstructions with z drawn from the prior; a point of the
    first is occluded when it lies farther than ``occluded_m`` from every observed point. Returns
    the mean distance [mm] from the first sample's occluded / visible points to the second
    sample's points (NaN where there are none). A CVAE whose posterior collapsed onto a prior
    that ignores z gives ~0 on both; a useful one varies the occluded part more than the visible.
    """
    from scipy.spatial import cKDTree

    a, b = (s[0] for s in model.predict_samples([item], 2, generator=generator))
    occ, vis = [], []
    for pa, pb, obj in zip(a, b, item["objects"]):
        if len(pa["points_m"]) == 0 or len(pb["points_m"]) == 0:
            continue
        hidden = cKDTree(obj["partial_points"]).query(pa["points_m"])[0] > occluded_m
        d = cKDTree(pb["points_m"]).query(pa["points_m"])[0] * 1000.0
        occ.extend(d[hidden])
        vis.extend(d[~hidden])
    return (float(np.mean(occ)) if occ else float("nan")), (float(np.mean(vis)) if vis else float("nan"))


@torch.no_grad()
def validate(model, dataset, cfg_model, device, max_items: int, step: int | None = None) -> dict:
    """Mean loss terms and reconstruction metrics over the first ``max_items`` usable samples,
    the AUC of the predicted graspness (decoded along the target octree with z = the prior
    mean, as at inference: the posterior sees the grasp targets) against the executed
    graspness > 0.5 on the voxels with evidence (``val_graspness_auc``), split into the ranking
    of objects and within objects (``val_graspness_auc_between_objects`` / ``_within_objects``,
    :func:`policy.metrics.grouped_auc`) with the spread of the prediction
    (``val_graspness_std``: ~0 for an inert head), and with the CVAE the prior samples' spread
    (:func:`prior_spread_mm`)."""
    from policy.metrics import grouped_auc, reconstruction_metrics
    from policy.model.octree_input import node_centers_m
    from policy.model import build_batch, zerograsp_loss

    model.eval()
    sums: dict[str, float] = {}
    recon, spread, graspness = [], [], []
    gen = torch.Generator().manual_seed(0)
    n = 0
    for i in range(len(dataset)):
        if n >= max_items:
            break
        item = dataset[i]
        if not _usable(item):
            continue
        batch = build_batch([item], cfg_model).to(device)
        pred = model(batch)
        _, terms = zerograsp_loss(pred, batch, cfg_model, step)
        known = batch.targets["grasp_evidence"] > 0
        if model.config.use_cvae:  # as at inference: z from the prior, which never sees the grasp targets
            pred = model(batch, z_source="prior_mean", grow=False)
        g_pred = pred["graspness"][batch.octree_gt.nempty_index(cfg_model.depth)][known]
        _, g_obj = node_centers_m(batch.octree_gt, cfg_model.depth, batch.centers_m, batch.half_size_m, nempty=True)
        graspness.append((g_pred.cpu().numpy(), (batch.targets["graspness"][known] > 0.5).cpu().numpy(),
                          n * 1000 + g_obj[known].cpu().numpy()))  # object ids unique over the samples
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v)
        for pred, obj in zip(model.predict([item])[0], item["objects"]):
            if len(pred["points_m"]) == 0:
                recon.append((float("nan"), 0.0, 0.0))
                continue
            m = reconstruction_metrics(pred["points_m"], pred["normals"], obj["surface_points"], obj["surface_normals"])
            recon.append((m.chamfer_mm, m.f1, m.normal_consistency))
        if model.config.use_cvae and n < 4:
            spread.append(prior_spread_mm(model, item, gen))
        n += 1
    model.train()
    out = {f"val_{k}": v / max(n, 1) for k, v in sums.items()}
    if recon:
        r = np.array(recon)
        finite = r[np.isfinite(r[:, 0]), 0]  # objects with an empty reconstruction have no CD
        out.update(
            val_chamfer_mm=float(finite.mean()) if len(finite) else float("nan"),
            val_f1=float(r[:, 1].mean()), val_nc=float(r[:, 2].mean()),
        )
    if graspness:
        split = grouped_auc(*(np.concatenate([g[j] for g in graspness]) for j in range(3)))
        out.update(val_graspness_auc=split["auc"], val_graspness_auc_between_objects=split["between"],
                   val_graspness_auc_within_objects=split["within"], val_graspness_std=split["score_std"])
    if spread:
        sp = np.array(spread)
        for col, name in ((0, "val_prior_spread_occluded_mm"), (1, "val_prior_spread_visible_mm")):
            v = sp[np.isfinite(sp[:, col]), col]
            out[name] = float(v.mean()) if len(v) else float("nan")
    out["val_items"] = n
    return out


def plot_curves(log_path: Path, out_png: Path) -> None:
    """Training and validation curves from ``log.jsonl``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    train_rows = [r for r in rows if r.get("kind") == "train"]
    val_rows = [r for r in rows if r.get("kind") == "val"]
    if not train_rows:
        return
    terms = [k for k in train_rows[-1] if k not in ("kind", "step", "lr", "elapsed_s", "samples", "kl_active_dims")]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    steps = [r["step"] for r in train_rows]
    for k in terms:
        axes[0].plot(steps, [r.get(k, np.nan) for r in train_rows], label=k, linewidth=1)
    axes[0].set_yscale("log")
    axes[0].set_title("training loss terms")
    axes[0].set_xlabel("step")
    axes[0].legend(fontsize=6, ncol=2)
    if val_rows:
        vs = [r["step"] for r in val_rows]
        axes[1].plot(vs, [r.get("val_total", np.nan) for r in val_rows], "o-", label="val total")
        axes[1].plot(steps, [r.get("total", np.nan) for r in train_rows], alpha=0.4, label="train total")
        axes[1].set_yscale("log")
        axes[1].legend()
        axes[1].set_title("total loss")
        axes[2].plot(vs, [r.get("val_f1", np.nan) for r in val_rows], "o-", label="F1@1cm")
        axes[2].plot(vs, [r.get("val_nc", np.nan) for r in val_rows], "o-", label="NC")
        axes[2].plot(vs, [100 * r.get("val_graspness_auc", np.nan) for r in val_rows], "^-", label="graspness AUC x 100")
        axes[2].plot(vs, [100 * r.get("val_graspness_auc_within_objects", np.nan) for r in val_rows], "v:",
                     label="graspness AUC within objects x 100")
        ax2 = axes[2].twinx()
        ax2.plot(vs, [r.get("val_chamfer_mm", np.nan) for r in val_rows], "s--", color="k", label="CD [mm]")
        ax2.set_ylabel("Chamfer [mm]")
        axes[2].legend(loc="upper left")
        axes[2].set_title("validation: reconstruction, graspness")
    for ax in axes:
        ax.set_xlabel("step")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out_png, buf.getvalue())


def train(data: str, config_name: str, out: str, cfg: TrainConfig, resume: bool = False, device: str | None = None,
          progress: bool = True, model_overrides: dict | None = None, init_weights: str | None = None,
          transfer_from: str | None = None) -> dict:
    """Train, resume from ``OUT/checkpoint.pt`` (``resume``), warm-start from a weights file
    (``init_weights``: its stored model config, its provenance's step count, a fresh optimizer),
    or start ``config_name`` from another configuration's weights file level by level
    (``transfer_from``, step 0); returns the final validation metrics and timing."""
    from tqdm import tqdm

    from policy.data.dataset import GraspSceneDataset
    from policy.model import ModelConfig, ZeroGraspNet, get_config, zerograsp_loss
    from policy.weights import save_weights

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path, log_path = out_dir / "checkpoint.pt", out_dir / "log.jsonl"
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(cfg.seed)

    state, init_tensors, warm_from, lineage = None, None, 0, {}
    if sum(map(bool, (resume, init_weights, transfer_from))) > 1:
        raise ZeroGraspError("--resume, --init-weights and --transfer-from exclude each other: a run starts from one of them")
    if resume:
        if not ckpt_path.is_file():
            raise ZeroGraspError(f"--resume: no checkpoint at {ckpt_path}")
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model_cfg = ModelConfig(**state["config"])
    elif init_weights:
        from policy.weights import read_weights

        init_tensors, meta = read_weights(init_weights)
        if "config" not in meta:
            raise ZeroGraspError(f"--init-weights {init_weights!r} has no 'config' metadata")
        model_cfg = ModelConfig(**json.loads(meta["config"]))
        init_prov = json.loads(meta.get("provenance") or "{}")
        warm_from = int(init_prov.get("steps", 0))
        config_name = init_prov.get("config_name") or Path(init_weights).stem
        lineage = {"init_weights": str(init_weights), "warm_from_step": warm_from, "init_provenance": init_prov}
        if warm_from >= cfg.steps:
            raise ZeroGraspError(f"--init-weights {init_weights!r} was trained for {warm_from} steps already, "
                                 f"not fewer than --steps {cfg.steps}")
    else:
        model_cfg = get_config(config_name, **(model_overrides or {}))
    if not resume and log_path.exists():  # a new run (from scratch or warm-started) starts a new log
        log_path.unlink()
    model = ZeroGraspNet(model_cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed = warm_from, 0.0
    if init_tensors is not None:
        from policy.weights import load_weights

        load_weights(model, init_weights, tensors=init_tensors)
    if transfer_from:
        from policy.weights import transfer_weights

        moved = transfer_weights(model, transfer_from)
        lineage = {"transfer_from": str(transfer_from), "transferred_tensors": moved["copied"],
                   "fresh_tensors": len(moved["fresh"])}
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, elapsed = int(state["step"]), float(state["elapsed_s"])
        lineage = state.get("lineage") or {}
        warm_from = int(lineage.get("warm_from_step", 0))
        config_name = state.get("config_name") or config_name
        _truncate_log(log_path, step)

    train_set = GraspSceneDataset(data, "train", seed=cfg.seed)
    val_set = GraspSceneDataset(data, "val", seed=cfg.seed + 1)
    g = torch.Generator().manual_seed(cfg.seed + step)
    loader = torch.utils.data.DataLoader(
        train_set, batch_size=cfg.batch_scenes, shuffle=True, generator=g, collate_fn=BatchBuilder(model_cfg),
        num_workers=cfg.num_workers, persistent_workers=cfg.num_workers > 0, drop_last=True,
    )

    def checkpoint() -> None:
        _save_atomic(
            {"model": model.state_dict(), "optimizer": opt.state_dict(), "config": dataclasses.asdict(model_cfg),
             "step": step, "elapsed_s": elapsed, "config_name": config_name, "lineage": lineage,
             "train_config": dataclasses.asdict(cfg), "data": str(data)},
            ckpt_path,
        )

    log = log_path.open("a")
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {config_name}", disable=not progress)
    acc: dict[str, float] = {}
    acc_n = 0
    last_ckpt = time.perf_counter()
    t_start = time.perf_counter() - elapsed
    val = {}
    model.train()
    try:
        while step < cfg.steps:
            for batch in loader:
                if step >= cfg.steps:
                    break
                if batch is None:
                    continue
                batch = batch.to(device)
                for group in opt.param_groups:
                    group["lr"] = _lr_at(cfg, step, warm_from)
                loss, terms = zerograsp_loss(model(batch), batch, model_cfg, step)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
                step += 1
                elapsed = time.perf_counter() - t_start
                for k, v in terms.items():
                    acc[k] = acc.get(k, 0.0) + float(v.detach())
                acc_n += 1
                bar.update()
                if step % cfg.log_every == 0:
                    row = {"kind": "train", "step": step, "lr": _lr_at(cfg, step, warm_from), "elapsed_s": round(elapsed, 1)}
                    row.update({k: v / acc_n for k, v in acc.items()})
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    bar.set_postfix(loss=f"{row['total']:.3f}")
                    acc, acc_n = {}, 0
                if step % cfg.val_every == 0 or step == cfg.steps:
                    val = validate(model, val_set, model_cfg, device, cfg.val_scenes, step)
                    log.write(json.dumps({"kind": "val", "step": step, "elapsed_s": round(elapsed, 1), **val}) + "\n")
                    log.flush()
                    plot_curves(log_path, out_dir / "curves.png")
                if time.perf_counter() - last_ckpt > 60 * cfg.checkpoint_minutes:
                    checkpoint()
                    last_ckpt = time.perf_counter()
    finally:
        bar.close()
        log.close()
        checkpoint()
    save_weights(model, out_dir / "model.safetensors", {
        "data": str(data), "config_name": config_name, "steps": step, "wall_time_s": round(elapsed, 1),
        "train_config": dataclasses.asdict(cfg), "val": val,
        **lineage,
    })
    plot_curves(log_path, out_dir / "curves.png")
    return {"steps": step, "wall_time_s": round(elapsed, 1), "parameters": model.num_parameters(), **val}


def profile_training_step(data: str, config_name: str = "zerograsp", steps: int = 8, batch_scenes: int = 2,
                          seed: int = 0, device: str = "cpu") -> dict:
    """Median seconds per stage of a training step on ``data``'s train split (no loader worker:
    every stage runs in this process, in order).

    Stages: ``load`` (the dataset items: shard, object records, masked points), ``build``
    (per-object input and target octrees, :func:`policy.model.build_batch`), ``encode``
    (octree encoder, 3D occlusion fields, multi-object encoder), ``decode`` (CVAE and octree
    decoder along the target octree), ``loss``, ``backward`` and ``optimizer``; ``step`` is their
    sum. The first step (allocations, lazy initialisation) is left out.
    """
    from policy.data.dataset import GraspSceneDataset
    from policy.model import ZeroGraspNet, build_batch, get_config, zerograsp_loss

    if steps < 2:
        raise ZeroGraspError(f"steps must be >= 2 (the first is left out), found {steps}")
    torch.manual_seed(seed)
    cfg = get_config(config_name)
    model = ZeroGraspNet(cfg).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    ds = GraspSceneDataset(data, "train", seed=seed)
    order = np.random.default_rng(seed).permutation(len(ds))
    times: dict[str, list[float]] = {k: [] for k in ("load", "build", "encode", "decode", "loss", "backward", "optimizer")}
    objects = []
    k = 0
    for _ in range(steps):
        t0 = time.perf_counter()
        items = []
        while len(items) < batch_scenes:
            item = ds[int(order[k % len(order)])]
            k += 1
            if _usable(item):
                items.append(item)
        t1 = time.perf_counter()
        batch = build_batch(items, cfg).to(device)
        t2 = time.perf_counter()
        enc = model.encode(batch)
        t3 = time.perf_counter()
        pred = model(batch, encoded=enc)
        t4 = time.perf_counter()
        loss, _ = zerograsp_loss(pred, batch, cfg, 0)
        t5 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t6 = time.perf_counter()
        opt.step()
        t7 = time.perf_counter()
        for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6)):
            times[name].append(dt)
        objects.append(batch.num_objects)
    out = {name: float(np.median(v[1:])) for name, v in times.items()}
    out["step"] = float(np.median(np.sum([v[1:] for v in times.values()], axis=0)))
    out.update(objects_per_step=float(np.mean(objects)), threads=torch.get_num_threads(), steps=steps - 1,
               batch_scenes=batch_scenes, config=config_name)
    return out


@dataclasses.dataclass(frozen=True)
class TrainCommand:
    """What ``zerograsp-train`` trains, where, and on what.

    Attributes:
        data: Dataset directory (required; zerograsp-generate --out), train and val splits.
        config: Model preset.
        out: Run directory (required): checkpoint, log, curves, weights.
        resume: Continue from OUT/checkpoint.pt (the model preset stored there is used).
        init_weights: Start a new run from this weights file (``--config`` is ignored: the file's
            model config is used; the step counter starts at the steps in its provenance).
        transfer_from: Start a new run of ``--config`` at step 0 from this weights file of
            another configuration: tensors matching by octree level and shape are copied.
        device: Torch device, cpu or cuda (default: cuda if available).
        threads: Torch CPU threads (default: torch's choice).
        quiet: No progress bar.
    """

    data: str | None = None
    config: str = "zerograsp"
    out: str | None = None
    resume: bool = False
    init_weights: str | None = None
    transfer_from: str | None = None
    device: str | None = None
    threads: int | None = None
    quiet: bool = False

    def __post_init__(self) -> None:
        if not self.data or not self.out:
            raise ZeroGraspError("--data DIR and --out DIR are required")
        if self.threads is not None and self.threads < 1:
            raise ZeroGraspError(f"--threads must be >= 1, got {self.threads}")


def build_parser() -> argparse.ArgumentParser:
    """The ``zerograsp-train`` parser: :class:`TrainCommand` and every :class:`TrainConfig` field."""
    from policy.model import config_names

    p = config_parser(TrainCommand, prog="zerograsp-train", description=__doc__.split("\n")[0],
                      choices={"config": config_names()})
    add_config_arguments(p, TrainConfig)
    return p


@command
def main(argv: list[str] | None = None) -> int:
    """``zerograsp-train --data DIR --out RUN [--config zerograsp] [--steps N] [--resume]``."""
    args = build_parser().parse_args(argv)
    run = config_from_args(TrainCommand, args)
    cfg = config_from_args(TrainConfig, args)
    if run.threads:
        torch.set_num_threads(run.threads)
    res = train(run.data, run.config, run.out, cfg, run.resume, run.device, not run.quiet, init_weights=run.init_weights,
                transfer_from=run.transfer_from)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
