"""The causal front end's keyframe schedule, and `handgraph live --people N` end to end.

The schedule is checked on frames with nobody in them (so every hand stays untracked): the body
model runs on a view's first set, then every ``redetect_every`` sets, and at once on a view back
from an absence. The several-people run uses test_people's multi-person clip (the man in black
beside his mirror image as the sample clip's textured plane, filmed by its four cameras),
through the live run with `people=2` (what `live --people 2` runs), its cameras paced by the
front end so that no set is dropped, in-process and through a real `handgraph serve` (an
association session).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.client import Client
from handgraph.clients.frontend.sample_clip import load_photo, plane, write_sample_clip
from handgraph.clients.frontend.video import open_videos
from handgraph.clients.live.causal import CausalFrontEnd, CausalPeopleFrontEnd
from handgraph.clients.live.pipeline import LiveRun, LiveSettings, LocalEstimator, PosesWriter, RemoteEstimator
from handgraph.clients.live.sources import ReplayClock, open_source
from handgraph.estimators.io import read_poses, read_rig

sys.path.insert(0, str(Path(__file__).resolve().parent / "frontend"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from servers import ServerProcess  # noqa: E402  (the service tests' helper module)
from test_people import CLIP_METRES_PER_PIXEL, FRAMES, MAN_IN_BLACK, PALM  # noqa: E402  (the clip's definition)

WAIT_S = 120.0


@pytest.fixture(scope="module")
def sample_rig(tmp_path_factory):
    """The sample clip's four cameras."""
    return read_rig(write_sample_clip(tmp_path_factory.mktemp("sample"), 2).rig)


def test_untracked_hands_are_looked_for_on_the_keyframe_schedule(front, sample_rig):
    rig = sample_rig
    grey = np.full((480, 640, 3), 127, dtype=np.uint8)  # nobody: no hand ever gets a track
    C = len(rig)
    every_set = CausalFrontEnd(front, rig, redetect_every=1)
    scheduled = CausalFrontEnd(front, rig, redetect_every=10)
    for _ in range(25):
        every_set.step([grey] * C)
        scheduled.step([grey] * C)
    assert every_set.counts["body_runs"] == 25 * C
    assert scheduled.counts["body_runs"] == 3 * C, "sets 0, 10 and 20 of every view"
    # A camera absent from a set is looked at again as soon as it is back, the others keep their schedule.
    scheduled.step([None] + [grey] * (C - 1))  # set 25
    scheduled.step([grey] * C)  # set 26: camera 0 back
    assert scheduled.counts["body_runs"] == 3 * C + 1
    with pytest.raises(ValueError, match="redetect_every must be 1 or more"):
        CausalFrontEnd(front, rig, redetect_every=0)
    with pytest.raises(ValueError, match="people must be 2 or more"):
        CausalPeopleFrontEnd(front, rig, 1)


def test_a_camera_absent_from_a_set_keeps_its_tracks(front, tmp_path):
    written = write_sample_clip(tmp_path / "sample", 3, photo=load_photo())
    rig = read_rig(written.rig)
    with open_videos([str(v) for v in written.videos]) as videos:
        sets = [images for _, images in videos]
    causal = CausalFrontEnd(front, rig)
    causal.step(sets[0])
    started = dict(causal.counts)
    assert started["keyframes"] == 2 * len(rig), "both hands tracked in every view from the first set"
    causal.step([None, *sets[1][1:]])  # camera 0's frame missed this set
    keypoints, _ = causal.step(sets[2])
    assert causal.counts["keyframes"] == started["keyframes"] and causal.counts["body_runs"] == started["body_runs"]
    assert np.isfinite(keypoints[0]).all(axis=(-1, -2)).any(axis=-1).all(), "camera 0's two hands, followed on from before"


@pytest.fixture(scope="module")
def pair_clip(bus_photo_path, models, tmp_path_factory) -> dict:
    """test_people's two-person clip."""
    bus = cv2.imread(str(bus_photo_path))
    columns = MAN_IN_BLACK[1]
    photo = np.ascontiguousarray(np.concatenate([bus[380:780, columns], bus[410:810, columns][:, ::-1]], axis=1))
    written = write_sample_clip(tmp_path_factory.mktemp("live-pair"), FRAMES, photo=photo, metres_per_pixel=CLIP_METRES_PER_PIXEL)
    return {"rig": str(written.rig), "videos": [str(v) for v in written.videos]}


class PacedCapture:
    """A file camera that gives frame k once the run's front end has taken set k - 1, stamped
    as a replay stamps it (the clock's start + k / fps): the several-people pass takes seconds
    a set on this loaded machine, and a camera that waits for it keeps every set (none
    dropped), each set the clip's frame of that number at the clip's time (the association's
    motion model and track ages are in clip seconds, as live at the cameras' rate)."""

    def __init__(self, capture, run: list, clock: ReplayClock):
        self.capture, self.run = capture, run
        self.fps = capture.fps
        self.start = clock.start()
        self.sent = 0

    def read(self):
        deadline = time.monotonic() + WAIT_S
        while self.run[0].figures.snapshot()["sets_detected"] < self.sent and time.monotonic() < deadline:
            threading.Event().wait(0.02)  # the figures have no condition to wait on: look again shortly
        image, _ = self.capture.read()
        self.sent += 1
        return image, self.start + (self.sent - 1) / self.fps

    def close(self):
        self.capture.close()


def live_two_people(pair_clip, front, tmp_path, estimator=None) -> tuple[Path, dict]:
    run: list[LiveRun] = []
    opens, clock = [open_source(video) for video in pair_clip["videos"]], ReplayClock()
    paced = [lambda stop, open_=open_: PacedCapture(open_(stop), run, clock) for open_ in opens]
    out = tmp_path / "live.jsonl"
    estimator = estimator or (lambda fitted, figures: LocalEstimator(fitted, people=2))
    # A camera waiting for the front end is no stall; a set waits up to 0.5 s for its cameras
    # (released by the front end at about one time, they may read apart by more than the clip's
    # half period on this loaded machine).
    settings = LiveSettings(period_s=1.0, report_every_s=None, people=2, start_timeout_s=WAIT_S, stall_s=WAIT_S)
    run.append(LiveRun(read_rig(pair_clip["rig"]), paced, pair_clip["videos"], front, settings, estimator, writer=PosesWriter(out)))
    return out, run[0].run()


def check_two_people_on_the_plane(out: Path, figures: dict) -> None:
    poses = read_poses(out)
    assert figures["sets_dropped"] == 0 and figures["sets_estimated"] == len(poses) == FRAMES
    assert poses.frames.tolist() == list(range(FRAMES)), "set k is the clip's frame k"
    assert figures["front_end"]["most_people"] == 2
    assert all(slot.person is not None for slot in poses.hands), poses.hands
    in_last = {}
    for slot, palm in zip(poses.hands, poses.valid[-1][:, PALM].all(axis=-1)):
        if palm:
            in_last.setdefault(slot.person, []).append(slot.side)
    assert sorted(sorted(sides) for sides in in_last.values()) == [["left", "right"]] * 2, poses.hands
    distance = np.stack([np.abs((poses.joints[t][:, PALM] - plane(t)[0]) @ np.cross(plane(t)[1], plane(t)[2])) for t in range(FRAMES)])
    assert np.nanmedian(distance) < 0.005 and np.nanpercentile(distance, 95) < 0.03, f"m from the plane: {np.nanpercentile(distance, [50, 95])}"
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert all("person" in hand for line in lines for hand in line["hands"]), "every hand of the output carries person"


def test_live_with_two_people_in_process(pair_clip, front, tmp_path):
    out, figures = live_two_people(pair_clip, front, tmp_path)
    check_two_people_on_the_plane(out, figures)


def test_live_with_two_people_through_a_real_server(pair_clip, front, tmp_path):
    server = ServerProcess(tmp_path / "data").start()
    try:
        with Client(server.target) as client:
            remote = lambda fitted, figures: RemoteEstimator(client, fitted, None, figures, people=2)  # noqa: E731
            out, figures = live_two_people(pair_clip, front, tmp_path, remote)
    finally:
        server.stop()
    check_two_people_on_the_plane(out, figures)
    assert figures["remote"]["skipped"] == 0


def test_people_option_is_checked(pair_clip, tmp_path, capsys):
    base = ["live", "--cameras", *pair_clip["videos"], "--rig", pair_clip["rig"], "--out", str(tmp_path / "p.jsonl")]
    assert main([*base, "--people", "0"]) == 2
    assert "--people must be 1 or more" in capsys.readouterr().err
    assert main([*base, "--people", "5"]) == 2
    assert "at most max_people = 4" in capsys.readouterr().err


def test_live_people_from_the_command_line(pair_clip, tmp_path):
    # Played in real time, the several-people pass keeps up with few of the clip's sets here, too
    # few for the association to start tracks in: this checks the command's wiring (its front
    # end and in-process associating 3D stage); the paced runs above check what it estimates.
    out, figures_out = tmp_path / "live.jsonl", tmp_path / "figures.json"
    argv = ["live", "--cameras", *pair_clip["videos"], "--rig", pair_clip["rig"], "--realtime", "--people", "2", "--out", str(out)]
    assert main([*argv, "--report-every", "0", "--figures-out", str(figures_out)]) == 0
    figures = json.loads(figures_out.read_text())
    assert figures["sets_estimated"] == figures["sets_detected"] == figures["front_end"]["sets"] >= 1
    assert figures["front_end"]["most_people"] == 2, "the several-people front end ran"
    assert len(out.read_text().splitlines()) == figures["sets_estimated"]
