"""A simulated operating room at the published complexity levels, deterministic from a seed.

The published evaluation used a real surgical dataset that is not released; this simulator is
built to be as demanding, and to be fitted to a user's own detector. It has three parts, each a
dataclass of documented parameters (docs/simulation.md lists them all):

- the rig (:func:`operating_room_rig`): 12 GoPro-class cameras, 4K portrait (2160 x 3840),
  30 fps; 4 far-field cameras high on the walls about 3 m from the surgical site and 8
  near-field cameras about 1.2 m from it, around an operating table;
- the scene (:class:`SceneModel`): a surgeon's two articulated hands above the site (finger
  flexion and abduction changing smoothly within anatomical limits, wrist trajectories and
  orientations) and the tools they hold, which occlude;
- the detector (:class:`DetectorModel`): pixel noise that grows as the hand gets small in the
  image, heavy tails, confidence correlated with the error, occluded joints either missing or
  wrong with low-to-medium confidence, confident gross outliers, left/right swaps, tracks lost
  for stretches, and whole views dropping out.

The complexity levels of the published work are presets (:data:`LEVELS`): L0 mostly static with
every joint visible in at least 2 views; L1 slow motion, small tools, moderate occlusion; L2
fast motion up to about 1 m/s, large tools, strong occlusion.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera, Rig
from .geometry import axis_angle_to_matrix
from .simulation import random_offsets
from .skeleton import BONES, DEFAULT_BONE_LENGTHS, FINGERTIPS, NUM_JOINTS, articulated_hand
from .types import Detections, HandSlot, Poses

GOPRO_SIZE = (2160, 3840)  # 4K portrait: width, height
# GoPro "linear" field of view: about 85 degrees across the 3840-pixel side, so f = 1920 / tan(42.5).
GOPRO_FOCAL_PX = 2095.0
# Residual barrel distortion of a wide action camera (k1, k2, p1, p2, k3), for distortion=True.
GOPRO_DISTORTION = (-0.12, 0.035, 0.0004, -0.0003, -0.004)

SITE = np.array([0.0, 0.0, 1.05])  # the surgical site: above a table top at 0.9 m


def operating_room_rig(distortion: bool = False, seed: int = 0) -> Rig:
    """12 cameras around a table at the origin (x along the table, z up): 4 far-field on the
    walls (about 3 m from the site, 2.6 m high) and 8 near-field (about 1.2 m, 1.5-1.9 m high).
    Intrinsics vary by a few percent per camera, as real units do."""
    rng = np.random.default_rng(seed + 17)
    cameras = []
    for i, azimuth in enumerate(np.radians([45, 135, 225, 315])):
        eye = SITE + np.array([2.8 * np.cos(azimuth), 2.8 * np.sin(azimuth), 1.55])
        cameras.append(_gopro(f"far{i}", eye, rng, distortion))
    for i, azimuth in enumerate(np.radians(np.arange(8) * 45.0 + 22.5)):
        height = 0.45 + 0.35 * (i % 2)
        eye = SITE + np.array([1.1 * np.cos(azimuth), 1.1 * np.sin(azimuth), height])
        cameras.append(_gopro(f"near{i}", eye, rng, distortion))
    return Rig(tuple(cameras))


def _gopro(name: str, eye, rng, distortion: bool) -> Camera:
    target = SITE + rng.normal(0.0, 0.03, 3)  # aimed by hand, not exactly at the site
    focal = GOPRO_FOCAL_PX * rng.uniform(0.97, 1.03)
    camera = Camera.look_at(name, eye, target, focal_px=focal, size=GOPRO_SIZE)
    K = camera.K.copy()
    K[:2, 2] += rng.normal(0.0, 8.0, 2)  # principal point a few pixels off centre
    dist = np.array(GOPRO_DISTORTION) * rng.uniform(0.8, 1.2, 5) if distortion else np.zeros(0)
    return Camera(name, K, dist, camera.R, camera.t, camera.size)


# -- the scene ------------------------------------------------------------------------------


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


@dataclass
class DetectorModel:
    """A 2D hand keypoint detector's errors, as real ones make them."""

    noise_px: float = 5.0
    """Per-axis pixel noise for a hand whose image is ``reference_hand_px`` across. 5 px (a mean
    2D error of about 6 px at 400 px, 1.5% of the hand) is in line with the published
    pipeline's 8.2 px mean reprojection error at 4K; fit it to your detector."""
    reference_hand_px: float = 400.0
    size_exponent: float = 0.5
    """Noise grows as (reference_hand_px / hand size in px) ** size_exponent."""
    tail_dof: float = 3.0
    """Student-t degrees of freedom of the noise (heavy tails); 0 = Gaussian."""
    confidence_scale_px: float = 15.0
    """Confidence falls as exp(-error / scale) (plus jitter): confident joints are accurate."""
    occluded_missing: float = 0.5
    """Share of occluded joints the detector drops; the others it guesses wrongly."""
    occluded_error_px: tuple[float, float] = (15.0, 80.0)
    occluded_confidence: tuple[float, float] = (0.1, 0.5)
    gross_rate: float = 0.01
    """Share of visible joints displaced grossly yet reported confidently."""
    gross_error_px: tuple[float, float] = (50.0, 300.0)
    gross_confidence: tuple[float, float] = (0.6, 0.95)
    swap_rate: float = 0.0
    """Per view and frame, the chance that a left/right swap stretch starts."""
    swap_frames: float = 8.0
    """Mean length of a swap stretch, frames."""
    loss_rate: float = 0.0
    """Per view, hand and frame, the chance that the detector loses the hand for a stretch."""
    loss_frames: float = 20.0
    view_dropout: float = 0.0
    """Per view and frame, the chance that the whole view is missing."""


@dataclass
class Level:
    name: str
    description: str
    scene: SceneModel
    detector: DetectorModel
    min_views: int = 0
    """If > 0, joints occluded in too many views are made visible in the best ones, so every
    joint is seen by at least this many views (L0's definition)."""


LEVELS = {
    "L0": Level(
        "L0",
        "mostly static, no tools, every joint visible in at least 2 views",
        SceneModel(wrist_speed=0.01, wrist_range=0.01, rotation_range_deg=5.0, articulation=0.1, articulation_rate=0.1),
        DetectorModel(gross_rate=0.005),
        min_views=2,
    ),
    "L1": Level(
        "L1",
        "slow motion, small tools, moderate occlusion",
        SceneModel(wrist_speed=0.12, wrist_range=0.06, articulation=0.5, tool_radius=0.005, tool_length=0.14),
        DetectorModel(gross_rate=0.01, swap_rate=0.002, loss_rate=0.002, view_dropout=0.01),
    ),
    "L2": Level(
        "L2",
        "fast motion up to about 1 m/s, large tools, strong occlusion",
        SceneModel(
            wrist_speed=0.2, wrist_range=0.10, reach_rate=0.4, reach_peak_speed=0.6, rotation_range_deg=40.0,
            articulation=0.9, articulation_rate=0.8, tool_radius=0.018, tool_length=0.25,
        ),
        DetectorModel(gross_rate=0.03, occluded_missing=0.4, swap_rate=0.005, loss_rate=0.005, view_dropout=0.03),
    ),
}  # fmt: skip


def level(name: str, config_file: str | Path | None = None) -> Level:
    """A level preset, optionally with [scene] / [detector] overrides from a TOML file."""
    try:
        base = LEVELS[name]
    except KeyError:
        raise ValueError(f"level must be one of {sorted(LEVELS)}, got {name!r}") from None
    if config_file is None:
        return base
    overrides = tomllib.loads(Path(config_file).read_text())
    unknown = sorted(set(overrides) - {"scene", "detector"})
    if unknown:
        raise ValueError(f"{config_file}: unknown section(s) {unknown}; expected [scene] and/or [detector]")
    scene = _override(base.scene, overrides.get("scene", {}), f"{config_file} [scene]")
    detector = _override(base.detector, overrides.get("detector", {}), f"{config_file} [detector]")
    return dataclasses.replace(base, scene=scene, detector=detector)


def _override(model, values: dict, where: str):
    known = {f.name for f in dataclasses.fields(model)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
    for key, value in values.items():
        if isinstance(getattr(model, key), tuple):
            values[key] = tuple(value)
    return dataclasses.replace(model, **values)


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


# Hand frame -> world for a working pose: palm down, fingers pointing across the table (+y) and
# slightly down towards the site.
_WORK_POSE = axis_angle_to_matrix(np.array([np.radians(-25.0), 0.0, 0.0])) @ np.array(
    [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
).T


@dataclass
class HandsTruth:
    joints: np.ndarray  # [T, 2, 21, 3]
    tools: np.ndarray  # [T, 2, 2, 3] each hand's tool segment (NaN when no tool)
    bone_lengths: np.ndarray  # [2, 20]


def surgeon_hands(n_frames: int, scene: SceneModel, fps: float = 30.0, seed: int = 0) -> HandsTruth:
    """A surgeon's left and right hands over the site, and the tools they hold."""
    rng = np.random.default_rng(seed)
    joints = np.zeros((n_frames, 2, NUM_JOINTS, 3))
    tools = np.full((n_frames, 2, 2, 3), np.nan)
    lengths = np.zeros((2, len(BONES)))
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
        for i in range(n_frames):
            local = articulated_hand(side, flexion[i].reshape(5, 3), abduction[i], lengths[h])
            joints[i, h] = local @ R[i].T + wrist[i]
        if scene.tool_radius > 0 and scene.tool_length > 0:
            grip = 0.5 * (joints[:, h, FINGERTIPS[0]] + joints[:, h, FINGERTIPS[1]])
            pointing = joints[:, h, 8] - joints[:, h, 5]
            pointing /= np.linalg.norm(pointing, axis=-1, keepdims=True)
            tools[:, h, 0] = grip - 0.3 * scene.tool_length * pointing
            tools[:, h, 1] = grip + 0.7 * scene.tool_length * pointing
    return HandsTruth(joints, tools, lengths)


# -- visibility -------------------------------------------------------------------------------

# Capsule radii of the hand's own parts (m): the palm is wide, fingers are thin.
_PALM_BONES = {0, 4, 8, 12, 16}  # bone indices from the wrist to each finger base
_BONE_RADIUS = np.array([0.016 if b in _PALM_BONES else 0.008 for b in range(len(BONES))])


def _segment_distance(p0, p1, q0, q1):
    """Distance between segments p0-p1 and q0-q1 (broadcast over leading axes) and the
    parameter s in [0, 1] of the closest point on p."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    denom = np.maximum(a * e - b * b, 1e-15)
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0)
    t = np.clip((b * s + f) / np.maximum(e, 1e-15), 0.0, 1.0)
    s = np.clip((b * t - c) / np.maximum(a, 1e-15), 0.0, 1.0)
    closest = (p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None])
    return np.linalg.norm(closest, axis=-1), s


def _capsules(truth: HandsTruth, tool_radius: float, frames: slice):
    """Capsules of both hands' bones (and tools) for some frames: ends a, b [T, K, 3], radius
    [K], and exempt [2, 21, K]: capsule k ends at joint j of hand h (it cannot hide it)."""
    joints = truth.joints[frames]
    T = joints.shape[0]
    a = joints[:, :, BONES[:, 0]].reshape(T, -1, 3)
    b = joints[:, :, BONES[:, 1]].reshape(T, -1, 3)
    radius = np.tile(_BONE_RADIUS, 2)
    n_bones = len(BONES)
    exempt = np.zeros((2, NUM_JOINTS, 2 * n_bones), dtype=bool)
    for h in range(2):
        for k, (parent, child) in enumerate(BONES):
            exempt[h, parent, h * n_bones + k] = exempt[h, child, h * n_bones + k] = True
    tools = truth.tools[frames]
    if tool_radius > 0 and np.isfinite(tools).all():
        a = np.concatenate([a, tools[:, :, 0]], axis=1)
        b = np.concatenate([b, tools[:, :, 1]], axis=1)
        radius = np.concatenate([radius, [tool_radius, tool_radius]])
        exempt = np.concatenate([exempt, np.zeros((2, NUM_JOINTS, 2), dtype=bool)], axis=2)
    return a, b, radius, exempt


def occlusion(rig: Rig, truth: HandsTruth, tool_radius: float, chunk: int = 250) -> np.ndarray:
    """[T, C, 2, 21] True where a joint is hidden from a camera by a hand part or a tool.

    Each line of sight from a camera centre to a joint is tested against capsules: every bone
    of both hands (except the bones that end at that joint) and each hand's tool. A joint is
    hidden when a capsule crosses the line of sight before it. Frames go in chunks to bound
    memory.
    """
    T = truth.joints.shape[0]
    centres = np.stack([c.center for c in rig.cameras])  # [C, 3]
    hidden = np.zeros((T, len(rig), 2, NUM_JOINTS), dtype=bool)
    for start in range(0, T, chunk):
        frames = slice(start, min(start + chunk, T))
        a, b, radius, exempt = _capsules(truth, tool_radius, frames)
        target = truth.joints[frames][..., None, :]  # [t, 2, 21, 1, 3]
        for c, eye in enumerate(centres):
            # Lines of sight [t, 2, 21, 1, 3] against capsules [t, 1, 1, K, 3].
            dist, s = _segment_distance(eye, target, a[:, None, None], b[:, None, None])
            length = np.linalg.norm(target - eye, axis=-1)
            before_joint = s * length < length - radius
            hidden[frames, c] = np.any((dist < radius) & before_joint & ~exempt, axis=-1)
    return hidden


def _ensure_min_views(hidden: np.ndarray, in_image: np.ndarray, depth_order: np.ndarray, min_views: int) -> np.ndarray:
    """Un-hide joints in their nearest cameras until each is visible in ``min_views`` views."""
    visible = in_image & ~hidden
    short = visible.sum(axis=1) < min_views  # [T, 2, 21]
    if not np.any(short):
        return hidden
    hidden = hidden.copy()
    for t, h, j in zip(*np.nonzero(short)):
        for c in depth_order[t, :, h, j]:
            if visible[t, :, h, j].sum() >= min_views:
                break
            if in_image[t, c, h, j] and hidden[t, c, h, j]:
                hidden[t, c, h, j] = False
                visible[t, c, h, j] = True
    return hidden


# -- the detector ------------------------------------------------------------------------------


def _stretches(rng, shape, rate: float, mean_length: float) -> np.ndarray:
    """[T, ...] boolean stretches along axis 0: each starts with probability ``rate`` per step
    and lasts a geometric number of steps of mean ``mean_length``."""
    out = np.zeros(shape, dtype=bool)
    if rate <= 0:
        return out
    remaining = np.zeros(shape[1:], dtype=int)
    for t in range(shape[0]):
        start = (remaining == 0) & (rng.random(shape[1:]) < rate)
        remaining = np.where(start, rng.geometric(1.0 / max(mean_length, 1.0), shape[1:]), remaining)
        out[t] = remaining > 0
        remaining = np.maximum(remaining - 1, 0)
    return out


def detect(
    rig: Rig, joints: np.ndarray, hidden: np.ndarray, model: DetectorModel, fps: float, seed: int
) -> tuple[Detections, Detections]:
    """(detections, truth_2d) of joints [T, 2, 21, 3] with occlusion [T, C, 2, 21].

    truth_2d holds the true projections with confidence 1.0 where visible and 0.5 where hidden
    (still inside the image); outside the image they are missing.
    """
    rng = np.random.default_rng(seed + 7_919)
    T = joints.shape[0]
    C = len(rig)
    true_px = np.moveaxis(rig.project(joints), 0, 1)  # [T, C, 2, 21, 2]
    sizes = np.array([c.size for c in rig.cameras], dtype=np.float64)[None, :, None, None, :]
    in_image = np.all((true_px >= 0) & (true_px <= sizes - 1), axis=-1) & np.all(np.isfinite(true_px), axis=-1)
    # The hand's size in each image: the diagonal of its projected bounding box.
    with np.errstate(invalid="ignore"):
        extent = np.nanmax(true_px, axis=3) - np.nanmin(true_px, axis=3)  # [T, C, 2, 2]
    hand_px = np.maximum(np.linalg.norm(np.nan_to_num(extent), axis=-1), 10.0)  # [T, C, 2]
    sigma = model.noise_px * (model.reference_hand_px / hand_px) ** model.size_exponent
    shape = true_px.shape[:-1]
    if model.tail_dof > 0:
        unit = rng.standard_t(model.tail_dof, shape + (2,))
        if model.tail_dof > 2:  # scaled to unit variance, so noise_px keeps its meaning
            unit *= np.sqrt((model.tail_dof - 2.0) / model.tail_dof)
    else:
        unit = rng.normal(0.0, 1.0, shape + (2,))
    offset = unit * sigma[..., None, None]
    error = np.linalg.norm(offset, axis=-1)
    confidence = np.clip(np.exp(-error / model.confidence_scale_px) + rng.normal(0, 0.05, shape), 0.05, 1.0)

    # Occluded joints: dropped, or guessed wrongly with low-to-medium confidence.
    guessed = hidden & (rng.random(shape) >= model.occluded_missing)
    dropped = hidden & ~guessed
    offset = np.where(guessed[..., None], random_offsets(rng, shape, model.occluded_error_px), offset)
    confidence = np.where(guessed, rng.uniform(*model.occluded_confidence, shape), confidence)
    # Confident gross mistakes on visible joints.
    gross = ~hidden & (rng.random(shape) < model.gross_rate)
    offset = np.where(gross[..., None], random_offsets(rng, shape, model.gross_error_px), offset)
    confidence = np.where(gross, rng.uniform(*model.gross_confidence, shape), confidence)

    pixels = true_px + offset
    missing = dropped | ~in_image
    missing |= _stretches(rng, (T, C, 2), model.loss_rate, model.loss_frames)[..., None]
    missing |= (rng.random((T, C)) < model.view_dropout)[..., None, None]
    pixels_inside = np.all((pixels >= 0) & (pixels <= sizes - 1), axis=-1)
    missing |= ~pixels_inside
    pixels[missing] = np.nan
    confidence[missing] = 0.0
    # Left/right swaps: for a stretch, one view reports each hand under the other's label.
    swapped = _stretches(rng, (T, C), model.swap_rate, model.swap_frames)
    pixels = np.where(swapped[..., None, None, None], pixels[:, :, ::-1], pixels)
    confidence = np.where(swapped[..., None, None], confidence[:, :, ::-1], confidence)

    frames = np.arange(T)
    times = frames / fps
    hands = (HandSlot("left"), HandSlot("right"))
    detections = Detections(pixels, confidence, frames, times, rig.names, hands)
    truth_conf = np.where(in_image, np.where(hidden, 0.5, 1.0), 0.0)
    truth_px = np.where(in_image[..., None], true_px, np.nan)
    truth_2d = Detections(truth_px, truth_conf, frames, times, rig.names, hands)
    return detections, truth_2d


# -- one call ------------------------------------------------------------------------------------


@dataclass
class OperatingRoomSequence:
    """A simulated recording with its truth."""

    level: Level
    rig: Rig
    truth: np.ndarray  # [T, 2, 21, 3]
    detections: Detections
    truth_2d: Detections
    hidden: np.ndarray  # [T, C, 2, 21]
    bone_lengths: np.ndarray  # [2, 20]
    seed: int
    fps: float
    info: dict = field(default_factory=dict)

    @property
    def hands(self) -> tuple[HandSlot, ...]:
        return self.detections.hands

    def truth_poses(self) -> Poses:
        T = len(self.truth)
        return Poses(
            frames=self.detections.frames,
            times=self.detections.times,
            joints=self.truth,
            valid=np.ones((T, 2, NUM_JOINTS), dtype=bool),
            views=(self.truth_2d.confidence == 1.0).sum(axis=1),
            reprojection_error=np.zeros((T, 2, NUM_JOINTS)),
            hands=self.hands,
        )


def simulate_operating_room(
    level_name: str | Level = "L1", frames: int = 300, seed: int = 0, fps: float = 30.0, distortion: bool = False
) -> OperatingRoomSequence:
    """Simulate ``frames`` frames of a surgeon's hands at a complexity level (L0, L1, L2)."""
    spec = level_name if isinstance(level_name, Level) else level(level_name)
    rig = operating_room_rig(distortion=distortion, seed=seed)
    hands = surgeon_hands(frames, spec.scene, fps=fps, seed=seed)
    hidden = occlusion(rig, hands, spec.scene.tool_radius)
    if spec.min_views > 0:
        projected = np.moveaxis(rig.project(hands.joints), 0, 1)
        sizes = np.array([c.size for c in rig.cameras], dtype=np.float64)[None, :, None, None, :]
        in_image = np.all((projected >= 0) & (projected <= sizes - 1), axis=-1)
        depth = np.moveaxis(rig.depths(hands.joints), 0, 1)  # [T, C, 2, 21]
        order = np.argsort(depth, axis=1)
        hidden = _ensure_min_views(hidden, in_image, order, spec.min_views)
    detections, truth_2d = detect(rig, hands.joints, hidden, spec.detector, fps, seed)
    visible_views = (truth_2d.confidence == 1.0).sum(axis=1)
    speed = np.linalg.norm(np.diff(hands.joints[:, :, 0], axis=0), axis=-1) * fps
    info = {
        "level": spec.name,
        "description": spec.description,
        "frames": frames,
        "fps": fps,
        "seed": seed,
        "hidden_share": float(hidden.mean()),
        "joints_under_2_visible_views": float((visible_views < 2).mean()),
        "wrist_speed_p50_mps": float(np.median(speed)) if speed.size else 0.0,
        "wrist_speed_max_mps": float(speed.max()) if speed.size else 0.0,
        "observed_share": float((detections.confidence > 0).mean()),
    }
    return OperatingRoomSequence(spec, rig, hands.joints, detections, truth_2d, hidden, hands.bone_lengths, seed, fps, info)


def write_sequence(sequence: OperatingRoomSequence, folder: str | Path) -> dict[str, Path]:
    """rig.toml, detections.jsonl, truth.jsonl (3D), truth_2d.jsonl and scene.json in folder."""
    from .io import write_detections, write_poses, write_rig_toml

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {
        "rig": folder / "rig.toml",
        "detections": folder / "detections.jsonl",
        "truth": folder / "truth.jsonl",
        "truth_2d": folder / "truth_2d.jsonl",
        "scene": folder / "scene.json",
    }
    write_rig_toml(sequence.rig, paths["rig"])
    write_detections(sequence.detections, paths["detections"])
    write_poses(sequence.truth_poses(), paths["truth"])
    write_detections(sequence.truth_2d, paths["truth_2d"])
    description = {
        **sequence.info,
        "scene": dataclasses.asdict(sequence.level.scene),
        "detector": dataclasses.asdict(sequence.level.detector),
        "bone_lengths_m": sequence.bone_lengths.round(5).tolist(),
    }
    paths["scene"].write_text(json.dumps(description, indent=2) + "\n")
    return paths
