"""The per-camera 2D hand tracker (clients/frontend/view_tracks.py) on synthetic hands: ids stay
with their hands as they move, cross the listing order and go unseen for a few frames."""

from __future__ import annotations

import numpy as np
import pytest
from handgraph.clients.frontend.view_tracks import MAX_MISS, ViewTracker, hand_distance


def _hand(centre, size: float = 60.0, seed: int = 0) -> np.ndarray:
    """[21, 2] a hand-sized cloud of joints around ``centre``, the same shape for one seed."""
    offsets = np.random.default_rng(seed).uniform(-0.5, 0.5, (21, 2)) * size
    return np.asarray(centre, dtype=np.float64) + offsets


def test_hand_distance_is_in_hand_sizes_and_inf_without_common_joints():
    a = _hand((100, 100))
    far = a + 120.0
    missing = np.full((21, 2), np.nan)
    cost = hand_distance(np.stack([a]), np.stack([a, a + 6.0, far, missing]))
    size = np.max(np.ptp(a, axis=0))
    np.testing.assert_allclose(cost[0, :3], [0.0, np.hypot(6, 6) / (size + 0.0), np.hypot(120, 120) / size], rtol=1e-9)
    assert cost[0, 3] == np.inf


def test_ids_follow_three_moving_hands_whatever_order_they_are_listed_in():
    rng = np.random.default_rng(5)
    tracker = ViewTracker()
    starts = np.array([[100.0, 100.0], [300.0, 120.0], [200.0, 400.0]])
    velocity = np.array([[6.0, 2.0], [-5.0, 3.0], [0.0, -4.0]])
    ids_of_hand = None
    for t in range(40):
        hands = np.stack([_hand(starts[k] + t * velocity[k], seed=k) for k in range(3)])
        hands += rng.normal(0, 1.0, hands.shape)  # detector noise, a pixel
        order = rng.permutation(3)
        ids = tracker.update(hands[order])
        by_hand = np.empty(3, dtype=np.int64)
        by_hand[order] = ids
        if ids_of_hand is None:
            ids_of_hand = by_hand
            assert sorted(ids_of_hand) == [0, 1, 2]
        np.testing.assert_array_equal(by_hand, ids_of_hand, err_msg=f"frame {t}")


def test_an_id_survives_a_short_miss_and_a_long_one_gives_a_new_id():
    tracker = ViewTracker()
    still = _hand((500, 300), seed=1)
    moving = [_hand((100 + 8 * t, 200), seed=2) for t in range(30)]
    first = tracker.update(np.stack([still, moving[0]]))
    for t in range(1, 5):
        np.testing.assert_array_equal(tracker.update(np.stack([still, moving[t]])), first)
    # the moving hand is hidden for 3 frames (it keeps moving); the still one stays
    for t in range(5, 8):
        np.testing.assert_array_equal(tracker.update(still[None]), first[:1])
    np.testing.assert_array_equal(tracker.update(np.stack([moving[8], still])), first[::-1], err_msg="back after 3 frames")
    # gone longer than MAX_MISS frames: a hand there again is a new hand
    for _ in range(MAX_MISS + 1):
        tracker.update(np.zeros((0, 21, 2)))
    again = tracker.update(np.stack([still]))
    assert again[0] not in first and again[0] == 2


def test_a_hand_far_from_every_track_starts_its_own_and_two_hands_never_share_an_id():
    tracker = ViewTracker()
    a, b = _hand((100, 100), seed=3), _hand((400, 100), seed=4)
    np.testing.assert_array_equal(tracker.update(np.stack([a])), [0])
    np.testing.assert_array_equal(tracker.update(np.stack([a, b])), [0, 1])
    # both near the one track: only one takes its id
    ids = tracker.update(np.stack([a + 2.0, a + 4.0, b]))
    assert len(set(ids.tolist())) == 3 and 0 in ids and ids[2] == 1


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="gate"):
        ViewTracker(gate=0.0)
