"""`handgraph live` end to end on real-time file sources: in-process and through a real
`handgraph serve`, against offline `handgraph run` on the same clip; a camera that ends mid-run
and one that stalls; a source faster than the machine.

The clip is the front end's sample clip (clients/frontend/sample_clip.py: the bus photo as a
textured plane filmed by four calibrated cameras), re-encoded at 2 frames per second so that the
front end keeps up with most sets even on this loaded 2-core machine (at the clip's 10 fps most
sets would be dropped, correctly, but then there would be little to compare). A replayed
file's frame i has the time i / fps, so each live frame is matched to offline frame i.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend.sample_clip import load_photo, plane, write_sample_clip, write_video
from handgraph.clients.frontend.video import open_videos
from handgraph.clients.live.pipeline import LiveRun, LiveSettings, LocalEstimator, PosesWriter
from handgraph.clients.live.sources import ReplayClock, SourceEnded, open_source
from handgraph.clients.liveview import LiveView
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.io import read_poses, read_rig
from handgraph.estimators.types import HandSlot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from browser import open_page  # noqa: E402  (headless chromium, tests/browser.py)
from servers import ServerProcess  # noqa: E402  (the service tests' helper module)

FRAMES = 10
SLOW_FPS = 2.0
PALM = [0, 5, 9, 13, 17]
WAIT_S = 60.0


@pytest.fixture(scope="module")
def clip(models, bus_photo_path, tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("live")
    written = write_sample_clip(folder / "sample", FRAMES, photo=load_photo())
    with open_videos([str(v) for v in written.videos]) as videos:
        frames = [[] for _ in written.videos]
        for _, images in videos:
            for c, image in enumerate(images):
                frames[c].append(image)
    paths = [write_video(folder / f"cam{c}.mp4", camera_frames, fps=SLOW_FPS) for c, camera_frames in enumerate(frames)]
    assert all(path.suffix == ".mp4" for path in paths), "file sources are videos: this OpenCV must write mp4"
    return {"folder": folder, "rig": str(written.rig), "videos": [str(p) for p in paths], "frames": frames}


@pytest.fixture(scope="module")
def offline(clip):
    """`handgraph run` on the same clip, with the incremental smoother live uses too."""
    out = clip["folder"] / "offline.jsonl"
    argv = ["run", "--videos", *clip["videos"], "--rig", clip["rig"], "--method", "incremental", "--out", str(out)]
    assert main(argv) == 0
    return read_poses(out)


def matched(live, offline) -> tuple[list[int], np.ndarray]:
    """Each live frame's clip frame (time x fps) and the joint distances to the offline
    estimate there, m [frames, 2, 21] (NaN where either lacks the joint)."""
    clip_frames = [int(round(t * SLOW_FPS)) for t in live.times]
    assert clip_frames == sorted(set(clip_frames)) and 0 <= clip_frames[0] and clip_frames[-1] < FRAMES
    assert np.allclose(live.times * SLOW_FPS, clip_frames, atol=1e-3), "a replayed frame's time is its number / fps"
    rows = [list(offline.hands).index(hand) for hand in live.hands]
    distance = np.linalg.norm(live.joints - offline.joints[clip_frames][:, rows], axis=-1)
    return clip_frames, distance


# The photo slides 1 cm right and 5 mm up a frame (sample_clip.plane): 11 mm of motion a frame.
# Live and offline differ where causal tracking gave other 2D keypoints (live's keyframe is the
# first frame a hand is seen in, offline's the best of the clip: up to 1 cm at some palm joints
# already in frame 0) and where live dropped sets (the smoother bridges a longer gap, its motion
# prior pulling towards the last estimate); which sets are dropped depends on the machine's load.
# Palm joints (as test_frontend_e2e checks them): the median within half a frame's motion, the
# 95th percentile within three frames'; all joints, fingertips included: the median within one
# frame's.
FRAME_MOTION_M = float(np.hypot(0.01, 0.005))


def check_like_offline(live, offline, min_frames: int) -> np.ndarray:
    """Equal in kind: the same hand slots, both hands estimated in every frame, close to offline,
    and on the photo's plane as closely as test_frontend_e2e asks of offline `smooth`."""
    assert live.hands == (HandSlot("left"), HandSlot("right"))
    assert len(live) >= min_frames
    assert live.valid[:, :, PALM].all(), "both hands' palms in every live frame"
    clip_frames, distance = matched(live, offline)
    palms = distance[:, :, PALM]
    assert np.nanmedian(palms) < FRAME_MOTION_M / 2, f"live vs offline palms, m: median {np.nanmedian(palms)}"
    assert np.nanpercentile(palms, 95) < 3 * FRAME_MOTION_M, f"live vs offline palms, m: p95 {np.nanpercentile(palms, 95)}"
    assert np.nanmedian(distance) < FRAME_MOTION_M, f"live vs offline, all joints, m: median {np.nanmedian(distance)}"
    off_plane = np.stack([np.abs((live.joints[k][:, PALM] - plane(t)[0]) @ np.cross(plane(t)[1], plane(t)[2])) for k, t in enumerate(clip_frames)])
    # The median as offline `smooth` must meet it; the 95th percentile of a few frames' palm
    # joints is two or three joints, some in frames after a dropped set: within 3 cm.
    assert np.median(off_plane) < 0.005 and np.percentile(off_plane, 95) < 0.03, f"m from the plane: {np.percentile(off_plane, [50, 95])}"
    return distance


def test_live_in_process_gives_what_offline_run_gives(clip, offline, tmp_path, capsys):
    out, figures_out = tmp_path / "live.jsonl", tmp_path / "figures.json"
    argv = ["live", "--cameras", *clip["videos"], "--rig", clip["rig"], "--realtime", "--out", str(out)]
    assert main([*argv, "--report-every", "0", "--figures-out", str(figures_out)]) == 0
    live = read_poses(out)
    figures = json.loads(figures_out.read_text())
    check_like_offline(live, offline, min_frames=3)
    assert figures["sets_estimated"] == len(live) == figures["sets_detected"]
    assert figures["sets_grouped"] == figures["sets_dropped"] + figures["sets_detected"]
    assert figures["sets_grouped"] == FRAMES  # every frame of the four files in one set
    for camera in figures["cameras"]:
        assert camera["state"] == "ended" and camera["frames"] == FRAMES and camera["reconnects"] == 0
        assert camera["skew_ms"]["max"] == 0.0 and camera["missing_sets"] == 0  # files replayed in sync
    assert figures["latency_ms"]["p50"] > 0
    printed = capsys.readouterr().out
    assert f"{out}: {len(live)} frame sets" in printed


def test_live_through_a_real_server_gives_the_same(clip, offline, tmp_path):
    server = ServerProcess(tmp_path / "data").start()
    try:
        out, figures_out = tmp_path / "served.jsonl", tmp_path / "figures.json"
        argv = ["live", "--cameras", *clip["videos"], "--rig", clip["rig"], "--realtime", "--out", str(out), "--server", server.target]
        assert main([*argv, "--report-every", "0", "--figures-out", str(figures_out)]) == 0
    finally:
        server.stop()
    live = read_poses(out)
    figures = json.loads(figures_out.read_text())
    check_like_offline(live, offline, min_frames=3)
    assert figures["sets_estimated"] == len(live) and figures["remote"]["skipped"] == 0


class StallingCapture:
    """A real-time file source that stops delivering after ``frames`` frames (its read blocks
    until ``release`` is set): a camera whose stream hangs without closing."""

    def __init__(self, capture, frames: int, release: threading.Event):
        self.capture, self.frames, self.release = capture, frames, release
        self.fps = capture.fps
        self.sent = 0

    def read(self):
        if self.sent >= self.frames:
            self.release.wait(WAIT_S)
        self.sent += 1
        return self.capture.read()

    def close(self):
        self.capture.close()


class EndedCapture:
    """A reconnect that finds the camera gone for good."""

    fps = None

    def read(self):
        raise SourceEnded("the camera is gone")

    def close(self):
        pass


def test_a_camera_that_ends_and_one_that_stalls_while_the_others_go_on(clip, offline, front, tmp_path):
    short = write_video(clip["folder"] / "cam2-short.mp4", clip["frames"][2][:4], fps=SLOW_FPS)  # ends after 4 frames
    sources = [clip["videos"][0], clip["videos"][1], str(short), clip["videos"][3]]
    clock, release = ReplayClock(), threading.Event()
    opens = [open_source(s, realtime=True, clock=clock) for s in sources]
    connections = []

    def stalling(stop):  # camera 3: 6 frames, then it hangs; the reconnect finds it gone
        connections.append(StallingCapture(opens[3](stop), 6, release) if not connections else EndedCapture())
        return connections[-1]

    out = tmp_path / "live.jsonl"
    settings = LiveSettings(report_every_s=None, stall_s=1.0)
    run = LiveRun(read_rig(clip["rig"]), [*opens[:3], stalling], sources, front, settings, writer=PosesWriter(out))
    try:
        figures = run.run()
    finally:
        release.set()
    live = read_poses(out)
    cameras = figures["cameras"]
    assert [c["frames"] for c in cameras] == [FRAMES, FRAMES, 4, 6]
    assert cameras[2]["ended"].endswith("ended after 4 frames") and cameras[2]["reconnects"] == 0
    assert cameras[3]["stalls"] == 1 and cameras[3]["reconnects"] == 1 and cameras[3]["ended"] == "the camera is gone"
    clip_frames, distance = matched(live, offline)
    views = live.views[:, :, PALM].max(axis=(1, 2))
    expected = [4 if i < 4 else 3 if i < 6 else 2 for i in clip_frames]  # the cameras it has
    assert views.tolist() == expected
    assert live.valid[:, :, PALM].all(), "two cameras still place both hands"
    assert [i for i in clip_frames if i >= 6], "the others went on after camera 3 stalled"
    assert np.nanmedian(distance[:, :, PALM]) < FRAME_MOTION_M / 2


class FastCapture:
    """A source faster than the machine: ``frames`` over and over at 100 frames per second
    (their capture times paced on the shared clock), 300 of them, then the end."""

    def __init__(self, frames, clock: ReplayClock, stop: threading.Event):
        self.frames, self.stop = frames, stop
        self.fps = 100.0
        self.start = clock.start()
        self.sent = 0

    def read(self):
        if self.sent >= 300:
            raise SourceEnded("done")
        due = self.start + self.sent / self.fps
        self.stop.wait(max(0.0, due - time.monotonic()))
        image = self.frames[self.sent % len(self.frames)]
        self.sent += 1
        return image, due

    def close(self):
        pass


def test_overload_drops_whole_sets_and_keeps_the_queues_bounded(clip, front, tmp_path):
    # Each camera's first clip frame, still: which sets the overload drops depends on the
    # machine's load, and the moving clip looped with arbitrary gaps between the sets kept jumps
    # up to its whole travel (about 10 cm) between two estimated frames, where a track may be lost in a
    # view for a frame (failed here once in a loaded CI run). A still scene keeps what is tested
    # here, whole sets dropped and every set kept estimated, independent of that.
    # Under load a camera's reader may also miss a set (absent from it: the grouper does not
    # wait for it long), so a set may reach the 3D stage with a hand in fewer than two views (a
    # CI run had one). What the 3D stage was given is recorded, and every set whose palms two
    # views saw must be estimated.
    clock = ReplayClock()
    opens = [lambda stop, frames=frames: FastCapture(frames[:1], clock, stop) for frames in clip["frames"]]
    out = tmp_path / "live.jsonl"
    given: dict[int, np.ndarray] = {}  # frame -> [C, 2, 21] the confidences the 3D stage got
    run = LiveRun(
        read_rig(clip["rig"]), opens, [f"fast{c}" for c in range(4)], front, LiveSettings(report_every_s=None),
        estimator=lambda rig, figures: RecordingEstimator(rig, given), writer=PosesWriter(out),
    )  # fmt: skip
    figures = run.run()
    live = read_poses(out)
    assert figures["sets_dropped"] > 0
    assert figures["sets_grouped"] == figures["sets_dropped"] + figures["sets_detected"]
    assert figures["sets_detected"] == figures["sets_estimated"] == len(live) == len(given)
    assert figures["pending_max"] <= 6  # the slot, the front end, the queue of two, the 3D stage
    assert (np.diff(live.frames) > 1).any(), "the sets estimated skip the dropped ones"
    min_confidence = EstimatorConfig().min_confidence
    seen_twice = np.array([((given[frame][:, :, PALM] >= min_confidence).sum(axis=0) >= 2).all() for frame in live.frames.tolist()])
    assert seen_twice.sum() >= len(live) // 2, "most sets had both palms in two views (the check below is not empty)"
    assert live.valid[seen_twice][:, :, PALM].all(), "every set whose palms two views saw has them estimated"


class RecordingEstimator(LocalEstimator):
    """live's default 3D stage, keeping each frame's detection confidences as it is given them."""

    def __init__(self, rig, given: dict[int, np.ndarray]):
        super().__init__(rig)
        self.given = given

    def run(self, frames, on_result, on_revision) -> None:
        def recorded():
            for frame in frames:
                self.given[frame.frame] = frame.confidence.copy()
                yield frame

        super().run(recorded(), on_result, on_revision)


def test_the_live_view_follows_a_live_run(clip, front):
    """`live --view-port`'s wiring: the run publishes each set's images and 2D hands and each 3D
    result with the figures, and the page, in headless chromium, shows the cameras, the hands and
    the figures, and follows the run as it goes (the files looped, until the test stops it)."""
    clock = ReplayClock()
    opens = [open_source(video, realtime=True, clock=clock, loop=True) for video in clip["videos"]]
    ended = {}
    with LiveView() as view:
        run = LiveRun(read_rig(clip["rig"]), opens, clip["videos"], front, LiveSettings(report_every_s=None), view=view)
        thread = threading.Thread(target=lambda: ended.update(figures=run.run()), daemon=True)
        thread.start()
        try:
            with open_page(view.url, ready="Number(document.body.dataset.seq) >= 1", timeout=WAIT_S) as page:
                images = "[...document.querySelectorAll('#cameras img')]"
                page.wait_for(f"{images}.length === 4 && {images}.every(i => i.complete && i.naturalWidth > 0)", WAIT_S)
                page.wait_for("/left: [1-9][0-9]*\\/21 joints/.test(document.getElementById('legend').textContent)", WAIT_S)
                page.wait_for("/fps$/.test(document.querySelector('[data-key=\"tile.frames_per_s\"]').textContent)", WAIT_S)
                shown = int(page.evaluate("document.body.dataset.seq"))
                page.wait_for(f"Number(document.body.dataset.seq) > {shown}", WAIT_S)  # it follows the run
                assert "frame " in page.evaluate("document.getElementById('frame').textContent")
                assert page.errors == []
        finally:
            run.stop()
            thread.join(WAIT_S)
    assert not thread.is_alive() and ended["figures"]["sets_estimated"] >= 2
