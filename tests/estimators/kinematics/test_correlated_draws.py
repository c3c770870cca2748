"""Noise draws correlated in time, from the marginal and lag covariances (a Gaussian Markov chain
of order 2): they reproduce the given moments, the whole correlation of a second-difference
smoother's posterior, restart where the moments stop, and make intervals of a smoothed estimate
cover the truth where white draws of its marginals do not."""

from __future__ import annotations

import numpy as np
import pytest
from kinematic_scenes import hand_poses, posterior_moments, reaches, smoothed, smoother_posterior

from handgraph.estimators.kinematics import KinematicsConfig, kinematics
from handgraph.estimators.kinematics.trajectory import on_grid, time_grid
from handgraph.estimators.kinematics.uncertainty import markov_chain, noise_draws

DT = 1 / 30


def _draws_of(denses: list[np.ndarray], resamples: int, seed: int = 0) -> np.ndarray:
    """[R, T, J, 3] draws of J joints (one hand), joint j from the moments of denses[j]."""
    moments = [posterior_moments(dense) for dense in denses]
    covariance = np.stack([c for c, _ in moments], axis=1)[:, None]  # [T, 1, J, 3, 3]
    lags = np.stack([lag for _, lag in moments], axis=1)[:, None]  # [T, 1, J, 2, 3, 3]
    T, _, J = covariance.shape[:3]
    draws, how = noise_draws(
        np.zeros((T, 1, J, 3)), np.ones((T, 1, J), bool), covariance, DT, KinematicsConfig(resamples=resamples, seed=seed), lags
    )  # fmt: skip
    assert how == (
        f"confidence intervals from {resamples} draws of the marginal covariances, correlated across frames as their lag covariances say"
    )
    return np.stack(draws)[:, :, 0]


def _correlation_error(draws: np.ndarray, dense: np.ndarray) -> np.ndarray:
    """[T, T] the largest difference, over the 3x3 block, between the draws' sample covariance
    (draws [R, T, 3]) and ``dense``, in units of the two marginal sigmas (a correlation)."""
    T = draws.shape[1]
    flat = draws.reshape(len(draws), -1)
    sigma = np.sqrt(np.diag(dense))
    error = np.abs(flat.T @ flat / len(flat) - dense) / np.outer(sigma, sigma)
    return error.reshape(T, 3, T, 3).max(axis=(1, 3))


def _lag_mask(T: int, lags) -> np.ndarray:
    distance = np.abs(np.subtract.outer(np.arange(T), np.arange(T)))
    return np.isin(distance, list(lags))


def test_the_draws_have_the_given_covariances_at_lags_0_1_2():
    rng = np.random.default_rng(3)
    T, J = 14, 4
    # Any Gaussian process, its sigma growing along the recording: non-stationary, not Markov.
    denses = []
    for _ in range(J):
        factor = rng.normal(size=(3 * T, 3 * T)) * np.repeat(np.linspace(0.5, 2.0, T), 3)[:, None] * 1e-3
        denses.append(factor @ factor.T)
    draws = _draws_of(denses, resamples=20000)
    for j, dense in enumerate(denses):
        error = _correlation_error(draws[:, :, j], dense)
        assert np.all(error[_lag_mask(T, (0, 1, 2))] < 0.05), (j, error.max())


def test_a_smoothers_posterior_is_reproduced_at_every_lag():
    rng = np.random.default_rng(4)
    T, J = 36, 3
    denses = []
    for _ in range(J):
        # Measurement information that changes along the recording and couples the axes.
        noise = rng.normal(size=(T, 3, 3))
        information = (noise @ np.swapaxes(noise, -1, -2) + np.eye(3)) / 0.002**2 * np.linspace(0.2, 3.0, T)[:, None, None]
        denses.append(smoother_posterior(information, q=1e-9))
    for dense in denses:  # exactly: the chain's linear map from its standard normals, M M^T
        covariance, lags = posterior_moments(dense)
        marginal_factor = np.linalg.cholesky(covariance)[:, None, None]  # the draw of a chain's first position
        chain = markov_chain(covariance[:, None, None], lags[:, None, None], np.ones((T, 1, 1), bool), marginal_factor)
        linear_map = chain.draw(np.eye(3 * T).reshape(3 * T, T, 1, 1, 3)).reshape(3 * T, 3 * T).T  # e = M z
        assert np.allclose(linear_map @ linear_map.T, dense, rtol=0, atol=1e-9 * np.max(np.diag(dense)))
    draws = _draws_of(denses, resamples=20000)
    far = _lag_mask(T, range(3, 11))
    for j, dense in enumerate(denses):
        sigma = np.sqrt(np.diag(dense))
        correlation = (np.abs(dense) / np.outer(sigma, sigma)).reshape(T, 3, T, 3).max(axis=(1, 3))
        assert np.median(correlation[far]) > 0.5  # white draws, zero there, would be far off
        error = _correlation_error(draws[:, :, j], dense)
        assert np.all(error[far] < 0.05), (j, error[far].max())


def test_a_chain_of_order_4_reproduces_a_smoothers_sampling_covariance_where_order_2_does_not():
    """The sampling covariance P G P of a constant-velocity smoother (P its posterior, G the
    measurements' information) has the precision P^-1 G^-1 P^-1, banded four frames either side:
    Markov of order 4, so the chain from lags 1..4 reproduces it exactly (its linear map M M^T),
    while the chain from lags 1 and 2 alone, as files had them, understates the variance of a
    time average (the recording's mean position) by more than a tenth."""
    rng = np.random.default_rng(5)
    T = 40
    noise = rng.normal(size=(T, 3, 3))
    information = (noise @ np.swapaxes(noise, -1, -2) + np.eye(3)) / 0.002**2 * np.linspace(0.3, 2.0, T)[:, None, None]
    P = smoother_posterior(information, q=1e-7)
    G = np.zeros_like(P)
    for t in range(T):
        G[3 * t : 3 * t + 3, 3 * t : 3 * t + 3] = information[t]
    dense = P @ G @ P
    mean = np.tile(np.eye(3), (1, T)) / T  # [3, 3T]: the mean position over the recording
    variances = {}
    for lags in (2, 4):
        covariance, lag_covariance = posterior_moments(dense, lags)
        marginal_factor = np.linalg.cholesky(covariance)[:, None, None]
        chain = markov_chain(covariance[:, None, None], lag_covariance[:, None, None], np.ones((T, 1, 1), bool), marginal_factor)
        assert chain.order[:, 0, 0].tolist() == list(range(lags)) + [lags] * (T - lags)
        linear_map = chain.draw(np.eye(3 * T).reshape(3 * T, T, 1, 1, 3)).reshape(3 * T, 3 * T).T
        drawn = linear_map @ linear_map.T
        variances[lags] = np.trace(mean @ drawn @ mean.T)
        if lags == 4:
            assert np.allclose(drawn, dense, rtol=0, atol=1e-8 * np.max(np.diag(dense)))
    true = np.trace(mean @ dense @ mean.T)
    assert variances[2] < 0.9 * true and variances[4] == pytest.approx(true, rel=1e-6), (variances, true)


def _stationary_moments(T: int, J: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Marginals [T, 1, J, 3, 3] and lags [T, 1, J, 2, 3, 3] of a smoother with equal
    measurements, for chain-structure tests."""
    covariance, lags = posterior_moments(smoother_posterior(np.broadcast_to(np.eye(3) / 0.002**2, (T, 3, 3)), q=1e-6))
    return (np.broadcast_to(covariance[:, None, None], (T, 1, J, 3, 3)).copy(),
            np.broadcast_to(lags[:, None, None], (T, 1, J, 2, 3, 3)).copy())  # fmt: skip


def _order(covariance, lags, usable) -> np.ndarray:
    """[T] the order of the chain of joint 0 at each grid position."""
    return markov_chain(covariance, lags, usable, np.zeros((*usable.shape, 3, 3))).order[:, 0, 0]


def test_the_chain_restarts_at_gaps_and_unknown_lags():
    T = 12
    covariance, lags = _stationary_moments(T)
    usable = np.ones((T, 1, 1), bool)
    assert _order(covariance, lags, usable).tolist() == [0, 1] + [2] * 10
    usable[5] = False  # a gap
    lags[9, 0, 0, 1] = np.nan  # the lag-2 block unknown (the row two earlier lacks the hand)
    assert _order(covariance, lags, usable).tolist() == [0, 1, 2, 2, 2, 0, 0, 1, 2, 1, 2, 2]


def test_inconsistent_moments_fall_back_to_a_lower_order():
    T = 10
    covariance, lags = _stationary_moments(T)
    lags[6, 0, 0, 0] = 1.5 * covariance[6, 0, 0]  # a lag-1 correlation of 1.5: no covariance has it
    usable = np.ones((T, 1, 1), bool)
    order = _order(covariance, lags, usable)
    assert order.tolist() == [0, 1, 2, 2, 2, 2, 0, 1, 2, 2]
    draws, _ = noise_draws(np.zeros((T, 1, 1, 3)), usable, covariance, DT, KinematicsConfig(resamples=4000), lags)
    draws = np.stack(draws)[:, :, 0, 0]  # [R, T, 3]
    assert np.all(np.isfinite(draws))
    # Every position keeps its marginal, the restarted one too.
    variance = np.einsum("rta,rta->ta", draws, draws) / len(draws)
    expected = np.diagonal(covariance[:, 0, 0], axis1=-2, axis2=-1)
    assert variance == pytest.approx(expected, rel=0.1)


def test_a_frame_missing_from_the_file_restarts_the_chain_on_the_grid():
    frames = np.array([0, 1, 2, 3, 4, 6, 7, 8, 9])  # frame 5 missing: row 5's lags refer to frames 4 and 3
    covariance, lags = _stationary_moments(len(frames))
    grid = time_grid(frames, frames * DT, min_frames=3)
    on = on_grid(covariance, grid, np.nan), on_grid(lags, grid, np.nan)
    usable = on_grid(np.ones((len(frames), 1, 1), bool), grid, False)
    assert _order(*on, usable).tolist() == [0, 1, 2, 2, 2, 0, 0, 1, 2, 2]


def test_kinematics_draws_from_the_lag_covariances_of_its_poses():
    path = reaches(1, 30.0, rest_s=0.3)
    covariance, lags = _stationary_moments(len(path), J=21)
    poses = hand_poses(path, covariance=covariance, lag_covariance=lags)
    result = kinematics(poses, KinematicsConfig(resamples=10))
    assert result.uncertainty == (
        "confidence intervals from 10 draws of the marginal covariances, correlated across frames as their lag covariances say"
    )
    white = kinematics(hand_poses(path, covariance=covariance), KinematicsConfig(resamples=10))
    assert white.uncertainty == "confidence intervals from 10 draws of the marginal covariances"


# Coverage on a smoothed estimate. The smoother's prior: second differences of sd sqrt(Q) per
# frame, 2 mm, an acceleration of 1.8 m/s^2 at 30 fps, about the reaches' peak (5.77 D / T^2 =
# 1.73 m/s^2): a prior much tighter than that would pull the estimate off the truth where the
# hand accelerates (a bias no interval of the noise holds), one much looser would barely smooth.
SIGMA, Q = 0.002, 4e-6
COVERED = ("path_length", "mean_speed", "rms_jerk")


def wrist_path() -> np.ndarray:
    """[126, 3] three reaches with a sideways and vertical sway."""
    path = reaches(3, 30.0, rest_s=0.3)
    t = np.arange(len(path)) / 30.0
    return path + 0.03 * np.stack([0 * t, np.sin(1.3 * t), np.cos(0.9 * t)], axis=1)


def wrist_row(result, metric):
    return next(r for r in result.rows if r.metric == metric and r.point == "wrist" and r.hand == "right")


def smoothed_coverage(seeds: int, resamples: int) -> dict[str, dict[str, float]]:
    """{"correlated" | "white": {metric: share of seeds whose interval holds the truth}}: every
    joint measured with white noise of SIGMA and smoothed by the dense constant-velocity smoother
    (kinematic_scenes.smoothed), its intervals from draws of the smoother's posterior with its
    lag covariances and without them (white draws of the same marginals)."""
    truth = hand_poses(wrist_path())
    true = kinematics(truth, KinematicsConfig(resamples=0))
    hits = {kind: dict.fromkeys(COVERED, 0) for kind in ("correlated", "white")}
    for seed in range(seeds):
        estimate = smoothed(truth, SIGMA, Q, seed=2000 + seed)
        for kind in hits:
            if kind == "white":
                estimate.lag_covariance = None
            result = kinematics(estimate, KinematicsConfig(resamples=resamples, seed=seed))
            for metric in COVERED:
                row = wrist_row(result, metric)
                hits[kind][metric] += row.ci_low <= wrist_row(true, metric).value <= row.ci_high
    return {kind: {metric: count / seeds for metric, count in shares.items()} for kind, shares in hits.items()}


def test_correlated_draws_cover_a_smoothed_estimates_truth():
    coverage = smoothed_coverage(seeds=8, resamples=30)
    assert all(share >= 0.6 for share in coverage["correlated"].values()), coverage
    # How white draws of the same marginals compare is left to the slow test: at 8 seeds the two
    # differ by one seed (0.875 against 0.75), a margin any change of the draws could flip.


@pytest.mark.slow
def test_correlated_draws_cover_a_smoothed_estimates_truth_at_their_nominal_rate():
    coverage = smoothed_coverage(seeds=100, resamples=100)
    # Measured: 0.89, 0.89, 0.88 correlated; 0.77, 0.77, 0.71 white (docs/kinematics.md).
    assert all(0.85 <= share <= 1.0 for share in coverage["correlated"].values()), coverage
    assert all(share <= 0.8 for share in coverage["white"].values()), coverage


def test_lag_covariances_of_the_wrong_shape_are_refused_by_name():
    path = reaches(1, 30.0, rest_s=0.3)
    covariance, lags = _stationary_moments(len(path), J=21)
    with pytest.raises(ValueError, match=r"lag_covariance must have shape \[T, H, 21, 2, 3, 3\] = \(48, 1, 21, 2, 3, 3\), got \(48, 1, 21, 3, 3\)"):
        hand_poses(path, covariance=covariance, lag_covariance=lags[:, :, :, 0])  # the lag axis missing


def test_without_usable_lags_the_draws_are_the_white_ones():
    T = 20
    covariance, lags = _stationary_moments(T, J=2)
    args = np.zeros((T, 1, 2, 3)), np.ones((T, 1, 2), bool), covariance, DT, KinematicsConfig(resamples=5)
    white, how = noise_draws(*args)
    unknown, unknown_how = noise_draws(*args, np.full_like(lags, np.nan))
    assert how == unknown_how == "confidence intervals from 5 draws of the marginal covariances"
    assert all(np.array_equal(a, b) for a, b in zip(white, unknown))
    correlated, _ = noise_draws(*args, lags)
    # The same normals drive both: a chain's first position is its marginal draw.
    assert np.allclose(correlated[0][0], white[0][0], rtol=1e-12, atol=0) and not np.allclose(correlated[0][1:], white[0][1:])
