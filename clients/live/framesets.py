"""Frame sets: the cameras' frames of one instant, grouped by capture time.

:func:`group_frames` is the rule, a pure function: the set's time is the median of the frames'
capture times, and a camera's frame belongs to the set when it lies within half a frame period
of it (the nearest frame of a camera at its rate always does, unless that camera lags); the
others are absent from the set. The median, not the mean or the newest, so that one late camera
cannot pull the set away from the rest. Each member's skew (its time minus the set's) is kept.

:class:`FrameSetGrouper` forms sets from the readers' newest frames: once a camera has a frame
newer than the last set's, it waits at most half a period for the others' new frames (a camera
that stalls holds the set up no longer than that; one whose reader is busy grabbing or
converting a frame, up to DELIVERING_PERIODS periods), then groups what it has; a camera that has
not delivered a new frame since the last set is absent, never repeated. A frame left out of a
set because it is half a period ahead of it waits for the next set; one as far behind is dropped.
A frame a camera grabbed but never delivered (not converted while the front end was busy:
sources.py, or superseded on the board before the grouper saw it) is an instant no set was
formed of: each set says how many such sets were skipped before it (the fewest frames any of
its cameras skipped), and its index counts them. Sets are formed only while the front end wants
one (the board's :class:`~.sources.Demand`). :class:`LatestSlot` is
the one-place mailbox between the grouper and the front end: a set put while the previous one
still waits replaces it (newest wins) and counts as dropped, so latency stays bounded by one
front-end step and memory holds at most one waiting set.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .sources import FrameBoard, TimedFrame

__all__ = ["DELIVERING_PERIODS", "FrameSet", "FrameSetGrouper", "LatestSlot", "group_frames"]

DELIVERING_PERIODS = 5  # the longest a set waits for a frame a reader is busy with, in frame periods


@dataclass(frozen=True, eq=False)
class FrameSet:
    """One instant of every camera. index: sets grouped before this one (so a dropped set is a
    gap). time: the set's capture time (monotonic s). frames: per camera, in rig order, its
    TimedFrame or None (absent). skew: [C] s, each member's capture time minus ``time`` (NaN
    where absent). skipped: the sets not formed just before this one (module docstring)."""

    index: int
    time: float
    frames: tuple[TimedFrame | None, ...]
    skew: np.ndarray
    skipped: int = 0

    @property
    def images(self) -> list[np.ndarray | None]:
        return [None if frame is None else frame.image for frame in self.frames]


def group_frames(frames: Sequence[TimedFrame | None], period_s: float) -> tuple[float, list[TimedFrame | None], np.ndarray]:
    """The set of ``frames`` (one candidate per camera, None: none): (time, members, skew [C]).

    time: the median capture time of the candidates; members: the candidates within half of
    ``period_s`` of it (the others None); skew: member time minus set time, NaN for non-members.
    ValueError when no candidate is given.
    """
    times = np.array([np.nan if frame is None else frame.time for frame in frames], dtype=np.float64)
    if not np.isfinite(times).any():
        raise ValueError("group_frames: no camera has a frame")
    reference = float(np.median(times[np.isfinite(times)]))
    skew = times - reference
    # A frame exactly half a period away still belongs (times are floats: allow rounding).
    inside = np.abs(np.nan_to_num(skew, nan=np.inf)) <= period_s / 2 * (1 + 1e-9)
    members = [frame if keep else None for frame, keep in zip(frames, inside)]
    return reference, members, np.where(inside, skew, np.nan)


class FrameSetGrouper:
    """Frame sets from the newest frames on ``board`` (module docstring), ``period_s`` apart."""

    def __init__(self, board: FrameBoard, period_s: float):
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.board, self.period_s = board, float(period_s)
        self._used = [-1] * len(board.frames)  # per camera, the index of the last frame put in a set
        self._last_time = -math.inf  # the last set's time
        self.sets = 0

    def _fresh(self) -> list[bool]:
        return [frame is not None and frame.index > used for frame, used in zip(self.board.frames, self._used)]

    def next_set(self, stop: threading.Event, timeout: float | None = None) -> FrameSet | None:
        """The next set; None once every camera has ended (and nothing new is left), when
        ``stop`` is set, or after ``timeout`` seconds without any new frame. Frames that would
        make a set no later than the last one (a lagging camera's frame, come after its set was
        formed without it) are dropped: the 3D stage takes frames in time order."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            candidates = self._candidates(stop, deadline)
            if candidates is None:
                return None
            set_time, members, skew = group_frames(candidates, self.period_s)
            if set_time > self._last_time:
                break
            for c, candidate in enumerate(candidates):
                if candidate is not None and candidate.time <= self._last_time:
                    self._used[c] = candidate.index
        # The fewest frames a member skipped: a camera left out of the last set (a period ahead
        # of it) skipped one more than the instants between the two sets.
        skipped = max(0, min((member.index - self._used[c] - 1 for c, member in enumerate(members) if member is not None), default=0))
        for c, (candidate, member) in enumerate(zip(candidates, members)):
            # A member is used; a frame too far behind the set is dropped (its camera lags: its
            # next frame may fit the next set); one too far ahead waits for the next set.
            if member is not None or (candidate is not None and candidate.time < set_time):
                self._used[c] = candidate.index
        self.sets += skipped + 1
        self._last_time = set_time
        return FrameSet(self.sets - 1, set_time, tuple(members), skew, skipped)

    def _candidates(self, stop: threading.Event, deadline: float | None) -> list[TimedFrame | None] | None:
        """Per camera its new frame or None, once some camera has one (None: as next_set)."""
        board = self.board
        with board.condition:
            # Only while a set is wanted (sources.Demand): a frame published as the last set was
            # formed (a camera a period ahead of it) would otherwise make a set of its own, of
            # one camera, that the front end takes stale once done with the last.
            while not (board.demand.wanted and any(self._fresh())):
                if stop.is_set() or all(board.ended):
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                board.condition.wait(0.1 if left is None else min(left, 0.1))  # polls ``stop``
            # Wait for the other live cameras' new frames, at most half a period; for a frame a
            # reader is grabbing or converting now (sources.FrameBoard.deliver), until it comes,
            # at most DELIVERING_PERIODS periods (under load, decoding and converting take
            # longer than half a period).
            started = time.monotonic()
            while not all(fresh or ended for fresh, ended in zip(self._fresh(), board.ended)):
                busy = any(d and not f and not e for d, f, e in zip(board.delivering, self._fresh(), board.ended))
                left = started + self.period_s * (DELIVERING_PERIODS if busy else 0.5) - time.monotonic()
                if left <= 0 or stop.is_set():
                    break
                board.condition.wait(left)
            return [frame if new else None for frame, new in zip(board.frames, self._fresh())]


class LatestSlot:
    """A mailbox of one item: :meth:`put` replaces a waiting item (newest wins) and says so;
    :meth:`get` waits for one. :meth:`close` ends the getters' wait once the slot is empty."""

    def __init__(self):
        self._condition = threading.Condition()
        self._item = None
        self._full = False
        self._closed = False

    def put(self, item) -> bool:
        """Store ``item``; True when it replaced one nobody took (a drop)."""
        with self._condition:
            dropped = self._full
            self._item, self._full = item, True
            self._condition.notify_all()
            return dropped

    def close(self) -> None:
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    def get(self, timeout: float | None = None):
        """The item (the slot is then empty); None once closed and empty, or after ``timeout``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._condition:
            while not self._full:
                if self._closed:
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._condition.wait(left)
            item, self._item, self._full = self._item, None, False
            return item
