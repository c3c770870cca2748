"""The server address: a bare host means handgraph serve's port, never gRPC's 443."""

import pytest

from handgraph.clients.cli.main import main
from handgraph.clients.client import DEFAULT_PORT, Client, server_address


@pytest.mark.parametrize(
    "target, expected",
    [
        ("localhost", f"localhost:{DEFAULT_PORT}"),
        ("localhost:7000", "localhost:7000"),
        ("10.0.0.5", f"10.0.0.5:{DEFAULT_PORT}"),
        ("[::1]", f"[::1]:{DEFAULT_PORT}"),
        ("[::1]:7000", "[::1]:7000"),
        ("::1", f"[::1]:{DEFAULT_PORT}"),
        ("dns:///example.org:7000", "dns:///example.org:7000"),
        ("unix:/run/handgraph.sock", "unix:/run/handgraph.sock"),
    ],
)
def test_a_bare_host_gets_the_servers_port(target, expected):
    assert DEFAULT_PORT == 50051
    assert server_address(target) == expected


@pytest.mark.parametrize("target", ["localhost:", "localhost:https", "localhost:0", "localhost:70000", ":7000", "[::1]x"])
def test_a_bad_address_is_refused(target):
    with pytest.raises(ValueError, match="port|HOST"):
        server_address(target)


def test_the_client_dials_the_default_port():
    with Client("localhost") as client:
        assert client.target == f"localhost:{DEFAULT_PORT}"


def test_a_bad_server_option_is_one_line_before_any_work(tmp_path, capsys):
    argv = ["smooth", "--rig", "none.toml", "--detections", "none.jsonl", "--out", str(tmp_path / "p.jsonl"), "--server", "localhost:https"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--server 'localhost:https': the port must be a number" in err
