"""The bone-length and palm priors' strength learnt from the data: how much a hand's bones vary.

The factor graph holds each bone (and each palm distance) of a hand at its profile length with a
Gaussian of sigma ``bone_sigma`` (``palm_sigma``). It is learnt per hand and pair from the
per-frame robust-DLT lengths the profile's medians come from. Their deviations from the profile
hold two parts that time tells apart: the joint centres' own variation (a real detector's
keypoints slide with the skin as the hand bends and turns, so their bones stretch by a few per
cent), which follows the pose and so persists from one frame to the next at 30 fps; and the
DLT's noise (gross detections included), new in every frame. By the method of moments: the
noise's variance is half the mean squared frame-to-frame change of the deviations; the
variation's is the covariance of two disjoint camera sets' own DLT deviations a frame or two
apart (one set's in a frame with the other's in the next two, :func:`shared_variation`): the
variation persists and both sets see it, while a camera's detection error shows in its own set alone, even a tracking
detector's, which persists over frames and which the deviations' own lag-1 moment reads as
variation. A hand seen by fewer than 4 cameras cannot be split so (nor a pair too few frames
of both sets triangulate): its variation is that lag-1 autocovariance. Samples beyond
TRIM_SIGMAS are left out of each moment. The prior's sigma combines the two parts
(:func:`prior_sigma`; the weights measured on the simulator, docs/estimation.md "The bone-length
and palm priors' strength"). A recording costs a few tens of milliseconds, most of it the camera
sets' DLT (:func:`split_triangulations`).
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np

from .camera import Rig
from .config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, EstimatorConfig
from .medians import nan_median
from .skeleton import BONES, PALM_PAIRS, pair_distances
from .triangulation import Triangulation, triangulate_camera_sets

# The range a learnt sigma keeps to (m). No detector's joint centres hold a bone to better than
# a millimetre, nor is the profile's median known better from a short recording; a stiffer prior
# made batch's covariance overconfident (a bridged hand's joints outside their 3-sigma ellipsoids
# on tests/estimators/test_single_view.py's 1 px scene, where the data alone said 0.5 mm).
# 10 cm says nothing (the config field's bound).
SIGMA_BOUNDS = (1e-3, 0.1)
# Fewer consecutive-frame pairs of samples than this and a pair's sigma stays the default.
MIN_SAMPLES = 30
# Deviations further than this many robust spreads (MAD) from the profile are left out: a DLT
# point a gross detection pulled (the robust DLT keeps a few) would otherwise dominate both
# moments.
TRIM_SIGMAS = 4.0
_MAD_TO_SIGMA = 1.4826
# The prior's sigma from the two parts (prior_sigma).
VARIATION_FACTOR = 2.0
NOISE_FACTOR = 0.75
# The variation's weight where it comes from the camera sets (shared_variation): a little more,
# as the sets' weaker DLTs read the simulator's varied bones 1-9% low and palms 6-42% low (L1,
# 3% and 6%) where the lag-1 moment of every camera's DLT reads them within 10%; with 2.0, batch
# was 1.5% worse on L1 with 6% bone variation (docs/estimation.md "The bone-length and palm
# priors' strength").
SETS_VARIATION_FACTOR = 2.25
# How many splits of the cameras into two disjoint sets the shared variation pools: every
# balanced one where there are no more (4 cameras: its 3 ways into pairs), else the interleaved
# one and the rest drawn with SPLIT_SEED. Each split's estimate is unbiased; more splits cut its
# variance a little (they share cameras), and each adds two sets' solves.
MAX_SPLITS = 4
SPLIT_SEED = 0
# The frame lags whose cross-set products shared_variation pools: the variation persists over
# them at 30 fps (a bone's stretch follows the pose), and two lags halve the products' noise.
SHARED_LAGS = (1, 2)
# Frames of a recording whose camera sets are triangulated at once (split_triangulations).
SPLIT_CHUNK_FRAMES = 1024


def pair_support(valid: np.ndarray, views: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[N, P] per frame and joint pair of ``pairs`` [P, 2]: both joints triangulated, and both
    from at least 3 views. valid, views: [N, 21] one hand's triangulation."""
    both = valid[:, pairs[:, 0]] & valid[:, pairs[:, 1]]
    strong = both & (np.minimum(views[:, pairs[:, 0]], views[:, pairs[:, 1]]) >= 3)
    return both, strong


def choose_profile_samples(both: np.ndarray, strong: np.ndarray, min_samples: int) -> np.ndarray:
    """[N, P] which frames' distances a hand profile takes: the ``strong`` ones (3 views), or the
    ``both`` ones (2 views) for a pair left with fewer than ``min_samples`` strong ones."""
    return np.where((strong.sum(axis=0) >= min_samples)[None], strong, both)


def profile_samples(valid: np.ndarray, views: np.ndarray, pairs: np.ndarray, min_samples: int) -> np.ndarray:
    """[N, P] the frames a hand profile takes for ``pairs`` [P, 2] (choose_profile_samples).
    valid, views: [N, 21] one hand's triangulation."""
    return choose_profile_samples(*pair_support(valid, views, pairs), min_samples)


def variation_and_noise(deviations: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pair, the persistent and the frame-to-frame parts (standard deviations, m) of its
    deviations from the profile: deviations [T, P] (a sample minus the profile length; frames
    in time order) where ``ok`` [T, P]. NaN where fewer than MIN_SAMPLES consecutive frames."""
    r = np.where(ok, deviations, np.nan)
    spread = _MAD_TO_SIGMA * nan_median(np.abs(r), axis=0)[None] if np.any(ok) else np.full((1, r.shape[1]), np.nan)
    r = np.where(np.abs(r) <= TRIM_SIGMAS * spread, r, np.nan)
    now, after = r[:-1], r[1:]
    both = np.isfinite(now) & np.isfinite(after)
    count = both.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        persistent = np.where(both, now * after, 0.0).sum(axis=0) / count
        fresh = np.where(both, (after - now) ** 2, 0.0).sum(axis=0) / (2.0 * count)
    enough = count >= MIN_SAMPLES
    return np.where(enough, np.sqrt(np.maximum(persistent, 0.0)), np.nan), np.where(enough, np.sqrt(fresh), np.nan)


def camera_splits(n_cameras: int) -> np.ndarray:
    """[S, C] bool: one set of each split of ``n_cameras`` cameras into two disjoint sets of at
    least 2 (the other set is the rest), balanced (sizes C // 2 and the rest). None under 4
    cameras; every such split when they are at most MAX_SPLITS; else the interleaved one (even
    and odd cameras: a ring's cameras in order each see the hand from all round) and
    MAX_SPLITS - 1 others drawn with SPLIT_SEED."""
    if n_cameras < 4:
        return np.zeros((0, n_cameras), bool)
    size = n_cameras // 2

    def key(members) -> tuple[int, ...]:
        """A split named by its smaller set, or by the one holding camera 0 (sizes equal)."""
        members = set(members)
        rest = set(range(n_cameras)) - members
        if len(members) > len(rest) or (len(members) == len(rest) and 0 not in members):
            members = rest
        return tuple(sorted(members))

    balanced = math.comb(n_cameras, size) // (2 if 2 * size == n_cameras else 1)
    if balanced <= MAX_SPLITS:
        chosen = sorted({key(c) for c in itertools.combinations(range(n_cameras), size)})
    else:
        chosen = [key(range(0, n_cameras, 2))]
        rng = np.random.default_rng(SPLIT_SEED)
        while len(chosen) < MAX_SPLITS:
            drawn = key(rng.permutation(n_cameras)[:size].tolist())
            if drawn not in chosen:
                chosen.append(drawn)
    masks = np.zeros((len(chosen), n_cameras), bool)
    for i, members in enumerate(chosen):
        masks[i, list(members)] = True
    return masks


def split_triangulations(
    rig: Rig, pixels: np.ndarray, confidence: np.ndarray, tri: Triangulation
) -> tuple[np.ndarray, np.ndarray]:
    """Each split's (camera_splits) two camera sets' own DLT: points [S, 2, T, H, 21, 3] and
    valid [S, 2, T, H, 21]. A set's DLT is the robust DLT's last solve over the set's own
    views: ``tri``'s inliers (tri.used [C, T, H, 21]) among its cameras, from the undistorted
    ``pixels`` [T, C, H, 21, 2] and effective ``confidence`` [T, C, H, 21] ``tri`` came from."""
    splits = camera_splits(len(rig))
    sets = np.stack([splits, ~splits], axis=1).reshape(-1, len(rig))  # [2S, C]: A, B, A, B, ...
    points = np.empty((len(sets),) + tri.points.shape)
    valid = np.empty((len(sets),) + tri.valid.shape, bool)
    # A few numbers per point and camera while each chunk is solved: chunks of frames keep that
    # bounded on long recordings (18,000 frames x 12 cameras would hold about 290 MB at once).
    for start in range(0, len(tri.points), SPLIT_CHUNK_FRAMES):
        chunk = slice(start, start + SPLIT_CHUNK_FRAMES)
        inliers = np.where(tri.used[:, chunk] & tri.valid[None, chunk], np.moveaxis(confidence[chunk], 1, 0), 0.0)
        points[:, chunk], valid[:, chunk] = triangulate_camera_sets(rig, np.moveaxis(pixels[chunk], 1, 0), inliers, sets, tri.points[chunk])
    return points.reshape((len(splits), 2) + tri.points.shape), valid.reshape((len(splits), 2) + tri.valid.shape)


def shared_variation(lengths: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Per pair, the standard deviation (m) of the persistent length variation two disjoint
    camera sets share: lengths [S, 2, T, P] each split's two sets' per-frame lengths (frames in
    time order) where ``ok`` [S, 2, T, P]. Each set's deviations from its own median, beyond
    TRIM_SIGMAS robust spreads left out; the mean product of one set's deviation with the
    other's SHARED_LAGS frames later, both ways round, pooled over the lags and splits: the
    lag-1 moment of variation_and_noise, across the sets (and at lag 2). The hand's own variation is seen by
    both sets and persists over those frames; a camera's own error, persistent or not, shows in
    one set alone. Not in the same frame: the robust DLT chose each frame's inliers about a
    point every view pulled, so each set keeps the views whose errors lean the way the other set
    pulled it, and the sets' errors covary within a frame (1.7 mm^2 of 29 per coordinate on
    L2), not across frames (-0.2). NaN where fewer than MIN_SAMPLES products in all."""
    r = np.where(ok, lengths, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a set that never has the pair: all NaN
        r = r - np.nanmedian(r, axis=2, keepdims=True)
        spread = _MAD_TO_SIGMA * np.nanmedian(np.abs(r), axis=2, keepdims=True)
    with np.errstate(invalid="ignore"):
        r = np.where(np.abs(r) <= TRIM_SIGMAS * spread, r, np.nan)
    total, count = 0.0, 0
    for lag in SHARED_LAGS:
        for now, after in ((r[:, 0, :-lag], r[:, 1, lag:]), (r[:, 1, :-lag], r[:, 0, lag:])):
            both = np.isfinite(now) & np.isfinite(after)
            total = total + np.where(both, now * after, 0.0).sum(axis=(0, 1))
            count = count + both.sum(axis=(0, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        shared = total / count
    return np.where(count >= MIN_SAMPLES, np.sqrt(np.maximum(shared, 0.0)), np.nan)


def prior_sigma(variation: np.ndarray, noise: np.ndarray, default: float, variation_factor=VARIATION_FACTOR) -> np.ndarray:
    """The prior's sigma of each pair from its deviations' persistent and frame-to-frame parts
    (m): sqrt((variation_factor variation)^2 + (NOISE_FACTOR noise)^2), ``default`` where the
    data could not tell, within SIGMA_BOUNDS. variation_factor: a number, or one per pair."""
    sigma = np.hypot(variation_factor * variation, NOISE_FACTOR * noise)
    return np.clip(np.where(np.isfinite(sigma), sigma, default), *SIGMA_BOUNDS)


def pair_parts(
    tri: Triangulation, split: tuple[np.ndarray, np.ndarray], pairs: np.ndarray, lengths: np.ndarray, min_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[H, P] each hand's variation and [H, P] its noise (standard deviations, m) for ``pairs``
    [P, 2] about its profile ``lengths`` [H, P], and [H, P] where the variation is the sets':
    the variation the camera sets of ``split`` (split_triangulations of ``tri``) share, the
    lag-1 one of tri's own where they cannot tell (fewer than 4 cameras, too few frames); the
    noise from tri. NaN where neither can tell."""
    H = lengths.shape[0]
    set_points, set_valid = split
    variation, noise, from_sets = np.zeros((H, len(pairs))), np.zeros((H, len(pairs))), np.zeros((H, len(pairs)), bool)
    for h in range(H):
        ok = profile_samples(tri.valid[:, h], tri.views[:, h], pairs, min_samples)
        persistent, noise[h] = variation_and_noise(pair_distances(tri.points[:, h], pairs) - lengths[h], ok)
        set_ok = set_valid[..., h, pairs[:, 0]] & set_valid[..., h, pairs[:, 1]]  # [S, 2, T, P]
        shared = shared_variation(pair_distances(set_points[..., h, :, :], pairs), set_ok)
        from_sets[h] = np.isfinite(shared)
        variation[h] = np.where(from_sets[h], shared, persistent)
    return variation, noise, from_sets


def hand_shape_sigmas(
    rig: Rig, pixels: np.ndarray, confidence: np.ndarray, tri: Triangulation, bones: np.ndarray, palms: np.ndarray,
    config: EstimatorConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """[H, 20] the bone-length factors' sigmas and [H, 6] the palm factors': the configured
    value where there is one, else learnt per hand and pair from its robust DLT (``tri`` of
    the undistorted ``pixels`` [T, C, H, 21, 2] with effective ``confidence`` [T, C, H, 21],
    points [T, H, 21, 3], frames in time order) about its profile (``bones`` [H, 20], ``palms``
    [H, 6]) (pair_parts), the default where the data cannot tell."""
    H = bones.shape[0]
    learns = config.bone_sigma is None or config.palm_sigma is None
    split = split_triangulations(rig, pixels, confidence, tri) if learns else None
    sigmas = []
    for pairs, lengths, value, default in ((BONES, bones, config.bone_sigma, DEFAULT_BONE_SIGMA), (PALM_PAIRS, palms, config.palm_sigma, DEFAULT_PALM_SIGMA)):
        if value is None:
            variation, noise, from_sets = pair_parts(tri, split, pairs, lengths, config.min_bone_samples)
            sigmas.append(prior_sigma(variation, noise, default, np.where(from_sets, SETS_VARIATION_FACTOR, VARIATION_FACTOR)))
        else:
            sigmas.append(np.full((H, len(pairs)), float(value)))
    return sigmas[0], sigmas[1]
