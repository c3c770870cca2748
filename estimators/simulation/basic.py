"""A basic simulator: synthetic rigs, hand motion and detections with known truth, deterministic
from a seed.

A compact simulator for tests and benchmarks of the estimators: a ring of cameras around a
table, two articulated hands moving smoothly above it, and a simple detector error model
(Gaussian pixel noise, gross outliers, per-view dropouts). The demanding one, with occlusion and
a realistic detector, is :mod:`.operating_room`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera, Rig
from ..geometry import axis_angle_to_matrix
from ..skeleton import NUM_JOINTS, articulated_hand
from ..types import Detections, HandSlot
from .shared import PALM_DOWN, random_offsets


def ring_rig(
    n_cameras: int = 12,
    radius: float = 1.5,
    height: float = 1.6,
    target=(0.0, 0.0, 1.0),
    size: tuple[int, int] = (2160, 3840),
    focal_px: float = 2200.0,
    dist=(),
) -> Rig:
    """Cameras evenly spaced on a circle, all looking at ``target`` (4K portrait by default)."""
    cameras = []
    for i in range(n_cameras):
        angle = 2.0 * np.pi * i / n_cameras
        # Alternate heights a little so no two cameras are coplanar with the target.
        eye = (radius * np.cos(angle), radius * np.sin(angle), height + 0.15 * (i % 2))
        cameras.append(Camera.look_at(f"cam{i:02d}", eye, target, focal_px=focal_px, size=size, dist=dist))
    return Rig(tuple(cameras))


@dataclass
class SimulatedSequence:
    """Truth and detections of one simulated sequence. truth: [T, H, 21, 3] metres."""

    rig: Rig
    truth: np.ndarray
    detections: Detections
    hands: tuple[HandSlot, ...]


def hand_motion(
    n_frames: int,
    fps: float = 30.0,
    seed: int = 0,
    centre=(0.0, 0.0, 1.0),
    amplitude: float = 0.08,
    speed: float = 1.0,
    articulation: float = 1.0,
) -> np.ndarray:
    """[T, 2, 21, 3] a left and a right hand moving and flexing smoothly around ``centre``.

    amplitude: metres of wrist excursion; speed: scales every frequency; articulation: scales
    the finger flexion range (0 keeps the hands rigid).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    out = np.zeros((n_frames, 2, NUM_JOINTS, 3))
    for h, side in enumerate(("left", "right")):
        offset = np.array([(-0.18 if side == "left" else 0.18), 0.0, 0.0]) + np.asarray(centre)
        freqs = speed * rng.uniform(0.2, 0.6, size=3)
        phases = rng.uniform(0, 2 * np.pi, size=3)
        wrist = offset + amplitude * np.sin(2 * np.pi * freqs * t[:, None] + phases)
        rot_freq = speed * rng.uniform(0.1, 0.4, size=3)
        rot_phase = rng.uniform(0, 2 * np.pi, size=3)
        tilt = np.array([0.4, 0.3, 0.5]) * np.sin(2 * np.pi * rot_freq * t[:, None] + rot_phase)
        R = PALM_DOWN @ axis_angle_to_matrix(tilt)
        flex_freq = speed * rng.uniform(0.2, 0.8, size=(5, 1))
        flex_phase = rng.uniform(0, 2 * np.pi, size=(5, 1))
        for i in range(n_frames):
            wave = 0.5 + 0.5 * np.sin(2 * np.pi * flex_freq[:, 0] * t[i] + flex_phase[:, 0])
            flexion = articulation * wave[:, None] * np.radians([[30.0, 40.0, 20.0]])
            flexion[0] = articulation * wave[0] * np.radians([10.0, 20.0, 25.0])
            abduction = articulation * np.radians(5.0) * (wave - 0.5)
            local = articulated_hand(side, flexion, abduction)
            out[i, h] = local @ R[i].T + wrist[i]
    return out


def observe(
    rig: Rig,
    truth: np.ndarray,
    fps: float = 30.0,
    noise_px: float = 1.0,
    outlier_fraction: float = 0.0,
    outlier_px: tuple[float, float] = (40.0, 200.0),
    dropout: float = 0.0,
    seed: int = 0,
    hands: tuple[HandSlot, ...] = (HandSlot("left"), HandSlot("right")),
    frames: np.ndarray | None = None,
    times: np.ndarray | None = None,
) -> Detections:
    """Detections of ``truth`` [T, H, 21, 3] seen through ``rig``.

    Every observation gets Gaussian noise of ``noise_px`` and confidence in [0.7, 1]; a fraction
    ``outlier_fraction`` is displaced by 40-200 px yet keeps a high confidence (a confident
    detector mistake); a fraction ``dropout`` is missing, and so is anything off the image.
    """
    rng = np.random.default_rng(seed + 1_000_003)
    T, H = truth.shape[:2]
    pixels = np.moveaxis(rig.project(truth), 0, 1)  # [T, C, H, 21, 2]
    pixels = pixels + rng.normal(0.0, noise_px, pixels.shape)
    confidence = rng.uniform(0.7, 1.0, pixels.shape[:-1])
    if outlier_fraction > 0:
        gross = rng.random(pixels.shape[:-1]) < outlier_fraction
        shift = random_offsets(rng, pixels.shape[:-1], outlier_px)
        pixels = np.where(gross[..., None], pixels + shift, pixels)
    missing = rng.random(pixels.shape[:-1]) < dropout
    sizes = np.array([c.size for c in rig.cameras], dtype=np.float64)  # [C, 2]
    inside = np.all((pixels >= -0.5) & (pixels <= sizes[None, :, None, None, :] - 0.5), axis=-1)
    missing |= ~inside | ~np.all(np.isfinite(pixels), axis=-1)
    pixels[missing] = np.nan
    confidence[missing] = 0.0
    frames = np.arange(T) if frames is None else np.asarray(frames)
    times = frames / fps if times is None else np.asarray(times)
    return Detections(pixels, confidence, frames, times, rig.names, hands)


def simulate(
    n_frames: int = 100,
    n_cameras: int = 12,
    fps: float = 30.0,
    noise_px: float = 1.0,
    outlier_fraction: float = 0.0,
    dropout: float = 0.0,
    seed: int = 0,
    **rig_options,
) -> SimulatedSequence:
    """A ring rig, two moving hands and their detections in one call."""
    rig = ring_rig(n_cameras, **rig_options)
    truth = hand_motion(n_frames, fps=fps, seed=seed)
    detections = observe(
        rig, truth, fps=fps, noise_px=noise_px, outlier_fraction=outlier_fraction, dropout=dropout, seed=seed
    )
    return SimulatedSequence(rig, truth, detections, detections.hands)
