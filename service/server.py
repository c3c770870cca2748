"""Building, running and stopping the server.

``start_server(config)`` returns a running :class:`RunningServer` (its port is known even when
0 was asked for); ``serve(config)`` runs one until SIGTERM or SIGINT, then drains: health turns
NOT_SERVING at once (load balancers stop sending), streams refuse new frames with UNAVAILABLE
(their clients resume elsewhere from the last acknowledgement), and calls in flight get
``grace_s`` to finish before the process exits with status 0.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from handgraph.v1 import handgraph_pb2

from .auth import AdmissionInterceptor, read_tokens
from .config import ServerConfig
from .journal import Journal
from .logs import configure as configure_logs
from .memory import freeze_startup_objects, limit_arenas, release_when_grown
from .metrics import Metrics
from .servicer import HandGraphServicer, method_handlers
from .sessions import SessionManager
from .workers import WorkerPool

log = logging.getLogger("handgraph.service")

SERVICE_NAME = handgraph_pb2.DESCRIPTOR.services_by_name["HandGraph"].full_name
EXPIRY_CHECK_S = 5.0
CLOSED_ID_RETENTION_S = 86_400.0
# Messages up to 8 MiB in: a chunk a client sized to 4 MiB still fits after its own framing.
MAX_MESSAGE_BYTES = 8 * 1024 * 1024


def _read(path: str) -> bytes:
    return Path(path).read_bytes()


@dataclass
class RunningServer:
    server: grpc.aio.Server
    port: int
    metrics_port: int | None
    config: ServerConfig
    manager: SessionManager
    servicer: HandGraphServicer
    health: HealthServicer
    pool: WorkerPool
    journal: Journal
    metrics: Metrics
    _reaper: asyncio.Task | None = None
    _trimmer: asyncio.Task | None = None

    async def drain(self) -> None:
        """Stop taking work: health NOT_SERVING, new calls and new frames UNAVAILABLE."""
        self.servicer.draining = True
        await self.health.enter_graceful_shutdown()

    async def stop(self, grace: float | None = None, drain: float | None = None) -> None:
        await self.drain()
        await asyncio.sleep(self.config.drain_s if drain is None else drain)
        await self.server.stop(self.config.grace_s if grace is None else grace)
        for task in (self._reaper, self._trimmer):
            if task is not None:
                task.cancel()
        await asyncio.to_thread(self.pool.stop)
        self.journal.close()
        self.metrics.stop()


async def start_server(config: ServerConfig) -> RunningServer:
    """Bind the ports first, then open the journal and start the workers: a port that is taken
    fails before the data directory is touched, and any later failure stops what was started."""
    config.validate()
    limit_arenas()  # before gRPC starts its threads (service/memory.py)
    tokens = read_tokens(config.token_file) if config.token_file else None
    metrics = Metrics()
    server = grpc.aio.server(
        interceptors=[AdmissionInterceptor(tokens, config.limits.max_concurrent_rpcs, metrics)],
        options=[
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
            ("grpc.so_reuseport", 0),  # two servers must never share a port silently
        ],
    )
    port = _bind(server, config)
    metrics_port = None
    if config.metrics_port is not None:
        metrics_host = config.metrics_host or config.host
        try:
            metrics_port = metrics.serve(metrics_host, config.metrics_port)
        except OSError as error:
            raise OSError(f"cannot serve metrics on {metrics_host}:{config.metrics_port}: {error.strerror or error}") from None

    journal = pool = None
    try:
        journal = Journal(config.journal_path, synchronous=config.journal_sync)
        pool = WorkerPool(config.workers)
        await asyncio.to_thread(pool.start)
        freeze_startup_objects()  # what lives as long as the process; sessions come after
        manager = SessionManager(
            journal, pool, config.limits, metrics, config.revision_every, config.checkpoint_every, config.checkpoint_every_s,
            replica=config.replica_name or "",
        )
        await manager.recover()

        servicer = HandGraphServicer(manager, metrics)
        server.add_generic_rpc_handlers((method_handlers(servicer),))
        health = HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(health, server)
        if config.reflection:
            from grpc_reflection.v1alpha import (
                reflection,  # optional: pip install grpcio-reflection
            )

            reflection.enable_server_reflection((SERVICE_NAME, reflection.SERVICE_NAME), server)
        await server.start()
        for name in ("", SERVICE_NAME):
            await health.set(name, health_pb2.HealthCheckResponse.SERVING)
    except BaseException:
        await server.stop(None)
        if pool is not None:
            await asyncio.to_thread(pool.stop)
        if journal is not None:
            journal.close()
        metrics.stop()
        raise

    running = RunningServer(server, port, metrics_port, config, manager, servicer, health, pool, journal, metrics)
    running._reaper = asyncio.ensure_future(_expire_periodically(manager))
    running._trimmer = asyncio.ensure_future(release_when_grown())  # freed message buffers back to the system
    log.info(
        "listening",
        extra={
            "event": "listening", "address": f"{config.host}:{port}", "tls": bool(config.tls_cert),
            "mtls": bool(config.tls_client_ca), "tokens": tokens is not None, "workers": config.workers,
            "metrics_port": metrics_port, "sessions_recovered": len(manager.sessions),
            "stream_capacity": manager.stream_capacity, "replica": config.replica_name,
        },
    )
    return running


def _bind(server: grpc.aio.Server, config: ServerConfig) -> int:
    """Listen on config's address (TLS where configured); the port, or OSError if it is taken."""
    address = f"{config.host}:{config.port}"
    _probe(config.host, config.port)
    try:
        if config.tls_cert:
            credentials = grpc.ssl_server_credentials(
                [(_read(config.tls_key), _read(config.tls_cert))],
                root_certificates=_read(config.tls_client_ca) if config.tls_client_ca else None,
                require_client_auth=config.tls_client_ca is not None,
            )
            port = server.add_secure_port(address, credentials)
        else:
            port = server.add_insecure_port(address)
    except RuntimeError:  # grpcio raises this (not OSError) for an address it cannot bind
        port = 0
    if port == 0:
        raise OSError(f"cannot listen on {address}: the port is in use, or the address is not this machine's")
    return port


def _probe(host: str, port: int) -> None:
    """OSError naming the address if ``port`` on ``host`` is taken. grpcio would say so too, but
    only after logging its own multi-line error to stderr; a plain socket says it in one."""
    if port == 0:
        return
    try:
        family, kind, proto, _, sockaddr = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as grpcio binds
            probe.bind(sockaddr)
    except OSError as error:
        raise OSError(f"cannot listen on {host}:{port}: {error.strerror or error}") from None


async def _expire_periodically(manager: SessionManager) -> None:
    while True:
        await asyncio.sleep(EXPIRY_CHECK_S)
        try:
            await manager.expire()
            # Closed sessions keep their id taken for a day (a late retry of a create is then
            # ALREADY_EXISTS, not a second session), then their row goes too.
            await manager.journal.forget_closed(time.time() - CLOSED_ID_RETENTION_S)
        except Exception:
            log.exception("expiry pass failed", extra={"event": "expiry_error"})


async def _serve(config: ServerConfig) -> int:
    running = await start_server(config)
    # One line on stdout that scripts (and the tests) read for the ports.
    print(f"handgraph serve: listening on {config.host}:{running.port}"
          + (f" metrics on {config.metrics_host or config.host}:{running.metrics_port}" if running.metrics_port else ""),
          flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    log.info("shutting down", extra={"event": "shutdown", "grace_s": config.grace_s})
    await running.stop()
    log.info("stopped", extra={"event": "stopped"})
    return 0


def serve(config: ServerConfig) -> int:
    configure_logs(config.log_level)
    try:
        return asyncio.run(_serve(config))
    except OSError as error:
        print(f"handgraph serve: {error}", file=sys.stderr)
        return 2
