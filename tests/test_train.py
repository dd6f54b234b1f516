"""Training CLI (checkpoints, resume, logs, curves) and the safetensors weights round trip."""

import json

import pytest
import torch

from policy.model import ZeroGraspNet, get_config, kl_weight_at
from policy.train import TrainConfig, train
from policy.weights import load_model, load_weights, save_weights
from zerograsp_env.errors import ZeroGraspError

FAST = TrainConfig(steps=4, batch_scenes=1, val_every=2, val_scenes=1, log_every=1, num_workers=0, warmup_steps=1)


@pytest.fixture(scope="module")
def run(tiny_dataset, tmp_path_factory):
    root, _ = tiny_dataset
    out = tmp_path_factory.mktemp("run")
    torch.set_num_threads(1)
    res = train(str(root), "tiny", str(out), FAST, progress=False)
    return root, out, res


def test_training_writes_checkpoint_log_curves_and_weights(run):
    _, out, res = run
    assert res["steps"] == 4
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    val_rows = [r for r in rows if r["kind"] == "val"]
    assert [r["step"] for r in train_rows] == [1, 2, 3, 4]
    cfg = get_config("tiny")
    for row in train_rows:  # every logged total is the weighted sum of the logged terms (one step per row)
        weighted = sum(getattr(cfg, f"{t}_weight") * row[t]
                       for t in ("occ", "normal", "sdf", "graspness", "quality", "angle", "width", "depth"))
        weighted += kl_weight_at(cfg, row["step"] - 1) * row["kl_objective"]
        assert row["total"] == pytest.approx(weighted, rel=1e-4), row
    assert [r["step"] for r in val_rows] == [2, 4]
    assert {"val_total", "val_f1", "val_nc", "val_prior_spread_occluded_mm", "val_prior_spread_visible_mm",
            "val_graspness_auc", "val_graspness_auc_between_objects", "val_graspness_auc_within_objects",
            "val_graspness_std"} <= set(val_rows[-1])
    assert (out / "curves.png").stat().st_size > 1000
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 4 and set(ckpt) >= {"model", "optimizer", "config", "step"}
    model = load_model(out / "model.safetensors")
    assert model.config == get_config("tiny")


def test_resume_continues_from_the_checkpoint(run):
    root, out, _ = run
    res = train(str(root), "tiny", str(out), TrainConfig(**{**FAST.__dict__, "steps": 6}), resume=True, progress=False)
    assert res["steps"] == 6
    steps = [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines() if '"train"' in line]
    assert steps == [1, 2, 3, 4, 5, 6]


def test_warm_start_from_weights_continues_the_step_count_with_a_fresh_warm_up(run, tmp_path):
    """--init-weights: the file's config and weights, the step counter from its provenance, the
    learning rate warming up again (fresh optimizer), and the lineage in the new provenance."""
    from safetensors import safe_open

    from policy.train import _lr_at

    root, out, _ = run
    init = tmp_path / "init.safetensors"
    init.write_bytes((out / "model.safetensors").read_bytes())
    with safe_open(str(init), "pt") as f:
        done = json.loads(f.metadata()["provenance"])["steps"]
    cfg = TrainConfig(**{**FAST.__dict__, "steps": done + 3, "warmup_steps": 2, "val_every": 100})
    warm = tmp_path / "warm"
    res = train(str(root), "zerograsp", str(warm), cfg, progress=False, init_weights=str(init))  # --config ignored
    assert res["steps"] == done + 3
    rows = [json.loads(line) for line in (warm / "log.jsonl").read_text().splitlines() if '"train"' in line]
    assert [r["step"] for r in rows] == [done + 1, done + 2, done + 3]
    assert rows[0]["lr"] == pytest.approx(_lr_at(cfg, done + 1, done))
    assert _lr_at(cfg, done, done) == pytest.approx(_lr_at(cfg, done) / 2)  # warm-up restarts at 1 / warmup_steps
    assert _lr_at(cfg, done + 2, done) == pytest.approx(_lr_at(cfg, done + 2))  # then the cosine curve as before
    model = load_model(warm / "model.safetensors")
    assert model.config == get_config("tiny")
    with safe_open(str(warm / "model.safetensors"), "pt") as f:
        prov = json.loads(f.metadata()["provenance"])
    assert prov["steps"] == done + 3 and prov["warm_from_step"] == done
    assert prov["init_provenance"]["steps"] == done and prov["config_name"] == "tiny"
    with pytest.raises(ZeroGraspError, match="exclude each other"):
        train(str(root), "tiny", str(warm), cfg, resume=True, progress=False, init_weights=str(init))
    with pytest.raises(ZeroGraspError, match="trained for"):
        train(str(root), "tiny", str(tmp_path / "x"), FAST, progress=False, init_weights=str(warm / "model.safetensors"))


COARSER = dict(latent_depth=1, channels=(32, 32, 16, 8, 8), target_channels=(8, 8, 8, 4, 4))  # tiny, one level more


def test_transfer_copies_the_tensors_of_each_octree_level(run):
    """transfer_weights matches by level, not by list index: a network whose latent level is one
    coarser gets the source's decoder level 2 in its second decoder block, keeps its fresh
    coarsest level, and gets every latent-level module (same shapes) copied."""
    from policy.weights import read_weights, transfer_weights

    _, out, _ = run
    src, _ = read_weights(out / "model.safetensors")
    torch.manual_seed(1)
    dst = ZeroGraspNet(get_config("tiny", **COARSER))
    before = {k: v.clone() for k, v in dst.state_dict().items()}
    moved = transfer_weights(dst, out / "model.safetensors")
    after = dst.state_dict()
    pairs = {"decoder.blocks.1.": "decoder.blocks.0.", "decoder.split.3.": "decoder.split.2.",
             "decoder.up.1.": "decoder.up.0.", "encoder.blocks.0.": "encoder.blocks.0.",
             "encoder.down.2.": "encoder.down.2.", "multi_object.": "multi_object.", "cvae.prior.": "cvae.prior."}
    for d_prefix, s_prefix in pairs.items():
        names = [k for k in after if k.startswith(d_prefix)]
        assert names, d_prefix
        for k in names:
            assert torch.equal(after[k], src[s_prefix + k[len(d_prefix):]]), k
    for k in (k for k in after if k.startswith(("decoder.blocks.0.", "decoder.up.0.", "encoder.down.3."))):
        assert torch.equal(after[k], before[k]), k  # level 1 has no source: fresh
    assert moved["copied"] + len(moved["fresh"]) == len(after) and moved["copied"] > len(moved["fresh"])


def test_transfer_from_starts_a_new_run_of_the_given_config_at_step_zero(run, tmp_path):
    from safetensors import safe_open

    root, out, _ = run
    cfg = TrainConfig(**{**FAST.__dict__, "steps": 2, "val_every": 100})
    res = train(str(root), "tiny", str(tmp_path / "t"), cfg, progress=False, model_overrides=COARSER,
                transfer_from=str(out / "model.safetensors"))
    assert res["steps"] == 2
    rows = [json.loads(line) for line in (tmp_path / "t" / "log.jsonl").read_text().splitlines() if '"train"' in line]
    assert [r["step"] for r in rows] == [1, 2]
    assert load_model(tmp_path / "t" / "model.safetensors").config == get_config("tiny", **COARSER)
    with safe_open(str(tmp_path / "t" / "model.safetensors"), "pt") as f:
        prov = json.loads(f.metadata()["provenance"])
    assert prov["transfer_from"] == str(out / "model.safetensors") and prov["transferred_tensors"] > 0
    with pytest.raises(ZeroGraspError, match="exclude each other"):
        train(str(root), "tiny", str(tmp_path / "u"), cfg, progress=False, init_weights=str(out / "model.safetensors"),
              transfer_from=str(out / "model.safetensors"))


def test_resume_without_checkpoint_fails_clearly(tiny_dataset, tmp_path):
    root, _ = tiny_dataset
    with pytest.raises(ZeroGraspError, match="no checkpoint"):
        train(str(root), "tiny", str(tmp_path), FAST, resume=True, progress=False)


def test_weights_round_trip_and_clear_mismatch_errors(tmp_path):
    torch.manual_seed(0)
    net = ZeroGraspNet(get_config("tiny"))
    path = save_weights(net, tmp_path / "w.safetensors", {"note": "test"})
    loaded = load_model(path)
    for (k, a), (k2, b) in zip(net.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    other = ZeroGraspNet(get_config("tiny", z_dim=6))
    with pytest.raises(ZeroGraspError, match=r"w\.safetensors.*shape mismatch"):
        load_weights(other, path)
    with pytest.raises(ZeroGraspError, match="missing.safetensors"):
        load_model(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ZeroGraspError, match="junk.safetensors"):
        load_model(tmp_path / "junk.safetensors")


def test_float16_export_halves_the_file_and_loads_back_into_a_float32_network(run, tmp_path):
    """--dtype float16: the stored floating-point tensors are float16, the file about half the
    float32 one, and the loaded network runs in float32 with every weight within float16
    rounding of the checkpoint's."""
    from safetensors.torch import load_file

    from policy.weights import export_checkpoint, main

    _, out, _ = run
    full = export_checkpoint(out / "checkpoint.pt", tmp_path / "w32.safetensors")
    assert main(["--checkpoint", str(out / "checkpoint.pt"), "--out", str(tmp_path / "w16.safetensors"),
                 "--dtype", "float16"]) == 0
    half = tmp_path / "w16.safetensors"
    stored = load_file(str(half))
    assert {v.dtype for v in stored.values() if v.is_floating_point()} == {torch.float16}
    assert half.stat().st_size < 0.6 * full.stat().st_size
    a, b = load_model(full), load_model(half)
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert y.dtype == x.dtype, k
        assert torch.allclose(x, y, rtol=1e-3, atol=1e-4), k
    with pytest.raises(ZeroGraspError, match="dtype"):
        export_checkpoint(out / "checkpoint.pt", tmp_path / "w8.safetensors", dtype="int8")


def test_reconstruction_evaluation_reports_both_methods(run):
    from zerograsp_env.evaluation.reconstruction import evaluate_reconstruction

    root, out, _ = run
    res = evaluate_reconstruction(str(root), "val", str(out / "model.safetensors"), progress=False)
    obs = res["observed_points_only"]
    assert obs["objects"] > 0 and 0 <= obs["f1"] <= 100 and obs["chamfer_mm"] > 0
    assert res["zerograsp"]["objects"] == obs["objects"]
    assert set(res["per_family"]) <= {"box", "can", "bottle", "composite"}


def test_a_training_killed_mid_run_resumes_from_its_last_checkpoint(tiny_dataset, tmp_path, run_and_kill):
    """SIGKILL (no clean-up runs) after a few steps with a checkpoint every step; --resume goes on
    from the checkpoint's step and the log has every step once."""
    import sys

    root, _ = tiny_dataset
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "policy.train", "--data", str(root), "--config", "tiny", "--out", str(out),
            "--steps", "40", "--batch-scenes", "1", "--val-every", "1000", "--val-scenes", "1", "--log-every", "1",
            "--num-workers", "0", "--warmup-steps", "1", "--checkpoint-minutes", "0", "--threads", "1", "--quiet"]
    log = out / "log.jsonl"
    run_and_kill(argv, lambda: log.is_file() and log.read_text().count('"train"') >= 3)
    saved = torch.load(out / "checkpoint.pt", weights_only=False)["step"]
    assert 1 <= saved < 40
    res = train(str(root), "tiny", str(out), TrainConfig(**{**FAST.__dict__, "steps": saved + 2}), resume=True,
                progress=False)
    assert res["steps"] == saved + 2
    steps = [json.loads(line)["step"] for line in log.read_text().splitlines() if '"train"' in line]
    assert steps == list(range(1, saved + 3))  # the steps logged after the checkpoint are not doubled


def test_resuming_drops_the_log_rows_after_the_checkpoint(tmp_path):
    from policy.train import _truncate_log

    log = tmp_path / "log.jsonl"
    rows = [json.dumps({"kind": "train", "step": s}) for s in range(1, 6)] + [json.dumps({"kind": "val", "step": 4})]
    log.write_text("\n".join(rows) + '\n{"kind": "train", "st')  # the kill cut the last line
    _truncate_log(log, 3)
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [1, 2, 3]


def test_training_step_profile_lists_every_stage(tiny_dataset, tmp_path, capsys):
    """``zerograsp-benchmark --train-step DATA`` prints and writes the stages of a training step."""
    from policy.train import profile_training_step
    from zerograsp_env.evaluation import benchmark

    root, _ = tiny_dataset
    js = tmp_path / "prof.json"
    assert benchmark.main(["--train-step", str(root), "--train-config", "tiny", "--train-steps", "3",
                           "--train-batch", "1", "--json", str(js)]) == 0
    assert "training step [s]: load" in capsys.readouterr().out
    prof = json.loads(js.read_text())
    stages = ("load", "build", "encode", "decode", "loss", "backward", "optimizer")
    assert all(prof[k] > 0 for k in stages) and prof["steps"] == 2
    assert prof["step"] >= max(prof[k] for k in stages)
    with pytest.raises(ZeroGraspError, match="steps"):
        profile_training_step(str(root), "tiny", steps=1)


def test_the_loader_builds_the_octrees(tiny_dataset):
    """BatchBuilder (the loader's collate_fn, run in its worker) gives the batch the loss needs,
    and None for a step without any object."""
    from policy.data.dataset import GraspSceneDataset
    from policy.train import BatchBuilder

    root, _ = tiny_dataset
    ds = GraspSceneDataset(str(root), "train")
    items = [ds[i] for i in range(len(ds)) if ds[i]["objects"]][:2]
    build = BatchBuilder(get_config("tiny"))
    batch = build(items + [{**items[0], "objects": []}])
    assert batch.num_objects == sum(len(it["objects"]) for it in items) and batch.targets is not None
    assert build([{**items[0], "objects": []}]) is None


def test_the_kept_training_point_continues_the_shipped_large_weights():
    """assets/training/ holds the latest point of the latent-level-3 network's training towards
    15 000 steps: it loads as the shipped ``zerograsp_large.safetensors``' preset, and its
    provenance says it was warm-started from that file."""
    from pathlib import Path

    from safetensors import safe_open

    from policy.weights import DEFAULT_WEIGHTS

    large = DEFAULT_WEIGHTS.with_name("zerograsp_large.safetensors")
    kept = sorted((Path(__file__).resolve().parents[1] / "assets" / "training").glob("zerograsp_step*.safetensors"))
    assert kept, "no training point under assets/training/"
    model = load_model(kept[-1])
    assert model.config == load_model(large).config == get_config("zerograsp-large")
    with safe_open(str(kept[-1]), "pt") as f:
        prov = json.loads(f.metadata()["provenance"])
    with safe_open(str(large), "pt") as f:
        shipped = json.loads(f.metadata()["provenance"])
    assert prov["warm_from_step"] >= shipped["steps"] and prov["steps"] > prov["warm_from_step"]
    assert kept[-1].stem == f"zerograsp_step{prov['steps']}"
