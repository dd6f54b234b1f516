"""``zerograsp-evaluate --json FILE`` killed mid-run (SIGKILL) resumes from FILE.partial.jsonl and
writes the JSON an uninterrupted run writes."""

import json
import os
import sys
import textwrap

from zerograsp_env.evaluation.evaluate import main

POLICY = '''
from zerograsp_env.policies import PolicyOutput


class NothingPolicy:
    """Proposes nothing: every attempt is the evaluation's fallback grasp (cheap, deterministic)."""

    name = "nothing"
    seeds = []  # every scene this process ran

    def reset(self, seed):
        NothingPolicy.seeds.append(seed)

    def act(self, obs):
        return PolicyOutput(grasp=None)
'''
TIMINGS = ("wall_time_s", "policy_time_per_attempt_s", "policy_time_per_attempt_mean_s", "execution_time_per_attempt_s")


def _args(json_path):
    return ["--policy", "nothing_policy_for_resume:NothingPolicy", "--scenes", "3", "--seed", "11",
            "--objects-per-scene", "1-1", "--max-attempts", "1", "--width", "160", "--height", "120",
            "--json", str(json_path), "--quiet"]


def _without_timings(path):
    return {k: v for k, v in json.loads(path.read_text()).items() if k not in TIMINGS}


def test_a_killed_evaluation_resumes_to_the_uninterrupted_json(tmp_path, monkeypatch, run_and_kill):
    (tmp_path / "nothing_policy_for_resume.py").write_text(textwrap.dedent(POLICY))
    monkeypatch.syspath_prepend(str(tmp_path))
    full, killed = tmp_path / "full.json", tmp_path / "killed.json"
    assert main(_args(full)) == 0
    assert not (tmp_path / "full.json.partial.jsonl").exists()  # removed once the JSON is written

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), *sys.path]))
    partial = tmp_path / "killed.json.partial.jsonl"
    run_and_kill([sys.executable, "-m", "zerograsp_env.evaluation.evaluate", *_args(killed)],
                 lambda: partial.is_file() and partial.read_text().count("\n") >= 1, env=env)
    assert not killed.exists()  # no result file from the killed run
    lines = partial.read_text().splitlines()
    assert 1 <= len(lines) < 3
    with partial.open("a") as f:
        f.write('{"key": "cut by the ki')  # a line the kill cut short is ignored
    done = sorted(json.loads(line)["scene"] for line in lines)
    policy = sys.modules["nothing_policy_for_resume"].NothingPolicy
    policy.seeds.clear()
    assert main(_args(killed)) == 0
    assert policy.seeds == [11 + i for i in range(3) if i not in done]  # only the missing scenes ran
    assert _without_timings(killed) == _without_timings(full)
    assert not partial.exists()


def test_checkpoint_lines_of_other_policy_settings_are_not_resumed(tmp_path, monkeypatch):
    """A checkpoint line carries the policy's fingerprint: after a change of its settings or
    weights, none of the old scenes is taken over."""
    import zerograsp_env.policies as policies
    from zerograsp_env.evaluation.evaluate import EvalConfig, _read_checkpoint, _run_key

    cfg = EvalConfig(policy="geometric", scenes=2)
    path = tmp_path / "run.partial.jsonl"
    path.write_text(json.dumps({"key": _run_key(cfg), "scene": 0, "result": {"objects": []}}) + "\n")
    assert [s for s, _ in _read_checkpoint(path, _run_key(cfg))] == [0]
    monkeypatch.setattr(policies, "policy_fingerprint", lambda name: "changed")
    assert _read_checkpoint(path, _run_key(cfg)) == []
