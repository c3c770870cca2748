"""The bone-length and palm priors' strength learnt from the data (shape_noise.py), and the
simulator's bone variation it is measured on."""

import dataclasses

import numpy as np
import pytest

from handgraph.estimators import shape_noise
from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, ConfigError, EstimatorConfig, load_config
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.prepare import estimate_hand_profiles, prepare_observations, prepare_recording, triangulate_observations
from handgraph.estimators.shape_noise import (
    SIGMA_BOUNDS,
    camera_splits,
    hand_shape_sigmas,
    pair_parts,
    prior_sigma,
    profile_samples,
    split_triangulations,
    variation_and_noise,
)
from handgraph.estimators.simulation import hand_motion, level, observe, ring_rig, simulate_operating_room
from handgraph.estimators.skeleton import BONES, PALM_PAIRS, pair_distances
from handgraph.estimators.types import Detections

FRAMES = 120


def l1(variation: float = 0.0, **detector):
    spec = level("L1")
    spec = dataclasses.replace(
        spec, scene=dataclasses.replace(spec.scene, bone_variation=variation), detector=dataclasses.replace(spec.detector, **detector)
    )
    return simulate_operating_room(spec, frames=FRAMES, seed=1)


@pytest.fixture(scope="module")
def rigid():
    return l1()


@pytest.fixture(scope="module")
def varied():
    return l1(0.05)


def learnt_parts(sequence, config=EstimatorConfig()):
    """Per hand, the learnt persistent variation and frame-to-frame noise of each bone [H, 20]
    and the truth's standard deviation of each bone's length [H, 20] (m)."""
    observations = prepare_observations(sequence.rig, sequence.detections, config)
    tri = triangulate_observations(sequence.rig, observations.pixels, observations.confidence, config)
    bones, _ = estimate_hand_profiles(tri.points, tri.valid, tri.views, observations.detections.hands, config)
    variation, noise = [], []
    for h in range(2):
        ok = profile_samples(tri.valid[:, h], tri.views[:, h], BONES, config.min_bone_samples)
        v, n = variation_and_noise(pair_distances(tri.points[:, h], BONES) - bones[h], ok)
        variation.append(v)
        noise.append(n)
    truth = np.nanstd(pair_distances(sequence.truth, BONES), axis=0)
    return np.array(variation), np.array(noise), truth


def rms(values: np.ndarray, axis=-1) -> np.ndarray:
    return np.sqrt(np.nanmean(values**2, axis=axis))


def test_the_simulated_bones_vary_by_the_set_share_and_nothing_else_changes(rigid, varied):
    """bone_variation stretches each bone by its relative standard deviation (within 30% over a
    few seconds of its 0.5 Hz waves) and draws from its own generator: the wrists (which no bone
    length moves) are where the rigid scene has them."""
    lengths = pair_distances(varied.truth, BONES)  # [T, 2, 20]
    relative = np.std(lengths, axis=0) / np.mean(lengths, axis=0)
    assert rms(relative.ravel()) == pytest.approx(0.05, rel=0.3)
    assert np.allclose(np.std(pair_distances(rigid.truth, BONES), axis=0), 0.0, atol=1e-12)
    np.testing.assert_array_equal(varied.truth[:, :, 0], rigid.truth[:, :, 0])


def test_learnt_variation_recovers_a_known_bone_variation_within_20_percent(varied):
    """From the DLT of the simulator's detections (L1: occlusion, outliers, heavy-tailed pixel
    noise), each hand's learnt variation (RMS over its bones) is within 20% of the truth's."""
    variation, noise, truth = learnt_parts(varied)
    for h in range(2):
        assert rms(variation[h]) == pytest.approx(rms(truth[h]), rel=0.2), h


def tracked(n_cameras: int, frames: int = FRAMES, seed: int = 1, correlation: float = 0.9, error_px: float = 4.0):
    """A ring rig and its detections of two moving hands whose bones are rigid, each camera's
    each joint off by its own AR(1) error (``correlation`` from one frame to the next,
    ``error_px`` per axis), as a tracking detector's persist, on top of 1 px of fresh noise."""
    rig = ring_rig(n_cameras)
    detections = observe(rig, hand_motion(frames, seed=seed), noise_px=1.0, seed=seed)
    rng = np.random.default_rng(seed)
    error = np.zeros(detections.keypoints.shape)  # [T, C, H, 21, 2]
    error[0] = rng.normal(0.0, error_px, error.shape[1:])
    for t in range(1, frames):
        error[t] = correlation * error[t - 1] + np.sqrt(1 - correlation**2) * rng.normal(0.0, error_px, error.shape[1:])
    keypoints = detections.keypoints + error
    return rig, Detections(keypoints, detections.confidence, detections.frames, detections.times, detections.cameras, detections.hands)


def bone_parts(rig, detections):
    """The learner's bone variation [H, 20] (from the camera sets), today's rule's (the lag-1
    moment of the DLT of every camera) and the noise [H, 20] (m), and the prepared recording."""
    prepared = prepare_recording(rig, detections, EstimatorConfig())
    tri, observations = prepared.triangulation, prepared.observations
    split = split_triangulations(rig, observations.pixels, observations.confidence, tri)
    shared, noise, from_sets = pair_parts(tri, split, BONES, prepared.bone_lengths, EstimatorConfig().min_bone_samples)
    assert np.all(from_sets)  # 8 or 12 cameras: every bone's from the sets
    no_sets = (split[0][:0], split[1][:0])
    lag1, _, _ = pair_parts(tri, no_sets, BONES, prepared.bone_lengths, EstimatorConfig().min_bone_samples)
    return shared, lag1, noise, prepared


def test_camera_splits_are_disjoint_balanced_and_fixed():
    """Under 4 cameras none; 4: their 3 ways into pairs; more: the interleaved split and others
    drawn with a fixed seed, each a set of C // 2 cameras (the other set the rest)."""
    assert camera_splits(3).shape == (0, 3)
    four = camera_splits(4)
    assert four.shape == (3, 4) and np.all(four.sum(axis=1) == 2) and np.all(four[:, 0])
    assert len({tuple(row) for row in four}) == 3
    twelve = camera_splits(12)
    assert twelve.shape == (4, 12) and np.all(twelve.sum(axis=1) == 6) and len({tuple(row) for row in twelve}) == 4
    np.testing.assert_array_equal(twelve[0], np.arange(12) % 2 == 0)
    np.testing.assert_array_equal(twelve, camera_splits(12))
    assert np.all(camera_splits(5).sum(axis=1) == 2)


def test_the_camera_sets_recover_a_known_bone_variation_within_20_percent(varied):
    """The variation the learner takes on 12 cameras (the camera sets'), RMS over each hand's
    bones, is within 20% of the truth's, as today's rule's was."""
    shared, _, _, _ = bone_parts(varied.rig, varied.detections)
    truth = np.nanstd(pair_distances(varied.truth, BONES), axis=0)
    for h in range(2):
        assert rms(shared[h]) == pytest.approx(rms(truth[h]), rel=0.2), h


def test_a_persistent_per_camera_error_is_not_learnt_as_variation():
    """Rigid bones, 8 cameras whose errors persist over frames (AR(1), 0.9), 8 s: today's rule
    reads the errors as 1.57-1.72 mm of variation (median over the bones of both hands; seeds
    0-7), the camera sets share 0-0.35 mm (at most 22% of it), so the bone factors keep 1.0-1.04
    mm where today's rule had 3.2-3.5 mm (at most 32% of it)."""
    shared, lag1, noise, prepared = bone_parts(*tracked(8, frames=240))
    assert np.median(lag1) > 1e-3  # the defect: today's rule is fooled
    assert np.median(shared) < np.median(lag1) / 3.0 and np.median(shared) < 0.6e-3
    todays = prior_sigma(lag1, noise, DEFAULT_BONE_SIGMA)
    assert np.median(prepared.bone_sigmas) < 0.5 * np.median(todays) and np.median(todays) > 2.5e-3


def test_fewer_than_4_cameras_learn_by_todays_rule_exactly():
    """3 cameras cannot be split into two sets that each triangulate: the sigmas are today's
    rule's (the lag-1 moment of the deviations from the profile), to the bit."""
    rig, detections = tracked(3)
    prepared = prepare_recording(rig, detections, EstimatorConfig())
    tri = prepared.triangulation
    for pairs, lengths, learnt, default in (
        (BONES, prepared.bone_lengths, prepared.bone_sigmas, DEFAULT_BONE_SIGMA),
        (PALM_PAIRS, prepared.palm_distances, prepared.palm_sigmas, DEFAULT_PALM_SIGMA),
    ):
        for h in range(2):
            ok = profile_samples(tri.valid[:, h], tri.views[:, h], pairs, EstimatorConfig().min_bone_samples)
            todays = prior_sigma(*variation_and_noise(pair_distances(tri.points[:, h], pairs) - lengths[h], ok), default)
            np.testing.assert_array_equal(learnt[h], todays)
    assert np.all(prepared.bone_sigmas > 2e-3)  # and fooled, as today: the persistent errors read as variation


def test_rigid_bones_learn_little_variation_and_more_pixel_noise_a_weaker_prior(rigid, varied):
    """Rigid bones: a learnt variation under a third of the varied scene's; twice the pixel
    noise: a larger frame-to-frame part, so weaker bone-length factors."""
    rigid_variation, rigid_noise, _ = learnt_parts(rigid)
    varied_variation, _, _ = learnt_parts(varied)
    assert np.all(rms(rigid_variation) < rms(varied_variation) / 3.0)
    noisy = l1(noise_px=10.0)
    _, noisy_noise, _ = learnt_parts(noisy)
    assert np.all(rms(noisy_noise) > 1.5 * rms(rigid_noise))
    quiet = prepare_recording(rigid.rig, rigid.detections, EstimatorConfig())
    loud = prepare_recording(noisy.rig, noisy.detections, EstimatorConfig())
    assert np.all(np.median(loud.bone_sigmas, axis=1) > 1.5 * np.median(quiet.bone_sigmas, axis=1))
    assert np.all((quiet.bone_sigmas >= SIGMA_BOUNDS[0]) & (quiet.bone_sigmas <= SIGMA_BOUNDS[1]))


def test_the_learnt_sigmas_follow_the_variation(rigid, varied):
    """Batch's default learns its sigmas per hand and pair: bones that vary get weaker factors."""
    still = prepare_recording(rigid.rig, rigid.detections, EstimatorConfig())
    moving = prepare_recording(varied.rig, varied.detections, EstimatorConfig())
    assert still.bone_sigmas.shape == (2, len(BONES)) and still.palm_sigmas.shape == (2, len(PALM_PAIRS))
    assert np.all(np.median(moving.bone_sigmas, axis=1) > np.median(still.bone_sigmas, axis=1))


def test_a_config_value_overrides_the_learnt_sigmas(varied):
    config = EstimatorConfig(bone_sigma=0.003, palm_sigma=0.005)
    prepared = prepare_recording(varied.rig, varied.detections, config)
    assert np.all(prepared.bone_sigmas == 0.003) and np.all(prepared.palm_sigmas == 0.005)
    # Either one alone: the other is still learnt.
    only_bones = prepare_recording(varied.rig, varied.detections, EstimatorConfig(bone_sigma=0.003))
    assert np.all(only_bones.bone_sigmas == 0.003) and not np.all(only_bones.palm_sigmas == DEFAULT_PALM_SIGMA)


def test_too_few_samples_keep_the_default():
    """A hand seen for fewer frames than the moments need keeps the default sigmas."""
    rig = ring_rig(4)
    truth = hand_motion(20, seed=2)
    detections = observe(rig, truth, noise_px=1.0, seed=2)
    prepared = prepare_recording(rig, detections, EstimatorConfig())
    assert np.all(prepared.bone_sigmas == DEFAULT_BONE_SIGMA) and np.all(prepared.palm_sigmas == DEFAULT_PALM_SIGMA)
    tri = prepared.triangulation
    observations = prepared.observations
    bones, palms = hand_shape_sigmas(
        rig, observations.pixels, observations.confidence, tri, prepared.bone_lengths, prepared.palm_distances, EstimatorConfig(bone_sigma=0.002)
    )
    assert np.all(bones == 0.002) and np.all(palms == DEFAULT_PALM_SIGMA)


def test_a_stream_uses_the_default_sigmas_for_null_ones():
    """Streams do not learn them: null is DEFAULT_BONE_SIGMA and DEFAULT_PALM_SIGMA, exactly."""
    rig = ring_rig(4)
    truth = hand_motion(40, seed=4)
    detections = observe(rig, truth, noise_px=1.0, seed=4)
    runs = []
    for config in (EstimatorConfig(), EstimatorConfig(bone_sigma=DEFAULT_BONE_SIGMA, palm_sigma=DEFAULT_PALM_SIGMA)):
        smoother = IncrementalSmoother(rig, config, detections.hands)
        runs.append(np.stack([smoother.add(frame).joints for frame in detections]))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize(
    "field, value",
    [("bone_sigma", 1e-5), ("bone_sigma", 0.5), ("bone_sigma", "4 mm"), ("palm_sigma", 0.0), ("palm_sigma", -1.0), ("palm_sigma", float("nan"))],
)
def test_bad_sigmas_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError) as info:
        EstimatorConfig(**{field: value})
    assert info.value.field == field and field in str(info.value)
    assert "null or" in str(info.value) or "a number or null" in str(info.value)


def test_a_bad_sigma_in_a_config_file_names_the_file_and_the_field(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[estimator]\nbone_sigma = 4\n")  # millimetres where metres belong
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.field == "bone_sigma" and str(path) in str(info.value) and "[0.0001, 0.1]" in str(info.value)
    path.write_text("[estimator]\nbone_sigma = 0.003\n")
    assert load_config(path).bone_sigma == 0.003 and load_config(path).palm_sigma is None


def test_the_camera_sets_are_triangulated_alike_in_chunks_of_frames(monkeypatch):
    """A recording longer than a chunk of frames gets, chunk by chunk, exactly the camera sets'
    points that one pass over all its frames gives (chunks bound the memory, not the result)."""
    rig, detections = tracked(8, frames=40)
    prepared = prepare_recording(rig, detections, EstimatorConfig())
    arguments = (rig, prepared.observations.pixels, prepared.observations.confidence, prepared.triangulation)
    whole = split_triangulations(*arguments)
    monkeypatch.setattr(shape_noise, "SPLIT_CHUNK_FRAMES", 7)  # 6 chunks, the last one short
    chunked = split_triangulations(*arguments)
    np.testing.assert_array_equal(chunked[1], whole[1])
    np.testing.assert_array_equal(chunked[0], whole[0])
    assert whole[1].any()
