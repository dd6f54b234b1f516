"""A policy that raises or returns garbage costs its attempt (or round), is recorded with the
reason, and the evaluation goes on (zerograsp_env.policies.decide)."""

import sys
import textwrap

import numpy as np

from zerograsp_env.policies import PolicyOutput, decide

FLAKY = '''
from zerograsp_env.policies import PolicyOutput, fallback_grasp


class FlakyPolicy:
    """Raises on the first call of every scene whose seed is odd, else grasps like the fallback."""

    name = "flaky"

    def reset(self, seed):
        self.seed, self.calls = seed, 0

    def act(self, obs):
        self.calls += 1
        if self.seed % 2 and self.calls == 1:
            raise RuntimeError("boom")
        if self.seed % 2 and self.calls == 2:
            return "not a PolicyOutput"
        return PolicyOutput(grasp=fallback_grasp(obs))
'''


class _Raises:
    def act(self, obs):
        raise ValueError("bad input")


class _Garbage:
    def __init__(self, out):
        self.out = out

    def act(self, obs):
        return self.out


def test_decide_turns_failures_into_no_grasp_with_the_reason():
    d = decide(_Raises(), {})
    assert d.error == "ValueError: bad input" and d.output.grasp is None
    assert d.action.shape == (8,) and np.isnan(d.action).all() and d.seconds >= 0
    assert "not a PolicyOutput" in decide(_Garbage(42), {}).error
    assert "not a Grasp" in decide(_Garbage(PolicyOutput(grasp="x")), {}).error
    ok = decide(_Garbage(PolicyOutput(grasp=None)), {})
    assert ok.error is None and np.isnan(ok.action).all()


def test_an_evaluation_records_policy_errors_and_goes_on(tmp_path, monkeypatch):
    from zerograsp_env.evaluation.evaluate import EvalConfig, evaluate

    (tmp_path / "flaky_policy_for_eval.py").write_text(textwrap.dedent(FLAKY))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "flaky_policy_for_eval", raising=False)
    cfg = EvalConfig(policy="flaky_policy_for_eval:FlakyPolicy", scenes=2, seed=4, objects_per_scene=(1, 1),
                     max_attempts=3, width=160, height=120)
    summary = evaluate(cfg, workers=1, progress=False)
    errors = summary["policy_errors"]
    assert [(e["scene"], e["attempt"]) for e in errors] == [(1, 1), (1, 2)]  # seed 5 only
    assert errors[0]["error"] == "RuntimeError: boom" and "not a PolicyOutput" in errors[1]["error"]
    assert summary["num_objects"] == 2  # both scenes ran to the end of the protocol
    scene1 = [o for o in summary["objects"] if o["scene"] == 1][0]
    assert scene1["attempts"] >= 2 and scene1["failure_reasons"][:2] == ["invalid_action", "invalid_action"]


class RaisingOnSecondGrasp:
    """Grasps like the clutter-removal test policy, but raises at its second decision of a round."""

    name = "raising"

    def reset(self, seed=None):
        from test_clutter_removal import TopDownPolicy

        self.inner, self.calls = TopDownPolicy(), 0
        self.inner.reset(seed)

    def act(self, obs):
        self.calls += 1
        if self.calls == 2:
            raise RuntimeError("policy bug")
        return self.inner.act(obs)


def test_a_clutter_removal_round_ends_on_a_policy_error_and_the_next_runs(tmp_path):
    from zerograsp_env.evaluation import clutter_removal as cr

    cfg = cr.ClutterRemovalConfig(policies=("test_policy_errors:RaisingOnSecondGrasp",), scene="packed",
                                  object_dir=None, rounds=2, seeds=(0,), robot="hand", out=str(tmp_path))
    records = [cr.run_round(cfg, cfg.policies[0], 0, r) for r in range(2)]
    for rec in records:
        assert rec["termination"] == "policy_error" and rec["grasps"] == 1
        assert rec["policy_errors"] == [{"grasp": 2, "error": "RuntimeError: policy bug"}]
