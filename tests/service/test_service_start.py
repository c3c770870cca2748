"""`handgraph serve` failing to start: one line, exit code 2, quickly, and nothing left behind;
and what must not stop it starting."""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import time

import grpc
import pytest
from google.protobuf import struct_pb2
from handgraph.v1.convert import rig_to_proto
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc

# From the command line's imports done to the process gone. The imports themselves (about 1 s on
# an idle 2-core machine, several seconds while other tests load it) are left out of the timing.
START_FAILURE_S = 2.0
# `handgraph serve ...` in a fresh interpreter that prints, on stdout, the monotonic clock
# (shared by all processes on Linux) once the command line is imported.
SERVE = (
    "import sys, time; from handgraph.clients.cli.main import main; "
    "print(time.monotonic(), flush=True); sys.exit(main(sys.argv[1:]))"
)


def serve_failing(*args: str) -> tuple[subprocess.CompletedProcess, float]:
    """The finished process and the seconds from its imports done to its exit."""
    result = subprocess.run([sys.executable, "-c", SERVE, "serve", *args], capture_output=True, text=True, timeout=30)
    ended = time.monotonic()
    imported = float(result.stdout.split()[0])
    return result, ended - imported


def one_line(result: subprocess.CompletedProcess) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.mark.parametrize("holder_host", ["127.0.0.1", "0.0.0.0"])
def test_a_port_in_use_exits_2_at_once_without_touching_the_data_dir(tmp_path, holder_host):
    data_dir = tmp_path / "data"
    with socket.socket() as holder:
        holder.bind((holder_host, 0))
        holder.listen()
        port = holder.getsockname()[1]
        result, elapsed = serve_failing("--host", "127.0.0.1", "--port", str(port), "--data-dir", str(data_dir), "--workers", "1")
    assert result.returncode == 2, result.stderr
    line = one_line(result)
    assert f"127.0.0.1:{port}" in line and "in use" in line, line
    assert elapsed < START_FAILURE_S, f"took {elapsed:.2f} s"
    assert not data_dir.exists(), sorted(p.name for p in data_dir.iterdir())


def test_a_metrics_port_in_use_exits_2_without_touching_the_data_dir(tmp_path):
    data_dir = tmp_path / "data"
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        result, elapsed = serve_failing(
            "--host", "127.0.0.1", "--port", "0", "--metrics-port", str(port), "--data-dir", str(data_dir), "--workers", "1"
        )
    assert result.returncode == 2, result.stderr
    assert f"metrics on 127.0.0.1:{port}" in one_line(result)
    assert elapsed < START_FAILURE_S, f"took {elapsed:.2f} s"
    assert not data_dir.exists()


def test_a_journaled_session_that_no_longer_validates_does_not_stop_the_start(tmp_path, stream_sequence):
    # A session accepted before the ranges were checked (sigma_px = 0.01 breaks iSAM2): the
    # server still starts and serves the others; the journal keeps the row as it was.
    from servers import ServerProcess

    rig, _ = stream_sequence
    server = ServerProcess(tmp_path / "data", workers=1).start()
    try:
        with grpc.insecure_channel(server.target) as channel:
            stub = pb_grpc.HandGraphStub(channel)
            for session_id in ("legacy", "fine"):
                stub.CreateSession(pb.CreateSessionRequest(session_id=session_id, rig=rig_to_proto(rig)), timeout=10)
    finally:
        server.stop()
    config = struct_pb2.Struct()
    config.update({"sigma_px": 0.01})
    old = pb.CreateSessionRequest(session_id="legacy", rig=rig_to_proto(rig), config=config).SerializeToString()
    with sqlite3.connect(tmp_path / "data" / "journal.sqlite3") as db:
        db.execute("UPDATE sessions SET request = ? WHERE session_id = 'legacy'", (old,))
    db.close()
    server.start()
    try:
        with grpc.insecure_channel(server.target) as channel:
            stub = pb_grpc.HandGraphStub(channel)
            assert stub.GetSession(pb.GetSessionRequest(session_id="fine"), timeout=10).session_id == "fine"
            with pytest.raises(grpc.RpcError) as missing:
                stub.GetSession(pb.GetSessionRequest(session_id="legacy"), timeout=10)
            assert missing.value.code() == grpc.StatusCode.NOT_FOUND
    finally:
        server.stop()
    with sqlite3.connect(tmp_path / "data" / "journal.sqlite3") as db:
        assert db.execute("SELECT closed FROM sessions WHERE session_id = 'legacy'").fetchone() == (0,)
    db.close()
    assert "recovery_refused" in server.log_path.read_text()
