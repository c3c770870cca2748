"""The live figures: what a live run has done so far, readable from any thread.

:class:`LiveFigures` is written by the run's threads (sets grouped and dropped, 3D results and
their latency from capture, revisions) and read with :meth:`LiveFigures.snapshot`, a plain dict
that the periodic report prints and that a browser view can serve as JSON. Rates and
percentiles are over recent windows (bounded deques), so memory stays flat however long the
run goes and the figures follow the run as it changes.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["LATENCY_WINDOW", "RATE_WINDOW_S", "LiveFigures", "format_figures"]

LATENCY_WINDOW = 1000  # results whose latency the percentiles cover (the last ones)
SKEW_WINDOW = 1000  # sets whose skew the per-camera figures cover
RATE_WINDOW_S = 10.0  # seconds over which frames per second are counted


def _percentiles_ms(values, quantiles=(50, 99)) -> dict:
    if not values:
        return {f"p{q}": None for q in quantiles} | {"max": None}
    array = np.asarray(values, dtype=np.float64) * 1000.0
    return {f"p{q}": round(float(np.percentile(array, q)), 2) for q in quantiles} | {"max": round(float(array.max()), 2)}


class LiveFigures:
    """Counts and recent figures of one live run (module docstring). ``cameras``: the names, in
    rig order; ``camera_stats``: returns each camera reader's own figures (see
    :meth:`~.sources.CameraReader.stats`), merged into the snapshot."""

    def __init__(self, cameras: Sequence[str], camera_stats: Callable[[], list[dict]] | None = None, clock=time.monotonic):
        self.cameras = tuple(cameras)
        self._camera_stats = camera_stats
        self._clock = clock
        self._lock = threading.Lock()
        self._started = clock()
        self.sets_grouped = 0
        self.sets_dropped = 0
        self.sets_detected = 0
        self.results = 0
        self.revisions = 0
        self.pending_max = 0  # the most sets at once taken in (grouped, not dropped) and not yet in 3D
        self._latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._result_times: deque[float] = deque()
        self._skews = [deque(maxlen=SKEW_WINDOW) for _ in self.cameras]
        self._missing = [0] * len(self.cameras)
        self.front_end: dict = {}
        self.remote: dict = {}

    # -- written by the run -----------------------------------------------------------------

    def set_grouped(self, skew: np.ndarray) -> None:
        """A frame set was formed; skew [C] s (NaN: the camera is absent from it)."""
        with self._lock:
            self.sets_grouped += 1
            self.pending_max = max(self.pending_max, self.sets_grouped - self.sets_dropped - self.results)
            for c, value in enumerate(np.asarray(skew, dtype=np.float64)):
                if np.isfinite(value):
                    self._skews[c].append(abs(float(value)))
                else:
                    self._missing[c] += 1

    def set_dropped(self) -> None:
        """A set was replaced in the slot before the front end took it."""
        with self._lock:
            self.sets_dropped += 1

    def sets_skipped(self, count: int) -> None:
        """``count`` instants no set was formed of (framesets.FrameSet.skipped: their frames were
        not converted while the front end was busy): grouped, and dropped."""
        with self._lock:
            self.sets_grouped += count
            self.sets_dropped += count

    def set_detected(self, front_end: dict) -> None:
        """The front end has a set's 2D hands; ``front_end``: its counts so far."""
        with self._lock:
            self.sets_detected += 1
            self.front_end = dict(front_end)

    def result(self, latency_s: float) -> None:
        """A frame set's 3D result, ``latency_s`` after its capture."""
        now = self._clock()
        with self._lock:
            self.results += 1
            self._latencies.append(float(latency_s))
            self._result_times.append(now)
            while self._result_times and self._result_times[0] < now - RATE_WINDOW_S:
                self._result_times.popleft()

    def revision(self) -> None:
        with self._lock:
            self.revisions += 1

    def remote_state(self, **figures) -> None:
        """The server stream's own figures (reconnects, frames the server skipped)."""
        with self._lock:
            self.remote.update(figures)

    # -- read by anyone ---------------------------------------------------------------------

    def snapshot(self) -> dict:
        """The figures now, as a dict of plain values (JSON-ready): elapsed_s, sets grouped,
        dropped (newest wins), detected (2D) and estimated (3D results), frames_per_s (3D
        results over the last RATE_WINDOW_S), latency_ms from capture to 3D result (p50, p99,
        max over the last LATENCY_WINDOW results), revisions, pending_max (the most sets held at once
        between grouping and their 3D result: bounded by the queues, whatever the load), and per camera its reader's
        figures with skew_ms (|frame time - set time|: p50, p99, max) and the sets it missed."""
        now = self._clock()
        cameras = self._camera_stats() if self._camera_stats is not None else [{"name": name} for name in self.cameras]
        with self._lock:
            elapsed = now - self._started
            window = min(RATE_WINDOW_S, elapsed)
            recent = sum(1 for t in self._result_times if t >= now - RATE_WINDOW_S)
            per_camera = [
                {**stats, "skew_ms": _percentiles_ms(list(self._skews[c])), "missing_sets": self._missing[c]}
                for c, stats in enumerate(cameras)
            ]
            return {
                "elapsed_s": round(elapsed, 3),
                "sets_grouped": self.sets_grouped,
                "sets_dropped": self.sets_dropped,
                "sets_detected": self.sets_detected,
                "sets_estimated": self.results,
                "frames_per_s": round(recent / window, 3) if window > 0 else None,
                "latency_ms": _percentiles_ms(list(self._latencies)),
                "revisions": self.revisions,
                "pending_max": self.pending_max,
                "cameras": per_camera,
                "front_end": dict(self.front_end),
                "remote": dict(self.remote),
            }


def format_figures(snapshot: dict) -> str:
    """One line of a snapshot, for the periodic report."""
    latency = snapshot["latency_ms"]
    fps = snapshot["frames_per_s"]
    show = lambda v: "-" if v is None else f"{v:.0f}"
    show_ms = lambda v: "-" if v is None else f"{v:.1f}"
    cameras = ", ".join(
        f"{c['name']} {c.get('state', '?')} skew {show_ms(c['skew_ms']['p50'])} ms"
        + (f" reconnects {c['reconnects']}" if c.get("reconnects") else "")
        for c in snapshot["cameras"]
    )
    return (
        f"{snapshot['elapsed_s']:.1f} s: {snapshot['sets_estimated']} sets in 3D, "
        f"{'-' if fps is None else f'{fps:.1f}'} sets/s, latency p50 {show(latency['p50'])} ms p99 {show(latency['p99'])} ms, "
        f"dropped {snapshot['sets_dropped']} of {snapshot['sets_grouped']}, revisions {snapshot['revisions']}; {cameras}"
    )
