"""The bone-length and palm priors' strength learnt from the data (shape_noise.py), and the
simulator's bone variation it is measured on."""

import dataclasses

import numpy as np
import pytest

from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, ConfigError, EstimatorConfig, load_config
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.prepare import estimate_hand_profiles, prepare_observations, prepare_recording, triangulate_observations
from handgraph.estimators.shape_noise import SIGMA_BOUNDS, hand_shape_sigmas, profile_samples, variation_and_noise
from handgraph.estimators.simulation import hand_motion, level, observe, ring_rig, simulate_operating_room
from handgraph.estimators.skeleton import BONES, PALM_PAIRS, pair_distances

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
