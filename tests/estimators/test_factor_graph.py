"""The factor graph recovers the truth; incremental matches batch; priors behave as designed."""

import dataclasses

import gtsam
import numpy as np
import pytest
from accuracy import mpjpe_mm
from unchecked import UncheckedConfig

from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, DEFAULT_SIGMA_ACCELERATION, EstimatorConfig
from handgraph.estimators.factors import FactorBuilder
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.prepare import HandProfileWarmup, estimate_hand_profiles, nan_median, palm_distances_from_bones, small_median
from handgraph.estimators.simulation import hand_motion, observe, ring_rig, simulate
from handgraph.estimators.skeleton import DEFAULT_BONE_LENGTHS, NUM_JOINTS, articulated_hand
from handgraph.estimators.types import HandSlot


def _stream(smoother, detections):
    return np.stack([smoother.add(frame).joints for frame in detections])


def test_noise_free_truth_is_recovered(clean_sequence):
    seq = clean_sequence
    for method in ("batch", "incremental"):
        poses = estimate(seq.rig, seq.detections, method=method)
        assert poses.valid.all(), method
        assert mpjpe_mm(poses.joints, seq.truth) < 0.5, method


def test_one_pixel_noise_twelve_views_under_two_mm(noisy_sequence):
    seq = noisy_sequence
    for method in ("batch", "incremental"):
        poses = estimate(seq.rig, seq.detections, method=method)
        assert poses.valid.mean() > 0.99, method
        assert mpjpe_mm(poses.joints, seq.truth, poses.valid) < 2.0, method


def test_incremental_equals_batch_when_its_window_covers_the_sequence(noisy_sequence):
    seq = noisy_sequence
    profile = [list(DEFAULT_BONE_LENGTHS)] * 2  # the same bone lengths for both solvers
    config = EstimatorConfig(
        incremental_window=10_000, bone_lengths=profile, outlier_threshold_px=10.0, sigma_px=1.5, incremental_motion_model=None,
        sigma_acceleration=DEFAULT_SIGMA_ACCELERATION,  # one fixed value: batch learns its own from the whole sequence
        bone_sigma=DEFAULT_BONE_SIGMA, palm_sigma=DEFAULT_PALM_SIGMA,  # likewise the skeleton's (shape_noise.py)
    )  # fmt: skip
    batch = estimate(seq.rig, seq.detections, "batch", config)
    smoother = IncrementalSmoother(seq.rig, config, seq.hands)
    filtered = _stream(smoother, seq.detections)
    smoother.refine(5)
    smoothed = np.stack([f.joints for f in smoother.window_estimates()])
    assert smoother.reroots == 0
    difference = np.linalg.norm(smoothed - batch.joints, axis=-1) * 1000
    assert np.nanmax(difference) < 0.2
    # The per-frame (filtered) answers are not the smoothed ones, yet close.
    assert 0 < np.nanmean(np.linalg.norm(filtered - batch.joints, axis=-1)) * 1000 < 1.0


def _shape_graph(side, lengths):
    config = EstimatorConfig()
    builder = FactorBuilder(ring_rig(2), config, n_hands=1, sigma_px=2.0)
    graph = gtsam.NonlinearFactorGraph()
    builder.add_skeleton(graph, 0, 0, lengths, palm_distances_from_bones(lengths, side))
    return builder, graph


def _values(builder, joints):
    values = gtsam.Values()
    for j in range(NUM_JOINTS):
        values.insert(builder.key(0, 0, j), joints[j])
    return values


@pytest.mark.parametrize("side", ["left", "right"])
def test_shape_prior_residual_is_zero_under_any_rigid_motion(side):
    rng = np.random.default_rng(5)
    lengths = DEFAULT_BONE_LENGTHS * rng.uniform(0.9, 1.1, 20)
    builder, graph = _shape_graph(side, lengths)
    hand = articulated_hand(side, rng.uniform(0, 1.0, (5, 3)), lengths=lengths)
    for _ in range(10):
        R = gtsam.Rot3.Expmap(rng.normal(0, 2.0, 3)).matrix()
        moved = hand @ R.T + rng.normal(0, 1.0, 3)
        assert graph.error(_values(builder, moved)) < 1e-18
    # ...and not zero when the palm is deformed: the prior can fail.
    deformed = hand.copy()
    deformed[17] += [0.01, 0.0, 0.0]
    assert graph.error(_values(builder, deformed)) > 1.0


def test_gross_outliers_raise_robust_mpjpe_by_under_one_mm():
    rig = ring_rig(12)
    truth = hand_motion(60, seed=6)
    clean = observe(rig, truth, noise_px=1.0, seed=6)
    dirty = observe(rig, truth, noise_px=1.0, outlier_fraction=0.05, seed=6)
    for method in ("batch", "incremental"):
        base = estimate(rig, clean, method=method)
        hit = estimate(rig, dirty, method=method)
        assert mpjpe_mm(hit.joints, truth, hit.valid) - mpjpe_mm(base.joints, truth, base.valid) < 1.0, method


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy", "tukey", "geman_mcclure", "gnc"])
def test_every_robust_kernel_solves(kernel):
    seq = simulate(20, 8, noise_px=1.0, outlier_fraction=0.03, seed=7)
    config = EstimatorConfig(robust_kernel=kernel)
    for method in ("batch", "incremental"):
        poses = estimate(seq.rig, seq.detections, method=method, config=config)
        assert mpjpe_mm(poses.joints, seq.truth, poses.valid) < 2.0, (kernel, method)


@pytest.mark.parametrize("motion_model", ["none", "constant_position", "constant_velocity"])
def test_motion_models(motion_model):
    seq = simulate(30, 8, noise_px=1.0, seed=8)
    config = EstimatorConfig(motion_model=motion_model, incremental_motion_model=motion_model)
    for method in ("batch", "incremental"):
        poses = estimate(seq.rig, seq.detections, method=method, config=config)
        assert mpjpe_mm(poses.joints, seq.truth, poses.valid) < 2.0, (motion_model, method)


def test_temporal_prior_smooths_noisy_few_view_data():
    """With 3 noisy views the temporal and skeleton terms must beat per-frame triangulation."""
    rig = ring_rig(3)
    truth = hand_motion(90, seed=9, amplitude=0.03, speed=0.5)
    detections = observe(rig, truth, noise_px=4.0, seed=9)
    dlt = estimate(rig, detections, method="dlt")
    graph = estimate(rig, detections, method="batch")
    assert mpjpe_mm(graph.joints, truth, graph.valid) < 0.8 * mpjpe_mm(dlt.joints, truth, dlt.valid)


def test_missing_views_frames_and_a_hand_that_leaves():
    rig = ring_rig(12)
    frames = np.concatenate([np.arange(0, 40), np.arange(45, 90)])  # a 5-frame gap
    times = frames / 30.0
    times[40:] += 0.004 * np.arange(45)  # and a drifting frame rate
    truth = hand_motion(int(frames[-1]) + 1, seed=10)[frames]
    det = observe(rig, truth, noise_px=1.0, dropout=0.1, seed=10, frames=frames, times=times)
    det.confidence[:, 2:, 0, :5] = 0.0  # hand 0, joints 0-4: only cameras 0 and 1 ...
    det.confidence[10:20, 1:, 0, :5] = 0.0  # ... and for frames 10-19 only camera 0
    det.confidence[50:60, :, 1] = 0.0  # hand 1 leaves for 10 frames (more than max_gap_s)
    det.keypoints[det.confidence == 0] = np.nan
    for method in ("batch", "incremental"):
        poses = estimate(rig, det, method=method)
        assert poses.frames.tolist() == frames.tolist()
        assert not poses.valid[50:60, 1].any(), method  # the hand is absent there
        assert poses.valid[60:, 1].mean() > 0.95 and poses.valid[:50, 1].mean() > 0.95, method
        # Joints seen by one camera for 10 frames stay estimated through the bone and time terms.
        assert poses.valid[10:20, 0, :5].mean() > 0.5, method
        assert mpjpe_mm(poses.joints, truth, poses.valid) < 3.0, method


def test_windowed_batch_matches_one_window_and_workers_agree():
    seq = simulate(120, 6, noise_px=1.0, seed=11)
    whole = estimate(seq.rig, seq.detections, config=EstimatorConfig(batch_window=200))
    windows = estimate(seq.rig, seq.detections, config=EstimatorConfig(batch_window=50, batch_overlap=10))
    parallel = estimate(seq.rig, seq.detections, config=EstimatorConfig(batch_window=50, batch_overlap=10, workers=2))
    assert windows.info["windows"] == 3 and whole.info["windows"] == 1
    assert np.nanmax(np.linalg.norm(windows.joints - whole.joints, axis=-1)) * 1000 < 0.5
    np.testing.assert_allclose(parallel.joints, windows.joints, atol=1e-9)


def test_covariance_from_marginals():
    seq = simulate(10, 6, noise_px=1.0, seed=12)
    poses = estimate(seq.rig, seq.detections, config=EstimatorConfig(compute_covariance=True))
    cov = poses.covariance
    assert cov.shape == (10, 2, 21, 3, 3)
    eig = np.linalg.eigvalsh(cov[poses.valid])
    assert np.all(eig > 0) and np.all(np.sqrt(eig) < 0.01)  # positive definite, under 1 cm


def test_joint_limits_run_and_keep_accuracy():
    seq = simulate(8, 6, noise_px=1.0, seed=13)
    poses = estimate(seq.rig, seq.detections, config=EstimatorConfig(joint_limits=True))
    assert mpjpe_mm(poses.joints, seq.truth, poses.valid) < 2.0


def test_incremental_memory_is_bounded_by_its_window():
    seq = simulate(100, 4, noise_px=1.0, seed=14)
    smoother = IncrementalSmoother(seq.rig, EstimatorConfig(incremental_window=10), seq.hands)
    sizes = []
    for frame in seq.detections:
        smoother.add(frame)
        sizes.append(sum(track.isam.getFactorsUnsafe().size() for track in smoother._tracks))
    assert smoother.reroots >= 9
    assert max(sizes[70:]) <= max(sizes[40:60]) * 1.05  # no growth once warmed up (frame 30)


def test_a_hand_that_leaves_for_good_stops_holding_frames_open():
    """A hand gone before its window fills ends its segment: its frames become final, so the
    frames still revisable stay a window's worth, not every frame since the hand left (which
    made each revision pass, and memory, grow with the stream)."""
    seq = simulate(200, 4, noise_px=1.0, seed=17)
    confidence = seq.detections.confidence.copy()
    confidence[4:, :, 1] = 0.0  # the right hand is seen in four frames, never again
    detections = dataclasses.replace(seq.detections, confidence=confidence)
    config = EstimatorConfig(incremental_window=10)
    smoother = IncrementalSmoother(seq.rig, config, seq.hands)
    early = None
    for i in range(len(detections)):
        smoother.add(detections.frame(i))
        if i == 3:
            early = smoother.window_estimates()[-1]
    revisable = smoother.window_estimates()
    assert len(revisable) <= 2 * config.incremental_window
    assert [p.frame for p in revisable] == list(detections.frames[-len(revisable):])
    assert not revisable[0].valid[1].any()  # the right hand's frames have left the window
    # The four frames of the right hand kept their estimates.
    assert early.valid[1].all() and np.isfinite(early.joints[1]).all()


@pytest.mark.parametrize("motion_model", ["constant_position", "constant_velocity"])
def test_a_restored_checkpoint_continues_with_exactly_the_same_numbers(motion_model):
    """Checkpoints taken while warming up, mid-window, right after a re-root, while a fingertip
    goes unanchored and while a hand is away: the restored smoother gives bit-identical results
    and revisions from there on, and restoring replays at most a window's worth of frames."""
    seq = simulate(130, 4, noise_px=2.0, outlier_fraction=0.03, dropout=0.05, seed=18)
    confidence = seq.detections.confidence.copy()
    confidence[60:100, :, 1] = 0.0  # the right hand leaves for longer than max_gap_s
    confidence[20:45, 1:, 0, 8] = 0.0  # a fingertip seen by one camera only: interpolated, then invalid
    detections = dataclasses.replace(seq.detections, confidence=confidence)
    config = EstimatorConfig(incremental_window=10, incremental_motion_model=motion_model)
    frames = [detections.frame(i) for i in range(len(detections))]
    for cut in (3, 10, 25, 31, 75):
        original = IncrementalSmoother(seq.rig, config, seq.hands)
        for frame in frames[:cut]:
            original.add(frame)
        restored = IncrementalSmoother.restore(seq.rig, config, seq.hands, original.checkpoint())
        assert all(len(track.origin.inputs) <= config.incremental_window for track in restored._tracks)
        for i, frame in enumerate(frames[cut:], start=cut):
            a, b = original.add(frame), restored.add(frame)
            assert np.array_equal(a.joints, b.joints, equal_nan=True) and np.array_equal(a.valid, b.valid), (cut, i)
            if i % 7 == 0:
                for x, y in zip(original.window_estimates(), restored.window_estimates(), strict=True):
                    assert x.frame == y.frame and np.array_equal(x.joints, y.joints, equal_nan=True), (cut, i)


@pytest.mark.parametrize(
    "field, value", [("fallback_prior_sigma", 1e300), ("sigma_px", 1e300), ("sigma_px", 1e-300), ("sigma_velocity", 1e-300)]
)
def test_values_the_solver_cannot_take_cost_estimates_never_the_stream(field, value):
    """The values of the finding, past the config's checks: GTSAM raises on them (an
    indeterminant system), the smoother never does. A hand is either estimated or named in
    solver_failed_hands, without estimate, in every frame."""
    seq = simulate(8, 4, noise_px=2.0, seed=20)
    smoother = IncrementalSmoother(seq.rig, UncheckedConfig(**{field: value}), seq.hands)
    failures = 0
    for frame in seq.detections:
        poses = smoother.add(frame)
        failed = np.isin(np.arange(len(seq.hands)), poses.solver_failed_hands)
        assert np.array_equal(poses.valid.any(axis=1), ~failed)
        assert np.isnan(poses.joints[failed]).all()
        failures += failed.sum()
    assert smoother.solver_failures == failures


def test_a_solver_failure_restarts_the_hand_and_replays_bit_identically():
    """A velocity sigma of 1e-300 makes every linked frame's system indeterminant: the frame
    fails, the hand restarts unlinked at the next frame, which succeeds, and so on. A smoother
    restored from a checkpoint taken anywhere in that pattern goes on with exactly the same
    numbers and the same failures, and so does a fresh smoother given the same frames."""
    seq = simulate(24, 4, noise_px=2.0, seed=21)
    config = UncheckedConfig(sigma_velocity=1e-300, incremental_window=6)
    frames = list(seq.detections)
    original = IncrementalSmoother(seq.rig, config, seq.hands)
    first = [original.add(frame) for frame in frames]
    assert [p.solver_failed_hands for p in first] == [(), (0, 1)] * 12
    assert [bool(p.valid.any()) for p in first] == [True, False] * 12
    assert original.solver_failures == 24
    for cut in (1, 2, 7):
        before = IncrementalSmoother(seq.rig, config, seq.hands)
        for frame in frames[:cut]:
            before.add(frame)
        restored = IncrementalSmoother.restore(seq.rig, config, seq.hands, before.checkpoint())
        for i, frame in enumerate(frames[cut:], start=cut):
            a, b = before.add(frame), restored.add(frame)
            assert np.array_equal(a.joints, b.joints, equal_nan=True), (cut, i)
            assert np.array_equal(a.joints, first[i].joints, equal_nan=True), (cut, i)
            assert a.solver_failed_hands == b.solver_failed_hands == first[i].solver_failed_hands, (cut, i)
        assert restored.solver_failures == before.solver_failures == 24
        for x, y in zip(before.window_estimates(), restored.window_estimates(), strict=True):
            assert np.array_equal(x.joints, y.joints, equal_nan=True) and x.solver_failed_hands == y.solver_failed_hands


def test_a_checkpoint_is_refused_for_another_rig_or_hands():
    seq = simulate(20, 4, noise_px=1.0, seed=19)
    smoother = IncrementalSmoother(seq.rig, EstimatorConfig(), seq.hands)
    for frame in seq.detections:
        smoother.add(frame)
    checkpoint = smoother.checkpoint()
    with pytest.raises(ValueError, match="another rig or other hands"):
        IncrementalSmoother.restore(seq.rig, EstimatorConfig(), (HandSlot("left"),), checkpoint)
    with pytest.raises(ValueError, match="another rig or other hands"):
        IncrementalSmoother.restore(ring_rig(3), EstimatorConfig(), seq.hands, checkpoint)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="robust_kernel"):
        EstimatorConfig(robust_kernel="l1")
    with pytest.raises(ValueError, match="bone_lengths"):
        estimate(ring_rig(2), observe(ring_rig(2), hand_motion(2)), config=EstimatorConfig(bone_lengths=[[0.05] * 20]))


def test_side_slots_other_than_left_right():
    rig = ring_rig(6)
    truth = hand_motion(10, seed=15)
    hands = (HandSlot("right", 1), HandSlot("right", 2))  # two right hands (two people)
    poses = estimate(rig, observe(rig, truth, hands=hands), method="incremental")
    assert poses.hands == hands and poses.valid.all()


@pytest.mark.slow
def test_long_stream_stays_bounded():
    """Soak (pytest -m slow): 3,000 frames; the smoother's graph and memory do not grow."""
    import resource

    rig = ring_rig(6)
    truth = hand_motion(3000, seed=16)
    detections = observe(rig, truth, noise_px=1.0, seed=16)
    smoother = IncrementalSmoother(rig, EstimatorConfig(), detections.hands)

    def rss_mib():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20

    sizes, memory = [], []
    for i in range(len(detections)):
        smoother.add(detections.frame(i))
        if i % 100 == 99:
            sizes.append(sum(track.isam.getFactorsUnsafe().size() for track in smoother._tracks))
            memory.append(rss_mib())
    assert max(sizes[5:]) <= max(sizes[1:5]) * 1.05
    assert memory[-1] - memory[5] < 20.0  # MiB


@pytest.mark.parametrize("kernel", ["huber", "cauchy", "tukey", "geman_mcclure", "none"])
def test_linearised_projections_are_the_projection_factors_linearised(kernel):
    """One linear factor per joint (the stream's) is the same Gaussian system as the per-view
    projection factors linearised at the same point, robust kernel weights included: equal
    information matrix and gradient. Views that disagree by many pixels put some residuals
    past every kernel's threshold; a joint seen by no view gets no factor."""
    rig = ring_rig(6)
    rng = np.random.default_rng(5)
    truth = hand_motion(1, seed=5)[0, 0]  # [21, 3]
    point = truth + rng.normal(0.0, 0.002, truth.shape)  # a linearisation point off the truth
    pixels = rig.project_undistorted(truth) + rng.normal(0.0, 3.0, (len(rig), NUM_JOINTS, 2))
    pixels[0, :5] += 40.0  # gross errors
    confidence = rng.uniform(0.3, 1.0, (len(rig), NUM_JOINTS))
    confidence[:, 7] = 0.0  # never seen
    confidence[2:, 8] = 0.0  # seen by two views
    builder = FactorBuilder(rig, EstimatorConfig(robust_kernel=kernel), n_hands=1, sigma_px=2.0, incremental=True)
    values = gtsam.Values()
    for j in range(NUM_JOINTS):
        values.insert(builder.key(0, 0, j), point[j])
    per_view, per_joint = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    views = builder.add_projections(per_view, 0, pixels[:, None], confidence[:, None], np.ones(1, dtype=bool))
    assert builder.add_linearised_projections(per_joint, 0, 0, pixels, confidence, point, values) == views
    assert per_joint.size() == NUM_JOINTS - 1
    ordering = gtsam.Ordering()
    for j in range(NUM_JOINTS):
        if j != 7:
            ordering.push_back(builder.key(0, 0, j))
    expected = per_view.linearize(values).augmentedHessian(ordering)
    actual = per_joint.linearize(values).augmentedHessian(ordering)
    # The last row and column hold the gradient and the constant, which a quadratic with the
    # same minimum need not share: compare the information matrix and the gradient.
    np.testing.assert_allclose(actual[:-1, :], expected[:-1, :], rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_projection_rows_of_several_hands_in_one_call_are_each_hand_s_own():
    """A stream linearises the projections of every hand of a frame in one call
    (AssociatingSmoother, IncrementalSmoother): each hand's rows are its own call's, bit for bit, hands seen
    by no view and a joint behind every camera included."""
    rig = ring_rig(12)
    rng = np.random.default_rng(8)
    hands = hand_motion(3, seed=8)[:, 0]  # three poses as three hands [3, 21, 3]
    points = hands + rng.normal(0.0, 0.002, hands.shape)
    pixels = np.stack([rig.project_undistorted(h) for h in hands], axis=1) + rng.normal(0.0, 3.0, (len(rig), 3, NUM_JOINTS, 2))
    confidence = rng.uniform(0.3, 1.0, (len(rig), 3, NUM_JOINTS))
    confidence[:, 1] = 0.0  # the middle hand unseen
    points[2, 4] = (0.0, 0.0, 50.0)  # far above the ring, behind every camera (they look down at the site)
    builder = FactorBuilder(rig, EstimatorConfig(), n_hands=1, sigma_px=2.0, incremental=True)
    together = builder.hands_projection_rows(pixels, confidence, points)
    assert len(together) == 3
    for h, (js, rows_a, rows_b) in enumerate(together):
        own = builder.projection_rows(pixels[:, h], confidence[:, h], points[h])
        np.testing.assert_array_equal(js, own[0])
        np.testing.assert_array_equal(rows_a, own[1])
        np.testing.assert_array_equal(rows_b, own[2])
    assert len(together[1][0]) == 0 and len(together[0][0]) > 0
    assert 4 not in together[2][0] and 5 in together[2][0]


def test_nan_median_gives_numpy_s_numbers():
    """The hand profiles' median (prepare.nan_median) is np.nanmedian's, bit for bit: odd and
    even counts, lanes without any number, arrays on both sides of numpy's small-array path."""
    rng = np.random.default_rng(3)
    for rows in (1, 2, 5, 30, 700):
        values = rng.normal(0.03, 0.01, (rows, 26))
        values[rng.random(values.shape) < 0.4] = np.nan
        values[:, 3] = np.nan
        with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):  # numpy warns of the empty lane
            expected = np.nanmedian(values, axis=0)
        assert np.array_equal(nan_median(values, axis=0), expected, equal_nan=True), rows


@pytest.mark.parametrize("side", ["left", "right"])
def test_hand_profile_warmup_gives_estimate_hand_profiles_numbers(side):
    """A stream's warm-up profile (prepare.HandProfileWarmup, each frame's pair distances kept
    from when it arrived) is estimate_hand_profiles' on every frame so far, bit for bit, with
    min_bone_samples capped at the frames so far: joints missing, seen by 2 or by 3+ views, and
    a joint never triangulated (its bones fall back to the defaults scaled)."""
    rng = np.random.default_rng(8)
    frames, min_samples = 30, 10
    points = articulated_hand(side)[None] + rng.normal(0.0, 0.002, (frames, NUM_JOINTS, 3))
    valid = rng.random((frames, NUM_JOINTS)) > 0.2
    valid[:, 20] = False
    views = rng.integers(2, 6, (frames, NUM_JOINTS))
    points[~valid] = np.nan
    warmup = HandProfileWarmup(side, frames, min_samples)
    for t in range(frames):
        warmup.add(points[t], valid[t], views[t])
        config = EstimatorConfig(min_bone_samples=min(min_samples, t + 1))
        expected = estimate_hand_profiles(points[: t + 1, None], valid[: t + 1, None], views[: t + 1, None], (HandSlot(side),), config)
        for actual, wanted in zip(warmup.profile(), expected):
            assert np.array_equal(actual, wanted[0]), t


def test_small_median_gives_numpy_s_numbers():
    """The hand profiles' scale (prepare.small_median) is np.median's, bit for bit, odd and even counts."""
    rng = np.random.default_rng(4)
    for count in (1, 2, 3, 6, 19, 20, 26):
        for _ in range(50):
            values = rng.lognormal(0.0, 0.2, count)
            assert small_median(values) == float(np.median(values)), count

