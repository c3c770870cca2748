"""Per-camera 2D hand tracks: the same hand in consecutive frames of one view keeps one id.

This is the ``view_track`` hint of unassigned detections (docs/formats.md, "Several people"):
an id that means something within one camera only. :class:`ViewTracker` matches each frame's
hands to the view's live tracks with the Hungarian algorithm on a keypoint distance:

- cost: the median distance between corresponding joints (those placed in both), over the
  larger hand's size (its joints' largest extent), the measure of :func:`.sides.same_hand`;
  a track's last keypoints are moved by its last velocity (pixels a frame) to where it should be;
- gate: a pair costs at most ``gate`` (0.5 hand sizes), plus ``miss_growth`` (0.25) for every
  frame the track was not seen, since a hand unseen moves farther from its last place;
- a track unseen for more than ``max_miss`` frames (5) ends; a hand matched to no track starts a
  new one. Ids count up from 0 per camera and are never reused.

Sides play no part: the hand model swaps them, and the id must not swap with them.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["ViewTracker", "hand_distance"]

GATE = 0.5  # hand sizes between a track's predicted and a hand's keypoints, at most
MISS_GROWTH = 0.25  # hand sizes more allowed for each frame a track was not seen
MAX_MISS = 5  # frames a track may go unseen and keep its id


def hand_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Median joint distance over the larger hand's size, for every pair.

    a: [N, 21, 2], b: [M, 21, 2] pixels (NaN: missing) -> [N, M] (inf where no joint is placed
    in both).
    """
    a, b = np.asarray(a, dtype=np.float64)[:, None], np.asarray(b, dtype=np.float64)[None]
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: hands without joints
        distance = np.nanmedian(np.linalg.norm(a - b, axis=-1), axis=-1)
        size_a = np.nanmax(np.nanmax(a, axis=-2) - np.nanmin(a, axis=-2), axis=-1)
        size_b = np.nanmax(np.nanmax(b, axis=-2) - np.nanmin(b, axis=-2), axis=-1)
        size = np.fmax(size_a, size_b)
    cost = distance / np.where(size > 0, size, np.nan)
    return np.nan_to_num(cost, nan=np.inf)


@dataclass
class _Track:
    id: int
    keypoints: np.ndarray  # [21, 2] where it was last seen
    velocity: np.ndarray  # [21, 2] pixels a frame, from its last two consecutive sightings
    missed: int = 0  # frames since it was last seen

    def predicted(self) -> np.ndarray:
        return self.keypoints + (self.missed + 1) * self.velocity


class ViewTracker:
    """Ids for one camera's hands, frame after frame (module docstring).

    Call :meth:`update` once per frame, in order, also for frames with no hand.
    """

    def __init__(self, *, gate: float = GATE, miss_growth: float = MISS_GROWTH, max_miss: int = MAX_MISS) -> None:
        if gate <= 0 or miss_growth < 0 or max_miss < 0:
            raise ValueError(f"gate must be positive, miss_growth and max_miss non-negative; got {gate}, {miss_growth}, {max_miss}")
        self.gate, self.miss_growth, self.max_miss = float(gate), float(miss_growth), int(max_miss)
        self._tracks: list[_Track] = []
        self._next_id = 0

    def update(self, keypoints: np.ndarray) -> np.ndarray:
        """keypoints: [N, 21, 2] this frame's hands in this view (pixels, NaN: missing joint)
        -> [N] int64 their track ids."""
        keypoints = np.asarray(keypoints, dtype=np.float64).reshape(-1, 21, 2)
        ids = np.full(len(keypoints), -1, dtype=np.int64)
        matched: set[int] = set()
        if self._tracks and len(keypoints):
            predicted = np.stack([track.predicted() for track in self._tracks])
            cost = hand_distance(predicted, keypoints)  # [tracks, hands]
            allowed = np.array([self.gate + self.miss_growth * track.missed for track in self._tracks])[:, None]
            cost = np.where(cost <= allowed, cost, 1e9)
            for row, column in zip(*linear_sum_assignment(cost)):
                if cost[row, column] < 1e9:
                    track = self._tracks[row]
                    seen = keypoints[column]
                    # A velocity only from consecutive frames: after a miss, the step is not one frame's.
                    step = seen - track.keypoints if track.missed == 0 else np.zeros_like(seen)
                    track.velocity = np.nan_to_num(step)
                    track.keypoints = np.where(np.isfinite(seen), seen, track.keypoints)
                    track.missed = 0
                    ids[column] = track.id
                    matched.add(row)
        survivors = []
        for row, track in enumerate(self._tracks):
            if row not in matched:
                track.missed += 1
            if track.missed <= self.max_miss:
                survivors.append(track)
        self._tracks = survivors
        for column in np.flatnonzero(ids < 0):
            ids[column] = self._next_id
            self._tracks.append(_Track(self._next_id, keypoints[column].copy(), np.zeros((21, 2))))
            self._next_id += 1
        return ids
