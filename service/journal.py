"""The journal of sessions and their streamed frames: the interface, SQLite, and in memory.

:class:`BaseJournal` is what the session manager needs; :class:`Journal` keeps it durably in
SQLite (WAL mode), :class:`MemoryJournal` in dictionaries, for in-process tests of the session
logic (as huey tests itself against its MemoryStorage).

A frame is acknowledged to its client only after the transaction holding it has committed, so
an acknowledged frame survives a crash of the server (kill -9) and, with ``synchronous=FULL``
(the default), of the machine. All SQLite work happens on one thread that owns the
connection; frames that arrive while a commit is in progress are committed together in the
next transaction (group commit), so many streams share each fsync instead of paying one each.
"""

from __future__ import annotations

import abc
import asyncio
import queue
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    principal TEXT NOT NULL,
    session_id TEXT NOT NULL,
    request BLOB NOT NULL,          -- the CreateSessionRequest as sent (rig, config, hands)
    created REAL NOT NULL,          -- unix seconds
    last_active REAL NOT NULL,
    closed INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (principal, session_id)
);
CREATE TABLE IF NOT EXISTS frames (
    principal TEXT NOT NULL,
    session_id TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    frame BLOB NOT NULL,            -- the Frame message as sent
    PRIMARY KEY (principal, session_id, sequence)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS checkpoints (
    principal TEXT NOT NULL,
    session_id TEXT NOT NULL,
    sequence INTEGER NOT NULL,      -- the last frame the checkpoint has seen
    estimator BLOB NOT NULL,        -- the worker's stream state (written and read by workers.py)
    session BLOB NOT NULL,          -- the server's side: kept results, last frame time
    PRIMARY KEY (principal, session_id)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS skipped (  -- live frames journaled but not estimated (the stream was behind)
    principal TEXT NOT NULL,
    session_id TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    PRIMARY KEY (principal, session_id, sequence)
) WITHOUT ROWID;
"""

SYNC_MODES = ("full", "normal")


class JournalConflict(Exception):
    """A row that must be unique exists already (a session id taken)."""


@dataclass
class SessionRecord:
    principal: str
    session_id: str
    request: bytes
    created: float
    last_active: float
    committed: int  # the highest journaled sequence number, -1 when none


class BaseJournal(abc.ABC):
    """Sessions, their frames and their newest checkpoint. The async methods return once the
    change is durable; the plain ones are reads, called off the event loop (start-up, replay)."""

    @abc.abstractmethod
    async def create_session(self, principal: str, session_id: str, request: bytes, now: float) -> None:
        """Record a new session; :class:`JournalConflict` if the id is taken, closed or not."""

    @abc.abstractmethod
    async def append(self, principal: str, session_id: str, sequence: int, frame: bytes, now: float) -> None:
        """Keep a frame (a frame already kept is left as it is) and mark the session active."""

    @abc.abstractmethod
    async def discard(self, principal: str, session_id: str, sequence: int) -> None:
        """Drop a kept frame that was never acknowledged (its estimate failed): a restart must
        neither replay it nor count it as committed."""

    @abc.abstractmethod
    async def save_checkpoint(self, principal: str, session_id: str, sequence: int, estimator: bytes, session: bytes) -> None:
        """Keep the session's newest checkpoint (one per session: it replaces the last)."""

    @abc.abstractmethod
    def checkpoint(self, principal: str, session_id: str, upto: int) -> tuple[int, bytes, bytes] | None:
        """(sequence, estimator, session) of the session's checkpoint if it has seen no frame
        after ``upto``, else None."""

    @abc.abstractmethod
    async def close_session(self, principal: str, session_id: str) -> None:
        """Mark closed and drop its frames and checkpoint: a closed session is never replayed."""

    @abc.abstractmethod
    async def forget_closed(self, before: float) -> None:
        """Delete closed sessions last active before ``before`` (unix seconds)."""

    @abc.abstractmethod
    def open_sessions(self) -> list[SessionRecord]:
        """Every session not closed, with its committed sequence number (for a restart)."""

    @abc.abstractmethod
    def frames(self, principal: str, session_id: str, after: int, upto: int, limit: int) -> list[tuple[int, bytes]]:
        """Up to ``limit`` (sequence, Frame bytes) with after < sequence <= upto, in order.

        One batch per call, so a replay holds one batch in memory however long the session.
        """

    @abc.abstractmethod
    async def mark_skipped(self, principal: str, session_id: str, sequences: list[int]) -> None:
        """Mark journaled frames as skipped by their live stream: a replay leaves them out."""

    @abc.abstractmethod
    def skipped(self, principal: str, session_id: str, after: int, upto: int) -> set[int]:
        """The sequence numbers marked skipped with after < sequence <= upto."""

    def close(self) -> None:
        pass


class Journal(BaseJournal):
    """A SQLite journal driven from asyncio: every method returns once its change is durable."""

    def __init__(self, path: Path, synchronous: str = "full"):
        if synchronous not in SYNC_MODES:
            raise ValueError(f"journal synchronous mode must be one of {SYNC_MODES}, got {synchronous!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._synchronous = synchronous
        self._queue: queue.Queue = queue.Queue()
        self._ready = threading.Event()
        self._startup_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="journal", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._startup_error is not None:
            raise self._startup_error

    # -- the writer thread -------------------------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        db.execute("PRAGMA journal_mode=WAL")
        db.execute(f"PRAGMA synchronous={self._synchronous.upper()}")
        db.executescript(SCHEMA)
        return db

    def _run(self) -> None:
        try:
            db = self._connect()
        except (sqlite3.Error, OSError) as error:
            self._startup_error = RuntimeError(f"journal {self.path}: cannot open ({error})")
            self._ready.set()
            return
        self._ready.set()
        while True:
            batch = [self._queue.get()]
            while True:  # everything already waiting joins this transaction
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stop = any(job is None for job in batch)
            jobs = [job for job in batch if job is not None]
            results: list[tuple[Any, BaseException | None]] = []
            try:
                db.execute("BEGIN IMMEDIATE")
                for work, _, _ in jobs:
                    # A savepoint per job: one failing job (a duplicate session id) must not
                    # take the frames committed beside it down with it.
                    db.execute("SAVEPOINT job")
                    try:
                        results.append((work(db), None))
                        db.execute("RELEASE job")
                    except sqlite3.IntegrityError as error:
                        db.execute("ROLLBACK TO job")
                        db.execute("RELEASE job")
                        results.append((None, JournalConflict(str(error))))
                db.execute("COMMIT")
            except sqlite3.Error as error:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                results = [(None, RuntimeError(f"journal {self.path}: {error}"))] * len(jobs)
            for (_, loop, future), (value, error) in zip(jobs, results):
                loop.call_soon_threadsafe(_settle, future, value, error)
            if stop:
                db.close()
                return

    async def _submit(self, work: Callable[[sqlite3.Connection], Any]) -> Any:
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        self._queue.put((work, loop, future))
        return await future

    def _read(self, work: Callable[[sqlite3.Connection], Any]) -> Any:
        """A synchronous read on a private connection (start-up and replay, off the hot path)."""
        db = sqlite3.connect(self.path)
        try:
            return work(db)
        finally:
            db.close()

    # -- the interface -----------------------------------------------------------------------

    async def create_session(self, principal: str, session_id: str, request: bytes, now: float) -> None:
        def work(db):
            db.execute(
                "INSERT INTO sessions (principal, session_id, request, created, last_active) VALUES (?, ?, ?, ?, ?)",
                (principal, session_id, request, now, now),
            )

        await self._submit(work)

    async def append(self, principal: str, session_id: str, sequence: int, frame: bytes, now: float) -> None:
        def work(db):
            # OR IGNORE: a frame re-sent after a lost acknowledgement is already here.
            db.execute(
                "INSERT OR IGNORE INTO frames (principal, session_id, sequence, frame) VALUES (?, ?, ?, ?)",
                (principal, session_id, sequence, frame),
            )
            db.execute(
                "UPDATE sessions SET last_active = ? WHERE principal = ? AND session_id = ?",
                (now, principal, session_id),
            )

        await self._submit(work)

    async def discard(self, principal: str, session_id: str, sequence: int) -> None:
        def work(db):
            db.execute(
                "DELETE FROM frames WHERE principal = ? AND session_id = ? AND sequence = ?", (principal, session_id, sequence)
            )

        await self._submit(work)

    async def save_checkpoint(self, principal: str, session_id: str, sequence: int, estimator: bytes, session: bytes) -> None:
        def work(db):
            db.execute(
                "INSERT OR REPLACE INTO checkpoints (principal, session_id, sequence, estimator, session) VALUES (?, ?, ?, ?, ?)",
                (principal, session_id, sequence, estimator, session),
            )

        await self._submit(work)

    def checkpoint(self, principal: str, session_id: str, upto: int) -> tuple[int, bytes, bytes] | None:
        def work(db):
            return db.execute(
                "SELECT sequence, estimator, session FROM checkpoints WHERE principal = ? AND session_id = ? AND sequence <= ?",
                (principal, session_id, upto),
            ).fetchone()

        return self._read(work)

    async def close_session(self, principal: str, session_id: str) -> None:
        def work(db):
            db.execute("UPDATE sessions SET closed = 1 WHERE principal = ? AND session_id = ?", (principal, session_id))
            db.execute("DELETE FROM frames WHERE principal = ? AND session_id = ?", (principal, session_id))
            db.execute("DELETE FROM checkpoints WHERE principal = ? AND session_id = ?", (principal, session_id))
            db.execute("DELETE FROM skipped WHERE principal = ? AND session_id = ?", (principal, session_id))

        await self._submit(work)

    async def forget_closed(self, before: float) -> None:
        def work(db):
            db.execute("DELETE FROM sessions WHERE closed = 1 AND last_active < ?", (before,))

        await self._submit(work)

    def open_sessions(self) -> list[SessionRecord]:
        def work(db):
            rows = db.execute(
                """SELECT s.principal, s.session_id, s.request, s.created, s.last_active,
                          COALESCE((SELECT MAX(sequence) FROM frames f
                                    WHERE f.principal = s.principal AND f.session_id = s.session_id), -1)
                   FROM sessions s WHERE s.closed = 0"""
            ).fetchall()
            return [SessionRecord(*row) for row in rows]

        return self._read(work)

    def frames(self, principal: str, session_id: str, after: int, upto: int, limit: int) -> list[tuple[int, bytes]]:
        def work(db):
            return db.execute(
                "SELECT sequence, frame FROM frames WHERE principal = ? AND session_id = ? "
                "AND sequence > ? AND sequence <= ? ORDER BY sequence LIMIT ?",
                (principal, session_id, after, upto, limit),
            ).fetchall()

        return self._read(work)

    async def mark_skipped(self, principal: str, session_id: str, sequences: list[int]) -> None:
        def work(db):
            db.executemany(
                "INSERT OR IGNORE INTO skipped (principal, session_id, sequence) VALUES (?, ?, ?)",
                [(principal, session_id, sequence) for sequence in sequences],
            )

        await self._submit(work)

    def skipped(self, principal: str, session_id: str, after: int, upto: int) -> set[int]:
        def work(db):
            rows = db.execute(
                "SELECT sequence FROM skipped WHERE principal = ? AND session_id = ? AND sequence > ? AND sequence <= ?",
                (principal, session_id, after, upto),
            ).fetchall()
            return {sequence for (sequence,) in rows}

        return self._read(work)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)


class MemoryJournal(BaseJournal):
    """The journal in dictionaries: the same contract as :class:`Journal`, durable only as long
    as the object lives (a new SessionManager on the same object is a restart)."""

    def __init__(self):
        self._lock = threading.Lock()  # reads come from other threads (asyncio.to_thread)
        self._sessions: dict[tuple[str, str], dict] = {}
        self._frames: dict[tuple[str, str], dict[int, bytes]] = {}
        self._checkpoints: dict[tuple[str, str], tuple[int, bytes, bytes]] = {}
        self._skipped: dict[tuple[str, str], set[int]] = {}

    async def create_session(self, principal: str, session_id: str, request: bytes, now: float) -> None:
        with self._lock:
            key = (principal, session_id)
            if key in self._sessions:
                raise JournalConflict(f"session {session_id!r} of {principal!r} exists")
            self._sessions[key] = {"request": request, "created": now, "last_active": now, "closed": False}
            self._frames[key] = {}

    async def append(self, principal: str, session_id: str, sequence: int, frame: bytes, now: float) -> None:
        with self._lock:
            key = (principal, session_id)
            self._frames.setdefault(key, {}).setdefault(sequence, frame)
            if key in self._sessions:
                self._sessions[key]["last_active"] = now

    async def discard(self, principal: str, session_id: str, sequence: int) -> None:
        with self._lock:
            self._frames.get((principal, session_id), {}).pop(sequence, None)

    async def save_checkpoint(self, principal: str, session_id: str, sequence: int, estimator: bytes, session: bytes) -> None:
        with self._lock:
            self._checkpoints[(principal, session_id)] = (sequence, estimator, session)

    def checkpoint(self, principal: str, session_id: str, upto: int) -> tuple[int, bytes, bytes] | None:
        with self._lock:
            saved = self._checkpoints.get((principal, session_id))
        return saved if saved is not None and saved[0] <= upto else None

    async def close_session(self, principal: str, session_id: str) -> None:
        with self._lock:
            key = (principal, session_id)
            if key in self._sessions:
                self._sessions[key]["closed"] = True
            self._frames.pop(key, None)
            self._checkpoints.pop(key, None)
            self._skipped.pop(key, None)

    async def forget_closed(self, before: float) -> None:
        with self._lock:
            for key in [k for k, row in self._sessions.items() if row["closed"] and row["last_active"] < before]:
                del self._sessions[key]

    def open_sessions(self) -> list[SessionRecord]:
        with self._lock:
            return [
                SessionRecord(p, s, row["request"], row["created"], row["last_active"], max(self._frames.get((p, s), {}), default=-1))
                for (p, s), row in self._sessions.items()
                if not row["closed"]
            ]

    def frames(self, principal: str, session_id: str, after: int, upto: int, limit: int) -> list[tuple[int, bytes]]:
        with self._lock:
            held = self._frames.get((principal, session_id), {})
            return [(sequence, held[sequence]) for sequence in sorted(held) if after < sequence <= upto][:limit]

    async def mark_skipped(self, principal: str, session_id: str, sequences: list[int]) -> None:
        with self._lock:
            self._skipped.setdefault((principal, session_id), set()).update(sequences)

    def skipped(self, principal: str, session_id: str, after: int, upto: int) -> set[int]:
        with self._lock:
            return {s for s in self._skipped.get((principal, session_id), ()) if after < s <= upto}


def _settle(future: asyncio.Future, value, error) -> None:
    if future.cancelled():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(value)


def unix_now() -> float:
    return time.time()
