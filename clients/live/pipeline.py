"""A live run: camera readers -> frame sets -> causal front end -> 3D, with bounded queues.

Threads and what lies between them (every queue bounded, so memory stays flat):

- one :class:`~.sources.CameraReader` per camera, each keeping only its newest frame, and
  converting frames (retrieve(): to BGR) only while the front end asks for a set (the board's
  :class:`~.sources.Demand`: asked when the front end waits for a set, met when the grouper
  puts one in the slot), so a frame no set will take costs its decoding alone;
- the grouper (:class:`~.framesets.FrameSetGrouper`) forms frame sets at the cameras' rate and
  puts each into a :class:`~.framesets.LatestSlot`: a set the front end has not taken by the
  time the next one is formed is dropped (newest wins) and counted;
- the front end (:class:`~.causal.CausalFrontEnd`) turns each set into FrameDetections, handed
  to the 3D stage through a queue of two (it blocks when the 3D stage is behind, which makes the
  slot drop sets: drops happen in one place, whole sets at a time);
- the 3D stage (:class:`LocalEstimator`, an in-process IncrementalSmoother, or
  :class:`RemoteEstimator`, the service's Stream through the client library, which resumes
  after a dropped connection) gives each frame's FramePoses, written as they come
  (:class:`PosesWriter`), and revisions of recent frames the smoother refined;
- with a live view (:class:`~handgraph.clients.liveview.LiveView`, ``--view-port``), the front
  end publishes each set's images and 2D hands to it and the 3D stage each result and the
  figures (it keeps only the latest, and encodes images only when a page asks).

Frame numbers are the sets' indices (a dropped set is a gap); times are capture times in
seconds from the run's start (the first camera's first frame), so a replayed file's frame i is
at i / fps. Latency is from the set's capture time to its 3D result.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path


from handgraph.clients.frontend.errors import FrontEndWarning
from handgraph.clients.frontend.pipeline import DEFAULT_MIN_CONFIDENCE, FrontEnd, camera_for_video
from handgraph.clients.frontend.video import VideoError
from handgraph.clients.liveview import LiveView
from handgraph.estimators.association import FrameObservations
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.multiperson import AssociatingSmoother
from handgraph.estimators.io.poses import poses_jsonl_line
from handgraph.estimators.types import HAND_SIDES, FrameDetections, FramePoses, HandSlot
from handgraph.service.memory import CHECK_EVERY_S, GROWTH_MIB, limit_arenas, release_freed_memory, resident_mib
from handgraph.service.workers import _by_hand as joints_by_hand
from handgraph.service.workers import _revised as revised_since

from .causal import REDETECT_EVERY, CausalFrontEnd, CausalPeopleFrontEnd
from .figures import LiveFigures, format_figures
from .framesets import FrameSet, FrameSetGrouper, LatestSlot
from .sources import STALL_S, CameraReader, FrameBoard

__all__ = ["DEFAULT_FPS", "HAND_SLOTS", "REVISION_EVERY", "LiveRun", "LiveSettings", "LocalEstimator", "PosesWriter", "RemoteEstimator", "fit_rig", "revisions_path"]

HAND_SLOTS = tuple(HandSlot(side) for side in HAND_SIDES)
DEFAULT_FPS = 30.0  # the frame rate sets are grouped at when no source states one
REVISION_EVERY = 10  # frames between looks for refined frames (as the service's revision_every)
_DETECTIONS_QUEUE = 2  # sets between the front end and the 3D stage


def revisions_path(out: Path) -> Path:
    """Where the revisions of ``out`` go: ``poses.jsonl`` -> ``poses.revisions.jsonl``."""
    return out.with_name(out.stem + ".revisions" + out.suffix)


class PosesWriter:
    """``--out``: one JSON line per frame as it comes (the record of docs/formats.md, as
    ``handgraph run`` writes), flushed at once so another program can follow the file; and,
    from the first revision on, the revision file: the same records for frames the smoother
    refined later (a frame may appear there more than once: the last one holds)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = self._revisions = None  # opened with their first record: a run that fails at the start writes nothing
        self.frames = self.revised = 0

    def frame(self, poses: FramePoses) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", encoding="utf-8", newline="\n")
        self._file.write(poses_jsonl_line(poses))
        self._file.flush()
        self.frames += 1

    def revision(self, poses: FramePoses) -> None:
        if self._revisions is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._revisions = open(revisions_path(self.path), "w", encoding="utf-8", newline="\n")
        self._revisions.write(poses_jsonl_line(poses))
        self._revisions.flush()
        self.revised += 1

    def close(self) -> None:
        for file in (self._file, self._revisions):
            if file is not None:
                file.close()


class LocalEstimator:
    """3D in this process: an IncrementalSmoother over the two hand slots, or with ``people``
    above 1 an AssociatingSmoother (the frames' hands carry no identity: it associates them and
    each result's hands carry ``person``); every REVISION_EVERY frames the frames still in its
    window whose estimate moved (more than the service's REVISION_TOLERANCE_M, or a joint
    became valid or invalid) are revisions."""

    def __init__(self, rig: Rig, config: EstimatorConfig | None = None, revision_every: int = REVISION_EVERY, people: int = 1):
        config = config or EstimatorConfig()
        self.people = int(people)
        self.smoother = AssociatingSmoother(rig, config) if self.people > 1 else IncrementalSmoother(rig, config, HAND_SLOTS)
        self.revision_every = revision_every

    def run(self, frames: Iterator[FrameDetections], on_result: Callable[[FramePoses], None], on_revision: Callable[[FramePoses], None]) -> None:
        sent: dict[int, dict] = {}  # frame -> {hand: joints} as last written
        for count, frame in enumerate(frames, start=1):
            poses = self.smoother.add(FrameObservations.from_detections(frame) if self.people > 1 else frame)
            sent[poses.frame] = joints_by_hand(poses)
            on_result(poses)
            if self.revision_every and count % self.revision_every == 0:
                window = self.smoother.window_estimates()
                for revised in window:
                    if revised.frame != poses.frame and revised_since(sent.get(revised.frame), revised):
                        sent[revised.frame] = joints_by_hand(revised)
                        on_revision(revised)
                oldest = min((p.frame for p in window), default=poses.frame)
                for old in [f for f in sent if f < oldest]:  # out of the window: never revised again
                    del sent[old]


class RemoteEstimator:
    """3D on a handgraph server: one session over the two hand slots (with ``people`` above 1,
    an association session: the server associates the hands, as for ``handgraph smooth`` of
    detections without identities), frames through its Stream
    (:meth:`~handgraph.clients.client.RemoteSession.stream`: reconnects and resends after a
    dropped connection; revisions come from the server)."""

    def __init__(self, client, rig: Rig, config: EstimatorConfig | None = None, figures: LiveFigures | None = None, people: int = 1):
        self.client, self.rig, self.config, self.figures = client, rig, config, figures
        self.people = int(people)

    def run(self, frames: Iterator[FrameDetections], on_result, on_revision) -> None:
        associate = self.people > 1
        if associate:
            frames = (FrameObservations.from_detections(frame) for frame in frames)
        with self.client.session(self.rig, self.config, HAND_SLOTS, associate=associate) as session:
            # One frame in flight: the next frame is not ready when a result comes, and a wider
            # window would hold each result back until the frames after it were sent.
            for poses in session.stream(frames, on_revision=lambda sequence, revised: on_revision(revised), window=1):
                on_result(poses)
                if self.figures is not None:
                    self.figures.remote_state(reconnects=session.reconnects, skipped=session.skipped, lag_frames=session.lag_frames)
            if self.figures is not None:
                self.figures.remote_state(reconnects=session.reconnects, skipped=session.skipped, lag_frames=session.lag_frames)


def fit_rig(rig: Rig, sizes: Sequence[tuple[int, int]], sources: Sequence[str]) -> Rig:
    """The rig as the cameras record: each source's frame size checked against its camera's
    calibration by the front end's rule (:func:`~handgraph.clients.frontend.pipeline.camera_for_video`:
    codec padding accepted with a warning, an exact rescale scales the intrinsics, anything
    else a VideoError naming the source)."""
    if len(sources) != len(rig):
        raise VideoError(
            f"cameras: {len(sources)} sources for a rig of {len(rig)} cameras; give one per camera, in the rig's order "
            f"({', '.join(rig.names)})",
            "cameras",
        )
    cameras = [camera_for_video(camera, size, Path(source)) for camera, size, source in zip(rig.cameras, sizes, sources)]
    return rig if all(a is b for a, b in zip(cameras, rig.cameras)) else Rig(cameras)


@dataclass
class LiveSettings:
    """period_s: the cameras' frame period, sets are grouped within half of it (None: from the
    rate the sources state, else DEFAULT_FPS). max_sets: stop after this many sets reached the
    3D stage; duration_s: after this long (None: until the sources end or the run is stopped).
    report_every_s: print the figures this often (None: never). start_timeout_s: how long the
    cameras have to deliver their first frames. stall_s: a camera silent this long is
    reconnected. min_confidence, side_check, redetect_every, predict_boxes, views_per_set: the
    front end's (:class:`~.causal.CausalFrontEnd`).
    people: every person of a view, up to this many (:class:`~.causal.CausalPeopleFrontEnd`;
    the 3D stage must then associate: LocalEstimator's or RemoteEstimator's ``people``)."""

    period_s: float | None = None
    max_sets: int | None = None
    duration_s: float | None = None
    report_every_s: float | None = 5.0
    start_timeout_s: float = 30.0
    stall_s: float = STALL_S
    min_confidence: float = DEFAULT_MIN_CONFIDENCE
    side_check: bool = True
    redetect_every: int = REDETECT_EVERY
    predict_boxes: bool = True
    views_per_set: int | None = None
    people: int = 1


class LiveRun:
    """One live run of ``rig``'s cameras (module docstring).

    openers: per camera in rig order, what opens a connection to it (:func:`~.sources.open_source`);
    sources: their names, for messages. front: the front end's stages, run causally.
    estimator: makes the 3D stage once the rig is fitted to the cameras' frame sizes
    (``estimator(rig, figures)``: a LocalEstimator, the default, or a RemoteEstimator). writer: --out,
    or None. view: a LiveView to publish to, or None. :meth:`run` starts the cameras and returns
    when the run ends; :attr:`figures` can be read meanwhile from any thread, and :meth:`stop`
    ends the run.
    """

    def __init__(
        self,
        rig: Rig,
        openers: Sequence[Callable],
        sources: Sequence[str],
        front: FrontEnd,
        settings: LiveSettings | None = None,
        estimator: Callable[[Rig, LiveFigures], LocalEstimator | RemoteEstimator] | None = None,
        writer: PosesWriter | None = None,
        report: Callable[[str], None] | None = None,
        view: LiveView | None = None,
    ):
        if len(openers) != len(rig) or len(sources) != len(rig):
            raise ValueError(f"expected one opener and one source name per camera ({len(rig)}), got {len(openers)} and {len(sources)}")
        self.rig, self.sources, self.front = rig, list(sources), front
        self.settings = settings or LiveSettings()
        self._make_estimator = estimator or (lambda fitted, figures: LocalEstimator(fitted))
        self.writer, self.view = writer, view
        self.board = FrameBoard(len(rig))
        self.readers = [
            CameraReader(name, opener, self.board, c, stall_s=self.settings.stall_s) for c, (name, opener) in enumerate(zip(rig.names, openers))
        ]
        self.figures = LiveFigures(rig.names, lambda: [r.stats() for r in self.readers])
        self._report = report or (lambda line: print(f"handgraph live: {line}", file=sys.stderr, flush=True))
        self._stop = threading.Event()
        self._slot = LatestSlot()
        self._detections: queue.Queue = queue.Queue(maxsize=_DETECTIONS_QUEUE)
        self._capture_times: dict[int, float] = {}  # frame -> capture time, until its result
        self._errors: list[BaseException] = []
        self._start = 0.0
        self.period_s = self.settings.period_s
        self.fitted_rig: Rig | None = None

    def stop(self) -> None:
        self._stop.set()
        with self.board.condition:
            self.board.condition.notify_all()
        self._slot.close()

    # -- the run ----------------------------------------------------------------------------

    def run(self) -> dict:
        """Run until the sources end, ``max_sets`` or ``duration_s`` is reached, or :meth:`stop`
        (Ctrl-C stops it too); the final figures (:meth:`LiveFigures.snapshot`)."""
        try:
            limit_arenas()  # before the threads start: frames freed in other threads than made them fragment per-thread arenas
            for reader in self.readers:
                reader.start()
            sizes, self._start = self._first_frames()
            if self.period_s is None:
                rates = [reader.fps for reader in self.readers if reader.fps]
                self.period_s = 1.0 / (max(rates) if rates else DEFAULT_FPS)
            self.fitted_rig = fit_rig(self.rig, sizes, self.sources)
            if self.settings.people > 1:
                front = CausalPeopleFrontEnd(self.front, self.fitted_rig, self.settings.people, min_confidence=self.settings.min_confidence)
            else:
                front = CausalFrontEnd(
                    self.front, self.fitted_rig, min_confidence=self.settings.min_confidence, side_check=self.settings.side_check,
                    redetect_every=self.settings.redetect_every, predict_boxes=self.settings.predict_boxes,
                    views_per_set=self.settings.views_per_set,
                )  # fmt: skip
            estimator = self._make_estimator(self.fitted_rig, self.figures)
            threads = [
                threading.Thread(target=self._guard, args=(self._group,), name="live grouper", daemon=True),
                threading.Thread(target=self._guard, args=(self._detect, front), name="live front end", daemon=True),
            ]
            threads.append(threading.Thread(target=self._guard, args=(self._release_memory,), name="live memory", daemon=True))
            if self.settings.report_every_s:
                threads.append(threading.Thread(target=self._guard, args=(self._print_figures,), name="live figures", daemon=True))
            for thread in threads:
                thread.start()
            solver = threading.Thread(target=self._guard, args=(self._estimate, estimator), name="live 3D", daemon=True)
            solver.start()
            try:
                while solver.is_alive():
                    solver.join(0.2)  # in slices: Ctrl-C reaches the main thread between them
            except KeyboardInterrupt:
                self.stop()
                solver.join()
            self.stop()
            for thread in threads:
                thread.join(10.0)
        finally:
            self.stop()
            for reader in self.readers:
                reader.stop()
            if self.writer is not None:
                self.writer.close()
        if self._errors:
            raise self._errors[0]
        return self.figures.snapshot()

    def _guard(self, target, *args) -> None:
        """A thread's body: an error stops the run and is raised by :meth:`run`."""
        try:
            target(*args)
        except BaseException as error:  # noqa: BLE001 - re-raised in the main thread
            self._errors.append(error)
            self.stop()
            if target == self._detect:
                self._put(None)

    def _first_frames(self) -> tuple[list[tuple[int, int]], float]:
        """Every camera's first frame size, and the earliest capture time (the run's zero)."""
        deadline = time.monotonic() + self.settings.start_timeout_s
        with self.board.condition:
            while not all(frame is not None or ended for frame, ended in zip(self.board.frames, self.board.ended)):
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    break
                self.board.condition.wait(left)
            frames = list(self.board.frames)
        silent = []
        for reader, source, frame in zip(self.readers, self.sources, frames):
            if frame is None:
                why = reader.stats()["ended"] or reader.error  # what ended it, or its last failure to connect
                silent.append(f"{reader.name} ({source}{': ' + why if why else ''})")
        if silent:
            raise VideoError(f"cameras: no frame from {', '.join(silent)} within {self.settings.start_timeout_s:g} s", "cameras")
        return [frame.size for frame in frames], min(frame.time for frame in frames)

    def _group(self) -> None:
        grouper = FrameSetGrouper(self.board, self.period_s)
        end = None if self.settings.duration_s is None else time.monotonic() + self.settings.duration_s
        while not self._stop.is_set():
            frame_set = grouper.next_set(self._stop, None if end is None else max(0.0, end - time.monotonic()))
            if frame_set is None or (end is not None and time.monotonic() >= end):
                break
            if frame_set.skipped:
                self.figures.sets_skipped(frame_set.skipped)
            self.figures.set_grouped(frame_set.skew)
            self.board.demand.met()  # before the put: the front end may ask again as soon as it has the set
            if self._slot.put(frame_set):
                self.figures.set_dropped()
        self._slot.close()

    def _detect(self, front: CausalFrontEnd | CausalPeopleFrontEnd) -> None:
        sizes = [camera.size for camera in self.fitted_rig.cameras]
        warned: set[int] = set()
        sent = 0
        while self.settings.max_sets is None or sent < self.settings.max_sets:
            self.board.demand.ask()  # the readers convert their newest frames for the next set
            frame_set: FrameSet | None = self._slot.get()
            if frame_set is None:
                break
            images = frame_set.images
            for c, image in enumerate(images):
                if image is not None and (image.shape[1], image.shape[0]) != sizes[c]:
                    images[c] = None  # a reconnected camera at another size: its views are left out
                    if c not in warned:
                        warned.add(c)
                        warnings.warn(f"{self.sources[c]}: frames are now {image.shape[1]}x{image.shape[0]}, not {sizes[c][0]}x{sizes[c][1]}: left out", FrontEndWarning, stacklevel=2)
            if isinstance(front, CausalFrontEnd):  # each camera's own capture time, for its tracks' boxes
                times = [None if member is None else member.time - self._start for member in frame_set.frames]
                frame = front.frame(frame_set.index, frame_set.time - self._start, images, times)
            else:
                frame = front.frame(frame_set.index, frame_set.time - self._start, images)
            self._capture_times[frame.frame] = frame_set.time
            self.figures.set_detected(front.counts)
            if self.view is not None:
                self.view.publish({name: image for name, image in zip(self.fitted_rig.names, images) if image is not None}, frame)
            self._put(frame)
            sent += 1
        self.stop()
        self._put(None)  # the end

    def _put(self, frame: FrameDetections | None) -> None:
        """Into the 3D stage's queue, waiting while it is full (the slot drops sets meanwhile);
        given up once some thread failed (the 3D stage may be the one gone)."""
        while True:
            try:
                self._detections.put(frame, timeout=0.5)
                return
            except queue.Full:
                if self._errors:
                    return

    def _frames(self) -> Iterator[FrameDetections]:
        while (frame := self._detections.get()) is not None:
            yield frame

    def _estimate(self, estimator) -> None:
        def on_result(poses: FramePoses) -> None:
            captured = self._capture_times.pop(poses.frame, None)
            for old in [f for f in self._capture_times if f < poses.frame]:  # frames the server skipped
                del self._capture_times[old]
            if captured is not None:
                self.figures.result(time.monotonic() - captured)
            if self.writer is not None:
                self.writer.frame(poses)
            if self.view is not None:
                self.view.publish(None, poses=poses, figures=self.figures.snapshot())

        def on_revision(poses: FramePoses) -> None:
            self.figures.revision()
            if self.writer is not None:
                self.writer.revision(poses)

        estimator.run(self._frames(), on_result, on_revision)

    def _release_memory(self) -> None:
        """Give freed pages back to the system once resident memory has grown by GROWTH_MIB
        (as the service does, handgraph.service.memory): every frame set is megabytes of images,
        made in one thread and freed in another, and glibc otherwise keeps the pages."""
        floor = resident_mib()
        while not self._stop.wait(CHECK_EVERY_S):
            if resident_mib() > floor + GROWTH_MIB:
                release_freed_memory()
                floor = resident_mib()

    def _print_figures(self) -> None:
        while not self._stop.wait(self.settings.report_every_s):
            self._report(format_figures(self.figures.snapshot()))
