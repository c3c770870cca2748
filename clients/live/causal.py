"""The causal front end: each frame set's 2D hands from that set and the past only.

The offline front end (:mod:`handgraph.clients.frontend.pipeline`) sees the whole clip: it runs
the body model on every frame, picks the best keyframes and tracks forward and backward. Live,
there is no future, so per camera and hand (the subject's left or right):

1. a hand with a track goes on with it: the tracker (the landmark tracker by default, with its
   palm re-detection near the last box) gives this frame's box and keypoints;
2. a hand without one (at the start, or because its track failed just now or earlier) needs a
   keyframe: the person detector and body model run on that view (all such views of the set as
   one batch), and where the hand's keyframe score is above the published threshold (0.3) and
   its joints place a box, a new track starts there, at once, on this same frame. A track that
   fails is so re-detected in the frame it fails in. The body model runs only where a hand
   needs it, so a set whose hands are all tracked costs the hand model alone.

Then, as offline: a hand claimed by both of a view's tracks keeps one side
(:func:`~handgraph.clients.frontend.sides.resolve_shared_hands`, with the body model's wrists
where it ran on this frame), a view whose two sides disagree with three or more other views is
swapped (:func:`~handgraph.clients.frontend.sides.harmonise_views`), and joints under
``min_confidence`` are dropped. A camera absent from a set loses its tracks (the hand will have
moved): it starts again from a keyframe when it is back.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from handgraph.clients.frontend.pipeline import (
    DEFAULT_MIN_CONFIDENCE,
    FrontEnd,
    body_seeds,
    detect_persons,
    drop_unconfident,
    estimate_poses,
    hand_arrays,
)
from handgraph.clients.frontend.sides import harmonise_views, resolve_shared_hands
from handgraph.clients.frontend.stages import HandBox, HandTracker, PersonBox
from handgraph.clients.frontend.tracking import KEYFRAME_THRESHOLD
from handgraph.estimators.camera import Rig

__all__ = ["CausalFrontEnd", "warm_up"]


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


class CausalFrontEnd:
    """The front end ``front`` run one frame set at a time (module docstring), for ``rig``'s
    cameras in its order (the rig as the sources record: sizes fitted)."""

    def __init__(self, front: FrontEnd, rig: Rig, *, min_confidence: float = DEFAULT_MIN_CONFIDENCE, side_check: bool = True):
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
        self.front, self.rig = front, rig
        self.min_confidence, self.side_check = float(min_confidence), side_check
        self._tracks: list[list[HandTracker | None]] = [[None, None] for _ in rig.cameras]
        self.counts = {"sets": 0, "body_runs": 0, "keyframes": 0, "tracks_ended": 0, "redetections": 0, "shared_hands": 0, "views_swapped": 0}

    def step(self, images: Sequence[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        """One set: images per camera in rig order ([H, W, 3] uint8 BGR, None: absent) ->
        keypoints [C, 2, 21, 2] distorted pixels (hands left, right; NaN where missing) and
        confidence [C, 2, 21]."""
        C = len(self.rig)
        if len(images) != C:
            raise ValueError(f"expected {C} images (one per camera, None where absent), got {len(images)}")
        hands = [[None, None] for _ in range(C)]
        for c, image in enumerate(images):
            if image is None:
                self._tracks[c] = [None, None]
                continue
            for s, tracker in enumerate(self._tracks[c]):
                if tracker is not None:
                    hands[c][s] = self._follow(c, s, tracker, image)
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

    def _follow(self, c: int, s: int, tracker: HandTracker, image: np.ndarray):
        """This frame's hand of a live track, or None where the track fails (it ends)."""
        before = getattr(tracker, "redetections", 0)
        box = tracker.update(image)
        self.counts["redetections"] += getattr(tracker, "redetections", 0) - before
        if box is None:
            self._tracks[c][s] = None
            self.counts["tracks_ended"] += 1
            return None
        hand = getattr(tracker, "last", None)
        return hand if hand is not None else self.front.hand(image, box)  # a tracker without keypoints

    def _start_tracks(self, images, hands) -> tuple[np.ndarray, np.ndarray]:
        """Keyframes for the hands without a track (module docstring, 2); the body model's
        wrists [C, 2, 2] and their scores [C, 2] where it ran (NaN and 0 elsewhere)."""
        C = len(images)
        wrists, wrist_scores = np.full((C, 2, 2), np.nan), np.zeros((C, 2))
        views = [c for c, image in enumerate(images) if image is not None and None in self._tracks[c]]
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
                tracker.init(images[c], seed.box)
                self._tracks[c][s] = tracker
                self.counts["keyframes"] += 1
                hand = getattr(tracker, "last", None)
                hands[c][s] = hand if hand is not None else self.front.hand(images[c], seed.box)
        return wrists, wrist_scores
