"""`handgraph live` without models: frame sets grouped by capture time, the newest-wins slot,
the figures, and camera readers that stall, lose their connection, fail to open or end.

The readers are fed by scripted sources (a Capture made here: frames, then a block until the
test releases it, a lost connection or the end), so every case is deterministic; the tests wait
on the readers' own conditions with bounded timeouts, never on sleeps.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from handgraph.clients.live.figures import LiveFigures, format_figures
from handgraph.clients.live.framesets import FrameSetGrouper, LatestSlot, group_frames
from handgraph.clients.live.sources import (
    CameraReader,
    FrameBoard,
    SourceEnded,
    SourceError,
    TimedFrame,
    backoff_delay,
    parse_source,
)

WAIT_S = 30.0  # generous bounds for condition waits: a loaded machine is slow, never wrong
IMAGE = np.zeros((4, 6, 3), dtype=np.uint8)


def frame(time_s: float, index: int = 0) -> TimedFrame:
    return TimedFrame(IMAGE, time_s, index)


# ---------------------------------------------------------------------------------------------
# Grouping


def test_a_set_is_the_frames_within_half_a_period_of_their_median_time():
    frames = [frame(1.00), frame(1.01), frame(1.04), frame(1.20), None]
    time_s, members, skew = group_frames(frames, period_s=0.1)
    assert time_s == pytest.approx(1.025)  # the median of the four, not pulled by the late one
    assert [m is not None for m in members] == [True, True, True, False, False]
    np.testing.assert_allclose(skew[:3], [-0.025, -0.015, 0.015], atol=1e-12)
    assert np.isnan(skew[3:]).all()


def test_a_frame_exactly_half_a_period_away_belongs_and_one_just_beyond_does_not():
    _, members, skew = group_frames([frame(0.0), frame(0.05), frame(0.10)], period_s=0.1)
    assert all(m is not None for m in members)  # median 0.05: both ends at exactly half a period
    np.testing.assert_allclose(skew, [-0.05, 0.0, 0.05])
    _, members, _ = group_frames([frame(0.0), frame(0.05), frame(0.1001)], period_s=0.1)
    assert [m is not None for m in members] == [True, True, False]
    with pytest.raises(ValueError, match="no camera has a frame"):
        group_frames([None, None], 0.1)


def test_the_grouper_keeps_a_frame_ahead_for_the_next_set_drops_one_behind_and_never_repeats_one():
    board = FrameBoard(3)
    grouper = FrameSetGrouper(board, period_s=0.1)
    stop = threading.Event()
    for c, t in enumerate([1.0, 1.0, 1.0]):
        board.publish(c, frame(t, 0))
    first = grouper.next_set(stop)
    assert first.index == 0 and first.time == 1.0 and all(f is not None for f in first.frames)
    # camera 0 lags (its frame is a period behind), camera 2 runs ahead
    board.publish(0, frame(1.0, 1))
    board.publish(1, frame(1.1, 1))
    board.publish(2, frame(1.2, 1))
    second = grouper.next_set(stop)
    assert second.time == pytest.approx(1.1)
    assert [f is not None for f in second.frames] == [False, True, False]
    assert np.isnan(second.skew[[0, 2]]).all() and second.skew[1] == 0.0
    # camera 2's frame waits for this set; camera 0's old one was dropped, camera 1 has nothing new
    board.publish(0, frame(1.2, 2))
    third = grouper.next_set(stop)
    assert [f is None for f in third.frames] == [False, True, False]
    assert third.frames[2].index == 1 and third.frames[0].index == 2
    # nothing new anywhere, then every camera ended: no set
    for c in range(3):
        board.end(c)
    assert grouper.next_set(stop) is None


def test_the_grouper_drops_a_lagging_frame_that_would_make_a_set_no_later_than_the_last():
    board = FrameBoard(2)
    grouper = FrameSetGrouper(board, period_s=0.1)
    stop = threading.Event()
    board.publish(0, frame(1.0, 0))
    first = grouper.next_set(stop, timeout=0.01)  # camera 1's frame 0 is not there in time
    assert first.time == 1.0 and first.frames[1] is None
    board.publish(1, frame(1.0, 0))  # it comes after its set was formed: no set of its own at 1.0
    assert grouper.next_set(stop, timeout=0.05) is None
    board.publish(0, frame(1.1, 1))
    board.publish(1, frame(1.1, 1))
    second = grouper.next_set(stop)
    assert second.index == 1 and second.time == pytest.approx(1.1) and all(f is not None for f in second.frames)


def test_the_grouper_gives_up_after_its_timeout_or_when_stopped():
    board = FrameBoard(2)
    grouper = FrameSetGrouper(board, period_s=0.1)
    assert grouper.next_set(threading.Event(), timeout=0.05) is None
    stop = threading.Event()
    stop.set()
    assert grouper.next_set(stop) is None


def test_the_slot_keeps_the_newest_set_and_counts_the_one_it_replaced():
    slot = LatestSlot()
    assert slot.put("first") is False
    assert slot.put("second") is True  # "first" was never taken: dropped
    assert slot.get() == "second"
    assert slot.get(timeout=0.01) is None  # empty
    slot.put("third")
    slot.close()
    assert slot.get() == "third"  # what waits is still given after close
    assert slot.get() is None


# ---------------------------------------------------------------------------------------------
# Figures


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_the_figures_snapshot_counts_drops_latency_skew_and_rate():
    clock = Clock()
    figures = LiveFigures(["a", "b"], clock=clock)
    for k in range(20):
        figures.set_grouped(np.array([0.002, np.nan if k % 2 else -0.004]))
        if k % 4 == 3:
            figures.set_dropped()
            continue
        clock.now += 0.1
        figures.result(0.050 + 0.001 * k)
    figures.revision()
    snapshot = figures.snapshot()
    assert snapshot["sets_grouped"] == 20 and snapshot["sets_dropped"] == 5 and snapshot["sets_estimated"] == 15
    assert snapshot["revisions"] == 1
    assert snapshot["latency_ms"]["p50"] == pytest.approx(np.percentile([50 + k for k in range(20) if k % 4 != 3], 50))
    assert snapshot["latency_ms"]["max"] == pytest.approx(68.0)  # k = 18, the last not dropped
    a, b = snapshot["cameras"]
    assert a["skew_ms"]["p50"] == pytest.approx(2.0) and a["missing_sets"] == 0
    assert b["skew_ms"]["p50"] == pytest.approx(4.0) and b["missing_sets"] == 10
    assert snapshot["frames_per_s"] == pytest.approx(15 / 1.5)  # 15 results in the 1.5 s elapsed
    assert snapshot["pending_max"] == 1  # each set had its result (or was dropped) before the next
    assert "15 sets in 3D" in format_figures(snapshot) and "dropped 5 of 20" in format_figures(snapshot)


# ---------------------------------------------------------------------------------------------
# Readers


class ScriptedCapture:
    """A source that gives ``frames`` frames at once, then does ``then``: "block" (until
    ``release`` is set, then one more frame), "lose" (the connection) or "end"."""

    def __init__(self, frames: int, then: str, release: threading.Event | None = None):
        self.fps = 25.0
        self.frames, self.then, self.release = frames, then, release
        self.sent = 0
        self.closed = threading.Event()

    def read(self):
        if self.sent < self.frames:
            self.sent += 1
            return IMAGE, time.monotonic()
        if self.then == "block":
            self.release.wait(WAIT_S)
            return IMAGE, time.monotonic()
        if self.then == "lose":
            return None
        raise SourceEnded("scripted end")

    def close(self):
        self.closed.set()


def scripted(*steps):
    """An opener giving each step in turn: an exception to raise, or a capture."""
    steps = list(steps)
    opened = []

    def opener(stop):
        step = steps.pop(0)
        if isinstance(step, Exception):
            raise step
        opened.append(step)
        return step

    return opener, opened


def test_a_stalled_camera_is_replaced_and_its_late_frame_ignored():
    release = threading.Event()
    opener, opened = scripted(ScriptedCapture(3, "block", release), ScriptedCapture(2, "end"))
    board = FrameBoard(1)
    reader = CameraReader("cam0", opener, board, 0, stall_s=0.2, backoff_base_s=0.001).start()
    try:
        assert reader.wait_for(lambda r: r.state == "ended", WAIT_S)
        stats = reader.stats()
        assert stats["stalls"] == 1 and stats["reconnects"] == 1 and stats["frames"] == 5
        assert stats["ended"] == "scripted end" and board.ended == [True]
        assert board.frames[0].index == 4
        release.set()  # the stalled read returns a frame now: dropped, and the capture closed
        assert opened[0].closed.wait(WAIT_S)
        assert reader.stats()["frames"] == 5 and board.frames[0].index == 4
    finally:
        release.set()
        reader.stop()


def test_reconnects_back_off_exponentially_up_to_the_bound_and_afresh_after_a_working_connection():
    unplugged = OSError("no such device")
    opener, opened = scripted(unplugged, unplugged, unplugged, ScriptedCapture(2, "lose"), unplugged, ScriptedCapture(1, "end"))
    board = FrameBoard(1)
    reader = CameraReader("cam0", opener, board, 0, backoff_base_s=0.001, backoff_max_s=0.003).start()
    try:
        assert reader.wait_for(lambda r: r.state == "ended", WAIT_S)
        assert reader.delays == [0.001, 0.002, 0.003, 0.001, 0.002]
        assert reader.stats()["reconnects"] == 5 and reader.stats()["frames"] == 3
        assert reader.error == "no such device"
        assert all(capture.closed.wait(WAIT_S) for capture in opened)
    finally:
        reader.stop()
    assert [backoff_delay(a, 0.1, 5.0) for a in range(1, 9)] == [0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0]


def test_a_source_that_ends_is_not_reconnected_and_a_stopped_reader_ends():
    board = FrameBoard(2)
    ending = CameraReader("cam0", scripted(ScriptedCapture(2, "end"))[0], board, 0).start()
    release = threading.Event()
    blocked = CameraReader("cam1", scripted(ScriptedCapture(1, "block", release))[0], board, 1, stall_s=WAIT_S).start()
    try:
        assert ending.wait_for(lambda r: r.state == "ended", WAIT_S)
        assert ending.stats()["reconnects"] == 0 and ending.stats()["frames"] == 2
        assert blocked.wait_for(lambda r: r.frames == 1, WAIT_S)
        blocked.stop(timeout=0.5)  # its read hangs: not waited for beyond the timeout
        assert blocked.stats()["state"] == "ended" and board.ended == [True, True]
    finally:
        release.set()
        ending.stop()
        blocked.stop()


def test_source_names_are_devices_streams_or_existing_files(tmp_path):
    video = tmp_path / "cam0.mp4"
    video.write_bytes(b"")
    assert parse_source("0") == ("device", 0)
    assert parse_source("/dev/video2") == ("device", "/dev/video2")
    assert parse_source("rtsp://10.0.0.5:554/stream1") == ("stream", "rtsp://10.0.0.5:554/stream1")
    assert parse_source(str(video)) == ("file", str(video))
    with pytest.raises(SourceError, match="missing.mp4: no such video file"):
        parse_source(str(tmp_path / "missing.mp4"))
    with pytest.raises(SourceError, match="^cameras: an empty source name"):
        parse_source(" ")


def test_a_file_plays_in_real_time_on_the_shared_clock_and_goes_round_when_looped(tmp_path):
    from handgraph.clients.frontend.sample_clip import write_video
    from handgraph.clients.live.sources import ReplayClock, open_source

    shades = [0, 100, 200]
    path = write_video(tmp_path / "v.mp4", [np.full((32, 32, 3), v, np.uint8) for v in shades], fps=10.0)
    stop, clock = threading.Event(), ReplayClock()
    timed = open_source(str(path), realtime=True, fps=4.0, clock=clock)(stop)  # slow enough never to skip one
    times = [timed.read()[1] for _ in range(3)]
    assert times == [clock.start() + i / 4.0 for i in range(3)]  # frame i is due at start + i / fps
    with pytest.raises(SourceEnded, match="ended after 3 frames"):
        timed.read()
    looped = open_source(str(path), loop=True)(stop)
    seen = [float(looped.read()[0].mean()) for _ in range(7)]
    np.testing.assert_allclose(seen, [0, 100, 200, 0, 100, 200, 0], atol=8)  # mp4v is lossy
    timed.close()
    looped.close()
