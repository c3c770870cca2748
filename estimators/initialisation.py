"""From detections to a starting point: undistorted observations, weighted DLT, which hands are
present when, per-hand bone lengths, and initial values for every joint variable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Rig
from .config import EstimatorConfig
from .geometry import rigid_alignment
from .skeleton import BONES, DEFAULT_BONE_LENGTHS, NUM_JOINTS, PALM_PAIRS, articulated_hand, canonical_hand, pair_distances
from .triangulation import Triangulation, triangulate_robust
from .types import Detections, HandSlot

# A hand gets variables in a frame only when at least this many of its joints triangulate: a
# pair of views agreeing on one or two joints is too weak an anchor and invites phantom hands.
MIN_TRIANGULATED_JOINTS = 3


@dataclass(eq=False)
class Observations:
    """Undistorted observations ready for the factor graph.

    pixels: [T, C, H, 21, 2] undistorted pixels (NaN = unused). confidence: [T, C, H, 21] after
    the wrist override and the confidence threshold (0 = unused).
    """

    pixels: np.ndarray
    confidence: np.ndarray
    times: np.ndarray
    frames: np.ndarray
    hands: tuple[HandSlot, ...]


def effective_confidence(confidence: np.ndarray, pixels: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """Apply the wrist override and drop observations under the threshold (joint axis last)."""
    confidence = np.array(confidence, dtype=np.float64)
    observed = np.all(np.isfinite(pixels), axis=-1) & (confidence > 0)
    if config.wrist_confidence is not None:
        confidence[..., 0] = np.where(observed[..., 0], config.wrist_confidence, 0.0)
    return np.where(observed & (confidence >= config.min_confidence), confidence, 0.0)


def prepare_observations(rig: Rig, detections: Detections, config: EstimatorConfig) -> Observations:
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    pixels = rig.undistort(detections.keypoints, camera_axis=1)
    confidence = effective_confidence(detections.confidence, pixels, config)
    pixels = np.where((confidence > 0)[..., None], pixels, np.nan)
    return Observations(pixels, confidence, detections.times, detections.frames, detections.hands)


def triangulate_observations(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, config: EstimatorConfig) -> Triangulation:
    """Robust weighted DLT of [T, C, H, 21, 2] (or [C, H, 21, 2]) -> points [T, H, 21, 3]."""
    camera_axis = pixels.ndim - 4
    return triangulate_robust(
        rig,
        np.moveaxis(pixels, camera_axis, 0),
        np.moveaxis(confidence, camera_axis, 0),
        min_confidence=max(config.min_confidence, 1e-12),
        threshold_px=config.outlier_threshold_px,
    )


def gate_observations(confidence: np.ndarray, tri: Triangulation, config: EstimatorConfig) -> np.ndarray:
    """Confidence [..., C, H, 21] with observations far from their joint's robust DLT zeroed.

    Only joints that triangulated are gated; the others keep every observation, since nothing
    yet says which of them is wrong.
    """
    if config.gate_factor <= 0 or tri.threshold_px is None:
        return confidence
    camera_axis = confidence.ndim - 3
    errors = np.moveaxis(tri.view_errors, 0, camera_axis)
    valid = np.expand_dims(tri.valid, camera_axis)
    far = valid & np.isfinite(errors) & (errors > config.gate_factor * tri.threshold_px)
    return np.where(far, 0.0, confidence)


# The median of the norm of a 2D isotropic Gaussian with per-axis sigma s is s * sqrt(2 ln 2).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
MIN_PIXEL_SIGMA = 0.3
DEFAULT_PIXEL_SIGMA = 2.0  # when the data cannot tell (fewer than 10 usable residuals)


def estimate_pixel_sigma(tri: Triangulation, confidence: np.ndarray) -> float | None:
    """Per-axis pixel noise of a confidence-1 observation, from the robust DLT's inlier
    residuals; None when fewer than 10 residuals exist.

    Each residual is whitened by sqrt(conf) (the noise model's scaling) and corrected for the
    degrees of freedom the fit absorbed: a point seen by n views leaves 2n - 3 of its 2n
    coordinates free, so its residuals are sqrt((2n - 3) / 2n) of the noise on average.
    """
    camera_axis = confidence.ndim - 3
    conf = np.moveaxis(confidence, camera_axis, 0)  # [C, ..., H, 21]
    used = tri.used & tri.valid[None] & (conf > 0)
    n = np.broadcast_to(tri.views[None], used.shape)
    ok = used & (n >= 2) & np.isfinite(tri.view_errors)
    if ok.sum() < 10:
        return None
    dof = np.sqrt((2.0 * n[ok] - 3.0) / (2.0 * n[ok]))
    whitened = tri.view_errors[ok] * np.sqrt(conf[ok]) / dof
    return max(MIN_PIXEL_SIGMA, float(np.median(whitened)) / _RAYLEIGH_MEDIAN)


def hands_present(valid: np.ndarray) -> np.ndarray:
    """[..., H, 21] triangulation validity -> [..., H] whether the hand gets variables."""
    return valid.sum(axis=-1) >= MIN_TRIANGULATED_JOINTS


def time_links(times: np.ndarray, present: np.ndarray, max_gap_s: float) -> np.ndarray:
    """[T, H] -> [T, H] index of the frame each present frame links back to in time (-1: none).

    A hand links to its previous present frame when that frame is at most ``max_gap_s`` away, so
    a short dropout is bridged by one factor over the real time step and a long one starts anew.
    """
    T, H = present.shape
    links = np.full((T, H), -1)
    last = np.full(H, -1)
    for t in range(T):
        for h in np.flatnonzero(present[t]):
            if last[h] >= 0 and times[t] - times[last[h]] <= max_gap_s:
                links[t, h] = last[h]
            last[h] = t
    return links


def robust_lengths(samples: np.ndarray, weights_ok: np.ndarray, min_samples: int, defaults: np.ndarray) -> np.ndarray:
    """Median of [N, P] samples per column where ok; columns with too few samples fall back to
    the defaults scaled by the median ratio of the measured columns (one hand's size)."""
    samples = np.where(weights_ok, samples, np.nan)
    counts = np.sum(np.isfinite(samples), axis=0)
    with np.errstate(all="ignore"):
        medians = np.nanmedian(np.where(counts[None] > 0, samples, 0.0), axis=0)
    enough = counts >= min_samples
    if np.any(enough):
        scale = float(np.median(medians[enough] / defaults[enough]))
    else:
        scale = 1.0
    return np.where(enough, medians, defaults * scale)


def palm_distances_from_bones(bone_lengths: np.ndarray, side: str) -> np.ndarray:
    """[6] palm-pair distances implied by a hand profile through the hand model."""
    return pair_distances(articulated_hand(side, lengths=bone_lengths), PALM_PAIRS)


def estimate_hand_profiles(
    points: np.ndarray, valid: np.ndarray, views: np.ndarray, hands: tuple[HandSlot, ...], config: EstimatorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per hand slot [H, 20] bone lengths and [H, 6] palm distances.

    From the config's hand profile if given; else the median over frames where both joints are
    triangulated from at least 3 views (2 when that leaves too few), the defaults otherwise.
    """
    H = len(hands)
    if config.bone_lengths is not None:
        if len(config.bone_lengths) != H:
            raise ValueError(f"config field 'bone_lengths' has {len(config.bone_lengths)} hands, the data {H} hand slots")
        bones = np.asarray(config.bone_lengths, dtype=np.float64)
        palms = np.stack([palm_distances_from_bones(bones[h], hands[h].side) for h in range(H)])
        return bones, palms
    bones = np.zeros((H, len(BONES)))
    palms = np.zeros((H, len(PALM_PAIRS)))
    for h, slot in enumerate(hands):
        p = points[:, h].reshape(-1, NUM_JOINTS, 3)
        v = valid[:, h].reshape(-1, NUM_JOINTS)
        n = views[:, h].reshape(-1, NUM_JOINTS)
        default_palm = palm_distances_from_bones(DEFAULT_BONE_LENGTHS, slot.side)
        for pairs, defaults, out in ((BONES, DEFAULT_BONE_LENGTHS, bones), (PALM_PAIRS, default_palm, palms)):
            samples = pair_distances(p, pairs)
            both = v[:, pairs[:, 0]] & v[:, pairs[:, 1]]
            strong = both & (np.minimum(n[:, pairs[:, 0]], n[:, pairs[:, 1]]) >= 3)
            ok = np.where((strong.sum(axis=0) >= config.min_bone_samples)[None], strong, both)
            out[h] = robust_lengths(samples, ok, config.min_bone_samples, defaults)
    return bones, palms


def place_canonical_hand(points: np.ndarray, valid: np.ndarray, side: str, lengths: np.ndarray | None = None) -> np.ndarray:
    """[21, 3] a canonical hand fitted to the valid joints of one frame: rigidly aligned when
    3 or more are valid and not collinear, else translated onto the wrist (or any valid joint),
    as the published method attaches its canonical hand to the triangulated wrist."""
    template = canonical_hand(side, lengths)
    idx = np.flatnonzero(valid)
    if idx.size >= 3:
        spread = np.linalg.svd(points[idx] - points[idx].mean(axis=0), compute_uv=False)
        if spread[1] > 0.01 * max(spread[0], 1e-9):
            R, t = rigid_alignment(template[idx], points[idx])
            return template @ R.T + t
    anchor = 0 if valid[0] else (idx[0] if idx.size else None)
    if anchor is None:
        raise ValueError("no valid joint to place a canonical hand on")
    return template - template[anchor] + points[anchor]


def initial_values(
    points: np.ndarray, valid: np.ndarray, present: np.ndarray, links: np.ndarray, hands: tuple[HandSlot, ...], bones: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """[T, H, 21, 3] starting values for every present hand, and [T, H, 21] which of them were
    filled in (not triangulated in their own frame) and so get a weak prior.

    A joint that did not triangulate takes its value from the nearest frame of the same
    time-linked segment where it did (previous first); failing that, from a canonical hand fitted
    to the frame's triangulated joints.
    """
    T, H = present.shape
    init = np.where(valid[..., None], points, np.nan)
    filled = present[..., None] & ~valid
    for h in range(H):
        # Forward then backward fill along each segment.
        for order in (range(T), range(T - 1, -1, -1)):
            last = None
            for t in order:
                if not present[t, h]:
                    last = None
                    continue
                if last is not None and (links[t, h] == last or links[last, h] == t):
                    missing = ~np.all(np.isfinite(init[t, h]), axis=-1)
                    init[t, h, missing] = init[last, h, missing]
                last = t
        for t in np.flatnonzero(present[:, h]):
            missing = ~np.all(np.isfinite(init[t, h]), axis=-1)
            if np.any(missing):
                template = place_canonical_hand(points[t, h], valid[t, h], hands[h].side, bones[h])
                init[t, h, missing] = template[missing]
    return init, filled
