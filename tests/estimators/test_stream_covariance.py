"""Incremental's compute_covariance: each emitted frame's covariances are its track's iSAM2's
marginals at emission, its lags are present exactly where the hand is, and nothing else moves."""

import dataclasses

import gtsam
import numpy as np
import pytest

from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.simulation import simulate
from handgraph.estimators.skeleton import NUM_JOINTS

JOINTS = np.arange(NUM_JOINTS)


def _own(block):
    """Each joint's 3x3 block with itself [21, 3, 3] of a [63, 63] hand block."""
    return block.reshape(NUM_JOINTS, 3, NUM_JOINTS, 3)[JOINTS, :, JOINTS, :]


def _close(a, b, rtol):
    """a equals b to rtol of b's largest entry (b may be all zeros: no link yet)."""
    return np.abs(a - b).max() <= rtol * np.abs(b).max()


@pytest.mark.parametrize("motion_model", ["constant_position", "constant_velocity"])
def test_covariances_are_the_marginals_of_the_track_s_graph_at_emission(motion_model):
    """Every frame, every hand: the covariance and the lags the frame is emitted with equal a
    gtsam.Marginals of the track's iSAM2 graph at its linearisation point, right after the
    frame's update; the lag that a re-root leaves behind (constant position keeps one frame)
    equals the one of a smoother that never re-roots."""
    seq = simulate(24, 4, noise_px=1.0, seed=21)
    config = EstimatorConfig(incremental_window=8, incremental_motion_model=motion_model, compute_covariance=True)
    smoother = IncrementalSmoother(seq.rig, config, seq.hands)
    whole = IncrementalSmoother(seq.rig, config.replace(incremental_window=10_000), seq.hands)
    bridged = 0
    for t, frame in enumerate(seq.detections):
        poses, unrooted = smoother.add(frame), whole.add(frame)
        for h, track in enumerate(smoother._tracks):
            held = [s for s in (t, t - 1, t - 2) if track.holds(s)]
            marginals = gtsam.Marginals(track.isam.getFactorsUnsafe(), track.isam.getLinearizationPoint())
            full = marginals.jointMarginalCovariance([k for s in held for k in track.frame_keys(s)]).fullMatrix()
            assert _close(poses.covariance[h], _own(full[:63, :63]), 1e-8), (t, h)
            for lag in (1, 2):
                if t - lag in held:
                    i = held.index(t - lag)
                    assert _close(poses.lag_covariance[h, :, lag - 1], _own(full[:63, 63 * i : 63 * (i + 1)]), 1e-8), (t, h, lag)
                elif t >= lag:  # past a re-root: through the old tree
                    bridged += 1
                    assert _close(poses.lag_covariance[h, :, lag - 1], unrooted.lag_covariance[h, :, lag - 1], 1e-6), (t, h, lag)
                else:
                    assert np.isnan(poses.lag_covariance[h, :, lag - 1]).all()
        assert np.all(np.linalg.eigvalsh(poses.covariance) > 0)
    assert smoother.reroots >= 4 and whole.reroots == 0
    assert bridged == (smoother.reroots if motion_model == "constant_position" else 0)


def test_lags_are_there_where_the_hand_is_at_both_frames_and_the_joints_do_not_move():
    """Through estimate(): a hand that appears late and one that leaves for a frame and for
    longer than max_gap_s; lag l of frame t is finite where the hand has an estimate at t and
    t - l, NaN elsewhere; the joints are those of the run without covariances."""
    seq = simulate(40, 4, noise_px=1.0, dropout=0.05, seed=22)
    confidence = seq.detections.confidence.copy()
    confidence[:5, :, 1] = 0.0  # the right hand appears at frame 5
    confidence[12, :, 0] = 0.0  # the left hand misses a frame
    confidence[20:28, :, 0] = 0.0  # ... and leaves for longer than max_gap_s
    detections = dataclasses.replace(seq.detections, confidence=confidence)
    config = EstimatorConfig(incremental_window=10)
    plain = estimate(seq.rig, detections, "incremental", config)
    poses = estimate(seq.rig, detections, "incremental", config.replace(compute_covariance=True))
    assert plain.covariance is None and plain.lag_covariance is None
    assert poses.covariance.shape == (40, 2, 21, 3, 3) and poses.lag_covariance.shape == (40, 2, 21, 2, 3, 3)
    assert np.array_equal(poses.joints, plain.joints, equal_nan=True) and np.array_equal(poses.valid, plain.valid)
    present = poses.valid.any(axis=-1)  # [T, H]
    assert not present[:5, 1].any() and not present[12, 0] and not present[20:28, 0].any()
    assert np.isfinite(poses.covariance[present]).all() and np.isnan(poses.covariance[~present]).all()
    for index, lag in enumerate((1, 2)):
        both = np.zeros_like(present)
        both[lag:] = present[lag:] & present[:-lag]
        entries = poses.lag_covariance[:, :, :, index]
        assert np.isfinite(entries[both]).all() and np.isnan(entries[~both]).all(), lag
    # Across the missed frame the hand stays linked: its lag 2 still couples the estimates.
    assert np.abs(poses.lag_covariance[13, 0, :, 1]).max() > 0


@pytest.mark.parametrize("motion_model", ["constant_position", "constant_velocity"])
def test_a_restored_checkpoint_gives_the_same_covariances(motion_model):
    """Checkpoints mid-window, on the frame before a re-root and right after one: the restored
    smoother goes on with the same joints, covariances and lag covariances, bit for bit."""
    seq = simulate(40, 4, noise_px=1.0, seed=23)
    config = EstimatorConfig(incremental_window=8, incremental_motion_model=motion_model, compute_covariance=True)
    frames = [seq.detections.frame(i) for i in range(len(seq.detections))]
    for cut in (5, 15, 16, 17):
        original = IncrementalSmoother(seq.rig, config, seq.hands)
        for frame in frames[:cut]:
            original.add(frame)
        restored = IncrementalSmoother.restore(seq.rig, config, seq.hands, original.checkpoint())
        for i, frame in enumerate(frames[cut:], start=cut):
            a, b = original.add(frame), restored.add(frame)
            assert np.array_equal(a.joints, b.joints, equal_nan=True), (cut, i)
            assert np.array_equal(a.covariance, b.covariance, equal_nan=True), (cut, i)
            assert np.array_equal(a.lag_covariance, b.lag_covariance, equal_nan=True), (cut, i)


def test_a_lag_to_an_earlier_segment_is_zero():
    """A hand gone longer than max_gap_s (here one frame, 1 s long) starts a new segment in a
    fresh iSAM2: its lag to its estimate of the old segment is zero (independent systems), not
    NaN, since it has an estimate there."""
    seq = simulate(16, 4, noise_px=1.0, seed=24)
    times = seq.detections.times.copy()
    times[10:] += 1.0  # frame 10 comes 1 s after frame 9
    confidence = seq.detections.confidence.copy()
    confidence[10, :, 0] = 0.0  # ... and lacks the left hand
    detections = dataclasses.replace(seq.detections, times=times, confidence=confidence)
    poses = estimate(seq.rig, detections, "incremental", EstimatorConfig(compute_covariance=True))
    assert np.isnan(poses.lag_covariance[11, 0, :, 0]).all()  # frame 10: no left hand
    assert np.array_equal(poses.lag_covariance[11, 0, :, 1], np.zeros((NUM_JOINTS, 3, 3)))  # frame 9: the old segment
    # The right hand stayed, in one tree, but nothing links its frames across the second either.
    assert np.abs(poses.lag_covariance[11, 1, :, 0]).max() > 0 and np.abs(poses.lag_covariance[11, 1, :, 1]).max() < 1e-20
    assert np.abs(poses.lag_covariance[13, 0, :, 1]).max() > 0  # within the new segment
