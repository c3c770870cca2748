"""From synchronised videos to per-view 2D hand keypoints: ``detect(videos, rig) -> Detections``.

The published pipeline, per camera:

1. **Person and body** (every frame, in order): the person detector, then the body (or
   whole-body) model on the most confident person. Each hand's keyframe score is the mean
   confidence of its joints in the body model; its seed box comes from those joints.
2. **Keyframes and tracks** (:mod:`.tracking`): for each hand, tracks run forward and backward
   from the best keyframes until every keyframe above 0.3 is covered. A camera's two hands walk
   side by side, sharing the frames decoded (:func:`_walk_together`).
3. **Hand keypoints** on the tracked boxes, at the crop size of the hand model from the full
   resolution frame (near-native resolution for the hand, whatever the frame size), mapped
   back to image pixels; the offline tracker computes them as it tracks.
4. **Sides** (:mod:`.sides`): a hand claimed by both tracks of a view keeps one side; with
   three or more cameras, a view whose two sides disagree with the other views is swapped.
5. Joints under ``min_confidence`` (0.1) are dropped: NaN pixels, confidence 0.
6. **Fit** (:mod:`handgraph.estimators.consistency`): each camera's detections are checked
   against the other cameras' through the rig; a camera that does not fit (videos in the
   wrong order, a wrong calibration) is named in a :class:`~.errors.FrontEndWarning`.

That is one person per view, the most confident, as in the published pipeline. With
``people`` > 1 the front end finds everyone instead (:mod:`.people`): every person in every view
and frame (up to ``people``), each of their hands, duplicates suppressed, followed per camera by
a 2D tracker (:mod:`.view_tracks`), written as detections without identities (``assigned``
False, with ``view_track`` and ``body``) for the estimators' association to resolve.

Stages are pluggable (:class:`FrontEnd`): :func:`build_front_end` gives the MediaPipe defaults,
or the published pipeline's ONNX models (YOLO11 / YOLOX / RTMDet, RTMPose whole-body, RTMPose
hand) for those whose paths are given, in any mix.

Batching: the MediaPipe person and body models run all cameras of a frame as one batch (15-40 %
less time per image on this CPU, docs/benchmarks.md); the hand model runs one crop at a time while tracking,
because each crop depends on the previous frame's keypoints (and a batch of hand crops saves
nothing on this CPU; on a GPU it would, see docs/benchmarks.md).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from handgraph.estimators.camera import Camera, Rig
from handgraph.estimators.consistency import ConsistencyReport, check_consistency
from handgraph.estimators.multiperson import assign_detections
from handgraph.estimators.types import HAND_SIDES, Detections, HandSlot

from .errors import FrontEndInputError, FrontEndWarning
from .mediapipe_models import HandLandmarker, PalmDetector, PoseDetector, PoseLandmarker
from .people import PALM_EVERY, FoundHand, estimate_all_poses, find_palms, find_people, hands_of_view, seed_box
from .sides import harmonise_views, resolve_shared_hands
from .stages import (
    BodyPose,
    HandBox,
    HandKeypointModel,
    HandKeypoints,
    HandTracker,
    PersonBoxes,
    PersonDetector,
    PoseEstimator,
    VideoObjectTracker,
)
from .tracking import (
    KEYFRAME_THRESHOLD,
    LandmarkTracker,
    VideoObjectHandTracker,
    opencv_tracker,
    walk_tracks,
)
from .video import CameraStream, MultiVideo, VideoError, open_videos
from .view_tracks import ViewTracker

__all__ = [
    "CODEC_PADDING_PX",
    "DEFAULT_MIN_CONFIDENCE",
    "BodySeed",
    "PERSON_MODEL_TYPES",
    "TRACKERS",
    "FrontEnd",
    "body_seeds",
    "build_front_end",
    "camera_for_video",
    "check_fit",
    "check_videos",
    "detect",
    "detect_persons",
    "drop_unconfident",
    "estimate_poses",
    "hand_arrays",
]

DEFAULT_MIN_CONFIDENCE = 0.1  # joints less confident than this are dropped
TRACKERS = ("landmarks", "mil", "kcf", "csrt")
PERSON_MODEL_TYPES = ("auto", "yolo11", "yolox", "rtmdet")
HAND_SLOTS = tuple(HandSlot(side) for side in HAND_SIDES)

TrackerFactory = Callable[[], "HandTracker | VideoObjectTracker"]


@dataclass
class FrontEnd:
    """The stages of the front end.

    person, pose, hand: the three models. palm: re-detects lost hands for the landmark tracker
    (None: no re-detection). tracker: "landmarks" (the default), an OpenCV tracker name
    ("mil", the fallback; "kcf", "csrt" with the contrib build), or a callable returning a new
    :class:`~.stages.HandTracker` or :class:`~.stages.VideoObjectTracker` per track (the slot
    for a user-supplied tracker; a video object tracker's boxes are checked by the hand model).
    """

    person: PersonDetector
    pose: PoseEstimator
    hand: HandKeypointModel
    palm: PalmDetector | None = None
    tracker: str | TrackerFactory = "landmarks"

    def __post_init__(self):
        if isinstance(self.tracker, str) and self.tracker not in TRACKERS:
            raise ValueError(f"tracker must be one of {TRACKERS} or a callable, got {self.tracker!r}")

    def new_tracker(self) -> HandTracker:
        """A fresh tracker for one track."""
        if self.tracker == "landmarks":
            return LandmarkTracker(self.hand, self.palm)
        made = opencv_tracker(self.tracker) if isinstance(self.tracker, str) else self.tracker()
        if isinstance(made, HandTracker):
            return made
        return VideoObjectHandTracker(made, verify=self.hand)


def _person_detector(path: Path, kind: str, providers, threads) -> PersonDetector:
    import onnx

    from . import paper_models as pm

    if kind == "auto":
        # The graph's outputs tell the kind; no session is opened just to read them.
        outputs = [o.name for o in onnx.load(str(path), load_external_data=False).graph.output]
        if len(outputs) == 1:
            kind = "yolo11"
        elif "yolox" in path.name.lower():
            kind = "yolox"
        elif "rtmdet" in path.name.lower():
            kind = "rtmdet"
        else:
            raise FrontEndInputError(
                f"person_type 'auto' cannot tell what {path} is, an end2end detector (outputs {outputs}); say which: yolox or rtmdet "
                "(they normalise their input differently)",
                "person_type",
            )
    classes = {"yolo11": pm.YOLO11PersonDetector, "yolox": pm.YOLOXPersonDetector, "rtmdet": pm.RTMDetPersonDetector}
    return classes[kind](path, providers=providers, threads=threads)


def build_front_end(
    person_model: str | Path | None = None,
    pose_model: str | Path | None = None,
    hand_model: str | Path | None = None,
    *,
    person_type: str = "auto",
    tracker: str | TrackerFactory = "landmarks",
    redetect: bool = True,
    providers=None,
    threads: int | None = None,
    hand_precision: str = "fp32",
) -> FrontEnd:
    """The stages: the published pipeline's ONNX models where their paths are given, MediaPipe's
    (installed on first use) for the rest.

    person_model: YOLO11 (one output [1, 84, 8400]), YOLOX or RTMDet (mmdeploy end2end; which of
    the two from ``person_type`` or the file name). pose_model: RTMPose / RTMW / DWPose
    whole-body (133 keypoints). hand_model: RTMPose hand (21). redetect: whether the landmark
    tracker looks for lost hands with MediaPipe's palm detector. providers: "cpu", "cuda" or
    onnxruntime provider names (:func:`.runtime.resolve_providers`). hand_precision: "fp32"
    (the default, and offline ``detect``'s), or "int8": MediaPipe's hand model statically
    quantised (:mod:`.quantize`, built and cached on first use), for a live front end that must
    keep up.
    """
    from . import paper_models as pm
    from .quantize import PRECISIONS, ensure_int8_models

    if person_type not in PERSON_MODEL_TYPES:
        raise ValueError(f"person_type must be one of {PERSON_MODEL_TYPES}, got {person_type!r}")
    if hand_precision not in PRECISIONS:
        raise FrontEndInputError(f"hand_precision must be one of {', '.join(PRECISIONS)}, got {hand_precision!r}", "hand_precision")
    if hand_precision != "fp32" and hand_model:
        raise FrontEndInputError(
            f"hand_precision {hand_precision} applies to MediaPipe's hand model only, not to a given hand model ({hand_model})", "hand_precision"
        )
    options = {"providers": providers, "threads": threads}
    person = _person_detector(Path(person_model), person_type, providers, threads) if person_model else PoseDetector(**options)
    pose = pm.RTMPoseWholeBody(pose_model, **options) if pose_model else PoseLandmarker(**options)
    if hand_model:
        hand = pm.RTMPoseHand(hand_model, **options)
    else:
        int8 = ensure_int8_models()["hand_landmark_full"] if hand_precision == "int8" else None
        hand = HandLandmarker(int8, **options)
    palm = PalmDetector(**options) if redetect and tracker == "landmarks" else None
    return FrontEnd(person, pose, hand, palm, tracker)


# ---------------------------------------------------------------------------------------------
# Pass 1: person and body, every frame


def detect_persons(detector: PersonDetector, images: Sequence[np.ndarray]) -> list[PersonBoxes]:
    """Each image's persons; MediaPipe's detector runs all images as one batch."""
    if not isinstance(detector, PoseDetector) or len(images) < 2:
        return [detector(image) for image in images]
    return [detector.person_boxes(found) for found in detector.detect_many(images)]


def estimate_poses(model: PoseEstimator, images: Sequence[np.ndarray], persons: Sequence[PersonBoxes]) -> list[BodyPose | None]:
    """The most confident person's pose per image (None where nobody was found); MediaPipe's
    pose model runs all of them as one batch."""
    chosen = [(i, p.person(0)) for i, p in enumerate(persons) if len(p)]
    poses: list[BodyPose | None] = [None] * len(images)
    if isinstance(model, PoseLandmarker) and len(chosen) > 1:
        results = model.landmarks([(images[i], model.roi_for(person)) for i, person in chosen])
        for (i, person), landmarks in zip(chosen, results):
            poses[i] = model.to_body_pose(landmarks, person.box)
        return poses
    for i, person in chosen:
        poses[i] = model(images[i], person)
    return poses


@dataclass(frozen=True)
class BodySeed:
    """What the body model says of one hand in one view: its keyframe score (the mean
    confidence of its joints, a missing joint counting 0), the wrist [2] and its score, and the
    seed box a track starts from (None: the joints place no box)."""

    score: float
    wrist: np.ndarray
    wrist_score: float
    box: HandBox | None


def body_seeds(model: PoseEstimator, pose: BodyPose | None) -> list[BodySeed | None]:
    """Each side's :class:`BodySeed` (left, right) from one view's body pose; None where there
    is no pose or the model has no joints for that side."""
    seeds: list[BodySeed | None] = [None, None]
    if pose is None:
        return seeds
    for s, side in enumerate(HAND_SIDES):
        joints = model.hand_joints.get(side)
        if joints is None:
            continue
        points, joint_scores = joints.take(pose)
        placed = np.isfinite(points).all(axis=1)
        score = float(np.mean(np.where(placed, joint_scores, 0.0)))  # a missing joint counts 0
        seeds[s] = BodySeed(score, points[0], float(joint_scores[0]), seed_box(points, joint_scores, joints))
    return seeds


@dataclass
class _BodyPass:
    """What the first pass keeps (small): per frame, camera and side.

    scores: [T, C, 2] keyframe scores (NaN: no body). seeds: T x C x 2 HandBox | None.
    wrists: [T, C, 2, 2] the body model's wrists; wrist_scores: [T, C, 2].
    """

    scores: np.ndarray
    seeds: list
    wrists: np.ndarray
    wrist_scores: np.ndarray


def _body_pass(videos: MultiVideo, front: FrontEnd, bar) -> _BodyPass:
    T, C = videos.length, len(videos.cameras)
    scores = np.full((T, C, 2), np.nan)
    wrists = np.full((T, C, 2, 2), np.nan)
    wrist_scores = np.zeros((T, C, 2))
    seeds = [[[None, None] for _ in range(C)] for _ in range(T)]
    for t, images in videos:
        poses = estimate_poses(front.pose, images, detect_persons(front.person, images))
        for c, pose in enumerate(poses):
            for s, seed in enumerate(body_seeds(front.pose, pose)):
                if seed is not None:
                    scores[t, c, s], wrists[t, c, s], wrist_scores[t, c, s], seeds[t][c][s] = seed.score, seed.wrist, seed.wrist_score, seed.box
        bar.update(1)
    T = videos.length  # a video may have ended early
    return _BodyPass(scores[:T], seeds[:T], wrists[:T], wrist_scores[:T])


# ---------------------------------------------------------------------------------------------
# Pass 2: keyframes and tracks


@dataclass
class _HandResults:
    """One camera's tracked hands: boxes and keypoints per frame and side (None: not tracked)."""

    boxes: list
    hands: list

    @classmethod
    def empty(cls, T: int) -> _HandResults:
        return cls([[None, None] for _ in range(T)], [[None, None] for _ in range(T)])


@dataclass
class _Counts:
    keyframes: int = 0
    tracks: int = 0
    tracked_frames: int = 0
    redetections: int = 0
    shared_hands: int = 0
    views_swapped: int = 0
    handedness_checked: int = 0
    handedness_disagreed: int = 0
    timings_s: dict = field(default_factory=dict)


def _track_side(T: int, c: int, s: int, body: _BodyPass, front: FrontEnd, results: _HandResults, counts: _Counts, bar):
    """One camera's hand of side ``s`` through the schedule: a generator asking for frames as
    (index, step) and sent their images (see :func:`_walk_together`)."""
    seeds = [body.seeds[t][c][s] for t in range(T)]
    # a frame whose joints place no box cannot start a track, however confident
    scores = np.where([box is not None for box in seeds], body.scores[:, c, s], np.nan)

    def follow(keyframe: int, step: int, limit: int):
        tracker = front.new_tracker()
        tracker.init((yield keyframe, step), seeds[keyframe])
        if results.boxes[keyframe][s] is None:
            results.boxes[keyframe][s] = seeds[keyframe]
            results.hands[keyframe][s] = getattr(tracker, "last", None)
            bar.update(1)
        tracked = 0
        for t in range(keyframe + step, limit, step):
            box = tracker.update((yield t, step))
            if box is None:
                break
            results.boxes[t][s] = box
            results.hands[t][s] = getattr(tracker, "last", None)
            tracked += 1
            bar.update(1)
        counts.redetections += getattr(tracker, "redetections", 0)
        return tracked

    counts.keyframes += int((np.nan_to_num(scores, nan=-1.0) > KEYFRAME_THRESHOLD).sum())
    tracks = yield from walk_tracks(scores, follow, KEYFRAME_THRESHOLD)
    counts.tracks += len(tracks)
    counts.tracked_frames += sum(len(track) for track in tracks)


def _walk_together(stream: CameraStream, walks: list) -> None:
    """Run generators that ask for frames of one camera (yield (index, step), are sent its image)
    to their ends, sharing decoded frames where their orders allow: a walk whose frame is in the
    camera's cache goes first; else one heading towards another's frame (it decodes the frames
    on the way, where the other then finds them); else the first. The walks are independent,
    so which one goes first changes no result, only how often frames are decoded."""
    requests = {}
    for i, walk in enumerate(walks):
        try:
            requests[i] = next(walk)
        except StopIteration:
            pass
    while requests:
        i = _next_walk(stream, requests)
        try:
            requests[i] = walks[i].send(stream.frame(requests[i][0]))
        except StopIteration:
            del requests[i]


def _next_walk(stream: CameraStream, requests: dict) -> int:
    """The walk of :func:`_walk_together` to advance: requests are {walk: (frame index, step)}."""
    for i, (t, _) in requests.items():
        if stream.cached(t):
            return i
    for i, (t, step) in requests.items():
        if any(step * (other - t) > 0 for j, (other, _) in requests.items() if j != i):
            return i
    return next(iter(requests))


def _track_camera(videos: MultiVideo, c: int, body: _BodyPass, front: FrontEnd, counts: _Counts, bar) -> _HandResults:
    """Both hands of camera ``c`` tracked side by side over one walk of its video."""
    results = _HandResults.empty(videos.length)
    walks = [_track_side(videos.length, c, s, body, front, results, counts, bar) for s in range(2)]
    _walk_together(videos.cameras[c], walks)
    return results


def _keypoints_for_untracked(videos: MultiVideo, results: list[_HandResults], model: HandKeypointModel) -> None:
    """Hand keypoints where the tracker gave a box but none (generic trackers without checking):
    every crop of one camera's frame in one run."""
    for c, camera_results in enumerate(results):
        for t in range(videos.length):
            slots = [s for s in range(2) if camera_results.boxes[t][s] is not None and camera_results.hands[t][s] is None]
            if not slots:
                continue
            image = videos.cameras[c].frame(t)
            boxes = [camera_results.boxes[t][s] for s in slots]
            many = getattr(model, "estimate_many", None)
            found = many(image, boxes) if many is not None else [model(image, box) for box in boxes]
            for s, hand in zip(slots, found):
                camera_results.hands[t][s] = hand


# ---------------------------------------------------------------------------------------------
# Assembly


def hand_arrays(hands) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """One view's two tracked hands (left, right; HandKeypoints or None) as arrays: keypoints
    [2, 21, 2], confidence [2, 21], the hand model's signed handedness vote for each slot's own
    side [2] (see :func:`~.sides.resolve_shared_hands`), and how many hands had a vote and how
    many of those disagreed with their slot."""
    keypoints = np.full((2, 21, 2), np.nan)
    confidence = np.zeros((2, 21))
    handedness = np.zeros(2)
    checked = disagreed = 0
    for s, side in enumerate(HAND_SIDES):
        hand: HandKeypoints | None = hands[s]
        if hand is None:
            continue
        keypoints[s], confidence[s] = hand.keypoints, hand.scores
        if hand.side is not None and np.isfinite(hand.keypoints).any():
            agree = hand.side == side
            handedness[s] = (1.0 if agree else -1.0) * float(hand.side_score or 0.0)
            checked += 1
            disagreed += int(not agree)
    return keypoints, confidence, handedness, checked, disagreed


def _camera_arrays(results: _HandResults, body: _BodyPass, c: int, counts: _Counts):
    """keypoints [T, 2, 21, 2], confidence [T, 2, 21] of one camera, shared hands resolved."""
    T = len(results.hands)
    keypoints = np.full((T, 2, 21, 2), np.nan)
    confidence = np.zeros((T, 2, 21))
    handedness = np.zeros((T, 2))
    for t in range(T):
        keypoints[t], confidence[t], handedness[t], checked, disagreed = hand_arrays(results.hands[t])
        counts.handedness_checked += checked
        counts.handedness_disagreed += disagreed
    keep = resolve_shared_hands(keypoints, confidence, handedness, body.wrists[:, c], body.wrist_scores[:, c])
    counts.shared_hands += int((~keep).sum())
    keypoints[~keep] = np.nan
    confidence[~keep] = 0.0
    return keypoints, confidence


def drop_unconfident(keypoints: np.ndarray, confidence: np.ndarray, min_confidence: float) -> None:
    """In place: joints under ``min_confidence`` (or not placed) become missing, NaN pixels and
    confidence 0. keypoints [..., 21, 2], confidence [..., 21]."""
    dropped = ~(confidence >= max(min_confidence, 1e-12)) | ~np.isfinite(keypoints).all(axis=-1)
    keypoints[dropped] = np.nan
    confidence[dropped] = 0.0


# Codecs pad frames to whole macroblocks at the right and bottom edges (1080 rows stored as
# 1088): at most this many pixels in one dimension, the other one unchanged.
CODEC_PADDING_PX = 16


def camera_for_video(camera: Camera, size: tuple[int, int], path: Path) -> Camera:
    """The camera as it recorded a video of ``size`` = (width, height) px.

    The calibrated size: the camera itself. Codec padding (one dimension within
    CODEC_PADDING_PX, the other equal; either way): its pixels are where they were, so the
    intrinsics hold, with a FrontEndWarning. An exact rescale (width and height in the same
    ratio): the intrinsics scaled to the video (:meth:`~handgraph.estimators.camera.Camera.rescaled`),
    with a FrontEndWarning saying so. Anything else: VideoError naming the camera and both sizes.
    """
    (width, height), (calibrated_w, calibrated_h) = (int(v) for v in size), camera.size
    if (width, height) == (calibrated_w, calibrated_h):
        return camera
    sizes = f"{path}: frames are {width}x{height}, but camera {camera.name!r} of the rig is calibrated at {calibrated_w}x{calibrated_h}"
    difference = (abs(width - calibrated_w), abs(height - calibrated_h))
    if min(difference) == 0 and max(difference) <= CODEC_PADDING_PX:
        warnings.warn(
            f"{sizes}: taken as codec padding at the right or bottom edge, the calibration's intrinsics kept",
            FrontEndWarning,
            stacklevel=3,
        )
        return camera.with_size((width, height))
    if width * calibrated_h == height * calibrated_w:
        scaled = camera.rescaled((width, height))
        warnings.warn(
            f"{sizes}: an exact rescale (x {width / calibrated_w:g}), so its intrinsics are scaled to the video: "
            f"fx, fy {camera.K[0, 0]:.6g}, {camera.K[1, 1]:.6g} -> {scaled.K[0, 0]:.6g}, {scaled.K[1, 1]:.6g}; "
            f"cx, cy {camera.K[0, 2]:.6g}, {camera.K[1, 2]:.6g} -> {scaled.K[0, 2]:.6g}, {scaled.K[1, 2]:.6g} "
            "(the detections are in the video's pixels)",
            FrontEndWarning,
            stacklevel=3,
        )
        return scaled
    raise VideoError(
        f"{sizes}; accepted are that size, codec padding (one side within {CODEC_PADDING_PX} px, the other equal) "
        "or an exact rescale (both sides in one ratio)"
    )


def check_videos(videos: MultiVideo, rig: Rig) -> Rig:
    """One video per rig camera, each of a size its camera fits (:func:`camera_for_video`);
    VideoError otherwise. Returns the rig as it recorded these videos (the rig itself where every
    video has its calibrated size); the detections of these videos are in its pixels."""
    if len(videos.cameras) != len(rig):
        raise VideoError(
            f"{len(videos.cameras)} videos for a rig of {len(rig)} cameras; give one video per camera, in the rig's order "
            f"({', '.join(rig.names)})"
        )
    order = f" (videos go in the rig's order: {', '.join(rig.names)})"
    cameras = []
    for stream, camera in zip(videos.cameras, rig.cameras):
        try:
            cameras.append(camera_for_video(camera, stream.source.size, stream.path))
        except VideoError as error:
            raise VideoError(f"{error}{order}") from None
    if all(fitted is camera for fitted, camera in zip(cameras, rig.cameras)):
        return rig
    return Rig(cameras)


def check_fit(videos: MultiVideo, rig: Rig, detections: Detections) -> ConsistencyReport:
    """The detections' fit to the rig (:func:`~handgraph.estimators.consistency.check_consistency`),
    with a FrontEndWarning per camera that does not fit, naming its video."""
    fit = check_consistency(rig, detections)
    order = ", ".join(rig.names)
    paths = dict(zip(rig.names, (stream.path for stream in videos.cameras)))
    for camera in fit.misfits:
        warnings.warn(
            f"{paths[camera.name]}: {camera.describe()} (videos go in the rig's order: {order})", FrontEndWarning, stacklevel=3
        )
    if fit.misfits and fit.note:
        warnings.warn(fit.note, FrontEndWarning, stacklevel=3)
    return fit


def _bar(total: int, description: str, progress: bool | None):
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit="frame", file=sys.stderr, disable=None if progress is None else not progress, leave=False)


# ---------------------------------------------------------------------------------------------
# Several people: every person's hands, unassigned


class PeopleFinder:
    """Every person's hands in each of ``cameras`` views (:mod:`.people`), one frame set at a
    time, forward only, each hand with its view_track id (:class:`~.view_tracks.ViewTracker`):
    the offline several-people pass and ``handgraph live --people N`` share it."""

    def __init__(self, front: FrontEnd, cameras: int, max_people: int):
        self.front, self.max_people = front, int(max_people)
        self._trackers = [ViewTracker() for _ in range(cameras)]
        self._previous: list[list[FoundHand]] = [[] for _ in range(cameras)]
        self._sets = 0
        self.most_people = 0  # the most people one view held so far

    def step(self, images: Sequence[np.ndarray | None]) -> list[list[tuple[FoundHand, int]]]:
        """images per camera ([H, W, 3] uint8 BGR; None: absent, its tracks end) -> per camera,
        its hands with their view_track ids, by id."""
        present = [c for c, image in enumerate(images) if image is not None]
        batch = [images[c] for c in present]
        people = find_people(self.front.person, batch, self.max_people)
        poses = estimate_all_poses(self.front.pose, batch, people, self.max_people)
        search = self.front.palm is not None and self._sets % PALM_EVERY == 0
        palms = find_palms(self.front.palm, batch) if search else [[] for _ in batch]
        self.most_people = max([self.most_people, *map(len, poses)])
        frame: list[list[tuple[FoundHand, int]]] = [[] for _ in images]
        for c in range(len(images)):
            if images[c] is None:  # the hand will have moved: start afresh when the camera is back
                self._trackers[c], self._previous[c] = ViewTracker(), []
        for i, c in enumerate(present):
            hands = hands_of_view(self.front.hand, self.front.palm, batch[i], poses[i], self.front.pose.hand_joints, self._previous[c], self.max_people, palms[i])
            ids = self._trackers[c].update(np.array([hand.keypoints for hand in hands]).reshape(-1, 21, 2))
            frame[c] = sorted(zip(hands, ids.tolist()), key=lambda pair: pair[1])
            self._previous[c] = hands
        self._sets += 1
        return frame


def _people_pass(videos: MultiVideo, front: FrontEnd, max_people: int, bar) -> tuple[list, int]:
    """Per frame and camera, the hands found with their view_track ids (:class:`PeopleFinder`),
    forward in time; and the most people one view held."""
    finder = PeopleFinder(front, len(videos.cameras), max_people)
    found = []
    for _, images in videos:
        found.append(finder.step(images))
        bar.update(1)
    return found[: videos.length], finder.most_people  # a video may have ended early


def people_arrays(found: list, cameras: int, slots: Sequence[HandSlot], min_confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames of :meth:`PeopleFinder.step` in ``slots`` (side, k): slot (side, k) of a view and
    frame is its k-th hand of that side, listed by view_track (hands beyond the slots are left
    out); keypoints [T, C, H, 21, 2], confidence [T, C, H, 21], view_track and body [T, C, H]
    (-1: none), joints under ``min_confidence`` dropped."""
    T, C, H = len(found), cameras, len(slots)
    index = {slot: i for i, slot in enumerate(slots)}
    keypoints = np.full((T, C, H, 21, 2), np.nan)
    confidence = np.zeros((T, C, H, 21))
    view_track = np.full((T, C, H), -1, dtype=np.int64)
    body = np.full((T, C, H), -1, dtype=np.int64)
    for t, frame in enumerate(found):
        for c, view in enumerate(frame):
            listed = {side: 0 for side in HAND_SIDES}
            for hand, track in view:
                h = index.get(HandSlot(hand.side, listed[hand.side]))
                listed[hand.side] += 1
                if h is not None:
                    keypoints[t, c, h], confidence[t, c, h] = hand.keypoints, hand.scores
                    view_track[t, c, h], body[t, c, h] = track, hand.body
    drop_unconfident(keypoints, confidence, min_confidence)
    gone = ~(confidence > 0).any(axis=-1)  # a hand none of whose joints is left has no hints either
    view_track[gone], body[gone] = -1, -1
    return keypoints, confidence, view_track, body


def _unassigned(found: list, videos: MultiVideo, rig: Rig, min_confidence: float) -> Detections:
    """Detections without identities (docs/formats.md, "Several people"): slot (side, k) of a
    view and frame is its k-th hand of that side, listed by view_track; with view_track and body."""
    most = {side: max((sum(hand.side == side for hand, _ in view) for frame in found for view in frame), default=0) for side in HAND_SIDES}
    slots = tuple(HandSlot(side, k) for side in HAND_SIDES for k in range(most[side]))
    keypoints, confidence, view_track, body = people_arrays(found, len(rig), slots, min_confidence)
    return Detections(keypoints, confidence, videos.frame_numbers, videos.times, rig.names, slots, False, view_track, body)


def _detect_people(videos: MultiVideo, rig: Rig, front: FrontEnd, people: int, min_confidence: float, progress, report) -> Detections:
    started = time.perf_counter()
    with _bar(videos.length, f"people ({len(rig)} cameras)", progress) as bar:
        found, most_people = _people_pass(videos, front, people, bar)
    detections = _unassigned(found, videos, rig, min_confidence)
    tick = time.perf_counter()
    # The fit check compares each hand across views: on the hands the association identifies.
    fit = check_fit(videos, rig, assign_detections(rig, detections))
    fit_s = time.perf_counter() - tick
    if report is not None:
        seen = (detections.confidence > 0).any(axis=-1)  # [T, C, H]
        sides = np.array([slot.side for slot in detections.hands])
        report.update(
            frames=len(detections),
            cameras=len(rig),
            fps=videos.fps,
            people=most_people,  # the most people one view held in one frame
            hands=int(seen.sum()),  # hands found, all frames and views
            tracks=int(sum(len(np.unique(detections.view_track[:, c][seen[:, c]])) for c in range(len(rig)))),
            hands_seen={side: int(seen[:, :, sides == side].any(axis=-1).sum()) for side in HAND_SIDES},  # views
            timings_s={"people": tick - started, "fit": fit_s, "total": time.perf_counter() - started},
            decoded_blocks=[camera.decoded_blocks for camera in videos.cameras],
            decoded_frames=[camera.decoded_frames for camera in videos.cameras],
            fit=fit,
        )
    return detections



def detect(
    videos: MultiVideo | Sequence[str | Path],
    rig: Rig,
    front_end: FrontEnd | None = None,
    *,
    offsets: Sequence[int] | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float | None = None,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    side_check: bool = True,
    people: int = 1,
    progress: bool | None = None,
    report: dict | None = None,
) -> Detections:
    """2D hand keypoints of every camera and frame: the published front end (module docstring).

    videos: an open :class:`~.video.MultiVideo`, or one video file / image folder per camera,
    in the rig's camera order (then ``offsets``, ``stride``, ``max_frames`` and ``fps`` are
    those of :func:`~.video.open_videos`). front_end: the stages (default: MediaPipe's).
    min_confidence: joints under it are dropped. side_check: let the other views swap a
    view's two sides when they disagree (three cameras or more). progress: tqdm bars on stderr
    (None: only on a terminal). report: a dict filled with counts, timings and ``fit``, the
    :class:`~handgraph.estimators.consistency.ConsistencyReport` (a camera that does not fit is
    also a FrontEndWarning).
    Returns Detections: keypoints [T, C, 2, 21, 2] distorted pixels (hands left, right),
    confidence [T, C, 2, 21], frames = synchronised frame numbers, cameras = the rig's names.

    people: 1 (the default) is the above. More finds up to that many people per view, forward in
    time, and returns unassigned Detections (``assigned`` False): keypoints [T, C, H, 21, 2] whose
    slot (side, k) is only the k-th hand of that side a view listed in a frame (listed by
    view_track), ``view_track`` [T, C, H] per-camera track ids, ``body`` [T, C, H] the person's
    index in that view and frame (-1: none); ``tracker`` and ``side_check`` do not apply, and
    the fit check runs on the hands as the association identifies them.
    """
    if not 0.0 <= float(min_confidence) <= 1.0:
        raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
    if not (isinstance(people, (int, np.integer)) and people >= 1):
        raise ValueError(f"people must be a whole number >= 1, got {people!r}")
    opened = not isinstance(videos, MultiVideo)
    if opened:
        videos = open_videos(videos, offsets, stride, max_frames, fps)
    try:
        rig = check_videos(videos, rig)
        front = front_end if front_end is not None else build_front_end()
        if people > 1:
            return _detect_people(videos, rig, front, people, min_confidence, progress, report)
        counts = _Counts()
        started = time.perf_counter()
        C = len(rig)
        with _bar(videos.length, f"body ({C} cameras)", progress) as bar:
            body = _body_pass(videos, front, bar)
        T = videos.length
        counts.timings_s["body"] = time.perf_counter() - started
        tick = time.perf_counter()
        results = []
        with _bar(T * C * 2, "hands", progress) as bar:
            for c in range(C):
                results.append(_track_camera(videos, c, body, front, counts, bar))
        _keypoints_for_untracked(videos, results, front.hand)
        counts.timings_s["hands"] = time.perf_counter() - tick
        tick = time.perf_counter()
        keypoints = np.full((T, C, 2, 21, 2), np.nan)
        confidence = np.zeros((T, C, 2, 21))
        for c in range(C):
            keypoints[:, c], confidence[:, c] = _camera_arrays(results[c], body, c, counts)
        if side_check:
            swap = harmonise_views(rig, keypoints, np.where(confidence >= min_confidence, confidence, 0.0))
            keypoints[swap] = keypoints[swap][:, ::-1]
            confidence[swap] = confidence[swap][:, ::-1]
            counts.views_swapped = int(swap.sum())
        drop_unconfident(keypoints, confidence, min_confidence)
        counts.timings_s["sides"] = time.perf_counter() - tick
        tick = time.perf_counter()
        detections = Detections(keypoints, confidence, videos.frame_numbers, videos.times, rig.names, HAND_SLOTS)
        fit = check_fit(videos, rig, detections)
        counts.timings_s["fit"] = time.perf_counter() - tick
        counts.timings_s["total"] = time.perf_counter() - started
    finally:
        if opened:
            videos.close()
    if report is not None:
        seen = (confidence > 0).any(axis=-1)  # [T, C, 2]
        report.update(
            frames=T,
            cameras=C,
            fps=videos.fps,
            keyframes=counts.keyframes,  # frames above the keyframe threshold, all cameras and hands
            tracks=counts.tracks,
            tracked_frames=counts.tracked_frames,
            redetections=counts.redetections,
            shared_hands_resolved=counts.shared_hands,
            views_swapped=counts.views_swapped,
            handedness_disagreement=(counts.handedness_disagreed / counts.handedness_checked) if counts.handedness_checked else None,
            hands_seen={side: int(seen[:, :, s].sum()) for s, side in enumerate(HAND_SIDES)},
            timings_s=counts.timings_s,
            decoded_blocks=[camera.decoded_blocks for camera in videos.cameras],
            decoded_frames=[camera.decoded_frames for camera in videos.cameras],
            fit=fit,  # ConsistencyReport: how each camera's detections fit the rig
        )
    return detections
