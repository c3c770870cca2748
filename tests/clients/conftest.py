"""Fixtures shared by the client tests."""

from __future__ import annotations

import pytest
from handgraph.clients.frontend.pipeline import build_front_end
from handgraph.clients.live.causal import warm_up


@pytest.fixture(scope="module")
def front(models):
    """The front end as `handgraph live` runs it: one onnxruntime thread per model, warmed up
    (causal.warm_up), built once per test module. A module that needs another defines its own
    (frontend/test_people.py)."""
    front = build_front_end(threads=1)
    warm_up(front)
    return front
