"""The per-frame series the report plots and animates, from the same trajectories and the same
segmentation as the metrics (estimators/kinematics): a movement marked on the page's timeline is
one counted by ``movement_count``, an idle period one summed by ``idle_time``.

Long recordings are thinned for the page: at most :data:`MAX_SAMPLES` samples per series (every
k-th grid frame); the movement and idle periods are in seconds from the full-rate series, and the
metrics are always computed at the full rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handgraph.clients.rendering import hand_colour
from handgraph.estimators.kinematics import KinematicsConfig
from handgraph.estimators.kinematics.motion import grip_aperture, movements
from handgraph.estimators.kinematics.trajectory import point_track, poses_on_grid, runs
from handgraph.estimators.types import HandSlot, Poses, hand_names

MAX_SAMPLES = 3000  # per series on the page: keeps an hour-long recording's page a few MB
WRIST = 0
DECIMALS = 4  # 0.1 mm, 0.1 mm/s: below what any estimate resolves

# Hand colours: the first person's are rendering.py's (the overlays' colours); further people get
# their own pair, so that two left hands are told apart in the plots.
OTHER_PEOPLE = (("#3b82f6", "#1e3a8a"), ("#10b981", "#065f46"), ("#a855f7", "#581c87"))


@dataclass(frozen=True)
class HandProfile:
    """One hand's series on the report's time axis (``Profiles.times``, K samples).

    speed: [K] wrist speed, m/s (None outside segments); aperture: [K] thumb tip to index tip, m
    (None where not seen); joints: [K] each [21 x 3] m, flattened (None where the hand is not
    seen); movements, idle: [(start_s, end_s)] of the whole recording at full rate.
    """

    name: str
    slot: HandSlot
    colour: str
    speed: list
    aperture: list
    joints: list
    movements: list[tuple[float, float]]
    idle: list[tuple[float, float]]


@dataclass(frozen=True)
class Profiles:
    times: list[float]  # [K] s
    frames: list[int]  # [K] frame numbers
    fps: float
    hands: list[HandProfile]


def colour_of(slot: HandSlot, people: list) -> str:
    """The hand's colour as #rrggbb."""
    rank = people.index(slot.person)
    if rank == 0:
        b, g, r = hand_colour(slot.side).bgr
        return f"#{r:02x}{g:02x}{b:02x}"
    pair = OTHER_PEOPLE[(rank - 1) % len(OTHER_PEOPLE)]
    return pair[0] if slot.side == "left" else pair[1]


def _rounded(values: np.ndarray) -> list:
    """JSON-ready floats (None for NaN), rounded to DECIMALS."""
    return [None if not math.isfinite(v) else round(float(v), DECIMALS) for v in values]


def _periods(ranges: list[tuple[int, int]], times: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """[(start_s, end_s)] of grid ranges [(start, stop)] (stop exclusive) on the grid of ``times`` [N]."""
    return [(round(float(times[a]), 6), round(float(times[b - 1] + dt), 6)) for a, b in ranges]


def profiles(poses: Poses, config: KinematicsConfig, max_samples: int = MAX_SAMPLES) -> Profiles:
    """The series of every hand of ``poses``, thinned to at most ``max_samples`` samples
    (KinematicsError for poses the metrics refuse)."""
    on = poses_on_grid(poses, config)
    grid, joints, measured = on.grid, on.joints, on.measured  # [N, H, 21, 3], [N, H, 21] on the grid
    times = grid.times
    step = max(1, math.ceil(grid.size / max_samples))
    shown = np.arange(0, grid.size, step)
    people = list(dict.fromkeys(slot.person for slot in poses.hands))
    hands = []
    for h, (slot, name) in enumerate(zip(poses.hands, hand_names(poses.hands))):
        track = point_track(joints[:, h, WRIST], measured[:, h, WRIST], grid.dt, config)
        speed = track.speed
        found = movements(speed, track.in_segment, grid.dt, config)  # kept apart: two may touch
        idle = track.in_segment & (np.nan_to_num(speed, nan=np.inf) < config.idle_speed)
        seen = np.any(measured[:, h], axis=-1)
        hand_joints = [_rounded(joints[k, h].ravel()) if seen[k] else None for k in shown]
        hands.append(
            HandProfile(
                name, slot, colour_of(slot, people), _rounded(speed[shown]), _rounded(grip_aperture(joints[shown, h])),
                hand_joints, _periods(found, times, grid.dt), _periods(runs(idle), times, grid.dt),
            )
        )  # fmt: skip
    frames = (int(poses.frames[0]) + shown).tolist()
    return Profiles([round(float(t), 6) for t in times[shown]], frames, grid.fps, hands)
