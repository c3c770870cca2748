"""The published method kept as a reference: gradients, the shape term's invariance, what it
recovers (and the bias its temporal terms cause), windows, and the pipeline entry point."""

import numpy as np
import pytest
from accuracy import mpjpe_mm

from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.methods import METHODS, estimate, reference_estimate
from handgraph.estimators.prepare import prepare_observations
from handgraph.estimators.reference import (
    FrameObjective,
    ReferenceConfig,
    RigArrays,
    biomech_term,
    procrustes_rotation,
    reprojection_term,
    shape_term,
    smoothness_term,
    solve_window,
    window_owners,
)
from handgraph.estimators.geometry import axis_angle_to_matrix as _rotation
from handgraph.estimators.simulation import hand_motion, observe, ring_rig, simulate
from handgraph.estimators.skeleton import BONES, DEFAULT_BONE_LENGTHS, NUM_JOINTS, articulated_hand
from handgraph.estimators.types import Detections, HandSlot


def _numeric_gradient(f, X, step=1e-5):
    grad = np.zeros_like(X)
    for idx in np.ndindex(X.shape):
        plus, minus = X.copy(), X.copy()
        plus[idx] += step
        minus[idx] -= step
        grad[idx] = (f(plus) - f(minus)) / (2 * step)
    return grad


def _slow_sequence(n_frames, n_cameras, seed, noise_px=1.0):
    """Hands moving about 1 mm per frame: slow enough that the published method's lag (see
    test_lag_under_constant_velocity_matches_the_objective) stays within the outlier threshold,
    for tests of the bookkeeping rather than of accuracy."""
    rig = ring_rig(n_cameras)
    truth = hand_motion(n_frames, seed=seed, speed=0.1)
    return rig, truth, observe(rig, truth, noise_px=noise_px, seed=seed)


def _hand_mm(seed=0, flex=1.0):
    """A posed right hand in the rig's working volume, in mm."""
    rng = np.random.default_rng(seed)
    local = articulated_hand("right", flex * rng.uniform(0.1, 0.9, (5, 3)), rng.uniform(-0.1, 0.1, 5))
    R = _rotation(rng.normal(0, 1.0, 3))
    return (local @ R.T + np.array([0.05, -0.02, 1.0])) * 1000.0


@pytest.fixture(scope="module")
def frame_problem():
    """Noisy observations of a hand in 6 views, a previous pose and a current estimate."""
    rig = ring_rig(6)
    truth = _hand_mm(1)
    rng = np.random.default_rng(2)
    pixels = rig.project_undistorted(truth / 1000.0) + rng.normal(0, 3.0, (6, NUM_JOINTS, 2))
    weights = rng.uniform(0.2, 1.0, (6, NUM_JOINTS)) * (rng.random((6, NUM_JOINTS)) > 0.2)
    previous = _hand_mm(3)
    X = truth + rng.normal(0, 8.0, truth.shape)
    return RigArrays(rig), pixels, weights, previous, X


# -- gradients ---------------------------------------------------------------------------------


def test_reprojection_gradient_matches_finite_differences(frame_problem):
    geom, pixels, weights, _, X = frame_problem
    value, grad = reprojection_term(X, geom, pixels, weights, 1e-3)
    numeric = _numeric_gradient(lambda Y: reprojection_term(Y, geom, pixels, weights, 1e-3)[0], X, step=1e-4)
    assert value > 0
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())
    # The same in metres: the gradient scales with the unit.
    _, grad_m = reprojection_term(X / 1000.0, geom, pixels, weights, 1.0)
    np.testing.assert_allclose(grad_m, grad * 1000.0, rtol=1e-9)


def test_smoothness_and_shape_gradients_match_finite_differences(frame_problem):
    _, _, _, previous, X = frame_problem
    for term in (smoothness_term, shape_term):
        value, grad = term(X, previous)
        numeric = _numeric_gradient(lambda Y: term(Y, previous)[0], X, step=1e-4)
        assert value > 0, term.__name__
        np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max(), err_msg=term.__name__)


def test_biomech_gradient_matches_finite_differences():
    # Bones stretched and squeezed out of range, and fingers bent past their limits.
    X = _hand_mm(4, flex=0.0)
    rng = np.random.default_rng(5)
    X = X + rng.normal(0, 12.0, X.shape)
    X[8] = X[7] + (X[6] - X[7]) * 0.9 + np.array([0.0, 0.0, 5.0])  # index tip folded back
    lower, upper = DEFAULT_BONE_LENGTHS * 750, DEFAULT_BONE_LENGTHS * 1250
    value, grad = biomech_term(X, lower, upper)
    length = np.linalg.norm(X[BONES[:, 1]] - X[BONES[:, 0]], axis=-1)
    assert np.any(length < lower) or np.any(length > upper)
    assert value > 0
    numeric = _numeric_gradient(lambda Y: biomech_term(Y, lower, upper)[0], X, step=1e-5)
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-5 * np.abs(numeric).max())
    # A plausible hand costs nothing.
    assert biomech_term(_hand_mm(6), lower, upper)[0] == 0.0


def test_whole_objective_gradient_matches_finite_differences(frame_problem):
    geom, pixels, weights, previous, X = frame_problem
    reference = ReferenceConfig(w_biomech=5.0, bone_range=(0.95, 1.05))
    problem = FrameObjective(geom, pixels, weights, previous, reference, DEFAULT_BONE_LENGTHS * 950, DEFAULT_BONE_LENGTHS * 1050)
    assert set(problem.terms(X)) == {"reproj", "smooth", "shape", "biomech"}
    assert all(v > 0 for v, _ in problem.terms(X).values())
    value, grad = problem(X.ravel())
    numeric = _numeric_gradient(lambda y: problem(y)[0], X.ravel(), step=1e-4)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())


# -- the shape term ----------------------------------------------------------------------------


def test_shape_term_is_zero_under_rigid_motion_and_not_for_a_deformation():
    rng = np.random.default_rng(7)
    previous = _hand_mm(8)
    for _ in range(20):
        R = _rotation(rng.normal(0, 1.5, 3))
        moved = previous @ R.T + rng.normal(0, 200.0, 3)
        value, grad = shape_term(moved, previous)
        assert value < 1e-16 * np.sum((previous - previous[0]) ** 2)
        assert np.abs(grad).max() < 1e-6
        assert np.isclose(np.linalg.det(procrustes_rotation(moved - moved[0], previous - previous[0])), 1.0)
    deformed = previous.copy()
    deformed[8] += np.array([10.0, 0.0, 0.0])  # the index tip 1 cm away
    R = _rotation(rng.normal(0, 1.5, 3))
    value, _ = shape_term(deformed @ R.T + 50.0, previous)
    assert 10.0 < value <= 100.0  # at most the 1 cm^2 the deformation moved, less what rotation absorbs


def test_procrustes_rotation_is_proper_even_when_a_reflection_fits_better():
    P = _hand_mm(9) - _hand_mm(9)[0]
    mirrored = P * np.array([-1.0, 1.0, 1.0])
    R = procrustes_rotation(P, mirrored)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


# -- what it recovers --------------------------------------------------------------------------


def test_reprojection_only_recovers_noise_free_data_exactly():
    seq = simulate(30, 6, noise_px=0.0, seed=1)
    poses = reference_estimate(seq.rig, seq.detections, reference=ReferenceConfig(w_smooth=0.0, w_shape=0.0))
    assert poses.valid.all()
    assert mpjpe_mm(poses.joints, seq.truth) < 0.01


def test_published_weights_recover_a_still_hand_exactly():
    # At rest the smoothness and shape terms vanish at the truth: the method has no bias there.
    rig = ring_rig(6)
    truth = hand_motion(30, seed=1, speed=0.0)
    detections = observe(rig, truth, noise_px=0.0, seed=1)
    poses = reference_estimate(rig, detections)
    assert poses.valid.all()
    assert mpjpe_mm(poses.joints, truth) < 0.01


def _translating_hand(rig, n_frames, velocity_mm):
    """A rigid hand moving at constant velocity, seen noise-free with confidence 1 everywhere."""
    hand = articulated_hand("right", np.full((5, 3), 0.3)) @ _rotation(np.array([2.5, 0.3, 0.2])).T
    truth = hand[None] + np.array([0.0, 0.0, 1.0]) + np.arange(n_frames)[:, None, None] * np.asarray(velocity_mm) / 1000.0
    pixels = np.moveaxis(rig.project(truth[:, None]), 0, 1)  # [T, C, 1, 21, 2]
    detections = Detections(pixels, np.ones(pixels.shape[:-1]), np.arange(n_frames), np.arange(n_frames) / 30.0, rig.names, (HandSlot("right"),))
    return truth[:, None], detections


def test_lag_under_constant_velocity_matches_the_objective():
    """The published method's bias is its objective's: at constant velocity v each joint trails
    by w_smooth * H^-1 v (H = J^T W J, the joint's reprojection information), a fixed point the
    per-frame chain converges to geometrically. With the shape term off this is exact per joint."""
    rig = ring_rig(6)
    velocity = np.array([1.0, -0.5, 0.3])  # mm per frame
    truth, detections = _translating_hand(rig, 40, velocity)
    config = EstimatorConfig(wrist_confidence=1.0)
    obs = prepare_observations(rig, detections, config)
    geom = RigArrays(rig)
    last = truth[-1, 0] * 1000.0

    def information(j):
        # Half the Hessian of the noise-free reprojection term at the truth (zero residual).
        f = lambda Y: reprojection_term(Y, geom, obs.pixels[-1, :, 0], obs.confidence[-1, :, 0], 1e-3)[1][j]
        H = np.zeros((3, 3))
        for d in range(3):
            plus, minus = last.copy(), last.copy()
            plus[j, d] += 1e-3
            minus[j, d] -= 1e-3
            H[:, d] = (f(plus) - f(minus)) / 2e-3
        return H / 2.0

    predicted = np.stack([20.0 * np.linalg.solve(information(j), velocity) for j in range(NUM_JOINTS)])
    literal = ReferenceConfig(joint_average=False)
    for reference, rtol in ((literal.replace(w_shape=0.0), 0.03), (literal, 0.15)):
        solution, present, _ = solve_window(
            geom, obs.pixels, obs.confidence, obs.detections.times, truth[:, :, 0], np.ones((40, 1), bool), ("right",), reference, 0.5
        )
        assert present.all()
        lag = truth[-1, 0] * 1000.0 - solution[-1, 0] * 1000.0
        np.testing.assert_allclose(np.linalg.norm(lag, axis=-1), np.linalg.norm(predicted, axis=-1), rtol=rtol)
        assert np.all(np.sum(lag * velocity, axis=-1) > 0)  # it trails, it does not lead


def test_moving_hands_noise_free_and_noisy_published_bias():
    """The literal all-sums reading. simulate(30, 6, seed=1): the hands move 10.5 mm per frame on
    average. Six views give each
    joint about 6 px^2/mm^2 of reprojection information against 20 /mm^2 of smoothness, so the
    steady-state lag is about 3 frames of motion; over a 30-frame chain (starting unbiased) the
    measured MPJPE is 22.9 mm noise-free. Joints trailing so far reproject beyond the outlier
    threshold and are reported invalid. Reprojection alone is exact (test above)."""
    literal = ReferenceConfig(joint_average=False)
    clean = simulate(30, 6, noise_px=0.0, seed=1)
    poses = reference_estimate(clean.rig, clean.detections, reference=literal)
    error = mpjpe_mm(poses.joints, clean.truth, poses.valid)
    assert 15.0 < error < 30.0
    assert poses.valid[0].all()  # the first frame of a chain has no temporal term: exact
    assert mpjpe_mm(poses.joints[:1], clean.truth[:1]) < 0.01
    noisy = simulate(30, 6, noise_px=1.0, seed=1)
    poses = reference_estimate(noisy.rig, noisy.detections, reference=literal)
    assert 15.0 < mpjpe_mm(poses.joints, noisy.truth, poses.valid) < 30.0
    # The default reading averages the 3D terms over the joints: the same as weights / 21.
    poses = reference_estimate(noisy.rig, noisy.detections)
    same = reference_estimate(noisy.rig, noisy.detections, reference=literal.replace(w_smooth=20 / 21, w_shape=50 / 21))
    np.testing.assert_allclose(np.nan_to_num(poses.joints), np.nan_to_num(same.joints), atol=1e-9)
    assert mpjpe_mm(poses.joints, noisy.truth, poses.valid) < 5.0
    assert poses.valid.mean() > 0.99


# -- ablation, windows, missing hands ----------------------------------------------------------


def test_ablation_configs_all_run():
    seq = simulate(12, 4, noise_px=1.0, seed=2)
    rows = ReferenceConfig.ablation()
    assert [r.w_biomech for r in rows.values()] == [0.0, 0.0, 0.0, 5.0]
    assert rows["+ shape (published)"] == ReferenceConfig()
    for name, reference in rows.items():
        poses = reference_estimate(seq.rig, seq.detections, reference=reference)
        assert poses.info["method"] == "reference", name
        assert poses.info["reference"] == reference.to_dict(), name
        assert poses.info["problems"] == 12 * 2, name
        assert poses.valid.mean() > 0.5, name


def test_biomech_term_pulls_unseen_joints_into_range():
    rig = ring_rig(4)
    truth = _hand_mm(10)
    pixels = rig.project_undistorted(truth / 1000.0)
    weights = np.ones((4, NUM_JOINTS))
    weights[:, 12] = 0.0  # the middle fingertip is seen by no camera
    start = truth.copy()
    start[12] = truth[11] + 3.0 * (truth[12] - truth[11])  # its bone three times too long
    lower, upper = DEFAULT_BONE_LENGTHS * 750, DEFAULT_BONE_LENGTHS * 1250
    for w, moves in ((0.0, False), (5.0, True)):
        problem = FrameObjective(RigArrays(rig), pixels, weights, None, ReferenceConfig(w_biomech=w), lower, upper)
        result = problem.solve(start)
        tip = np.linalg.norm(result.x.reshape(NUM_JOINTS, 3)[12] - result.x.reshape(NUM_JOINTS, 3)[11])
        assert (tip <= upper[11] * 1.01) == moves


@pytest.mark.parametrize("n_frames", [1, 30, 49, 50, 51, 74, 75, 76, 120, 301])
def test_window_owners_cover_every_frame_once(n_frames):
    bounds, owners = window_owners(n_frames, 50, 25)
    assert owners.shape == (n_frames,)
    assert np.all(np.diff(owners) >= 0) and owners[0] == 0 and owners[-1] == len(bounds) - 1
    for t, i in enumerate(owners):
        assert bounds[i][0] <= t < bounds[i][1]
    for i in range(1, len(bounds)):
        shared = range(bounds[i][0], bounds[i - 1][1])
        taken = [t for t in shared if owners[t] == i]
        assert len(taken) == len(shared) - len(shared) // 2  # the later window: the second half
    assert bounds[0][0] == 0 and bounds[-1][1] == n_frames


def test_windows_are_independent_chains_stitched_at_mid_overlap():
    rig, _, detections = _slow_sequence(120, 6, seed=5)
    config = EstimatorConfig(outlier_threshold_px=10.0)  # the same threshold for a window alone
    progress = []
    poses = reference_estimate(rig, detections, config, progress=progress.append)
    assert sum(progress) == 120
    bounds, owners = window_owners(120, 50, 25)
    assert poses.info["windows"] == len(bounds) == 4 and poses.info["chains"] == 4 * 2
    assert poses.valid.mean() > 0.99 and poses.valid.any(axis=-1).all()  # every frame and hand reported
    for i, (a, b) in enumerate(bounds):
        alone = reference_estimate(rig, detections.slice(a, b), config)
        mine = np.flatnonzero(owners[a:b] == i)
        both = poses.valid[a + mine] & alone.valid[mine]
        assert both.mean() > 0.99
        np.testing.assert_allclose(poses.joints[a + mine][both], alone.joints[mine][both], rtol=0, atol=1e-9)
    # The chains restart at each window: the shared frames differ between the two windows.
    first = reference_estimate(rig, detections.slice(*bounds[0]), config).joints[25:50]
    second = reference_estimate(rig, detections.slice(*bounds[1]), config).joints[:25]
    assert np.nanmax(np.abs(first - second)) > 1e-6


def test_frames_without_enough_observations():
    rig, _, original = _slow_sequence(60, 6, seed=6)
    keypoints, confidence = original.keypoints.copy(), original.confidence.copy()
    keypoints[:5, :, 0] = np.nan  # left hand: not seen at all for 5 frames
    keypoints[5, 1:, 0, 0] = np.nan  # then its wrist in one view only: no chain starts yet
    keypoints[20:24, :, 0] = np.nan  # a short dropout: carried
    keypoints[35:55, :, 1] = np.nan  # right hand: 20 frames (0.67 s) unseen: its chain ends
    detections = Detections(keypoints, confidence, original.frames, original.times, original.cameras, original.hands)
    poses = reference_estimate(rig, detections)
    joints = poses.joints
    assert not poses.valid[:6, 0].any() and poses.valid[6, 0].all()
    # Carried: the previous frame's result, reported valid within interpolate_frames of a seen frame.
    for t in range(20, 24):
        np.testing.assert_array_equal(joints[t, 0], joints[19, 0])
    assert poses.valid[20:24, 0].all() and (poses.views[20:24, 0] == 0).all()
    # Unseen for longer than max_gap_s (0.5 s): carried while within it, then no hand until seen again.
    within = int(np.floor(0.5 * 30))
    assert np.isnan(joints[35 + within : 55, 1]).all()
    assert poses.valid[55:, 1].all()
    assert poses.info["carried_frames"] > 0


# -- configuration and the pipeline ------------------------------------------------------------


def test_reference_config_rejects_bad_values():
    with pytest.raises(ConfigError, match="overlap"):
        ReferenceConfig(window=50, overlap=50)
    with pytest.raises(ConfigError, match="units"):
        ReferenceConfig(units="cm")
    with pytest.raises(ConfigError, match="w_smooth"):
        ReferenceConfig(w_smooth=-1.0)


def test_estimate_dispatches_to_the_reference():
    assert "reference" in METHODS
    rig, _, original = _slow_sequence(20, 4, seed=7)
    conf = original.confidence.copy()
    conf[..., 0] = 0.05  # wrists under min_confidence: the reference still uses them (wrist = 1.0)
    detections = Detections(original.keypoints, conf, original.frames, original.times, original.cameras, original.hands)
    poses = estimate(rig, detections, method="reference", config=EstimatorConfig(min_confidence=0.1))
    assert poses.info["method"] == "reference"
    assert poses.valid[:, :, 0].mean() > 0.9
    for key in ("wall_s", "solve_s", "iterations_total", "iterations_mean", "iterations_max", "hit_max_iter"):
        assert key in poses.info, key
    assert poses.info["iterations_max"] <= ReferenceConfig().max_iter
