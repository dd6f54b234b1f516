"""Reconstruction metrics against hand computations on small point sets."""

import numpy as np
import pytest

from policy.metrics import chamfer_distance_mm, f1_score, normal_consistency, reconstruction_metrics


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
