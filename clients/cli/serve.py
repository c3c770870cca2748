"""`handgraph serve`: run the estimation service (docs/service.md)."""

from __future__ import annotations

import argparse

from handgraph.service.config import ServerConfig, load_server_config
from handgraph.service.server import serve

SERVE_EPILOG = """\
config file (TOML), every key optional; flags override it:
  [server]
  host = "127.0.0.1"        port = 50051          data_dir = "handgraph-data"
  workers = 2               token_file = "tokens.txt"
  tls_cert = "server.pem"   tls_key = "server.key"   tls_client_ca = "clients-ca.pem"
  metrics_port = 9464       journal_sync = "full"    drain_s = 1   grace_s = 10
  revision_every = 10       checkpoint_every = 900   (frames; 0: none)
  checkpoint_every_s = 10   (seconds, as well; 0: none)
  replica_name = "or3-a"    (one of several replicas: its session ids begin "or3-a.")
  [limits]
  max_cameras = 32  max_hands = 4  max_sessions = 256  max_sessions_per_principal = 32
  streams_per_worker = 1.5  worker_utilisation = 0.7  new_stream_load = 0.3
  max_lag_frames = 8  queue_depth = 64  idle_timeout_s = 900  absolute_timeout_s = 86400

token file: one token per line, "principal token" (tokens of 16 characters or more).
"""


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "serve",
        help="run the gRPC estimation service",
        description=(
            "Run the handgraph gRPC service: sessions, live streams on iSAM2, batch smoothing, a durable "
            "journal (a restart on the same --data-dir recovers every session), TLS/mTLS and bearer tokens, "
            "the standard health service and Prometheus metrics. SIGTERM drains and exits cleanly."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=SERVE_EPILOG,
    )
    parser.add_argument("--config", help="server configuration file (TOML; see below)")
    parser.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (default 50051; 0 picks a free one, printed at start)")
    parser.add_argument("--data-dir", dest="data_dir", help="folder of the journal (default ./handgraph-data)")
    parser.add_argument("--workers", type=int, help="estimator processes (default: the number of CPUs)")
    parser.add_argument("--token-file", dest="token_file", help="bearer tokens, 'principal token' per line")
    parser.add_argument("--tls-cert", dest="tls_cert", help="server certificate chain (PEM)")
    parser.add_argument("--tls-key", dest="tls_key", help="server private key (PEM)")
    parser.add_argument("--tls-client-ca", dest="tls_client_ca", help="CA of client certificates: requires mTLS")
    parser.add_argument("--metrics-port", dest="metrics_port", type=int, help="Prometheus /metrics port (0: a free one)")
    parser.add_argument("--drain", dest="drain_s", type=float, help="seconds health says NOT_SERVING before calls are refused, on SIGTERM (default 1)")
    parser.add_argument("--grace", dest="grace_s", type=float, help="seconds calls in flight then get to finish (default 10)")
    parser.add_argument("--journal-sync", dest="journal_sync", choices=("full", "normal"), help="SQLite synchronous mode")
    parser.add_argument(
        "--replica-name", dest="replica_name",
        help="this server's name among several replicas (a DNS label, e.g. the pod's name): its session ids begin with it "
        "and a dot, and clients route by it (docs/deployment.md); keep it with the journal",
    )
    parser.add_argument("--reflection", action="store_true", default=None, help="enable gRPC server reflection (off by default)")
    parser.add_argument("--log-level", dest="log_level", choices=("debug", "info", "warning", "error"))
    parser.set_defaults(func=run)


def run(args) -> int:
    return serve(server_config(args))


def server_config(args) -> ServerConfig:
    """The configuration the parsed flags ask for: the --config file's, with the flags over it."""
    overrides = {
        name: getattr(args, name)
        for name in (
            "host", "port", "data_dir", "workers", "token_file", "tls_cert", "tls_key", "tls_client_ca",
            "metrics_port", "drain_s", "grace_s", "journal_sync", "replica_name", "reflection", "log_level",
        )
    }
    return load_server_config(args.config, **overrides)
