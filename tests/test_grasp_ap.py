"""GraspNet-style grasp AP on hand-made scenes whose result is computed by hand; the command
line's checks."""

import numpy as np
import pytest

import zerograsp_env.evaluation.grasp_ap as grasp_ap_mod
from zerograsp_env.cli import config_from_args
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.evaluation.grasp_ap import (
    GraspAPRunConfig,
    build_parser,
    evaluate_items,
    main,
    markdown_table,
    observation_from_item,
    ranked_rows,
)
from zerograsp_env.evaluation.grasp_ap_metric import (
    APConfig,
    contact_quality,
    evaluate_scene,
    precision_at_k,
    summarize,
)
from zerograsp_env.policies import PolicyOutput
from zerograsp_env.hand import PAD_HALF_LENGTH_M
from zerograsp_env.grasp import Grasp, actions_from_graspnet_array

MUS = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
#: Top-down, closing along world y (gripper z = x × y = world +x).
R_Y = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
#: Top-down, closing along world x.
R_X = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
FRUSTUM_ALPHA_DEG = 26.0  # cos = 0.899: between cos(atan 0.4) = 0.928 and cos(atan 0.6) = 0.857


def _grid(lo, hi, step):
    n = max(1, round((hi - lo) / step))
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n  # cell centres: no duplicated edges


def box_surface(center, half, step=0.002):
    """Points on the 6 faces of an axis-aligned box and their outward normals; the two faces of
    an axis are sampled on the same grid in the same order."""
    c, h = np.asarray(center, float), np.asarray(half, float)
    pts, nrm = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(_grid(-h[u], h[u], step), _grid(-h[v], h[v], step), indexing="ij")
        for sign in (1.0, -1.0):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), sign * h[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p + c)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def frustum_surface(x0, length=0.06, b=0.025, height=0.04, alpha_deg=FRUSTUM_ALPHA_DEG, step=0.0015):
    """A prism along world x on the table whose cross-section (y, z) is a trapezoid: bottom
    half-width b at z = 0, both sides leaning inwards by alpha (outward normals (0, ±cos, sin))."""
    a = np.radians(alpha_deg)
    half_w = lambda z: b - z * np.tan(a)
    gx, gz = np.meshgrid(_grid(-length / 2, length / 2, step), _grid(0.0, height, step), indexing="ij")
    side = np.column_stack([gx.ravel() + x0, half_w(gz.ravel()), gz.ravel()])
    n_side = np.tile([0.0, np.cos(a), np.sin(a)], (len(side), 1))
    mirror = np.array([1.0, -1.0, 1.0])
    pts, nrm = [side, side * mirror], [n_side, n_side * mirror]
    for z, nz in ((height, 1.0), (0.0, -1.0)):
        w = half_w(z)
        gx2, gy2 = np.meshgrid(_grid(-length / 2, length / 2, step), _grid(-w, w, step), indexing="ij")
        pts.append(np.column_stack([gx2.ravel() + x0, gy2.ravel(), np.full(gx2.size, z)]))
        nrm.append(np.tile([0.0, 0.0, nz], (gx2.size, 1)))
    gy3, gz3 = np.meshgrid(_grid(-b, b, step), _grid(0.0, height, step), indexing="ij")
    keep = np.abs(gy3.ravel()) <= half_w(gz3.ravel())
    for sx in (1.0, -1.0):
        p = np.column_stack([np.full(keep.sum(), x0 + sx * length / 2), gy3.ravel()[keep], gz3.ravel()[keep]])
        pts.append(p)
        nrm.append(np.tile([sx, 0.0, 0.0], (len(p), 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def row(tcp, R, width, score, depth=0.02, object_id=-1):
    """GraspNet row of a grasp given by its TCP: t = TCP - (depth - pad half length) x."""
    r = np.zeros(17)
    r[0], r[1], r[2], r[3] = score, width, 0.02, depth
    r[4:13] = np.asarray(R).reshape(-1)
    r[13:16] = np.asarray(tcp, float) - (depth - PAD_HALF_LENGTH_M) * np.asarray(R)[:, 0]
    r[16] = object_id
    return r


@pytest.fixture(scope="module")
def scene():
    """Box A (4 x 4 x 6 cm) at x = 0.4 and the leaning-sided prism B at x = 0.6, on the table."""
    a_pts, a_nrm = box_surface([0.4, 0.0, 0.03], [0.02, 0.02, 0.03])
    b_pts, b_nrm = frustum_surface(0.6)
    return [a_pts, b_pts], [a_nrm, b_nrm]


GOOD = {"tcp": [0.4, 0.0, 0.05], "R": R_Y, "width": 0.06}  # across A's parallel y faces
TILTED = {"tcp": [0.6, 0.0, 0.025], "R": R_Y, "width": 0.06}  # across B's leaning faces: q = cos 26 deg
COLLIDING = {"tcp": [0.4, 0.0, 0.05], "R": R_X, "width": 0.03}  # fingers inside A's x faces
EMPTY = {"tcp": [0.5, 0.0, 0.15], "R": R_Y, "width": 0.06}  # in the air


def test_hand_computed_ap(scene):
    pts, nrm = scene
    rows = np.stack([row(**TILTED, score=0.9), row(**GOOD, score=0.8), row(**COLLIDING, score=0.7),
                     row(**EMPTY, score=0.6, object_id=7)])
    ev = evaluate_scene(rows, pts, nrm)

    assert ev.selected_index.tolist() == [0, 1, 2, 3]
    assert ev.object_index.tolist()[:3] == [1, 0, 0]
    assert ev.collides.tolist() == [False, False, True, False]
    assert ev.empty.tolist() == [False, False, False, True]
    assert ev.quality[0] == pytest.approx(np.cos(np.radians(FRUSTUM_ALPHA_DEG)), abs=1e-9)
    assert ev.quality[1] == pytest.approx(1.0, abs=1e-9)
    assert ev.failure_reasons() == ["ok", "ok", "collision", "empty"]
    expected_success = np.array([[0, 0, 1, 1, 1, 1], [1, 1, 1, 1, 1, 1], [0] * 6, [0] * 6], dtype=bool)
    np.testing.assert_array_equal(ev.success, expected_success)

    # By hand: precision@k = successes among the first k / k, grasps 5..50 missing = failures.
    expected_prec = np.zeros((50, 6))
    for k in range(1, 51):
        for j in range(6):
            expected_prec[k - 1, j] = sum(expected_success[i, j] for i in range(min(k, 4))) / k
    np.testing.assert_allclose(ev.precision_at_k, expected_prec)
    H50 = sum(1.0 / k for k in range(1, 51))
    ap_low = 100 * (H50 - 1) / 50  # mu 0.2, 0.4: 0, 1/2, 1/3, ..., 1/50
    ap_high = 100 * (2 * H50 - 1) / 50  # mu >= 0.6: 1, 1, 2/3, ..., 2/50
    np.testing.assert_allclose(ev.ap_per_mu, [ap_low, ap_low] + [ap_high] * 4)
    assert ev.ap == pytest.approx((2 * ap_low + 4 * ap_high) / 6)
    assert ev.ap_04 == pytest.approx(ap_low)
    assert ev.ap_08 == pytest.approx(ap_high)

    s = summarize([ev, evaluate_scene(np.zeros((0, 17)), pts, nrm)])
    assert s.num_scenes == 2
    assert s.ap == pytest.approx(ev.ap / 2)
    assert s.ap_08 == pytest.approx(ev.ap_08 / 2)
    assert s.precision_at_k.shape == (50, 6)


def test_ranking_uses_scores_not_input_order(scene):
    pts, nrm = scene
    rows = np.stack([row(**EMPTY, score=0.1), row(**GOOD, score=0.9)])
    ev = evaluate_scene(rows, pts, nrm)
    assert ev.selected_index.tolist() == [1, 0]
    assert ev.precision_at_k[0].tolist() == [1.0] * 6


def test_quality_sign_on_parallel_faces(scene):
    pts, nrm = scene
    g = GOOD
    for R in (g["R"], g["R"] @ np.diag([1.0, -1.0, -1.0])):  # either finger on either side
        for mode in ("closing_axis", "contact_points"):
            q, has = contact_quality([g["tcp"]], [R], [g["width"]], pts[0], nrm[0], contact_line=mode)
            assert has[0] and q[0] == pytest.approx(1.0, abs=1e-9), mode
    # inward normals: the contacts face away from the fingers
    q, has = contact_quality([g["tcp"]], [g["R"]], [g["width"]], pts[0], -nrm[0])
    assert has[0] and q[0] == pytest.approx(-1.0, abs=1e-9)
    # a grasp of B with inward-leaning sides: cos(alpha) for either finger assignment
    t = TILTED
    for R in (t["R"], t["R"] @ np.diag([1.0, -1.0, -1.0])):
        q, _ = contact_quality([t["tcp"]], [R], [t["width"]], pts[1], nrm[1])
        assert q[0] == pytest.approx(np.cos(np.radians(FRUSTUM_ALPHA_DEG)), abs=1e-9)


def test_contact_points_line_and_missing_contacts():
    # two contacts 4 cm apart along y, 1 cm apart along the gripper z (world x here)
    tcp = np.array([0.0, 0.0, 0.05])
    p = np.array([[0.004, 0.02, 0.05], [-0.004, -0.02, 0.05]])
    n = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    q, has = contact_quality([tcp], [R_Y], [0.06], p, n, contact_line="contact_points")
    assert has[0] and q[0] == pytest.approx(0.04 / np.hypot(0.04, 0.008))
    q, _ = contact_quality([tcp], [R_Y], [0.06], p, n)  # along the closing axis
    assert q[0] == pytest.approx(1.0)
    # one side only / outside the pad region / nothing: no contacts
    for pts in (p[:1], p + [0.0, 0.0, 0.02], np.zeros((0, 3))):
        q, has = contact_quality([tcp], [R_Y], [0.06], pts, n[: len(pts)])
        assert not has[0] and np.isnan(q[0])


def test_nms_duplicates_dropped_before_top_k(scene):
    pts, nrm = scene
    rng = np.random.default_rng(0)
    dup = [row(np.add(GOOD["tcp"], rng.uniform(-0.005, 0.005, 3)), R_Y, 0.06, 0.99 - 0.001 * i) for i in range(60)]
    rows = np.stack(dup + [row(**TILTED, score=0.1)])
    ev = evaluate_scene(rows, pts, nrm)
    assert ev.num_after_nms == 2
    assert ev.selected_index.tolist() == [0, 60]  # the tilted grasp survives although ranked 61st
    assert ev.success[:, 2].tolist() == [True, True]


def test_at_most_10_per_object_then_top_50():
    # 6 parallel bars along x, 15 cm apart in y; 12 good grasps across each, 4 cm apart (> NMS radius)
    bars = [box_surface([0.32, 0.15 * b, 0.02], [0.25, 0.02, 0.02], step=0.003) for b in range(6)]
    pts, nrm = [p for p, _ in bars], [n for _, n in bars]
    scores = np.random.default_rng(1).permutation(72) / 72.0
    rows, owner = [], []
    for b in range(6):
        for i in range(12):
            rows.append(row([0.1 + 0.04 * i, 0.15 * b, 0.03], R_Y, 0.06, scores[12 * b + i]))
            owner.append(b)
    rows, owner = np.stack(rows), np.array(owner)
    ev = evaluate_scene(rows, pts, nrm)
    assert ev.num_after_nms == 72
    assert len(ev.selected_index) == 50
    np.testing.assert_array_equal(ev.object_index, owner[ev.selected_index])
    assert np.bincount(ev.object_index, minlength=6).max() <= 10
    capped = np.concatenate([np.flatnonzero(owner == b)[np.argsort(-scores[owner == b])][:10] for b in range(6)])
    expected = capped[np.argsort(-scores[capped])][:50]
    assert ev.selected_index.tolist() == expected.tolist()
    assert ev.success.all() and ev.ap == pytest.approx(100.0)
    assert len(evaluate_scene(rows, pts, nrm, APConfig(max_per_object=3)).selected_index) == 18


def test_precision_at_k_pads_missing_grasps_as_failures():
    p = precision_at_k(np.ones((3, 2), dtype=bool), top_k=5)
    np.testing.assert_allclose(p[:, 0], [1, 1, 1, 3 / 4, 3 / 5])


def test_bad_inputs_raise(scene):
    pts, nrm = scene
    good = row(**GOOD, score=1.0)[None]
    with pytest.raises(ValueError, match=r"expected shape \(N, 17\), found \(1, 16\)"):
        evaluate_scene(good[:, :16], pts, nrm)
    with pytest.raises(ValueError, match=r"object_normals\[0\]: expected shape"):
        evaluate_scene(good, pts, [nrm[0][:10], nrm[1]])
    with pytest.raises(ValueError, match="expected 2 arrays"):
        evaluate_scene(good, pts, nrm[:1])
    with pytest.raises(ValueError, match=r"object_points\[1\]: expected shape \(M, 3\)"):
        evaluate_scene(good, [pts[0], pts[1][:, :2]], [nrm[0], nrm[1][:, :2]])
    bad = good.copy()
    bad[0, 4:13] *= 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        evaluate_scene(bad, pts, nrm)
    bad = good.copy()
    bad[0, 13] = np.nan
    with pytest.raises(ValueError, match="finite"):
        evaluate_scene(bad, pts, nrm)
    with pytest.raises(ValueError, match="contact_line"):
        APConfig(contact_line="nope")


class _ActStub:
    name = "stub"

    def __init__(self, candidates, grasp=None):
        self.out = PolicyOutput(grasp=grasp, candidates=candidates)
        self.resets = 0

    def reset(self, seed=None):
        self.resets += 1

    def act(self, obs):
        return self.out


class _RankStub(_ActStub):
    def __init__(self, rows):
        super().__init__([])
        self.rows = rows

    def rank_grasps(self, obs):
        return self.rows


def test_ranked_rows_from_candidates_and_rank_grasps():
    cands = [Grasp(np.array(GOOD["tcp"]), R_Y, 0.06, 0.8), Grasp(np.array(TILTED["tcp"]), R_Y, 0.05, 0.5)]
    rows = ranked_rows(_ActStub(cands), {})
    assert rows.shape == (2, 17)
    np.testing.assert_allclose(rows[:, 0], [0.8, 0.5])
    np.testing.assert_allclose(actions_from_graspnet_array(rows)[:, :3], [GOOD["tcp"], TILTED["tcp"]], atol=1e-6)
    np.testing.assert_allclose(rows[:, 1], [0.06, 0.05])
    assert ranked_rows(_ActStub([], grasp=cands[1]), {}).shape == (1, 17)
    assert ranked_rows(_ActStub([]), {}).shape == (0, 17)
    given = np.stack([row(**GOOD, score=1.0)])
    np.testing.assert_array_equal(ranked_rows(_RankStub(given), {}), given)
    assert ranked_rows(_RankStub(np.zeros((0,))), {}).shape == (0, 17)
    with pytest.raises(ValueError, match=r"expected shape \(N, 17\)"):
        ranked_rows(_RankStub(np.zeros((2, 8))), {})


def test_evaluate_items_camera_frame_ground_truth(scene):
    """The item's camera-frame surfaces are moved to the world with cam_to_world."""
    pts, nrm = scene
    c, s = np.cos(0.7), np.sin(0.7)
    C = np.eye(4)
    C[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    C[:3, 3] = [0.5, -0.4, 0.8]
    Ci = np.linalg.inv(C)
    item = {
        "scene_index": 3,
        "rgb": np.zeros((4, 5, 3), np.uint8), "depth": np.ones((4, 5), np.float32),
        "segmentation": np.zeros((4, 5), np.int32), "intrinsics": np.eye(3), "cam_to_world": C,
        "objects": [{"surface_points": p @ Ci[:3, :3].T + Ci[:3, 3], "surface_normals": n @ Ci[:3, :3].T}
                    for p, n in zip(pts, nrm)],
    }
    obs = observation_from_item(item)
    assert obs["robot_qpos"].shape == (9,) and obs["rgb"].dtype == np.uint8 and obs["depth"].dtype == np.float32
    cands = [Grasp(np.array(TILTED["tcp"]), R_Y, 0.06, 0.9), Grasp(np.array(GOOD["tcp"]), R_Y, 0.06, 0.8)]
    stub = _ActStub(cands)
    res = evaluate_items([item, item], {"stub": stub}, progress=False)
    assert stub.resets == 2
    direct = evaluate_scene(ranked_rows(stub, obs), pts, nrm)
    summary = res["stub"]["summary"]
    assert summary["num_scenes"] == 2 and summary["ap"] == pytest.approx(direct.ap)
    assert res["stub"]["scenes"][0]["scene_index"] == 3
    assert res["stub"]["scenes"][0]["successes_per_mu"]["0.6"] == 2
    table = markdown_table(res)
    assert "| stub |" in table and f"{direct.ap:.2f}" in table


def test_cli_options_build_the_run_config():
    args = build_parser().parse_args(["--data", "/d", "--policies", "geometric,oracle,geometric", "--scenes", "3",
                                      "--clean-depth", "--open-margin", "0.01", "--split", "val"])
    run = config_from_args(GraspAPRunConfig, args)
    assert run == GraspAPRunConfig(data="/d", split="val", policies=("geometric", "oracle"), scenes=3,
                                   clean_depth=True, open_margin=0.01)
    assert build_parser().parse_args(["--data", "/d", "--no-progress"]).quiet


@pytest.mark.parametrize("argv, message", [
    ([], "data"),
    (["--data", "/nonexistent", "--scenes", "0"], "scenes must be"),
    (["--data", "/nonexistent", "--policies", "geometric,nope"], "unknown policy 'nope'"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(grasp_ap_mod, "evaluate_items", lambda *a, **k: pytest.fail("evaluation started"))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]


def test_run_config_validation():
    with pytest.raises(ZeroGraspError, match="policies"):
        GraspAPRunConfig(data="/d", policies=())
