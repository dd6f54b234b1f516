"""The comparison statistics on known inputs: exact McNemar, cluster bootstrap CIs of a ratio of
sums, the paired bootstrap difference and its p-value, determinism given the seed."""

import math

import numpy as np
import pytest

from zerograsp_env.evaluation.statistics import bootstrap_ci, mcnemar, paired_bootstrap

R = 2000  # resamples: enough for the checks, fast


def test_mcnemar_exact_binomial_on_the_discordant_pairs():
    a, b = [True] * 6 + [True, False], [False] * 6 + [True, False]  # 6 wins of a, 2 ties
    result = mcnemar(a, b)
    assert (result.n, result.b01, result.b10) == (8, 0, 6)
    assert result.p_value == pytest.approx(2 * 0.5**6) and result.p_value == pytest.approx(0.03125)
    swapped = mcnemar(b, a)
    assert (swapped.b01, swapped.b10, swapped.p_value) == (6, 0, result.p_value)  # two-sided: symmetric
    assert mcnemar([1, 0, 1, 0], [0, 1, 0, 1]).p_value == 1.0  # 2 against 2
    assert mcnemar([1, 1, 1, 1, 0], [0, 0, 0, 0, 1]).p_value == pytest.approx(12 / 32)  # P(k <= 1 or k >= 4 | 5)
    assert mcnemar([], []).p_value == 1.0
    assert mcnemar([1, 1, 0], [1, 1, 0]).to_dict() == {"n": 3, "b01": 0, "b10": 0, "p_value": 1.0}  # no discordant pair
    with pytest.raises(ValueError, match="same length"):
        mcnemar([1, 0], [1])


def test_identical_policies_give_p_1_and_a_ci_containing_0():
    rng = np.random.default_rng(3)
    clusters = [list(rng.random(int(rng.integers(3, 5))) < 0.6) for _ in range(15)]
    diff = paired_bootstrap(clusters, clusters, resamples=R)
    assert diff.estimate == 0.0 and diff.p_value == 1.0
    assert diff.low <= 0.0 <= diff.high
    flat = [v for c in clusters for v in c]
    assert mcnemar(flat, flat).p_value == 1.0


def test_a_consistent_difference_is_significant_and_its_ci_excludes_0():
    a = [[1, 1, 1]] * 12 + [[1, 0, 1]] * 8
    b = [[0, 1, 0]] * 12 + [[0, 0, 1]] * 8
    diff = paired_bootstrap(a, b, resamples=R)
    assert diff.estimate == pytest.approx((12 * 2 + 8 * 1) / 60)
    assert 0.0 < diff.low <= diff.estimate <= diff.high
    assert diff.p_value == pytest.approx(2 / (R + 1))  # no resample on the other side of 0
    assert diff.clusters == 20 and diff.count == 60
    reverse = paired_bootstrap(b, a, resamples=R)
    assert (reverse.estimate, reverse.low, reverse.high, reverse.p_value) == pytest.approx(
        (-diff.estimate, -diff.high, -diff.low, diff.p_value))


def test_bootstrap_ci_of_a_constant_is_a_point():
    full = bootstrap_ci([[1] * 3, [1] * 4, [1], [1, 1]], resamples=R)
    assert full.estimate == full.low == full.high == 1.0
    half = bootstrap_ci([[1, 0], [1, 1, 0, 0], [0, 1, 1, 0, 1, 0]], resamples=R)  # 50 % in every scene
    assert half.estimate == half.low == half.high == 0.5


def test_ci_narrows_with_more_clusters():
    pattern = [[1, 0, 1], [0, 0], [1, 1, 1, 0], [0, 1, 0]]
    widths = []
    for k in (1, 4, 16):
        ci = bootstrap_ci(pattern * k, resamples=R)
        assert ci.low <= ci.estimate <= ci.high and ci.clusters == 4 * k
        widths.append(ci.high - ci.low)
    assert widths[0] > widths[1] > widths[2] > 0
    d_small = paired_bootstrap(pattern * 2, [[0] * len(c) for c in pattern * 2], resamples=R)
    d_large = paired_bootstrap(pattern * 16, [[0] * len(c) for c in pattern * 16], resamples=R)
    assert d_large.high - d_large.low < d_small.high - d_small.low


def test_same_seed_same_result():
    clusters = [[1, 0, 1], [0, 0], [1, 1, 1, 0], [0, 1, 0], [1], [0, 1]]
    other = [[0, 0, 1], [1, 0], [1, 0, 1, 0], [0, 1, 1], [1], [0, 0]]
    assert bootstrap_ci(clusters, resamples=R, seed=7) == bootstrap_ci(clusters, resamples=R, seed=7)
    first = paired_bootstrap(clusters, other, resamples=R, seed=7)
    assert paired_bootstrap(clusters, other, resamples=R, seed=7) == first
    seeds = {(c.low, c.high) for c in (bootstrap_ci(clusters, resamples=200, seed=s) for s in range(6))}
    assert len(seeds) > 1  # the seed is used


def test_rate_is_a_ratio_of_sums_so_a_scene_with_more_objects_weighs_more():
    ci = bootstrap_ci([[1] * 9, [0]], resamples=R)
    assert ci.estimate == pytest.approx(0.9)  # 9 / 10, not the mean of the scene rates (0.5)
    assert ci.count == 10 and ci.clusters == 2
    # Resampled rates are ratios of sums too: {both big, mixed, both small} = {1, 0.9, 0}.
    assert (ci.low, ci.high) == (0.0, 1.0)
    # The sums-and-counts form is the same computation (same seed: same resamples).
    assert bootstrap_ci([9, 0], [9, 1], resamples=R) == ci
    diff = paired_bootstrap([[1] * 9, [0]], [[0] * 9, [1]], resamples=R)
    assert diff.estimate == pytest.approx(0.8)  # (9 - 1) / 10


def test_fewer_than_two_clusters_have_no_interval_and_bad_inputs_raise():
    one = bootstrap_ci([[1, 0, 1]], resamples=R)
    assert one.estimate == pytest.approx(2 / 3) and math.isnan(one.low) and math.isnan(one.high)
    assert one.to_dict()["low"] is None
    d = paired_bootstrap([[1, 0]], [[0, 0]], resamples=R)
    assert d.estimate == 0.5 and math.isnan(d.p_value) and d.to_dict()["p_value"] is None
    with pytest.raises(ValueError, match="same clusters"):
        paired_bootstrap([[1, 0], [1]], [[1, 0, 1], [1]])
    with pytest.raises(ValueError, match="positive count"):
        bootstrap_ci([[1], []])
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([[1], [0]], confidence=1.5)
    with pytest.raises(ValueError, match="no clusters"):
        bootstrap_ci([])


def test_confidence_level_orders_the_intervals():
    clusters = [[1, 0, 1], [0, 0], [1, 1, 1, 0], [0, 1, 0], [1], [0, 1]] * 3
    narrow = bootstrap_ci(clusters, confidence=0.5, resamples=R)
    wide = bootstrap_ci(clusters, confidence=0.99, resamples=R)
    assert wide.low <= narrow.low <= narrow.estimate <= narrow.high <= wide.high


def test_paired_ratio_bootstrap_with_different_denominators():
    from zerograsp_env.evaluation.statistics import paired_ratio_bootstrap

    # a: 3 of 4 grasps succeed, b: 2 of 5; a round without a grasp (count 0) is allowed
    a_s, a_c = [1, 2, 0, 0], [1, 2, 1, 0]
    b_s, b_c = [0, 1, 1, 0], [1, 2, 1, 1]
    d = paired_ratio_bootstrap(a_s, a_c, b_s, b_c, resamples=2000, seed=1)
    assert d.estimate == pytest.approx(3 / 4 - 2 / 5)
    assert d.low <= d.estimate <= d.high and 0.0 < d.p_value <= 1.0 and d.clusters == 4 and d.count == 4
    same = paired_ratio_bootstrap(a_s, a_c, a_s, a_c, resamples=500)
    assert same.estimate == 0.0 and same.p_value == 1.0 and same.low == same.high == 0.0
    big = paired_ratio_bootstrap([9] * 30, [10] * 30, [1] * 30, [10] * 30, resamples=500)
    assert big.p_value < 0.01 and big.low == pytest.approx(0.8)
    with pytest.raises(ValueError):
        paired_ratio_bootstrap([1], [1], [1, 2], [1, 2])
    with pytest.raises(ValueError):
        paired_ratio_bootstrap([0, 0], [0, 0], [1, 1], [1, 1])
