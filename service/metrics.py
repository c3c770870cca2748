"""Prometheus metrics of one server (its own registry, so tests can run several servers)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.exposition import start_http_server

# Milliseconds matter here: a stream frame should take ~10 ms, a 50 ms p99 is the capacity line.
LATENCY_BUCKETS = (0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1, 0.2, 0.5, 1.0, 2.5)
LAG_BUCKETS = (0, 1, 2, 4, 8, 16, 32, 64)
RPC_BUCKETS = (0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0, 30.0, 120.0, 600.0)


class Metrics:
    def __init__(self):
        self.registry = CollectorRegistry()
        r = self.registry
        self.sessions = Gauge("handgraph_sessions", "Open sessions", registry=r)
        self.streams = Gauge("handgraph_streams", "Live streams", registry=r)
        self.frames = Counter("handgraph_frames", "Stream frames processed", ["outcome"], registry=r)
        self.smoothed_frames = Counter("handgraph_smoothed_frames", "Frames smoothed in batch", registry=r)
        self.frame_latency = Histogram(
            "handgraph_frame_latency_seconds",
            "Stream frame: received -> journaled and estimated",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.journal_latency = Histogram(
            "handgraph_journal_commit_seconds", "Stream frame: journal commit", buckets=LATENCY_BUCKETS, registry=r
        )
        self.rpc_latency = Histogram(
            "handgraph_rpc_seconds", "RPC duration", ["method", "code"], buckets=RPC_BUCKETS, registry=r
        )
        self.rejections = Counter("handgraph_rejections", "Requests refused, by reason", ["reason"], registry=r)
        self.abandoned_solves = Counter(
            "handgraph_abandoned_solves", "Batch solves given up before the end", ["reason"], registry=r
        )
        self.worker_restarts = Counter("handgraph_worker_restarts", "Worker processes restarted", registry=r)
        self.replayed_frames = Counter(
            "handgraph_replayed_frames", "Journaled frames replayed to rebuild an estimator", registry=r
        )
        self.refused_frames = Counter(
            "handgraph_refused_frames", "Stream frames whose estimate raised: answered INTERNAL and dropped from the journal", registry=r
        )
        self.skipped_replay_frames = Counter(
            "handgraph_skipped_replay_frames", "Journaled frames a replay skipped: they could not be parsed or estimated", registry=r
        )
        self.solver_failures = Counter(
            "handgraph_solver_failures", "Hands in stream frames the solver could not estimate (answered without them)", registry=r
        )
        self.skipped_frames = Counter(
            "handgraph_skipped_frames", "Live stream frames journaled and acknowledged but not estimated (the stream was behind)",
            registry=r,
        )
        self.stream_lag = Histogram(
            "handgraph_stream_lag_frames", "Live stream: frames waiting behind each frame the estimator takes",
            buckets=LAG_BUCKETS, registry=r,
        )
        self.worker_utilisation = Gauge(
            "handgraph_worker_utilisation", "Fraction of a worker's time its live streams use (frame rate x service time)",
            ["worker"], registry=r,
        )
        self.moved_sessions = Counter(
            "handgraph_moved_sessions", "Sessions moved to another worker when a stream opened (no room on theirs)", registry=r
        )
        self.restored_checkpoints = Counter(
            "handgraph_restored_checkpoints", "Estimators rebuilt from a checkpoint, then the frames after it", registry=r
        )
        self._http = None

    def serve(self, host: str, port: int) -> int:
        """Start the /metrics endpoint; returns its port."""
        server, _thread = start_http_server(port, addr=host, registry=self.registry)
        self._http = server
        return server.server_port

    def stop(self) -> None:
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()
