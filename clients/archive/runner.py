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
from .steps import Outcome, StepRun, process_recording

STATUSES = ("done", "skipped", "failed")
NODE_ID = 12  # digits of a Ray node id in the node table (56 in done.json)


def run_archive(recordings: Sequence[Recording], out: Path, steps: tuple[str, ...], jobs: int) -> list[Outcome]:
    """Every recording's outcome, in the manifest's order, once all have run (``jobs`` at a time).

    A worker process that dies (killed, out of memory, a crash in native code) breaks the pool and
    every recording it held. Those run once more, each in a pool of its own, so that only a
    recording that kills its worker on its own fails (with that reason); the others are done.
    """
    with ArchiveProgress(len(recordings)) as progress:
        broken = _run_pool(recordings, out, steps, jobs, progress.finished)
        for recording in broken:
            if _run_pool([recording], out, steps, 1, progress.finished):
                progress.finished(Outcome(recording.name, "failed", reason="it killed its worker process, twice (out of memory? a crash in native code?)"))
    return [progress.outcomes[recording.name] for recording in recordings]


class ArchiveProgress:
    """One progress bar over the archive on stderr, the same for every runner: recordings
    finished out of all, with the frames the steps of this run have made and the failures so
    far. A runner that sees steps finish (Ray) reports each with :meth:`ran`; every runner
    reports each recording's outcome with :meth:`finished`."""

    def __init__(self, recordings: int) -> None:
        self.outcomes: dict[str, Outcome] = {}
        self._counted: set[tuple[str, str]] = set()  # (recording, step): its frames are in self._frames
        self._frames = 0
        self._bar = tqdm(total=recordings, unit="recording", file=sys.stderr, disable=None)

    def __enter__(self) -> ArchiveProgress:
        return self

    def __exit__(self, *exc) -> None:
        self._bar.close()

    def ran(self, name: str, runs: Sequence[StepRun]) -> None:
        """Steps of recording ``name`` have run: their frames join the count (once each)."""
        for run in runs:
            if (name, run.step) not in self._counted:
                self._counted.add((name, run.step))
                self._frames += run.frames
        self._show()

    def finished(self, outcome: Outcome) -> None:
        """A recording's outcome: one more recording on the bar, its steps' frames counted."""
        self.outcomes[outcome.name] = outcome
        self.ran(outcome.name, outcome.runs)
        self._bar.update()

    def _show(self) -> None:
        failed = sum(o.status == "failed" for o in self.outcomes.values())
        self._bar.set_postfix(frames=self._frames, failed=failed, refresh=False)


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


def node_table(outcomes: Sequence[Outcome], wall: float) -> str:
    """A table of the steps that ran in this run by node (a Ray node id cut to NODE_ID digits,
    or the host's name): steps, frames of their outputs, their seconds, frames per second of
    step time and over the run's ``wall`` seconds; empty when no step ran."""
    by_node: dict[str, list[StepRun]] = {}
    for outcome in outcomes:
        for run in outcome.runs:
            by_node.setdefault(run.node[:NODE_ID], []).append(run)
    if not by_node:
        return ""
    rows = [("node", "steps", "frames", "seconds", "frames/s", "frames/s of wall clock")]
    for node, runs in by_node.items():
        frames, seconds = sum(r.frames for r in runs), sum(r.seconds for r in runs)
        rate = f"{frames / seconds:.1f}" if seconds > 0 else "-"
        rows.append((node, str(len(runs)), str(frames), f"{seconds:.1f}", rate, f"{frames / wall:.1f}" if wall > 0 else "-"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in rows)
