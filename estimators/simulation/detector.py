"""The detector: a 2D hand keypoint detector's errors, as real ones make them.

Pixel noise that grows as the hand gets small in the image, heavy tails, confidence correlated
with the error, occluded joints either missing or wrong with low-to-medium confidence,
confident gross outliers, left/right swaps, tracks lost for stretches, and whole views dropping
out.
"""

from __future__ import annotations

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


def simulate_detections(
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
