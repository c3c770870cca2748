"""Confidence intervals: from the Poses' covariances where it carries them, else from resampling
the noise its trajectory shows; and that they cover the truth at about their nominal rate."""

from __future__ import annotations

import numpy as np
import pytest
from kinematic_scenes import hand_poses, reaches

from handgraph.estimators.kinematics import KinematicsConfig, kinematics

COVERED = ("path_length", "mean_speed", "grip_aperture_mean")


def _wrist_path(T: int) -> np.ndarray:
    """[T, 3] reaches with a sideways and vertical sway, so that no axis is degenerate."""
    path = reaches(3, 30.0, rest_s=0.3)[:T]
    t = np.arange(len(path)) / 30.0
    return path + 0.03 * np.stack([0 * t, np.sin(1.3 * t), np.cos(0.9 * t)], axis=1)


def _noisy(truth: np.ndarray, sigma: float, seed: int, covariance: bool):
    T = len(truth)
    cov = np.broadcast_to(sigma**2 * np.eye(3), (T, 1, 21, 3, 3)).copy() if covariance else None
    poses = hand_poses(truth, covariance=cov)
    poses.joints[:] += np.random.default_rng(seed).normal(0.0, sigma, poses.joints.shape)
    return poses


def _whole(result, metric, point):
    return next(r for r in result.rows if r.metric == metric and r.point == point and r.hand == "right")


def _coverage(seeds: int, frames: int, resamples: int, covariance: bool) -> dict[str, float]:
    truth_path = _wrist_path(frames)
    truth = kinematics(hand_poses(truth_path), KinematicsConfig(resamples=0))
    hits = {metric: 0 for metric in COVERED}
    for seed in range(seeds):
        result = kinematics(_noisy(truth_path, 0.001, 1000 + seed, covariance), KinematicsConfig(resamples=resamples, seed=seed))
        for metric in COVERED:
            point = "thumb_index" if metric.startswith("grip") else "wrist"
            row, true = _whole(result, metric, point), _whole(truth, metric, point).value
            hits[metric] += row.ci_low <= true <= row.ci_high
    return {metric: count / seeds for metric, count in hits.items()}


def test_intervals_come_from_the_covariances_when_the_file_has_them():
    truth = _wrist_path(90)
    small = kinematics(_noisy(truth, 0.001, 1, covariance=True), KinematicsConfig(resamples=30))
    assert small.uncertainty == "confidence intervals from 30 draws of the marginal covariances"
    large = _noisy(truth, 0.001, 1, covariance=True)
    large.covariance *= 100  # a ten times larger sigma: ten times wider intervals
    large = kinematics(large, KinematicsConfig(resamples=30))
    width = lambda result: (lambda row: row.ci_high - row.ci_low)(_whole(result, "grip_aperture_mean", "thumb_index"))  # noqa: E731
    assert width(large) == pytest.approx(10 * width(small), rel=0.2)


def test_without_covariances_the_noise_is_resampled_at_its_measured_size():
    truth = _wrist_path(90)
    result = kinematics(_noisy(truth, 0.001, 2, covariance=False), KinematicsConfig(resamples=30))
    assert result.uncertainty.startswith("confidence intervals from 30 draws of white noise of the size of each joint's")
    assert "(the file has no covariances)" in result.uncertainty
    with_cov = kinematics(_noisy(truth, 0.001, 2, covariance=True), KinematicsConfig(resamples=30))
    row, reference = _whole(result, "path_length", "wrist"), _whole(with_cov, "path_length", "wrist")
    # The residual's noise estimate finds the 1 mm that was added: intervals of about the same width.
    assert row.ci_high - row.ci_low == pytest.approx(reference.ci_high - reference.ci_low, rel=0.35)


def test_no_resamples_no_intervals():
    result = kinematics(hand_poses(_wrist_path(60)), KinematicsConfig(resamples=0))
    assert all(np.isnan(r.ci_low) and np.isnan(r.ci_high) for r in result.rows)
    assert result.uncertainty == "no confidence intervals (resamples = 0)"


def test_intervals_cover_the_truth():
    coverage = _coverage(seeds=8, frames=90, resamples=30, covariance=True)
    assert all(share >= 0.6 for share in coverage.values()), coverage


@pytest.mark.slow
@pytest.mark.parametrize("covariance", [True, False])
def test_intervals_cover_the_truth_at_their_nominal_rate(covariance):
    coverage = _coverage(seeds=100, frames=150, resamples=100, covariance=covariance)
    assert all(0.85 <= share <= 1.0 for share in coverage.values()), coverage
