"""Batch's smoothing bias in the motion metrics (Poses.smoothing_bias): kinematics computes the
metrics of the debiased estimate joints - smoothing_bias, whose covariances the poses then
carry, and where a smoother's prior pulls its estimate off fast motion the debiased intervals
of speed and acceleration cover the truth that the smoothed estimate's miss."""

from __future__ import annotations

import dataclasses

import numpy as np
from kinematic_scenes import hand_poses, reaches, smoothed
from test_correlated_draws import wrist_path, wrist_row

from handgraph.estimators.kinematics import KinematicsConfig, frame_table, kinematics


def test_the_metrics_are_the_debiased_estimates():
    path = reaches(2, 30.0, rest_s=0.3)
    poses = hand_poses(path)
    rng = np.random.default_rng(3)
    bias = 0.002 * np.sin(np.arange(len(path)) / 5.0)[:, None, None, None] * rng.normal(size=(1, 1, 21, 3))
    biased = dataclasses.replace(poses, joints=poses.joints + bias, smoothing_bias=bias)
    config = KinematicsConfig(resamples=0)
    expected = kinematics(poses, config)
    result = kinematics(biased, config)
    assert [(r.point, r.metric) for r in result.rows] == [(r.point, r.metric) for r in expected.rows]
    np.testing.assert_allclose([r.value for r in result.rows], [r.value for r in expected.rows], rtol=1e-9, atol=1e-12)
    ignored = kinematics(dataclasses.replace(biased, smoothing_bias=None), config)  # the bias matters here
    assert abs(wrist_row(ignored, "rms_acceleration").value / wrist_row(expected, "rms_acceleration").value - 1) > 0.01
    assert result.uncertainty.startswith("metrics of the debiased estimate (joints - smoothing_bias, batch's covariance_kind 'debiased'); ")
    table, want = frame_table(biased, config), frame_table(poses, config)
    np.testing.assert_allclose(table["wrist_x"], want["wrist_x"], atol=1e-12)
    np.testing.assert_allclose(table["index_tip_vx"], want["index_tip_vx"], atol=1e-9)


# A prior ten times tighter than test_correlated_draws' (second differences of sd 0.3 mm per frame
# against its 2 mm): the smoothed estimate undershoots the reaches' peaks, by far more than its
# noise, and the first-order correction removes most of that.
SIGMA, Q = 0.002, 1e-7
PULLED = ("peak_speed", "rms_acceleration", "rms_jerk")


def test_debiased_intervals_cover_what_the_smoothed_estimate_misses():
    """Over 10 noise seeds, the intervals of the smoothed estimate with its sampling
    covariances almost never hold the true peak speed, RMS acceleration and jerk (measured: 0 of
    10 each), those of the debiased estimate with its own covariances mostly do (measured: 8, 7
    and 5 of 10; 16, 15 and 10 of 20). Jerk's is the lowest: its draws, from lags 1-4, have the
    debiased estimate's own roughness (a third difference spans lags 0 to 3), and the tight
    prior's second-order bias is in none of them; from lags 1 and 2 alone the chain guessed lag 3
    and drew rougher jerk, whose wider intervals held the truth 8-9 times in 10 by that error."""
    truth = hand_poses(wrist_path())
    true = kinematics(truth, KinematicsConfig(resamples=0))
    hits = {kind: dict.fromkeys(PULLED, 0) for kind in ("sampling", "debiased")}
    for seed in range(10):
        for kind in hits:
            result = kinematics(smoothed(truth, SIGMA, Q, seed=2000 + seed, kind=kind), KinematicsConfig(resamples=30, seed=seed))
            for metric in PULLED:
                row = wrist_row(result, metric)
                hits[kind][metric] += row.ci_low <= wrist_row(true, metric).value <= row.ci_high
    assert all(count <= 2 for count in hits["sampling"].values()), hits
    assert hits["debiased"]["peak_speed"] >= 6 and hits["debiased"]["rms_acceleration"] >= 6 and hits["debiased"]["rms_jerk"] >= 4, hits
