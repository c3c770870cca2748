"""The causal front end: each frame set's 2D hands from that set and the past only.

The offline front end (:mod:`handgraph.clients.frontend.pipeline`) sees the whole clip: it runs
the body model on every frame, picks the best keyframes and tracks forward and backward. Live,
there is no future, so per camera and hand (the subject's left or right):

1. a hand with a track goes on with it: the tracker (the landmark tracker by default, with its
   palm re-detection near the last box) gives this frame's box and keypoints (on an
   accelerator, every view's landmark tracks in one hand-model run: ``batch_hands``);
2. a hand without one needs a keyframe: the person detector and body model run on that view
   (all such views of the set as one batch), and where the hand's keyframe score is above the
   published threshold (0.3) and its joints place a box, a new track starts there, at once, on
   this same frame. As MediaPipe's own live graphs do, the detectors run when a track is lost
   (a track that fails is re-detected in the frame it fails in, and a view seen for the first
   time, or again after an absence, is detected at once), and otherwise, for a hand that has
   no track (not in view, or below the threshold), only on a keyframe schedule: every
   ``redetect_every`` sets of that view. Without the schedule a view with one hand out of
   sight paid the person and body models on every set (in the 4-camera benchmark clip, every
   set: docs/benchmarks.md, "Live: profile"); a set whose hands are all tracked, or whose
   views are not due, costs the hand model alone.

Live sets are far apart in time where the front end cannot keep up with the cameras (under
load, every tenth frame or so), and a moving hand leaves the box its last keypoints give: the
track failed and the palm detector ran (docs/benchmarks.md, "Live: profile"). Given each
frame's capture time, a landmark track's box moves on at the hand's speed over its last two
frames (:meth:`~handgraph.clients.frontend.tracking.LandmarkTracker.predict`, ``predict_boxes``).

Then, as offline: a hand claimed by both of a view's tracks keeps one side
(:func:`~handgraph.clients.frontend.sides.resolve_shared_hands`, with the body model's wrists
where it ran on this frame), a view whose two sides disagree with three or more other views is
swapped (:func:`~handgraph.clients.frontend.sides.harmonise_views`), and joints under
``min_confidence`` are dropped. A camera absent from a set (its reader was late for it, or it
reconnects) keeps its tracks: its next frame is one more frame period on, no farther than after
a dropped set, and a track that fails there is re-detected at once; its untracked hands are
looked for as soon as it is back. (Ending a view's tracks whenever its camera missed a set made
every such return a keyframe for both hands: under load, most of the body runs of a live run.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from handgraph.clients.frontend.pipeline import (
    DEFAULT_MIN_CONFIDENCE,
    FrontEnd,
    PeopleFinder,
    body_seeds,
    detect_persons,
    drop_unconfident,
    estimate_poses,
    hand_arrays,
    people_arrays,
)
from handgraph.clients.frontend.sides import harmonise_views, resolve_shared_hands
from handgraph.clients.frontend.stages import HandBox, HandTracker, PersonBox
from handgraph.clients.frontend.tracking import KEYFRAME_THRESHOLD, LandmarkTracker, update_landmark_trackers
from handgraph.estimators.camera import Rig
from handgraph.estimators.types import HAND_SIDES, FrameDetections, HandSlot

__all__ = ["HAND_PRECISION", "REDETECT_EVERY", "CausalFrontEnd", "CausalPeopleFrontEnd", "warm_up"]

REDETECT_EVERY = 10  # sets between keyframe runs for a view's untracked hand (1/3 s at 30 fps)
# `live`'s hand model precision (build_front_end's hand_precision), chosen by measurement:
# docs/benchmarks.md, "Live: the hand model in int8".
HAND_PRECISION = "fp32"


def warm_up(front: FrontEnd, size: tuple[int, int] = (640, 480)) -> None:
    """Run each model of ``front`` once on a grey image of ``size`` (width, height): an
    onnxruntime session's first run takes seconds (here 4.8 s for a 4-camera set against 0.6 s
    after), which live would pay as latency on the first frame sets."""
    width, height = size
    image = np.full((height, width, 3), 127, dtype=np.uint8)
    full = PersonBox(np.array([0.0, 0.0, width - 1.0, height - 1.0]), 1.0)
    front.person(image)
    front.pose(image, full)
    front.hand(image, HandBox((width / 2, height / 2), (min(size) / 2, min(size) / 2)))
    if front.palm is not None:
        front.palm(image)


def _on_accelerator(model) -> bool:
    """Whether ``model``'s onnxruntime session runs on another provider than the CPU."""
    session = getattr(model, "session", None)
    providers = session.get_providers() if session is not None else []
    return bool(providers) and providers[0] != "CPUExecutionProvider"


class CausalFrontEnd:
    """The front end ``front`` run one frame set at a time (module docstring), for ``rig``'s
    cameras in its order (the rig as the sources record: sizes fitted). redetect_every: the
    keyframe schedule for untracked hands, in sets (1: every set, as before the schedule).
    batch_hands: the set's landmark tracks advance together, one hand-model run for all their
    crops (False: one run per track; the same keypoints either way, :meth:`_follow_tracks`);
    None: batched where the hand model runs on an accelerator (onnxruntime's CPU provider runs
    a batch of crops slower than as many single runs: docs/benchmarks.md, "Live: profile of a
    frame set, 4 cameras at 1080p, hand crops one by one and batched"). predict_boxes: move each
    landmark track's box on with the hand's motion to the capture time of the frame it runs on
    (module docstring; only where :meth:`step` is given the times). views_per_set: run the
    models on at most this many of a set's views, taken in turn (round robin over the cameras),
    the others left out of that set as an absent camera's are but keeping their keyframe
    schedule; the 3D stage then uses the views each set has (None: every view, the default)."""

    def __init__(
        self, front: FrontEnd, rig: Rig, *, min_confidence: float = DEFAULT_MIN_CONFIDENCE, side_check: bool = True,
        redetect_every: int = REDETECT_EVERY, batch_hands: bool | None = None, predict_boxes: bool = True,
        views_per_set: int | None = None,
    ):  # fmt: skip
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
        if int(redetect_every) < 1:
            raise ValueError(f"redetect_every must be 1 or more sets, got {redetect_every}")
        self.front, self.rig = front, rig
        self.min_confidence, self.side_check = float(min_confidence), side_check
        self.redetect_every = int(redetect_every)
        self.batch_hands = _on_accelerator(front.hand) if batch_hands is None else bool(batch_hands)
        self.predict_boxes = bool(predict_boxes)
        if views_per_set is not None and not 1 <= int(views_per_set) <= len(rig):
            raise ValueError(f"views_per_set must be from 1 to the rig's {len(rig)} cameras, or None (every view), got {views_per_set}")
        self.views_per_set = None if views_per_set is None else int(views_per_set)
        self._next_view = 0  # where the round robin of views_per_set starts in the next set
        self._tracks: list[list[HandTracker | None]] = [[None, None] for _ in rig.cameras]
        self._times: Sequence[float | None] = [None] * len(rig)  # this set's capture times per view, where predicted
        self._since_keyframe: list[int | None] = [None] * len(rig)  # sets since a view's body run (None: due now)
        self.counts = {"sets": 0, "body_runs": 0, "keyframes": 0, "tracks_ended": 0, "redetections": 0, "predictions": 0, "shared_hands": 0, "views_swapped": 0, "views_left_out": 0}

    def step(self, images: Sequence[np.ndarray | None], times: Sequence[float | None] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One set: images per camera in rig order ([H, W, 3] uint8 BGR, None: absent) ->
        keypoints [C, 2, 21, 2] distorted pixels (hands left, right; NaN where missing) and
        confidence [C, 2, 21]. times: [C] each image's capture time, s (None: unknown, the
        tracks' boxes are then their last keypoints' alone)."""
        C = len(self.rig)
        if len(images) != C:
            raise ValueError(f"expected {C} images (one per camera, None where absent), got {len(images)}")
        if times is not None and len(times) != C:
            raise ValueError(f"expected {C} capture times (one per camera, None where absent), got {len(times)}")
        self._times = times if self.predict_boxes and times is not None else [None] * C
        hands = [[None, None] for _ in range(C)]
        for c, image in enumerate(images):
            if image is None:
                self._since_keyframe[c] = None
        images = self._round_robin(images)
        self._follow_tracks(images, hands)
        wrists, wrist_scores = self._start_tracks(images, hands)
        keypoints = np.full((C, 2, 21, 2), np.nan)
        confidence = np.zeros((C, 2, 21))
        for c in range(C):
            keypoint, score, handedness, _, _ = hand_arrays(hands[c])
            keep = resolve_shared_hands(keypoint[None], score[None], handedness[None], wrists[c][None], wrist_scores[c][None])[0]
            self.counts["shared_hands"] += int((~keep).sum())
            keypoint[~keep], score[~keep] = np.nan, 0.0
            keypoints[c], confidence[c] = keypoint, score
        if self.side_check:
            swap = harmonise_views(self.rig, keypoints[None], np.where(confidence >= self.min_confidence, confidence, 0.0)[None])[0]
            keypoints[swap] = keypoints[swap][:, ::-1]
            confidence[swap] = confidence[swap][:, ::-1]
            self.counts["views_swapped"] += int(swap.sum())
        drop_unconfident(keypoints, confidence, self.min_confidence)
        self.counts["sets"] += 1
        return keypoints, confidence

    @property
    def hands(self) -> tuple[HandSlot, ...]:
        """The slots of :meth:`frame`'s detections: the left and right hand."""
        return tuple(HandSlot(side) for side in HAND_SIDES)

    def frame(self, index: int, time: float, images: Sequence[np.ndarray | None], times: Sequence[float | None] | None = None) -> FrameDetections:
        """:meth:`step` as the frame ``index`` at ``time`` s of the rig's cameras; times: [C] each
        image's own capture time, s (None: ``time`` for every camera)."""
        keypoints, confidence = self.step(images, [time] * len(images) if times is None else times)
        return FrameDetections(index, time, keypoints, confidence, self.rig.names, self.hands)

    def _round_robin(self, images: Sequence[np.ndarray | None]) -> list[np.ndarray | None]:
        """``images`` with all but ``views_per_set`` of the present views left out (None), the
        views taken in turn from where the last set's ended."""
        C = len(images)
        present = [c for c in range(C) if images[c] is not None]
        if self.views_per_set is None or len(present) <= self.views_per_set:
            return list(images)
        taken = sorted(present, key=lambda c: (c - self._next_view) % C)[: self.views_per_set]
        self._next_view = (taken[-1] + 1) % C
        self.counts["views_left_out"] += len(present) - len(taken)
        return [images[c] if c in taken else None for c in range(C)]

    def _follow_tracks(self, images, hands) -> None:
        """Every live track one frame on, into ``hands`` [C][2]: the landmark tracks of all
        views in one batch (:func:`~handgraph.clients.frontend.tracking.update_landmark_trackers`,
        with ``batch_hands``), any others one by one. A track that fails ends, and its view is
        due a keyframe run in this set."""
        live = [(c, s, tracker) for c, image in enumerate(images) if image is not None for s, tracker in enumerate(self._tracks[c]) if tracker is not None]
        for c, _, tracker in live:
            self._predict(tracker, c)
        before = [getattr(tracker, "redetections", 0) for _, _, tracker in live]
        together = [k for k, (_, _, tracker) in enumerate(live) if self.batch_hands and isinstance(tracker, LandmarkTracker)]
        boxes = dict(zip(together, update_landmark_trackers([live[k][2] for k in together], [images[live[k][0]] for k in together])))
        for k, ((c, s, tracker), redetections) in enumerate(zip(live, before)):
            box = boxes[k] if k in boxes else tracker.update(images[c])
            self.counts["redetections"] += getattr(tracker, "redetections", 0) - redetections
            if box is None:
                self._tracks[c][s] = None
                self._since_keyframe[c] = None  # lost just now: re-detected in this set
                self.counts["tracks_ended"] += 1
                continue
            hand = getattr(tracker, "last", None)
            hands[c][s] = hand if hand is not None else self.front.hand(images[c], box)  # a tracker without keypoints

    def _predict(self, tracker: HandTracker, c: int) -> None:
        """Tell a landmark track view ``c``'s capture time in this set, where known (module docstring)."""
        if self._times[c] is not None and isinstance(tracker, LandmarkTracker):
            before = tracker.predictions
            tracker.predict(self._times[c])
            self.counts["predictions"] += tracker.predictions - before

    def _due(self, c: int) -> bool:
        """Whether view ``c``'s untracked hands get a keyframe run in this set (module docstring, 2)."""
        since = self._since_keyframe[c]
        return since is None or since + 1 >= self.redetect_every

    def _start_tracks(self, images, hands) -> tuple[np.ndarray, np.ndarray]:
        """Keyframes for the hands without a track (module docstring, 2); the body model's
        wrists [C, 2, 2] and their scores [C, 2] where it ran (NaN and 0 elsewhere)."""
        C = len(images)
        wrists, wrist_scores = np.full((C, 2, 2), np.nan), np.zeros((C, 2))
        views = [c for c, image in enumerate(images) if image is not None and None in self._tracks[c] and self._due(c)]
        for c, image in enumerate(images):
            if image is not None and self._since_keyframe[c] is not None:
                self._since_keyframe[c] += 1
        for c in views:
            self._since_keyframe[c] = 0
        if not views:
            return wrists, wrist_scores
        batch = [images[c] for c in views]
        poses = estimate_poses(self.front.pose, batch, detect_persons(self.front.person, batch))
        self.counts["body_runs"] += len(views)
        for c, pose in zip(views, poses):
            for s, seed in enumerate(body_seeds(self.front.pose, pose)):
                if seed is None:
                    continue
                wrists[c, s], wrist_scores[c, s] = seed.wrist, seed.wrist_score
                if self._tracks[c][s] is not None or seed.box is None or not seed.score > KEYFRAME_THRESHOLD:
                    continue
                tracker = self.front.new_tracker()
                self._predict(tracker, c)
                tracker.init(images[c], seed.box)
                self._tracks[c][s] = tracker
                self.counts["keyframes"] += 1
                hand = getattr(tracker, "last", None)
                hands[c][s] = hand if hand is not None else self.front.hand(images[c], seed.box)
        return wrists, wrist_scores


class CausalPeopleFrontEnd:
    """Every person of each view, one frame set at a time (``handgraph live --people N``): the
    offline several-people pass (:class:`~handgraph.clients.frontend.pipeline.PeopleFinder`),
    which already runs forward only, so each set's hands are what offline ``detect --people N``
    gives for that frame, given the same earlier frames. Its detections carry no identity
    (``assigned`` False) but each hand's ``view_track`` and ``body`` hints, in ``2 N`` slots
    per side (slot (side, k): a view's k-th hand of that side, by view_track), for the
    association (:class:`~handgraph.estimators.multiperson.AssociatingSmoother`)."""

    def __init__(self, front: FrontEnd, rig: Rig, people: int, *, min_confidence: float = DEFAULT_MIN_CONFIDENCE):
        if int(people) < 2:
            raise ValueError(f"people must be 2 or more (1: CausalFrontEnd), got {people}")
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
        self.rig, self.min_confidence = rig, float(min_confidence)
        self._finder = PeopleFinder(front, len(rig), int(people))
        # A view holds at most 2 N hands (people.py, 6), all of one side where the body model
        # swapped some: 2 N slots per side hold every one.
        self.hands = tuple(HandSlot(side, k) for side in HAND_SIDES for k in range(2 * int(people)))
        self.counts = {"sets": 0, "hands": 0, "most_people": 0}

    def frame(self, index: int, time: float, images: Sequence[np.ndarray | None]) -> FrameDetections:
        """images per camera in rig order ([H, W, 3] uint8 BGR, None: absent) -> the frame
        ``index`` at ``time`` s: keypoints [C, 4 N, 21, 2], confidence [C, 4 N, 21], view_track
        and body [C, 4 N] (-1: none)."""
        if len(images) != len(self.rig):
            raise ValueError(f"expected {len(self.rig)} images (one per camera, None where absent), got {len(images)}")
        found = self._finder.step(images)
        keypoints, confidence, view_track, body = people_arrays([found], len(self.rig), self.hands, self.min_confidence)
        self.counts["sets"] += 1
        self.counts["hands"] += int((confidence[0] > 0).any(axis=-1).sum())
        self.counts["most_people"] = self._finder.most_people
        return FrameDetections(index, time, keypoints[0], confidence[0], self.rig.names, self.hands, False, view_track[0], body[0])
