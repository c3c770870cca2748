"""The server's own settings: NaN and infinity are refused by name, like every other bad value."""

from __future__ import annotations

import math

import pytest
from handgraph.service.config import ServerConfigError, load_server_config


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, -1.0])
@pytest.mark.parametrize(
    "table, key", [("server", "grace_s"), ("server", "drain_s"), ("limits", "idle_timeout_s"), ("limits", "streams_per_worker")]
)
def test_non_finite_settings_are_refused_by_name(tmp_path, table, key, value):
    path = tmp_path / "server.toml"
    text = {math.inf: "inf", -math.inf: "-inf"}.get(value, "nan" if math.isnan(value) else repr(value))
    path.write_text(f"[{table}]\n{key} = {text}\n")
    with pytest.raises(ServerConfigError, match=key):
        load_server_config(path).validate()


@pytest.mark.parametrize(
    "limits, key",
    [
        ("max_lag_frames = 64", "max_lag_frames"),  # a live stream must skip before its queue is full
        ("queue_depth = 8", "max_lag_frames"),
        ("worker_utilisation = 1.5", "worker_utilisation"),
        ("new_stream_load = 0", "new_stream_load"),
    ],
)
def test_admission_and_lag_limits_are_checked(tmp_path, limits, key):
    path = tmp_path / "server.toml"
    path.write_text(f"[limits]\n{limits}\n")
    with pytest.raises(ServerConfigError, match=key):
        load_server_config(path)


@pytest.mark.parametrize("name", ["", "Or3", "or3.a", "-or3", "or3-", "a" * 32, "or3_a"])
def test_a_replica_name_must_be_a_short_dns_label(name):
    """Session ids are the name, a dot and 32 hex digits: a dot in the name would break the
    routing, more than 31 characters the 64-character ids."""
    with pytest.raises(ServerConfigError, match="replica_name.*DNS label"):
        load_server_config(None, replica_name=name)


def test_a_replica_name_from_the_file(tmp_path):
    path = tmp_path / "server.toml"
    path.write_text('[server]\nreplica_name = "handgraph-0"\n')
    assert load_server_config(path).replica_name == "handgraph-0"
    path.write_text("[server]\nreplica_name = 3\n")
    with pytest.raises(ServerConfigError, match="replica_name"):
        load_server_config(path)
