"""Live tracks' boxes moved on with the hand's motion between the frame sets taken.

Live, the sets a loaded front end gets to are several frames apart, and a moving hand leaves the
box its last keypoints give (the track fails and the palm detector runs). Told each frame's
capture time (LandmarkTracker.predict), a landmark track moves its box on at the crop centre's
velocity over its last two frames. Offline nothing tells it a time, and its boxes are exactly
the last keypoints' (`detect` unchanged).

The clip: the man by the bus sliding steadily, 5 px right and 2 px down a frame, taken every
STRIDE-th frame, so the hand on his chest moves 27 px (a third of its 72 px box) between sets.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from handgraph.clients.frontend import mediapipe_models as mm
from handgraph.clients.frontend.pipeline import build_front_end
from handgraph.clients.frontend.sample_clip import load_photo, write_sample_clip
from handgraph.clients.frontend.stages import HandBox
from handgraph.clients.frontend.tracking import LandmarkTracker
from handgraph.clients.frontend.video import open_videos
from handgraph.clients.live.causal import CausalFrontEnd, warm_up
from handgraph.estimators.io import read_rig

STRIDE = 5  # frames between the sets taken
SETS = 6
VELOCITY = np.array([5.0, 2.0])  # px per frame
FPS = 30.0


def _slide(velocity: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """The sets taken: (capture time s, the photo moved on to that frame at ``velocity`` px a
    frame), every STRIDE-th frame."""
    photo = load_photo()
    shape = (photo.shape[1], photo.shape[0])
    frames = []
    for t in range(0, SETS * STRIDE, STRIDE):
        dx, dy = velocity * t
        frames.append((t / FPS, cv2.warpAffine(photo, np.float32([[1, 0, dx], [0, 1, dy]]), shape, borderMode=cv2.BORDER_REPLICATE)))
    return frames


@pytest.fixture(scope="module")
def sliding(bus_photo_path) -> list[tuple[float, np.ndarray]]:
    return _slide(VELOCITY)


@pytest.fixture(scope="module")
def chest_hand(models, sliding):
    """The two models and the box of the hand on his chest in the first set (the higher palm)."""
    palm = mm.PalmDetector(models["palm_detection_full"])
    hand_model = mm.HandLandmarker(models["hand_landmark_full"])
    box = min((p.hand_box for p in palm(sliding[0][1])), key=lambda b: b.centre[1])
    return palm, hand_model, HandBox(box.centre, box.size, box.rotation, "left")


def _track(chest_hand, sliding, timed: bool) -> tuple[LandmarkTracker, list[np.ndarray]]:
    """A landmark track from the first set over the others (told their capture times where
    ``timed``): the tracker and each later set's wrist minus where the hand's motion puts it."""
    palm, hand_model, box = chest_hand
    tracker = LandmarkTracker(hand_model, palm)
    if timed:
        tracker.predict(sliding[0][0])
    tracker.init(sliding[0][1], box)
    wrist = tracker.last.keypoints[0]
    errors = []
    for k, (time, image) in enumerate(sliding[1:], 1):
        if timed:
            tracker.predict(time)
        assert tracker.update(image) is not None, f"set {k}: the hand is re-detected near its last box at least"
        errors.append(tracker.last.keypoints[0] - wrist - VELOCITY * STRIDE * k)
    return tracker, errors


def test_a_steadily_moving_hand_keeps_its_track_with_prediction_and_loses_it_without(chest_hand, sliding):
    updates = SETS - 1
    without, _ = _track(chest_hand, sliding, timed=False)
    assert without.predictions == 0
    assert without.redetections == updates, "every set's box, from the last keypoints, misses the moved hand"
    predicted, errors = _track(chest_hand, sliding, timed=True)
    # The first gap has no motion to go by (one timed frame): that set re-detects; every later
    # box is moved on, and the hand is found in it.
    assert predicted.predictions == updates - 1
    assert predicted.redetections == 1
    assert np.linalg.norm(errors, axis=1).max() < 4.0, errors


def test_a_hand_that_turns_back_is_re_detected_around_its_unmoved_box(chest_hand, bus_photo_path):
    # 56 px a set (most of the 72 px box): a hand that turns back is 112 px from where its
    # motion said (a box moved by a whole box size would be), too far for the palms near the
    # moved box; it is near the unmoved one. The move is at most half the box (MAX_SHIFT), less
    # than this hand's: each set re-detects, and none loses the track.
    fast = np.array([10.0, 5.0])
    sliding = _slide(fast)
    palm, hand_model, box = chest_hand
    tracker = LandmarkTracker(hand_model, palm)
    order = [0, 1, 2, 3, 2, 1]  # sets taken at steady times while the hand goes on, then back
    tracker.predict(0.0)
    tracker.init(sliding[0][1], box)
    wrist = tracker.last.keypoints[0]
    for k, index in enumerate(order[1:], 1):
        tracker.predict(k * STRIDE / FPS)
        assert tracker.update(sliding[index][1]) is not None, f"set {k}: the track goes on"
        error = tracker.last.keypoints[0] - wrist - fast * STRIDE * index
        assert np.linalg.norm(error) < 4.0, (k, error)
    assert tracker.predictions == len(order) - 2
    assert tracker.redetections == len(order) - 1


def test_untimed_updates_leave_the_box_at_the_last_keypoints_as_offline(chest_hand, sliding):
    palm, hand_model, box = chest_hand
    tracker = LandmarkTracker(hand_model, palm)
    tracker.init(sliding[0][1], box)
    for _, image in sliding[1:]:
        tracker.update(image)
        assert tracker.next_box == mm.hand_box_from_landmarks(tracker.last.keypoints, "left")
    assert tracker.predictions == 0
    # A timed frame after untimed ones has no motion to go by either: the box stays.
    before = tracker.next_box
    tracker.predict(1.0)
    assert tracker.next_box == before and tracker.predictions == 0


def test_a_capture_time_that_is_not_a_number_is_refused(chest_hand):
    palm, hand_model, _ = chest_hand
    with pytest.raises(ValueError, match="capture time must be a finite number"):
        LandmarkTracker(hand_model, palm).predict(float("nan"))


@pytest.fixture(scope="module")
def strided(tmp_path_factory, bus_photo_path):
    """The sample clip's rig and every STRIDE-th frame set with its capture times."""
    written = write_sample_clip(tmp_path_factory.mktemp("sample"), 4 * STRIDE, photo=load_photo())
    with open_videos([str(v) for v in written.videos]) as videos:
        sets = [(images, [t / FPS] * len(images)) for t, (_, images) in enumerate(videos) if t % STRIDE == 0]
    return read_rig(written.rig), sets


def test_the_causal_front_end_predicts_only_where_given_capture_times(models, strided):
    front = build_front_end(threads=1)
    warm_up(front)
    rig, sets = strided
    untimed, off, on = (CausalFrontEnd(front, rig, predict_boxes=p, batch_hands=False) for p in (True, False, True))
    batched = CausalFrontEnd(front, rig, batch_hands=True)
    for images, times in sets:
        keypoints, confidence = untimed.step(images)
        expected, expected_confidence = off.step(images, times)
        assert np.array_equal(keypoints, expected, equal_nan=True) and np.array_equal(confidence, expected_confidence)
        keypoints, confidence = on.step(images, times)
        expected, expected_confidence = batched.step(images, times)  # predicted boxes, tracks advanced together
        assert np.array_equal(keypoints, expected, equal_nan=True) and np.array_equal(confidence, expected_confidence)
    assert untimed.counts == off.counts and off.counts["predictions"] == 0
    assert on.counts == batched.counts and on.counts["predictions"] > 0
    with pytest.raises(ValueError, match="expected 4 capture times"):
        on.step(sets[0][0], [0.0])
