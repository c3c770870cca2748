"""The published keyframe-and-track schedule, as a pure function of per-frame scores (no models)."""

from __future__ import annotations

import numpy as np
import pytest
from handgraph.clients.frontend.tracking import Track, keyframe_order, schedule_tracks, walk_tracks


def tracker_over(trackable: np.ndarray, calls: list | None = None):
    """A follow() whose tracker can enter frame t only where trackable[t] (a lost hand, an
    occlusion, a cut elsewhere), recording each call."""

    def follow(keyframe: int, step: int, limit: int) -> int:
        if calls is not None:
            calls.append((keyframe, step, limit))
        tracked = 0
        for t in range(keyframe + step, limit, step):
            if not trackable[t]:
                break
            tracked += 1
        return tracked

    return follow


def test_keyframes_are_the_confident_frames_best_first():
    scores = np.array([0.2, 0.9, np.nan, 0.5, 0.9, 0.31, 0.3])
    # 0.3 itself is not above the threshold; NaN (no body) never is; ties go earlier frame first
    assert keyframe_order(scores).tolist() == [1, 4, 3, 5]
    assert keyframe_order(scores, threshold=0.6).tolist() == [1, 4]
    assert keyframe_order(np.full(5, np.nan)).size == 0


def test_one_keyframe_covers_a_sequence_the_tracker_never_loses():
    scores = np.array([0.1, 0.4, 0.8, 0.5, 0.2, 0.1])
    calls = []
    tracks = schedule_tracks(scores, tracker_over(np.ones(6, bool), calls))
    assert tracks == [Track(keyframe=2, first=0, last=5)]
    # forward first, to the end; then backward, to the start
    assert calls == [(2, +1, 6), (2, -1, -1)]


def test_a_lost_track_restarts_from_the_next_best_remaining_keyframe():
    # best keyframe 3; the tracker cannot enter frame 6 (say the hand is hidden there)
    scores = np.array([0.4, 0.5, 0.6, 0.95, 0.7, 0.5, 0.2, 0.35, 0.9, 0.4])
    trackable = np.ones(10, bool)
    trackable[6] = False
    calls = []
    tracks = schedule_tracks(scores, tracker_over(trackable, calls))
    # frames 0-5 from keyframe 3; then keyframe 8 (the best left: 4, 2, ... were tracked and removed)
    # covers 7-9 and stops at 6 going backward too; 6 is below the threshold, so it stays uncovered
    assert tracks == [Track(3, 0, 5), Track(8, 7, 9)]
    assert calls == [(3, +1, 10), (3, -1, -1), (8, +1, 10), (8, -1, 5)]


def test_frames_already_tracked_bound_the_next_track_and_are_never_keyframes():
    scores = np.array([0.9, 0.8, 0.7, 0.8, 0.85, 0.8])
    trackable = np.array([True, True, False, True, True, True])  # frame 2 cannot be entered
    tracks = schedule_tracks(scores, tracker_over(trackable))
    # keyframe 0 -> 0-1; keyframe 4 (0.85) -> 3-5 backward stops at 2; keyframe 2 (0.7) is left:
    # its own frame is covered although neither neighbour can track into it
    assert tracks == [Track(0, 0, 1), Track(4, 3, 5), Track(2, 2, 2)]
    covered = np.concatenate([list(t.frames) for t in tracks])
    assert sorted(covered.tolist()) == list(range(6)), "no frame twice, every keyframe covered"


def test_a_keyframe_between_two_tracks_is_bounded_on_both_sides():
    scores = np.array([0.9, 0.2, 0.5, 0.2, 0.95])
    trackable = np.array([True, False, True, False, True])
    calls = []
    tracks = schedule_tracks(scores, tracker_over(trackable, calls))
    assert tracks == [Track(4, 4, 4), Track(0, 0, 0), Track(2, 2, 2)]
    assert calls[-2:] == [(2, +1, 4), (2, -1, 0)]


def test_nothing_confident_means_no_track():
    calls = []
    assert schedule_tracks(np.array([0.1, 0.29, np.nan]), tracker_over(np.ones(3, bool), calls)) == []
    assert calls == []


def test_a_follow_that_overruns_its_limit_is_an_error():
    with pytest.raises(ValueError, match="expected 0..2"):
        schedule_tracks(np.array([0.9, 0.1, 0.1]), lambda keyframe, step, limit: 5)


def test_the_walk_asks_for_each_frame_of_the_schedule_in_order_and_gives_the_same_tracks():
    """walk_tracks passes on what a generator follow asks for (frame, step) and what it is sent."""
    scores = np.array([0.4, 0.5, 0.6, 0.95, 0.7, 0.5, 0.2, 0.35, 0.9, 0.4])
    trackable = np.ones(10, bool)
    trackable[6] = False

    def follow(keyframe: int, step: int, limit: int):
        assert (yield keyframe, step) == f"image {keyframe}"
        tracked = 0
        for t in range(keyframe + step, limit, step):
            assert (yield t, step) == f"image {t}"
            if not trackable[t]:
                break
            tracked += 1
        return tracked

    walk = walk_tracks(scores, follow)
    asked = [next(walk)]
    try:
        while True:
            asked.append(walk.send(f"image {asked[-1][0]}"))
    except StopIteration as done:
        tracks = done.value
    assert tracks == schedule_tracks(scores, tracker_over(trackable)) == [Track(3, 0, 5), Track(8, 7, 9)]
    frames = [t for t, _ in asked]
    assert frames == [3, 4, 5, 6, 3, 2, 1, 0, 8, 9, 8, 7, 6]
    assert [step for _, step in asked] == [1] * 4 + [-1] * 4 + [1] * 2 + [-1] * 3
