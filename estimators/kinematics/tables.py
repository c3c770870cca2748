"""Motion metrics of a whole Poses: per person, hand and point, over the whole recording and
over windows, with confidence intervals; and the per-frame kinematics table.

The metrics of one draw of the joints are :func:`recording_metrics`; :func:`kinematics` runs it
on the estimate and on ``config.resamples`` draws of its measurement noise (uncertainty.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..io.records import TIME_DECIMALS
from ..skeleton import FINGERTIPS, JOINT_NAMES
from ..types import HandSlot, Poses, hand_labels, hand_names
from . import motion
from .config import KinematicsConfig, KinematicsError
from .trajectory import PointTrack, TimeGrid, movement_jerk, on_grid, point_track, poses_on_grid, smoothing_window
from .uncertainty import UNBOUNDED, Range, confidence_intervals, noise_draws

WRIST = 0
POINTS = (WRIST, *(int(j) for j in FINGERTIPS))  # wrist and fingertips: the points with trajectory metrics

NON_NEGATIVE, COUNT = Range(0.0), Range(0.0, integer=True)
ANGLE = Range(0.0, float(np.pi))  # between two bones: 0 straight, pi folded back
# Every metric: its unit (SI; "1" dimensionless, "count" a number of events) and the values it can
# take, which its confidence interval keeps to (uncertainty.ranged_interval). docs/kinematics.md.
METRICS = {
    "duration": ("s", NON_NEGATIVE),
    "path_length": ("m", NON_NEGATIVE),
    "economy_of_motion": ("1", Range(1.0)),  # a path is no shorter than its net displacement
    "working_volume_hull": ("m^3", NON_NEGATIVE),
    "working_volume_ellipsoid": ("m^3", NON_NEGATIVE),
    "depth_range": ("m", NON_NEGATIVE),
    "mean_speed": ("m/s", NON_NEGATIVE),
    "peak_speed": ("m/s", NON_NEGATIVE),
    "rms_acceleration": ("m/s^2", NON_NEGATIVE),
    "rms_jerk": ("m/s^3", NON_NEGATIVE),
    "movement_count": ("count", COUNT),
    "idle_time": ("s", NON_NEGATIVE),
    "ldlj": ("1", UNBOUNDED),  # the log of a positive figure
    "sparc": ("1", Range(high=-1.0)),  # an arc over a unit of frequency is at least 1 long
    "ldlj_movement_mean": ("1", UNBOUNDED),
    "sparc_movement_mean": ("1", Range(high=-1.0)),
    "tremor_band_power": ("1", Range(0.0, 1.0)),  # a share of the spectrum's power
    "grip_aperture_mean": ("m", NON_NEGATIVE),
    "grip_aperture_range": ("m", NON_NEGATIVE),
    "grip_cycles": ("count", COUNT),
    "flexion_mean": ("rad", ANGLE),
    "flexion_range": ("rad", ANGLE),
    "speed_correlation": ("1", Range(-1.0, 1.0)),
    "both_moving_time": ("s", NON_NEGATIVE),
    "inter_hand_distance_mean": ("m", NON_NEGATIVE),
    "path_length_ratio": ("1", NON_NEGATIVE),
}
UNITS = {metric: unit for metric, (unit, _) in METRICS.items()}
RANGES = {metric: bounds for metric, (_, bounds) in METRICS.items()}
# Times within a window are also at most a time of that row's window (row_ranges): idle time the
# wrist's duration there (the same samples), both hands moving the window's length.
TIME_WITHIN = {"idle_time": "duration", "both_moving_time": "window"}
BOTH_HANDS = "both"  # the hand column of the bimanual metrics


@dataclass(frozen=True)
class MetricRow:
    """One row of the tidy metrics table (columns in this order; docs/kinematics.md)."""

    person: int | None
    hand: str
    point: str
    window_start_s: float
    window_end_s: float
    metric: str
    value: float
    ci_low: float
    ci_high: float
    unit: str


METRIC_COLUMNS = tuple(MetricRow.__dataclass_fields__)


@dataclass
class Kinematics:
    """The metrics of a Poses. rows: the tidy table; notes: what was left out and why (one line
    each); uncertainty: how the confidence intervals were made."""

    rows: list[MetricRow]
    notes: list[str] = field(default_factory=list)
    uncertainty: str = ""


@dataclass(frozen=True)
class Window:
    start_s: float
    end_s: float
    mask: np.ndarray  # [N] grid positions in the window


def windows(grid: TimeGrid, config: KinematicsConfig) -> list[Window]:
    """The whole recording first, then windows of window_s every window_step_s (the last one cut
    at the recording's end)."""
    times = grid.times
    end = grid.start + grid.size * grid.dt
    found = [Window(_seconds(grid.start), _seconds(end), np.ones(grid.size, dtype=bool))]
    step = config.window_step_s or config.window_s
    start = grid.start
    while start < end - 1e-9:
        stop = min(start + config.window_s, end)
        found.append(Window(_seconds(start), _seconds(stop), (times >= start - 1e-9) & (times < stop - 1e-9)))
        if stop >= end:
            break
        start += step
    return found


def _seconds(time: float) -> float:
    """A window bound rounded to the microsecond (the times of the poses files)."""
    return round(time, TIME_DECIMALS)


def _point_metrics(track: PointTrack, mask: np.ndarray, dt: float, config: KinematicsConfig, wrist: bool, tremor: bool) -> dict:
    """The metrics of one point over the grid positions of ``mask`` that lie in a segment."""
    mask = mask & track.in_segment
    speed = track.speed
    if not np.any(mask):
        return {}
    length = motion.path_length(speed, mask, dt)
    values = {
        "path_length": length,
        "economy_of_motion": motion.economy_of_motion(length, track.position, mask),
        "mean_speed": float(np.mean(speed[mask])),
        "peak_speed": float(np.max(speed[mask])),
        "rms_acceleration": motion.rms(track.acceleration, mask),
        "rms_jerk": motion.rms(track.jerk, mask),
    }
    found = motion.movements(speed, mask, dt, config)
    # Smoothness is defined per movement (docs/kinematics.md), each movement's jerk from a window on its own time scale.
    ldljs = [motion.ldlj(movement_jerk(track, a, b, dt, config), speed[a:b], dt) for a, b in found]
    sparcs = [motion.sparc(speed[a:b], dt, config) for a, b in found]
    if found:  # the duration-weighted mean over the movements
        weights = np.array([b - a for a, b in found], dtype=np.float64)
        values["ldlj"] = float(np.average(ldljs, weights=weights))
        values["sparc"] = float(np.average(sparcs, weights=weights))
    if wrist:
        points = track.position[mask]
        values.update(
            duration=float(np.sum(mask) * dt),
            working_volume_hull=motion.hull_volume(points),
            working_volume_ellipsoid=motion.ellipsoid_volume(points),
            depth_range=motion.depth_range(points),
            movement_count=float(len(found)),
            idle_time=motion.idle_time(speed, mask, dt, config),
            ldlj_movement_mean=float(np.mean(ldljs)) if found else float("nan"),
            sparc_movement_mean=float(np.mean(sparcs)) if found else float("nan"),
        )  # fmt: skip
        if tremor:
            values["tremor_band_power"] = motion.tremor_band_power(track.position, mask & track.measured, dt, config)
    return values


def _shape_metrics(joints: np.ndarray, mask: np.ndarray, config: KinematicsConfig) -> dict:
    """Hand-shape metrics over ``mask``: {(point, metric): value}. joints: [N, 21, 3] (NaN missing)."""
    values = {}
    aperture = motion.grip_aperture(joints)
    seen = mask & np.isfinite(aperture)
    if np.any(seen):
        values["thumb_index", "grip_aperture_mean"] = float(np.mean(aperture[seen]))
        values["thumb_index", "grip_aperture_range"] = float(np.ptp(aperture[seen]))
        values["thumb_index", "grip_cycles"] = float(motion.aperture_cycles(aperture, mask, config))
    for name, angle in motion.flexion_angles(joints).items():
        seen = mask & np.isfinite(angle)
        if np.any(seen):
            values[name, "flexion_mean"] = float(np.mean(angle[seen]))
            low, high = np.percentile(angle[seen], [5, 95])
            values[name, "flexion_range"] = float(high - low)
    return values


def _bimanual_metrics(left: PointTrack, right: PointTrack, mask: np.ndarray, dt: float, config: KinematicsConfig) -> dict:
    """Metrics of a person's two wrists over the positions of ``mask`` where both are in a segment."""
    both = mask & left.in_segment & right.in_segment
    if np.sum(both) < 2:
        return {}
    vl, vr = left.speed[both], right.speed[both]
    correlation = float(np.corrcoef(vl, vr)[0, 1]) if np.std(vl) > 0 and np.std(vr) > 0 else float("nan")
    length_right = motion.path_length(right.speed, both, dt)
    return {
        "speed_correlation": correlation,
        "both_moving_time": float(np.sum((vl >= config.idle_speed) & (vr >= config.idle_speed)) * dt),
        "inter_hand_distance_mean": float(np.mean(np.linalg.norm(left.position[both] - right.position[both], axis=-1))),
        "path_length_ratio": motion.path_length(left.speed, both, dt) / length_right if length_right > 0 else float("nan"),
    }


def recording_metrics(
    joints: np.ndarray, measured: np.ndarray, hands: tuple[HandSlot, ...], grid: TimeGrid, spans: list[Window],
    config: KinematicsConfig, tremor: bool,
) -> dict[tuple, float]:  # fmt: skip
    """Every metric of one draw of the joints, {(person, hand, point, window, metric): value}.
    joints: [N, H, 21, 3] m on the grid (NaN missing); measured: [N, H, 21]."""
    values: dict[tuple, float] = {}
    wrists: dict[int, PointTrack] = {}
    for h, (slot, label) in enumerate(zip(hands, hand_labels(hands))):
        tracks = {j: point_track(joints[:, h, j], measured[:, h, j], grid.dt, config) for j in POINTS}
        wrists[h] = tracks[WRIST]
        for w, span in enumerate(spans):
            for j, track in tracks.items():
                for metric, value in _point_metrics(track, span.mask, grid.dt, config, j == WRIST, tremor).items():
                    values[slot.person, label, JOINT_NAMES[j], w, metric] = value
            for (point, metric), value in _shape_metrics(joints[:, h], span.mask, config).items():
                values[slot.person, label, point, w, metric] = value
    for person, (left, right) in _hand_pairs(hands).items():
        for w, span in enumerate(spans):
            for metric, value in _bimanual_metrics(wrists[left], wrists[right], span.mask, grid.dt, config).items():
                values[person, BOTH_HANDS, "wrist", w, metric] = value
    return values


def _hand_pairs(hands: tuple[HandSlot, ...]) -> dict[int | None, tuple[int, int]]:
    """{person: (left hand index, right hand index)} for each person with exactly one hand of each side."""
    pairs = {}
    for person in dict.fromkeys(slot.person for slot in hands):
        left = [h for h, s in enumerate(hands) if s.person == person and s.side == "left"]
        right = [h for h, s in enumerate(hands) if s.person == person and s.side == "right"]
        if len(left) == 1 and len(right) == 1:
            pairs[person] = (left[0], right[0])
    return pairs


def _gap_notes(measured: np.ndarray, hands: tuple[HandSlot, ...], grid: TimeGrid, config: KinematicsConfig) -> list[str]:
    """One line per hand whose wrist trajectory is split by gaps or too short for any metric."""
    notes = []
    for h, name in enumerate(hand_names(hands)):
        seen = measured[:, h, WRIST]
        track = point_track(np.where(seen[:, None], 0.0, np.nan), seen, grid.dt, config)
        segments = int(track.segment.max()) + 1
        if segments == 0:
            notes.append(
                f"{name}: no stretch of {smoothing_window(config, grid.dt)} frames without a gap longer than "
                f"{config.max_gap_s:g} s; its trajectory metrics are left out"
            )
        elif segments > 1:
            notes.append(f"{name}: {segments} segments (gaps longer than {config.max_gap_s:g} s are not bridged)")
    return notes


def _still_notes(estimate: dict, hands: tuple[HandSlot, ...], config: KinematicsConfig) -> list[str]:
    """One line per hand whose wrist has a trajectory but no movement in the whole recording (window 0)."""
    return [
        f"{name}: no movement (the wrist never above {config.movement_on_speed:g} m/s for {config.min_movement_s:g} s); "
        "ldlj and sparc, defined per movement, are left out"
        for slot, label, name in zip(hands, hand_labels(hands), hand_names(hands))
        if (slot.person, label, "wrist", 0, "path_length") in estimate and (slot.person, label, "wrist", 0, "ldlj") not in estimate
    ]


@dataclass
class MetricDraws:
    """The metrics of a Poses' estimate and of each noise draw, before intervals: estimate and
    each of samples {(person, hand, point, window, metric): value} (:func:`recording_metrics`);
    spans: the windows indexed by the keys; notes and uncertainty as in :class:`Kinematics`."""

    estimate: dict[tuple, float]
    samples: list[dict[tuple, float]]
    spans: list[Window]
    notes: list[str]
    uncertainty: str


def metric_draws(poses: Poses, config: KinematicsConfig = KinematicsConfig(), progress: Callable[[int], None] | None = None) -> MetricDraws:
    """Every metric of ``poses`` and of config.resamples draws of its noise (uncertainty.py);
    ``progress(n)`` is called after each draw. Raises KinematicsError for poses it cannot use."""
    on = poses_on_grid(poses, config)
    grid, joints, measured = on.grid, on.joints, on.measured
    spans = windows(grid, config)
    notes = _gap_notes(measured, poses.hands, grid, config)
    try:
        motion.check_tremor_rate(grid.dt, config)
        tremor = True
    except KinematicsError as error:
        tremor = False
        notes.append(f"tremor_band_power left out: {error}")
    estimate = recording_metrics(joints, measured, poses.hands, grid, spans, config, tremor)
    notes += _still_notes(estimate, poses.hands, config)
    covariance = None if poses.covariance is None else on_grid(poses.covariance, grid, np.nan)
    # Each row's lags refer to the file's previous rows; on the grid they follow their row, and a
    # grid position without a frame (NaN) restarts the draws' chain there.
    lag_covariance = None if poses.lag_covariance is None else on_grid(poses.lag_covariance, grid, np.nan)
    draws, uncertainty = noise_draws(joints, measured, covariance, grid.dt, config, lag_covariance)
    if poses.smoothing_bias is not None:
        uncertainty = f"metrics of the debiased estimate (joints - smoothing_bias, batch's covariance_kind 'debiased'); {uncertainty}"
    samples = []
    for k, noise in enumerate(draws):
        samples.append(recording_metrics(joints + noise, measured, poses.hands, grid, spans, config, tremor))
        if progress is not None:
            progress(k + 1)
    return MetricDraws(estimate, samples, spans, notes, uncertainty)


def row_ranges(estimate: dict[tuple, float], spans: list[Window]) -> dict[tuple, Range]:
    """{key: the values its metric can take there} for the keys of ``estimate``: RANGES, the
    times of TIME_WITHIN capped at their window's."""
    ranges = {}
    for key in estimate:
        person, hand, _, w, metric = key
        bounds = RANGES[metric]
        cap = TIME_WITHIN.get(metric)
        if cap == "duration":
            bounds = Range(bounds.low, estimate.get((person, hand, "wrist", w, "duration"), bounds.high))
        elif cap == "window":
            bounds = Range(bounds.low, spans[w].end_s - spans[w].start_s)
        ranges[key] = bounds
    return ranges


def kinematics(poses: Poses, config: KinematicsConfig = KinematicsConfig(), progress: Callable[[int], None] | None = None) -> Kinematics:
    """Every metric of ``poses`` with its confidence interval, each within the metric's range
    (row_ranges). ``progress(n)`` is called after each of the config.resamples noise draws. Raises
    KinematicsError for poses it cannot use."""
    found = metric_draws(poses, config, progress)
    ranges = row_ranges(found.estimate, found.spans)
    intervals = confidence_intervals(found.estimate, found.samples, config.confidence, ranges)
    rows = []
    for key, value in found.estimate.items():
        person, hand, point, w, metric = key
        span = found.spans[w]
        rows.append(MetricRow(person, hand, point, span.start_s, span.end_s, metric, value, *intervals[key], UNITS[metric]))
    return Kinematics(rows, found.notes, found.uncertainty)


def frame_table(poses: Poses, config: KinematicsConfig = KinematicsConfig()) -> dict[str, list]:
    """The per-frame kinematics table, column by column: one row per grid frame and hand with
    the hand seen at that frame; for each of the wrist and fingertips its position (m), velocity
    (m/s), speed (m/s) and whether it was estimated at that frame (valid); the grip aperture (m)
    and the flexion angles (rad). Velocities are NaN outside segments."""
    on = poses_on_grid(poses, config)
    grid, joints, measured = on.grid, on.joints, on.measured
    frames = poses.frames[0] + np.arange(grid.size)
    table: dict[str, list] = {name: [] for name in ("frame", "time", "person", "hand")}
    for h, (slot, label) in enumerate(zip(poses.hands, hand_labels(poses.hands))):
        seen = np.any(measured[:, h], axis=-1)
        table["frame"] += frames[seen].tolist()
        table["time"] += grid.times[seen].tolist()
        table["person"] += [slot.person] * int(seen.sum())
        table["hand"] += [label] * int(seen.sum())
        for j in POINTS:
            track = point_track(joints[:, h, j], measured[:, h, j], grid.dt, config)
            name = JOINT_NAMES[j]
            for axis, column in enumerate("xyz"):
                table.setdefault(f"{name}_{column}", []).extend(joints[seen, h, j, axis].tolist())
            for axis, column in enumerate("xyz"):
                table.setdefault(f"{name}_v{column}", []).extend(track.velocity[seen, axis].tolist())
            table.setdefault(f"{name}_speed", []).extend(track.speed[seen].tolist())
            table.setdefault(f"{name}_valid", []).extend(measured[seen, h, j].tolist())
        table.setdefault("grip_aperture", []).extend(motion.grip_aperture(joints[:, h])[seen].tolist())
        for name, angle in motion.flexion_angles(joints[:, h]).items():
            table.setdefault(f"{name}_flexion", []).extend(angle[seen].tolist())
    return table


