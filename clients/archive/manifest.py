"""The manifest of an archive: which recordings, with which inputs and options.

A TOML file of ``[[recording]]`` tables (docs/archive.md). Paths are relative to the manifest.
Each option is an option of ``handgraph detect`` or ``handgraph smooth`` under its flag's name
(``max-frames`` or ``max_frames``), and is checked here by that command's own parser, so that a
bad value is refused before any work, as the command would refuse it.

A mistake in the manifest itself (not TOML, a missing or repeated name, an unknown option, a bad
value, an input file that does not exist) is a :class:`ManifestError` naming the recording and
field: nothing runs. What only reading the inputs can tell (a rig that does not match its
detections' cameras, a corrupt video) fails that recording alone, when it runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tomllib
from pathlib import Path
from typing import Any

STEPS = ("detect", "smooth")

# Options the batch sets itself for every recording: a manifest may not give them.
_RESERVED = {"rig", "videos", "detections", "out", "detections-out", "server", "token-file", "tls-ca", "tls-cert", "tls-key", "help"}
# What a run writes into --out beside the recordings' folders: no recording may take its name.
RAY_MESSAGES_LOG = "ray-messages.log"  # what Ray printed during a --ray run, in full
RUN_FILES = (RAY_MESSAGES_LOG,)
# Options that name a file: relative to the manifest, and part of the inputs' hash.
PATH_OPTIONS = ("config", "person-model", "pose-model", "hand-model")


class ManifestError(ValueError):
    """A mistake in the manifest, naming the file, the recording and the field."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """One recording of the manifest.

    name: unique; the output folder's name. rig: its calibration. videos (one per camera, in
    rig order) or detections: its inputs, exactly one of the two. options: flag -> value for
    each step (``{"detect": {...}, "smooth": {...}}``), a path option's value an absolute path.
    """

    name: str
    rig: Path
    videos: tuple[Path, ...] | None
    detections: Path | None
    options: dict[str, dict[str, Any]]

    def steps(self, requested: tuple[str, ...]) -> tuple[str, ...]:
        """The steps of ``requested`` this recording goes through: detect only where it has videos."""
        return tuple(step for step in requested if step == "smooth" or self.videos is not None)

    def arguments(self, step: str) -> list[str]:
        """``step``'s options as command-line arguments (after the inputs and --out)."""
        return option_arguments(self.options[step])

    def input_files(self) -> dict[str, Path | tuple[Path, ...]]:
        """Every file this recording reads, by manifest field."""
        files: dict[str, Path | tuple[Path, ...]] = {"rig": self.rig}
        if self.videos is not None:
            files["videos"] = self.videos
        if self.detections is not None:
            files["detections"] = self.detections
        for step_options in self.options.values():
            for flag in PATH_OPTIONS:
                if flag in step_options:
                    files[flag] = Path(step_options[flag])
        return files


def option_arguments(options: dict[str, Any]) -> list[str]:
    """flag -> value as arguments: ``true`` a bare flag, ``false`` nothing, a list its items."""
    arguments: list[str] = []
    for flag, value in options.items():
        if value is False:
            continue
        arguments.append("--" + flag)
        if isinstance(value, list):
            arguments.extend(str(item) for item in value)
        elif value is not True:
            arguments.append(str(value))
    return arguments


def read_manifest(path: str | os.PathLike) -> list[Recording]:
    """The recordings of the manifest at ``path``, checked; ManifestError if it has a mistake."""
    path = Path(path)
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ManifestError(f"{path}: not valid TOML ({error})") from None
    unknown = sorted(set(document) - {"recording"})
    if unknown:
        raise ManifestError(f"{path}: unknown key {unknown[0]!r} (a manifest holds [[recording]] tables)")
    tables = document.get("recording")
    if not isinstance(tables, list) or not tables:
        raise ManifestError(f"{path}: expected one [[recording]] table or more")
    parsers = {step: _step_parser(step) for step in STEPS}
    recordings: list[Recording] = []
    seen: dict[str, int] = {}
    for index, table in enumerate(tables, start=1):
        recording = _recording(path, index, table, parsers)
        if recording.name in seen:
            raise ManifestError(
                f"{path}: recording {recording.name!r} (number {index}): name: also the name of recording number "
                f"{seen[recording.name]}; names must be unique"
            )
        seen[recording.name] = index
        recordings.append(recording)
    return recordings


def _recording(path: Path, index: int, table: Any, parsers: dict[str, argparse.ArgumentParser]) -> Recording:
    if not isinstance(table, dict):
        raise ManifestError(f"{path}: recording number {index}: expected a table")
    name = table.get("name")
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):  # "." and ".." too
        raise ManifestError(
            f"{path}: recording number {index}: name: expected a folder name (text without slashes, not starting with '.'), got {name!r}"
        )
    if name in RUN_FILES:
        raise ManifestError(f"{path}: recording number {index}: name: {name!r} is the name of a file the run writes into --out")
    where = f"{path}: recording {name!r}"
    folder = path.parent

    def existing(field: str, value: Any) -> Path:
        if not isinstance(value, str) or not value:
            raise ManifestError(f"{where}: {field}: expected a path (text), got {value!r}")
        file = (folder / value).resolve()
        if not file.exists():
            raise ManifestError(f"{where}: {field}: {file}: no such file")
        return file

    if "rig" not in table:
        raise ManifestError(f"{where}: rig: missing (the recording's calibration)")
    rig = existing("rig", table["rig"])
    if ("videos" in table) == ("detections" in table):
        raise ManifestError(f"{where}: expected either videos or detections, not {'both' if 'videos' in table else 'neither'}")
    videos = detections = None
    if "videos" in table:
        if not isinstance(table["videos"], list) or not table["videos"]:
            raise ManifestError(f"{where}: videos: expected a list of paths, one per camera, got {table['videos']!r}")
        videos = tuple(existing(f"videos[{i}]", video) for i, video in enumerate(table["videos"]))
    else:
        detections = existing("detections", table["detections"])

    options: dict[str, dict[str, Any]] = {step: {} for step in STEPS}
    flags: dict[str, str] = {}
    for key, value in table.items():
        if key in ("name", "rig", "videos", "detections"):
            continue
        flag = key.replace("_", "-")
        if flag in flags:
            raise ManifestError(f"{where}: {key}: given twice (as {flags[flag]!r} too)")
        flags[flag] = key
        if flag in _RESERVED:
            raise ManifestError(f"{where}: {key}: set by handgraph batch itself, not by the manifest")
        if not _option_value(value):
            raise ManifestError(f"{where}: {key}: expected text, a number, true/false or a list of them, got {value!r}")
        if flag in PATH_OPTIONS:
            value = str(existing(key, value))
        steps = [step for step in STEPS if _check_option(parsers[step], step, flag, value, f"{where}: {key}")]
        if not steps:
            raise ManifestError(f"{where}: {key}: not an option of handgraph detect or handgraph smooth (see their --help)")
        if videos is None and steps == ["detect"]:
            raise ManifestError(f"{where}: {key}: an option of handgraph detect, and this recording has detections, not videos")
        for step in steps:
            options[step][flag] = value
    return Recording(name, rig, videos, detections, options)


def _option_value(value: Any) -> bool:
    """Text, a number, true/false, or a list of texts and numbers (an option of several values)."""
    if isinstance(value, list):
        return all(isinstance(v, (str, int, float)) and not isinstance(v, bool) for v in value)
    return isinstance(value, (str, int, float, bool))


class _Refused(Exception):
    """argparse's error() as an exception, so that a bad option does not exit the process."""


def _step_parser(step: str) -> argparse.ArgumentParser:
    """The parser of ``handgraph STEP``, raising instead of exiting, with no abbreviated flags."""
    from handgraph.clients.cli import detect, smooth  # the commands themselves, as the batch runs them

    sub = argparse.ArgumentParser(prog="handgraph").add_subparsers(dest="command")
    (detect.add_parsers if step == "detect" else smooth.add_parser)(sub)
    parser = sub.choices[step]
    parser.allow_abbrev = False
    parser.exit_on_error = False

    def refuse(message: str):
        raise _Refused(message)

    parser.error = refuse
    return parser


def _step_stub(step: str) -> list[str]:
    """The required arguments of ``handgraph STEP``, as placeholders for checking options."""
    inputs = ["--videos", "v"] if step == "detect" else ["--detections", "d.jsonl"]
    return [*inputs, "--rig", "r.toml", "--out", "o.jsonl"]


def _check_option(parser: argparse.ArgumentParser, step: str, flag: str, value: Any, where: str) -> bool:
    """Whether ``flag`` is an option of ``parser``; ManifestError if it is and ``value`` is bad."""
    probe = option_arguments({flag: True if value is False else value})  # false: is the flag there at all?
    try:
        _, unknown = parser.parse_known_args(_step_stub(step) + probe)
    except (_Refused, argparse.ArgumentError) as error:
        raise ManifestError(f"{where}: {error}") from None
    if f"--{flag}" in unknown:
        return False
    if unknown:
        raise ManifestError(f"{where}: the option takes no value (give true or false), got {value!r}")
    return True
