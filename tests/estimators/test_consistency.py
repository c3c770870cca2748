"""The camera consistency check: wrong-order videos and displaced detections are named, a real
recording passes, and what 2 and 3 cameras can tell."""

import numpy as np
import pytest

from handgraph.estimators.consistency import FIT_RATIO, check_consistency, hand_sizes
from handgraph.estimators.io import read_caliscope_holistic, read_rig
from handgraph.estimators.simulation import simulate_operating_room
from handgraph.estimators.types import Detections

# Near cameras at different places around the table (opposite cameras at one height are a
# mirror pair: swapping them fits a mirrored scene, which no check of geometry can tell).
FOUR = ("far0", "near0", "near2", "near5")


def _with(detections: Detections, keypoints, confidence) -> Detections:
    return Detections(keypoints, confidence, detections.frames, detections.times, detections.cameras, detections.hands)


def swapped(detections: Detections, a: str, b: str) -> Detections:
    """Camera a's detections given as b's and b's as a's: two videos in each other's place."""
    i, j = detections.cameras.index(a), detections.cameras.index(b)
    keypoints, confidence = detections.keypoints.copy(), detections.confidence.copy()
    keypoints[:, [i, j]], confidence[:, [i, j]] = keypoints[:, [j, i]], confidence[:, [j, i]]
    return _with(detections, keypoints, confidence)


def shifted(detections: Detections, camera: str, hands: float) -> Detections:
    """Camera's detections moved right by ``hands`` x its median hand size."""
    c = detections.cameras.index(camera)
    keypoints = detections.keypoints.copy()
    keypoints[:, c, ..., 0] += hands * np.nanmedian(hand_sizes(keypoints[:, c]))
    return _with(detections, keypoints, detections.confidence)


@pytest.fixture(scope="module", params=["L0", "L1", "L2"])
def room(request):
    return simulate_operating_room(request.param, frames=90, seed=1)


def _subset(sequence, names):
    return sequence.rig.subset(names), sequence.detections.select_cameras(names)


def test_clean_rigs_fit(room):
    for rig, detections in ((room.rig, room.detections), _subset(room, FOUR)):
        report = check_consistency(rig, detections)
        assert report.misfits == () and report.messages() == [], [(c.name, c.ratio) for c in report.cameras]


def test_twelve_cameras_name_two_swapped_videos(room):
    report = check_consistency(room.rig, swapped(room.detections, "far2", "near3"))
    assert {c.name for c in report.misfits} == {"far2", "near3"}
    assert report.far_off
    assert "'far2'" in " ".join(report.messages()) and "'near3'" in " ".join(report.messages())


def test_four_cameras_name_two_swapped_videos(room):
    rig, detections = _subset(room, FOUR)
    report = check_consistency(rig, swapped(detections, "near0", "near5"))
    assert {c.name for c in report.misfits} == {"near0", "near5"}


@pytest.mark.parametrize("cameras", [None, FOUR])
def test_a_shifted_camera_is_named(room, cameras):
    rig, detections = (room.rig, room.detections) if cameras is None else _subset(room, cameras)
    report = check_consistency(rig, shifted(detections, "near5", 0.75))
    assert [c.name for c in report.misfits] == ["near5"]
    assert report.misfits[0].ratio > FIT_RATIO


def test_three_cameras_name_a_video_from_another_camera(room):
    """One of 3 cameras given a fourth camera's video: its two partners agree, so it is named."""
    names = ("near0", "near3", "near6")
    rig = room.rig.subset(names)
    detections = room.detections.select_cameras(names)
    wrong = room.detections.select_cameras(("near1",))
    keypoints, confidence = detections.keypoints.copy(), detections.confidence.copy()
    keypoints[:, 1], confidence[:, 1] = wrong.keypoints[:, 0], wrong.confidence[:, 0]
    report = check_consistency(rig, _with(detections, keypoints, confidence))
    assert [c.name for c in report.misfits] == ["near3"]
    assert report.note is None  # named by its partners: no ambiguity


@pytest.mark.parametrize("cameras", [("near0", "near3", "near6"), ("far0", "near2", "near5")])
def test_three_cameras_name_a_shifted_camera_or_say_they_cannot_tell(room, cameras):
    rig, detections = _subset(room, cameras)
    report = check_consistency(rig, shifted(detections, cameras[1], 1.5))
    assert report.misfits
    if report.note is None:  # its two partners agree: named for sure
        assert [c.name for c in report.misfits] == [cameras[1]]
    else:  # named by the transfer residual alone (L2's far camera: another one is)
        assert "cannot be told for sure" in report.note and report.note in report.messages()


def test_two_cameras_decide_nothing(room):
    rig, detections = _subset(room, ("near0", "near2"))
    report = check_consistency(rig, swapped(detections, "near0", "near2"))
    assert report.misfits == ()
    assert "needs 3 cameras" in report.note
    assert np.isfinite(report.pairs[0, 1])  # the pair's figure is still measured


@pytest.fixture(scope="module")
def recording(caliscope_dir):
    rig = read_rig(caliscope_dir / "calibration.toml")
    return rig, read_caliscope_holistic(caliscope_dir / "detections_holistic.csv", rig.names)


def test_the_real_recording_fits(recording):
    rig, detections = recording
    report = check_consistency(rig, detections)
    assert all(c.verdict == "fits" for c in report.cameras), [(c.name, c.ratio) for c in report.cameras]
    for name in rig.names:  # and so does every 3-camera part of it
        names = [n for n in rig.names if n != name]
        assert check_consistency(rig.subset(names), detections.select_cameras(names)).misfits == ()


def test_the_real_recording_with_two_videos_swapped_is_refused(recording):
    rig, detections = recording
    report = check_consistency(rig, swapped(detections, "cam_0", "cam_2"))
    assert report.far_off
    assert {c.name for c in report.misfits} == {"cam_0", "cam_2"}
