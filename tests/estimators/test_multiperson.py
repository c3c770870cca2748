"""Several people through the solvers: detections without identities are associated first
(estimators/multiperson.py), in batch over the recording and in a stream frame by frame."""

import dataclasses

import numpy as np
import pytest
from multi_person import Person, observe_people, surgeons

from handgraph.estimators.config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, DEFAULT_SIGMA_ACCELERATION, EstimatorConfig
from handgraph.estimators.metrics import evaluate
from handgraph.estimators.methods import estimate
from handgraph.estimators.motion_noise import DEFAULT_SIGMA
from handgraph.estimators.multiperson import AssociatingSmoother, _combine, assign_detections, frame_hands, poses_by_track
from handgraph.estimators.simulation.operating_room import simulate_operating_room
from handgraph.estimators.skeleton import DEFAULT_BONE_LENGTHS
from handgraph.estimators.types import Detections, FramePoses, HandSlot


@pytest.fixture(scope="module")
def crew():
    """L3: three people around the table, unassigned detections with swaps and occlusion."""
    return simulate_operating_room("L3", frames=45, seed=0)


def _identity_scores(poses, sequence):
    return evaluate(poses, sequence.truth_poses(), identity=True)


def test_batch_finds_every_hand_of_a_crew_with_its_person_and_side(crew):
    assert not crew.detections.assigned
    poses = estimate(crew.rig, crew.detections, "batch")
    scores = _identity_scores(poses, crew)
    assert scores["recall"] >= 0.97
    assert scores["false_hand_rate"] <= 2.0  # percent
    assert scores["id_switches"] == 0
    assert scores["side_error_rate"] == 0.0
    assert scores["mpjpe_mm"] < 5.0
    assert poses.info["associated"] and poses.info["people"] == 3
    # Each person has one left and one right hand.
    people = {}
    for slot in poses.hands:
        people.setdefault(slot.person, []).append(slot.side)
    assert sorted(sorted(sides) for sides in people.values()) == [["left", "right"]] * 3


@pytest.mark.parametrize("method", ["incremental", "robust-dlt", "dlt"])
def test_every_method_takes_detections_without_identities(crew, method):
    poses = estimate(crew.rig, crew.detections, method)
    scores = _identity_scores(poses, crew)
    # The stream reports a hand once confirmed (track_confirm_frames), so a little less recall.
    assert scores["recall"] >= 0.95, scores
    assert scores["id_switches"] == 0
    assert scores["false_hand_rate"] <= 2.0  # percent
    assert all(slot.person is not None for slot in poses.hands)


def test_a_streamed_crew_carries_each_tracks_covariances(crew):
    """With compute_covariance, each hand track's rows hold its smoother's covariances and lag
    covariances (its own earlier frames); the joints are those of the stream without them."""
    plain = estimate(crew.rig, crew.detections, "incremental")
    poses = estimate(crew.rig, crew.detections, "incremental", EstimatorConfig(compute_covariance=True))
    assert poses.hands == plain.hands
    np.testing.assert_array_equal(poses.joints, plain.joints)
    T, K = poses.valid.shape[:2]
    assert poses.covariance.shape == (T, K, 21, 3, 3) and poses.lag_covariance.shape == (T, K, 21, 2, 3, 3)
    assert np.all(np.trace(poses.covariance[poses.valid], axis1=-2, axis2=-1) > 0)
    for lag in (1, 2):
        both = poses.valid[lag:] & poses.valid[:-lag]
        assert both.any() and np.isfinite(poses.lag_covariance[lag:, :, :, lag - 1][both]).mean() > 0.99


def _one_hand_estimate(slot: HandSlot, frame: int, seed: int, with_bias: bool = True) -> FramePoses:
    """A one-hand smoother's estimate of ``frame``, built by hand: joints 6 to 20 not valid, a
    smoothing bias of a few millimetres on the others (NaN on those) where ``with_bias``."""
    rng = np.random.default_rng(seed)
    valid = np.ones((1, 21), dtype=bool)
    valid[0, 6:] = False
    bias = np.where(valid[..., None], rng.normal(0, 3e-3, size=(1, 21, 3)), np.nan) if with_bias else None
    joints = np.where(valid[..., None], rng.normal(0, 0.3, size=(1, 21, 3)), np.nan)
    return FramePoses(frame, frame / 30, joints, valid, np.full((1, 21), 2), np.ones((1, 21)), (slot,), smoothing_bias=bias)


def test_an_association_stream_carries_each_tracks_smoothing_bias():
    """_combine stacks each hand's smoother's own smoothing bias under its slot, and
    poses_by_track lays them out per track, NaN where a track has no hand in a frame; a frame
    with a hand lacking one gives none (as the covariances)."""
    left, right = HandSlot("left", 7, person=3), HandSlot("right", 9, person=3)
    hands = {0: [(left, 0), (right, 1)], 1: [(right, 2)], 2: []}  # frame -> (slot, seed)
    estimates = {t: [(slot, _one_hand_estimate(slot, t, seed)) for slot, seed in these] for t, these in hands.items()}
    frames = [_combine(t, t / 30, estimates[t]) for t in hands]
    np.testing.assert_array_equal(frames[0].smoothing_bias, np.concatenate([p.smoothing_bias for _, p in estimates[0]]))
    assert frames[0].hands == (left, right) and frames[2].smoothing_bias is None  # no hands: nothing to carry

    tracks = poses_by_track(frames)
    assert [(slot.side, slot.track) for slot in tracks.hands] == [("left", 0), ("right", 1)]
    assert tracks.smoothing_bias.shape == (3, 2, 21, 3)
    np.testing.assert_array_equal(tracks.smoothing_bias[0], frames[0].smoothing_bias)
    np.testing.assert_array_equal(tracks.smoothing_bias[1, 1], estimates[1][0][1].smoothing_bias[0])
    assert np.isnan(tracks.smoothing_bias[1, 0]).all() and np.isnan(tracks.smoothing_bias[2]).all()
    np.testing.assert_array_equal(np.isfinite(tracks.smoothing_bias).all(axis=-1), tracks.valid)

    without = _combine(1, 1 / 30, [(right, _one_hand_estimate(right, 1, 2, with_bias=False)), (left, _one_hand_estimate(left, 1, 5))])
    assert without.smoothing_bias is None
    assert poses_by_track([frames[0], without]).smoothing_bias is None
    assert poses_by_track([dataclasses.replace(f, smoothing_bias=None) for f in frames]).smoothing_bias is None


def _with_lags(estimate: FramePoses, count: int, seed: int) -> FramePoses:
    """The one-hand estimate with covariances and lag covariances of ``count`` lags."""
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 1e-3, size=(1, 21, 3, 3))
    lags = rng.normal(0, 1e-7, size=(1, 21, count, 3, 3))
    return dataclasses.replace(estimate, covariance=a @ np.swapaxes(a, -1, -2), lag_covariance=lags)


def test_an_association_stream_carries_each_tracks_lag_covariances_of_4_lags():
    """_combine stacks one-hand estimates' lag covariances of 4 lags under their slots and
    poses_by_track lays them out per track with their 4 lags (NaN where a track has no hand);
    hands or frames of different L are refused, naming the numbers of lags."""
    left, right = HandSlot("left", 7, person=3), HandSlot("right", 9, person=3)
    hands = {0: [(left, 0), (right, 1)], 1: [(right, 2)], 2: []}  # frame -> (slot, seed)
    estimates = {t: [(slot, _with_lags(_one_hand_estimate(slot, t, seed), 4, seed)) for slot, seed in these] for t, these in hands.items()}
    frames = [_combine(t, t / 30, estimates[t]) for t in hands]
    assert frames[0].lag_covariance.shape == (2, 21, 4, 3, 3)
    np.testing.assert_array_equal(frames[0].lag_covariance, np.concatenate([p.lag_covariance for _, p in estimates[0]]))
    tracks = poses_by_track(frames)
    assert tracks.lag_covariance.shape == (3, 2, 21, 4, 3, 3)
    np.testing.assert_array_equal(tracks.lag_covariance[0], frames[0].lag_covariance)
    np.testing.assert_array_equal(tracks.lag_covariance[1, 1], estimates[1][0][1].lag_covariance[0])
    assert np.isnan(tracks.lag_covariance[1, 0]).all() and np.isnan(tracks.lag_covariance[2]).all()

    two = _with_lags(_one_hand_estimate(left, 1, 5), 2, 5)
    with pytest.raises(ValueError, match=r"frame 1's hands have lag covariances of different numbers of lags L: \[2, 4\]"):
        _combine(1, 1 / 30, [(right, estimates[1][0][1]), (left, two)])
    with pytest.raises(ValueError, match=r"the frames have lag covariances of different numbers of lags L: \[2, 4\]"):
        poses_by_track([frames[0], _combine(1, 1 / 30, [(left, two)])])


def test_assigned_detections_keep_their_slots(crew):
    assigned = assign_detections(crew.rig, crew.detections)
    assert assigned.assigned and len(assigned.hands) == 6
    assert len({(slot.side, slot.track) for slot in assigned.hands}) == 6
    # Every 2D hand the detector listed went to some hand (none was left out on this scene).
    listed = (crew.detections.confidence > 0).any(axis=-1).sum()
    taken = (assigned.confidence > 0).any(axis=-1).sum()
    assert taken >= 0.99 * listed


def test_incremental_equals_batch_on_a_crew_when_its_window_covers_the_sequence(crew):
    profile = [list(DEFAULT_BONE_LENGTHS)]  # one hand's profile serves every associated hand
    config = EstimatorConfig(
        incremental_window=10_000, bone_lengths=profile, outlier_threshold_px=10.0, sigma_px=1.5, incremental_motion_model=None,
        relinearize_threshold=1e-6,  # the detector's gross errors make the robust kernel's weights matter
        sigma_acceleration=DEFAULT_SIGMA_ACCELERATION,  # one fixed value: batch learns its own from the whole sequence
        bone_sigma=DEFAULT_BONE_SIGMA, palm_sigma=DEFAULT_PALM_SIGMA,  # likewise the skeleton's (shape_noise.py)
    )  # fmt: skip
    batch = estimate(crew.rig, crew.detections, "batch", config)
    smoother = AssociatingSmoother(crew.rig, config)
    for t in range(len(crew.detections)):
        smoother.add(frame_hands(crew.detections, t)[0])
    smoother.refine(5)
    smoother_frames = smoother.window_estimates()
    assert smoother.reroots == 0
    differences = []
    for frame in smoother_frames:
        t = int(np.flatnonzero(batch.frames == frame.frame)[0])
        for k in range(len(frame.hands)):
            # The batch hand nearest to this one (the two number their tracks apart).
            distance = np.nanmean(np.linalg.norm(batch.joints[t] - frame.joints[k], axis=-1), axis=-1)
            nearest = int(np.nanargmin(distance))
            assert batch.hands[nearest].side == frame.hands[k].side
            differences.append(distance[nearest] * 1000)
    assert len(differences) >= 0.9 * 6 * len(crew.detections)
    # Equal up to what the stream cannot know: the frames before a track was confirmed, which
    # the batch's backward pass gives it.
    assert np.median(differences) < 0.1
    assert np.max(differences) < 2.0


def _scene_with_entry_and_exit():
    people = (Person(1, 0.0, (-0.2, -0.05)), Person(2, 180.0, (0.2, 0.05), enter=15, leave=45))
    return observe_people(surgeons(people, 75), seed=3)


def test_a_stream_tracks_a_person_entering_and_frees_their_hands_after_they_leave():
    scene = _scene_with_entry_and_exit()
    config = EstimatorConfig()
    smoother = AssociatingSmoother(scene.rig, config)
    hands_per_frame, followed = [], []
    for frame in scene.frames:
        poses = smoother.add(frame)
        hands_per_frame.append(len(poses.hands))
        followed.append(smoother.hands)
        assert len({slot.track for slot in poses.hands}) == len(poses.hands)
    hands_per_frame = np.array(hands_per_frame)
    # Tracked within track_confirm_frames of being seen (every view sees both at once here).
    assert (hands_per_frame[15 + config.track_confirm_frames : 45] == 4).all()
    assert (hands_per_frame[: 15 + config.track_confirm_frames - 1] <= 2).all()
    # Gone: their hands' smoothers (and iSAM2s) are dropped once unseen for max_gap_s.
    gone = 45 + int(np.ceil(config.max_gap_s * 30)) + 1
    assert followed[44] == 4 and followed[gone] == 2
    assert (hands_per_frame[46:] == 2).all()


def test_a_stream_restored_from_a_checkpoint_continues_identically():
    scene = _scene_with_entry_and_exit()
    config = EstimatorConfig(incremental_window=8)  # re-roots within the run
    original = AssociatingSmoother(scene.rig, config)
    for frame in scene.frames[:30]:
        original.add(frame)
    restored = AssociatingSmoother.restore(scene.rig, config, original.checkpoint())
    for frame in scene.frames[30:]:
        a, b = original.add(frame), restored.add(frame)
        assert a.hands == b.hands
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.valid, b.valid)
    assert original.reroots == restored.reroots > 0
    with pytest.raises(ValueError, match="another rig"):
        AssociatingSmoother.restore(scene.rig.subset(scene.rig.names[:4]), config, original.checkpoint())


def test_hands_followed_from_one_frame_fit_their_motion_noise_on_different_frames(crew):
    # Six hands fitting on one frame made the slowest frames of a crew's stream; each track's
    # fit comes a frame earlier than the one before's (on fewer frames), never later.
    smoother = AssociatingSmoother(crew.rig, EstimatorConfig())
    followed_on: dict[int, int] = {}
    learnt_on: dict[int, int] = {}
    for t in range(len(crew.detections)):
        smoother.add(frame_hands(crew.detections, t)[0])
        for track, follower in smoother._followers.items():
            followed_on.setdefault(track, t)
            if track not in learnt_on and follower.smoother.motion_sigmas != [DEFAULT_SIGMA["constant_position"]]:
                learnt_on[track] = t - followed_on[track]
    first = [track for track, t in followed_on.items() if t == min(followed_on.values())]
    assert len(first) == 6 and set(first) <= set(learnt_on)
    frames = [learnt_on[track] for track in first]
    assert len(set(frames)) == len(frames)
    assert max(frames) < EstimatorConfig().bone_warmup_frames


def _swap_one_view(detections: Detections, camera: int) -> Detections:
    keypoints, confidence = detections.keypoints.copy(), detections.confidence.copy()
    keypoints[:, camera] = keypoints[:, camera, ::-1]
    confidence[:, camera] = confidence[:, camera, ::-1]
    return Detections(keypoints, confidence, detections.frames, detections.times, detections.cameras, detections.hands)


def test_association_always_recovers_a_view_whose_sides_are_swapped():
    surgeon = simulate_operating_room("L1", frames=30, seed=1)
    swapped = _swap_one_view(surgeon.detections, camera=2)
    truth = surgeon.truth_poses()
    clean = evaluate(estimate(surgeon.rig, surgeon.detections, "batch"), truth)
    given = evaluate(estimate(surgeon.rig, swapped, "batch"), truth)
    associated = estimate(surgeon.rig, swapped, "batch", EstimatorConfig(association="always"))
    recovered = evaluate(associated, truth, identity=True)
    assert [slot.side for slot in associated.hands] == ["left", "right"]
    assert recovered["side_error_rate"] == 0.0
    assert recovered["mpjpe_mm"] <= 1.05 * clean["mpjpe_mm"]
    # Taken as given, the swapped view's hands are outliers the solver must fight.
    assert given["mpjpe_mm"] > recovered["mpjpe_mm"]


def test_a_hand_profile_for_associated_hands_is_one_hand():
    surgeon = simulate_operating_room("L0", frames=10, seed=0)
    two_hands = EstimatorConfig(association="always", bone_lengths=[list(DEFAULT_BONE_LENGTHS)] * 2)
    with pytest.raises(ValueError, match="bone_lengths.*one hand"):
        estimate(surgeon.rig, surgeon.detections, "batch", two_hands)
    poses = estimate(surgeon.rig, surgeon.detections, "batch", two_hands.replace(bone_lengths=[list(DEFAULT_BONE_LENGTHS)]))
    assert sorted(slot.side for slot in poses.hands) == ["left", "right"]
    assert len({slot.person for slot in poses.hands}) == 1 and poses.valid.mean() > 0.95
