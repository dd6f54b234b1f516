"""The policy registry (zerograsp_env.policies): entry points, module:Class specs, errors."""

from __future__ import annotations

import sys

import pytest

from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.policies import (
    ENTRY_POINT_GROUP,
    PolicyOutput,
    check_policy_name,
    is_privileged,
    make_policy,
    policy_names,
)

BUILTIN = {
    "oracle", "geometric", "zerograsp", "zerograsp-large", "zerograsp-depth-masks", "zerograsp-no-refine",
    "zerograsp-no-collision", "zerograsp-depth-collision", "zerograsp-no-table-scale", "zerograsp-no-cvae", "zerograsp-no-multi-object",
    "zerograsp-no-occlusion", "octree-unet",
}

_USER_MODULE = '''
from zerograsp_env.policies import PolicyOutput


class StillPolicy:
    """Never grasps (a user's policy outside this project)."""

    name = "still"

    def reset(self, seed=None):
        self.seed = seed

    def act(self, obs):
        return PolicyOutput(None)


def not_a_policy():
    return object()
'''


@pytest.fixture()
def user_package(tmp_path, monkeypatch):
    """A user's installed package: a module plus a dist-info whose entry point adds ``still``."""
    (tmp_path / "user_policies.py").write_text(_USER_MODULE)
    dist = tmp_path / "user_policies-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-policies\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nstill = user_policies:StillPolicy\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "user_policies"
    sys.modules.pop("user_policies", None)


def test_the_project_installs_its_policies_as_entry_points():
    assert BUILTIN <= set(policy_names())


def test_installed_policies_build_without_an_env():
    geometric, oracle = make_policy("geometric"), make_policy("oracle")
    assert geometric.name == "geometric" and not is_privileged(geometric)
    assert oracle.name == "oracle" and is_privileged(oracle)


def test_unknown_name_lists_the_installed_ones():
    with pytest.raises(ZeroGraspError, match="unknown policy 'nope'.*geometric"):
        make_policy("nope")


def test_a_user_package_adds_a_policy_by_entry_point(user_package):
    assert "still" in policy_names()
    policy = make_policy("still")
    policy.reset(3)
    assert policy.seed == 3 and isinstance(policy.act({}), PolicyOutput)


def test_module_class_spec_needs_no_installation(user_package):
    assert make_policy(f"{user_package}:StillPolicy").name == "still"


@pytest.mark.parametrize("spec, message", [
    ("no_such_module_xyz:Policy", "cannot import module"),
    ("user_policies:Missing", "has no attribute 'Missing'"),
    ("user_policies:not_a_policy", "lacks name / reset / act"),
])
def test_bad_specs_say_what_is_wrong(user_package, spec, message):
    with pytest.raises(ZeroGraspError, match=message):
        make_policy(spec)


def test_check_policy_name_is_cheap_for_installed_names(monkeypatch):
    """Checking an installed name must not import the policy (policy.zerograsp pulls torch)."""
    monkeypatch.delitem(sys.modules, "policy.zerograsp", raising=False)
    check_policy_name("zerograsp")
    assert "policy.zerograsp" not in sys.modules


_CONFIGURED_MODULE = '''
import dataclasses
import os

from zerograsp_env.policies import PolicyOutput


@dataclasses.dataclass(frozen=True)
class Settings:
    weights: str
    depth_m: float = 0.01


class Configured:
    name = "configured"

    def __init__(self):
        self.config = Settings(os.environ["CONFIGURED_WEIGHTS"], float(os.environ.get("CONFIGURED_DEPTH", 0.01)))

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return PolicyOutput(None)
'''


def test_fingerprint_follows_the_settings_and_the_weights_content(tmp_path, monkeypatch):
    from zerograsp_env.policies import policy_fingerprint

    (tmp_path / "configured_policy.py").write_text(_CONFIGURED_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"weights-1")
    b.write_bytes(b"weights-1")
    spec = "configured_policy:Configured"
    monkeypatch.setenv("CONFIGURED_WEIGHTS", str(a))
    first = policy_fingerprint(spec)
    assert first is not None and first == policy_fingerprint(spec)
    monkeypatch.setenv("CONFIGURED_WEIGHTS", str(b))  # the same weights elsewhere
    assert policy_fingerprint(spec) == first
    b.write_bytes(b"weights-2")  # other weights
    assert policy_fingerprint(spec) != first
    monkeypatch.setenv("CONFIGURED_WEIGHTS", str(a))
    monkeypatch.setenv("CONFIGURED_DEPTH", "0.02")  # another setting
    assert policy_fingerprint(spec) != first
    assert policy_fingerprint("policy.zerograsp:zerograsp") != policy_fingerprint("policy.zerograsp:zerograsp_network_only")
    sys.modules.pop("configured_policy", None)


def test_a_policy_without_a_config_has_no_fingerprint(user_package):
    from zerograsp_env.policies import policy_fingerprint

    assert policy_fingerprint("user_policies:StillPolicy") is None
