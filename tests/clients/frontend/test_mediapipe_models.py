"""The offline default models (MediaPipe pose and hands on onnxruntime) on real photos.

Photos, both shipped by registry packages and read without installing anything:
- ``bus.jpg`` from the ultralytics wheel (ultralytics/assets/bus.jpg, AGPL-3.0 like the rest of
  that wheel; a street photo by Ultralytics): a man standing by a bus with both hands visible.
  The wheel is fetched with ``pip download --no-deps`` of a pinned version and only the image is
  kept (sha256-checked) beside the model cache.
- ``grace_hopper.jpg`` from matplotlib's sample data (a US Navy portrait, public domain).

The plausibility checks are the issue's: the hand is found, all 21 keypoints lie inside the hand
box, and the fingertips lie farther from the wrist than their MCP joints (both hands in the photo
are open). Sides are the subject's own.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.frontend import mediapipe_models as mm
from handgraph.clients.frontend import sample_clip
from handgraph.clients.frontend.people import seed_box
from handgraph.clients.frontend.stages import HandBox, HandJoints, PersonBox

GRACE_HOPPER = Path(__import__("matplotlib").get_data_path()) / "sample_data" / "grace_hopper.jpg"

TIPS = [4, 8, 12, 16, 20]
MCPS = [2, 5, 9, 13, 17]  # thumb MCP, then the fingers' MCP joints


# ---------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def detectors(models):
    return {
        "pose": mm.PoseDetector(models["pose_detection"]),
        "pose_landmarks": mm.PoseLandmarker(models["pose_landmark_full"]),
        "palm": mm.PalmDetector(models["palm_detection_full"]),
        "hand": mm.HandLandmarker(models["hand_landmark_full"]),
    }


@pytest.fixture(scope="module")
def bus_photo(bus_photo_path) -> np.ndarray:
    image = cv2.imread(str(bus_photo_path))
    assert image is not None and image.shape == (1080, 810, 3)
    return image


@pytest.fixture(scope="module")
def man_by_the_bus(bus_photo) -> np.ndarray:
    return np.ascontiguousarray(bus_photo[sample_clip.MAN_BY_THE_BUS])


@pytest.fixture(scope="module")
def grace_hopper() -> np.ndarray:
    image = cv2.imread(str(GRACE_HOPPER))
    assert image is not None, f"matplotlib's sample image {GRACE_HOPPER} is missing"
    return image


# ---------------------------------------------------------------------------------------------
# Plausibility


def _inside(box: HandBox, points: np.ndarray) -> np.ndarray:
    """[N] whether each point lies in the (rotated) box."""
    c, s = math.cos(box.rotation), math.sin(box.rotation)
    offset = points - np.asarray(box.centre)
    u = offset @ np.array([c, s])
    v = offset @ np.array([-s, c])
    return (np.abs(u) <= box.size[0] / 2) & (np.abs(v) <= box.size[1] / 2)


def _assert_plausible_hand(hand, box: HandBox) -> None:
    assert hand.presence is not None and hand.presence > 0.5, f"hand presence {hand.presence}"
    assert np.isfinite(hand.keypoints).all()
    assert _inside(box, hand.keypoints).all(), "every keypoint lies inside the hand box"
    distance = np.linalg.norm(hand.keypoints - hand.keypoints[0], axis=1)
    assert (distance[TIPS] > distance[MCPS]).all(), f"fingertips {distance[TIPS]} vs MCPs {distance[MCPS]} from the wrist"
    assert ((hand.scores > 0) & (hand.scores <= 1)).all()


# ---------------------------------------------------------------------------------------------
# On the photos


def test_palm_detector_finds_both_hands_and_hand_landmarks_are_plausible(detectors, man_by_the_bus):
    palms = detectors["palm"](man_by_the_bus)
    assert len(palms) == 2, [p.score for p in palms]
    assert all(p.score >= 0.5 for p in palms)
    for palm in palms:
        assert _inside(palm.hand_box, palm.keypoints).all(), "the hand box contains the palm points"
        hand = detectors["hand"](man_by_the_bus, palm.hand_box)
        _assert_plausible_hand(hand, hand.box)
    # the two hands: one at chest height, one lower, by his side
    heights = sorted(p.box[1] for p in palms)
    assert heights[1] - heights[0] > 60


def test_pose_landmarks_seed_hand_boxes_with_the_subjects_side(detectors, man_by_the_bus):
    persons = detectors["pose"](man_by_the_bus)
    assert len(persons) >= 1 and persons.scores[0] >= 0.5
    pose = detectors["pose_landmarks"](man_by_the_bus, persons.person(0))
    assert pose.keypoints.shape == (33, 2) and pose.scores.shape == (33,)
    boxes = mm.hand_boxes_from_pose(pose)
    assert set(boxes) == {"left", "right"}
    # His left hand rests on his chest, in the open: the hand model sees it from the pose's box
    # and names the same side (after undoing MediaPipe's selfie convention).
    left = detectors["hand"](man_by_the_bus, boxes["left"])
    _assert_plausible_hand(left, boxes["left"])
    assert left.side == "left" and left.side_score > 0.8
    wrist = pose.keypoints[mm.MEDIAPIPE_POSE_HAND_JOINTS["left"].indices[0]]
    assert np.linalg.norm(left.keypoints[0] - wrist) < 0.25 * boxes["left"].size[0], "hand and body agree on the wrist"
    # he faces the camera, so his left shoulder (11) is on the image's right of his right one (12)
    assert pose.keypoints[11, 0] > pose.keypoints[12, 0]


def test_hand_from_the_pose_box_and_from_the_palm_box_agree(detectors, man_by_the_bus):
    pose = detectors["pose_landmarks"](man_by_the_bus, detectors["pose"](man_by_the_bus).person(0))
    from_pose = detectors["hand"](man_by_the_bus, mm.hand_boxes_from_pose(pose)["left"])
    palms = detectors["palm"](man_by_the_bus)
    from_palm = min(
        (detectors["hand"](man_by_the_bus, p.hand_box) for p in palms),
        key=lambda h: np.linalg.norm(h.keypoints[0] - from_pose.keypoints[0]),
    )
    assert from_palm.side == "left"
    spread = np.median(np.linalg.norm(from_pose.keypoints - from_palm.keypoints, axis=1))
    assert spread < 0.05 * from_palm.box.size[0], f"median joint distance {spread:.1f} px"


def test_batched_hands_equal_single_hands(detectors, man_by_the_bus):
    boxes = [p.hand_box for p in detectors["palm"](man_by_the_bus)]
    assert len(boxes) == 2, "both palms are found, so there is a batch to compare"
    together = detectors["hand"].estimate_many(man_by_the_bus, boxes)
    for box, batched in zip(boxes, together):
        single = detectors["hand"](man_by_the_bus, box)
        np.testing.assert_allclose(batched.keypoints, single.keypoints, atol=1e-3)
        assert batched.side == single.side


def test_the_next_frames_hand_box_from_landmarks_covers_the_hand(detectors, man_by_the_bus):
    palm = detectors["palm"](man_by_the_bus)[0]
    hand = detectors["hand"](man_by_the_bus, palm.hand_box)
    tracked = mm.hand_box_from_landmarks(hand.keypoints, hand.side)
    assert _inside(tracked, hand.keypoints).all()
    assert abs(tracked.size[0] - palm.hand_box.size[0]) < 0.5 * palm.hand_box.size[0]
    again = detectors["hand"](man_by_the_bus, tracked)
    _assert_plausible_hand(again, tracked)


def test_pose_on_a_full_photo_and_a_portrait(detectors, bus_photo, grace_hopper):
    people = detectors["pose"](bus_photo)
    assert len(people) >= 1 and people.scores[0] >= 0.5
    persons = detectors["pose"](grace_hopper)
    assert len(persons) == 1
    pose = detectors["pose_landmarks"](grace_hopper, persons.person(0))
    nose, left_eye, right_eye = pose.keypoints[0], pose.keypoints[2], pose.keypoints[5]
    height, width = grace_hopper.shape[:2]
    assert 0.3 * width < nose[0] < 0.7 * width and 0.3 * height < nose[1] < 0.6 * height
    assert pose.scores[0] > 0.9
    # subject's left eye is on the image's right for a person facing the camera
    assert left_eye[0] > nose[0] > right_eye[0]
    # a portrait: wrists far below the frame or not visible, so no confident hand box
    assert all(pose.scores[i] < 0.5 for i in (15, 16))


def test_a_person_box_without_alignment_points_still_gets_a_pose(detectors, man_by_the_bus):
    persons = detectors["pose"](man_by_the_bus)
    with_points = detectors["pose_landmarks"](man_by_the_bus, persons.person(0))
    box_only = detectors["pose_landmarks"](man_by_the_bus, PersonBox(np.array([40.0, 0.0, 360.0, 600.0]), 1.0))
    assert np.nanmedian(np.linalg.norm(with_points.keypoints - box_only.keypoints, axis=1)) < 15


def test_nothing_is_found_in_a_blank_image(detectors):
    blank = np.full((480, 640, 3), 128, dtype=np.uint8)
    assert detectors["palm"](blank) == []
    assert len(detectors["pose"](blank)) == 0
    hand = detectors["hand"](blank, HandBox((320, 240), (200, 200)))
    assert hand.presence < 0.5 and np.isnan(hand.keypoints).all() and (hand.scores == 0).all()


def test_bad_images_get_clear_errors(detectors):
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        detectors["palm"](np.zeros((10, 10), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        detectors["hand"](np.zeros((10, 10, 3), dtype=np.float32), HandBox((5, 5), (4, 4)))


# ---------------------------------------------------------------------------------------------
# MediaPipe's geometry, without models


def test_ssd_anchors_match_the_models_outputs():
    assert mm.ssd_anchor_centres(224, mm.PoseDetector.strides).shape == (2254, 2)
    assert mm.ssd_anchor_centres(192, mm.PalmDetector.strides).shape == (2016, 2)
    anchors = mm.ssd_anchor_centres(192, (8, 16, 16, 16))
    np.testing.assert_allclose(anchors[:2], [[0.5 / 24, 0.5 / 24]] * 2)  # 2 per cell on the first layer
    np.testing.assert_allclose(anchors[1152 : 1152 + 6], [[0.5 / 12, 0.5 / 12]] * 6)  # 6 where 3 layers share stride 16


def test_weighted_nms_averages_overlapping_detections_by_score():
    boxes = np.array([[0.0, 0.0, 1.0, 1.0], [0.1, 0.0, 1.1, 1.0], [5.0, 5.0, 6.0, 6.0]])
    points = np.array([[[0.5, 0.5]], [[0.7, 0.5]], [[5.5, 5.5]]])
    kept = mm._weighted_nms(boxes, points, np.array([0.9, 0.3, 0.6]), threshold=0.3)
    assert len(kept) == 2
    box, keypoints, score = kept[0]
    assert score == 0.9
    np.testing.assert_allclose(box, [0.025, 0.0, 1.025, 1.0])
    np.testing.assert_allclose(keypoints, [[0.55, 0.5]])
    np.testing.assert_allclose(kept[1][0], boxes[2])


def test_weighted_nms_keeps_an_empty_box_as_its_own_detection():
    """A decoded box of zero width overlaps nothing, itself included (IoU 0), and must still
    leave the queue as its own detection: it once made the loop run for ever, which the alarm
    turns into a failure."""
    boxes = np.array([[0.5, 0.5, 0.5, 0.6], [0.0, 0.0, 1.0, 1.0]])
    points = np.array([[[0.5, 0.55]], [[0.5, 0.5]]])

    def endless(signum, frame):
        raise TimeoutError("_weighted_nms did not return")

    previous = signal.signal(signal.SIGALRM, endless)
    signal.alarm(5)
    try:
        kept = mm._weighted_nms(boxes, points, np.array([0.9, 0.6]), threshold=0.3)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert [score for _, _, score in kept] == [0.9, 0.6]
    np.testing.assert_allclose(kept[0][0], boxes[0])


def _synthetic_hand(wrist=(100.0, 200.0), angle=0.0, scale=10.0) -> np.ndarray:
    """21 joints of an open hand pointing up (angle 0) from the wrist, rotated clockwise by angle."""
    local = [(0, 0)]
    for finger, x in enumerate((-3.0, -1.5, 0.0, 1.5, 3.0)):
        spread = 1.0 if finger else 1.5
        local += [(x * spread, -3.0 - 2.0 * k) for k in range(4)]
    local = np.array(local) * scale
    c, s = math.cos(angle), math.sin(angle)
    rotated = local @ np.array([[c, s], [-s, c]])
    return rotated + np.asarray(wrist)


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.0, math.pi])
def test_hand_box_from_landmarks_turns_the_hand_upright(angle):
    keypoints = _synthetic_hand(angle=angle)
    box = mm.hand_box_from_landmarks(keypoints, "left")
    assert box.side == "left"
    assert math.isclose(math.remainder(box.rotation - angle, 2 * math.pi), 0.0, abs_tol=1e-6)
    assert _inside(box, keypoints).all()
    assert math.isclose(box.size[0], box.size[1])


def test_hand_box_from_pose_points_from_wrist_to_fingers():
    # a hand hanging down: wrist above, index and pinky below it
    box = mm.hand_box_from_pose(np.array([100.0, 100.0]), np.array([110.0, 130.0]), np.array([95.0, 132.0]), "right")
    assert math.isclose(abs(box.rotation), math.pi, abs_tol=0.35)
    middle = (2 * np.array([95.0, 132.0]) + np.array([110.0, 130.0])) / 3
    expected = 2.7 * 2 * np.linalg.norm(middle - [100.0, 100.0])
    assert math.isclose(box.size[0], expected, rel_tol=1e-9)
    assert box.centre[1] > middle[1], "shifted towards the fingertips"


def test_rotated_rect_maps_its_corners():
    rect = mm.RotatedRect((50.0, 40.0), (20.0, 10.0), math.pi / 2)
    np.testing.assert_allclose(rect.to_image(np.array([0.5, 0.5])), [50.0, 40.0])
    np.testing.assert_allclose(rect.to_image(np.array([1.0, 0.5])), [50.0, 50.0], atol=1e-9)  # +x axis turned to +y


def test_the_fallback_seed_box_turns_a_sideways_hand_upright_and_keeps_it(detectors, man_by_the_bus):
    """The photo turned 90 degrees counter-clockwise: his right hand, hanging by his side, now
    points right. A whole-body model's joints of that hand without the thumb (palm incomplete)
    give the fallback box; turned upright from the wrist to the middle knuckle, the hand model
    finds the hand in it, where the axis-aligned box of the same size loses it."""
    height, width = man_by_the_bus.shape[:2]
    lower = max(detectors["palm"](man_by_the_bus), key=lambda p: p.box[1])  # his right hand, by his side
    hand = detectors["hand"](man_by_the_bus, lower.hand_box)
    assert hand.side == "right" and hand.presence > 0.5
    turned = np.ascontiguousarray(cv2.rotate(man_by_the_bus, cv2.ROTATE_90_COUNTERCLOCKWISE))
    truth = np.stack([hand.keypoints[:, 1], width - 1 - hand.keypoints[:, 0]], axis=1)  # (x, y) -> (y, W - 1 - x)
    scores = np.full(21, 0.9)
    scores[[1, 2, 3]] = 0.0  # the thumb's CMC, MCP and IP not placed: the palm is incomplete
    box = seed_box(truth, scores, HandJoints("right", tuple(range(21)), full_hand=True))
    assert abs(abs(box.rotation) - math.pi / 2) < 0.5, f"turned a quarter: {box.rotation:.2f} rad"
    kept = detectors["hand"](turned, box)
    assert kept.presence > 0.5 and np.median(np.linalg.norm(kept.keypoints - truth, axis=1)) < 5.0
    axis_aligned = detectors["hand"](turned, HandBox(box.centre, box.size, 0.0, "right"))
    assert axis_aligned.presence < 0.5, f"the sideways hand in an axis-aligned crop: presence {axis_aligned.presence:.2f}"
    assert turned.shape[:2] == (width, height)
