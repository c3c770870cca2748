"""Where live streams fit: each worker's measured load, and the placement of a new stream.

A worker serves its requests one at a time, so the streams pinned to it share one core: a
stream uses the fraction ``rate x service time`` of its worker, where the rate comes from its
frames' time stamps and the service time is what its worker's ``add_frames`` calls take per
frame (both exponentially weighted averages, so they follow a machine that gets busier). A
worker's utilisation is the sum over its streams. A new stream is placed where its expected
load keeps the utilisation below a target; until it has been measured, a stream is assumed to
cost a conservative prior (or more, if its first frames show more).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Weight of each new observation in the averages: they follow the last ~20 frames (under a
# second at 30 fps), so a machine that gets busy is seen before a stream's queue is long.
EWMA_WEIGHT = 0.05
# Frames a stream is served before its own figures replace the prior: one or two revision
# passes, so the average holds both kinds of frame.
MEASURED_AFTER = 30


def _average(current: float | None, value: float, count: int) -> float:
    """The running average after its ``count``-th value: the plain mean at first (so one slow
    first frame does not linger), then exponentially weighted."""
    if current is None:
        return value
    return current + max(EWMA_WEIGHT, 1.0 / count) * (value - current)


@dataclass(eq=False)
class StreamLoad:
    """One live stream's demand on its worker."""

    service_s: float | None = None  # worker time per frame
    interval_s: float | None = None  # time between frames, from their time stamps
    served: int = 0  # frames served so far
    _intervals: int = 0
    _requests: int = 0
    _last_time: float | None = None

    def arrived(self, time: float) -> None:
        """A frame stamped ``time`` (seconds) was accepted: every accepted frame counts, skipped
        or not, since skipping is what the stream would cost without it."""
        if self._last_time is not None and time > self._last_time:
            self._intervals += 1
            self.interval_s = _average(self.interval_s, time - self._last_time, self._intervals)
        self._last_time = time

    def observe(self, frames: int, seconds: float) -> None:
        """The worker took ``seconds`` to serve ``frames`` of this stream in one request."""
        if frames:
            self._requests += 1
            self.service_s = _average(self.service_s, seconds / frames, self._requests)
            self.served += frames

    def utilisation(self, prior: float) -> float:
        """The fraction of its worker this stream uses: until it has been measured, ``prior``
        or what it has shown so far if that is more (a stream that is heavy from its first
        frames, or skipping, counts as heavy at once)."""
        if self.service_s is None or not self.interval_s:
            return prior
        measured = self.service_s / self.interval_s
        return measured if self.served >= MEASURED_AFTER else max(prior, measured)


@dataclass(eq=False)
class WorkerLoad:
    """The live streams pinned to one worker, by stream key."""

    streams: dict = field(default_factory=dict)

    def utilisation(self, prior: float) -> float:
        return sum(load.utilisation(prior) for load in self.streams.values())

    def observe(self, key, frames: int, seconds: float) -> None:
        load = self.streams.get(key)
        if load is not None:  # only live streams count; a batch solve or a closed stream does not
            load.observe(frames, seconds)

    def remove(self, key, load: StreamLoad) -> None:
        if self.streams.get(key) is load:
            del self.streams[key]


def place(loads: list[WorkerLoad], current: int, prior: float, target: float) -> int | None:
    """The worker for a new stream whose session is on ``current``: that one if the stream fits
    below ``target`` there (no move), else the least utilised one where it fits, else None."""
    utilisation = [load.utilisation(prior) for load in loads]
    if utilisation[current] + prior < target:
        return current
    fits = [i for i, used in enumerate(utilisation) if used + prior < target]
    return min(fits, key=lambda i: (utilisation[i], i)) if fits else None
