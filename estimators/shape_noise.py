"""The bone-length and palm priors' strength learnt from the data: how much a hand's bones vary.

The factor graph holds each bone (and each palm distance) of a hand at its profile length with a
Gaussian of sigma ``bone_sigma`` (``palm_sigma``). It is learnt per hand and pair from the
per-frame robust-DLT lengths the profile's medians come from. Their deviations from the profile
hold two parts that time tells apart: the joint centres' own variation (a real detector's
keypoints slide with the skin as the hand bends and turns, so their bones stretch by a few per
cent), which follows the pose and so persists from one frame to the next at 30 fps; and the
DLT's noise (gross detections included), new in every frame. By the method of moments on
consecutive frames: the persistent variance is the deviations' lag-1 autocovariance, the noise's
half the mean squared frame-to-frame change, each with the samples beyond TRIM_SIGMAS left out.
The prior's sigma combines them (:func:`prior_sigma`; the weights measured on the simulator,
docs/estimation.md "The bone-length and palm priors' strength"). A hand costs a few milliseconds.
"""

from __future__ import annotations

import numpy as np

from .config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, EstimatorConfig
from .skeleton import BONES, PALM_PAIRS, pair_distances
from .triangulation import Triangulation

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
    spread = _MAD_TO_SIGMA * np.nanmedian(np.abs(r), axis=0, keepdims=True) if np.any(ok) else np.full((1, r.shape[1]), np.nan)
    r = np.where(np.abs(r) <= TRIM_SIGMAS * spread, r, np.nan)
    now, after = r[:-1], r[1:]
    both = np.isfinite(now) & np.isfinite(after)
    count = both.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        persistent = np.where(both, now * after, 0.0).sum(axis=0) / count
        fresh = np.where(both, (after - now) ** 2, 0.0).sum(axis=0) / (2.0 * count)
    enough = count >= MIN_SAMPLES
    return np.where(enough, np.sqrt(np.maximum(persistent, 0.0)), np.nan), np.where(enough, np.sqrt(fresh), np.nan)


def prior_sigma(variation: np.ndarray, noise: np.ndarray, default: float) -> np.ndarray:
    """The prior's sigma of each pair from its deviations' persistent and frame-to-frame parts
    (m): sqrt((VARIATION_FACTOR variation)^2 + (NOISE_FACTOR noise)^2), ``default`` where the
    data could not tell, within SIGMA_BOUNDS."""
    sigma = np.hypot(VARIATION_FACTOR * variation, NOISE_FACTOR * noise)
    return np.clip(np.where(np.isfinite(sigma), sigma, default), *SIGMA_BOUNDS)


def hand_shape_sigmas(tri: Triangulation, bones: np.ndarray, palms: np.ndarray, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """[H, 20] the bone-length factors' sigmas and [H, 6] the palm factors': the configured
    value where there is one, else learnt per hand and pair from its robust DLT (tri.points
    [T, H, 21, 3], frames in time order) about its profile (``bones`` [H, 20], ``palms``
    [H, 6]), the default where the data cannot tell."""
    H = bones.shape[0]
    sigmas = []
    for pairs, lengths, value, default in ((BONES, bones, config.bone_sigma, DEFAULT_BONE_SIGMA), (PALM_PAIRS, palms, config.palm_sigma, DEFAULT_PALM_SIGMA)):
        if value is not None:
            sigmas.append(np.full((H, len(pairs)), float(value)))
            continue
        learnt = np.zeros((H, len(pairs)))
        for h in range(H):
            ok = profile_samples(tri.valid[:, h], tri.views[:, h], pairs, config.min_bone_samples)
            variation, noise = variation_and_noise(pair_distances(tri.points[:, h], pairs) - lengths[h], ok)
            learnt[h] = prior_sigma(variation, noise, default)
        sigmas.append(learnt)
    return sigmas[0], sigmas[1]
