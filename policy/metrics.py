"""Reconstruction metrics, exactly as in the ZeroGrasp appendix, and ranking metrics (pure
numpy functions).

* Chamfer distance: ``CD = 1/(2|P|) sum_p min_g ||p - g|| + 1/(2|G|) sum_g min_p ||g - p||``,
  reported in millimetres.
* F1 at ``eta`` (1 cm): precision = fraction of predicted points within eta of the ground
  truth (strictly closer), recall = fraction of ground-truth points within eta of the
  prediction, ``F1 = 2 P R / (P + R)``, reported x100.
* Normal consistency (ConvONet's symmetrised form): ``NC = 1/(2|P|) sum_p n_p . n*_g +
  1/(2|G|) sum_g n_g . n*_p`` with ``n*`` the normal of the closest point of the other set,
  reported x100.
* ROC AUC (:func:`roc_auc`): the Mann-Whitney U over (positives x negatives), ties 1/2; split
  into the ranking of groups and the ranking within groups by :func:`grouped_auc` (is a
  score telling objects apart, or points of one object?).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["ReconstructionMetrics", "chamfer_distance_mm", "f1_score", "grouped_auc", "normal_consistency",
           "reconstruction_metrics", "roc_auc"]


def _check(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), found {p.shape}")
    if len(p) == 0:
        raise ValueError(f"{name}: empty point set")
    return p


def _nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances and indices of the nearest point of ``b`` for every point of ``a``."""
    return cKDTree(b).query(a, k=1)


def chamfer_distance_mm(pred_m: np.ndarray, gt_m: np.ndarray) -> float:
    """Bidirectional Chamfer distance of (N, 3) and (M, 3) point sets in metres, returned in mm."""
    p, g = _check(pred_m, "pred"), _check(gt_m, "gt")
    d_pg, _ = _nearest(p, g)
    d_gp, _ = _nearest(g, p)
    return float(1000.0 * (0.5 * d_pg.mean() + 0.5 * d_gp.mean()))


def f1_score(pred_m: np.ndarray, gt_m: np.ndarray, threshold_m: float = 0.01) -> float:
    """F1 x100 at ``threshold_m`` (1 cm in the paper)."""
    p, g = _check(pred_m, "pred"), _check(gt_m, "gt")
    precision = float(np.mean(_nearest(p, g)[0] < threshold_m))
    recall = float(np.mean(_nearest(g, p)[0] < threshold_m))
    if precision + recall == 0:
        return 0.0
    return 100.0 * 2.0 * precision * recall / (precision + recall)


def normal_consistency(pred_m: np.ndarray, pred_normals: np.ndarray, gt_m: np.ndarray, gt_normals: np.ndarray) -> float:
    """Symmetrised normal consistency x100 (signed dot products of unit normals)."""
    p, g = _check(pred_m, "pred"), _check(gt_m, "gt")
    np_, ng = np.asarray(pred_normals, float), np.asarray(gt_normals, float)
    if np_.shape != p.shape or ng.shape != g.shape:
        raise ValueError(f"normals: expected shapes {p.shape} and {g.shape}, found {np_.shape} and {ng.shape}")
    np_ = np_ / np.maximum(np.linalg.norm(np_, axis=1, keepdims=True), 1e-12)
    ng = ng / np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-12)
    _, i_pg = _nearest(p, g)
    _, i_gp = _nearest(g, p)
    nc = 0.5 * np.mean(np.sum(np_ * ng[i_pg], axis=1)) + 0.5 * np.mean(np.sum(ng * np_[i_gp], axis=1))
    return float(100.0 * nc)


@dataclass(frozen=True)
class ReconstructionMetrics:
    """CD [mm], F1@1cm [x100], NC [x100] of one reconstruction."""

    chamfer_mm: float
    f1: float
    normal_consistency: float


def reconstruction_metrics(pred_m, pred_normals, gt_m, gt_normals, threshold_m: float = 0.01) -> ReconstructionMetrics:
    """All three metrics of one object."""
    return ReconstructionMetrics(
        chamfer_distance_mm(pred_m, gt_m),
        f1_score(pred_m, gt_m, threshold_m),
        normal_consistency(pred_m, pred_normals, gt_m, gt_normals),
    )


def roc_auc(scores, positive) -> float:
    """ROC AUC of ``scores`` (N,) for the boolean labels ``positive`` (N,): ``U / (n1 n0)`` of
    the Mann-Whitney U (ties count 1/2); NaN without both classes."""
    from scipy.stats import mannwhitneyu

    scores, positive = np.asarray(scores, dtype=np.float64), np.asarray(positive, dtype=bool)
    if scores.shape != positive.shape or scores.ndim != 1:
        raise ValueError(f"scores and positive: expected equal shapes (N,), found {scores.shape} and {positive.shape}")
    n1, n0 = int(positive.sum()), int((~positive).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    return float(mannwhitneyu(scores[positive], scores[~positive], alternative="two-sided").statistic) / (n1 * n0)


def grouped_auc(scores, positive, groups) -> dict:
    """How a score ranks, over all items and split by group (e.g. the object of each voxel).

    Args:
        scores: (N,) float scores.
        positive: (N,) bool labels.
        groups: (N,) group ids (any hashable numpy dtype).

    Returns:
        ``auc`` (all items), ``between`` (the AUC of each item's group-mean score: does the
        score tell the better groups from the worse?), ``within`` (the mean AUC inside the
        groups that have both classes: does it rank the items of one group?), ``groups_with_both``
        and ``score_std`` (a head that predicts one value everywhere has ~0). NaN where undefined.
    """
    scores, positive, groups = np.asarray(scores, dtype=np.float64), np.asarray(positive, dtype=bool), np.asarray(groups)
    if not scores.shape == positive.shape == groups.shape:
        raise ValueError(f"scores, positive, groups: expected equal shapes (N,), found {scores.shape}, "
                         f"{positive.shape}, {groups.shape}")
    _, inverse = np.unique(groups, return_inverse=True)
    means = np.bincount(inverse, weights=scores) / np.maximum(np.bincount(inverse), 1)
    within = [roc_auc(scores[inverse == g], positive[inverse == g]) for g in range(len(means))]
    within = [a for a in within if np.isfinite(a)]
    return {
        "auc": roc_auc(scores, positive),
        "between": roc_auc(means[inverse], positive),
        "within": float(np.mean(within)) if within else float("nan"),
        "groups_with_both": len(within),
        "score_std": float(scores.std()) if len(scores) else float("nan"),
    }
