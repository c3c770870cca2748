"""A recording's chain of steps, each step one ``handgraph`` command run in this process.

A step is the command itself (``handgraph detect`` on the videos, ``handgraph smooth`` on the
detections), given the manifest's options: its outputs are by construction what the command
writes for the same inputs, and its errors are the command's. A chain is
:func:`start_recording` (the key, the done.json check) and then :func:`run_step` once per step,
each taking the state the one before returned: an :class:`Underway` between steps, an
:class:`Outcome` at the end (or as soon as the recording is skipped or fails). Both are plain
functions of picklable arguments that never raise for a recording's failure, so a step can run
anywhere: all of a chain in one local worker process (:func:`process_recording`), or each step
as its own Ray task on the node that has its resources (docs/archive.md).

Outputs: ``DIR/<name>/detections.jsonl`` (detect), ``DIR/<name>/poses.jsonl`` (smooth),
``DIR/<name>/log.txt`` (what the commands printed) and, last, ``DIR/<name>/done.json``; each
written atomically by the step that makes it, so a step lost with its node leaves none half
written, and its rerun (a retry, elsewhere) starts from the same files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import socket
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

from handgraph.clients import installed_version
from handgraph.estimators.io.atomic import PART_SUFFIX, atomic_write

from .manifest import Recording
from .record import forget_done, input_hashes, is_done, read_done, recording_key, write_done

DETECTIONS = "detections.jsonl"
POSES = "poses.jsonl"
LOG = "log.txt"
OUTPUTS = {"detect": DETECTIONS, "smooth": POSES}  # the file each step makes


@dataclasses.dataclass(frozen=True)
class StepRun:
    """One step as it ran in this run: on which node (a Ray node id, or the host's name for
    local processes), the frames of its output, and its seconds."""

    step: str
    node: str
    frames: int
    seconds: float


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What became of one recording: status "done", "skipped" (done.json matched) or "failed"
    (reason: the failing step and its error). frames: frames of its last step's output;
    seconds: time its steps took (for "skipped", the time of the run that did them); runs: the
    steps that ran in this run, in order."""

    name: str
    status: str
    frames: int = 0
    seconds: float = 0.0
    reason: str = ""
    runs: tuple[StepRun, ...] = ()


@dataclasses.dataclass(frozen=True)
class Underway:
    """A recording between two of its steps: what the next steps and done.json need.

    chain: its steps in this run; key and hashes: see record.py; files: field -> path(s) of its
    inputs; steps: done.json's record of each step done so far; runs: the same as StepRuns;
    log: what the steps so far printed (log.txt, rewritten whole by each step)."""

    chain: tuple[str, ...]
    key: str
    hashes: dict
    files: dict
    steps: dict
    runs: tuple[StepRun, ...]
    log: str


class StepFailed(Exception):
    """A step's command reported an error (its message) or returned a non-zero status."""


def process_recording(recording: Recording, out: Path, steps: tuple[str, ...]) -> Outcome:
    """Run ``steps`` of ``recording`` into ``out/<name>/`` in this process, unless its done.json
    matches: the whole chain, each step's node this host."""
    state = start_recording(recording, out, steps)
    node = socket.gethostname()
    for step in recording.steps(steps):
        state = run_step(recording, out, state, step, node)
    return state


def start_recording(recording: Recording, out: Path, steps: tuple[str, ...]) -> Underway | Outcome:
    """The recording's key and, unless its done.json matches (a skip) or an input cannot be
    read (a failure), its folder made ready for the first step (done.json removed)."""
    folder = Path(out) / recording.name
    chain = recording.steps(steps)
    if not chain:
        return Outcome(recording.name, "skipped", reason=f"no step of {','.join(steps)} applies (it has detections, not videos)")
    files = _input_files(recording, folder, chain)
    try:
        hashes = input_hashes(files)
    except OSError as error:  # an input removed or unreadable since the manifest was read
        missing = error.filename == str(folder / DETECTIONS)
        hint = "; run the detect step first" if missing else ""
        return Outcome(recording.name, "failed", reason=f"{error.filename}: cannot read ({error.strerror}){hint}")
    key = recording_key(recording, chain, hashes)
    if is_done(folder, key):
        done = read_done(folder)
        return Outcome(recording.name, "skipped", done["frames"], done["seconds"], "done before, inputs and options unchanged")
    folder.mkdir(parents=True, exist_ok=True)
    forget_done(folder)
    return Underway(chain, key, hashes, files, {}, (), "")


def run_step(recording: Recording, out: Path, state: Underway | Outcome, step: str, node: str) -> Underway | Outcome:
    """``step`` of the recording, run here (``node`` names where, for done.json), after the
    steps ``state`` holds; an Outcome ``state`` (skipped, failed) passes through. The last step
    of the chain writes done.json and returns the recording's Outcome."""
    if isinstance(state, Outcome):
        return state
    folder = Path(out) / recording.name
    output = folder / OUTPUTS[step]
    _remove_parts(output)
    arguments = step_arguments(recording, step, folder)
    log = io.StringIO(state.log)
    log.seek(0, io.SEEK_END)
    began = datetime.now(timezone.utc).isoformat(timespec="microseconds")
    started = time.perf_counter()
    try:
        run_command(arguments, log)
    except StepFailed as error:
        return Outcome(recording.name, "failed", seconds=_total(state.steps), reason=f"{step}: {error}", runs=state.runs)
    finally:
        atomic_write(folder / LOG, log.getvalue())
    seconds = round(time.perf_counter() - started, 3)
    frames = _lines(output)
    steps = state.steps | {step: {"command": ["handgraph", *arguments], "started": began, "seconds": seconds, "frames": frames, "node": node}}
    state = dataclasses.replace(state, steps=steps, runs=(*state.runs, StepRun(step, node, frames, seconds)), log=log.getvalue())
    return _finish(recording, folder, state) if step == state.chain[-1] else state


def _finish(recording: Recording, folder: Path, state: Underway) -> Outcome:
    """done.json, once every step's output is written; the recording's Outcome."""
    chain = state.chain
    record = {
        "steps": state.steps,
        "version": installed_version(),
        "key": state.key,
        "inputs": {field: {"path": _paths(paths), "sha256": state.hashes[field]} for field, paths in state.files.items()},
        "options": {step: recording.options[step] for step in chain},
        "outputs": [OUTPUTS[step] for step in chain],
        "frames": state.steps[chain[-1]]["frames"],
        "seconds": _total(state.steps),
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    write_done(folder, record)
    return Outcome(recording.name, "done", record["frames"], record["seconds"], runs=state.runs)


def step_arguments(recording: Recording, step: str, folder: Path) -> list[str]:
    """The ``handgraph`` command line of ``step`` for ``recording``, writing into ``folder``."""
    if step == "detect":
        inputs = ["--videos", *map(str, recording.videos), "--rig", str(recording.rig)]
        return ["detect", *inputs, "--out", str(folder / DETECTIONS), *recording.arguments("detect")]
    detections = recording.detections or folder / DETECTIONS  # a detect step's output (this run's or an earlier one's)
    inputs = ["--rig", str(recording.rig), "--detections", str(detections)]
    return ["smooth", *inputs, "--out", str(folder / POSES), *recording.arguments("smooth")]


def run_command(arguments: list[str], log) -> None:
    """``handgraph ARGUMENTS`` in this process, its output into ``log``; StepFailed if it fails."""
    from handgraph.clients.cli.errors import EXIT_INTERRUPTED
    from handgraph.clients.cli.main import main  # the command line, whose batch command imports this module

    errors = io.StringIO()
    try:
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(errors):
            status = main(arguments)
    except SystemExit as exit:  # argparse refused an argument the manifest's check let through
        status = exit.code
    except Exception as error:  # a bug in a step: its traceback in the log, the recording failed
        log.write(errors.getvalue() + traceback.format_exc())
        raise StepFailed(f"{type(error).__name__}: {error} (traceback in {LOG})") from None
    log.write(errors.getvalue())
    if status == EXIT_INTERRUPTED:  # the command took the Ctrl-C for itself: it is the whole run's
        raise KeyboardInterrupt
    if status != 0:
        lines = [line for line in errors.getvalue().splitlines() if line.strip()]
        message = lines[-1] if lines else f"exit status {status}"
        raise StepFailed(message.removeprefix(f"handgraph {arguments[0]}: ").removeprefix("error: "))


def _input_files(recording: Recording, folder: Path, chain: tuple[str, ...]) -> dict:
    """Every file the chain reads, by field: the recording's, and where smooth runs without
    detect on a recording of videos, the detections an earlier run wrote."""
    files = recording.input_files()
    if recording.videos is not None and "detect" not in chain:
        files["detections"] = folder / DETECTIONS
    return files


def _lines(path: Path) -> int:
    with open(path, "rb") as stream:
        return sum(1 for _ in stream)


def _remove_parts(output: Path) -> None:
    """The temporary files of an earlier attempt at ``output`` that died with its process or
    node (atomic_path removes its own otherwise)."""
    for part in output.parent.glob(f".{output.name}.*{PART_SUFFIX}*"):
        part.unlink(missing_ok=True)


def _total(steps: dict) -> float:
    return round(sum(step["seconds"] for step in steps.values()), 3)


def _paths(paths) -> str | list[str]:
    return [str(p) for p in paths] if isinstance(paths, tuple) else str(paths)
