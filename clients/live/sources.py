"""Camera sources for live capture: one reader thread per camera that keeps only its newest frame.

A source is named on the command line as a device (``/dev/video0`` or an index such as ``0``),
a network stream (``rtsp://...``, ``http://...``: OpenCV's FFmpeg backend) or a video file.
A file is read as fast as it decodes, or with ``realtime`` at its own frame rate, as a camera
would deliver it (for tests and replays); either way its end is the camera's end.

Each :class:`CameraReader` runs a supervisor thread and, per connection, a thread that reads
frames. The newest frame (with its capture time) is published on a :class:`FrameBoard` shared
by all cameras; older frames are dropped, so a slow consumer never makes a reader queue up.
A connection that fails to open, loses its stream, or delivers nothing for ``stall_s`` (a
stalled read cannot be interrupted: its thread is abandoned and its late frames ignored) is
replaced after an exponential backoff whose delay is bounded (:func:`backoff_delay`), while the
other cameras go on. Capture times are ``time.monotonic()`` seconds: a device's or stream's
frame is stamped when it arrives, a real-time file's frame with the time it was due.

Frames are converted only when wanted. Every frame is grabbed (demuxed and decoded: video
codecs need each frame to reach the next), but OpenCV's retrieve() (the conversion to BGR and
the copy, 40 % of a 1080p frame's decoding) runs only while the board's :class:`Demand` says
the front end wants a set: a frame grabbed while it is busy with one is left unconverted, and
converted at once if it is still its camera's newest when the front end asks (a file waiting
for its next frame's time), else superseded (a device blocks in grab() until its next frame,
which is then converted). A frame never converted is a frame set not formed, counted as
dropped (framesets.py). A board nobody asks of (the default: always wanted) converts every frame.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from handgraph.clients.frontend.errors import FrontEndInputError

__all__ = [
    "BACKOFF_BASE_S",
    "BACKOFF_MAX_S",
    "STALL_S",
    "Capture",
    "CameraReader",
    "Demand",
    "FrameBoard",
    "ReplayClock",
    "SourceEnded",
    "SourceError",
    "TimedFrame",
    "backoff_delay",
    "open_source",
    "parse_source",
]

BACKOFF_BASE_S = 0.1  # the first reconnect waits this long, each next one twice as long ...
BACKOFF_MAX_S = 5.0  # ... up to this
STALL_S = 2.0  # a connection that delivers no frame for this long is replaced
_URL_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://")


class SourceError(FrontEndInputError):
    """A camera source that cannot be used as given (a file that does not exist, a bad name)."""


class SourceEnded(Exception):
    """The source has no more frames and never will (the end of a file): no reconnect."""


@dataclass(frozen=True, eq=False)
class TimedFrame:
    """One camera frame. image: [H, W, 3] uint8 BGR. time: capture time, ``time.monotonic()``
    seconds. index: the reader's count of frames grabbed before this one (all connections; those
    never converted included, so a gap is frames no set was formed of)."""

    image: np.ndarray
    time: float
    index: int

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) px."""
        return int(self.image.shape[1]), int(self.image.shape[0])


class Capture(Protocol):
    """One open connection to a camera (what :func:`open_source` gives).

    :meth:`read` is all a capture needs; one that also has ``due``, ``grab`` and ``retrieve``
    (:class:`LazyCapture`: this module's) is read in two steps, converting only the frames wanted
    (module docstring)."""

    fps: float | None  # the frame rate the source states, None where it states none

    def read(self) -> tuple[np.ndarray, float] | None:
        """The next frame and its capture time; None when the connection is lost (reconnect);
        raises SourceEnded at the source's definite end."""

    def close(self) -> None: ...


class LazyCapture(Capture, Protocol):
    """A capture whose frames are grabbed and converted apart (read() is both, with the wait)."""

    def due(self) -> float | None:
        """When the next frame is due (``time.monotonic()`` s); None: whenever grab() is called."""

    def grab(self) -> float | None:
        """Grab (decode) the next frame without converting it; its capture time, None when the
        connection is lost; raises SourceEnded at the source's definite end."""

    def retrieve(self) -> np.ndarray:
        """The last grabbed frame, [H, W, 3] uint8 BGR; OSError where it cannot be converted."""


def _is_lazy(capture) -> bool:
    return all(callable(getattr(capture, name, None)) for name in ("due", "grab", "retrieve"))


def backoff_delay(attempt: int, base_s: float = BACKOFF_BASE_S, max_s: float = BACKOFF_MAX_S) -> float:
    """Seconds to wait before reconnect ``attempt`` (1, 2, ...): base, 2 base, 4 base, ... <= max."""
    return min(max_s, base_s * 2 ** max(0, attempt - 1))


# ---------------------------------------------------------------------------------------------
# OpenCV sources


class _OpenCVCapture:
    """A device or a network stream: frames as they arrive, stamped on arrival."""

    def __init__(self, target: int | str, backend: int):
        self._capture = cv2.VideoCapture(target, backend)
        if not self._capture.isOpened():
            self._capture.release()
            raise OSError(f"cannot open {target!r}")
        fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.fps = fps if math.isfinite(fps) and 0 < fps < 1000 else None

    def read(self) -> tuple[np.ndarray, float] | None:
        ok, image = self._capture.read()
        return (image, time.monotonic()) if ok else None

    def due(self) -> None:
        return None  # grab() waits for the device's next frame

    def grab(self) -> float | None:
        return time.monotonic() if self._capture.grab() else None

    def retrieve(self) -> np.ndarray:
        return _retrieved(self._capture, "the camera")

    def close(self) -> None:
        self._capture.release()


def _retrieved(capture, what: str) -> np.ndarray:
    ok, image = capture.retrieve()
    if not ok:
        raise OSError(f"{what}: the frame grabbed could not be converted")
    return image


class _FileCapture:
    """A video file; with ``realtime``, frame i is given at start + i / fps (the wait is on
    ``stop``, so a stopping reader does not sit out a frame period), stamped with that time;
    where decoding falls behind the file's rate, frames come as fast as they decode, each
    stamped when decoded (skipping frames would cost a decode each all the same: video codecs
    decode every frame to reach the next). ``fps`` overrides the file's rate (a replay slowed
    down, for one).
    ``clock``: shared by the files of one replay, so that their frame i is due at one time.
    ``loop``: at the end, start again from the first frame, times going on (soak runs, demos)."""

    def __init__(self, path: Path, realtime: bool, fps: float | None, stop: threading.Event, clock: ReplayClock | None = None, loop: bool = False):
        self._path, self._capture = path, self._open(path)
        stated = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.fps = fps or (stated if math.isfinite(stated) and stated > 0 else None)
        if realtime and self.fps is None:
            self._capture.release()
            raise SourceError(f"{path}: the video states no frame rate, so it cannot be played in real time")
        self._realtime, self._stop, self._loop = realtime, stop, loop
        self._next = 0  # frames given so far (all loops)
        self._in_file = 0  # of them, in this pass over the file
        self._start = clock.start() if clock is not None else time.monotonic()

    @staticmethod
    def _open(path: Path):
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            capture.release()
            raise OSError(f"{path}: cannot be opened as a video")
        return capture

    def _advance(self) -> None:
        """Grab the next frame, going round at the end when looping."""
        for attempt in range(2):
            if self._capture.grab():
                self._next += 1
                self._in_file += 1
                return
            if not self._loop or attempt or self._in_file == 0:
                break
            self._capture.release()
            self._capture, self._in_file = self._open(self._path), 0
        raise SourceEnded(f"{self._path} ended after {self._in_file} frames")

    def due(self) -> float | None:
        return self._start + self._next / self.fps if self._realtime else None

    def grab(self) -> float:
        due = self.due()
        self._advance()
        decoded = time.monotonic()
        # A frame decoded more than a period after it was due (decoding is slower than the
        # file's rate) was not there to capture any earlier: it is stamped when it is.
        return due if due is not None and decoded - due <= 1.0 / self.fps else decoded

    def retrieve(self) -> np.ndarray:
        return _retrieved(self._capture, str(self._path))

    def read(self) -> tuple[np.ndarray, float] | None:
        due = self.due()
        if due is not None:
            self._stop.wait(max(0.0, due - time.monotonic()))
        captured = self.grab()
        return self.retrieve(), captured

    def close(self) -> None:
        self._capture.release()


class ReplayClock:
    """The common start of the video files replayed together: the first file opened sets it,
    the others' frame i is due at the same time as its frame i (the files play in sync)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._start: float | None = None

    def start(self) -> float:
        with self._lock:
            if self._start is None:
                self._start = time.monotonic()
            return self._start


def parse_source(text: str) -> tuple[str, int | str]:
    """What a ``--cameras`` entry names: ("device", index or /dev path), ("stream", url) or
    ("file", path). SourceError for an empty name or a file that does not exist."""
    text = str(text).strip()
    if not text:
        raise SourceError("cameras: an empty source name; give a device (/dev/video0 or 0), a stream URL or a video file", "cameras")
    if text.isdigit():
        return "device", int(text)
    if text.startswith("/dev/"):
        return "device", text
    if text.lower().startswith(_URL_SCHEMES):
        return "stream", text
    if not Path(text).is_file():
        raise SourceError(f"{text}: no such video file (a source is a device such as /dev/video0 or 0, a stream URL or a video file)")
    return "file", text


def open_source(
    text: str, *, realtime: bool = False, fps: float | None = None, clock: ReplayClock | None = None, loop: bool = False
) -> Callable[[threading.Event], Capture]:
    """A function that opens one connection to the source ``text`` (see :func:`parse_source`),
    given the reader's stop event; it raises OSError where the source cannot be opened now.
    realtime, fps, clock, loop: for files only (:class:`_FileCapture`)."""
    kind, target = parse_source(text)
    if kind == "file":
        return lambda stop: _FileCapture(Path(target), realtime, fps, stop, clock, loop)
    backend = cv2.CAP_FFMPEG if kind == "stream" else cv2.CAP_ANY
    return lambda stop: _OpenCVCapture(target, backend)


# ---------------------------------------------------------------------------------------------
# The readers


class Demand:
    """Whether the front end wants a frame set now (module docstring): :meth:`ask` when it waits
    for one, :meth:`met` once one is on its way; the readers convert frames only while it is
    wanted. Wanted from the start, so a board nobody asks of converts every frame."""

    def __init__(self):
        self._condition = threading.Condition()
        self._wanted = True

    @property
    def wanted(self) -> bool:
        return self._wanted

    def ask(self) -> None:
        with self._condition:
            self._wanted = True
            self._condition.notify_all()

    def met(self) -> None:
        with self._condition:
            self._wanted = False

    def wait(self, until: float, stop: threading.Event) -> bool:
        """Wait until a set is wanted, ``stop`` is set (see :meth:`wake`) or ``until``
        (monotonic s) has come; whether one is wanted."""
        with self._condition:
            while not self._wanted and not stop.is_set():
                left = until - time.monotonic()
                if left <= 0:
                    break
                self._condition.wait(left)
            return self._wanted

    def wake(self) -> None:
        """Make the waiters look at their stop events."""
        with self._condition:
            self._condition.notify_all()


class FrameBoard:
    """The newest frame of every camera, and one condition that a reader notifies whenever it
    publishes a frame or changes state (so a consumer waits on all cameras at once); ``demand``:
    whether the readers convert their frames (:class:`Demand`)."""

    def __init__(self, cameras: int):
        self.condition = threading.Condition()
        self.frames: list[TimedFrame | None] = [None] * cameras
        self.ended = [False] * cameras
        self.delivering = [False] * cameras  # a lazy reader grabbing or converting a frame
        self.demand = Demand()

    def publish(self, camera: int, frame: TimedFrame) -> None:
        with self.condition:
            self.frames[camera] = frame
            self.delivering[camera] = False
            self.condition.notify_all()

    def deliver(self, camera: int, delivering: bool = True) -> None:
        """``camera``'s (lazy) reader is grabbing or converting a frame (True), or is done
        without one to publish (False): while a set is wanted, a frame it is busy with is
        published next, so the grouper waits for it longer (framesets.py): decoding and
        converting under load take longer than half a period."""
        with self.condition:
            self.delivering[camera] = delivering
            self.condition.notify_all()

    def end(self, camera: int) -> None:
        with self.condition:
            self.ended[camera] = True
            self.condition.notify_all()


class CameraReader:
    """One camera: connections opened by ``opener`` (:func:`open_source`), the newest frame
    published on ``board`` at index ``camera``, lost and stalled connections replaced after a
    bounded exponential backoff (module docstring).

    Figures (:meth:`stats`): frames delivered, reconnects, stalls, the backoff delays waited
    (``delays``, the last 32) and the state: "connecting", "live", "waiting" (backoff), "ended".
    """

    def __init__(
        self,
        name: str,
        opener: Callable[[threading.Event], Capture],
        board: FrameBoard,
        camera: int,
        *,
        stall_s: float = STALL_S,
        backoff_base_s: float = BACKOFF_BASE_S,
        backoff_max_s: float = BACKOFF_MAX_S,
    ):
        self.name, self.board, self.camera = name, board, camera
        self._opener = opener
        self.stall_s, self.backoff_base_s, self.backoff_max_s = float(stall_s), float(backoff_base_s), float(backoff_max_s)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # a frame, a lost connection or the end
        self._generation = 0  # the current connection; frames of older ones are ignored
        self._lost = False
        self._ended: str | None = None  # why the source ended
        self._last_frame_at = 0.0
        self.frames = 0
        self.reconnects = 0
        self.stalls = 0
        self.delays: list[float] = []  # backoff waits, s, the last 32
        self.state = "connecting"
        self.fps: float | None = None
        self.error: str | None = None  # the last connection failure
        self._thread = threading.Thread(target=self._supervise, name=f"camera {name}", daemon=True)
        self._reading: list[threading.Thread] = []  # connections' reading threads not known to have ended

    # -- control ----------------------------------------------------------------------------

    def start(self) -> CameraReader:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop, and wait (at most ``timeout`` s in all) for the threads to end: the process may
        exit next, and a thread still decoding in OpenCV then would abort it. A read that hangs
        is not waited for beyond the timeout."""
        deadline = time.monotonic() + timeout
        self._stop.set()
        self.board.demand.wake()  # a reading thread waiting for the next frame's time or a demand
        with self._changed:
            self._generation += 1  # what the reading thread reads next is dropped, and it ends
            self._changed.notify_all()
        if self._thread.ident is not None:  # started
            self._thread.join(timeout)
        for thread in self._reading:
            thread.join(max(0.0, deadline - time.monotonic()))

    def stats(self) -> dict:
        with self._lock:
            return {
                "name": self.name, "state": self.state, "frames": self.frames, "reconnects": self.reconnects,
                "stalls": self.stalls, "fps": self.fps, "error": self.error, "ended": self._ended,
            }  # fmt: skip

    def wait_for(self, predicate: Callable[[CameraReader], bool], timeout: float) -> bool:
        """Wait until ``predicate(self)`` holds (checked at every frame and state change), at
        most ``timeout`` seconds; whether it holds."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(left)
            return True

    # -- threads ----------------------------------------------------------------------------

    def _supervise(self) -> None:
        try:
            self._connect_until_ended()
        finally:
            self._end(None)

    def _connect_until_ended(self) -> None:
        attempt = 0
        while not self._stop.is_set():
            try:
                capture = self._opener(self._stop)
            except (OSError, cv2.error) as error:
                capture, self.error = None, str(error)
            except SourceError as error:  # the source can never work: a file without a rate
                self._ended = str(error)
                return
            if capture is not None:
                got_frame = self._watch(capture)
                if self._ended is not None or self._stop.is_set():
                    return
                if got_frame:
                    attempt = 0  # it worked for a while: start the backoff afresh
            attempt += 1
            delay = backoff_delay(attempt, self.backoff_base_s, self.backoff_max_s)
            with self._changed:
                self.state = "waiting"
                self.reconnects += 1
                self.delays = [*self.delays[-31:], delay]
                self._changed.notify_all()
            self._stop.wait(delay)

    def _watch(self, capture: Capture) -> bool:
        """Run one connection until it is lost, stalls, ends or the reader stops; whether it
        delivered a frame."""
        with self._changed:
            self._generation += 1
            generation = self._generation
            self._lost = False
            self.fps = capture.fps
            self.state = "live"
            self._last_frame_at = time.monotonic()
            frames_before = self.frames
            self._changed.notify_all()
        reading = threading.Thread(target=self._read, args=(capture, generation), name=f"camera {self.name} reader", daemon=True)
        self._reading = [thread for thread in self._reading if thread.is_alive()] + [reading]
        reading.start()
        with self._changed:
            while not (self._lost or self._ended is not None or self._stop.is_set()):
                stalled_at = self._last_frame_at + self.stall_s
                if time.monotonic() >= stalled_at:
                    self.stalls += 1
                    break
                self._changed.wait(stalled_at - time.monotonic())
            self._generation += 1  # the reading thread, if still blocked, drops what it reads next
            self.state = "connecting"
            return self.frames > frames_before

    def _read(self, capture: Capture, generation: int) -> None:
        lazy = _is_lazy(capture)
        pending: tuple[float, int] | None = None  # a lazy capture's last grab, not converted: time, index
        try:
            while True:
                if lazy:
                    pending = self._serve_until_due(capture, generation, pending)
                    self.board.deliver(self.camera)
                try:
                    got = capture.grab() if lazy else capture.read()
                    if lazy and got is not None:
                        got = (capture.retrieve() if self.board.demand.wanted else None), got
                except SourceEnded as end:
                    with self._changed:
                        if generation == self._generation:
                            self._ended = str(end)
                            self._changed.notify_all()
                    return
                except (OSError, cv2.error):
                    got = None
                with self._changed:
                    if generation != self._generation:
                        return  # replaced (stalled) or stopping
                    if got is None:
                        self._lost = True
                        self._changed.notify_all()
                        return
                    image, captured = got
                    index = self.frames
                    self.frames += 1
                    self._last_frame_at = time.monotonic()
                    self._changed.notify_all()
                pending = None if image is not None else (captured, index)
                if image is not None:
                    self.board.publish(self.camera, TimedFrame(image, captured, index))
                elif lazy:
                    self.board.deliver(self.camera, False)
        finally:
            if lazy:
                self.board.deliver(self.camera, False)
            capture.close()

    def _serve_until_due(self, capture: LazyCapture, generation: int, pending: tuple[float, int] | None):
        """Wait for the lazy ``capture``'s next frame time, converting and publishing the frame
        grabbed last (``pending``) if a set is wanted meanwhile; what is still pending then."""
        due = capture.due()
        if due is None:
            return pending
        if pending is not None and self.board.demand.wait(due, self._stop) and not self._stop.is_set():
            self.board.deliver(self.camera)
            try:
                image = capture.retrieve()
            except (OSError, cv2.error):
                image = None  # this frame is lost; the next grab tells whether the connection is
            with self._changed:
                current = generation == self._generation
            if image is not None and current:  # else replaced: the next grab's frame is dropped too
                self.board.publish(self.camera, TimedFrame(image, *pending))
            else:
                self.board.deliver(self.camera, False)
            pending = None
        self._stop.wait(max(0.0, due - time.monotonic()))
        return pending

    def _end(self, why: str | None) -> None:
        with self._changed:
            self.state = "ended"
            if why is not None:
                self._ended = why
            self._changed.notify_all()
        self.board.end(self.camera)
