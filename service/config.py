"""The server's configuration: a TOML file (``[server]`` and ``[limits]`` tables) and flags.

Every field has a default that serves one machine; ``handgraph serve --help`` lists the flags,
docs/service.md the file. Values are checked when loaded, naming the field at fault.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path


# A DNS label (a Kubernetes pod's name fits) of at most 31 characters: session ids are the name,
# a dot and 32 hex digits, within the 64 characters a session id may have.
REPLICA_NAME = re.compile(r"[a-z0-9]([a-z0-9-]{0,29}[a-z0-9])?")


class ServerConfigError(ValueError):
    """A bad server setting; the message names the field."""


@dataclass
class Limits:
    max_cameras: int = 32
    """Cameras per rig."""
    max_hands: int = 4
    """Hand slots per session."""
    max_people: int = 4
    """People an association session follows (its config's max_people): up to twice as many
    hands, each as costly as a fixed slot's, so such a stream measures heavier (service/load.py)."""
    max_sessions: int = 256
    """Open sessions in total (all principals)."""
    max_sessions_per_principal: int = 32
    """Open sessions of one principal."""
    max_streams: int = 0
    """Live streams at once, all principals; 0: derived from the workers (streams_per_worker).
    An upper bound: within it, a stream is admitted only where a worker has room for it
    (worker_utilisation)."""
    streams_per_worker: float = 1.5
    """Live 4-camera x 2-hand streams at 30 fps per worker with p99 latency under 50 ms: three
    runs of bench/load_service.py on 2 cores held 4, 3 (a busy machine) and 4 streams with 2
    workers (CPU-bound; docs/benchmarks.md), so the default takes the lowest. Measure on your
    machine and raise it."""
    worker_utilisation: float = 0.7
    """A new stream is placed on a worker only if the worker's measured utilisation (the sum
    over its streams of frame rate x service time per frame) plus the new stream's load stays
    below this; when no worker has room, the stream is refused. Below 1, for the bursts."""
    new_stream_load: float = 0.3
    """The utilisation a stream is assumed to add until it has been measured (30 frames):
    30 fps x 10 ms, 1.8x what a 4-camera x 2-hand stream measured (5.5 ms per frame), so that
    a worker takes two new streams at once but not three."""
    max_lag_frames: int = 8
    """A live stream with more frames than this waiting behind the one its estimator takes
    next is behind: it estimates the newest and skips the older ones (journaled and
    acknowledged, not estimated). A client that keeps at most this many frames in flight
    (ours keeps 8) is never skipped; a paced 30 fps stream lags at most ~0.3 s."""
    queue_depth: int = 64
    """Frames of one stream received but not yet processed; beyond it the stream is refused:
    an Append stream's back-pressure, and for a live stream (which skips frames long before)
    only a bound on memory against a client that floods."""
    max_smooth_frames: int = 108_000
    """Frames of one batch upload (an hour at 30 fps)."""
    max_kinematics_resamples: int = 100
    """Noise draws behind the motion metrics' confidence intervals in a Smooth call
    (kinematics_resamples): each recomputes every metric, ~0.03 s of worker time per draw for
    2 hands and 60 frames (docs/kinematics.md)."""
    max_live_kinematics_resamples: int = 10
    """The same for GetKinematics (resamples), which holds a live session's worker while it
    computes: ~1 s per draw over its 3600 kept frames (2 hands, measured), so the streams on that
    worker wait that long and may skip frames."""
    idle_timeout_s: float = 900.0
    """A session with no traffic for this long expires."""
    absolute_timeout_s: float = 86_400.0
    """A session expires this long after its creation, whatever its traffic."""
    max_concurrent_rpcs: int = 512
    """Calls in flight at once, health checks not counted (they must answer when full)."""

    def stream_capacity(self, workers: int) -> int:
        return self.max_streams or max(1, int(self.streams_per_worker * workers))


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 50051
    """0 picks a free port (printed at start-up)."""
    data_dir: str = "handgraph-data"
    """The journal (journal.sqlite3) lives here; a restart on the same folder recovers sessions."""
    workers: int = field(default_factory=lambda: max(1, os.cpu_count() or 1))
    token_file: str | None = None
    """Bearer tokens, one per line: ``principal token`` (or a bare token: principal = token's
    name ``token-N``). Without a file, no token is asked for."""
    tls_cert: str | None = None
    tls_key: str | None = None
    tls_client_ca: str | None = None
    """With this CA, clients must present a certificate it signed (mTLS)."""
    metrics_port: int | None = None
    """Prometheus metrics on http://host:metrics_port/metrics; None: off, 0: a free port."""
    metrics_host: str | None = None
    """Defaults to host."""
    journal_sync: str = "full"
    """SQLite synchronous mode: full survives power loss, normal only a process crash."""
    revision_every: int = 10
    """Frames between revision checks of a stream's recent frames."""
    checkpoint_every: int = 900
    """Frames between checkpoints of a stream's estimator in the journal (0: none by frames). A
    restart then replays at most this many frames per session, not the whole session."""
    checkpoint_every_s: float = 10.0
    """Seconds between checkpoints of a live stream's estimator as well (0: none by time), so a
    young session's reopen is bounded too: at most ~10 s of frames replayed (~1.9 s for 300
    frames). A checkpoint costs its frame ~15 ms and ~760 KiB of journal writes (the
    estimator and the 256 kept results), about what 10 s of 30 fps frames write themselves, plus
    the frames kept for the motion metrics (up to 2.2 MiB for two hands, ~8 MiB for 8:
    workers.KINEMATICS_FRAMES)."""
    drain_s: float = 1.0
    """On SIGTERM: health says NOT_SERVING (and streams refuse new frames) this long before the
    server stops taking calls, so load balancers and health checkers can see it."""
    grace_s: float = 10.0
    """Then calls in flight get this long to finish before they are cancelled."""
    replica_name: str | None = None
    """This server's name among several replicas (docs/deployment.md): its session ids begin
    with it and a dot, so that clients route each call to the replica holding the session. A
    replica restarted on its journal must keep its name. None: a server run alone."""
    reflection: bool = False
    log_level: str = "info"
    limits: Limits = field(default_factory=Limits)

    def validate(self) -> ServerConfig:
        def check(ok: bool, name: str, expected: str):
            if not ok:
                raise ServerConfigError(f"server setting {name!r} must be {expected}, got {getattr(self, name, None)!r}")

        check(0 <= self.port <= 65535, "port", "within [0, 65535]")
        check(self.workers >= 1, "workers", ">= 1")
        check(self.metrics_port is None or 0 <= self.metrics_port <= 65535, "metrics_port", "within [0, 65535]")
        check(self.journal_sync in ("full", "normal"), "journal_sync", "'full' or 'normal'")
        check(self.revision_every >= 0, "revision_every", ">= 0")
        check(self.checkpoint_every >= 0, "checkpoint_every", ">= 0")
        check(_finite(self.checkpoint_every_s) and self.checkpoint_every_s >= 0, "checkpoint_every_s", "a finite number >= 0")
        check(_finite(self.grace_s) and self.grace_s >= 0, "grace_s", "a finite number >= 0")
        check(_finite(self.drain_s) and self.drain_s >= 0, "drain_s", "a finite number >= 0")
        check(
            self.replica_name is None or (isinstance(self.replica_name, str) and REPLICA_NAME.fullmatch(self.replica_name) is not None),
            "replica_name", "1-31 characters of [a-z0-9-] that begin and end with a letter or digit (a DNS label)",
        )
        check(self.log_level in ("debug", "info", "warning", "error"), "log_level", "debug, info, warning or error")
        check((self.tls_cert is None) == (self.tls_key is None), "tls_key", "given together with tls_cert")
        check(self.tls_client_ca is None or self.tls_cert is not None, "tls_client_ca", "used with tls_cert and tls_key")
        if self.reflection:
            import importlib.util

            if importlib.util.find_spec("grpc_reflection") is None:
                raise ServerConfigError("server setting 'reflection' needs the grpcio-reflection package: pip install grpcio-reflection")
        for name in ("token_file", "tls_cert", "tls_key", "tls_client_ca"):
            value = getattr(self, name)
            check(value is None or Path(value).is_file(), name, "an existing file")
        for f in dataclasses.fields(Limits):
            value = getattr(self.limits, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not _finite(value) or value < 0:
                raise ServerConfigError(f"limit {f.name!r} must be a finite number >= 0, got {value!r}")
        for name in ("max_cameras", "max_hands", "max_people", "max_sessions", "max_sessions_per_principal", "queue_depth", "max_lag_frames"):
            if getattr(self.limits, name) < 1:
                raise ServerConfigError(f"limit {name!r} must be >= 1, got {getattr(self.limits, name)!r}")
        if self.limits.max_lag_frames >= self.limits.queue_depth:
            raise ServerConfigError(
                f"limit 'max_lag_frames' must be below queue_depth ({self.limits.queue_depth}): a live stream skips frames "
                f"before its queue is full, got {self.limits.max_lag_frames!r}"
            )
        for name in ("worker_utilisation", "new_stream_load"):
            if not 0 < getattr(self.limits, name) <= 1:
                raise ServerConfigError(f"limit {name!r} must be within (0, 1], got {getattr(self.limits, name)!r}")
        return self

    @property
    def journal_path(self) -> Path:
        return Path(self.data_dir) / "journal.sqlite3"


def _finite(value) -> bool:
    """NaN passes every `< 0` test and infinity every `> 0` one; an int is finite (and may be too
    big for a float)."""
    return not isinstance(value, float) or math.isfinite(value)


def load_server_config(path: str | Path | None, **overrides) -> ServerConfig:
    """Defaults, then the file's [server] and [limits] tables, then the non-None overrides."""
    config = ServerConfig()
    if path is not None:
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text())
        except OSError as error:
            raise ServerConfigError(f"{path}: cannot read ({error.strerror})") from None
        except tomllib.TOMLDecodeError as error:
            raise ServerConfigError(f"{path}: not valid TOML: {error}") from None
        unknown_tables = sorted(set(values) - {"server", "limits"})
        if unknown_tables:
            raise ServerConfigError(f"{path}: unknown table(s) {unknown_tables}; expected [server] and [limits]")
        config = _apply(config, values.get("server", {}), f"{path}: [server]")
        config.limits = _apply(config.limits, values.get("limits", {}), f"{path}: [limits]")
    config = _apply(config, {k: v for k, v in overrides.items() if v is not None}, "flag")
    return config.validate()


def _apply(target, values: dict, where: str):
    known = {f.name: f for f in dataclasses.fields(target) if f.name != "limits"}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ServerConfigError(f"{where}: unknown setting(s) {unknown}; known: {sorted(known)}")
    for name, value in values.items():
        kind = str(known[name].type)
        expected_number = kind.startswith(("int", "float"))
        if expected_number and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ServerConfigError(f"{where}: setting {name!r} must be a number, got {value!r}")
        if kind.startswith("int") and isinstance(value, float):
            raise ServerConfigError(f"{where}: setting {name!r} must be an integer, got {value!r}")
    return dataclasses.replace(target, **values)
