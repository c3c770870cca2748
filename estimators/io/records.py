"""What the text readers share: FormatError, error locations, JSON Lines, and field checks.

Every problem with a file's content raises :class:`FormatError`, whose message is one line that
names the file, the line number (text formats) or the key (NPZ), the field path and what was
expected, e.g. ``det.jsonl line 12: views.cam_0[1].keypoints[4]: expected [u, v, conf]
(numbers) or null, got [1, 2]``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..skeleton import NUM_JOINTS
from ..types import HAND_SIDES, HandSlot

TIME_DECIMALS = 6  # times written to text formats: microseconds

MISSING = object()
"""The value of a field that a record does not have (``None`` is JSON's null)."""


class FormatError(ValueError):
    """A file does not follow its format; the one-line message says where and what was expected."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def show(value: Any, limit: int = 60) -> str:
    """A short, one-line rendering of a (JSON) value for error messages."""
    if value is MISSING:
        return "nothing (the field is missing)"
    try:
        text = json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def is_number(value: Any) -> bool:
    # JSON gives int or float; bool is an int subclass and is not a number here.
    return type(value) is float or type(value) is int


def is_int(value: Any) -> bool:
    return type(value) is int


def finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        return False


def finite_numbers(value: Any, n: int) -> bool:
    """Whether value is a list of n finite numbers."""
    return type(value) is list and len(value) == n and all(is_number(c) and finite(c) for c in value)


def unsupported_extension(path: Path, what: str, supported: Sequence[str]) -> FormatError:
    return FormatError(
        f"{path}: unsupported extension {path.suffix or '(none)'!r} for {what}; supported: {', '.join(supported)}"
    )


def camera_names(cameras: Any, argument: str = "cameras") -> tuple[str, ...]:
    """A rig (anything with ``.names``) or a sequence of camera names -> tuple of unique names."""
    names = getattr(cameras, "names", cameras)
    if isinstance(names, str):
        raise ValueError(f"{argument} must be a sequence of camera names, not the string {names!r}")
    names = tuple(names)
    bad = [n for n in names if not isinstance(n, str)]
    if bad:
        raise ValueError(f"{argument} must be camera names (strings), got {bad[:3]!r}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{argument} must be unique; repeated: {duplicates}")
    return names


class Where:
    """Error context: one line of one file, or a whole file (lineno None: one JSON document)."""

    __slots__ = ("path", "lineno")

    def __init__(self, path: Path, lineno: int | None = None):
        self.path = path
        self.lineno = lineno

    def error(self, field: str, message: str) -> FormatError:
        prefix = f"{self.path}" if self.lineno is None else f"{self.path} line {self.lineno}"
        return FormatError(f"{prefix}: {field}: {message}" if field else f"{prefix}: {message}")

    def expected(self, field: str, expected: str, got: Any) -> FormatError:
        return self.error(field, f"expected {expected}, got {show(got)}")


# -- JSON -------------------------------------------------------------------------------------------


class _DuplicateKey(Exception):
    pass


class _BadConstant(Exception):
    pass


def _pairs_hook(pairs):
    result = {}
    for key, value in pairs:
        if key in result:
            raise _DuplicateKey(key)
        result[key] = value
    return result


def _reject_constant(name):
    raise _BadConstant(name)


def strict_json(where: Where, text: str) -> Any:
    """The JSON value of ``text``; invalid JSON, a duplicate key or NaN/Infinity raises FormatError.

    A syntax error is located by column within a line (``where.lineno`` given) or by line and
    column within a whole file.
    """
    try:
        return json.loads(text, object_pairs_hook=_pairs_hook, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        place = f"column {e.colno}" if where.lineno is not None else f"line {e.lineno} column {e.colno}"
        raise where.error("", f"invalid JSON: {e.msg} at {place}") from None
    except _DuplicateKey as e:
        raise where.error("", f"invalid JSON: duplicate key {show(e.args[0])} in an object") from None
    except _BadConstant as e:
        raise where.error("", f"invalid JSON: {e.args[0]} is not allowed (use null for a missing value)") from None
    except RecursionError:
        raise where.error("", "invalid JSON: nested too deeply") from None


def json_lines(path: Path) -> Iterator[tuple[Where, dict]]:
    """(context, object) for each non-blank line; malformed JSON raises FormatError."""
    empty = True
    with open(path, "rb") as f:
        for lineno, raw in enumerate(f, start=1):
            where = Where(path, lineno)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise where.error("", "not UTF-8 text") from None
            if lineno == 1:
                text = text.removeprefix("\ufeff")
            if not text.strip():
                continue
            empty = False
            obj = strict_json(where, text)
            if not isinstance(obj, dict):
                raise where.expected("", "a JSON object", obj)
            yield where, obj
    if empty:
        raise FormatError(f"{path}: empty file (expected one JSON object per line)")


# -- fields of a record ---------------------------------------------------------------------------


def frame_number(where: Where, obj: dict, previous: tuple[int, int] | None) -> int:
    """The record's "frame"; previous is (frame, line) of the record before, which it must exceed."""
    frame = obj.get("frame", MISSING)
    if not is_int(frame):
        raise where.expected("frame", "an integer frame number", frame)
    if previous is not None and frame <= previous[0]:
        raise where.error(
            "frame",
            f"expected a frame number greater than {previous[0]} (line {previous[1]}): frames must be "
            f"strictly increasing, got {frame}",
        )
    return frame


def hand_side(where: Where, field: str, entry: dict) -> str:
    """The "hand" of a hand object: "left" or "right"."""
    side = entry.get("hand", MISSING)
    if side not in HAND_SIDES:
        raise where.expected(f"{field}.hand", '"left" or "right"', side)
    return side


def hand_slot(where: Where, field: str, entry: dict, with_person: bool = False) -> HandSlot:
    """The "hand" and "track" of a hand object (and its "person" where ``with_person``: poses
    carry one, detections do not); a missing track is 0, a missing person None."""
    side = hand_side(where, field, entry)
    track = entry.get("track", 0)
    if not is_int(track) or track < 0:
        raise where.expected(f"{field}.track", "a non-negative integer track id", track)
    return HandSlot(side, track, optional_id(where, field, entry, "person") if with_person else None)


def optional_id(where: Where, field: str, entry: dict, key: str) -> int | None:
    """entry[key], a non-negative integer, or None where the key is absent."""
    value = entry.get(key)
    if value is not None and (not is_int(value) or value < 0):
        raise where.expected(f"{field}.{key}", f"a non-negative integer {key} id", value)
    return value


def per_joint(
    where: Where,
    field: str,
    value: Any,
    expected: str,
    check_item: Callable[[Where, str, Any], None],
    nulls: bool = True,
) -> list:
    """value, checked to be a list of one item per joint (21), each null (where nulls are allowed)
    or one that ``check_item(where, item_field, item)`` accepts; check_item raises FormatError.

    expected: what the whole list should be, for the error when it is not a list of 21.
    """
    if type(value) is not list or len(value) != NUM_JOINTS:
        raise where.expected(field, expected, value)
    for j, item in enumerate(value):
        if not (nulls and item is None):
            check_item(where, f"{field}[{j}]", item)
    return value


def check_times_increasing(where_of: Callable[[int], Where], times: np.ndarray, source: str) -> None:
    """times [T] must increase strictly; where_of(i) locates frame i, source explains the times."""
    if len(times) > 1:
        bad = np.flatnonzero(np.diff(times) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise where_of(i).error(
                "time",
                f"expected a time greater than the previous frame's ({times[i - 1]:.6f} s){source}: times "
                f"must be strictly increasing, got {times[i]:.6f}",
            )
