"""Prometheus metrics for ``planner-server --metrics-port P`` (off by default).

Every metric lives in this service's own ``CollectorRegistry`` (so several services in one
process, as in the tests, do not collide) and is served over HTTP on ``addr:port``::

    mstt_request_duration_seconds{env,kind,outcome}   histogram: arrival -> reply, per query kind
    mstt_queue_wait_seconds{env,outcome}              histogram: arrival -> start of its plan_batch
    mstt_compute_seconds{env,outcome}                 histogram: one plan_batch call
    mstt_batch_size{env}                              histogram: rows per plan_batch call
    mstt_queue_depth{env}                             gauge: plan requests waiting
    mstt_in_flight{env}                               gauge: plan requests accepted, not yet answered
    mstt_requests_total{env,kind}                     counter
    mstt_errors_total{env,code}                       counter: error replies by code
    mstt_build_info{env,manifest_hash,server_version,server_id,device}   gauge, always 1

``outcome`` is ``ok`` or an error code (``partial`` for a batch in which some rows failed).
"""
from __future__ import annotations

from typing import Callable, Optional

LATENCY_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


class ServiceMetrics:
    def __init__(self, port: Optional[int] = None, addr: str = "127.0.0.1"):
        """``port``: serve ``/metrics`` there now (0 picks a free port; None: do not serve)."""
        from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.duration = Histogram("mstt_request_duration_seconds", "Query arrival to reply, seconds",
                                  ["env", "kind", "outcome"], buckets=LATENCY_BUCKETS, registry=r)
        self.wait = Histogram("mstt_queue_wait_seconds", "Plan request arrival to the start of its batch, seconds",
                              ["env", "outcome"], buckets=LATENCY_BUCKETS, registry=r)
        self.compute = Histogram("mstt_compute_seconds", "One plan_batch call, seconds", ["env", "outcome"],
                                 buckets=LATENCY_BUCKETS, registry=r)
        self.batch_size = Histogram("mstt_batch_size", "Rows per plan_batch call", ["env"],
                                    buckets=BATCH_BUCKETS, registry=r)
        self.queue_depth = Gauge("mstt_queue_depth", "Plan requests waiting", ["env"], registry=r)
        self.in_flight = Gauge("mstt_in_flight", "Plan requests accepted and not yet answered", ["env"], registry=r)
        self.requests = Counter("mstt_requests", "Queries answered, by kind", ["env", "kind"], registry=r)
        self.errors = Counter("mstt_errors", "Error replies, by code", ["env", "code"], registry=r)
        self.build_info = Gauge("mstt_build_info", "The artifacts and build this replica serves (always 1)",
                                ["env", "manifest_hash", "server_version", "server_id", "device"], registry=r)
        self._server = None
        self._thread = None
        self.port: Optional[int] = None
        if port is not None:
            self.serve(port, addr)

    def serve(self, port: int, addr: str = "127.0.0.1") -> int:
        from prometheus_client import start_http_server

        self._server, self._thread = start_http_server(int(port), addr=addr, registry=self.registry)
        self.port = int(self._server.server_address[1])
        return self.port

    def add_env(self, env: str, *, manifest_hash: str, server_version: str, server_id: str, device: str,
                queue_depth: Callable[[], float], in_flight: Callable[[], float]) -> None:
        self.build_info.labels(env, manifest_hash, server_version, server_id, device).set(1)
        self.queue_depth.labels(env).set_function(queue_depth)
        self.in_flight.labels(env).set_function(in_flight)

    def request(self, env: str, kind: str, outcome: str, seconds: float) -> None:
        self.duration.labels(env, kind, outcome).observe(seconds)
        self.requests.labels(env, kind).inc()
        if outcome != "ok":
            self.errors.labels(env, outcome).inc()

    def queue_wait(self, env: str, outcome: str, seconds: float) -> None:
        self.wait.labels(env, outcome).observe(seconds)

    def batch(self, env: str, rows: int, seconds: float, outcome: str = "ok") -> None:
        self.batch_size.labels(env).observe(rows)
        self.compute.labels(env, outcome).observe(seconds)

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
