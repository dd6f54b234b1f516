"""Statistics that say whether a difference between policies is real (numpy / scipy only).

Grasp outcomes are not independent draws: the objects of one scene share the clutter, the
camera view and the policy's earlier attempts. The bootstrap functions therefore resample
*clusters* (scenes, or rounds), never single objects, and a rate is always a ratio of sums
over the resampled clusters (objects picked / objects), so a scene with more objects weighs
more, exactly as in the point estimate. The exact McNemar test works on paired per-object
outcomes and ignores the clustering; read the two together.

Inputs, for ``C`` clusters:

* ``values_per_cluster``: a sequence of ``C`` per-cluster sequences of per-object values
  (ragged, e.g. ``[[1, 0, 1], [0, 1, 1, 1]]``; booleans count as 0 / 1); or, with
  ``counts_per_cluster`` given, a ``(C,)`` array of per-cluster sums (e.g. successes per scene)
  and ``counts_per_cluster`` the ``(C,)`` array of per-cluster denominators (objects per scene,
  all > 0).

Everything is deterministic given ``seed`` (``numpy.random.default_rng``): the same inputs and
seed give the same resamples, and two calls with the same seed and the same number of clusters
draw the same cluster indices (common random numbers, so the CIs of policies on the same
scenes resample the same scenes).

With fewer than 2 clusters there is no between-cluster variation to resample: CIs and
bootstrap p-values are ``nan`` (the percentile bootstrap is also too narrow with few clusters,
by about ``sqrt((C - 1) / C)``; read CIs over fewer than ~10 scenes with care).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "BootstrapCI",
    "McNemarResult",
    "PairedBootstrap",
    "bootstrap_ci",
    "mcnemar",
    "paired_bootstrap",
    "paired_ratio_bootstrap",
]

#: Elements of one chunk of resampled cluster indices (memory bound of the bootstrap).
_CHUNK_ELEMENTS = 1 << 20


@dataclass(frozen=True)
class BootstrapCI:
    """A percentile bootstrap confidence interval of a rate (ratio of sums over clusters).

    Attributes:
        estimate: The rate on all clusters: sum(values) / sum(counts).
        low, high: The ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` percentiles of the
            resampled rates (``nan`` with fewer than 2 clusters).
        confidence: E.g. 0.95.
        resamples: Bootstrap resamples.
        clusters: Number of clusters C.
        count: Total denominator (e.g. objects).
    """

    estimate: float
    low: float
    high: float
    confidence: float
    resamples: int
    clusters: int
    count: float

    def to_dict(self) -> dict:
        """JSON-safe dict (``nan`` becomes ``None``)."""
        return _json_safe(asdict(self))


@dataclass(frozen=True)
class PairedBootstrap:
    """The difference ``rate_a - rate_b`` of two policies on the same clusters.

    Attributes:
        estimate: rate_a - rate_b on all clusters (both ratios of sums over the same objects).
        low, high: Percentile bootstrap CI of the difference (clusters resampled once for both
            policies, so the pairing is kept; ``nan`` with fewer than 2 clusters).
        p_value: Two-sided bootstrap p-value of "no difference" (see :func:`paired_bootstrap`;
            ``nan`` with fewer than 2 clusters).
        confidence, resamples, clusters, count: As in :class:`BootstrapCI`.
    """

    estimate: float
    low: float
    high: float
    p_value: float
    confidence: float
    resamples: int
    clusters: int
    count: float

    def to_dict(self) -> dict:
        """JSON-safe dict (``nan`` becomes ``None``)."""
        return _json_safe(asdict(self))


@dataclass(frozen=True)
class McNemarResult:
    """Exact (binomial) two-sided McNemar test of paired binary outcomes.

    Attributes:
        n: Pairs (objects seen by both policies).
        b01: Pairs where a failed and b succeeded.
        b10: Pairs where a succeeded and b failed.
        p_value: ``binomtest(b10, b01 + b10, 0.5)`` two-sided p-value; 1 when ``b01 + b10 == 0``.
    """

    n: int
    b01: int
    b10: int
    p_value: float

    def to_dict(self) -> dict:
        """JSON-safe dict."""
        return asdict(self)


def _json_safe(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def _sums_counts(values_per_cluster, counts_per_cluster) -> tuple[np.ndarray, np.ndarray]:
    """``(sums, counts)``, both float ``(C,)``, from either input form (see the module doc)."""
    if counts_per_cluster is None:
        clusters = [np.atleast_1d(np.asarray(v, dtype=float)).ravel() for v in values_per_cluster]
        sums = np.array([c.sum() for c in clusters], dtype=float)
        counts = np.array([c.size for c in clusters], dtype=float)
    else:
        sums = np.asarray(values_per_cluster, dtype=float).ravel()
        counts = np.asarray(counts_per_cluster, dtype=float).ravel()
        if sums.shape != counts.shape:
            raise ValueError(f"{sums.size} cluster sums but {counts.size} cluster counts")
    if sums.size == 0:
        raise ValueError("no clusters")
    if np.any(counts <= 0):
        raise ValueError("every cluster needs a positive count (at least one object)")
    return sums, counts


def _check(confidence: float, resamples: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if int(resamples) < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples}")


def _resampled_ratios(numerators: np.ndarray, counts: np.ndarray, resamples: int, seed: int) -> np.ndarray:
    """``(resamples,)`` ratios ``sum(numerators[idx]) / sum(counts[idx])`` over clusters drawn
    with replacement (``idx``: ``C`` uniform draws from ``C`` clusters per resample)."""
    rng = np.random.default_rng(seed)
    c = numerators.size
    rows = max(1, _CHUNK_ELEMENTS // c)
    out = np.empty(resamples, dtype=float)
    for start in range(0, resamples, rows):
        stop = min(resamples, start + rows)
        idx = rng.integers(0, c, size=(stop - start, c))
        out[start:stop] = numerators[idx].sum(axis=1) / counts[idx].sum(axis=1)
    return out


def _percentiles(stats: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = 1.0 - confidence
    low, high = np.percentile(stats, [100.0 * alpha / 2, 100.0 * (1.0 - alpha / 2)])
    return float(low), float(high)


def _interval_and_p(diffs: np.ndarray, confidence: float) -> tuple[float, float, float]:
    """Percentile CI and two-sided bootstrap p-value of "no difference" from resampled
    differences ``d*`` (see :func:`paired_bootstrap`)."""
    low, high = _percentiles(diffs, confidence)
    # Identical per-cluster differences can give d* = +-1e-17 instead of 0: round them.
    diffs = np.where(np.abs(diffs) < 1e-12, 0.0, diffs)
    below, above = int(np.count_nonzero(diffs <= 0)), int(np.count_nonzero(diffs >= 0))
    return low, high, min(1.0, 2.0 * (min(below, above) + 1) / (diffs.size + 1))


def bootstrap_ci(
    values_per_cluster,
    counts_per_cluster=None,
    *,
    confidence: float = 0.95,
    resamples: int = 10000,
    seed: int = 0,
) -> BootstrapCI:
    """Percentile bootstrap CI of a rate, resampling clusters (scenes or rounds).

    The rate is the ratio of sums ``sum(values) / sum(counts)`` (e.g. success rate = objects
    picked / objects over the resampled scenes), not the mean of per-cluster rates.

    Args:
        values_per_cluster: ``C`` per-cluster sequences of per-object values, or ``(C,)``
            per-cluster sums when ``counts_per_cluster`` is given.
        counts_per_cluster: ``(C,)`` per-cluster denominators (> 0), or None.
        confidence: Two-sided coverage, in (0, 1).
        resamples: Bootstrap resamples R.
        seed: Seed of ``numpy.random.default_rng``.

    Returns:
        :class:`BootstrapCI` (low / high ``nan`` with fewer than 2 clusters).
    """
    _check(confidence, resamples)
    sums, counts = _sums_counts(values_per_cluster, counts_per_cluster)
    estimate = float(sums.sum() / counts.sum())
    low = high = math.nan
    if sums.size >= 2:
        low, high = _percentiles(_resampled_ratios(sums, counts, int(resamples), seed), confidence)
    return BootstrapCI(estimate, low, high, float(confidence), int(resamples), int(sums.size), float(counts.sum()))


def paired_bootstrap(
    a_per_cluster,
    b_per_cluster,
    counts_per_cluster=None,
    *,
    confidence: float = 0.95,
    resamples: int = 10000,
    seed: int = 0,
) -> PairedBootstrap:
    """Difference of two policies' rates on the same clusters: estimate, CI and p-value.

    Each resample draws ``C`` clusters with replacement, once for both policies, and computes
    ``d* = (sum(a[idx]) - sum(b[idx])) / sum(counts[idx])``: the bootstrap of the per-cluster
    paired difference ``a_c - b_c``, as a ratio of sums. The CI is the percentile interval of
    ``d*``. The two-sided p-value of "no difference" is the percentile-inversion one,

        ``p = min(1, 2 * min(#(d* <= 0) + 1, #(d* >= 0) + 1) / (R + 1))``,

    i.e. twice the bootstrap probability of the smaller side of 0 (the ``+ 1`` keeps p above
    0 with finite R; the smallest reportable p is ``2 / (R + 1)``). It agrees with the CI:
    p < 1 - confidence about when the CI excludes 0. Identical outcomes give ``d* = 0`` in every
    resample, so p = 1 and the CI is [0, 0].

    Args:
        a_per_cluster, b_per_cluster: Policy a's and b's outcomes on the same clusters, in the
            same order: ``C`` per-cluster sequences of per-object values (the same lengths for
            a and b: the same objects), or ``(C,)`` sums with ``counts_per_cluster``.
        counts_per_cluster: ``(C,)`` per-cluster denominators (> 0), or None.
        confidence, resamples, seed: As in :func:`bootstrap_ci`.

    Returns:
        :class:`PairedBootstrap` (low / high / p_value ``nan`` with fewer than 2 clusters).

    Raises:
        ValueError: The two policies' clusters do not match in number or size.
    """
    _check(confidence, resamples)
    sums_a, counts_a = _sums_counts(a_per_cluster, counts_per_cluster)
    sums_b, counts_b = _sums_counts(b_per_cluster, counts_per_cluster)
    if counts_a.shape != counts_b.shape or not np.array_equal(counts_a, counts_b):
        raise ValueError("a and b must have the same clusters with the same number of objects each")
    diffs, counts = sums_a - sums_b, counts_a
    estimate = float(diffs.sum() / counts.sum())
    low = high = p = math.nan
    r = int(resamples)
    if diffs.size >= 2:
        low, high, p = _interval_and_p(_resampled_ratios(diffs, counts, r, seed), confidence)
    return PairedBootstrap(estimate, low, high, p, float(confidence), r, int(diffs.size), float(counts.sum()))


def paired_ratio_bootstrap(
    a_sums,
    a_counts,
    b_sums,
    b_counts,
    *,
    confidence: float = 0.95,
    resamples: int = 10000,
    seed: int = 0,
) -> PairedBootstrap:
    """Difference of two pooled rates with *different* denominators on the same clusters.

    For rates whose denominators depend on the policy, such as the grasp success rate
    (successes / grasps: each policy makes its own number of grasps in a round). Each resample
    draws ``C`` clusters with replacement, once for both policies, and computes
    ``d* = sum(a_sums[idx]) / sum(a_counts[idx]) - sum(b_sums[idx]) / sum(b_counts[idx])``;
    CI and p-value as :func:`paired_bootstrap` (resamples where a policy has no count at all
    are dropped). A cluster may have a zero count for one policy (a round without a grasp).

    Args:
        a_sums, a_counts: ``(C,)`` policy a's numerators and denominators per cluster.
        b_sums, b_counts: The same for policy b, on the same clusters in the same order.
        confidence, resamples, seed: As in :func:`bootstrap_ci`.

    Returns:
        :class:`PairedBootstrap` (``count``: policy a's total denominator).

    Raises:
        ValueError: Mismatched shapes, negative counts, or a policy with no count at all.
    """
    _check(confidence, resamples)
    arrays = [np.asarray(v, dtype=float).ravel() for v in (a_sums, a_counts, b_sums, b_counts)]
    if len({a.size for a in arrays}) != 1 or arrays[0].size == 0:
        raise ValueError("a and b need the same, non-zero number of clusters")
    sa, ca, sb, cb = arrays
    if np.any(ca < 0) or np.any(cb < 0) or ca.sum() <= 0 or cb.sum() <= 0:
        raise ValueError("counts must be >= 0 with a positive total for each policy")
    estimate = float(sa.sum() / ca.sum() - sb.sum() / cb.sum())
    low = high = p = math.nan
    r = int(resamples)
    if sa.size >= 2:
        with np.errstate(invalid="ignore", divide="ignore"):
            stats = _resampled_ratios(sa, ca, r, seed) - _resampled_ratios(sb, cb, r, seed)
        stats = stats[np.isfinite(stats)]
        if stats.size:
            low, high, p = _interval_and_p(stats, confidence)
    return PairedBootstrap(estimate, low, high, p, float(confidence), r, int(sa.size), float(ca.sum()))


def mcnemar(a_success: Sequence[bool], b_success: Sequence[bool]) -> McNemarResult:
    """Exact two-sided McNemar test on paired per-object outcomes.

    Args:
        a_success, b_success: ``(N,)`` outcomes of policies a and b on the same N objects, in
            the same order (truthy = success).

    Returns:
        :class:`McNemarResult`: ``b01`` (a failed, b succeeded), ``b10`` (a succeeded, b
        failed) and the exact binomial p-value of ``b10`` successes in ``b01 + b10`` trials
        with probability 1/2 (``scipy.stats.binomtest``, two-sided); p = 1 when there is no
        discordant pair. E.g. b01 = 0, b10 = 6 gives p = 2 * 0.5**6 = 0.03125.

    Raises:
        ValueError: Different lengths.
    """
    from scipy.stats import binomtest

    a = np.asarray(a_success, dtype=bool).ravel()
    b = np.asarray(b_success, dtype=bool).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need the same length, got {a.size} and {b.size}")
    b01 = int(np.count_nonzero(~a & b))
    b10 = int(np.count_nonzero(a & ~b))
    p = 1.0 if b01 + b10 == 0 else float(min(1.0, binomtest(b10, b01 + b10, 0.5, alternative="two-sided").pvalue))
    return McNemarResult(int(a.size), b01, b10, p)
