"""The scene: a surgeon's two articulated hands above the site and the tools they hold.

Finger flexion and abduction change smoothly within anatomical limits; the wrists follow
band-limited random trajectories and orientations, with optional fast reaching strokes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import axis_angle_to_matrix
from ..skeleton import BONES, DEFAULT_BONE_LENGTHS, FINGERTIPS, NUM_JOINTS, articulated_hand
from .room import SITE
from .shared import PALM_DOWN


@dataclass
class SceneModel:
    """How the hands move and what they hold."""

    wrist_speed: float = 0.15
    """Typical (RMS) wrist speed, m/s."""
    wrist_range: float = 0.08
    """Typical excursion of each wrist around its working position, m."""
    reach_rate: float = 0.0
    """Fast reaching moves per second per hand (minimum-jerk strokes)."""
    reach_peak_speed: float = 1.0
    """Peak speed of a reaching move, m/s."""
    rotation_range_deg: float = 25.0
    """Typical wrist rotation about each axis, degrees."""
    articulation: float = 0.6
    """Finger motion: 0 keeps the pose fixed, 1 sweeps the full anatomical range."""
    articulation_rate: float = 0.4
    """Typical frequency of finger motion, Hz."""
    tool_radius: float = 0.0
    """Radius of the tool each hand holds (a capsule from the thumb-index grip), m; 0 = none."""
    tool_length: float = 0.0
    hand_scale_spread: float = 0.08
    """Per-hand random scale of the adult default bone lengths (standard deviation)."""
    bone_variation: float = 0.0
    """Frame-to-frame variation of each bone's length (relative standard deviation): the
    joint centres a real keypoint detector marks are not a rigid skeleton's, they slide with the
    skin as the finger bends and the hand turns, so its triangulated bones stretch and shrink by
    a few per cent. Each bone's length follows its own band-limited wave (about BONE_VARIATION_HZ
    on the scene's clock); the truth is those joint centres, as a detector's keypoints aim at
    them. 0 (every level's): rigid bones."""


# Anatomical flexion ranges (radians) per finger and joint: [5, 3] lower and upper.
_FLEX_LOW = np.radians([[0, 0, 0], [-10, 0, 0], [-10, 0, 0], [-10, 0, 0], [-10, 0, 0]])
_FLEX_HIGH = np.radians([[45, 55, 80], [85, 100, 75], [90, 105, 80], [90, 105, 75], [90, 100, 75]])
_ABDUCTION = np.radians([15, 12, 6, 8, 15])


def _smooth_noise(rng, n: int, fps: float, rate_hz: float, dims: int) -> np.ndarray:
    """[n, dims] band-limited noise of unit RMS: a sum of sinusoids around ``rate_hz``."""
    t = np.arange(n)[:, None] / fps
    out = np.zeros((n, dims))
    for _ in range(6):
        freq = rate_hz * rng.uniform(0.3, 1.7, dims)
        out += np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi, dims))
    return out / np.sqrt(3.0)  # 6 unit sinusoids: RMS sqrt(6 / 2)


def _reach_strokes(rng, n: int, fps: float, rate: float, peak_speed: float) -> np.ndarray:
    """[n, 3] displacement from fast out-and-back reaching moves (minimum-jerk profile)."""
    out = np.zeros((n, 3))
    if rate <= 0:
        return out
    t = np.arange(n) / fps
    starts = np.flatnonzero(rng.random(n) < rate / fps)
    busy_until = -1.0
    for start in starts:
        duration = rng.uniform(0.3, 0.6)
        if t[start] < busy_until:
            continue  # one stroke at a time: strokes never add up to a faster one
        busy_until = t[start] + 2.5 * duration
        # A minimum-jerk stroke of distance D over T peaks at 1.875 D / T.
        distance = peak_speed * duration / 1.875
        direction = rng.normal(0, 1, 3)
        direction[2] *= 0.5
        direction /= np.linalg.norm(direction)
        tau = (t - t[start]) / duration
        there = np.clip(tau, 0, 1)
        back = np.clip(tau - 1.5, 0, 1)  # hold for half a stroke, then return
        profile = lambda s: 10 * s**3 - 15 * s**4 + 6 * s**5  # noqa: E731
        out += (profile(there) - profile(back))[:, None] * distance * direction
    return out


# The typical frequency (Hz, on the scene's clock) of the bones' variation: it follows the pose,
# about as fast as fingers and wrists turn.
BONE_VARIATION_HZ = 0.5
# The bones' variation draws from its own generator, so a scene without it is the same as before.
_BONE_VARIATION_SEED = 6_700_417


# Hand frame -> world for a working pose: palm down, fingers pointing across the table (+y) and
# slightly down towards the site.
_WORK_POSE = axis_angle_to_matrix(np.array([np.radians(-25.0), 0.0, 0.0])) @ PALM_DOWN


@dataclass
class HandsTruth:
    joints: np.ndarray  # [T, 2, 21, 3]
    tools: np.ndarray  # [T, 2, 2, 3] each hand's tool segment (NaN when no tool)
    bone_lengths: np.ndarray  # [2, 20] each hand's (its bones' mean lengths with bone_variation)


def surgeon_hands(n_frames: int, scene: SceneModel, fps: float = 30.0, seed: int = 0, speed: float = 1.0) -> HandsTruth:
    """A surgeon's left and right hands over the site, and the tools they hold.

    speed: the scene's clock rate: every motion (wrists, reaches, rotations, fingers) runs this
    many times as fast as ``scene`` says (2: twice as fast; 0.5: half as fast)."""
    rng = np.random.default_rng(seed)
    fps = fps / speed  # frames on the scene's own clock: speed times as far apart
    joints = np.zeros((n_frames, 2, NUM_JOINTS, 3))
    tools = np.full((n_frames, 2, 2, 3), np.nan)
    lengths = np.zeros((2, len(BONES)))
    variation_rng = np.random.default_rng(seed + _BONE_VARIATION_SEED)
    for h, side in enumerate(("left", "right")):
        lengths[h] = DEFAULT_BONE_LENGTHS * np.exp(rng.normal(0.0, scene.hand_scale_spread))
        home = SITE + np.array([-0.13 if side == "left" else 0.13, -0.08, 0.08])
        # The noise's RMS speed is 2 pi f A for a sinusoid of amplitude A at f: choose f.
        rate = scene.wrist_speed / (2 * np.pi * max(scene.wrist_range, 1e-6))
        wrist = home + scene.wrist_range * _smooth_noise(rng, n_frames, fps, rate, 3) * [1.0, 1.0, 0.6]
        wrist += _reach_strokes(rng, n_frames, fps, scene.reach_rate, scene.reach_peak_speed)
        rotation = np.radians(scene.rotation_range_deg) * _smooth_noise(rng, n_frames, fps, 0.5 * rate + 0.05, 3)
        R = _WORK_POSE @ axis_angle_to_matrix(rotation)
        # Fingers: a smooth random walk inside the anatomical ranges; each finger has its own rhythm.
        wave = 0.5 + 0.5 * np.tanh(_smooth_noise(rng, n_frames, fps, scene.articulation_rate, 15))
        rest = rng.uniform(0.15, 0.35, 15)
        amount = rest + scene.articulation * (wave - rest)
        flexion = _FLEX_LOW.reshape(-1) + amount * (_FLEX_HIGH - _FLEX_LOW).reshape(-1)
        abduction = _ABDUCTION * scene.articulation * np.tanh(_smooth_noise(rng, n_frames, fps, scene.articulation_rate, 5))
        stretch = np.ones((n_frames, len(BONES)))
        if scene.bone_variation > 0:
            stretch += scene.bone_variation * _smooth_noise(variation_rng, n_frames, fps, BONE_VARIATION_HZ, len(BONES))
        for i in range(n_frames):
            local = articulated_hand(side, flexion[i].reshape(5, 3), abduction[i], lengths[h] * stretch[i])
            joints[i, h] = local @ R[i].T + wrist[i]
        if scene.tool_radius > 0 and scene.tool_length > 0:
            grip = 0.5 * (joints[:, h, FINGERTIPS[0]] + joints[:, h, FINGERTIPS[1]])
            pointing = joints[:, h, 8] - joints[:, h, 5]
            pointing /= np.linalg.norm(pointing, axis=-1, keepdims=True)
            tools[:, h, 0] = grip - 0.3 * scene.tool_length * pointing
            tools[:, h, 1] = grip + 0.7 * scene.tool_length * pointing
    return HandsTruth(joints, tools, lengths)
