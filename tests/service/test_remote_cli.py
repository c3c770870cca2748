"""`handgraph smooth --server` gives what `handgraph smooth` gives, over TLS with a token."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.estimators.io import read_poses, write_detections, write_rig_toml

TOKEN = "cli-token-0123456789abcdef"


@pytest.mark.parametrize("method", ["batch", "incremental"])
def test_remote_smooth_equals_in_process(server_factory, certificates, stream_sequence, tmp_path, method, capsys):
    rig, detections = stream_sequence
    write_rig_toml(rig, tmp_path / "rig.toml")
    write_detections(detections, tmp_path / "det.jsonl")
    (tmp_path / "tokens.txt").write_text(f"researcher {TOKEN}\n")
    (tmp_path / "token").write_text(TOKEN + "\n")
    server = server_factory(
        "--token-file", str(tmp_path / "tokens.txt"),
        "--tls-cert", str(certificates["server_cert"]), "--tls-key", str(certificates["server_key"]),
        name=f"cli-{method}", workers=1,
    )
    common = ["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "det.jsonl"), "--method", method]
    assert main(common + ["--out", str(tmp_path / "local.npz")]) == 0
    remote = common + ["--out", str(tmp_path / "remote.npz"), "--server", server.target.replace("127.0.0.1", "localhost")]
    assert main(remote + ["--token-file", str(tmp_path / "token"), "--tls-ca", str(certificates["ca_cert"])]) == 0
    # NPZ keeps full precision (the JSONL writer rounds to 10 um), so the comparison is tight.
    local, served = read_poses(tmp_path / "local.npz"), read_poses(tmp_path / "remote.npz")
    assert np.array_equal(local.valid, served.valid) and local.valid.mean() > 0.8
    # The wire carries pixels as float32 (the file's 3-decimal pixels move by up to 1e-4 px),
    # and Levenberg-Marquardt stops within its relative tolerance of wherever that leads: a few
    # micrometres, against millimetre-scale errors.
    np.testing.assert_allclose(served.joints[served.valid], local.joints[local.valid], atol=5e-5, rtol=0)

    # Without the token: one line naming the refusal, exit status 1.
    capsys.readouterr()
    assert main(remote + ["--tls-ca", str(certificates["ca_cert"])]) == 1
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "UNAUTHENTICATED" in error


def test_remote_run_equals_in_process(server_factory, tmp_path, models, bus_photo_path):
    """`handgraph run --server` (videos -> detections here, 3D on the server) writes what the
    in-process `run` writes, on the sample clip (a real photo filmed by 4 synthetic cameras)."""
    from handgraph.clients.frontend.sample_clip import write_sample_clip

    clip = write_sample_clip(tmp_path / "clip", frames=6)
    server = server_factory(name="run", workers=1)
    common = ["run", "--videos", *map(str, clip.videos), "--rig", str(clip.rig), "--method", "batch"]
    assert main(common + ["--out", str(tmp_path / "local.npz")]) == 0
    assert main(common + ["--out", str(tmp_path / "remote.npz"), "--server", server.target]) == 0
    local, served = read_poses(tmp_path / "local.npz"), read_poses(tmp_path / "remote.npz")
    assert np.array_equal(local.valid, served.valid) and local.valid.mean() > 0.8
    np.testing.assert_allclose(served.joints[served.valid], local.joints[local.valid], atol=5e-5, rtol=0)


def test_remote_smooth_of_several_people_equals_in_process(server_factory, crew_sequence, tmp_path):
    """A file without identities (track null) is associated on the server as in-process."""
    rig, detections = crew_sequence
    write_rig_toml(rig, tmp_path / "rig.toml")
    write_detections(detections, tmp_path / "crew.jsonl")
    server = server_factory(name="cli-crew", workers=1)
    common = ["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "crew.jsonl"), "--method", "batch"]
    assert main(common + ["--out", str(tmp_path / "local.npz")]) == 0
    assert main(common + ["--out", str(tmp_path / "remote.npz"), "--server", server.target]) == 0
    local, served = read_poses(tmp_path / "local.npz"), read_poses(tmp_path / "remote.npz")
    assert len(local.hands) == 6 and {slot.person for slot in local.hands} == {0, 1, 2}
    assert served.hands == local.hands
    assert np.array_equal(local.valid, served.valid)
    np.testing.assert_allclose(served.joints[served.valid], local.joints[local.valid], atol=5e-5, rtol=0)


def smooth_with_covariances_here_and_there(sequence, unseen: slice, server, tmp_path, kind: str = "posterior"):
    """(in-process, served) poses of `smooth --covariance KIND` of ``sequence``'s detections with
    no hand seen in the frames ``unseen``, read back from the files each wrote."""
    rig, detections = sequence
    confidence = detections.confidence.copy()
    confidence[unseen] = 0
    write_rig_toml(rig, tmp_path / "rig.toml")
    write_detections(dataclasses.replace(detections, confidence=confidence), tmp_path / "det.jsonl")
    common = ["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "det.jsonl"), "--covariance", kind]
    assert main(common + ["--out", str(tmp_path / "local.npz")]) == 0
    assert main(common + ["--out", str(tmp_path / "remote.npz"), "--server", server.target]) == 0
    return read_poses(tmp_path / "local.npz"), read_poses(tmp_path / "remote.npz")


def test_remote_smooth_writes_the_lag_covariances(shared_server, stream_sequence, tmp_path):
    """`smooth --covariance --server` saves the lag covariances the
    in-process smooth saves, frames where no hand was seen (none sent) NaN in both."""
    # 20 frames without a hand: longer than batch bridges, so not valid
    local, served = smooth_with_covariances_here_and_there(stream_sequence, slice(20, 40), shared_server, tmp_path)
    assert not served.valid[20:40].any() and served.lag_covariance is not None
    assert np.isnan(served.lag_covariance[20:40]).all()
    np.testing.assert_array_equal(np.isnan(served.lag_covariance), np.isnan(local.lag_covariance))
    assert np.isfinite(served.lag_covariance).mean() > 0.5
    # As the joints (test_remote_smooth_equals_in_process): the wire's float32 pixels move the
    # solution by micrometres, and the covariances, evaluated there, by a fraction of a percent.
    finite = np.isfinite(local.lag_covariance)
    scale = np.abs(local.lag_covariance[finite]).max()
    np.testing.assert_allclose(served.lag_covariance[finite], local.lag_covariance[finite], rtol=1e-2, atol=1e-3 * scale)


def test_remote_smooth_of_several_people_writes_their_covariances(shared_server, crew_sequence, tmp_path):
    """An association session's hands vary by frame on the wire: the client lays each frame's
    covariances and lag covariances under its hands' rows, NaN where a frame lacks a hand. Here
    the sampling covariances: the session's config takes the kind to the server's batch."""
    # no hand seen for half a second: frames sent without hands
    local, served = smooth_with_covariances_here_and_there(crew_sequence, slice(10, 25), shared_server, tmp_path, "sampling")
    assert served.hands == local.hands and not served.valid[10:25].any()
    # Every valid joint has its covariance, and its lag l where it was valid l frames before too.
    assert np.isfinite(served.covariance[served.valid]).all()
    for lag in (1, 2):
        both = served.valid[lag:] & served.valid[:-lag]
        assert both.any() and np.isfinite(served.lag_covariance[lag:, :, :, lag - 1][both]).all()
    for name in ("covariance", "lag_covariance"):
        mine, theirs = getattr(served, name), getattr(local, name)
        finite = np.isfinite(theirs)
        np.testing.assert_array_equal(np.isfinite(mine), finite)
        np.testing.assert_allclose(mine[finite], theirs[finite], rtol=1e-2, atol=1e-3 * np.abs(theirs[finite]).max())


def test_remote_smooth_writes_the_smoothing_bias(shared_server, stream_sequence, tmp_path):
    """`smooth --covariance debiased --server` saves the smoothing bias the in-process smooth
    saves, NaN where no joint is valid (frames where no hand was seen, none sent)."""
    local, served = smooth_with_covariances_here_and_there(stream_sequence, slice(20, 40), shared_server, tmp_path, "debiased")
    assert served.smoothing_bias is not None and not served.valid[20:40].any()
    np.testing.assert_array_equal(np.isnan(served.smoothing_bias), ~served.valid[..., None].repeat(3, axis=-1))
    np.testing.assert_array_equal(np.isnan(served.smoothing_bias), np.isnan(local.smoothing_bias))
    # As the joints (test_remote_smooth_equals_in_process): the wire's float32 pixels move the
    # solution by micrometres, and the bias, evaluated there, by about as much (~1 um measured).
    v = served.valid
    assert np.abs(local.smoothing_bias[v]).max() > 1e-4  # biases far above the tolerance
    np.testing.assert_allclose(served.smoothing_bias[v], local.smoothing_bias[v], rtol=0, atol=1e-5)
