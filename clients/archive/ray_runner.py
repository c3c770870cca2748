"""The recordings of an archive as Ray tasks: the same :func:`.steps.process_recording`, on a
local Ray cluster started for the run (``--ray local``) or on a running one (``auto``, or its
address). Ray is the optional extra ``cluster``.

Each recording is one task declaring one CPU, retried by Ray (:data:`RETRIES` times) when its
worker or node dies; a retry of a recording that had finished is a skip (its done.json). The
outputs, the progress bar and the outcomes are those of :func:`.runner.run_archive`.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from .manifest import Recording
from .steps import Outcome, process_recording

RETRIES = 2  # a task whose worker died runs again this many times before its recording fails
EXTRA_HINT = "pip install 'handgraph[cluster]'"


class RayMissing(ImportError):
    """Ray is not installed: the message says how to get it."""


def import_ray():
    """The ray module; RayMissing if it is not installed."""
    try:
        import ray
    except ImportError:
        raise RayMissing(f"Ray is not installed: {EXTRA_HINT}") from None
    return ray


def run_archive_on_ray(recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], address: str, cpus: int) -> list[Outcome]:
    """Every recording's outcome, in the manifest's order, computed by Ray tasks.

    address: "local" (a new local cluster of ``cpus`` CPUs, stopped at the end), "auto" (the
    cluster this machine is part of) or a cluster's address.
    """
    ray = import_ray()
    local = address == "local"
    ray.init(address=address, num_cpus=cpus if local else None, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(process_recording)
        pending = {task.remote(recording, out, steps): recording.name for recording in recordings}
        outcomes: dict[str, Outcome] = {}
        with tqdm(total=len(recordings), unit="recording", file=sys.stderr, disable=None) as bar:
            frames = 0
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                name = pending.pop(ready[0])
                try:
                    outcome = ray.get(ready[0])
                except ray.exceptions.RayError as error:  # retries spent: its worker or node kept dying
                    outcome = Outcome(name, "failed", reason=f"its Ray task failed {RETRIES + 1} times ({type(error).__name__}); rerun to finish it")
                outcomes[name] = outcome
                frames += outcome.frames
                bar.set_postfix(frames=frames, failed=sum(o.status == "failed" for o in outcomes.values()), refresh=False)
                bar.update()
    finally:
        ray.shutdown()
    return [outcomes[recording.name] for recording in recordings]
