"""The detector: a 2D hand keypoint detector's errors, as real ones make them.

Pixel noise that grows as the hand gets small in the image, heavy tails, confidence correlated
with the error, occluded joints either missing or wrong with low-to-medium confidence,
confident gross outliers, left/right swaps, tracks lost for stretches, and whole views dropping
out.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..camera import Rig
from ..types import Detections, HandSlot
from .shared import random_offsets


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


@dataclass
class _Detected:
    """What the detector saw of each true hand, before any identity is attached.

    pixels, confidence: [T, C, H, 21, 2], [T, C, H, 21] by true hand (NaN / 0 where missing);
    swapped: [T, C, P] the views and frames whose labels of person p's two hands are swapped;
    truth_px, truth_conf: the true projections (NaN outside the image) and 1.0 visible / 0.5
    hidden / 0.0 outside.
    """

    pixels: np.ndarray
    confidence: np.ndarray
    swapped: np.ndarray
    truth_px: np.ndarray
    truth_conf: np.ndarray


def _detect(rig: Rig, joints: np.ndarray, hidden: np.ndarray, model: DetectorModel, seed: int) -> _Detected:
    """The detector's errors on joints [T, H, 21, 3] (H = 2 per person, left then right) with
    occlusion [T, C, H, 21]."""
    rng = np.random.default_rng(seed + 7_919)
    T, H = joints.shape[:2]
    C = len(rig)
    true_px = np.moveaxis(rig.project(joints), 0, 1)  # [T, C, H, 21, 2]
    sizes = np.array([c.size for c in rig.cameras], dtype=np.float64)[None, :, None, None, :]
    in_image = np.all((true_px >= 0) & (true_px <= sizes - 1), axis=-1) & np.all(np.isfinite(true_px), axis=-1)
    # The hand's size in each image: the diagonal of its projected bounding box.
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an absent person's hands are all NaN
        extent = np.nanmax(true_px, axis=3) - np.nanmin(true_px, axis=3)  # [T, C, H, 2]
    hand_px = np.maximum(np.linalg.norm(np.nan_to_num(extent), axis=-1), 10.0)  # [T, C, H]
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
    missing |= _stretches(rng, (T, C, H), model.loss_rate, model.loss_frames)[..., None]
    missing |= (rng.random((T, C)) < model.view_dropout)[..., None, None]
    pixels_inside = np.all((pixels >= 0) & (pixels <= sizes - 1), axis=-1)
    missing |= ~pixels_inside
    pixels[missing] = np.nan
    confidence[missing] = 0.0
    # Left/right swaps: for a stretch, one view labels a person's hands each with the other's side.
    swapped = _stretches(rng, (T, C, H // 2), model.swap_rate, model.swap_frames)
    truth_conf = np.where(in_image, np.where(hidden, 0.5, 1.0), 0.0)
    truth_px = np.where(in_image[..., None], true_px, np.nan)
    return _Detected(pixels, confidence, swapped, truth_px, truth_conf)


def simulate_detections(
    rig: Rig, joints: np.ndarray, hidden: np.ndarray, model: DetectorModel, fps: float, seed: int
) -> tuple[Detections, Detections]:
    """(detections, truth_2d) of one person's joints [T, 2, 21, 3] with occlusion [T, C, 2, 21].

    The hand slots are (left, right), the association given; a swap puts each hand's keypoints
    under the other's slot. truth_2d holds the true projections with confidence 1.0 where
    visible and 0.5 where hidden (still inside the image); outside the image they are missing.
    """
    seen = _detect(rig, joints, hidden, model, seed)
    swapped = seen.swapped[..., 0]  # [T, C]
    pixels = np.where(swapped[..., None, None, None], seen.pixels[:, :, ::-1], seen.pixels)
    confidence = np.where(swapped[..., None, None], seen.confidence[:, :, ::-1], seen.confidence)
    frames = np.arange(joints.shape[0])
    times = frames / fps
    hands = (HandSlot("left"), HandSlot("right"))
    detections = Detections(pixels, confidence, frames, times, rig.names, hands)
    truth_2d = Detections(seen.truth_px, seen.truth_conf, frames, times, rig.names, hands)
    return detections, truth_2d


def simulate_oracle_detections(
    rig: Rig,
    joints: np.ndarray,
    hidden: np.ndarray,
    model: DetectorModel,
    fps: float,
    seed: int,
    hands: tuple[HandSlot, ...],
) -> Detections:
    """The detections that :func:`simulate_detections` or :func:`simulate_crew_detections`
    make from the same arguments, with the true association: every detected hand under the
    slot of the hand it truly is (``hands``, one per true hand of joints [T, H, 21, 3]),
    ``assigned`` True. A view whose labels were swapped still lists its pixels under the true
    hands: what a method scores with a perfect association."""
    seen = _detect(rig, joints, hidden, model, seed)  # the same seed: the same errors
    if len(hands) != seen.confidence.shape[2]:
        raise ValueError(f"hands must name the {seen.confidence.shape[2]} true hands, got {len(hands)}")
    frames = np.arange(joints.shape[0])
    return Detections(seen.pixels, seen.confidence, frames, frames / fps, rig.names, hands)


def simulate_crew_detections(
    rig: Rig,
    joints: np.ndarray,
    hidden: np.ndarray,
    model: DetectorModel,
    fps: float,
    seed: int,
    view_tracks: bool = False,
    body_labels: bool = False,
) -> tuple[Detections, Detections]:
    """(detections, truth_2d) of several people's joints [T, 2P, 21, 3] (person p's left hand
    2p, right 2p + 1) with occlusion [T, C, 2P, 21].

    The detections carry no identity (``assigned`` False): each view lists the hands it saw in a
    random order, each under the side it detected (a swap gives both hands of a person the
    other's side), as slots (side, k) for the k-th hand of that side in the view. With
    ``view_tracks`` each carries a per-camera tracker id that is new after every frame the view
    did not see the hand; with ``body_labels`` a per-view, per-frame label of its person.
    truth_2d has one slot (side, p) per true hand, as in :func:`simulate_detections`.
    """
    seen = _detect(rig, joints, hidden, model, seed)
    rng = np.random.default_rng(seed + 15_485_863)
    T, C, H = seen.confidence.shape[:3]
    P = H // 2
    true_side = np.tile([0, 1], P)  # 0 left, 1 right
    side = true_side[None, None, :] ^ np.repeat(seen.swapped, 2, axis=2)  # [T, C, H] detected side
    observed = (seen.confidence > 0).any(axis=-1)  # [T, C, H]
    # Per-camera tracker ids: a new id whenever a hand comes back into a view.
    starts = observed & ~np.concatenate([np.zeros((1, C, H), bool), observed[:-1]], axis=0)
    numbered = np.cumsum(np.moveaxis(starts, 1, 0).reshape(C, T * H), axis=1).reshape(C, T, H)
    start_ids = np.where(starts, np.moveaxis(numbered, 0, 1) - 1, -1)  # ids unique within a camera
    view_track = np.where(observed, np.maximum.accumulate(start_ids, axis=0), -1)  # held until lost
    body = np.argsort(rng.random((T, C, P)), axis=-1)  # a random label per person, view and frame
    body = np.where(observed, np.repeat(body, 2, axis=2), -1)
    order = np.argsort(rng.random((T, C, H)), axis=-1)  # each view's random listing order
    per_side = max(1, int(max(((observed & (side == s)).sum(axis=2)).max() for s in (0, 1))))
    K = 2 * per_side  # slots (left, 0..per_side-1), then (right, 0..per_side-1)
    pixels = np.full((T, C, K, 21, 2), np.nan)
    confidence = np.zeros((T, C, K, 21))
    hints = {"view_track": np.full((T, C, K), -1), "body": np.full((T, C, K), -1)}
    for t in range(T):
        for c in range(C):
            count = [0, 0]
            for h in order[t, c]:
                if not observed[t, c, h]:
                    continue
                s = side[t, c, h]
                k = s * per_side + count[s]
                count[s] += 1
                pixels[t, c, k] = seen.pixels[t, c, h]
                confidence[t, c, k] = seen.confidence[t, c, h]
                hints["view_track"][t, c, k] = view_track[t, c, h]
                hints["body"][t, c, k] = body[t, c, h]
    frames = np.arange(T)
    times = frames / fps
    slots = tuple(HandSlot(name, k) for name in ("left", "right") for k in range(per_side))
    detections = Detections(
        pixels, confidence, frames, times, rig.names, slots, assigned=False,
        view_track=hints["view_track"] if view_tracks else None, body=hints["body"] if body_labels else None,
    )  # fmt: skip
    truth_slots = tuple(HandSlot(name, p) for p in range(P) for name in ("left", "right"))
    truth_2d = Detections(seen.truth_px, seen.truth_conf, frames, times, rig.names, truth_slots)
    return detections, truth_2d
