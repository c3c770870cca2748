"""Confidence intervals of the motion metrics, by Monte Carlo propagation of the estimator's
measurement noise: each metric is recomputed on ``config.resamples`` draws of the joints, and its
interval is the spread of those draws placed around the estimate.

The noise of each joint at each frame is drawn
- from the marginal covariance of that joint at that frame, where the Poses carries it (the
  factor graph's, EstimatorConfig.compute_covariance), or
- without covariances, from white Gaussian noise of the size that the joint's own trajectory
  shows: the Savitzky-Golay residual, corrected for the fit's share of the noise
  (trajectory.estimated_noise_sigma), one sigma per hand and joint.
Draws are independent across frames (the marginals say nothing of correlations in time).

Interval: the basic bootstrap [2 v - q_hi, 2 v - q_lo], v the estimate and q_lo, q_hi the
(1 -/+ confidence)/2 quantiles of the draws (Davison & Hinkley, Bootstrap Methods 1997, eq. 5.6).
Noise biases metrics such as path length and peak speed upwards; the draws add the same bias a
second time, so reflecting them about the estimate removes it to first order. Caveats: metrics
of high derivatives (rms_jerk, ldlj) at millimetre noise are dominated by a bias that is not
linear in the noise and no interval corrects; and for a smoothed estimate, whose own error is
correlated in time, white draws overstate the bias, so intervals sit somewhat low there.
"""

from __future__ import annotations

import numpy as np

from .config import KinematicsConfig
from .trajectory import estimated_noise_sigma


def noise_draws(
    joints: np.ndarray, measured: np.ndarray, covariance: np.ndarray | None, dt: float, config: KinematicsConfig
) -> tuple[list[np.ndarray], str]:
    """``config.resamples`` noise arrays [N, H, 21, 3] m, and one line saying where they come
    from. joints: [N, H, 21, 3]; measured: [N, H, 21]; covariance: [N, H, 21, 3, 3] m^2 or None."""
    rng = np.random.default_rng(config.seed)
    N, H, J, _ = joints.shape
    factor = np.zeros((N, H, J, 3, 3))
    from_covariance = np.zeros((N, H, J), dtype=bool)
    if covariance is not None:
        usable = measured & np.all(np.isfinite(covariance), axis=(-2, -1))
        if np.any(usable):
            eigenvalues, eigenvectors = np.linalg.eigh(covariance[usable])
            factor[usable] = eigenvectors * np.sqrt(np.clip(eigenvalues, 0.0, None))[..., None, :]
            from_covariance = usable
    fallback = measured & ~from_covariance
    for h, j in zip(*np.nonzero(np.any(fallback, axis=0))):
        sigma = estimated_noise_sigma(joints[:, h, j], measured[:, h, j], dt, config)
        factor[fallback[:, h, j], h, j] = sigma * np.eye(3)
    draws = [np.einsum("nhjab,nhjb->nhja", factor, rng.standard_normal((N, H, J, 3))) for _ in range(config.resamples)]
    if config.resamples == 0:
        how = "no confidence intervals (resamples = 0)"
    elif covariance is None:
        how = (
            f"confidence intervals from {config.resamples} draws of white noise of the size of each joint's "
            "Savitzky-Golay residual (the file has no covariances)"
        )
    elif np.all(from_covariance == measured):
        how = f"confidence intervals from {config.resamples} draws of the marginal covariances"
    else:
        how = (
            f"confidence intervals from {config.resamples} draws of the marginal covariances, and of the residual's "
            "noise where a joint has none"
        )
    return draws, how


def confidence_intervals(estimate: dict, samples: list[dict], confidence: float) -> dict:
    """{key: (low, high)} for each key of ``estimate`` (NaN, NaN without draws or a finite value)."""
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
