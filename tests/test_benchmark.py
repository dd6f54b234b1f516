"""The benchmark script runs and reports every figure (the figures themselves are not asserted)."""

from zerograsp_env.evaluation.benchmark import run_benchmark

KEYS = {
    "render_rgb_fps", "render_depth_fps", "render_segmentation_fps", "physics_steps_per_s",
    "ik_solve_ms", "joint_trajectory_ms", "cartesian_line_10cm_ms", "attempt_wall_s", "network_inference_s",
    "policy_zerograsp_s", "policy_zerograsp_depth_masks_s",
}


def test_benchmark_reports_all_figures():
    res = run_benchmark(repeats=2, attempts=1)
    assert KEYS <= set(res)
    assert res["attempts_measured"] == 1
    assert all(res[k] is not None and res[k] > 0 for k in KEYS)
    assert {"network_s", "collision_s", "ik_s"} <= set(res["policy_zerograsp_stages_s"])
