"""The benchmark's figures: what its timing helpers return (on a fake clock, no timed
assertions), a stage breakdown that adds up, consistent attempt figures, the command line."""

import json

import pytest

import zerograsp_env.evaluation.benchmark as bench
from zerograsp_env.policies import PolicyOutput


class FakeClock:
    """A clock that only moves when told to."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now

    def advance(self, seconds):
        self.now += seconds


def test_median_time_is_the_median_of_the_timed_calls():
    clock = FakeClock()
    durations = iter([0.5, 0.1, 0.3, 9.0, 0.2])
    assert bench.median_time(lambda: clock.advance(next(durations)), 5, clock) == pytest.approx(0.3)
    durations = iter([0.4, 0.1])  # even count: the mean of the middle two
    assert bench.median_time(lambda: clock.advance(next(durations)), 2, clock) == pytest.approx(0.25)


def test_median_rate_counts_units_per_second_at_the_median_call():
    clock = FakeClock()
    durations = iter([0.02, 0.01, 0.05])
    assert bench.median_rate(lambda: clock.advance(next(durations)), 3, per_call=500, clock=clock) == pytest.approx(500 / 0.02)


class StagedPolicy:
    """Reports two stages per decision and spends exactly their sum on the fake clock; the first
    decision (the warm-up) is slow."""

    name = "staged"

    def __init__(self, clock):
        self.clock, self.calls, self.resets = clock, 0, 0

    def reset(self, seed=None):
        self.resets += 1

    def act(self, obs):
        scale = 50.0 if self.calls == 0 else 1.0 + 0.5 * (self.calls % 3)
        self.calls += 1
        timings = {"network_s": 0.2 * scale, "ik_s": 0.1 * scale}
        self.clock.advance(sum(timings.values()))
        return PolicyOutput(grasp=None, debug={"timings": timings})


def test_decision_stages_add_up_to_the_decision_time_and_skip_the_warm_up():
    clock = FakeClock()
    policy = StagedPolicy(clock)
    total, stages = bench.decision_time(policy, {}, repeats=5, clock=clock)
    assert policy.calls == policy.resets == 6  # warm-up + 5 timed decisions, each after a reset
    assert set(stages) == {"network_s", "ik_s"}
    assert sum(stages.values()) == pytest.approx(total, abs=1e-3)
    assert total == pytest.approx(0.3 * 1.5)  # scales 1.5, 2, 1, 1.5, 2: the warm-up (50x) is not counted


@pytest.fixture(scope="module")
def small_env():
    import gymnasium as gym

    env = gym.make("ZeroGraspPick-v0", num_objects=2, width=160, height=120)
    yield env
    env.close()


def test_attempt_figures_of_a_tiny_oracle_run_are_consistent(small_env):
    from zerograsp_env.policies import make_policy

    res = bench.attempt_figures(small_env, make_policy("oracle"), attempts=1, seed=0)
    assert res["attempts_measured"] == 1
    assert 0.0 < res["attempt_planning_s"] <= res["attempt_wall_s"]  # planning is a share of the attempt
    assert res["attempt_sim_s"] > 0.0


def test_cli_prints_every_figure_and_writes_the_json(tmp_path, monkeypatch, capsys):
    seen = []
    figures = {key: 1.5 for key in bench.LABELS} | {"scene_objects": 4, "network_inference_s": None}

    def fake_run(repeats, attempts, seed):
        seen.append((repeats, attempts, seed))
        return figures

    monkeypatch.setattr(bench, "run_benchmark", fake_run)
    js = tmp_path / "b.json"
    assert bench.main(["--repeats", "3", "--attempts", "2", "--seed", "7", "--json", str(js)]) == 0
    assert seen == [(3, 2, 7)]
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(bench.LABELS) and out[3].startswith("physics, 4-object scene")
    assert json.loads(js.read_text()) == figures
    assert bench.main(["--repeats", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "repeats" in err[0]


def test_soak_runs_every_env_and_reports_rate_and_memory(capsys):
    from zerograsp_env.evaluation.benchmark import SOAK_ENVS, main, resident_memory_mb

    assert resident_memory_mb() > 10.0
    assert main(["--soak", "2", "--soak-every", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    reports = [line for line in lines if "episodes" in line and "/ min" in line]
    assert [line.split()[0] for line in reports] == [env for env in SOAK_ENVS for _ in range(2)]
    assert all("RSS" in line for line in reports)
    assert sum("RSS growth" in line for line in lines) == len(SOAK_ENVS)


def test_soak_arguments_are_checked(capsys):
    from zerograsp_env.evaluation.benchmark import main

    try:
        rc = main(["--soak", "-1"])
    except SystemExit as exit_:
        rc = exit_.code
    assert rc == 2 and "soak must be >= 0" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Cold folder: a folder of new meshes, converted cold, then ready warm


def _mesh_source(d):
    """box.obj and can.obj (visual meshes) beside a box_collision.obj and a URDF, which a cold
    folder must not copy."""
    import trimesh

    d.mkdir()
    trimesh.creation.box([0.05, 0.04, 0.03]).export(d / "box.obj")
    trimesh.creation.box([0.05, 0.04, 0.03]).export(d / "box_collision.obj")
    trimesh.creation.cylinder(radius=0.02, height=0.07, sections=16).export(d / "can.obj")
    (d / "box.urdf").write_text("<robot name='box'/>")
    return d


def test_visual_mesh_files_leave_out_collision_files_and_spread_over_the_folder(tmp_path):
    src = _mesh_source(tmp_path / "src")
    assert [p.name for p in bench.visual_mesh_files(src, 16)] == ["box.obj", "can.obj"]
    for i in range(6):
        (src / f"m{i}_visual.obj").write_bytes((src / "can.obj").read_bytes())
        (src / f"m{i}_vhacd.obj").write_bytes((src / "can.obj").read_bytes())
    picked = [p.name for p in bench.visual_mesh_files(src, 4)]
    assert picked == ["box.obj", "m0_visual.obj", "m2_visual.obj", "m4_visual.obj"]  # every second of 8


def test_cold_folder_converts_every_object_then_the_warm_probe_starts_no_process(tmp_path, monkeypatch):
    import os

    import zerograsp_env.parallel as parallel

    calls = []
    real = parallel.run_tasks

    def counting(fn, args_list, **kwargs):
        calls.append([a[0] for a in args_list])
        return real(fn, args_list, **kwargs)

    monkeypatch.setattr(parallel, "run_tasks", counting)
    cache_before = os.environ.get("ZEROGRASP_CACHE")
    lines = []
    res = bench.cold_folder(_mesh_source(tmp_path / "src"), objects=16, workers=2, first_scene=False,
                            report=lines.append, progress=False)
    assert os.environ.get("ZEROGRASP_CACHE") == cache_before  # the temporary cache is given back
    assert res["objects"] == ["box.obj", "can.obj"]  # neither the collision file nor the URDF
    assert len(calls) == 1 and sorted(os.path.basename(f) for f in calls[0]) == ["box.obj", "can.obj"]
    cold = res["cold"]
    assert res["converted"] == cold["converted"] == 2 and cold["failed"] == 0 and cold["workers"] == 2
    assert [o["name"] for o in cold["per_object"]] == ["box", "can"]
    assert set(cold["stages_s"]) == {"load_repair_mass", "one_hull_checks", "coacd", "decomposition_other"}
    assert cold["startup_s"] > 0.0 and cold["object_s"] > 0.0 and cold["probe_s"] >= 0.0
    assert sum(cold["stages_s"].values()) == pytest.approx(cold["object_s"], abs=0.01)
    assert cold["wall_s"] <= res["cold_wall_s"]
    warm = res["warm"]
    assert warm["converted"] == 0 and set(warm) >= {"pool_s", "probe_s", "load_s", "total_s"}
    assert len(calls) == 1  # the warm prepare found everything in the cache: no task, no process
    assert "first_scene" not in res
    text = "\n".join(lines)
    assert "cold prepare, wall time" in text and "CoACD" in text and "warm: pool + probe + load" in text


def test_cli_cold_folder_writes_the_figures(tmp_path, capsys):
    js = tmp_path / "cold.json"
    src = _mesh_source(tmp_path / "src")
    assert bench.main(["--cold-folder", str(src), "--cold-objects", "1", "--no-cold-first-scene",
                       "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    assert res["objects"] == ["box.obj"] and res["cold"]["converted"] == 1 and res["cold"]["workers"] == 1
    assert "cold prepare, wall time" in capsys.readouterr().out
    assert bench.main(["--cold-folder", str(tmp_path / "nowhere")]) == 2
    assert "cold_folder" in capsys.readouterr().err
