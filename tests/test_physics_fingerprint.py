"""The cell's physics fingerprint and the dataset manifest's check of it."""

import pytest

import zerograsp_env.physics_fingerprint as physics
import zerograsp_env.robot as robot
from policy.data.shards import Manifest
from zerograsp_env.errors import ZeroGraspError


@pytest.fixture
def fresh_cache():
    physics.physics_summary.cache_clear()
    yield
    physics.physics_summary.cache_clear()


def test_fingerprint_is_stable_and_tells_the_robots_apart(fresh_cache):
    hand = physics.physics_fingerprint("hand")
    assert len(hand) == 16 and int(hand, 16) >= 0
    physics.physics_summary.cache_clear()
    assert physics.physics_fingerprint("hand") == hand  # recompiled: the same
    assert physics.physics_fingerprint("panda") != hand
    summary = physics.physics_summary("hand")
    assert 0.99 in summary["model"]["geom_solimp"]  # the pads' impedance is hashed
    assert summary["executor"]["success_opening_fraction"] == 0.1


def test_fingerprint_changes_with_the_pads(fresh_cache, monkeypatch):
    before = physics.physics_fingerprint("hand")
    physics.physics_summary.cache_clear()
    monkeypatch.setattr(robot, "_PAD_FRICTION", (1.0, 0.005, 0.0001))
    assert physics.physics_fingerprint("hand") != before


def test_unknown_robot_is_refused():
    with pytest.raises(ZeroGraspError, match="robot"):
        physics.physics_fingerprint("arm")


def test_manifest_resumes_only_with_the_same_physics(tmp_path):
    manifest = Manifest(tmp_path)
    manifest.check_physics("aaaa")
    assert Manifest(tmp_path).data["physics"] == "aaaa"
    Manifest(tmp_path).check_physics("aaaa")
    with pytest.raises(ZeroGraspError, match="another cell"):
        Manifest(tmp_path).check_physics("bbbb")
    # a set with shards written before fingerprints were recorded: its physics is unknown
    old = tmp_path / "old"
    legacy = Manifest(old)
    old.mkdir()
    legacy.add_shard("train", "shard_00000.npz", {"scenes": [0]})
    with pytest.raises(ZeroGraspError, match="before they were recorded"):
        Manifest(old).check_physics("aaaa")
