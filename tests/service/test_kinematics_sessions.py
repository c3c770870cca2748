"""Motion metrics from the service (issue 14, item 5) on the in-process seam (MemoryJournal,
InlineWorkerPool): the Smooth summary's metrics, GetKinematics on a live session's committed
results (across a restart too), and the refusals; then one real-server round trip."""

from __future__ import annotations

import dataclasses
import pickle

import grpc
import numpy as np
import pytest
from handgraph.clients.client import Client, ServiceError
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.kinematics import KinematicsConfig, kinematics
from handgraph.estimators.methods import estimate
from handgraph.estimators.multiperson import poses_by_track
from handgraph.estimators.types import FramePoses, HandSlot, Poses
from handgraph.service import servicer
from handgraph.service.errors import FailedPrecondition
from handgraph.service.journal import MemoryJournal
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    InvalidFields,
    config_to_struct,
    kinematics_config,
    kinematics_from_proto,
    kinematics_to_proto,
    poses_from_proto,
    poses_to_proto,
)

from test_association_sessions import crew_frames, crew_request  # noqa: F401  (fixtures)
from test_sessions import ALICE, counter, frames, managers, request_for, run, stream  # noqa: F401  (fixtures)

# Windows of 1 s over the 2 s test sequence; a few draws, so that the intervals are compared too.
CONFIG = KinematicsConfig(window_s=1.0, resamples=4)


def assert_same_rows(mine, theirs) -> None:
    """Equal metric tables, NaN equal to NaN."""
    assert len(mine) == len(theirs) > 0
    np.testing.assert_equal([dataclasses.astuple(r) for r in mine], [dataclasses.astuple(r) for r in theirs])


def assert_close_rows(mine, theirs) -> None:
    """Metric tables whose labels are equal and whose figures agree to 1e-6 relative (metrics of
    poses an ulp of float32 apart), NaN equal to NaN."""
    assert len(mine) == len(theirs) > 0
    for a, b in zip(mine, theirs):
        assert (a.person, a.hand, a.point, a.window_start_s, a.window_end_s, a.metric, a.unit) == (
            b.person, b.hand, b.point, b.window_start_s, b.window_end_s, b.metric, b.unit
        )  # fmt: skip
        np.testing.assert_allclose([a.value, a.ci_low, a.ci_high], [b.value, b.ci_low, b.ci_high], rtol=1e-6, atol=1e-12, equal_nan=True)


def as_sent(poses: Poses) -> Poses:
    """The poses a client receives (joints, covariances, lag covariances and smoothing bias
    float32 on the wire)."""
    rounded = dataclasses.replace(poses, joints=poses.joints.astype(np.float32))
    if poses.covariance is not None:
        rounded.covariance = poses.covariance.astype(np.float32).astype(np.float64)
    if poses.lag_covariance is not None:
        rounded.lag_covariance = poses.lag_covariance.astype(np.float32).astype(np.float64)
    if poses.smoothing_bias is not None:
        rounded.smoothing_bias = poses.smoothing_bias.astype(np.float32).astype(np.float64)
    return rounded


def test_the_smooth_summary_carries_the_metrics_of_its_poses(managers, request_for, stream_sequence):
    manager = managers()
    detections = stream_sequence[1]

    async def scenario():
        session = await manager.create(ALICE, request_for())
        return await manager.smooth(session, detections, "batch", None, None, CONFIG)

    poses, span = run(scenario())
    assert (span.frames, span.first_time_s, span.last_time_s) == (len(poses), poses.times[0], poses.times[-1])
    assert_same_rows(span.metrics.rows, kinematics(as_sent(poses), CONFIG).rows)
    wire = kinematics_from_proto(pb.Kinematics.FromString(kinematics_to_proto(span).SerializeToString()))
    assert_same_rows(wire.metrics.rows, span.metrics.rows)
    assert (wire.metrics.notes, wire.metrics.uncertainty, wire.frames) == (span.metrics.notes, span.metrics.uncertainty, span.frames)


def test_get_kinematics_gives_the_metrics_of_the_committed_results(managers, request_for, frames, stream_sequence):
    manager = managers()
    hands = stream_sequence[1].hands

    async def scenario():
        session = await manager.create(ALICE, request_for())
        results = [outcome.poses for outcome in await stream(manager, session, frames[:40])]
        since = results[10].time
        return results, await manager.kinematics(session, None, CONFIG), await manager.kinematics(session, since, CONFIG)

    results, whole, recent = run(scenario())
    assert whole.frames == 40 and recent.frames == 30
    assert_same_rows(whole.metrics.rows, kinematics(as_sent(Poses.from_frames(results, hands)), CONFIG).rows)
    assert_same_rows(recent.metrics.rows, kinematics(as_sent(Poses.from_frames(results[10:], hands)), CONFIG).rows)


def test_a_restart_keeps_the_frames_of_the_metrics(managers, request_for, frames):
    """The kept frames travel in the checkpoint: a restarted server (checkpoint after frame 29,
    then replay) gives the same metrics as the server that streamed them."""
    journal = MemoryJournal()
    before, after = managers(journal, 15), managers(journal, 15)

    async def scenario():
        session = await before.create(ALICE, request_for("s"))
        await stream(before, session, frames[:36])
        first = await before.kinematics(session, None, CONFIG)
        await after.recover()
        return first, await after.kinematics(after.get(ALICE, "s"), None, CONFIG)

    first, restarted = run(scenario())
    assert counter(after, "handgraph_restored_checkpoints_total") == 1
    assert first.frames == restarted.frames == 36
    assert_same_rows(restarted.metrics.rows, first.metrics.rows)


def test_too_few_frames_are_a_failed_precondition(managers, request_for, frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, request_for())
        await stream(manager, session, frames[:5])
        await manager.kinematics(session, None, CONFIG)

    with pytest.raises(FailedPrecondition, match="too few frames") as refused:
        run(scenario())
    assert (refused.value.kind, refused.value.subject) == ("KINEMATICS", "frames")


def test_an_association_session_gives_the_metrics_of_its_hand_tracks(managers, crew_request, crew_frames):
    """Its hands vary by frame: the metrics are those of one slot per hand track, as a recording
    streamed through the AssociatingSmoother lays them out (and across a restart too)."""
    journal = MemoryJournal()
    manager, restarted = managers(journal, 10), managers(journal, 10)

    async def scenario():
        session = await manager.create(ALICE, crew_request("crew"))
        results = [outcome.poses for outcome in await stream(manager, session, crew_frames)]
        live = await manager.kinematics(session, None, CONFIG)
        await restarted.recover()
        return results, live, await restarted.kinematics(restarted.get(ALICE, "crew"), None, CONFIG)

    results, live, after_restart = run(scenario())
    tracks = poses_by_track([dataclasses.replace(frame, joints=frame.joints.astype(np.float32).astype(np.float64)) for frame in results])
    assert live.frames == len(crew_frames) and len(tracks.hands) >= 6
    expected = kinematics(tracks, CONFIG)
    assert_same_rows(live.metrics.rows, expected.rows)
    assert {row.person for row in live.metrics.rows} == {0, 1, 2}, "three people's metrics"
    assert_same_rows(after_restart.metrics.rows, expected.rows)


def test_an_association_session_with_covariances_draws_its_metrics_from_them(managers, crew_request, crew_frames):
    """With compute_covariance, each hand track's smoother gives its frames covariances and lag
    covariances: the track's slot carries them (poses_by_track), and GetKinematics' intervals
    draw from them correlated across frames, as a client's own metrics of the frames sent do."""
    manager = managers(MemoryJournal(), 10)
    request = crew_request("crew-covariances")
    request.config.CopyFrom(config_to_struct(COVARIANCES))

    async def scenario():
        session = await manager.create(ALICE, request)
        results = [outcome.poses for outcome in await stream(manager, session, crew_frames)]
        return results, await manager.kinematics(session, None, CONFIG)

    results, live = run(scenario())

    def sent(frame):  # joints and covariances as the wire carries them, float32 (None in a frame without hands)
        return dataclasses.replace(frame, **{
            name: getattr(frame, name).astype(np.float32).astype(np.float64)
            for name in ("joints", "covariance", "lag_covariance") if getattr(frame, name) is not None
        })  # fmt: skip

    tracks = poses_by_track([sent(frame) for frame in results])
    assert tracks.lag_covariance is not None and len(tracks.hands) >= 6
    assert np.isfinite(tracks.covariance[tracks.valid]).all()
    both = tracks.valid[1:] & tracks.valid[:-1]
    assert np.isfinite(tracks.lag_covariance[1:, :, :, 0][both]).mean() > 0.99
    expected = kinematics(tracks, CONFIG)
    assert "correlated across frames" in live.metrics.uncertainty and live.metrics.uncertainty == expected.uncertainty
    assert_same_rows(live.metrics.rows, expected.rows)


@pytest.mark.parametrize("window_s, resamples, field", [(-1.0, 0, "window_s"), (0.2, 0, "window_s"), (float("nan"), 0, "window_s"), (10.0, 101, "resamples")])
def test_bad_metrics_parameters_name_their_field(window_s, resamples, field):
    with pytest.raises(InvalidFields) as refused:
        kinematics_config(window_s, resamples, 100, 0, "window_s", "resamples")
    assert [v.field for v in refused.value.violations] == [field]


def test_metrics_too_large_for_a_response_are_replaced_by_a_note(managers, request_for, stream_sequence, monkeypatch):
    manager = managers()

    async def scenario():
        return await manager.smooth(await manager.create(ALICE, request_for()), stream_sequence[1], "dlt", None, None, CONFIG)

    poses, span = run(scenario())
    message = kinematics_to_proto(span)
    monkeypatch.setattr(servicer, "KINEMATICS_BYTES", message.ByteSize() // 2)
    *_, response = servicer._smooth_results(poses, span, "dlt")
    assert not response.summary.kinematics.rows and response.summary.frames == len(poses)
    assert response.summary.kinematics.notes[-1].endswith("ask for windows of at least 2 s")


def test_the_metrics_over_a_real_server(shared_server, stream_sequence):
    """Smooth with the metrics, GetKinematics on the streamed session, and a bad window."""
    rig, detections = stream_sequence
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        poses, smoothed = session.smooth_kinematics(detections, window_s=1.0, resamples=4)
        assert_same_rows(smoothed.metrics.rows, kinematics(poses, CONFIG).rows)
        results = list(session.stream(detections.slice(0, 40)))
        live = session.kinematics(window_s=1.0, resamples=4)
        assert live.frames == 40
        assert_same_rows(live.metrics.rows, kinematics(Poses.from_frames(results, session.hands), CONFIG).rows)
        for bad, field in (({"window_s": -1.0}, "window_s"), ({"since_s": float("nan")}, "since_s")):
            with pytest.raises(ServiceError) as refused:
                session.kinematics(**bad)
            assert refused.value.code == grpc.StatusCode.INVALID_ARGUMENT
            assert field in refused.value.details


COVARIANCES = EstimatorConfig(compute_covariance=True)


@pytest.fixture(scope="module")
def with_covariances(stream_sequence) -> Poses:
    """The in-process batch estimate of the test sequence with covariances and lag covariances."""
    rig, detections = stream_sequence
    return estimate(rig, detections, method="batch", config=COVARIANCES)


def test_a_smooth_with_covariances_returns_their_lags_and_correlated_metrics(shared_server, stream_sequence, with_covariances):
    """With compute_covariance, Smooth's poses carry the lag covariances of an in-process batch
    estimate (float32 on the wire), and the summary's metrics, those of the poses as received,
    draw their noise correlated across frames from them."""
    rig, detections = stream_sequence
    local = with_covariances
    with Client(shared_server.target) as client, client.session(rig, COVARIANCES, hands=detections.hands) as session:
        poses, smoothed = session.smooth_kinematics(detections, window_s=1.0, resamples=4)
    assert poses.lag_covariance is not None and np.isfinite(poses.lag_covariance).mean() > 0.9
    # float32's rounding of values the worker's process computes to within ~1e-15 relative of
    # these: where a value lies that close to a float32 rounding boundary (a few in 1e4 on some
    # machines' BLAS), the two round to neighbouring floats, so equal to an ulp, NaN where NaN.
    scale = np.nanmax(np.abs(local.covariance))
    np.testing.assert_allclose(poses.lag_covariance, local.lag_covariance, rtol=2.0**-23, atol=1e-12 * scale, equal_nan=True)
    np.testing.assert_allclose(poses.covariance, local.covariance, rtol=2.0**-23, atol=1e-12 * scale, equal_nan=True)
    mine = kinematics(poses, CONFIG)
    assert_same_rows(smoothed.metrics.rows, mine.rows)
    assert_close_rows(smoothed.metrics.rows, kinematics(as_sent(local), CONFIG).rows)
    assert smoothed.metrics.uncertainty == mine.uncertainty
    assert "correlated across frames" in smoothed.metrics.uncertainty


DEBIASED = EstimatorConfig(compute_covariance=True, covariance_kind="debiased")


def test_a_debiased_smooth_returns_the_smoothing_bias_of_an_in_process_estimate(shared_server, stream_sequence):
    """With covariance_kind "debiased", Smooth's poses carry batch's smoothing bias as the
    in-process estimate computes it (float32 on the wire, NaN where a joint is not valid), and the
    summary's metrics are those of the poses as received, bias included."""
    rig, detections = stream_sequence
    local = estimate(rig, detections, method="batch", config=DEBIASED)
    assert local.smoothing_bias is not None
    with Client(shared_server.target) as client, client.session(rig, DEBIASED, hands=detections.hands) as session:
        poses, smoothed = session.smooth_kinematics(detections, window_s=1.0, resamples=4)
    assert poses.smoothing_bias is not None and np.isfinite(poses.smoothing_bias[poses.valid]).all()
    np.testing.assert_array_equal(poses.valid, local.valid)
    # float32's rounding (half an ulp) of values the worker's process computes to within ~1e-12
    # relative of these (their last float64 digits move, unlike the posterior kind's), so at most
    # an ulp apart; the debiased covariances' smallest entries move by ~1e-13 of the largest.
    np.testing.assert_allclose(poses.smoothing_bias, local.smoothing_bias, rtol=2.0**-23, atol=1e-15, equal_nan=True)
    scale = np.nanmax(np.abs(local.covariance))
    np.testing.assert_allclose(poses.covariance, local.covariance, rtol=2.0**-23, atol=1e-6 * scale, equal_nan=True)
    assert_same_rows(smoothed.metrics.rows, kinematics(poses, CONFIG).rows)


def test_pose_chunks_stay_under_their_size_with_lag_covariances(with_covariances, monkeypatch):
    """A frame with covariances and lag covariances is ~7x one without: Smooth's pose chunks are
    cut by size too, so the most hands a session may have still fit a response."""
    poses = with_covariances
    frame_bytes = [poses_to_proto(poses.frame(i), i).ByteSize() for i in range(len(poses))]
    monkeypatch.setattr(servicer, "POSE_CHUNK_BYTES", 10 * max(frame_bytes))
    *chunks, summary = servicer._smooth_results(poses, None, "batch")
    sizes = [sum(frame.ByteSize() for frame in response.chunk.frames) for response in chunks]
    assert len(chunks) == 6 and max(sizes) <= servicer.POSE_CHUNK_BYTES and summary.summary.frames == len(poses)
    sent = [frame for response in chunks for frame in response.chunk.frames]
    assert [frame.sequence for frame in sent] == list(range(len(poses)))
    received = Poses.from_frames([poses_from_proto(frame, poses.hands) for frame in sent], poses.hands)
    np.testing.assert_array_equal(received.lag_covariance, as_sent(poses).lag_covariance)


def test_a_live_session_with_covariances_draws_its_metrics_from_them(shared_server, stream_sequence):
    """A live session whose config computes covariances keeps them with its committed frames:
    GetKinematics' intervals draw from them, correlated across frames, and its metrics are those
    of the streamed results (covariances included, float32 on the wire)."""
    rig, detections = stream_sequence
    with Client(shared_server.target) as client, client.session(rig, COVARIANCES, hands=detections.hands) as session:
        results = list(session.stream(detections.slice(0, 40)))
        live = session.kinematics(window_s=1.0, resamples=4)
    streamed = Poses.from_frames(results, detections.hands)
    assert streamed.lag_covariance is not None and np.isfinite(streamed.lag_covariance[2:][streamed.valid[2:]]).all()
    mine = kinematics(streamed, CONFIG)
    assert live.frames == 40 and live.metrics.uncertainty == mine.uncertainty
    assert "correlated across frames" in live.metrics.uncertainty
    assert_same_rows(live.metrics.rows, mine.rows)


def test_kept_frames_keep_a_smoothing_bias_as_sent():
    """A frame kept for GetKinematics keeps its smoothing bias as the wire carried it (float32),
    NaN where its joints are not valid; one kept before the field existed (an older checkpoint's)
    has none, so its metrics come from the joints as before."""
    from handgraph.service.workers import _as_sent

    rng = np.random.default_rng(5)
    hands = (HandSlot("left"), HandSlot("right"))
    valid = rng.random((2, 21)) > 0.3
    bias = np.where(valid[..., None], rng.normal(0, 3e-3, size=(2, 21, 3)), np.nan)
    frame = FramePoses(4, 0.2, rng.normal(size=(2, 21, 3)), valid, np.ones((2, 21)), np.ones((2, 21)), hands, smoothing_bias=bias)
    kept = _as_sent(frame)
    assert kept.smoothing_bias.dtype == np.float32
    np.testing.assert_array_equal(kept.as_frame_poses().smoothing_bias, bias.astype(np.float32).astype(np.float64))
    assert _as_sent(dataclasses.replace(frame, smoothing_bias=None)).as_frame_poses().smoothing_bias is None
    older = _as_sent(frame)
    del older.__dict__["smoothing_bias"]  # what a checkpoint pickled before the field holds
    assert pickle.loads(pickle.dumps(older)).as_frame_poses().smoothing_bias is None


def test_kept_frames_keep_lag_covariances_of_any_lags_through_a_checkpoint():
    """A kept frame keeps its lag covariances' own L (4 here, as batch's sampling and debiased kinds give
    them) as the wire carried them (float32), through a checkpoint's pickle, and kept frames stack
    back into poses of 4 lags."""
    from handgraph.service.workers import _as_sent

    rng = np.random.default_rng(6)
    hands = (HandSlot("left"), HandSlot("right"))
    valid = np.ones((2, 21), dtype=bool)
    frames = []
    for t in range(3):
        lags = rng.normal(0, 1e-7, size=(2, 21, 4, 3, 3))
        lags[:, :, t:] = np.nan  # row t has no row t - l for l > t
        frames.append(FramePoses(t, t / 30, rng.normal(size=(2, 21, 3)), valid, np.ones((2, 21)), np.ones((2, 21)), hands, lag_covariance=lags))
    kept = [pickle.loads(pickle.dumps(_as_sent(frame))) for frame in frames]
    assert kept[2].lag_covariance.dtype == np.float32 and kept[2].lag_covariance.shape == (2, 21, 4, 3, 3)
    poses = Poses.from_frames([k.as_frame_poses() for k in kept], hands)
    np.testing.assert_array_equal(poses.lag_covariance, np.stack([f.lag_covariance for f in frames]).astype(np.float32).astype(np.float64))
