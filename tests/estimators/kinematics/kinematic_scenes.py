"""Analytic hand trajectories with known motion metrics, as Poses: a rigid hand whose wrist
follows a given path (the fingers at fixed offsets)."""

from __future__ import annotations

import numpy as np

from handgraph.estimators.posterior import KIND_LAGS
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import HandSlot, Poses

# A fixed hand shape: joints at these offsets from the wrist, m.
HAND_OFFSETS = np.random.default_rng(7).normal(0.0, 0.03, (NUM_JOINTS, 3))
HAND_OFFSETS[0] = 0.0


def hand_poses(
    wrists: np.ndarray, fps: float = 30.0, hands: tuple[HandSlot, ...] | None = None, covariance=None, lag_covariance=None
) -> Poses:
    """Poses of rigid hands whose wrists follow ``wrists`` [T, H, 3] (or [T, 3], one right hand);
    a NaN wrist marks the hand missing at that frame."""
    wrists = np.asarray(wrists, dtype=np.float64)
    if wrists.ndim == 2:
        wrists = wrists[:, None]
    T, H, _ = wrists.shape
    hands = hands or tuple(HandSlot(side) for side in ("right", "left")[:H])
    joints = wrists[:, :, None, :] + HAND_OFFSETS
    valid = np.repeat(np.all(np.isfinite(wrists), axis=-1)[:, :, None], NUM_JOINTS, axis=2)
    return Poses(
        frames=np.arange(T), times=np.arange(T) / fps, joints=np.nan_to_num(joints), valid=valid,
        views=np.where(valid, 4, 0), reprojection_error=np.zeros((T, H, NUM_JOINTS)), hands=hands, covariance=covariance,
        lag_covariance=lag_covariance,
    )  # fmt: skip


def still(T: int, at=(0.1, 0.2, 0.3)) -> np.ndarray:
    """[T, 3] a wrist that does not move."""
    return np.tile(np.asarray(at, dtype=np.float64), (T, 1))


def circle(T: int, fps: float, radius: float, period_s: float) -> np.ndarray:
    """[T, 3] a wrist going round a horizontal circle."""
    angle = 2 * np.pi * np.arange(T) / fps / period_s
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(T)], axis=1)


def minimum_jerk(distance: float, duration_s: float, fps: float) -> np.ndarray:
    """[K] the minimum-jerk profile x(tau) = D (10 tau^3 - 15 tau^4 + 6 tau^5) (Flash & Hogan,
    J Neurosci 1985), K = duration * fps + 1 samples from rest to rest."""
    tau = np.linspace(0.0, 1.0, int(round(duration_s * fps)) + 1)
    return distance * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)


def reaches(count: int, fps: float, distance=0.3, duration_s=1.0, rest_s=0.7) -> np.ndarray:
    """[T, 3] ``count`` minimum-jerk reaches along x, there and back, with rests between them."""
    rest = int(round(rest_s * fps))
    x, position = [np.zeros(rest)], 0.0
    for k in range(count):
        step = minimum_jerk(distance if k % 2 == 0 else -distance, duration_s, fps)
        x += [position + step[1:], np.full(rest, position + step[-1])]
        position += step[-1]
    x = np.concatenate(x)
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)


def from_speed(knots: list[tuple[float, float]], fps: float, smoothing_s: float = 0.1) -> np.ndarray:
    """[T, 3] a wrist moving along x with the speed through ``knots`` [(time s, speed m/s)]
    (linear between them, then Gaussian-smoothed over ``smoothing_s`` so that it has no corners),
    sampled at ``fps`` from 0 to the last knot's time."""
    from scipy.ndimage import gaussian_filter1d

    times, speeds = np.asarray(knots, dtype=np.float64).T
    t = np.arange(int(round(times[-1] * fps)) + 1) / fps
    speed = gaussian_filter1d(np.interp(t, times, speeds), smoothing_s * fps, mode="nearest")
    x = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2) / fps])
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)


def smoother_posterior(information: np.ndarray, q: float) -> np.ndarray:
    """[3T, 3T] the dense posterior covariance, m^2, of a constant-velocity smoother of one joint
    (rows 3t..3t+2: frame t): precision = the per-frame measurement information (information
    [T, 3, 3] 1/m^2, block diagonal) + q^-1 D2^T D2 per axis, D2 the second-difference operator
    [T - 2, T] and q the variance of a second difference, m^2."""
    T = len(information)
    second_difference = np.diff(np.eye(T), 2, axis=0)
    precision = np.kron(second_difference.T @ second_difference, np.eye(3)) / q
    for t in range(T):
        precision[3 * t : 3 * t + 3, 3 * t : 3 * t + 3] += information[t]
    return np.linalg.inv(precision)


def posterior_moments(dense: np.ndarray, lag_count: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Of a dense covariance [3T, 3T]: the marginals [T, 3, 3] and the lag covariances
    [T, lag_count, 3, 3] ([t, l - 1] = E[e_t e_{t-l}^T], NaN where t < l), as Poses carries them."""
    T = len(dense) // 3
    blocks = dense.reshape(T, 3, T, 3).transpose(0, 2, 1, 3)  # [t, s] = E[e_t e_s^T]
    lags = np.full((T, lag_count, 3, 3), np.nan)
    for lag in range(1, lag_count + 1):
        lags[lag:, lag - 1] = blocks[np.arange(lag, T), np.arange(T - lag)]
    return blocks[np.arange(T), np.arange(T)].copy(), lags


def smoothed(truth: Poses, sigma: float, q: float, seed: int | None, kind: str = "posterior") -> Poses:
    """``truth`` measured with white noise of ``sigma`` m per axis and smoothed, every joint, by
    the dense constant-velocity smoother (smoother_posterior): the posterior mean, with the
    marginal and lag covariances of ``kind`` (EstimatorConfig.covariance_kind, dense; as many lags
    as batch writes of that kind, posterior.KIND_LAGS): "posterior"
    P = H^-1, "sampling" P G P (G = I / sigma^2 the measurements' information), or "debiased",
    then with the smoothing bias b = -P Q x_hat (Q = H - G, the smoother's prior) as
    smoothing_bias and M G M^T, M = 2 P - P G P, the debiased estimate's. Seed None: the truth
    itself smoothed, whose offset from the truth is the smoother's bias."""
    T, H, J, _ = truth.joints.shape
    dense = smoother_posterior(np.broadcast_to(np.eye(3) / sigma**2, (T, 3, 3)), q)
    measured = truth.joints.copy()
    if seed is not None:
        measured += np.random.default_rng(seed).normal(0.0, sigma, truth.joints.shape)
    per_joint = measured.transpose(1, 2, 0, 3).reshape(H * J, 3 * T)  # [H J, 3T]
    mean = per_joint @ dense.T / sigma**2
    spread, bias = dense, None
    if kind == "sampling":
        spread = dense @ dense / sigma**2
    elif kind == "debiased":
        second_difference = np.diff(np.eye(T), 2, axis=0)
        prior = np.kron(second_difference.T @ second_difference, np.eye(3)) / q
        bias = (-(mean @ (dense @ prior).T)).reshape(H, J, T, 3).transpose(2, 0, 1, 3)
        M = 2 * dense - dense @ dense / sigma**2
        spread = M @ M.T / sigma**2
    covariance, lags = posterior_moments(spread, len(KIND_LAGS[kind]))
    poses = Poses(
        frames=truth.frames, times=truth.times, joints=mean.reshape(H, J, T, 3).transpose(2, 0, 1, 3), valid=truth.valid,
        views=truth.views, reprojection_error=truth.reprojection_error, hands=truth.hands,
        covariance=np.broadcast_to(covariance[:, None, None], (T, H, J, 3, 3)).copy(),
        lag_covariance=np.broadcast_to(lags[:, None, None], (T, H, J, *lags.shape[1:])).copy(), smoothing_bias=bias,
    )  # fmt: skip
    return poses
