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
