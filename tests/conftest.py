"""Shared fixtures: headless rendering and heavy models loaded once per session."""

import contextlib
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

import zerograsp_env  # noqa: E402,F401  (registers the env, loads pinocchio first)


@contextlib.contextmanager
def _held_by_one_worker(tmp_path_factory, name):
    """A folder of this test run that every xdist worker sees, held by one worker at a time
    inside the block (an exclusive ``flock``, released if its holder dies): for work done once
    per run, not once per worker. Without xdist, a folder of the session."""
    import fcntl

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's folder, above the workers' own ones
    folder = base / name
    folder.mkdir(exist_ok=True)
    with open(base / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield folder


def _decompose_into_cache(path: str) -> int:
    """Load one object in a worker process for its CoACD cache entries (the asset stays there)."""
    from zerograsp_env.objects import load_object_asset

    return len(load_object_asset(Path(path)).hulls_m)


def _fill_decomposition_cache(tmp_path_factory, name, load, tasks) -> None:
    """Run ``load(*task)`` for every task whose convex decomposition is in the user cache, and
    the others in two worker processes side by side; one xdist worker at a time (``name``: the
    lock), so that CoACD runs once per machine and not in both xdist workers at once."""
    from zerograsp_env import convex_decomposition as cd
    from zerograsp_env.parallel import map_tasks

    class NotCached(Exception):
        pass

    def no_coacd(*args, **kwargs):
        raise NotCached

    with _held_by_one_worker(tmp_path_factory, name):
        missing = []
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(cd, "_run_coacd", no_coacd)
            for task in tasks:
                try:
                    load(*task)
                except NotCached:
                    missing.append(task)
        map_tasks(load, missing, workers=min(2, len(missing)), progress=False)


@pytest.fixture(scope="session")
def metric_object_dir(tmp_path_factory):
    """The folder of the shipped metric objects, their convex decompositions in the user cache
    (so CoACD runs once per machine, and one xdist worker at a time checks and fills them: once
    per run, for the object tests and the evaluation tests that run on them).

    Objects whose decomposition is not cached yet (single-threaded CoACD: ~40 s for the can,
    ~15 s for the mug) are decomposed by two worker processes side by side."""
    from zerograsp_env.objects import find_mesh_files

    folder = Path(__file__).resolve().parents[1] / "assets" / "metric_objects"
    _fill_decomposition_cache(tmp_path_factory, "metric_objects", _decompose_into_cache,
                              [(str(p),) for p in find_mesh_files(folder)])
    return folder


@pytest.fixture(scope="session")
def ik():
    from zerograsp_env.ik import PandaIK

    return PandaIK()


@pytest.fixture(scope="session")
def box_dir(tmp_path_factory):
    """A folder holding one 5 cm cube (metric OBJ)."""
    d = tmp_path_factory.mktemp("box_objects")
    trimesh.creation.box([0.05, 0.05, 0.05]).export(d / "cube.obj")
    return d


@pytest.fixture(scope="module")
def private_cache(tmp_path_factory):
    """A CoACD / asset cache for one test module, outside the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ZEROGRASP_CACHE", str(tmp_path_factory.mktemp("zerograsp_cache")))
        yield


def _run_and_kill(argv, ready, env=None, timeout_s=300.0, poll_s=0.02):
    """Start ``argv``, wait until ``ready()`` holds, then SIGKILL it (no clean-up can run).

    Fails if the process ends (or ``timeout_s`` passes) before it could be killed."""
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(argv, env=dict(os.environ) if env is None else env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.time() + timeout_s
    try:
        while time.time() < deadline and proc.poll() is None and not ready():
            time.sleep(poll_s)
        assert proc.poll() is None, f"{argv[:3]} ended before it could be killed: {proc.stderr.read()!r}"
        assert ready(), f"{argv[:3]} was not ready to be killed within {timeout_s} s"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(30)


@pytest.fixture(scope="session")
def run_and_kill():
    """``run_and_kill(argv, ready, env=None)``: run a command and SIGKILL it once ``ready()``
    (the fault tests of generation, evaluation and training)."""
    return _run_and_kill


@pytest.fixture()
def rng():
    return np.random.default_rng(0)


def _tiny_data_config():
    from policy.data.executed_labels import ExecutedLabelConfig
    from policy.data.generate import GenerateConfig
    from policy.data.library import LibraryConfig
    from policy.data.object_labels import ObjectLabelConfig
    from policy.data.object_sets import ObjectSetConfig
    from policy.data.object_store import ObjectStoreConfig
    from policy.data.scenes import SceneConfig

    return GenerateConfig(
        seed=1,
        object_set=ObjectSetConfig(library=LibraryConfig(num_objects=44, families=("box", "can", "bottle", "composite"))),
        # 4 train scenes: cell, pile, packed, cell; both cameras (the side view is GIGA's 640 x 480)
        scene=SceneConfig(objects_range=(3, 4), width=320, height=240),
        # 6 executed tries per object in one rest pose (the default: 2 x 32)
        objects=ObjectStoreConfig(labels=ObjectLabelConfig(surface_points=4096, sdf_samples=1024),
                                  trials=ExecutedLabelConfig(rest_poses=1, candidates_per_pose=6)),
        scenes_per_shard=2,
    )


@pytest.fixture(scope="session")
def tiny_data_config():
    """The :class:`~policy.data.generate.GenerateConfig` of :func:`tiny_dataset`.

    Built here, not at import, so that collecting the suite (and every test that does not use
    the tiny dataset) does not import the dataset pipeline or depend on its settings."""
    return _tiny_data_config()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, tiny_data_config):
    """A generated dataset on tiny settings: 4 train scenes (2 shards), 2 val scenes, and the
    stats of the train run. Generated once per run and shared by the xdist workers (tests only
    read it; those that write copy it)."""
    from policy.data.generate import generate

    with _held_by_one_worker(tmp_path_factory, "tiny_dataset") as folder:
        root, stats_file = folder / "zg", folder / "train_stats.json"
        if not stats_file.is_file():
            # two processes: the other xdist worker often waits for this dataset meanwhile
            stats = generate(root, 4, "train", tiny_data_config, workers=2, backend="local", progress=False)
            generate(root, 2, "val", tiny_data_config, workers=2, backend="local", progress=False)
            stats_file.write_text(json.dumps(stats))
        return root, json.loads(stats_file.read_text())


def _sample_box_surface(lo, hi, n=6000, seed=0):
    """(n, 3) points uniformly on the surface of the axis-aligned box [lo, hi] [m]."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    face = rng.choice(3, n, p=areas / areas.sum())
    pts = lo + rng.uniform(size=(n, 3)) * size
    side = rng.integers(0, 2, n)
    pts[np.arange(n), face] = np.where(side == 1, hi[face], lo[face])
    return pts


@pytest.fixture(scope="session")
def sample_box_surface():
    """``sample(lo, hi, n=6000, seed=0)``: (n, 3) points uniformly on the surface of the
    axis-aligned box [lo, hi] [m] (contact refinement and the ZeroGrasp stub network)."""
    return _sample_box_surface


@pytest.fixture()
def argument_spy(monkeypatch):
    """``spy(module, name, position=0) -> list``: wraps ``module.name`` so that every call
    appends a copy of its positional argument ``position`` (e.g. the depth map a policy stage
    is given) to the returned list."""

    def install(module, name, position=0):
        seen, original = [], getattr(module, name)

        def spy(*args, **kwargs):
            seen.append(np.array(args[position]))
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, spy)
        return seen

    return install
