"""Every person in a view, and each person's hands: the front end's several-people pass.

Per frame and view (:func:`find_people`, :func:`estimate_all_poses`, :func:`find_palms`,
:func:`hands_of_view`):

1. **People**: the person detector on the whole image. MediaPipe's pose_detection is trained
   to find one prominent person and misses the others beside them (in bus.jpg it finds one of
   four), so it runs in rounds, each person found painted over (its face box, where the
   detector looks) before the next, up to ``max_people`` rounds, and once more on overlapping
   square tiles (side 0.6 x the image's shorter side, overlapping by a quarter or more) for people too small
   in the whole image; all images of a round, and all tiles, as one batch. One person found
   twice is one when the hip centres lie within a quarter of the body's radius (the most
   confident kept). The YOLO, YOLOX and RTMDet adapters find several people on the whole image
   already (their NMS merges duplicates). Up to 2 x ``max_people`` candidates go on.
2. **Bodies**: the pose model on every candidate (MediaPipe's: all of a frame's views as one
   batch); those it confirms (any joint placed) are the people, at most ``max_people``, the
   detector's most confident first; two poses whose joints lie within a tenth of the body's
   size of each other are one person found twice, kept once.
3. **Hands**: each body's seed box per side (:func:`seed_box`), then the hand model there as
   the landmark tracker starts a track (:class:`~.tracking.LandmarkTracker`: the hand model on
   the seed, or on a palm found near it, then on the box its own keypoints give). A hand found
   keeps the body's side (the body model is the anchor, as for one person) and the person's
   index in that view and frame as its ``body`` label.
4. **Hands carried over**: a hand of the previous frame that no body claims now (the body
   model missed the person, or the hand) is looked for where its keypoints say it is, as the
   landmark tracker follows a hand; it keeps its side, with no ``body`` (-1), for at most
   ``max_carry`` frames (10) since a body (or a palm, 5) last found it.
5. **Hands without a body**: with MediaPipe's palm detector (the front end's ``palm``), palms
   anywhere in the view, on the whole image and the same tiles (every ``PALM_EVERY`` = 5th
   frame, the caller's choice: a hand found is carried over in between), whose hand model
   finds a hand that none of the above holds: an arm reaching into the view from a person out
   of it, a person the pose detector cannot see (no face). Their side is the hand model's
   handedness; ``body`` -1. A carried hand a palm lies on counts as found again.
6. **Duplicates**: two hands that are one (median joint distance under a quarter of the hand's
   size, :data:`~.sides.SAME_HAND_FRACTION`) -- one body's left and right seeds on one hand,
   two detections of one person, a hand carried over and found again by its body -- keep one:
   a body's hand first (the one whose body wrist is nearest the hand's wrist), then a palm's,
   then a carried one, the surer first among equals. At most 2 x ``max_people`` hands, in
   that order.
7. **Bodies claim hands**: a hand left without a body (carried, or a palm's) goes to a body
   that has no hand of some side in this frame and whose wrist on that side lies within a
   hand's size of the hand's wrist (the body model's wrist is rough where the seed box gave
   no hand), nearest first; it takes that side and body.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .mediapipe_models import (
    HAND_ROI_JOINTS,
    PalmDetector,
    PoseDetector,
    PoseLandmarker,
    hand_box_from_landmarks,
    hand_box_from_pose,
    rotated_bounds,
    upright_rotation,
)
from .sides import SAME_HAND_FRACTION
from .stages import BodyPose, HandBox, HandJoints, HandKeypointModel, PersonBoxes, PersonDetector, PoseEstimator
from .tracking import LandmarkTracker, hand_found
from .view_tracks import hand_distance

__all__ = [
    "MAX_CARRY",
    "PALM_EVERY",
    "FoundHand",
    "estimate_all_poses",
    "find_palms",
    "find_people",
    "hands_of_view",
    "same_body",
    "seed_box",
    "tiles",
]

TILE_FRACTION = 0.6  # a tile's side over the image's shorter side
TILE_OVERLAP = 0.25  # neighbouring tiles share at least this fraction of a side
SAME_PERSON_FRACTION = 0.25  # hip centres of one person found twice lie within this x its radius
SAME_BODY_FRACTION = 0.1  # joints of one person's two poses lie within this x the body's size
MAX_CARRY = 10  # frames a hand no body claims is still followed
PALM_EVERY = 5  # frames between two searches for palms (hands found are carried in between)
WRIST_CLAIM = 1.0  # hand sizes between a body's wrist and a hand's that let the body claim it
SEED_MIN_SCORE = 0.1  # body joints under this do not place a seed box
MIDDLE_KNUCKLE = 9  # the middle finger's MCP: wrist -> it points up in an upright hand crop
MASK_VALUE = 128  # grey: what a found person's face is painted over with before the next round


# ---------------------------------------------------------------------------------------------
# People


def tiles(shape: Sequence[int], fraction: float = TILE_FRACTION, overlap: float = TILE_OVERLAP) -> list[tuple[int, int, int, int]]:
    """[x0, y0, x1, y1] square tiles covering an image of ``shape`` (H, W, ...), each of side
    ``fraction`` x the shorter side, overlapping by at least ``overlap`` of it (a face cut by
    one tile's edge is whole in the next)."""
    height, width = int(shape[0]), int(shape[1])
    side = max(1, round(fraction * min(height, width)))
    found = []

    def starts(length: int) -> np.ndarray:
        steps = max(1, math.ceil((length - side) / ((1 - overlap) * side)))
        return np.linspace(0, length - side, steps + 1).round().astype(int)

    for y0 in starts(height):
        for x0 in starts(width):
            found.append((int(x0), int(y0), int(x0) + side, int(y0) + side))
    return found


def _in_image(found: PersonBoxes, x0: int, y0: int) -> PersonBoxes:
    """A tile's people in the whole image's pixels."""
    shift = np.array([x0, y0], dtype=np.float64)
    keypoints = None if found.keypoints is None else found.keypoints + shift
    return PersonBoxes(found.boxes + np.tile(shift, 2), found.scores, keypoints)


def _concatenate(parts: Sequence[PersonBoxes]) -> PersonBoxes:
    keypoints = None if any(p.keypoints is None for p in parts) else np.concatenate([p.keypoints for p in parts])
    return PersonBoxes(np.concatenate([p.boxes for p in parts]), np.concatenate([p.scores for p in parts]), keypoints)


def _select(found: PersonBoxes, index: np.ndarray) -> PersonBoxes:
    keypoints = None if found.keypoints is None else found.keypoints[index]
    return PersonBoxes(found.boxes[index], found.scores[index], keypoints)


def _masked_rounds(detector: PoseDetector, images: Sequence[np.ndarray], rounds: int) -> list[list]:
    """Each image's people found one after the other: a round's people are painted over (their
    face boxes, where pose_detection looks) and the detector runs again, all images as one batch."""
    work = [image.copy() for image in images]
    found: list[list] = [[] for _ in images]
    active = list(range(len(images)))
    for _ in range(rounds):
        results = detector.detect_many([work[i] for i in active])
        active_next = []
        for i, detections in zip(active, results):
            for detection in detections:
                x1, y1, x2, y2 = (int(round(v)) for v in detection.face_box)
                work[i][max(0, y1) : max(0, y2), max(0, x1) : max(0, x2)] = MASK_VALUE
            if detections:
                found[i].extend(detections)
                active_next.append(i)
        active = active_next
        if not active:
            break
    return found


def find_people(detector: PersonDetector, images: Sequence[np.ndarray], max_people: int) -> list[PersonBoxes]:
    """Each image's people (module docstring, 1), most confident first, duplicates merged: up to
    2 x ``max_people`` candidates, for the pose model to confirm."""
    if not isinstance(detector, PoseDetector):  # their own NMS has merged duplicates
        return [_select(people, np.arange(min(len(people), 2 * max_people))) for people in (detector(image) for image in images)]
    crops, origins = [], []
    for i, image in enumerate(images):
        for x0, y0, x1, y1 in tiles(image.shape):
            crops.append(np.ascontiguousarray(image[y0:y1, x0:x1]))
            origins.append((i, x0, y0))
    per_image = [[detector.person_boxes(whole)] for whole in _masked_rounds(detector, images, max_people)]
    for (i, x0, y0), detections in zip(origins, detector.detect_many(crops) if crops else []):
        per_image[i].append(_in_image(detector.person_boxes(detections), x0, y0))
    found = [_concatenate(parts) for parts in per_image]
    return [_select(people, _distinct(people, 2 * max_people)) for people in found]


def _distinct(people: PersonBoxes, most: int) -> np.ndarray:
    """Indices of pose_detection's people kept, most confident first: two are one when their
    hip centres lie within a quarter of the body's radius (their body boxes, the bounds of a
    circle around the whole body, overlap for people side by side)."""
    hips = people.keypoints[:, 0]
    radius = np.linalg.norm(people.keypoints[:, 1] - hips, axis=1)
    kept: list[int] = []
    for i in np.argsort(-people.scores, kind="stable"):
        if len(kept) == most:
            break
        near = np.linalg.norm(hips[kept] - hips[i], axis=1) < SAME_PERSON_FRACTION * np.fmax(radius[kept], radius[i])
        if not near.any():
            kept.append(int(i))
    return np.asarray(kept, dtype=np.int64)


def estimate_all_poses(
    model: PoseEstimator, images: Sequence[np.ndarray], people: Sequence[PersonBoxes], max_people: int
) -> list[list[BodyPose]]:
    """Per image, the poses of its people that the pose model confirms (a pose with any joint
    placed), at most ``max_people``, the detector's most confident first; one person found
    twice is kept once (:func:`same_body`). MediaPipe's pose model runs all of them as one batch."""
    chosen = [(i, people[i].person(k)) for i in range(len(images)) for k in range(len(people[i]))]
    if isinstance(model, PoseLandmarker):
        results = model.landmarks([(images[i], model.roi_for(person)) for i, person in chosen])
        estimated = [model.to_body_pose(landmarks, person.box) for (_, person), landmarks in zip(chosen, results)]
    else:
        estimated = [model(images[i], person) for i, person in chosen]
    poses: list[list[BodyPose]] = [[] for _ in images]
    for (i, _), pose in zip(chosen, estimated):
        if len(poses[i]) < max_people and np.isfinite(pose.keypoints).all(axis=1).any() and not any(same_body(pose, p) for p in poses[i]):
            poses[i].append(pose)
    return poses


def same_body(a: BodyPose, b: BodyPose, fraction: float = SAME_BODY_FRACTION) -> bool:
    """Whether two poses are one person found twice: the median distance between their joints
    (those both place) is under ``fraction`` of the larger body's size (its joints' extent)."""
    both = np.isfinite(a.keypoints).all(axis=1) & np.isfinite(b.keypoints).all(axis=1)
    if not both.any():
        return False
    distance = float(np.median(np.linalg.norm(a.keypoints[both] - b.keypoints[both], axis=1)))
    size = max(float(np.max(np.ptp(pose.keypoints[both], axis=0))) for pose in (a, b))
    return distance < fraction * size


# ---------------------------------------------------------------------------------------------
# Hands


def seed_box(points: np.ndarray, scores: np.ndarray, joints: HandJoints) -> HandBox | None:
    """The hand box the body model's joints of one hand give (None if they are too unsure).

    Whole-body models (21 hand joints): MediaPipe's hand ROI from the palm joints; where the
    palm is incomplete, a square on the placed joints' bounds x 1.5, turned upright from the
    wrist to the middle knuckle (joint 9) when both are placed, as MediaPipe's crops are (the
    hand model is trained on upright hands: a sideways one in an axis-aligned crop is lost).
    Body-only models (wrist, pinky, index, thumb): MediaPipe's holistic ROI from wrist, pinky
    and index.
    """
    ok = np.isfinite(points).all(axis=1) & (scores >= SEED_MIN_SCORE)
    if joints.full_hand:
        if ok.sum() < 5:
            return None
        if ok[list(HAND_ROI_JOINTS)].all():
            return hand_box_from_landmarks(points, joints.side)
        wrist, knuckle = points[0], points[MIDDLE_KNUCKLE]
        upright = ok[0] and ok[MIDDLE_KNUCKLE] and not np.array_equal(wrist, knuckle)
        rotation = upright_rotation(wrist, knuckle) if upright else 0.0
        centre, extent = rotated_bounds(points[ok], rotation)
        side = 1.5 * max(float(np.max(extent)), 8.0)
        return HandBox(tuple(centre), (side, side), rotation, joints.side)
    if len(points) >= 3 and ok[:3].all():
        wrist, pinky, index = points[0], points[1], points[2]
        if np.hypot(*((2 * index + pinky) / 3 - wrist)) > 1.0:
            return hand_box_from_pose(wrist, pinky, index, joints.side)
    return None


@dataclass(frozen=True, eq=False)
class FoundHand:
    """One hand in one view and frame.

    keypoints: [21, 2] image pixels; scores: [21]. side: the subject's side (the body's, or the
    hand's earlier one where carried over). body: the person's index in this view and frame, -1
    for a hand no body claims. wrist_offset: its wrist's distance to the body model's wrist, in
    hand sizes (inf without a body). carried: frames since a body or a palm last found it (0: now).
    """

    keypoints: np.ndarray
    scores: np.ndarray
    side: str
    body: int
    wrist_offset: float
    carried: int = 0


def _hand_in(model: HandKeypointModel, palm, image: np.ndarray, box: HandBox):
    """The hand the landmark tracker starts from in ``box`` (None: no hand there)."""
    tracker = LandmarkTracker(model, palm)
    tracker.init(image, box)
    return tracker.last if tracker.last is not None and hand_found(tracker.last) else None


def _size(keypoints: np.ndarray) -> float:
    """A hand's size in pixels: its joints' largest extent. keypoints: [21, 2]."""
    extent = np.nanmax(keypoints, axis=0) - np.nanmin(keypoints, axis=0)
    return float(np.max(extent))


def _bodies_hands(model: HandKeypointModel, palm, image: np.ndarray, poses: Sequence[BodyPose], hand_joints) -> list[FoundHand]:
    """Each body's hands, from its seed boxes (module docstring, 3)."""
    found = []
    for body, pose in enumerate(poses):
        for side, joints in hand_joints.items():
            points, joint_scores = joints.take(pose)
            box = seed_box(points, joint_scores, joints)
            hand = _hand_in(model, palm, image, box) if box is not None else None
            if hand is None:
                continue
            offset = np.linalg.norm(hand.keypoints[0] - points[0]) / max(_size(hand.keypoints), 1.0)
            found.append(FoundHand(hand.keypoints, hand.scores, side, body, float(np.nan_to_num(offset, nan=np.inf))))
    return found


def _carried_over(model: HandKeypointModel, image: np.ndarray, previous: Sequence[FoundHand], claimed: Sequence[FoundHand], max_carry: int):
    """The previous frame's hands that no body claims now, looked for where they were."""
    if not previous:
        return []
    if claimed:
        near = hand_distance(np.stack([h.keypoints for h in previous]), np.stack([h.keypoints for h in claimed])).min(axis=1)
    else:
        near = np.full(len(previous), np.inf)
    found = []
    for hand, distance in zip(previous, near):
        if hand.carried >= max_carry or distance < SAME_HAND_FRACTION:
            continue
        again = _hand_in(model, None, image, hand_box_from_landmarks(hand.keypoints, hand.side))
        if again is not None:
            found.append(FoundHand(again.keypoints, again.scores, hand.side, -1, math.inf, hand.carried + 1))
    return found


def find_palms(palm_detector: PalmDetector, images: Sequence[np.ndarray]) -> list[list[HandBox]]:
    """Each image's palms as hand boxes, from the whole image and its tiles (:func:`tiles`: a
    hand far from the camera is a few pixels at the detector's 192 px), all as one batch; the
    whole image's first, each image's most confident first."""
    crops, origins = [], []
    for i, image in enumerate(images):
        for x0, y0, x1, y1 in [(0, 0, image.shape[1], image.shape[0]), *tiles(image.shape)]:
            crops.append(np.ascontiguousarray(image[y0:y1, x0:x1]))
            origins.append((i, x0, y0))
    boxes: list[list[HandBox]] = [[] for _ in images]
    for (i, x0, y0), palms in zip(origins, palm_detector.detect_many(crops)):
        for palm in palms:
            box = palm.hand_box
            boxes[i].append(HandBox((box.centre[0] + x0, box.centre[1] + y0), box.size, box.rotation))
    return boxes


def _inside_any(point: Sequence[float], hands: Sequence[FoundHand]) -> bool:
    """Whether ``point`` lies within the joints' bounds of one of ``hands``."""
    return any(
        bool(np.all(point >= np.nanmin(hand.keypoints, axis=0)) and np.all(point <= np.nanmax(hand.keypoints, axis=0))) for hand in hands
    )


def _palms_hands(model: HandKeypointModel, image: np.ndarray, palms: Sequence[HandBox], known: Sequence[FoundHand]) -> list[FoundHand]:
    """Hands of the palms that lie on no hand found already: bodies' hands, hands carried over,
    or an earlier palm's (one palm is found in several tiles). The side is the hand model's
    handedness (no body tells it); a hand model without one cannot place them."""
    found: list[FoundHand] = []
    for box in palms:
        if _inside_any(np.asarray(box.centre), [*known, *found]):
            continue
        hand = _hand_in(model, None, image, box)
        if hand is not None and hand.side is not None:
            found.append(FoundHand(hand.keypoints, hand.scores, hand.side, -1, math.inf))
    return found


def _without_duplicates(hands: list[FoundHand], most: int) -> list[FoundHand]:
    """One of each set of hands that are one hand, at most ``most`` (module docstring, 6)."""
    order = sorted(hands, key=lambda h: (h.carried > 0, h.wrist_offset, -float(np.mean(h.scores))))
    kept: list[FoundHand] = []
    for hand in order:
        if len(kept) == most:
            break
        if kept and hand_distance(hand.keypoints[None], np.stack([k.keypoints for k in kept])).min() < SAME_HAND_FRACTION:
            continue
        kept.append(hand)
    return kept


def hands_of_view(
    model: HandKeypointModel,
    palm,
    image: np.ndarray,
    poses: Sequence[BodyPose],
    hand_joints,
    previous: Sequence[FoundHand],
    max_people: int,
    palms: Sequence[HandBox] = (),
    max_carry: int = MAX_CARRY,
) -> list[FoundHand]:
    """The hands of one view and frame (module docstring, 3-7).

    model: the hand keypoint model; palm: MediaPipe's palm detector for hands the seed box
    misses (or None). poses: this view's bodies (:func:`estimate_all_poses`); hand_joints: the
    pose model's :attr:`~.stages.PoseEstimator.hand_joints`. previous: this view's hands of the
    previous frame. palms: this view's palms (:func:`find_palms`), for hands without a body.
    Returns at most 2 x ``max_people`` hands, bodies' hands first.
    """
    claimed = _bodies_hands(model, palm, image, poses, hand_joints)
    carried = _carried_over(model, image, previous, claimed, max_carry)
    # a carried hand that a palm lies on is found again: its count starts anew
    carried = [replace(hand, carried=0) if any(_inside_any(np.asarray(box.centre), [hand]) for box in palms) else hand for hand in carried]
    unclaimed = _palms_hands(model, image, palms, claimed + carried)
    return _claimed_by_wrists(_without_duplicates(claimed + carried + unclaimed, 2 * max_people), poses, hand_joints)


def _claimed_by_wrists(hands: list[FoundHand], poses: Sequence[BodyPose], hand_joints) -> list[FoundHand]:
    """Hands without a body given to a body whose hand of a side is missing, where that body's
    wrist lies within :data:`WRIST_CLAIM` hand sizes of the hand's wrist (nearest first): the
    body model saw the arm, its seed box just did not give the hand."""
    taken = {(hand.body, hand.side) for hand in hands if hand.body >= 0}
    offers = []
    for h, hand in enumerate(hands):
        if hand.body >= 0:
            continue
        size = max(_size(hand.keypoints), 1.0)
        for body, pose in enumerate(poses):
            for side, joints in hand_joints.items():
                wrist, score = pose.keypoints[joints.indices[0]], pose.scores[joints.indices[0]]
                if (body, side) not in taken and np.isfinite(wrist).all() and score >= SEED_MIN_SCORE:
                    offset = float(np.linalg.norm(hand.keypoints[0] - wrist)) / size
                    if offset < WRIST_CLAIM:
                        offers.append((offset, h, body, side))
    hands = list(hands)
    given: set[int] = set()
    for offset, h, body, side in sorted(offers):
        if h not in given and (body, side) not in taken:
            hands[h] = replace(hands[h], side=side, body=body, wrist_offset=offset)
            given.add(h)
            taken.add((body, side))
    return hands
