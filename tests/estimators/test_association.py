"""Association of several people's 2D hands across views and over time (estimators/association.py).

The scenes come from tests/estimators/multi_person.py: simulated surgeons around the operating
table, each view's 2D hands in shuffled order, every 2D hand's truth kept beside it.
"""

import dataclasses

import numpy as np
import pytest
from multi_person import BYSTANDER, DUPLICATE, SIDES, THREE_PEOPLE, Person, observe_people, score, surgeons

from handgraph.estimators.association import (
    AssociatedHand,
    FrameObservations,
    HandAssociator,
    ViewHands,
    associate_recording,
    stitch_fragments,
)
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.simulation import LEVELS, DetectorModel, operating_room_rig, simulate
from handgraph.estimators.simulation.surgeon import SceneModel

TWO_PEOPLE = THREE_PEOPLE[:2]


def tracks_of(results):
    """{track: (side, person)} as last reported."""
    return {hand.track: (hand.side, hand.person) for hands in results for hand in hands}


def assert_people_right(result_score, results):
    """Each track carried one truth hand, with the right side, and the tracks of one truth
    person (and only those) share a person id."""
    reported = tracks_of(results)
    person_of_truth = {}
    for track, carried in result_score.carried.items():
        assert len(carried) == 1, f"track {track} carried hands {carried}"
        (truth,) = carried
        side, person = reported[track]
        assert side == SIDES[truth % 2], f"track {track} is {side}, carries a {SIDES[truth % 2]} hand"
        person_of_truth.setdefault(truth // 2, set()).add(person)
    assert all(len(ids) == 1 for ids in person_of_truth.values()), person_of_truth
    ids = [next(iter(v)) for v in person_of_truth.values()]
    assert len(set(ids)) == len(ids), person_of_truth


def test_noise_free_every_hand_found_no_switch():
    scene = observe_people(surgeons(THREE_PEOPLE, 45))
    results = associate_recording(scene.rig, scene.frames)
    result = score(scene, results)
    assert result.recall == 1.0
    assert result.false == 0.0 and result.wrong == 0 and result.switches == 0
    assert len(result.carried) == 6
    assert_people_right(result, results)
    # Every 2D hand of every view is given to its track, from the first frame (the backward
    # pass fills the frames before confirmation), but for those cut by the image's edge to
    # under 3 joints.
    assert result.hand_frames == 6 * 45
    for t in range(45):
        given = sum(int(np.sum(hand.assignment >= 0)) for hand in results[t])
        assert given == sum(int(np.sum((view.confidence > 0).sum(axis=1) >= 3)) for view in scene.frames[t].views)


def test_noisy_detector_with_occlusion_meets_the_targets():
    # Three people at L1: 5 px heavy-tailed noise, gross outliers, occlusion, side swaps, lost
    # tracks and dropped views; lenses with distortion.
    level = LEVELS["L1"]
    rig = operating_room_rig(distortion=True)
    scene = observe_people(surgeons(THREE_PEOPLE, 90, level.scene), level.detector, seed=5, occlude=True, rig=rig)
    results = associate_recording(scene.rig, scene.frames)
    result = score(scene, results)
    assert result.recall >= 0.97
    assert result.false <= 0.02
    assert result.switches <= 1
    assigned = sum(int(np.sum(hand.assignment >= 0)) for hands in results for hand in hands)
    assert result.wrong <= 0.01 * assigned


def crossing(joints: np.ndarray, start: int, stop: int, lift: float = 0.04) -> np.ndarray:
    """The people's left and right wrists trade places between frames start and stop (a
    minimum-jerk move across), the left hand passing ``lift`` m above the right."""
    joints = joints.copy()
    T = len(joints)
    s = np.clip((np.arange(T) - start) / (stop - start), 0.0, 1.0)
    progress = 10 * s**3 - 15 * s**4 + 6 * s**5
    across = joints[:, :, 1, 0, 0] - joints[:, :, 0, 0, 0]  # [T, P] right wrist x - left wrist x
    height = lift * np.sin(np.pi * s)
    joints[:, :, 0, :, 0] += (progress[:, None] * across)[..., None]
    joints[:, :, 1, :, 0] -= (progress[:, None] * across)[..., None]
    joints[:, :, 0, :, 2] += height[:, None, None]
    return joints


def test_crossing_hands_keep_their_identities():
    joints = crossing(surgeons(TWO_PEOPLE, 70), 15, 45)
    scene = observe_people(joints, DetectorModel(), seed=2, occlude=True)
    results = associate_recording(scene.rig, scene.frames)
    result = score(scene, results)
    assert result.switches == 0
    assert len(result.carried) == 4
    assert_people_right(result, results)
    assert result.recall >= 0.97


def test_a_hand_unseen_for_a_moment_keeps_its_identity():
    scene = observe_people(surgeons(TWO_PEOPLE, 60, LEVELS["L1"].scene), DetectorModel(), seed=4)
    for t in range(20, 32):  # 0.4 s with no view seeing person 0's left hand, under max_gap_s
        scene.hide(t, 0)
    for backward in (False, True):
        results = associate_recording(scene.rig, scene.frames, backward=backward)
        result = score(scene, results)
        assert result.switches == 0 and result.false == 0.0 and result.recall == 1.0
        assert len(result.carried) == 4
        assert all(len(hands) == 3 for hands in results[20:32])


def test_a_frame_without_any_hand_ends_no_track():
    scene = observe_people(surgeons(TWO_PEOPLE, 12))
    for t in (6, 7):
        for label in range(4):
            scene.hide(t, label)
    results = associate_recording(scene.rig, scene.frames, backward=False)
    assert [len(hands) for hands in results] == [0, 0, 4, 4, 4, 4, 0, 0, 4, 4, 4, 4]
    assert score(scene, results).switches == 0


def test_a_person_entering_and_leaving():
    people = TWO_PEOPLE + (dataclasses.replace(THREE_PEOPLE[2], enter=20, leave=50),)
    scene = observe_people(surgeons(people, 90))
    associator = HandAssociator(scene.rig)
    results, held = [], []
    for frame in scene.frames:
        results.append(associator.step(frame))
        held.append(associator.tracks)
    result = score(scene, results)
    assert result.switches == 0 and result.false == 0.0 and result.wrong == 0
    assert len(result.carried) == 6
    for truth in (4, 5):
        seen_by_two = next(t for t in range(90) if sum(truth in labels for labels in scene.labels[t]) >= 2)
        tracked = next(t for t, hands in enumerate(results) if any(truth in result.carried[h.track] for h in hands))
        assert tracked - seen_by_two < 5
    # Last seen in frame 49; its tracks retire once unseen for more than max_gap_s (0.5 s, 15 frames).
    assert held[49] == 6 and held[49 + 15] == 6 and held[49 + 16] == 4
    assert all(len(hands) == 4 for hands in results[50:])


def test_a_view_whose_model_swapped_the_sides_is_recovered():
    scene = observe_people(surgeons(TWO_PEOPLE, 50))
    swapped_views = (3, 7)
    for t in range(0, 40):  # from the first frame: the track's side must come from the other views
        for c in swapped_views:
            labels = scene.labels[t][c]
            sides = tuple(SIDES[1 - label % 2] if label // 2 == 0 else SIDES[label % 2] for label in labels)
            scene.edit_view(t, c, sides=sides)
    results = associate_recording(scene.rig, scene.frames)
    result = score(scene, results)
    assert result.wrong == 0 and result.switches == 0 and result.recall == 1.0
    assert_people_right(result, results)
    # The swapped views' keypoints went to the right tracks.
    owner = {next(iter(hands)): track for track, hands in result.carried.items()}
    for t in range(2, 40):
        for hand in results[t]:
            truth = next(iter(result.carried[hand.track]))
            for c in swapped_views:
                assert hand.assignment[c] == scene.hand(t, c, truth), (t, c, truth)
    assert set(owner) == {0, 1, 2, 3}


def test_duplicates_and_a_bystander_start_no_lasting_track():
    scene = observe_people(surgeons(TWO_PEOPLE, 40))
    rng = np.random.default_rng(0)
    stray = surgeons((Person(9, 0.0, (0.0, 0.45)),), 40)[:, 0, 1]  # a hand across the room [T, 21, 3]
    for t in range(40):
        # A duplicate detection of person 0's right hand in view 2, a little off and less sure.
        original = scene.hand(t, 2, 1)
        view = scene.frames[t].views[2]
        scene.edit_view(t, 2, view.keypoints[original] + rng.normal(0, 2.0, (21, 2)), 0.8 * view.confidence[original], "right", DUPLICATE)
        # A bystander's hand that only view 5 sees.
        bystander = scene.rig[5].project(stray[t])
        scene.edit_view(t, 5, bystander, np.full(21, 0.9), "left", BYSTANDER)
    # A one-frame phantom: that hand seen by two views, once.
    for c in (0, 1):
        scene.edit_view(20, c, scene.rig[c].project(stray[20]), np.full(21, 0.9), "left", BYSTANDER)
    associator = HandAssociator(scene.rig)
    results = [associator.step(frame) for frame in scene.frames]
    result = score(scene, results)
    assert result.false == 0.0 and result.wrong == 0 and result.switches == 0 and result.recall == 1.0
    assert sorted(result.carried) == [0, 1, 2, 3]
    assert associator.tracks == 4
    # The better of the two detections in view 2 is the one kept.
    for t in range(2, 40):
        kept = [hand.assignment[2] for hand in results[t] if result.carried[hand.track] == {1}]
        assert kept == [scene.hand(t, 2, 1)]


def test_duplicates_in_several_views_at_once_start_no_track():
    # Person 1's left hand detected twice in three views from the first frame: an exact copy in
    # one (a tie), copies 1 px off in two, so that the duplicates could meet across views.
    scene = observe_people(surgeons(TWO_PEOPLE, 30))
    rng = np.random.default_rng(1)
    for t in range(30):
        for c, noise_px in ((2, 0.0), (5, 1.0), (8, 1.0)):
            view = scene.frames[t].views[c]
            original = scene.hand(t, c, 2)
            scene.edit_view(t, c, view.keypoints[original] + rng.normal(0, noise_px, (21, 2)), view.confidence[original], "left", DUPLICATE)
    for backward in (False, True):
        results = associate_recording(scene.rig, scene.frames, backward=backward)
        result = score(scene, results)
        assert result.false == 0.0 and result.switches == 0 and result.recall == 1.0
        assert sorted(result.carried) == [0, 1, 2, 3]
        for t in range(0 if backward else 2, 30):
            (hand,) = [hand for hand in results[t] if result.carried[hand.track] == {2}]
            # Each view gave the hand one of its two detections (both fit it as well as the
            # prediction can tell), and the other started nothing.
            assert all(scene.labels[t][c][hand.assignment[c]] in (2, DUPLICATE) for c in (2, 5, 8)), t
    assert run_streaming(scene)[0].tracks == 4  # (no tentative track of duplicates either)


# Around the two people at the table (their wrists stay within x -0.5..0.43, y -0.28..0.18).
MONITORED = [-0.8, 1.0, -0.6, 0.6, 0.5, 2.0]


def with_a_bystander(frames: int, hand: np.ndarray, views=(1, 2, 3)):
    """Two people at the table, and a bystander's hand [T, 21, 3] that ``views`` see."""
    scene = observe_people(surgeons(TWO_PEOPLE, frames))
    for t in range(frames):
        for c in views:
            scene.edit_view(t, c, scene.rig[c].project(hand[t]), np.full(21, 0.9), "left", BYSTANDER)
    return scene


def run_streaming(scene, config=None):
    associator = HandAssociator(scene.rig, config)
    return associator, [associator.step(frame) for frame in scene.frames]


def test_a_bystander_outside_the_monitored_volume_starts_no_track():
    hand = surgeons((Person(9, 0.0, (1.2, 0.0)),), 30)[:, 0, 1]  # at the table's end, 1.2 m out
    assert hand[:, 0, 0].min() > MONITORED[1]
    scene = with_a_bystander(30, hand)
    associator, results = run_streaming(scene, EstimatorConfig(monitored_volume=MONITORED))
    result = score(scene, results)
    assert result.false == 0.0 and result.wrong == 0 and result.recall == 1.0
    assert sorted(result.carried) == [0, 1, 2, 3] and associator.tracks == 4
    # Inside the volume (or with none) the same hand is a track.
    for config in (EstimatorConfig(monitored_volume=MONITORED[:1] + [1.6] + MONITORED[2:]), None):
        associator, results = run_streaming(scene, config)
        assert associator.tracks == 5 and all(len(hands) == 5 for hands in results[3:])


def test_a_track_that_leaves_the_monitored_volume_ends():
    # A bystander's hand inside the volume, then moving 0.6 m out along the table (2 cm a
    # frame, frames 20 to 50), and staying out.
    T = 90
    hand = surgeons((Person(9, 0.0, (0.6, 0.0)),), T)[:, 0, 1]
    hand[:, :, 0] += 0.6 * np.clip((np.arange(T) - 20) / 30, 0.0, 1.0)[:, None]
    out = np.flatnonzero(hand[:, 0, 0] > MONITORED[1])
    assert hand[:20, 0, 0].max() < MONITORED[1] and out.size and np.all(np.diff(out) == 1) and out[-1] == T - 1
    scene = with_a_bystander(T, hand, views=(1, 2, 3, 7))
    associator, results = run_streaming(scene, EstimatorConfig(monitored_volume=MONITORED))
    reported = [len(hands) for hands in results]
    # Tracked while inside and for max_gap_s (0.5 s, 15 frames) after its wrist left; then gone.
    assert reported[2 : out[0] + 15] == [5] * (out[0] + 13)
    assert reported[out[0] + 16 :] == [4] * (T - out[0] - 16) and associator.tracks == 4
    # Without a volume it is tracked throughout.
    associator, results = run_streaming(scene)
    assert [len(hands) for hands in results[3:]] == [5] * (T - 3)


def test_streaming_reports_a_hand_once_confirmed_and_batch_from_its_first_frame():
    scene = observe_people(surgeons(TWO_PEOPLE, 10))
    streamed = associate_recording(scene.rig, scene.frames, backward=False)
    assert [len(hands) for hands in streamed] == [0, 0] + [4] * 8
    batch = associate_recording(scene.rig, scene.frames)
    assert [len(hands) for hands in batch] == [4] * 10
    assert score(scene, batch, settle_frames=1).recall == 1.0


def hand(track, person, side, view_index):
    return AssociatedHand(track, person, side, np.full(3, view_index), np.zeros((21, 3)))


def test_a_backward_pass_stitches_fragments_of_one_hand():
    # Forward: the left hand lost in frames 4-5 and found again as track 5 of person 3; the
    # backward pass followed it throughout as its track 7.
    forward = [[hand(1, 0, "right", 1)] + ([hand(0, 0, "left", 0)] if t < 4 else [hand(5, 3, "left", 0)] if t > 5 else []) for t in range(10)]
    backward = [[hand(7, 2, "left", 0), hand(8, 2, "right", 1)] for t in range(10)]
    stitched = stitch_fragments(forward, backward)
    assert [sorted((h.track, h.person, h.side) for h in hands) for hands in stitched] == [[(0, 0, "left"), (1, 0, "right")]] * 10
    # Fragments that overlap in time, or of two sides, are two hands.
    forward[3].append(hand(5, 3, "left", 2))
    assert {h.track for h in stitch_fragments(forward, backward)[8]} == {1, 5}


def test_body_hints_pair_hands_wrist_distance_alone_would_not():
    # Two people side by side, close: one's right hand is nearer the other's left than its own.
    people = (Person(1, 0.0, (-0.16, 0.0)), Person(2, 0.0, (0.16, 0.0)))
    scene = observe_people(surgeons(people, 20, SceneModel(wrist_range=0.01, wrist_speed=0.01)))
    for t, frame in enumerate(scene.frames):
        views = tuple(ViewHands(v.keypoints, v.confidence, v.sides, bodies=scene.labels[t][c] // 2) for c, v in enumerate(frame.views))
        scene.frames[t] = FrameObservations(frame.frame, frame.time, views)
    results = associate_recording(scene.rig, scene.frames)
    assert_people_right(score(scene, results), results)


def test_fixed_slot_detections_become_hand_lists():
    sequence = simulate(5, 4, noise_px=0.0, seed=1)
    frames = [FrameObservations.from_detections(frame) for frame in sequence.detections]
    assert [len(view) for view in frames[0].views] == [2, 2, 2, 2]
    assert frames[0].views[0].sides == ("left", "right")
    results = associate_recording(sequence.rig, frames, EstimatorConfig(track_confirm_frames=1))
    assert [sorted(hand.side for hand in hands) for hands in results] == [["left", "right"]] * 5
    joints = {hand.side: hand.joints for hand in results[0]}
    assert np.allclose(joints["left"], sequence.truth[0, 0], atol=1e-6)
    assert np.allclose(joints["right"], sequence.truth[0, 1], atol=1e-6)


def test_view_hands_are_checked():
    with pytest.raises(ValueError, match="confidence"):
        ViewHands(np.zeros((2, 21, 2)), np.zeros((3, 21)))
    with pytest.raises(ValueError, match="sides"):
        ViewHands(np.zeros((1, 21, 2)), np.zeros((1, 21)), ("up",))
    empty = ViewHands(np.zeros((0, 21, 2)), np.zeros((0, 21)))
    assert len(empty) == 0 and empty.view_tracks.shape == (0,)
    rig = simulate(1, 3).rig
    with pytest.raises(ValueError, match="views"):
        HandAssociator(rig).step(FrameObservations(0, 0.0, (empty,)))
    assert HandAssociator(rig).step(FrameObservations(0, 0.0, (empty,) * 3)) == []


def _webcam_rig():
    """4 webcams (720p, 700 px focal) 1.5 m around the site: the few, coarse views a small
    clinic has, where a 2D hand lies centimetres from its 3D hand's projection."""
    from handgraph.estimators.simulation import SITE, ring_rig

    return ring_rig(4, radius=1.5, height=1.8, target=tuple(SITE), size=(720, 1280), focal_px=700.0)


def test_the_gate_widens_to_the_data_and_keeps_two_people_apart():
    detector = DetectorModel(noise_px=8.0, reference_hand_px=100.0, gross_rate=0.03)
    scene = observe_people(surgeons(TWO_PEOPLE, 90), detector=detector, seed=2, rig=_webcam_rig(), occlude=True)
    config = EstimatorConfig()
    associator = HandAssociator(scene.rig, config)
    results = [associator.step(frame) for frame in scene.frames]
    result = score(scene, results)
    # Measured with the gate held at 5 cm: 11 tracks for the 4 hands, recall 0.95, 7 switches.
    assert associator.gate_m > 2 * config.association_gate_m
    assert len(tracks_of(results)) <= 6 and result.recall >= 0.97 and result.switches <= 2 and result.false == 0.0


def test_the_gate_holds_its_configured_value_where_the_detections_are_precise():
    scene = observe_people(surgeons(TWO_PEOPLE, 40))  # 12 cameras, noise-free detector
    associator = HandAssociator(scene.rig)
    for frame in scene.frames:
        associator.step(frame)
    assert associator.gate_m == EstimatorConfig().association_gate_m
