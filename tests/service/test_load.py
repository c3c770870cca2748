"""Each worker's measured load and where a new stream goes (service/load.py)."""

from __future__ import annotations

import pytest
from handgraph.service.load import MEASURED_AFTER, StreamLoad, WorkerLoad, place

PRIOR, TARGET = 0.3, 0.7


def measured(service_s: float, fps: float = 30.0) -> StreamLoad:
    load = StreamLoad()
    for i in range(MEASURED_AFTER):
        load.arrived(i / fps)
        load.observe(1, service_s)
    return load


def test_a_stream_costs_the_prior_until_measured_then_rate_times_service_time():
    load = StreamLoad()
    load.arrived(0.0)
    load.observe(1, 0.006)
    assert load.utilisation(PRIOR) == PRIOR  # no rate yet
    load.arrived(1 / 30)
    assert load.utilisation(PRIOR) == PRIOR  # 0.18 so far: the prior is more
    heavy = StreamLoad()
    heavy.arrived(0.0)
    heavy.arrived(1 / 30)
    heavy.observe(1, 0.030)
    assert heavy.utilisation(PRIOR) == pytest.approx(0.9)  # heavy from its first frame: counted heavy at once
    assert measured(0.006).utilisation(PRIOR) == pytest.approx(0.18)
    batch = measured(0.006)
    batch.observe(10, 0.06)  # ten frames in one request: the same time per frame
    assert batch.utilisation(PRIOR) == pytest.approx(0.18)


def test_a_new_stream_stays_where_it_fits_moves_to_the_least_busy_or_is_refused():
    idle, light, heavy = WorkerLoad(), WorkerLoad({"a": measured(0.006)}), WorkerLoad({"b": measured(0.016)})
    assert place([light, idle], current=0, prior=PRIOR, target=TARGET) == 0  # 0.18 + 0.3 fits: no move
    assert place([heavy, light, idle], current=0, prior=PRIOR, target=TARGET) == 2  # 0.48 + 0.3 does not
    assert place([heavy, light], current=0, prior=PRIOR, target=TARGET) == 1
    assert place([heavy, WorkerLoad({"c": StreamLoad()})], current=0, prior=PRIOR, target=TARGET) == 1  # 0.3 + 0.3
    two_new = WorkerLoad({"c": StreamLoad(), "d": StreamLoad()})
    assert place([heavy, two_new], current=0, prior=PRIOR, target=TARGET) is None  # 0.6 + 0.3 is not below 0.7
    light.remove("a", StreamLoad())  # not its load: a newer stream of the same key holds it
    assert "a" in light.streams
