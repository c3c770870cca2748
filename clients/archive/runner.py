"""The recordings of an archive spread over local worker processes, with one progress bar and a
summary table.

Each recording is one task, :func:`.steps.process_recording`, in a plain
``concurrent.futures.ProcessPoolExecutor``: GTSAM holds the GIL while it solves, so threads
would not run two solves at once. A failing recording is an outcome like any other, and so is one
that kills its worker process (see :func:`run_archive`).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from tqdm import tqdm

from handgraph.clients.cli.errors import EXIT_INTERRUPTED

from .manifest import Recording
from .steps import Outcome, process_recording

STATUSES = ("done", "skipped", "failed")


def run_archive(recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], jobs: int) -> list[Outcome]:
    """Every recording's outcome, in the manifest's order, once all have run (``jobs`` at a time).

    A worker process that dies (killed, out of memory, a crash in native code) breaks the pool and
    every recording it held. Those run once more, each in a pool of its own, so that only a
    recording that kills its worker on its own fails (with that reason); the others are done.
    """
    outcomes: dict[str, Outcome] = {}
    with tqdm(total=len(recordings), unit="recording", file=sys.stderr, disable=None) as bar:

        def report(outcome: Outcome) -> None:
            outcomes[outcome.name] = outcome
            bar.set_postfix(
                frames=sum(o.frames for o in outcomes.values()), failed=sum(o.status == "failed" for o in outcomes.values()), refresh=False
            )
            bar.update()

        broken = _run_pool(recordings, out, steps, jobs, report)
        for recording in broken:
            if _run_pool([recording], out, steps, 1, report):
                report(Outcome(recording.name, "failed", reason="it killed its worker process, twice (out of memory? a crash in native code?)"))
    return [outcomes[recording.name] for recording in recordings]


def _run_pool(recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], jobs: int, report) -> list[Recording]:
    """Run the recordings in one pool, reporting each outcome; the recordings whose worker died."""
    broken: list[Recording] = []
    with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(recordings)))) as pool:
        futures = {pool.submit(_in_worker, recording, out, steps): recording for recording in recordings}
        try:
            for future in as_completed(futures):
                try:
                    report(future.result())
                except BrokenProcessPool:
                    broken.append(futures[future])
        except KeyboardInterrupt:  # Ctrl-C (the workers have it too): start nothing more
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return broken


def _in_worker(recording: Recording, out: Path, steps: tuple[str, ...]) -> Outcome:
    """process_recording in a worker process, which Ctrl-C ends (once the step's own cleanup has
    run) instead of letting it take the next recording from the queue."""
    try:
        return process_recording(recording, out, steps)
    except KeyboardInterrupt:
        os._exit(EXIT_INTERRUPTED)


def summary_table(outcomes: Sequence[Outcome]) -> str:
    """A table of the outcomes, one row each, and a line of totals (frames per second over the
    recordings done in this run)."""
    rows = [("recording", "status", "frames", "seconds", "frames/s", "reason")]
    for o in outcomes:
        rate = f"{o.frames / o.seconds:.1f}" if o.seconds > 0 and o.frames else "-"
        rows.append((o.name, o.status, str(o.frames), f"{o.seconds:.1f}", rate, o.reason))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)) + "  " + row[-1] for row in rows]
    done = [o for o in outcomes if o.status == "done"]
    frames, seconds = sum(o.frames for o in done), sum(o.seconds for o in done)
    counts = ", ".join(f"{sum(o.status == status for o in outcomes)} {status}" for status in STATUSES)
    rate = f"{frames / seconds:.1f} frames/s of step time" if seconds > 0 else "no step run"
    lines.append(f"{len(outcomes)} recordings: {counts}; {frames} frames done in this run, {rate}")
    return "\n".join(line.rstrip() for line in lines)
