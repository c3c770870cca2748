"""What the live front end saves per frame set, and that it changes no result.

Batched hand crops: a set's landmark tracks of every camera advance in one hand-model run (and
one palm-detector run for the hands lost), giving each track exactly what its own update gives
(so offline `detect`, which updates tracks one by one, is unchanged). The sample clip is taken
every third frame, so that hands move far enough between sets for some tracks to be re-detected.

Frames converted on demand: a reader grabs every frame but converts one only while the front end
wants a set, and then at once the newest it has; frames no set was formed of count as skipped
sets (grouped and dropped), so a run's figures still add up.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from handgraph.clients.frontend.sample_clip import load_photo, write_sample_clip, write_video
from handgraph.clients.frontend.stages import HandBox
from handgraph.clients.frontend.tracking import LandmarkTracker, update_landmark_trackers
from handgraph.clients.frontend.video import open_videos
from handgraph.clients.live.causal import CausalFrontEnd
from handgraph.clients.live.figures import LiveFigures
from handgraph.clients.live.framesets import FrameSetGrouper
from handgraph.clients.live.sources import CameraReader, FrameBoard, TimedFrame, open_source
from handgraph.estimators.io import read_rig

STRIDE = 3
FRAMES = 12
WAIT_S = 30.0  # bounds for condition waits: a loaded machine is slow, never wrong


@pytest.fixture(scope="module")
def strided(tmp_path_factory, bus_photo_path):
    """The sample clip's rig and every STRIDE-th frame set ([C] BGR images each)."""
    written = write_sample_clip(tmp_path_factory.mktemp("sample"), FRAMES, photo=load_photo())
    with open_videos([str(v) for v in written.videos]) as videos:
        sets = [images for t, (_, images) in enumerate(videos) if t % STRIDE == 0]
    return read_rig(written.rig), sets


def test_one_batch_of_every_views_hand_crops_equals_the_crops_run_one_by_one(front, strided):
    _, sets = strided
    crops = []
    for image in sets[0]:  # three boxes of different places, sizes and turns in each view
        height, width = image.shape[:2]
        crops += [(image, HandBox((width * f, height * f), (height * f / 2, height * f / 2), f - 0.5)) for f in (0.3, 0.5, 0.7)]
    batched = front.hand.estimate_crops(crops)
    assert len(batched) == len(crops)
    for (image, box), hand in zip(crops, batched):
        alone = front.hand(image, box)
        assert np.array_equal(alone.keypoints, hand.keypoints, equal_nan=True) and np.array_equal(alone.scores, hand.scores)
        assert (alone.side, alone.side_score, alone.presence) == (hand.side, hand.side_score, hand.presence)


def test_tracks_advanced_together_are_the_tracks_advanced_one_by_one(front, strided):
    rig, sets = strided
    batched, alone = CausalFrontEnd(front, rig, batch_hands=True), CausalFrontEnd(front, rig, batch_hands=False)
    for images in sets:
        keypoints, confidence = batched.step(images)
        expected, expected_confidence = alone.step(images)
        assert np.array_equal(keypoints, expected, equal_nan=True) and np.array_equal(confidence, expected_confidence)
    assert batched.counts == alone.counts
    assert batched.counts["keyframes"] > 0 and batched.counts["redetections"] > 0, "the clip exercises tracking and re-detection"


def test_update_landmark_trackers_gives_each_tracker_its_own_update(front, strided):
    rig, sets = strided
    seeds = CausalFrontEnd(front, rig)
    seeds.step(sets[0])  # keyframes: each view's tracks start here
    starts = [(c, s) for c in range(len(rig)) for s in range(2) if seeds._tracks[c][s] is not None]
    assert starts
    pairs = []
    for c, s in starts:
        box = seeds._tracks[c][s].next_box  # where each view's hand is after the keyframe
        one, other = LandmarkTracker(front.hand, front.palm), LandmarkTracker(front.hand, front.palm)
        one.init(sets[0][c], box)
        other.init(sets[0][c], box)
        pairs.append((c, one, other))
    for images in sets[1:]:
        together = update_landmark_trackers([other for _, _, other in pairs], [images[c] for c, _, _ in pairs])
        for (c, one, other), box in zip(pairs, together):
            assert one.update(images[c]) == box
            assert (one.last is None) == (other.last is None)
            if one.last is not None:
                assert np.array_equal(one.last.keypoints, other.last.keypoints, equal_nan=True)
            assert one.redetections == other.redetections


# ---------------------------------------------------------------------------------------------
# Readers convert only the frames a set takes


def test_a_reader_converts_frames_only_while_a_set_is_wanted_and_then_the_newest_at_once(tmp_path):
    shades = [0, 40, 80, 120, 160, 200, 240]
    path = write_video(tmp_path / "v.mp4", [np.full((32, 32, 3), v, np.uint8) for v in shades], fps=10.0)
    board = FrameBoard(1)
    board.demand.met()  # the front end is busy: nothing is converted
    reader = CameraReader("cam0", open_source(str(path), realtime=True, fps=20.0), board, 0).start()
    try:
        assert reader.wait_for(lambda r: r.frames >= 3, WAIT_S)
        assert board.frames[0] is None, "frames grabbed while no set is wanted are not converted"
        board.demand.ask()
        with board.condition:
            assert board.condition.wait_for(lambda: board.frames[0] is not None, WAIT_S)
            first = board.frames[0]
        assert first.index >= 2, "the newest frame grabbed when the set was asked for, not the first"
        assert abs(float(first.image.mean()) - shades[first.index]) < 8  # that frame's own pixels (mp4v is lossy)
        assert reader.wait_for(lambda r: r.state == "ended", WAIT_S)
        assert board.frames[0].index == len(shades) - 1, "while wanted, every frame is converted"
    finally:
        reader.stop()


def test_frames_no_set_was_formed_of_are_counted_as_sets_skipped():
    board = FrameBoard(2)
    grouper = FrameSetGrouper(board, period_s=0.1)
    stop = threading.Event()
    for c in range(2):
        board.publish(c, TimedFrame(np.zeros((4, 6, 3), np.uint8), 1.0, 0))
    assert grouper.next_set(stop).skipped == 0
    board.publish(0, TimedFrame(np.zeros((4, 6, 3), np.uint8), 1.3, 3))  # frames 1 and 2 never converted
    board.publish(1, TimedFrame(np.zeros((4, 6, 3), np.uint8), 1.3, 3))
    later = grouper.next_set(stop)
    assert (later.skipped, later.index) == (2, 3), "two sets skipped: this one is the fourth instant"
    figures = LiveFigures(("cam0", "cam1"))
    figures.sets_skipped(later.skipped)
    figures.set_grouped(later.skew)
    snapshot = figures.snapshot()
    assert (snapshot["sets_grouped"], snapshot["sets_dropped"]) == (3, 2)


def test_no_set_is_formed_while_none_is_wanted():
    board = FrameBoard(1)
    grouper = FrameSetGrouper(board, period_s=0.1)
    stop = threading.Event()
    board.demand.met()
    board.publish(0, TimedFrame(np.zeros((4, 6, 3), np.uint8), 1.0, 0))  # a frame converted just as the last set was formed
    assert grouper.next_set(stop, timeout=0.3) is None
    board.demand.ask()
    assert grouper.next_set(stop, timeout=WAIT_S).frames[0].index == 0
