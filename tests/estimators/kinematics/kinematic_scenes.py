"""Analytic hand trajectories with known motion metrics, as Poses: a rigid hand whose wrist
follows a given path (the fingers at fixed offsets)."""

from __future__ import annotations

import numpy as np

from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import HandSlot, Poses

# A fixed hand shape: joints at these offsets from the wrist, m.
HAND_OFFSETS = np.random.default_rng(7).normal(0.0, 0.03, (NUM_JOINTS, 3))
HAND_OFFSETS[0] = 0.0


def hand_poses(wrists: np.ndarray, fps: float = 30.0, hands: tuple[HandSlot, ...] | None = None, covariance=None) -> Poses:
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
