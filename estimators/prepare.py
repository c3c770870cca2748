"""The first stages of every estimate, for a whole recording or for one streamed frame:

1. observations: the detections undistorted once, their confidences made effective (the wrist
   override and the threshold), unused ones NaN / 0;
2. triangulation: the robust confidence-weighted DLT of every joint;
3. noise estimates and what the factor graph needs: the pixel noise, the gate (observations far
   from their joint's robust DLT left out), which hands are present when (a recording's
   hand-frames seen by one view included where frames seen by two bridge them), their time
   links, the hand profiles (bone lengths, palm distances) and each hand's motion noise.

A recording is prepared once, here, and handed to the method that solves it
(:func:`prepare_recording` for the factor graph; the DLT methods and the published method need
only the first stages). The incremental smoother prepares each frame as it arrives
(:func:`prepare_frame`) with the same stage functions, and estimates the pixel noise, the
outlier threshold, the hand profiles and the motion noise from its first frames.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .camera import Rig
from .config import EstimatorConfig
from .medians import nan_median, small_median
from .motion_noise import hand_motion_sigmas
from .shape_noise import choose_profile_samples, hand_shape_sigmas, pair_support, variation_and_noise
from .skeleton import BONES, DEFAULT_BONE_LENGTHS, NUM_JOINTS, PALM_PAIRS, articulated_hand, pair_distances
from .triangulation import Triangulation, triangulate, triangulate_robust
from .types import Detections, FrameDetections, HandSlot

# A hand gets variables in a frame only when at least this many of its joints triangulate: a
# pair of views agreeing on one or two joints is too weak an anchor and invites phantom hands.
MIN_TRIANGULATED_JOINTS = 3
# Fewer residuals than this say nothing about the pixel noise or the outlier threshold.
MIN_RESIDUALS = 10
# The median of the norm of a 2D isotropic Gaussian with per-axis sigma s is s * sqrt(2 ln 2).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
MIN_PIXEL_SIGMA = 0.3
# The pixel noise when the data cannot tell (too few residuals), and what a stream assumes
# until its first frames do; likewise a stream's outlier threshold.
DEFAULT_PIXEL_SIGMA = 2.0
DEFAULT_OUTLIER_THRESHOLD_PX = 20.0
# A hand profile's length is never shortened below this share of its median by the noise's
# lengthening (noise_lengthening_removed): it removes a small bias, and a spread that would take
# more is no small noise.
LENGTHENING_FLOOR = 0.5


# -- 1. observations ------------------------------------------------------------------------


@dataclass(eq=False)
class Observations:
    """A recording's detections ready for geometry.

    detections: as given, cameras in rig order (distorted pixels: the reprojection figures are
    measured against them). pixels: [T, C, H, 21, 2] undistorted (NaN = unused). confidence:
    [T, C, H, 21] effective (0 = unused).
    """

    detections: Detections
    pixels: np.ndarray
    confidence: np.ndarray


def effective_confidence(confidence: np.ndarray, pixels: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """Apply the wrist override and drop observations under the threshold (joint axis last)."""
    confidence = np.array(confidence, dtype=np.float64)
    observed = np.all(np.isfinite(pixels), axis=-1) & (confidence > 0)
    if config.wrist_confidence is not None:
        confidence[..., 0] = np.where(observed[..., 0], config.wrist_confidence, 0.0)
    return np.where(observed & (confidence >= config.min_confidence), confidence, 0.0)


def undistorted_observations(rig: Rig, keypoints: np.ndarray, confidence: np.ndarray, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Distorted keypoints [..., C, H, 21, 2] and confidences [..., C, H, 21] (a recording or a
    frame) -> undistorted pixels (NaN where unused) and effective confidences (0 where unused)."""
    pixels = rig.undistort(keypoints, camera_axis=keypoints.ndim - 4)
    confidence = effective_confidence(confidence, pixels, config)
    return np.where((confidence > 0)[..., None], pixels, np.nan), confidence


def prepare_observations(rig: Rig, detections: Detections, config: EstimatorConfig) -> Observations:
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    return Observations(detections, *undistorted_observations(rig, detections.keypoints, detections.confidence, config))


# -- 2. triangulation -----------------------------------------------------------------------


def _dlt_min_confidence(config: EstimatorConfig) -> float:
    # The confidences are effective already; this only keeps an unused (0) one out when
    # min_confidence is 0.
    return max(config.min_confidence, 1e-12)


_FROM_CONFIG = object()


def triangulate_observations(
    rig: Rig, pixels: np.ndarray, confidence: np.ndarray, config: EstimatorConfig, threshold_px=_FROM_CONFIG
) -> Triangulation:
    """Robust weighted DLT of [T, C, H, 21, 2] (or [C, H, 21, 2]) -> points [T, H, 21, 3].
    threshold_px: the outlier threshold (None: estimated from the data); by default the
    config's (a stream passes its own without building a config per frame: that costs more
    than the triangulation of a hand)."""
    if threshold_px is _FROM_CONFIG:
        threshold_px = config.outlier_threshold_px
    camera_axis = pixels.ndim - 4
    return triangulate_robust(
        rig,
        np.moveaxis(pixels, camera_axis, 0),
        np.moveaxis(confidence, camera_axis, 0),
        min_confidence=_dlt_min_confidence(config),
        threshold_px=threshold_px,
    )


def triangulate_every_view(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, config: EstimatorConfig) -> Triangulation:
    """Plain weighted DLT of [T, C, H, 21, 2] over every view; its threshold is infinite, as
    every view is used and so counted."""
    tri = triangulate(rig, np.moveaxis(pixels, 1, 0), np.moveaxis(confidence, 1, 0), min_confidence=_dlt_min_confidence(config))
    tri.threshold_px = np.inf
    return tri


# -- 3. noise estimates and what the graph needs ----------------------------------------------


def estimate_pixel_sigma(tri: Triangulation, confidence: np.ndarray) -> float | None:
    """Per-axis pixel noise of a confidence-1 observation, from the robust DLT's inlier
    residuals; None when fewer than MIN_RESIDUALS residuals exist.

    Each residual is whitened by sqrt(conf) (the noise model's scaling) and corrected for the
    degrees of freedom the fit absorbed: a point seen by n views leaves 2n - 3 of its 2n
    coordinates free, so its residuals are sqrt((2n - 3) / 2n) of the noise on average.
    """
    camera_axis = confidence.ndim - 3
    conf = np.moveaxis(confidence, camera_axis, 0)  # [C, ..., H, 21]
    used = tri.used & tri.valid[None] & (conf > 0)
    n = np.broadcast_to(tri.views[None], used.shape)
    ok = used & (n >= 2) & np.isfinite(tri.view_errors)
    if ok.sum() < MIN_RESIDUALS:
        return None
    dof = np.sqrt((2.0 * n[ok] - 3.0) / (2.0 * n[ok]))
    whitened = tri.view_errors[ok] * np.sqrt(conf[ok]) / dof
    return max(MIN_PIXEL_SIGMA, float(np.median(whitened)) / _RAYLEIGH_MEDIAN)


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


def hands_seen_by_one_view(confidence: np.ndarray) -> np.ndarray:
    """[T, C, H, 21] effective confidences -> [T, H] whether some single view sees at least
    MIN_TRIANGULATED_JOINTS of the hand's joints (what a one-view hand-frame needs to be bridged)."""
    return np.any((confidence > 0).sum(axis=-1) >= MIN_TRIANGULATED_JOINTS, axis=1)


def segment_starts(present: np.ndarray, links: np.ndarray) -> np.ndarray:
    """[T, H] the first frame of each present frame's time-linked segment (-1 where absent)."""
    T, H = present.shape
    starts = np.full((T, H), -1)
    for t, h in zip(*np.nonzero(present)):
        starts[t, h] = t if links[t, h] < 0 else starts[links[t, h], h]
    return starts


def single_view_bridges(
    present: np.ndarray, seen: np.ndarray, times: np.ndarray, links: np.ndarray, gap_frames: int, end_frames: int, max_gap_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Which hand-frames seen by one view get variables, and the time links through them.

    present, seen: [T, H] (seen: :func:`hands_seen_by_one_view`); links: [T, H] between the
    present frames. A frame that is seen but not present is bridged when it lies in a gap of at
    most ``gap_frames`` frames between two time-linked present frames (both ends fix its depth),
    or within ``end_frames`` frames and ``max_gap_s`` of its segment's first or last present
    frame (one end does). A hand never present is never bridged, and bridging never joins two
    segments: each bridged frame belongs to one, and links only within it.

    -> bridged [T, H], links [T, H] over ``present | bridged`` (see :func:`time_links`).
    """
    T, H = present.shape
    segment = segment_starts(present, links)
    owner = np.where(present, segment, -1)  # the segment each frame with variables belongs to

    def claim(t: int, h: int, anchor: int) -> None:
        if seen[t, h] and abs(times[t] - times[anchor]) <= max_gap_s:
            owner[t, h] = segment[anchor, h]

    for h in range(H):
        frames = np.flatnonzero(present[:, h])
        if frames.size == 0:
            continue
        for before, after in zip(frames[:-1], frames[1:]):
            linked = links[after, h] == before
            for t in range(before + 1, after):
                if linked and after - before - 1 <= gap_frames:
                    claim(t, h, before)
                elif not linked and min(t - before, after - t) <= end_frames:
                    # Between two segments: the nearer end reaches out.
                    claim(t, h, before if t - before <= after - t else after)
        for t in range(max(frames[0] - end_frames, 0), frames[0]):
            claim(t, h, frames[0])
        for t in range(frames[-1] + 1, min(frames[-1] + 1 + end_frames, T)):
            claim(t, h, frames[-1])
    bridged = (owner >= 0) & ~present
    if not np.any(bridged):
        return bridged, links
    bridged_links = time_links(times, owner >= 0, max_gap_s)
    for t, h in zip(*np.nonzero(bridged_links >= 0)):
        if owner[bridged_links[t, h], h] != owner[t, h]:
            bridged_links[t, h] = -1
    return bridged, bridged_links


def single_view_agreement(
    rig: Rig, pixels: np.ndarray, confidence: np.ndarray, tri: Triangulation, present: np.ndarray, links: np.ndarray,
    bridged: np.ndarray, times: np.ndarray, gate_m: float,
) -> np.ndarray:
    """[T, C, H] which views of the ``bridged`` hand-frames agree with where the hand's frames
    seen by 2 views put it: the median distance of the view's detections from the predicted
    joints' projections, in metres at their depth, is within ``gate_m``.

    A single view has no second one to outvote a wrong detection (the other hand, a stray hand,
    a swapped label), so it is checked against the motion instead: the robust DLT of the nearest
    frames seen by 2 views before and after, interpolated in time within a segment, else the
    nearer one's. A view with fewer than MIN_TRIANGULATED_JOINTS joints to compare disagrees.
    pixels: [T, C, H, 21, 2] undistorted; confidence: [T, C, H, 21]; present, links: [T, H]
    before bridging.
    """
    T, C, H = confidence.shape[:3]
    agree = np.zeros((T, C, H), dtype=bool)
    segment = segment_starts(present, links)
    focal = np.array([camera.K[0, 0] for camera in rig.cameras])
    for h in range(H):
        frames = np.flatnonzero(present[:, h])
        for t in np.flatnonzero(bridged[:, h]):
            k = np.searchsorted(frames, t)
            before = frames[k - 1] if k > 0 else None
            after = frames[k] if k < len(frames) else None
            if before is not None and after is not None and segment[before, h] == segment[after, h]:
                w = (times[t] - times[before]) / (times[after] - times[before])
                predicted = (1 - w) * tri.points[before, h] + w * tri.points[after, h]
                known = tri.valid[before, h] & tri.valid[after, h]
            else:
                nearest = before if after is None or (before is not None and t - before <= after - t) else after
                predicted, known = tri.points[nearest, h], tri.valid[nearest, h]
            projected = rig.project_undistorted(predicted)  # [C, 21, 2]
            depth = rig.depths(predicted)  # [C, 21]
            metres = np.linalg.norm(projected - pixels[t, :, h], axis=-1) * depth / focal[:, None]
            compared = known[None] & (confidence[t, :, h] > 0) & np.isfinite(metres)
            for c in np.flatnonzero(compared.sum(axis=-1) >= MIN_TRIANGULATED_JOINTS):
                agree[t, c, h] = np.median(metres[c][compared[c]]) <= gate_m
    return agree


def robust_lengths(samples: np.ndarray, weights_ok: np.ndarray, min_samples: int, defaults: np.ndarray) -> np.ndarray:
    """[P] lengths from [N, P] samples (frames in time order) where ok: each column's median less
    the noise's lengthening (:func:`noise_lengthening_removed`); columns with too few samples
    fall back to the defaults scaled by the measured columns' median ratio (one hand's size)."""
    medians, counts = pair_medians(samples, weights_ok)
    noise = variation_and_noise(samples - medians, weights_ok)[1]
    return lengths_or_defaults(noise_lengthening_removed(medians, noise), counts >= min_samples, defaults)


def pair_medians(samples: np.ndarray, weights_ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[P] the median of [N, P] samples per column where ok (NaN where none) and [P] how many."""
    samples = np.where(weights_ok, samples, np.nan)
    counts = np.sum(np.isfinite(samples), axis=0)
    return nan_median(np.where(counts[None] > 0, samples, 0.0), axis=0), counts


def noise_lengthening_removed(medians: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """[P] each pair's length from the median of its noisy distances ``medians`` [P] and their
    frame-to-frame noise ``noise`` [P] (standard deviation, m; NaN: not known, left as it is).

    A distance between two triangulated joints is d = |D + e|, D the true offset (length L) and
    e the two joints' error, Gaussian with variance s^2 per axis. To first order in s^2 / L^2,
    d = L + e_par + |e_perp|^2 / (2 L): the error along the pair, symmetric, plus the two
    perpendicular axes' lengthening, whose mean s^2 / L shifts the median by as much. So
    median(d) = L + s^2 / L, var(d) = s^2, and L = median - s^2 / median. It assumes the error
    isotropic (the error along the pair, which the spread measures, as large as across it) and
    the frame-to-frame spread the triangulation's noise: the persistent part of a spread (a
    real detector's joint centres sliding with the pose, shape_noise.py) is no noise and does
    not lengthen the median, which is why the noise is the frame-to-frame part
    (shape_noise.variation_and_noise, with the learnt sigmas' minimum of consecutive frames)
    rather than the whole spread. Never below LENGTHENING_FLOOR of the median: a spread that
    large is not small noise.
    """
    with np.errstate(invalid="ignore", divide="ignore"):  # a pair whose joints coincide: left as it is
        corrected = np.maximum(medians - noise**2 / medians, LENGTHENING_FLOOR * medians)
    return np.where(np.isfinite(corrected), corrected, medians)


def lengths_or_defaults(lengths: np.ndarray, enough: np.ndarray, defaults: np.ndarray) -> np.ndarray:
    """[P] ``lengths`` where ``enough`` [P] samples, else ``defaults`` [P] scaled by the median
    ratio of the lengths to the defaults where enough (1 where none is)."""
    scale = small_median(lengths[enough] / defaults[enough]) if np.any(enough) else 1.0
    return np.where(enough, lengths, defaults * scale)


def palm_distances_from_bones(bone_lengths: np.ndarray, side: str) -> np.ndarray:
    """[6] palm-pair distances implied by a hand profile through the hand model."""
    return pair_distances(articulated_hand(side, lengths=bone_lengths), PALM_PAIRS)


@functools.cache
def _default_palm_distances(side: str) -> np.ndarray:
    """The default hand's palm distances (read only): a stream re-estimates its hands' profiles
    on every warm-up frame, and building the hand model each time cost more than the median."""
    distances = palm_distances_from_bones(DEFAULT_BONE_LENGTHS, side)
    distances.flags.writeable = False
    return distances


def estimate_hand_profiles(
    points: np.ndarray, valid: np.ndarray, views: np.ndarray, hands: tuple[HandSlot, ...], config: EstimatorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per hand slot [H, 20] bone lengths and [H, 6] palm distances.

    From the config's hand profile if given; else the median over frames where both joints are
    triangulated from at least 3 views (2 when that leaves too few), less the lengthening the
    triangulation's noise gives a distance (:func:`robust_lengths`), the defaults otherwise.
    points [F, H, 21, 3], valid and views [F, H, 21]: frames in time order.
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
        for pairs, defaults, out in ((BONES, DEFAULT_BONE_LENGTHS, bones), (PALM_PAIRS, _default_palm_distances(slot.side), palms)):
            out[h] = _profile_lengths(*_pair_samples(p, v, n, pairs), config.min_bone_samples, defaults)
    return bones, palms


def _pair_samples(points: np.ndarray, valid: np.ndarray, views: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, ...]:
    """One hand's frames [F, 21, 3], [F, 21], [F, 21] -> per frame and joint pair [F, P]: the
    distance, whether both joints are triangulated, and whether both from at least 3 views."""
    return (pair_distances(points, pairs), *pair_support(valid, views, pairs))


def _profile_lengths(samples, both, strong, min_samples: int, defaults: np.ndarray) -> np.ndarray:
    """[P] lengths from _pair_samples' [F, P] (estimate_hand_profiles' rule)."""
    return robust_lengths(samples, choose_profile_samples(both, strong, min_samples), min_samples, defaults)


class HandProfileWarmup:
    """A stream's hand profile from its first frames, frame by frame: after each frame the
    numbers estimate_hand_profiles gives on every frame so far (with min_bone_samples capped at
    the frames so far), but each frame's pair distances computed once, when it arrives, rather
    than every frame's again on every frame (most of a warm-up frame's cost)."""

    def __init__(self, side: str, frames: int, min_samples: int):
        """frames: the most frames it will take; min_samples: the config's min_bone_samples."""
        self.frames = 0
        self._min_samples = min_samples
        self._defaults = (DEFAULT_BONE_LENGTHS, _default_palm_distances(side))
        # per pair set (bones, palm): [frames, P] distances, both triangulated, both from 3 views
        self._samples = [
            (np.zeros((frames, len(pairs))), np.zeros((frames, len(pairs)), bool), np.zeros((frames, len(pairs)), bool))
            for pairs in (BONES, PALM_PAIRS)
        ]  # fmt: skip

    def add(self, points: np.ndarray, valid: np.ndarray, views: np.ndarray) -> None:
        """One frame's triangulation of the hand: [21, 3], [21], [21]."""
        for pairs, stored in zip((BONES, PALM_PAIRS), self._samples):
            for into, sample in zip(stored, _pair_samples(points[None], valid[None], views[None], pairs)):
                into[self.frames] = sample[0]
        self.frames += 1

    def profile(self) -> tuple[np.ndarray, np.ndarray]:
        """The profile of the frames so far: bone lengths [20] and palm distances [6]."""
        min_samples = min(self._min_samples, self.frames)
        bones, palms = (
            _profile_lengths(*(a[: self.frames] for a in stored), min_samples, defaults)
            for stored, defaults in zip(self._samples, self._defaults)
        )  # fmt: skip
        return bones, palms


def bridge_single_views(
    rig: Rig, pixels: np.ndarray, gated: np.ndarray, tri: Triangulation, present: np.ndarray, links: np.ndarray,
    times: np.ndarray, config: EstimatorConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand-frames seen by one view that batch bridges (:func:`single_view_bridges`), with
    the views that disagree with the hand's motion (:func:`single_view_agreement`) left out.

    -> bridged [T, H], the gated confidences [T, C, H, 21] with those views' at 0, links [T, H].
    """
    def bridges(confidence):
        return single_view_bridges(
            present, hands_seen_by_one_view(confidence), times, links,
            config.single_view_bridge_frames, config.single_view_end_frames, config.max_gap_s,
        )  # fmt: skip

    candidates, _ = bridges(gated)
    if not np.any(candidates):
        return candidates, gated, links
    agree = single_view_agreement(rig, pixels, gated, tri, present, links, candidates, times, config.single_view_gate_m)
    gated = np.where((candidates[:, None] & ~agree)[..., None], 0.0, gated)
    bridged, bridged_links = bridges(gated)
    return bridged, gated, bridged_links


# -- a recording, or a frame, through the stages ----------------------------------------------


@dataclass(eq=False)
class PreparedRecording:
    """A recording after stages 1 to 3: everything the factor graph needs besides its initial
    values, computed once.

    triangulation: robust DLT, points [T, H, 21, 3]. sigma_px: the pixel noise of a confidence-1
    observation (configured, else estimated). gated_confidence: [T, C, H, 21] the effective
    confidences with gated observations at 0 (what the graph uses and its views count).
    present: [T, H] the hand-frames that get variables, single_view ones included. single_view:
    [T, H] those bridged from one view between present frames (:func:`single_view_bridges`).
    links: [T, H] (see :func:`time_links`) between present frames. bone_lengths: [H, 20].
    palm_distances: [H, 6]. motion_sigmas: [H] the sigma of the motion model's prior per hand
    (configured, else learnt: motion_noise.py; NaN for no motion model). bone_sigmas [H, 20] and
    palm_sigmas [H, 6]: the skeleton factors' sigmas (configured, else learnt: shape_noise.py).
    """

    observations: Observations
    triangulation: Triangulation
    sigma_px: float
    gated_confidence: np.ndarray
    present: np.ndarray
    single_view: np.ndarray
    links: np.ndarray
    bone_lengths: np.ndarray
    palm_distances: np.ndarray
    motion_sigmas: np.ndarray
    bone_sigmas: np.ndarray
    palm_sigmas: np.ndarray


def prepare_recording(rig: Rig, detections: Detections, config: EstimatorConfig) -> PreparedRecording:
    """``detections`` through stages 1 to 3 for the factor graph."""
    observations = prepare_observations(rig, detections, config)
    tri = triangulate_observations(rig, observations.pixels, observations.confidence, config)
    sigma_px = config.sigma_px or estimate_pixel_sigma(tri, observations.confidence) or DEFAULT_PIXEL_SIGMA
    gated = gate_observations(observations.confidence, tri, config)
    times = observations.detections.times
    present = hands_present(tri.valid)
    links = time_links(times, present, config.max_gap_s)
    bones, palms = estimate_hand_profiles(tri.points, tri.valid, tri.views, observations.detections.hands, config)
    bone_sigmas, palm_sigmas = hand_shape_sigmas(rig, observations.pixels, observations.confidence, tri, bones, palms, config)
    # The motion noise is learnt from the triangulated tracks alone: a bridged frame has none.
    motion_sigmas = hand_motion_sigmas(tri.points, tri.valid, times, links, present, config.motion_model, config)
    single_view, gated, links = bridge_single_views(rig, observations.pixels, gated, tri, present, links, times, config)
    present = present | single_view
    return PreparedRecording(
        observations, tri, sigma_px, gated, present, single_view, links, bones, palms, motion_sigmas, bone_sigmas, palm_sigmas
    )


@dataclass(eq=False)
class PreparedFrame:
    """One streamed frame after stages 1 to 3, as far as a frame alone can tell.

    pixels: [C, H, 21, 2] undistorted (NaN = unused). gated_confidence: [C, H, 21].
    triangulation: robust DLT, points [H, 21, 3]. present: [H]. pixel_sigma and
    outlier_threshold_px: this frame's samples of the two noise estimates (None: too few
    residuals), which the stream turns into its estimates over its first frames.
    """

    pixels: np.ndarray
    gated_confidence: np.ndarray
    triangulation: Triangulation
    present: np.ndarray
    pixel_sigma: float | None
    outlier_threshold_px: float | None

    def hand(self, h: int) -> "PreparedFrame":
        """Hand ``h`` alone ([C, 1, 21, 2] and so on): what preparing it by itself gives under the
        same outlier threshold, as every point is triangulated on its own; the noise samples
        stay the frame's."""
        k, tri = slice(h, h + 1), self.triangulation
        return PreparedFrame(
            pixels=self.pixels[:, k],
            gated_confidence=self.gated_confidence[:, k],
            triangulation=Triangulation(
                tri.points[k], tri.valid[k], tri.views[k], tri.used[:, k], tri.view_errors[:, k], tri.reprojection_error[k], tri.threshold_px
            ),
            present=self.present[k],
            pixel_sigma=self.pixel_sigma,
            outlier_threshold_px=self.outlier_threshold_px,
        )


def prepare_frame(rig: Rig, frame: FrameDetections, config: EstimatorConfig, threshold_px: float | None) -> PreparedFrame:
    """``frame`` (cameras in rig order) through stages 1 to 3; ``threshold_px`` is the outlier
    threshold the stream has settled on, or None while the frame's own data should pick it."""
    pixels, confidence = undistorted_observations(rig, frame.keypoints, frame.confidence, config)
    tri = triangulate_observations(rig, pixels, confidence, config, threshold_px)
    return PreparedFrame(
        pixels=pixels,
        gated_confidence=gate_observations(confidence, tri, config),
        triangulation=tri,
        present=hands_present(tri.valid),
        pixel_sigma=estimate_pixel_sigma(tri, confidence),
        outlier_threshold_px=tri.threshold_px if np.count_nonzero(tri.used) >= MIN_RESIDUALS else None,
    )
