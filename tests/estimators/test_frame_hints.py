"""Detections' hints (assigned, view_track, body) on the streaming path: through
Detections.frame() and Detections.from_frames(), into FrameObservations."""

from __future__ import annotations

import numpy as np
import pytest

from handgraph.estimators.association import FrameObservations
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import Detections, HandSlot

CAMERAS = ("cam_0", "cam_1")
SLOTS = (HandSlot("left"), HandSlot("left", 1), HandSlot("right"))


def unassigned_detections(T=3, hints=True) -> Detections:
    """T frames, 2 views, 3 slots; slot 1 of view 1 lists no hand. With hints: view_track
    10 * view + slot + 100 * frame, body 7 on the left slots and -1 on the right one."""
    t, c, h = np.meshgrid(np.arange(T), np.arange(len(CAMERAS)), np.arange(len(SLOTS)), indexing="ij")
    keypoints = np.broadcast_to((100.0 * h + 10.0 * c + t)[..., None, None], (*t.shape, NUM_JOINTS, 2)).copy()
    keypoints[:, 1, 1] = np.nan
    confidence = np.full((*t.shape, NUM_JOINTS), 0.9)
    frames = np.arange(T) + 5
    extra = {}
    if hints:
        extra = dict(view_track=100 * t + 10 * c + h, body=np.where(h < 2, 7, -1))
    return Detections(keypoints, confidence, frames, frames / 30.0, CAMERAS, SLOTS, assigned=False, **extra)


def test_frame_carries_the_hints():
    detections = unassigned_detections()
    frame = detections.frame(2)
    assert frame.assigned is False
    np.testing.assert_array_equal(frame.view_track, detections.view_track[2])
    np.testing.assert_array_equal(frame.body, detections.body[2])
    plain = Detections(detections.keypoints, detections.confidence, detections.frames, detections.times, CAMERAS, SLOTS)
    assert plain.frame(0).assigned and plain.frame(0).view_track is None and plain.frame(0).body is None


def test_from_frames_gives_the_hints_back():
    detections = unassigned_detections()
    back = Detections.from_frames(detections)
    assert back.assigned is False
    np.testing.assert_array_equal(back.view_track, detections.view_track)
    np.testing.assert_array_equal(back.body, detections.body)
    assert Detections.from_frames(unassigned_detections(hints=False)).view_track is None


def test_from_frames_fills_a_hint_some_frames_lack_with_none():
    with_hints, without = unassigned_detections(), unassigned_detections(hints=False)
    joined = Detections.from_frames([with_hints.frame(0), without.frame(1)])
    np.testing.assert_array_equal(joined.view_track[0], with_hints.view_track[0])
    assert np.all(joined.view_track[1] == -1) and np.all(joined.body[1] == -1)


def test_from_frames_refuses_assigned_and_unassigned_together():
    detections = unassigned_detections(hints=False)
    assigned = Detections(detections.keypoints, detections.confidence, detections.frames, detections.times, CAMERAS, SLOTS)
    with pytest.raises(ValueError, match="mix assigned and unassigned"):
        Detections.from_frames([detections.frame(0), assigned.frame(1)])


def test_hints_reach_frame_observations():
    detections = unassigned_detections()
    observed = FrameObservations.from_detections(detections.frame(1))
    first, second = observed.views
    assert first.sides == ("left", "left", "right") and second.sides == ("left", "right")
    assert first.view_tracks.tolist() == [100, 101, 102] and second.view_tracks.tolist() == [110, 112]
    assert first.bodies.tolist() == [7, 7, -1] and second.bodies.tolist() == [7, -1]
    np.testing.assert_array_equal(second.keypoints[1], detections.keypoints[1, 1, 2])


def test_without_hints_the_slot_number_is_the_view_track():
    observed = FrameObservations.from_detections(unassigned_detections(hints=False).frame(1))
    assert observed.views[1].view_tracks.tolist() == [0, 2]
    assert observed.views[1].bodies.tolist() == [-1, -1]
