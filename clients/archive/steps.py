"""A recording's chain of steps, each step one ``handgraph`` command run in this process.

A step is the command itself (``handgraph detect`` on the videos, ``handgraph smooth`` on the
detections), given the manifest's options: its outputs are by construction what the command
writes for the same inputs, and its errors are the command's. :func:`process_recording` is the
unit of work of every backend: a plain function of picklable arguments returning an
:class:`Outcome`, which never raises for a recording's failure, so a local process pool (and a
Ray task, docs/archive.md) only has to call it and collect the outcomes.

Outputs: ``DIR/<name>/detections.jsonl`` (detect), ``DIR/<name>/poses.jsonl`` (smooth),
``DIR/<name>/log.txt`` (what the commands printed) and, last, ``DIR/<name>/done.json``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

from handgraph.clients import installed_version

from .manifest import Recording
from .record import forget_done, input_hashes, is_done, read_done, recording_key, write_done

DETECTIONS = "detections.jsonl"
POSES = "poses.jsonl"
LOG = "log.txt"


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What became of one recording: status "done", "skipped" (done.json matched) or "failed"
    (reason: the failing step and its error). frames: frames of its last step's output;
    seconds: time its steps took (for "skipped", the time of the run that did them)."""

    name: str
    status: str
    frames: int = 0
    seconds: float = 0.0
    reason: str = ""


class StepFailed(Exception):
    """A step's command reported an error (its message) or returned a non-zero status."""


def process_recording(recording: Recording, out: Path, steps: tuple[str, ...]) -> Outcome:
    """Run ``steps`` of ``recording`` into ``out/<name>/``, unless its done.json matches."""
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
    record: dict = {"steps": {}}
    with open(folder / LOG, "w", encoding="utf-8") as log:
        for step in chain:
            arguments = step_arguments(recording, step, folder)
            started = time.perf_counter()
            try:
                run_command(arguments, log)
            except StepFailed as error:
                return Outcome(recording.name, "failed", seconds=_total(record), reason=f"{step}: {error}")
            output = folder / (DETECTIONS if step == "detect" else POSES)
            seconds = round(time.perf_counter() - started, 3)
            record["steps"][step] = {"command": ["handgraph", *arguments], "seconds": seconds, "frames": _lines(output)}
    last = record["steps"][chain[-1]]
    record |= {
        "version": installed_version(),
        "key": key,
        "inputs": {field: {"path": _paths(paths), "sha256": hashes[field]} for field, paths in files.items()},
        "options": {step: recording.options[step] for step in chain},
        "outputs": [DETECTIONS if step == "detect" else POSES for step in chain],
        "frames": last["frames"],
        "seconds": _total(record),
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    write_done(folder, record)
    return Outcome(recording.name, "done", record["frames"], record["seconds"])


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


def _total(record: dict) -> float:
    return round(sum(step["seconds"] for step in record["steps"].values()), 3)


def _paths(paths) -> str | list[str]:
    return [str(p) for p in paths] if isinstance(paths, tuple) else str(paths)
