"""Reconstruction metrics against hand computations on small point sets."""

import numpy as np
import pytest

from policy.metrics import chamfer_distance_mm, f1_score, grouped_auc, normal_consistency, reconstruction_metrics, roc_auc


def test_chamfer_by_hand():
    gt = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pred = np.array([[0.0, 0, 0.003]])  # 3 mm above the first gt point
    # pred->gt: 3 mm; gt->pred: (3 mm + sqrt(1 + 0.003^2) m) / 2
    expected = 0.5 * 3.0 + 0.5 * (3.0 + 1000.0 * np.hypot(1.0, 0.003)) / 2
    assert chamfer_distance_mm(pred, gt) == pytest.approx(expected, rel=1e-9)
    assert chamfer_distance_mm(gt, gt) == 0.0


def test_f1_by_hand():
    gt = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    pred = np.array([[0.0, 0, 0.005], [0.1, 0, 0.02]])  # one within 1 cm, one not
    precision, recall = 1 / 2, 1 / 4  # gt point 0 is the only one within 1 cm of pred
    assert f1_score(pred, gt) == pytest.approx(100 * 2 * precision * recall / (precision + recall))
    assert f1_score(gt, gt) == pytest.approx(100.0)
    assert f1_score(pred + 1.0, gt) == 0.0


def test_normal_consistency_by_hand():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    gt_n = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    pred_n = np.array([[0.0, 0, 1], [0.0, 1, 0]])  # second normal orthogonal
    assert normal_consistency(pts, pred_n, pts, gt_n) == pytest.approx(100 * (0.5 * 0.5 + 0.5 * 0.5))
    assert normal_consistency(pts, -gt_n, pts, gt_n) == pytest.approx(-100.0)


def test_bad_shapes_and_empty_sets_raise():
    with pytest.raises(ValueError, match="N, 3"):
        chamfer_distance_mm(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="empty"):
        f1_score(np.zeros((0, 3)), np.zeros((3, 3)))
    m = reconstruction_metrics(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros((1, 3)), np.array([[0, 0, 1.0]]))
    assert (m.chamfer_mm, m.f1, m.normal_consistency) == (0.0, 100.0, 100.0)


def test_roc_auc_by_hand():
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == pytest.approx(0.75)  # 3 of 4 pairs
    assert roc_auc([1.0, 1.0], [True, False]) == 0.5  # a tie counts 1/2
    assert np.isnan(roc_auc([0.2, 0.3], [True, True]))
    with pytest.raises(ValueError, match="equal shapes"):
        roc_auc([0.1, 0.2], [True])


def test_grouped_auc_separates_ranking_objects_from_ranking_points():
    groups = np.repeat([0, 1], 4)
    positive = np.array([1, 1, 1, 0, 1, 0, 0, 0], bool)  # object 0 is the better one
    per_object = np.repeat([0.9, 0.1], 4)  # knows the objects, not the points
    r = grouped_auc(per_object, positive, groups)
    assert r["between"] == pytest.approx(r["auc"]) == pytest.approx(0.75)  # 12 of 16 pairs
    assert r["within"] == pytest.approx(0.5) and r["groups_with_both"] == 2
    per_point = np.array([0.6, 0.7, 0.8, 0.1, 0.9, 0.2, 0.3, 0.4])  # ranks inside each object
    r = grouped_auc(per_point, positive, groups)
    assert r["within"] == pytest.approx(1.0)
    assert grouped_auc(np.full(8, 0.3), positive, groups)["score_std"] == 0.0
