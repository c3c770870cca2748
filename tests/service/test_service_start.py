"""`handgraph serve` failing to start: one line, exit code 2, quickly, and nothing left behind."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

# From the command line's imports done to the process gone. The imports themselves (about 1 s on
# an idle 2-core machine, several seconds while other tests load it) are left out of the timing.
START_FAILURE_S = 2.0
# `handgraph serve ...` in a fresh interpreter that prints, on stdout, the monotonic clock
# (shared by all processes on Linux) once the command line is imported.
SERVE = (
    "import sys, time; import handgraph.clients.cli as cli; "
    "print(time.monotonic(), flush=True); sys.exit(cli.main(sys.argv[1:]))"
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
