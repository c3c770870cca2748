"""Confidence intervals keep to each metric's range (tables.RANGES, row_ranges): the basic
interval where it lies within the range, else reflected on a scale where the range is unbounded
(the plain basic interval clipped where the estimate or a quantile is on a bound); counts' ends
integers; unbounded metrics, and intervals within the range, keep the basic interval exactly."""

from __future__ import annotations

import numpy as np
import pytest
from kinematic_scenes import hand_poses, reaches, still

from handgraph.estimators.kinematics import RANGES, UNITS, KinematicsConfig, kinematics, motion
from handgraph.estimators.kinematics.tables import metric_draws, row_ranges
from handgraph.estimators.kinematics.uncertainty import (
    Range, basic_interval, confidence_intervals, draw_quantiles, ranged_interval, transformed_interval,
)  # fmt: skip

SHARE, NON_NEGATIVE, CORRELATION, COUNT = Range(0.0, 1.0), Range(0.0), Range(-1.0, 1.0), Range(0.0, integer=True)


def _measured(wrists: np.ndarray, sigma: float, noise_seed: int | None = None):
    """Rigid hands along ``wrists`` [T, 3] or [T, H, 3] with isotropic covariances of ``sigma`` m,
    and that white noise added where ``noise_seed`` is given."""
    if noise_seed is not None:
        wrists = wrists + np.random.default_rng(noise_seed).normal(0.0, sigma, wrists.shape)
    hands = 1 if wrists.ndim == 2 else wrists.shape[1]
    return hand_poses(wrists, covariance=np.broadcast_to(sigma**2 * np.eye(3), (len(wrists), hands, 21, 3, 3)).copy())


def _within(low: float, high: float, bounds: Range) -> bool:
    return bounds.low <= low <= high <= bounds.high


def _whole(result, metric, point="wrist"):
    return next(r for r in result.rows if r.metric == metric and r.point == point and r.window_start_s == result.rows[0].window_start_s)


def test_every_metric_declares_its_range():
    assert RANGES.keys() == UNITS.keys()
    assert RANGES["ldlj"] == Range() and RANGES["tremor_band_power"] == SHARE and RANGES["speed_correlation"] == CORRELATION
    assert RANGES["movement_count"].integer and RANGES["grip_cycles"].integer and not RANGES["idle_time"].integer


def test_the_tremor_share_of_a_smooth_estimate_whose_draws_add_10_hz_power():
    """The report page's case: a smooth wrist (no 8-12 Hz power) with 3 mm marginal covariances
    whose white draws put power at 10 Hz, far above the estimate's: the basic interval is wholly
    negative, the ranged one lies inside [0, 1]."""
    truth = reaches(3, 30.0)
    poses = _measured(truth, 0.003)
    config = KinematicsConfig(resamples=40)
    found = metric_draws(poses, config)
    key = next(k for k in found.estimate if k[2] == "wrist" and k[3] == 0 and k[4] == "tremor_band_power")
    value, (q_low, q_high) = found.estimate[key], draw_quantiles(found.estimate, found.samples, config.confidence)[key]
    assert 0 <= value < q_low / 10  # the draws' share lies far above the estimate's
    assert basic_interval(value, q_low, q_high)[1] < 0  # the old interval: impossible
    row = _whole(kinematics(poses, config), "tremor_band_power")
    assert row.value == value and 0 < row.ci_low <= row.ci_high < 1
    # g = logit: the reflection of the quantiles about the estimate on that scale
    logit = lambda p: np.log(p / (1 - p))  # noqa: E731
    expected_low = 1 / (1 + np.exp(-(2 * logit(value) - logit(q_high))))
    assert row.ci_low == pytest.approx(expected_low, rel=1e-9)


def test_a_non_negative_metric_near_zero():
    """A nearly still wrist measured with 2 mm covariances: its draws travel far more than it
    does, so the basic interval of path length (and speed) goes below 0; the ranged one does not."""
    path = still(90) + np.random.default_rng(3).normal(0.0, 1e-5, (90, 3))
    poses = _measured(path, 0.002)
    config = KinematicsConfig(resamples=30)
    found = metric_draws(poses, config)
    quantiles = draw_quantiles(found.estimate, found.samples, config.confidence)
    result = kinematics(poses, config)
    for metric in ("path_length", "mean_speed", "peak_speed"):
        key = next(k for k in found.estimate if k[2] == "wrist" and k[3] == 0 and k[4] == metric)
        assert basic_interval(found.estimate[key], *quantiles[key])[0] < 0
        row = _whole(result, metric)
        assert 0 < row.ci_low <= row.ci_high and row.value == found.estimate[key]


def test_a_correlation_near_one_is_reflected_through_atanh():
    value, q_low, q_high = 0.99, 0.95, 0.999
    assert basic_interval(value, q_low, q_high)[1] > 1
    low, high = ranged_interval(value, q_low, q_high, CORRELATION)
    assert -1 < low <= high < 1
    # logit of (r + 1) / 2 is 2 atanh r: the interval is the Fisher-z one
    fisher = lambda q: np.tanh(2 * np.arctanh(value) - np.arctanh(q))  # noqa: E731
    assert (low, high) == pytest.approx((fisher(q_high), fisher(q_low)), rel=1e-12)


def test_an_estimate_on_its_bound_gets_the_plain_interval_clipped():
    # idle time 0 with draws at 0 and above: the basic interval [-0.1, 0] cut at 0
    assert ranged_interval(0.0, 0.0, 0.1, NON_NEGATIVE) == (0.0, 0.0)
    # a quantile on the bound: the plain interval, cut at 0 where it reaches below
    assert ranged_interval(0.2, 0.0, 0.3, NON_NEGATIVE) == pytest.approx((0.1, 0.4))
    assert ranged_interval(0.05, 0.0, 0.3, NON_NEGATIVE) == pytest.approx((0.0, 0.1))
    # a share of 1 whose draws are below it
    assert ranged_interval(1.0, 0.9, 1.0, SHARE) == pytest.approx((1.0, 1.0))
    # a count of 0 whose draws find a movement
    assert ranged_interval(0.0, 0.0, 2.0, COUNT) == (0.0, 0.0)
    # a count of 0 whose draws all find some: the plain interval [-5, -3] lies wholly past 0
    assert ranged_interval(0.0, 3.0, 5.0, COUNT) == (0.0, 0.0)


def test_a_still_hand_is_idle_on_its_bound():
    """Idle the whole time and never moving: the intervals sit on their bounds, not past them."""
    poses = _measured(still(90), 0.0003)
    result = kinematics(poses, KinematicsConfig(resamples=20))
    count = _whole(result, "movement_count")
    assert count.value == 0 and (count.ci_low, count.ci_high) == (0.0, 0.0)
    idle = _whole(result, "idle_time")
    assert idle.ci_low <= idle.value <= idle.ci_high and idle.ci_low >= 0


def test_idle_time_is_at_most_its_windows_duration():
    """A still wrist is idle all its duration D; draws of 3 mm noise move it now and then, so their
    idle time is below D and the basic interval reaches above D. The interval stops at D."""
    poses = _measured(still(90), 0.003)
    config = KinematicsConfig(resamples=30)
    found = metric_draws(poses, config)
    key = next(k for k in found.estimate if k[3] == 0 and k[4] == "idle_time")
    duration = found.estimate[(*key[:4], "duration")]
    assert found.estimate[key] == duration
    assert basic_interval(found.estimate[key], *draw_quantiles(found.estimate, found.samples, config.confidence)[key])[1] > duration
    assert row_ranges(found.estimate, found.spans)[key] == Range(0.0, duration)
    idle = _whole(kinematics(poses, config), "idle_time")
    assert 0 <= idle.ci_low <= idle.ci_high == duration


def test_counts_get_integer_bounds_rounded_outwards():
    assert transformed_interval(3.0, 2.0, 5.0, COUNT) == (1.0, 5.0)  # on the log scale 9 / 5 = 1.8 and 9 / 2 = 4.5
    assert ranged_interval(3.0, 2.5, 4.5, COUNT) == (1.0, 4.0)  # the basic [1.5, 3.5], within the range
    assert ranged_interval(1.0, 1.0, 3.5, COUNT) == (0.0, 1.0)  # the basic [-1.5, 1], past 0: on the log scale [0.29, 1]
    assert ranged_interval(3.0, 3.0, 3.0, COUNT) == (3.0, 3.0)
    truth = reaches(4, 30.0)
    poses = _measured(truth, 0.002, noise_seed=5)
    rows = [r for r in kinematics(poses, KinematicsConfig(resamples=30)).rows if RANGES[r.metric].integer]
    assert {r.metric for r in rows} == {"movement_count", "grip_cycles"}
    for r in rows:
        assert r.ci_low == np.floor(r.ci_low) and r.ci_high == np.ceil(r.ci_high) and 0 <= r.ci_low <= r.ci_high


def test_every_interval_of_a_noisy_recording_is_within_its_metrics_range():
    """Two hands, reaches measured with 3 mm noise and drawn from 3 mm covariances."""
    truth = reaches(3, 30.0)
    wrists = np.stack([truth, truth[::-1] + [0.0, 0.4, 0.0]], axis=1)
    poses = _measured(wrists, 0.003, noise_seed=8)
    result = kinematics(poses, KinematicsConfig(resamples=30))
    intervals = [r for r in result.rows if np.isfinite(r.ci_low)]
    assert len(intervals) > 100 and {r.metric for r in intervals} == set(RANGES)
    durations = {(r.hand, r.window_start_s): r.value for r in result.rows if r.metric == "duration"}
    for r in intervals:
        assert _within(r.ci_low, r.ci_high, RANGES[r.metric]), (r.metric, r.point, r.ci_low, r.ci_high)
        if r.metric == "idle_time":
            assert r.ci_high <= durations[r.hand, r.window_start_s]
        if r.metric == "both_moving_time":
            assert r.ci_high <= r.window_end_s - r.window_start_s


def _old_confidence_intervals(estimate: dict, samples: list[dict], confidence: float) -> dict:
    """The rule before ranges, verbatim: the basic interval on every metric's own scale."""
    q = (1 - confidence) / 2
    intervals = {}
    for key, value in estimate.items():
        drawn = np.array([s.get(key, np.nan) for s in samples], dtype=np.float64)
        drawn = drawn[np.isfinite(drawn)]
        if not np.isfinite(value) or len(drawn) < 2:
            intervals[key] = (float("nan"), float("nan"))
            continue
        low, high = np.quantile(drawn, [q, 1 - q])
        intervals[key] = (float(2 * value - high), float(2 * value - low))
    return intervals


def test_unbounded_metrics_and_intervals_within_range_keep_exactly_the_basic_interval():
    truth = reaches(3, 30.0)
    poses = _measured(truth, 0.001, noise_seed=9)
    config = KinematicsConfig(resamples=30)
    found = metric_draws(poses, config)
    old = _old_confidence_intervals(found.estimate, found.samples, config.confidence)
    ranges = row_ranges(found.estimate, found.spans)
    new = confidence_intervals(found.estimate, found.samples, config.confidence, ranges)
    unbounded = [key for key in found.estimate if not RANGES[key[-1]].bounded]
    assert {key[-1] for key in unbounded} == {"ldlj", "ldlj_movement_mean"}
    for key in unbounded:
        assert new[key] == old[key]
    kept = [key for key in found.estimate if np.isfinite(old[key][0]) and not ranges[key].integer and _within(*old[key], ranges[key])]
    assert len(kept) > 50 and {"path_length", "sparc", "flexion_mean"} <= {key[-1] for key in kept}
    for key in kept:
        assert new[key] == old[key]
    # and the rows kinematics() reports are those
    rows = {(r.point, r.metric): (r.ci_low, r.ci_high) for r in kinematics(poses, config).rows if r.window_start_s == 0.0}
    assert rows["wrist", "ldlj"] == old[next(k for k in unbounded if k[2] == "wrist" and k[3] == 0 and k[4] == "ldlj")]


def test_sparc_is_at_most_minus_one():
    """The range's upper bound: the arc over a unit of normalised frequency is at least 1 long."""
    rng = np.random.default_rng(4)
    config = KinematicsConfig()
    for _ in range(20):
        speed = np.abs(np.cumsum(rng.normal(0.0, 0.05, 60)))
        assert motion.sparc(speed, 1 / 30, config) <= -1.0
