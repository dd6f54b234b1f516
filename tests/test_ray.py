"""The Ray backend gives the local results: dataset generation and clutter removal.

Both tests share one local Ray, started once for this file (its start is the slow part) and shut
down after it, so no idle Ray runs beside the rest of the suite.
"""

import os
import sys
from pathlib import Path

import pytest

from policy.data.generate import generate
from test_clutter_removal import _POLICY, _cfg, _strip_timing, serial_run  # noqa: F401  (serial_run: a fixture)
from test_generate import _assert_same_files, _copy_object_records_but
from zerograsp_env.evaluation import clutter_removal as cr


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray on 2 CPUs. Its workers inherit the environment of the raylet started here:
    the tests folder on their path (for ``module:attr`` test policies) and the headless rendering
    settings of conftest. (No ``runtime_env``: the workers Ray prestarts at ``ray.init`` then
    serve the tasks, instead of new ones started for the runtime environment.)"""
    ray = pytest.importorskip("ray")
    path = os.pathsep.join([str(Path(__file__).resolve().parent), *[p for p in sys.path if p]])
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", path)  # read only by the processes ray.init starts
        ray.init(num_cpus=2, log_to_driver=False, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_ray_backend_gives_the_same_data(tiny_dataset, tmp_path, tiny_data_config, ray_session):
    root, _ = tiny_dataset
    recomputed = _copy_object_records_but(root, tmp_path, tiny_data_config, scenes=2, recompute=1)
    stats = generate(tmp_path, 2, "train", tiny_data_config, workers=2, backend="ray", progress=False)
    assert stats["objects_computed_now"] == 1
    _assert_same_files(root, tmp_path, ["train/shard_00000.npz", *(f"objects/{n}" for n in recomputed)])


def test_ray_gives_the_local_results(serial_run, tmp_path, ray_session):  # noqa: F811
    _, result = serial_run
    records = cr.run_policy(_cfg(tmp_path, workers=2, backend="ray"), _POLICY, progress=False)
    assert _strip_timing(records) == _strip_timing(result["results"][_POLICY]["records"])
