"""A hand profile's lengths are the true ones where the triangulation's noise lengthens every
distance (prepare.robust_lengths: the median less the noise's lengthening)."""

import numpy as np

from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.prepare import estimate_hand_profiles, noise_lengthening_removed, pair_medians
from handgraph.estimators.skeleton import BONES, DEFAULT_BONE_LENGTHS, NUM_JOINTS, PALM_PAIRS, articulated_hand, pair_distances
from handgraph.estimators.types import HandSlot

FRAMES = 2400
NOISE_M = 0.002  # per axis and joint
SIDE = "left"


def _profile(points: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One hand's profile from its triangulated joints [F, 21, 3], each from 3 views."""
    valid = np.isfinite(points).all(axis=-1) if valid is None else valid
    views = np.full(valid.shape, 3)
    bones, palms = estimate_hand_profiles(points[:, None], valid[:, None], views[:, None], (HandSlot(SIDE),), EstimatorConfig())
    return bones[0], palms[0]


def _plain_medians(points: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """[P] the median distance of each pair over frames (the profile's rule before the correction)."""
    return pair_medians(pair_distances(points, pairs), np.ones((len(points), len(pairs)), bool))[0]


def _turning_hand(lengths_per_frame: np.ndarray | None = None) -> np.ndarray:
    """[F, 21, 3] the default hand turning about the vertical and moving: a rigid motion, so
    every frame holds the true lengths (or the frame's ``lengths_per_frame`` [F, 20])."""
    angles = np.linspace(0.0, 2.0 * np.pi, FRAMES)
    frames = []
    for t, angle in enumerate(angles):
        hand = articulated_hand(SIDE, lengths=None if lengths_per_frame is None else lengths_per_frame[t])
        c, s = np.cos(angle), np.sin(angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        frames.append(hand @ rotation.T + np.array([0.3, -0.1, 1.0]) + 0.05 * np.sin(angle))
    return np.stack(frames)


def _true_lengths() -> tuple[np.ndarray, np.ndarray]:
    hand = articulated_hand(SIDE)
    return pair_distances(hand, BONES), pair_distances(hand, PALM_PAIRS)


def test_a_noisy_hand_s_profile_is_the_true_one_where_the_median_is_long():
    """20 mm bones with 2 mm noise per axis and joint: the plain median is s^2 / L long (8 mm^2
    / L, 0.4 mm on a 20 mm bone); the profile's mean error under 30% of that, bones and palm
    distances alike."""
    truth = _turning_hand()
    noisy = truth + np.random.default_rng(0).normal(0.0, NOISE_M, truth.shape)
    bones, palms = _profile(noisy)
    for pairs, found, true in zip((BONES, PALM_PAIRS), (bones, palms), _true_lengths()):
        lengthening = 2 * NOISE_M**2 / true  # the two joints' error: variance 2 s^2 per axis
        plain = _plain_medians(noisy, pairs) - true
        assert np.mean(plain) > 0.7 * np.mean(lengthening), "the plain median is measurably long"
        assert abs(np.mean(found - true)) < 0.3 * np.mean(lengthening)
        assert np.sqrt(np.mean((found - true) ** 2)) < 0.5 * np.sqrt(np.mean(plain**2))
    short = int(np.argmin(DEFAULT_BONE_LENGTHS))
    assert DEFAULT_BONE_LENGTHS[short] < 0.025
    assert _plain_medians(noisy, BONES)[short] - _true_lengths()[0][short] > 0.2e-3


def test_a_noiseless_hand_s_profile_is_its_lengths():
    truth = _turning_hand()
    bones, palms = _profile(truth)
    true_bones, true_palms = _true_lengths()
    np.testing.assert_allclose(bones, true_bones, rtol=1e-12)
    np.testing.assert_allclose(palms, true_palms, rtol=1e-12)
    np.testing.assert_allclose(bones, _plain_medians(truth, BONES), rtol=1e-12)


def test_bones_that_vary_slowly_are_not_taken_for_noise():
    """Bones stretching by 8% over seconds (a real detector's joint centres sliding with the
    pose) and 2 mm noise: the variation persists from frame to frame and lengthens nothing, so
    only the noise's share comes off (the whole spread's would take 0.0032 L more, 0.1 mm of a
    30 mm bone)."""
    stretch = 1.0 + 0.08 * np.sin(np.linspace(0.0, 6.0 * np.pi, FRAMES))  # symmetric: its median is 1
    truth = _turning_hand(DEFAULT_BONE_LENGTHS[None] * stretch[:, None])
    noisy = truth + np.random.default_rng(1).normal(0.0, NOISE_M, truth.shape)
    bones, _ = _profile(noisy)
    true_bones = _true_lengths()[0]
    assert abs(np.mean(bones - true_bones)) < 0.3 * np.mean(2 * NOISE_M**2 / true_bones)


def test_too_few_consecutive_frames_keep_the_plain_median():
    """Frames of a pair never consecutive: its frame-to-frame noise is not known, and its
    length stays the median."""
    truth = _turning_hand()
    noisy = truth + np.random.default_rng(2).normal(0.0, NOISE_M, truth.shape)
    valid = np.ones((FRAMES, NUM_JOINTS), bool)
    valid[1::2] = False
    bones, _ = _profile(np.where(valid[..., None], noisy, np.nan), valid)
    np.testing.assert_array_equal(bones, _plain_medians(noisy[::2], BONES))


def test_the_correction_never_takes_more_than_half_a_length():
    np.testing.assert_array_equal(
        noise_lengthening_removed(np.array([0.02, 0.02, 0.02]), np.array([0.002, 0.05, np.nan])),
        np.array([0.02 - 0.002**2 / 0.02, 0.01, 0.02]),
    )
