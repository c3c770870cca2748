"""The motion noise learnt from the data (motion_noise.py), in batch and over a stream's warm-up."""

import pickle

import numpy as np
import pytest

from handgraph.estimators.config import DEFAULT_SIGMA_ACCELERATION, DEFAULT_SIGMA_VELOCITY, EstimatorConfig
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.motion_noise import (
    ROBUST_ROUNDS, MotionSigmaSearch, _likelihood_fit, _prepared, cross_validated_motion_sigma, joints_per_segment, learn_motion_sigma,
    motion_series, sigma_bounds, validated_motion_sigma,
)
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig

FPS = 30.0


def process(model: str, sigma: float, frames: int, rng) -> np.ndarray:
    """[T, 21, 3] joints whose k-th difference is the motion model's process noise of ``sigma``:
    a random walk (constant position) or a random walk of the velocity (constant velocity)."""
    dt = 1.0 / FPS
    if model == "constant_position":
        return np.cumsum(rng.normal(0.0, sigma * dt, (frames, 21, 3)), axis=0)
    velocity = np.cumsum(rng.normal(0.0, sigma * dt, (frames, 21, 3)), axis=0)
    return np.cumsum(velocity * dt, axis=0)


def observed_process(model: str, sigma: float, rng, outliers: float = 0.0):
    """300 frames of :func:`process` observed through 3 mm of noise, with a fifth of the
    values missing, a break in the track and a share ``outliers`` of the values 5 cm off:
    the learners' arguments but the start and bounds."""
    frames = 300
    truth = process(model, sigma, frames, rng)
    observed = truth + rng.normal(0.0, 0.003, truth.shape)
    wrong = rng.random((frames, 21)) < outliers
    observed[wrong] += 0.05 * rng.choice([-1.0, 1.0], (wrong.sum(), 3))
    valid = rng.random((frames, 21)) > 0.2
    links = np.arange(frames) - 1
    links[150] = -1  # a new segment
    return observed, valid, np.arange(frames) / FPS, links, np.ones(frames, bool), model


PROCESSES = [("constant_velocity", 1.0), ("constant_velocity", 20.0), ("constant_position", 0.05), ("constant_position", 0.5)]


@pytest.mark.parametrize("model, sigma", PROCESSES)
def test_learnt_noise_recovers_a_known_process_noise(model, sigma):
    """Observed through 3 mm of noise with a fifth of the values missing and a break in the
    track, the process noise comes back within 20%."""
    args = observed_process(model, sigma, np.random.default_rng(3))
    learnt = learn_motion_sigma(*args, 3.0 * sigma, sigma_bounds(model))
    assert learnt == pytest.approx(sigma, rel=0.2)


@pytest.mark.parametrize("model, sigma", PROCESSES)
def test_cross_validated_noise_recovers_a_known_process_noise(model, sigma):
    """Batch's learner, on the same tracks: within 20% too."""
    args = observed_process(model, sigma, np.random.default_rng(3))
    learnt = cross_validated_motion_sigma(*args, 3.0 * sigma, sigma_bounds(model))
    assert learnt == pytest.approx(sigma, rel=0.2)


@pytest.mark.parametrize("model, sigma", PROCESSES)
def test_cross_validated_noise_is_never_above_the_likelihoods(model, sigma):
    """On tracks drawn from the model the held-out score asks for a weaker prior than the
    likelihood's (2-20% above it, measured), which batch does not follow."""
    args = observed_process(model, sigma, np.random.default_rng(4))
    likelihood = _likelihood_fit(*_prepared(*args, 3.0 * sigma, sigma_bounds(model)), rounds=ROBUST_ROUNDS)[0]
    assert cross_validated_motion_sigma(*args, 3.0 * sigma, sigma_bounds(model)) == pytest.approx(likelihood, rel=1e-12)


def test_cross_validated_noise_shrugs_off_gross_outliers():
    """With 3% of the DLT points 5 cm off, batch's learner stays within 20% of the process noise."""
    args = observed_process("constant_velocity", 1.0, np.random.default_rng(3), outliers=0.03)
    assert cross_validated_motion_sigma(*args, 3.0, sigma_bounds("constant_velocity")) == pytest.approx(1.0, rel=0.2)


def test_too_short_a_track_says_nothing():
    rng = np.random.default_rng(0)
    points = process("constant_velocity", 5.0, 5, rng)
    args = (np.ones((5, 21), bool), np.arange(5) / FPS, np.arange(5) - 1, np.ones(5, bool), "constant_velocity", 5.0, (0.1, 1000.0))
    assert learn_motion_sigma(points, *args) is None


def still_and_reaching(frames: int, reach_start: int):
    """A ring rig and two hands: the left one still, the right one still but for a fast 25 cm
    reach (minimum jerk, 0.4 s: peak about 1.2 m/s) from ``reach_start``."""
    rig = ring_rig(6)
    truth = hand_motion(frames, speed=0.0, articulation=0.0)
    tau = np.clip((np.arange(frames) - reach_start) / (0.4 * FPS), 0.0, 1.0)
    stroke = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    truth[:, 1] += (0.25 * stroke)[:, None, None] * np.array([0.0, 1.0, 0.0])
    return rig, truth, observe(rig, truth, noise_px=1.0, seed=4)


def reaching_hand_tracks(frames: int = 60, reach_start: int = 20):
    """The reaching hand's robust DLT of :func:`still_and_reaching` (its DLT noise fits at its
    bound, 1e-5 m): the learners' arguments but the model, start and bounds."""
    rig, _, detections = still_and_reaching(frames, reach_start)
    prepared = prepare_recording(rig, detections, EstimatorConfig(sigma_acceleration=5.0))
    tri = prepared.triangulation
    present = prepared.present & ~prepared.single_view
    return tri.points[:, 1], tri.valid[:, 1], detections.times, prepared.links[:, 1], present[:, 1]


def test_batch_learner_is_continuous_across_the_dlt_noise():
    """The DLT noise swept in 2% steps from its bound (1e-5 m, where every sigma predicts the
    held-out points alike) to 1 mm: the learnt sigma moves by under 25% a step (the old cutoff
    at 1.01e-5 m jumped by 8x), is the likelihood's at the bound and the cross-validated one,
    below it, at 1 mm."""
    model, bounds = "constant_velocity", sigma_bounds("constant_velocity")
    prepared = _prepared(*reaching_hand_tracks(), model, 5.0, bounds)
    series, order = prepared[:2]
    likelihood, dlt_sigma, weights = _likelihood_fit(*prepared, rounds=ROBUST_ROUNDS)
    assert dlt_sigma == pytest.approx(1e-5, rel=0.02)  # the scene the old cutoff split
    learnt = np.array([validated_motion_sigma(series, order, likelihood, d, weights, bounds) for d in np.geomspace(1e-5, 1e-3, 234)])
    steps = learnt[1:] / learnt[:-1]
    assert np.all((steps > 1 / 1.25) & (steps < 1.25)), steps.min()
    assert learnt[0] == pytest.approx(likelihood, rel=1e-12)
    assert learnt[np.searchsorted(np.geomspace(1e-5, 1e-3, 234), 3e-4)] < 0.5 * likelihood


def test_batch_learner_shrugs_off_rounding_of_the_dlt():
    """The reaching hand's DLT points moved by 1e-15 m (the rounding of another way to compute
    them, which moved its fitted DLT noise across the old cutoff and its learnt sigma from 1.85
    to 0.23 m/s^2): the learnt sigma stays within 1%."""
    points, *rest = reaching_hand_tracks()
    bounds = sigma_bounds("constant_velocity")
    exact = cross_validated_motion_sigma(points, *rest, "constant_velocity", 5.0, bounds)
    for seed in range(3):
        moved = points + 1e-15 * np.random.default_rng(seed).standard_normal(points.shape)
        assert cross_validated_motion_sigma(moved, *rest, "constant_velocity", 5.0, bounds) == pytest.approx(exact, rel=0.01)


@pytest.mark.parametrize("field, model", [("sigma_acceleration", "constant_velocity"), ("sigma_velocity", "constant_position")])
def test_a_still_hand_and_a_fast_reach_get_their_own_values(field, model):
    rig, _, detections = still_and_reaching(90, 30)
    prepared = prepare_recording(rig, detections, EstimatorConfig(motion_model=model, **{field: None}))
    still, reaching = prepared.motion_sigmas
    assert reaching > 5.0 * still


def test_a_configured_value_wins():
    rig, truth, detections = still_and_reaching(60, 20)
    prepared = prepare_recording(rig, detections, EstimatorConfig(sigma_acceleration=2.0))
    assert prepared.motion_sigmas.tolist() == [2.0, 2.0]
    stream = IncrementalSmoother(rig, EstimatorConfig(sigma_velocity=0.3, bone_warmup_frames=10), detections.hands)
    for frame in detections:
        stream.add(frame)
    assert stream.motion_sigmas == [0.3, 0.3]


def test_batch_with_the_learnt_noise_reports_it_and_gains_on_a_still_scene():
    rig, truth, detections = still_and_reaching(60, 20)
    learnt = estimate(rig, detections, "batch", EstimatorConfig(sigma_acceleration=None))
    fixed = estimate(rig, detections, "batch", EstimatorConfig(sigma_acceleration=DEFAULT_SIGMA_ACCELERATION))
    assert learnt.info["motion_sigmas"][0] < learnt.info["motion_sigmas"][1]
    assert fixed.info["motion_sigmas"] == [5.0, 5.0]
    error = {name: np.nanmean(np.linalg.norm(p.joints[:, 0] - truth[:, 0], axis=-1)) for name, p in (("learnt", learnt), ("fixed", fixed))}
    assert error["learnt"] < error["fixed"]  # the still hand, held by its small learnt noise


def test_batch_learns_its_motion_noise_by_default():
    """The default config leaves both motion sigmas null: batch learns sigma_acceleration."""
    assert EstimatorConfig().sigma_acceleration is None and EstimatorConfig().sigma_velocity is None
    rig, _, detections = still_and_reaching(60, 20)
    still, reaching = estimate(rig, detections, "batch").info["motion_sigmas"]
    assert reaching > 5.0 * still


def test_a_stream_learns_its_motion_noise_by_default():
    """The default config: a stream's still hand and its fast reach each get their own
    sigma_velocity, the default until the first fit."""
    rig, _, detections = still_and_reaching(40, 2)
    stream = IncrementalSmoother(rig, EstimatorConfig(bone_warmup_frames=10), detections.hands)
    seen = []
    for frame in detections:
        stream.add(frame)
        seen.append(stream.motion_sigmas)
    assert seen[8] == [DEFAULT_SIGMA_VELOCITY] * 2
    still, reaching = seen[-1]
    assert reaching > 5.0 * still


@pytest.mark.parametrize("model, sigma", [("constant_position", 0.05), ("constant_position", 0.5), ("constant_velocity", 1.0)])
def test_a_stream_recovers_a_known_process_noise(model, sigma):
    """Every joint of both hands a random walk of ``sigma`` (of the position or of the
    velocity) about a still hand, seen by a ring of cameras with 1 px of noise: the stream's
    fit over its warm-up (the last on all 100 frames) is within 20% of the process noise."""
    frames = 100
    rig = ring_rig(6)
    truth = hand_motion(frames, speed=0.0, articulation=0.0)
    rng = np.random.default_rng(5)
    for h in range(truth.shape[1]):
        truth[:, h] += process(model, sigma, frames, rng)
    detections = observe(rig, truth, noise_px=1.0, seed=6)
    config = EstimatorConfig(incremental_motion_model=model, bone_warmup_frames=10)
    stream = IncrementalSmoother(rig, config, detections.hands)
    for frame in detections:
        stream.add(frame)
    assert stream.motion_sigmas == pytest.approx([sigma, sigma], rel=0.2)


def test_a_stream_learns_its_hands_noise_over_the_warm_up_then_freezes_it():
    """Fitted after 1, 3 and 10 x bone_warmup_frames frames (10, 30, 100 here), then frozen."""
    rig, _, detections = still_and_reaching(110, 2)
    config = EstimatorConfig(sigma_velocity=None, bone_warmup_frames=10)
    stream = IncrementalSmoother(rig, config, detections.hands)
    seen = []
    for frame in detections:
        stream.add(frame)
        seen.append(stream.motion_sigmas)
    assert seen[8] == [DEFAULT_SIGMA_VELOCITY] * 2  # the default until the first fit
    assert seen[9] != seen[8] and seen[10:29] == [seen[9]] * 19
    still, reaching = seen[29]
    assert reaching > 5.0 * still
    assert seen[-1] == seen[99]  # frozen after the last fit


def test_a_restored_stream_keeps_its_learnt_noise_and_its_numbers():
    """Checkpoints between the fits: the restored stream fits the same values on the same
    frames and gives the same numbers."""
    rig, _, detections = still_and_reaching(45, 5)
    config = EstimatorConfig(sigma_velocity=None, bone_warmup_frames=10, incremental_window=8)
    frames = list(detections)
    for cut in (12, 30):
        original = IncrementalSmoother(rig, config, detections.hands)
        for frame in frames[:cut]:
            original.add(frame)
        restored = IncrementalSmoother.restore(rig, config, detections.hands, original.checkpoint())
        assert restored.motion_sigmas == original.motion_sigmas
        for frame in frames[cut:]:
            a, b = original.add(frame), restored.add(frame)
            assert np.array_equal(a.joints, b.joints, equal_nan=True), cut
        assert restored.motion_sigmas == original.motion_sigmas


def test_a_fit_spread_over_frames_reaches_the_same_sigma_later():
    """With motion_fit_values a fit over more values spans several adds: until it ends the
    sigma stays the previous one, and it ends on exactly the sigma the fit on one frame gives;
    a smaller fit still ends on its frame."""
    rig, _, detections = still_and_reaching(90, 2)
    config = EstimatorConfig(bone_warmup_frames=20)  # fits after 20 frames (420 values) and 60 (1,260)
    whole = IncrementalSmoother(rig, config, detections.hands)
    spread = IncrementalSmoother(rig, config, detections.hands, motion_fit_values=500)
    seen_whole, seen_spread = [], []
    for frame in detections:
        whole.add(frame)
        spread.add(frame)
        seen_whole.append(whole.motion_sigmas)
        seen_spread.append(spread.motion_sigmas)
    assert seen_spread[19] == seen_whole[19] != seen_whole[18]  # the small fit, on its frame
    assert seen_whole[59] != seen_whole[58] and seen_spread[59] == seen_spread[58]  # the larger under way
    end = next(i for i in range(59, 90) if seen_spread[i] != seen_spread[58])
    assert 59 < end < 89 and seen_spread[end] == seen_whole[59] == seen_spread[-1]


def test_a_stream_restored_mid_fit_goes_on_with_the_same_numbers():
    """A checkpoint while a spread fit is under way: the restored stream ends it on the same
    frame with the same sigma, and gives the same numbers."""
    rig, _, detections = still_and_reaching(45, 5)
    config = EstimatorConfig(bone_warmup_frames=10, incremental_window=8)
    frames = list(detections)
    original = IncrementalSmoother(rig, config, detections.hands, motion_fit_values=100)
    for frame in frames[:12]:
        original.add(frame)
    assert original.motion_sigmas == [DEFAULT_SIGMA_VELOCITY] * 2  # the 10-frame fit under way
    restored = IncrementalSmoother.restore(rig, config, detections.hands, original.checkpoint())
    for frame in frames[12:]:
        a, b = original.add(frame), restored.add(frame)
        assert np.array_equal(a.joints, b.joints, equal_nan=True)
        assert restored.motion_sigmas == original.motion_sigmas
    assert original.motion_sigmas != [DEFAULT_SIGMA_VELOCITY] * 2


@pytest.mark.parametrize("model, sigma", PROCESSES)
def test_a_streams_fit_is_never_below_the_likelihoods_and_converges_to_it(model, sigma):
    """On tracks from the model (3 mm of DLT noise), the stream's fit (the upper end of the
    likelihood interval) is at or above the maximum-likelihood sigma on the same frames, by
    less as the frames grow (about as one over their square root), and within 5% at 1,200."""
    frames = (30, 90, 300, 1200)
    rng = np.random.default_rng(3)
    observed = process(model, sigma, frames[-1], rng) + rng.normal(0.0, 0.003, (frames[-1], 21, 3))
    bounds = sigma_bounds(model)
    excess = []
    for n in frames:
        series, order = motion_series(observed[:n], np.ones((n, 21), bool), np.arange(n) / FPS, np.arange(n) - 1, np.ones(n, bool), model)
        search = MotionSigmaSearch.start(n, bounds)
        while not search.done:
            search.step(series, order)
        likeliest = search.maximum_likelihood(bounds)
        fitted = search.result(bounds, joints_per_segment(series))
        assert fitted >= likeliest, n
        excess.append(fitted / likeliest - 1.0)
    assert all(a > b for a, b in zip(excess, excess[1:])), excess
    assert excess[-1] < 0.05 and excess[-1] < excess[0] / 3.0, excess


def test_a_streams_fit_resumed_from_any_step_ends_on_the_same_sigma():
    """The search pickled after every one of its likelihoods (the probe above the maximum
    included) and resumed from the copy ends on exactly the sigma of the search run through."""
    model = "constant_position"
    observed, valid, times, links, present, _ = observed_process(model, 0.05, np.random.default_rng(4))
    series, order = motion_series(observed[:60], valid[:60], times[:60], links[:60], present[:60], model)
    bounds = sigma_bounds(model)
    whole = MotionSigmaSearch.start(60, bounds)
    copies = []
    while not whole.done:
        whole.step(series, order)
        copies.append(pickle.dumps(whole))
    expected = whole.result(bounds, joints_per_segment(series))
    assert expected > whole.maximum_likelihood(bounds)
    for copy in copies:
        resumed = pickle.loads(copy)
        while not resumed.done:
            resumed.step(series, order)
        assert resumed.result(bounds, joints_per_segment(series)) == expected
