"""Checked access to the arrays of an NPZ file, for the detections and poses readers."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ..types import HAND_SIDES, HandSlot
from .records import FormatError, show

_KIND_NAMES = {"US": "string", "iu": "integer", "fiu": "numeric", "b": "boolean"}


def _as_str(value) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


class NpzArrays:
    """The named arrays of an NPZ file; errors name the file and the key."""

    def __init__(self, path: Path):
        self.path = path
        try:
            loaded = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
            raise FormatError(f"{path}: not a readable NPZ archive ({e})") from None
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise FormatError(f"{path}: expected an NPZ archive of named arrays, got a single .npy array")
        self.arrays: dict[str, np.ndarray] = {}
        with loaded:
            for key in loaded.files:
                try:
                    self.arrays[key] = loaded[key]
                except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                    raise FormatError(f"{path}: key {key!r}: unreadable array ({e})") from None

    def error(self, key: str, message: str) -> FormatError:
        return FormatError(f"{self.path}: key {key!r}: {message}")

    def get(self, key: str, kinds: str, shape: tuple | None = None, ndim: int | None = None, required=True):
        """The array at key, of a dtype kind in ``kinds`` (a key of _KIND_NAMES); None if absent
        and not required."""
        if key not in self.arrays:
            if not required:
                return None
            raise FormatError(f"{self.path}: key {key!r}: missing (keys present: {', '.join(sorted(self.arrays))})")
        array = self.arrays[key]
        if array.dtype.kind not in kinds:
            raise self.error(key, f"expected a {_KIND_NAMES[kinds]} array, got dtype {array.dtype}")
        if ndim is not None and array.ndim != ndim:
            raise self.error(key, f"expected {ndim} dimensions, got shape {array.shape}")
        if shape is not None and array.shape != shape:
            raise self.error(key, f"expected shape {shape}, got {array.shape}")
        return array

    def check_format(self, expected: str):
        value = self.get("format", "US")
        if value.size != 1 or _as_str(value.reshape(-1)[0]) != expected:
            shown = _as_str(value.reshape(-1)[0]) if value.size == 1 else value.tolist()
            raise self.error("format", f"expected {expected!r}, got {show(shown)}")

    def strings(self, key: str) -> tuple[str, ...]:
        return tuple(_as_str(v) for v in self.get(key, "US", ndim=1))

    def frames_and_times(self) -> tuple[np.ndarray, np.ndarray]:
        """frames [T] int64 and times [T] float64 seconds, both strictly increasing."""
        frames = self.get("frames", "iu", ndim=1).astype(np.int64)
        T = len(frames)
        times = self.get("times", "fiu", shape=(T,)).astype(np.float64)
        if not np.all(np.isfinite(times)):
            raise self.error("times", "expected finite times in seconds")
        for key, values in (("frames", frames), ("times", times)):
            bad = np.flatnonzero(np.diff(values) <= 0)
            if bad.size:
                i = int(bad[0]) + 1
                raise self.error(
                    key, f"expected strictly increasing values, got {values[i]} after {values[i - 1]} at index {i}"
                )
        return frames, times

    def hands(self) -> tuple[HandSlot, ...]:
        """The hand slots from "hand_sides", "hand_tracks" and the optional "hand_persons" (-1 =
        no person), in file order."""
        sides = self.strings("hand_sides")
        tracks = self.get("hand_tracks", "iu", shape=(len(sides),))
        persons = self.get("hand_persons", "iu", shape=(len(sides),), required=False)
        persons = [-1] * len(sides) if persons is None else persons.tolist()
        slots = []
        for i, (side, track, person) in enumerate(zip(sides, tracks.tolist(), persons)):
            if side not in HAND_SIDES:
                raise self.error("hand_sides", f'expected "left" or "right", got {show(side)} at index {i}')
            if track < 0:
                raise self.error("hand_tracks", f"expected non-negative track ids, got {track} at index {i}")
            if person < -1:
                message = f"expected person ids >= 0 (or -1 for none), got {person} at index {i}"
                raise self.error("hand_persons", message)
            known = [(s.side, s.track) for s in slots]
            if (side, track) in known:
                first = known.index((side, track))
                raise self.error("hand_sides", f'hand "{side}" track {track} appears twice (indices {first} and {i})')
            slots.append(HandSlot(side, int(track), None if person < 0 else int(person)))
        return tuple(slots)
