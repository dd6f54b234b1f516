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
