"""Trajectories ready for motion metrics: one uniform time grid, gap-aware segments, and
derivatives from a Savitzky-Golay fit.

Why Savitzky-Golay rather than central differences: jerk is a third derivative, and repeated
central differences multiply measurement noise by about (1/dt)^3, which makes jerk and LDLJ
figures of the noise, not of the motion (Singh et al., Front. Robot. AI 2021). A local
least-squares polynomial (Savitzky & Golay, Anal. Chem. 1964) gives the position and its first
three derivatives from one fit, consistently, and handles segment ends by fitting the end window
(scipy's mode="interp") instead of padding with invented samples.

Gaps: a point's missing frames split its trajectory into segments. Gaps up to
``max_gap_s`` are bridged by linear interpolation (a blink of the detector); longer gaps are
never bridged: derivatives, path lengths and smoothness are computed per segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from ..types import Poses
from .config import KinematicsConfig, KinematicsError


@dataclass(frozen=True)
class TimeGrid:
    """The recording on a uniform grid of frames: ``index[t]`` is the grid position of the
    Poses' frame t. ``start`` is the time of grid position 0, s; ``dt`` the frame period, s."""

    start: float
    dt: float
    size: int
    index: np.ndarray  # [T] int

    @property
    def fps(self) -> float:
        return 1.0 / self.dt

    @property
    def times(self) -> np.ndarray:
        """[N] the time of each grid position, s."""
        return self.start + self.dt * np.arange(self.size)


def time_grid(frames: np.ndarray, times: np.ndarray, min_frames: int) -> TimeGrid:
    """The uniform grid of a Poses' frames [T] and times [T] (s); frame numbers missing from the
    file become invalid grid positions. Refuses fewer than ``min_frames`` frames and times that
    do not follow one frame rate."""
    frames = np.asarray(frames, dtype=np.int64)
    times = np.asarray(times, dtype=np.float64)
    if len(frames) < min_frames:
        raise KinematicsError(
            f"too few frames for motion metrics: {len(frames)}, at least {min_frames} are needed "
            "(the smoothing window and a third derivative)"
        )
    steps = np.diff(frames)
    if np.any(steps <= 0):
        raise KinematicsError("frame numbers must increase")
    dt = float((times[-1] - times[0]) / (frames[-1] - frames[0]))  # the mean period: not biased by rounded times
    if not np.isfinite(dt) or dt <= 0:
        raise KinematicsError("times must increase with the frame numbers")
    if np.max(np.abs(np.diff(times) / steps - dt)) > 0.25 * dt:
        raise KinematicsError(
            f"times do not follow one frame rate ({1 / dt:.3g} fps on average): motion metrics need "
            "uniformly sampled frames"
        )
    return TimeGrid(float(times[0]), dt, int(frames[-1] - frames[0] + 1), frames - frames[0])


def on_grid(values: np.ndarray, grid: TimeGrid, fill) -> np.ndarray:
    """A per-frame array [T, ...] placed on the grid [N, ...]; ``fill`` where there is no frame."""
    out = np.full((grid.size, *values.shape[1:]), fill, dtype=values.dtype)
    out[grid.index] = values
    return out


@dataclass(frozen=True)
class GridPoses:
    """A Poses on its uniform time grid: joints [N, H, 21, 3] m (NaN where there is no frame),
    measured [N, H, 21] (False there)."""

    grid: TimeGrid
    joints: np.ndarray
    measured: np.ndarray


def poses_on_grid(poses: Poses, config: KinematicsConfig) -> GridPoses:
    """The joints of ``poses`` on its time grid, debiased (joints - smoothing_bias) where the
    poses carry batch's smoothing bias: their covariances are then the debiased estimate's, and
    its metrics of high derivatives are nearly unbiased (Poses.smoothing_bias). KinematicsError
    for poses without hands, with fewer frames than one smoothing window, or off one frame rate."""
    if not poses.hands:
        raise KinematicsError("the poses have no hands")
    dt_guess = float(np.median(np.diff(poses.times))) if len(poses) > 1 else 1.0
    grid = time_grid(poses.frames, poses.times, min_frames=smoothing_window(config, dt_guess))
    joints = poses.joints if poses.smoothing_bias is None else poses.joints - np.nan_to_num(poses.smoothing_bias)
    return GridPoses(grid, on_grid(joints, grid, np.nan), on_grid(poses.valid, grid, False))


@dataclass(frozen=True)
class PointTrack:
    """One point (a joint) of one hand on the grid, N grid positions.

    position: [N, 3] m as estimated (gaps up to max_gap_s filled linearly, NaN elsewhere);
    velocity, acceleration, jerk: [N, 3] in m/s, m/s^2, m/s^3 from the Savitzky-Golay fit, NaN
    outside segments; measured: [N] the point was estimated at that frame (not filled);
    segment: [N] int, the segment each position belongs to, -1 outside any segment.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    measured: np.ndarray
    segment: np.ndarray

    @property
    def speed(self) -> np.ndarray:
        """[N] m/s, NaN outside segments."""
        return np.linalg.norm(self.velocity, axis=-1)

    @property
    def in_segment(self) -> np.ndarray:
        return self.segment >= 0


def smoothing_window(config: KinematicsConfig, dt: float) -> int:
    """The Savitzky-Golay window in frames: odd, and long enough for the polynomial order."""
    frames = int(round(config.smoothing_window_s / dt))
    frames = max(frames, config.polyorder + 2)
    return frames + 1 - frames % 2


def fill_short_gaps(position: np.ndarray, measured: np.ndarray, max_gap: int) -> np.ndarray:
    """[N, 3] positions with interior gaps of at most ``max_gap`` frames filled linearly."""
    filled = position.copy()
    idx = np.flatnonzero(measured)
    for a, b in zip(idx[:-1], idx[1:]):
        if 1 < b - a <= max_gap + 1:
            w = (np.arange(a + 1, b) - a) / (b - a)
            filled[a + 1 : b] = (1 - w)[:, None] * position[a] + w[:, None] * position[b]
    return filled


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(start, stop)] of each run of True in ``mask`` [N], stop exclusive."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2]))


def point_track(position: np.ndarray, measured: np.ndarray, dt: float, config: KinematicsConfig) -> PointTrack:
    """Segments and derivatives of one point: position [N, 3] m (NaN where not measured),
    measured [N] bool. Segments shorter than the smoothing window are left out (-1)."""
    window = smoothing_window(config, dt)
    max_gap = int(np.floor(config.max_gap_s / dt + 1e-9))
    filled = fill_short_gaps(position, measured, max_gap)
    present = np.all(np.isfinite(filled), axis=-1)
    derivatives = [np.full_like(filled, np.nan) for _ in range(3)]
    segment = np.full(len(filled), -1, dtype=np.int64)
    for number, (a, b) in enumerate(r for r in runs(present) if r[1] - r[0] >= window):
        segment[a:b] = number
        for order in (1, 2, 3):
            derivatives[order - 1][a:b] = savgol_filter(
                filled[a:b], window, config.polyorder, deriv=order, delta=dt, axis=0, mode="interp"
            )
    filled[segment < 0] = np.nan
    return PointTrack(filled, *derivatives, measured=measured.copy(), segment=segment)


def equivalent_duration(velocity: np.ndarray, acceleration: np.ndarray) -> float:
    """A movement's time scale, s: the duration of the minimum-jerk reach whose velocity and
    acceleration energies have the same ratio, sqrt(12 sum|v|^2 / sum|a|^2), from velocity [K, 3]
    m/s and acceleration [K, 3] m/s^2. A minimum-jerk reach of duration D (Flash & Hogan 1985)
    integrates |v|^2 to 10/7 X^2/D and |a|^2 to 120/7 X^2/D^3, so it gets D; the same movement
    played k times slower gets k D. Infinite without acceleration."""
    energy = float(np.sum(acceleration**2))
    return float(np.sqrt(12.0 * np.sum(velocity**2) / energy)) if energy > 0 else float("inf")


def segment_bounds(track: PointTrack, at: int) -> tuple[int, int]:
    """(first, stop) grid positions of the segment that holds position ``at``, stop exclusive."""
    inside = np.flatnonzero(track.segment == track.segment[at])
    return int(inside[0]), int(inside[-1]) + 1


def movement_window(track: PointTrack, start: int, stop: int, dt: float, config: KinematicsConfig) -> int:
    """The Savitzky-Golay window, frames (odd), for the jerk of one movement (grid positions
    start:stop of one segment of ``track``): movement_jerk_fraction of its equivalent duration,
    at least the smoothing window, at most the segment. Why a window that follows the movement:
    an estimate's error, correlated in time, has power that the fixed window passes into a slow
    movement's jerk, while the movement itself needs far less bandwidth; a window that scales with
    the movement passes the same share of its spectrum whatever its speed, as LDLJ, dimensionless,
    is the same for a movement played slower (docs/kinematics.md, "The jerk of a slow movement")."""
    base = smoothing_window(config, dt)
    duration = equivalent_duration(track.velocity[start:stop], track.acceleration[start:stop])
    scaled = config.movement_jerk_fraction * duration / dt if config.movement_jerk_fraction > 0 else 0.0
    window = max(base, int(round(min(scaled, 1e9))))  # a movement without acceleration: the whole segment
    window += 1 - window % 2
    first, end = segment_bounds(track, start)
    return min(window, end - first - (1 - (end - first) % 2))


def movement_jerk(track: PointTrack, start: int, stop: int, dt: float, config: KinematicsConfig) -> np.ndarray:
    """[stop - start, 3] the jerk of one movement (grid positions start:stop of one segment of
    ``track``), m/s^3, through the window of :func:`movement_window`: the whole segment's
    Savitzky-Golay fit with that window, over the movement."""
    window = movement_window(track, start, stop, dt, config)
    if window <= smoothing_window(config, dt):
        return track.jerk[start:stop]
    # Fitting the movement and half a window either side (or up to the segment's end) gives the
    # whole segment's fit there; at least one window of samples, as the end fits need.
    first, end = segment_bounds(track, start)
    low, high = max(first, start - window // 2), min(end, stop + window // 2)
    high = min(end, max(high, low + window))
    low = max(first, min(low, high - window))
    jerk = savgol_filter(track.position[low:high], window, config.polyorder, deriv=3, delta=dt, axis=0, mode="interp")
    return jerk[start - low : stop - low]


def estimated_noise_sigma(position: np.ndarray, measured: np.ndarray, dt: float, config: KinematicsConfig) -> float:
    """The white measurement noise (m, per axis) that the Savitzky-Golay residual of one point
    implies: for a fit that reproduces the motion, the residual of white noise of variance s^2
    has variance s^2 (1 - h0), h0 the fit's weight on the centre sample. 0 without a segment."""
    window = smoothing_window(config, dt)
    h0 = np.linalg.pinv(np.vander(np.arange(window) - window // 2, config.polyorder + 1, increasing=True))[0, window // 2]
    residuals = []
    for a, b in runs(measured):
        if b - a >= window:
            fitted = savgol_filter(position[a:b], window, config.polyorder, axis=0, mode="interp")
            residuals.append((position[a:b] - fitted)[window // 2 : b - a - window // 2])
    if not residuals:
        return 0.0
    residual = np.concatenate(residuals)
    if residual.size == 0:
        return 0.0
    return float(np.sqrt(np.mean(residual**2) / (1.0 - h0)))
