"""How the client library assembles a Smooth's frames, as they come off the wire, into Poses
(clients/client.py): a frame sent without a hand carries none of the per-hand fields, and the
sequence keeps them with NaN there (fixed slots and an association session's varying hands)."""

from __future__ import annotations

import numpy as np
from handgraph.clients.client import _every_hand, _uncertainty_filled
from handgraph.estimators.types import FramePoses, HandSlot, Poses
from handgraph.v1.convert import poses_from_proto, poses_to_proto

HANDS = (HandSlot("left"), HandSlot("right"))


def batch_result(seed=0, lags=2) -> Poses:
    """A batch result of 4 frames with covariances, lag covariances of ``lags`` lags and a
    smoothing bias; no hand valid in frame 2 (the server sends it without hands)."""
    rng = np.random.default_rng(seed)
    T, H = 4, len(HANDS)
    valid = rng.random((T, H, 21)) > 0.2
    valid[2] = False
    a = rng.normal(0, 1e-3, size=(T, H, 21, 3, 3))
    return Poses(
        np.arange(T), np.arange(T) / 30, rng.normal(0, 0.3, size=(T, H, 21, 3)), valid, np.full((T, H, 21), 2),
        np.ones((T, H, 21)), HANDS, covariance=a @ np.swapaxes(a, -1, -2), lag_covariance=rng.normal(0, 1e-7, size=(T, H, 21, lags, 3, 3)),
        smoothing_bias=rng.normal(0, 3e-3, size=(T, H, 21, 3)),
    )  # fmt: skip


def received(poses: Poses, hands) -> list[FramePoses]:
    """The frames as the client reads them off the wire."""
    return [poses_from_proto(poses_to_proto(poses.frame(t), t), hands) for t in range(len(poses))]


def float32(values: np.ndarray) -> np.ndarray:
    return values.astype(np.float32).astype(np.float64)


def test_a_smooth_keeps_the_smoothing_bias_of_every_frame():
    sent = batch_result()
    frames = received(sent, HANDS)
    assert frames[2].smoothing_bias is None and frames[2].lag_covariance is None  # nothing sent for it
    poses = Poses.from_frames(_uncertainty_filled(frames), hands=HANDS)
    np.testing.assert_array_equal(poses.smoothing_bias, float32(sent.smoothing_bias))  # NaN where not valid
    assert np.isnan(poses.smoothing_bias[2]).all()
    np.testing.assert_array_equal(poses.lag_covariance[sent.valid], float32(sent.lag_covariance[sent.valid]))


def test_an_association_session_keeps_each_hands_smoothing_bias_under_its_row():
    """Its hands vary by frame: each frame's bias lands in its hands' rows, NaN elsewhere."""
    sent = batch_result(1)
    frames = received(sent, None)  # the frames' own hands: those sent
    assert frames[2].hands == ()
    poses = _every_hand(frames)
    assert poses.hands == HANDS
    np.testing.assert_array_equal(poses.smoothing_bias, float32(sent.smoothing_bias))
    plain = _every_hand(received(Poses(**{**vars(sent), "smoothing_bias": None}), None))
    assert plain.smoothing_bias is None and plain.lag_covariance is not None


def test_a_smooth_of_four_lags_keeps_them_for_fixed_and_varying_hands():
    """Batch's debiased kind sends 4 lags (fields 9 and 11): the client's Poses has all 4, NaN in
    the frame sent without hands, for a session's fixed slots and an association session's."""
    sent = batch_result(2, lags=4)
    frames = received(sent, HANDS)
    assert frames[0].lag_covariance.shape == (2, 21, 4, 3, 3) and frames[2].lag_covariance is None
    for poses in (Poses.from_frames(_uncertainty_filled(frames), hands=HANDS), _every_hand(received(sent, None))):
        assert poses.hands == HANDS and poses.lag_covariance.shape == (4, 2, 21, 4, 3, 3)
        np.testing.assert_array_equal(poses.lag_covariance[sent.valid], float32(sent.lag_covariance[sent.valid]))
        assert np.isnan(poses.lag_covariance[2]).all()
