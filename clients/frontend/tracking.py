"""The published tracking logic: keyframes with confident hands, tracks forward and backward.

Per camera and hand (the subject's left or right), the body model scores every frame by the
mean confidence of that hand's joints. :func:`schedule_tracks` then

1. takes the best remaining keyframe (highest score, above 0.3),
2. tracks the hand forward from it, then backward, until the tracker fails, the sequence ends,
   or it reaches a frame an earlier track already covers,
3. removes the frames tracked (they are neither tracked again nor keyframes any more), and
4. starts again from the next best remaining keyframe, until none remain.

The schedule is a pure function of the scores and of a ``follow`` callback that runs one track,
so it is tested without models. The trackers are :class:`~.stages.HandTracker` objects, one per
track and direction:

- :class:`LandmarkTracker`, the offline default: the hand keypoint model itself propagates the
  region (the next frame's box from the current keypoints, as MediaPipe's hand graph does), and
  when the hand is lost the palm detector looks for it again near the last box.
- :class:`VideoObjectHandTracker` wraps any generic box tracker (the
  :class:`~.stages.VideoObjectTracker` protocol): OpenCV's ``cv2.TrackerMIL`` (the only one
  opencv-python-headless 5.x has without model files, :func:`opencv_tracker`), or one a user
  supplies (a learned tracker such as EfficientTAM behind the same two methods). Generic
  trackers rarely say when they lose their target, so the hand model checks every box and
  ends the track when no hand is in it.

Both keep the keypoints they computed on the box they return in ``last`` (a
:class:`~.stages.HandKeypoints`), so the front end need not run the hand model twice. Live, one
frame set's landmark tracks of every camera advance together
(:func:`update_landmark_trackers`): one hand-model call for all their crops, as each track's own
update would give them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass

import cv2
import numpy as np

from .mediapipe_models import hand_box_from_landmarks
from .stages import (
    HandBox,
    HandKeypointModel,
    HandKeypoints,
    HandTracker,
    VideoObjectTracker,
)

__all__ = [
    "KEYFRAME_THRESHOLD",
    "Follow",
    "FollowSteps",
    "LandmarkTracker",
    "Track",
    "VideoObjectHandTracker",
    "hand_found",
    "hands_in",
    "keyframe_order",
    "opencv_tracker",
    "schedule_tracks",
    "update_landmark_trackers",
    "walk_tracks",
]

KEYFRAME_THRESHOLD = 0.3  # the published pipeline's minimum mean hand-joint confidence of a keyframe

# follow(keyframe, step, limit) tracks from ``keyframe`` in direction ``step`` (+1 or -1) over
# keyframe + step, keyframe + 2 step, ... but never reaching ``limit`` (exclusive), and returns
# how many frames it tracked before the tracker failed.
Follow = Callable[[int, int, int], int]
# The same as a generator function, for follows that share frames with others: it yields each
# frame it needs, as (frame index, step), is sent that frame's image, and returns the count.
FollowSteps = Callable[[int, int, int], Generator[tuple[int, int], np.ndarray, int]]


@dataclass(frozen=True)
class Track:
    """One track: started at ``keyframe``, covering frames ``first`` to ``last`` inclusive."""

    keyframe: int
    first: int
    last: int

    @property
    def frames(self) -> range:
        return range(self.first, self.last + 1)

    def __len__(self) -> int:
        return self.last - self.first + 1


def keyframe_order(scores: np.ndarray, threshold: float = KEYFRAME_THRESHOLD) -> np.ndarray:
    """Candidate keyframes, best first: indices of ``scores`` [T] above ``threshold``.

    NaN scores (no body found) are never keyframes; equal scores go earlier frame first.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    candidates = np.flatnonzero(np.nan_to_num(scores, nan=-np.inf) > threshold)
    return candidates[np.argsort(-scores[candidates], kind="stable")]


def schedule_tracks(scores: np.ndarray, follow: Follow, threshold: float = KEYFRAME_THRESHOLD) -> list[Track]:
    """Run the published keyframe-and-track schedule over one camera's hand (see the module doc).

    scores: [T] the body model's mean hand-joint confidence per frame (NaN: no body).
    follow: runs one track (see :data:`Follow`); it is called forward, then backward, from each
    keyframe, with ``limit`` the nearest frame already covered in that direction (or -1 / T).
    Returns the tracks in the order they were run; they never overlap.
    """

    def asks_for_nothing(keyframe: int, step: int, limit: int):
        return follow(keyframe, step, limit)
        yield  # makes this a generator (of no requests), as walk_tracks wants

    walk = walk_tracks(scores, asks_for_nothing, threshold)
    try:
        next(walk)
    except StopIteration as done:
        return done.value
    raise AssertionError("a follow without frame requests asked for one")


def walk_tracks(scores: np.ndarray, follow: FollowSteps, threshold: float = KEYFRAME_THRESHOLD) -> Generator:
    """:func:`schedule_tracks` as a generator, for a ``follow`` that is one too
    (:data:`FollowSteps`): it passes on what ``follow`` yields and is sent, and returns the tracks.
    The pipeline runs both hands' schedules of a camera this way, side by side over one decode
    of its video, deciding which one advances (each one's own order is that of schedule_tracks).
    """
    T = len(np.asarray(scores).reshape(-1))
    covered = np.zeros(T, dtype=bool)
    tracks = []
    for keyframe in keyframe_order(scores, threshold):
        keyframe = int(keyframe)
        if covered[keyframe]:
            continue
        ahead = np.flatnonzero(covered[keyframe + 1 :])
        behind = np.flatnonzero(covered[:keyframe])
        forward_limit = keyframe + 1 + int(ahead[0]) if ahead.size else T
        backward_limit = int(behind[-1]) if behind.size else -1
        forward = _checked((yield from follow(keyframe, +1, forward_limit)), forward_limit - keyframe - 1)
        backward = _checked((yield from follow(keyframe, -1, backward_limit)), keyframe - backward_limit - 1)
        track = Track(keyframe, keyframe - backward, keyframe + forward)
        covered[track.first : track.last + 1] = True
        tracks.append(track)
    return tracks


def _checked(count: int, most: int) -> int:
    count = int(count)
    if not 0 <= count <= most:
        raise ValueError(f"follow() returned {count} frames tracked, expected 0..{most}")
    return count


# ---------------------------------------------------------------------------------------------
# Trackers


MAX_AHEAD = 2.0  # LandmarkTracker.predict: at most twice the motion between the last two frames,
MAX_SHIFT = 0.5  # and at most half the box's size


def hand_found(hand: HandKeypoints, min_presence: float = 0.5, min_score: float = 0.3) -> bool:
    """Whether a hand model found a hand: its presence when it gives one (MediaPipe), else the
    mean joint score (RTMPose), and at least half the joints placed."""
    if np.isfinite(hand.keypoints).all(axis=1).sum() < 11:
        return False
    if hand.presence is not None:
        return hand.presence >= min_presence
    return float(np.mean(hand.scores)) >= min_score


def _shift(box: HandBox, dx: float, dy: float, side: str | None) -> HandBox:
    return HandBox((box.centre[0] + dx, box.centre[1] + dy), box.size, box.rotation, side)


class LandmarkTracker(HandTracker):
    """Hand-landmark region propagation with palm re-detection: the offline default tracker.

    Each update runs ``hand_model`` in the box predicted from the previous frame's keypoints
    (:func:`~.mediapipe_models.hand_box_from_landmarks`: the palm joints' bounds turned upright,
    x 2, as MediaPipe's hand tracking graph does). When the hand is not found there, and a
    ``palm_detector`` is given, the palm detector runs on a window of ``search_scale`` x the
    last box around it (at the window's resolution, not the whole frame's, so small hands in
    4K frames stay visible), and the hand model on the palms found there, nearest first,
    preferring a hand whose handedness agrees with the track's side. No hand: the track ends.

    Live, the frames a track sees can be several frame periods apart (the sets the front end
    gets to), and a moving hand leaves the box its last keypoints give. A caller that knows
    each frame's capture time says so with :meth:`predict` before :meth:`init` and each
    :meth:`update`: from the second timed frame on, the box moves on at the crop centre's
    velocity over the last two frames (constant velocity, the size kept; at most ``MAX_AHEAD``
    times the motion between them, and ``MAX_SHIFT`` of the box's size). Where the hand is not
    in the moved box, re-detection looks around the unmoved one (:attr:`search_box`). Offline nothing
    calls it, so the box is the last keypoints' as before.
    """

    def __init__(
        self,
        hand_model: HandKeypointModel,
        palm_detector=None,
        *,
        min_presence: float = 0.5,
        min_score: float = 0.3,
        search_scale: float = 2.5,
    ) -> None:
        self.hand_model = hand_model
        self.palm_detector = palm_detector
        self.min_presence, self.min_score, self.search_scale = float(min_presence), float(min_score), float(search_scale)
        self.last: HandKeypoints | None = None
        self.redetections = 0
        self.predictions = 0  # updates whose box moved on with the track's motion (predict)
        self._next: HandBox | None = None
        self._kept: HandBox | None = None  # the box the last keypoints give, not moved by predict
        self._side: str | None = None
        self._time: float | None = None  # the coming frame's capture time, s (predict)
        self._seen: list[tuple[float, tuple[float, float]]] = []  # the last two timed frames' (time, next box centre)

    def found(self, hand: HandKeypoints) -> bool:
        """Whether ``hand`` (the hand model's) holds a hand, by this tracker's thresholds."""
        return hand_found(hand, self.min_presence, self.min_score)

    def init(self, image: np.ndarray, box: HandBox) -> None:
        """Starts from the keyframe's box (the body model's, which is coarse: MediaPipe's
        holistic graph refines it with a re-crop model). Here the hand model runs on it, or
        on a palm found near it when it finds no hand there, then once more on the box its
        own keypoints give, which is centred and sized on the hand. Those keypoints give the
        next frame's box; with no hand found, the keyframe's box itself is the next."""
        self._side = box.side
        hand = self.hand_model(image, box)
        if not self.found(hand):
            hand = self._redetect(image, box) or hand
        if self.found(hand):
            refined = self.hand_model(image, hand_box_from_landmarks(hand.keypoints, box.side))
            hand = refined if self.found(refined) else hand
        self.last = hand
        self._next = self._kept = hand_box_from_landmarks(hand.keypoints, box.side) if self.found(hand) else box
        self._remember()

    def predict(self, time: float) -> None:
        """The next :meth:`init` or :meth:`update` runs on a frame captured at ``time`` s: after
        two timed frames, :attr:`next_box` moves on by the velocity of its centre between them
        times the time since the last (class docstring)."""
        time = float(time)
        if not math.isfinite(time):
            raise ValueError(f"capture time must be a finite number of seconds, got {time}")
        if self._next is not None and len(self._seen) == 2:
            (t0, (x0, y0)), (t1, (x1, y1)) = self._seen
            if t1 > t0 and time > t1:
                # Bounded, so that the few pixels a still hand's box moves from one frame to the
                # next (its keypoints settling) are not multiplied by a long gap after a short one,
                # and a wrong guess (a hand that stopped or turned back) keeps most of the hand.
                ahead = min((time - t1) / (t1 - t0), MAX_AHEAD)
                dx, dy = (x1 - x0) * ahead, (y1 - y0) * ahead
                most = MAX_SHIFT * max(self._kept.size) / math.hypot(dx, dy) if dx or dy else 1.0
                self._next = _shift(self._kept, dx * min(1.0, most), dy * min(1.0, most), self._kept.side)
                self.predictions += 1
        self._time = time

    def _remember(self) -> None:
        """Keep the frame just run's time and next box centre for :meth:`predict` (an untimed
        frame forgets the motion: its time is unknown)."""
        if self._time is None:
            self._seen.clear()
            return
        self._seen = [*self._seen[-1:], (self._time, tuple(self._next.centre))]
        self._time = None

    def update(self, image: np.ndarray) -> HandBox | None:
        hand = self.hand_model(image, self.next_box)
        return self.settle(hand if self.found(hand) else self._redetect(image, self.search_box))

    @property
    def next_box(self) -> HandBox:
        """The box the next :meth:`update` runs the hand model in (from the last keypoints)."""
        if self._next is None:
            raise RuntimeError("LandmarkTracker.update() before init()")
        return self._next

    @property
    def search_box(self) -> HandBox:
        """The box re-detection looks around when the hand is not in :attr:`next_box`: the one
        the last keypoints give, unmoved by :meth:`predict` (a hand that stopped or turned back
        is near it, not near the moved one), so a wrong guess costs what no guess would."""
        if self._kept is None:
            raise RuntimeError("LandmarkTracker.update() before init()")
        return self._kept

    def settle(self, hand: HandKeypoints | None) -> HandBox | None:
        """The end of :meth:`update`, given this frame's hand: the hand model's in
        :attr:`next_box` where it found one there, else the re-detected one, else None (the
        track ends). For a caller that runs several tracks' crops as one batch
        (:func:`update_landmark_trackers`)."""
        if hand is None:
            self.last = None
            return None
        self.last = hand
        used = hand.box if hand.box is not None else self._next
        self._next = self._kept = hand_box_from_landmarks(hand.keypoints, self._side)
        self._remember()
        return HandBox(used.centre, used.size, used.rotation, self._side)

    def search_window(self, image: np.ndarray, around: HandBox) -> tuple[np.ndarray, int, int] | None:
        """The window palm re-detection looks in around ``around`` (``search_scale`` x its
        size): the [h, w, 3] pixels and their origin x0, y0; None without a palm detector or
        where the window is under 16 px."""
        if self.palm_detector is None:
            return None
        height, width = image.shape[:2]
        half = self.search_scale * max(around.size) / 2
        x0, y0 = max(0, int(around.centre[0] - half)), max(0, int(around.centre[1] - half))
        x1, y1 = min(width, int(around.centre[0] + half) + 1), min(height, int(around.centre[1] + half) + 1)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        return np.ascontiguousarray(image[y0:y1, x0:x1]), x0, y0

    def candidates(self, palms, x0: int, y0: int, around: HandBox) -> list[HandBox]:
        """The hand boxes of the palms found in the window at (x0, y0) that re-detection tries,
        nearest to ``around`` first (those within its size)."""
        boxes = [_shift(p.hand_box, x0, y0, self._side) for p in palms]
        boxes.sort(key=lambda b: math.dist(b.centre, around.centre))
        return [box for box in boxes if math.dist(box.centre, around.centre) <= max(around.size)]

    def pick(self, hands) -> HandKeypoints | None:
        """The re-detected hand among the hand model's keypoints in :meth:`candidates`' boxes
        (an iterable, nearest first, consumed no further than needed): the first hand found
        whose handedness agrees with the track's side, else the first found."""
        fallback = None
        for hand in hands:
            if not self.found(hand):
                continue
            if self._side is None or hand.side is None or hand.side == self._side:
                self.redetections += 1
                return hand
            fallback = fallback or hand
        if fallback is not None:
            self.redetections += 1
        return fallback

    def _redetect(self, image: np.ndarray, around: HandBox) -> HandKeypoints | None:
        window = self.search_window(image, around)
        if window is None:
            return None
        pixels, x0, y0 = window
        boxes = self.candidates(self.palm_detector(pixels), x0, y0, around)
        return self.pick(self.hand_model(image, box) for box in boxes)  # lazily: the first hand found ends it


def hands_in(model: HandKeypointModel, crops) -> list[HandKeypoints]:
    """The hand model's keypoints in each (image, box) of ``crops``: one batched run where the
    model takes crops of several images at once (``estimate_crops``), else one run each."""
    many = getattr(model, "estimate_crops", None)
    return many(crops) if many is not None else [model(image, box) for image, box in crops]


def update_landmark_trackers(trackers, images) -> list[HandBox | None]:
    """:meth:`LandmarkTracker.update` of each tracker on its image (trackers [N] sharing one
    hand model and palm detector, images [N], an image shared by several trackers as it may be),
    with one hand-model run for all their crops, one palm-detector run for the windows of the
    hands not found, and one hand-model run for the palms found there: each track's result is
    the one its own update gives (the models' outputs for a crop do not depend on the batch),
    though a re-detection runs the hand model on all its palms, not only up to the first hand."""
    if not trackers:
        return []
    first = trackers[0]
    hands = hands_in(first.hand_model, [(image, tracker.next_box) for tracker, image in zip(trackers, images)])
    lost = [i for i, hand in enumerate(hands) if not trackers[i].found(hand)]
    windows = {i: trackers[i].search_window(images[i], trackers[i].search_box) for i in lost}
    searched = [i for i in lost if windows[i] is not None]
    palms = first.palm_detector.detect_many([windows[i][0] for i in searched]) if searched else []
    boxes = {i: trackers[i].candidates(found, windows[i][1], windows[i][2], trackers[i].search_box) for i, found in zip(searched, palms)}
    crops = [(images[i], box) for i in searched for box in boxes[i]]
    tried = iter(hands_in(first.hand_model, crops))
    redetected = {i: trackers[i].pick([next(tried) for _ in boxes[i]]) for i in searched}
    return [tracker.settle(redetected.get(i) if i in lost else hand) for i, (tracker, hand) in enumerate(zip(trackers, hands))]


class VideoObjectHandTracker(HandTracker):
    """A generic box tracker (:class:`~.stages.VideoObjectTracker`) following a hand.

    tracker: the box tracker for this one track (a new one per track: OpenCV's cannot restart).
    verify: a hand keypoint model run on every box; the track ends when it finds no hand there
    (MIL, for one, always reports success). Its keypoints are kept in ``last``. Without it the
    box tracker's own ``found`` ends the track, and ``last`` stays None.
    """

    def __init__(
        self,
        tracker: VideoObjectTracker,
        verify: HandKeypointModel | None = None,
        *,
        min_presence: float = 0.5,
        min_score: float = 0.3,
    ) -> None:
        if not isinstance(tracker, VideoObjectTracker):
            raise TypeError(f"tracker must have init(image, box) and update(image) methods, got {type(tracker).__name__}")
        self.tracker, self.verify = tracker, verify
        self.min_presence, self.min_score = float(min_presence), float(min_score)
        self.last: HandKeypoints | None = None
        self._side: str | None = None
        self._rotation = 0.0

    def init(self, image: np.ndarray, box: HandBox) -> None:
        height, width = image.shape[:2]
        x1, y1, x2, y2 = box.xyxy()
        x1, y1 = int(np.clip(x1, 0, width - 2)), int(np.clip(y1, 0, height - 2))
        x2, y2 = int(np.clip(x2, x1 + 2, width)), int(np.clip(y2, y1 + 2, height))
        self.tracker.init(image, (x1, y1, x2 - x1, y2 - y1))
        self._side, self._rotation = box.side, box.rotation
        self.last = self.verify(image, box) if self.verify is not None else None

    def update(self, image: np.ndarray) -> HandBox | None:
        found, (x, y, w, h) = self.tracker.update(image)
        if not found or not (w > 1 and h > 1):
            self.last = None
            return None
        # The tracker follows an axis-aligned box; the hand keeps its last known turn, so that a
        # hand model that crops along the box sees it as upright as at the keyframe.
        box = HandBox((x + w / 2, y + h / 2), (w, h), self._rotation, self._side)
        if self.verify is None:
            return box
        hand = self.verify(image, box)
        if not hand_found(hand, self.min_presence, self.min_score):
            self.last = None
            return None
        self.last = hand
        return box


def opencv_tracker(name: str = "mil") -> VideoObjectTracker:
    """A new OpenCV tracker: "mil" (opencv-python-headless 5.x has it without model files);
    "kcf" and "csrt" where the contrib build is installed."""
    classes = {"mil": "TrackerMIL", "kcf": "TrackerKCF", "csrt": "TrackerCSRT"}
    if name not in classes:
        raise ValueError(f"OpenCV tracker must be one of {sorted(classes)}, got {name!r}")
    for namespace in (cv2, getattr(cv2, "legacy", None)):
        cls = getattr(namespace, classes[name], None) if namespace is not None else None
        if cls is not None:
            return cls.create()
    raise ValueError(
        f"this OpenCV ({cv2.__version__}) has no {classes[name]}: it comes with opencv-contrib-python-headless "
        "(install one OpenCV package, never both); 'mil' needs nothing extra"
    )
