"""The Zenoh planner service: decode -> validate -> enqueue -> batch -> reply.

One ``PlannerService`` serves one or more planners (one per env) on one zenoh session::

    <prefix>/planner/<env>/info | mask | plan | stats               shared queryables (any replica)
    <prefix>/planner/<env>/<server_id>/info | mask | plan | stats   this replica's own queryables
    <prefix>/planner/<env>/alive/<server_id>                        liveliness token (declared last)

Several servers (replicas) may serve the same env: a client that wants to spread its load reads
the tokens, asks each replica's ``info`` (its load and ``manifest_hash``) and sends to the
per-replica keys (``sim_client.planner_client``); the shared keys go to the nearest replica only.
Any query whose selector has ``format=json`` (``.../info?format=json``) is answered in JSON, error
replies included, so stock Zenoh tools can read the service.

Threads per env: ``workers`` plan workers (dynamic batching) and one control worker (info, stats,
mask), plus one service-wide reject worker. Zenoh callbacks only put the query on a queue (or, when
the queue is full or the service is closing, on the reject queue); every reply, error replies
included, is sent from a worker, and every query is finalized (``with query:``) exactly once.

Batching: a plan worker takes the first waiting request, then keeps taking requests until it has
``max_batch`` of them, or as many as in its previous batch with none left waiting, or
``max_wait_ms`` has passed; it waits only when there is evidence of
concurrency (the request arrived while the worker was busy, others are already queued, or the
previous batch had more than one row), so a lone client pays no batching delay. Requests with different ``n_candidates`` (or ``candidates`` flags)
run as separate ``plan_batch`` calls. A failing batch is retried row by row so one bad row cannot fail the others.

Planners are ``planner_server.methods.base.BasePlanner``s, handed in already loaded: the service
calls ``info``, ``encode_demo``, ``plan_batch`` and ``warmup`` and nothing else, and keeps each
demo's context (its mask and whatever else the planner keeps of it) in its cache by the demo's
content hash. This module imports no torch.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
import traceback
from collections import OrderedDict, defaultdict, deque
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Optional

import numpy as np
import zenoh

from planner_server.methods.base import BasePlanner, DemoContext
from shared import codec
from shared.hostinfo import host_info
from shared.protocol import (
    DEFAULT_PREFIX,
    DEFAULT_REQUEST_LIMITS,
    Dims,
    ErrorCode,
    Keys,
    ProtocolError,
    REPLICA_KINDS,
    RequestLimits,
    check_replica_id,
    info_reply,
    json_bytes,
    mask_id_for,
    mask_reply,
    parse_mask_request,
    parse_plan_request,
    plan_reply,
    sanitize_chunk,
    wants_json,
)
from shared.zenoh_config import close_at_exit

log = logging.getLogger("mstt.planner_server")

_STOP = object()
_JSON = zenoh.Encoding.APPLICATION_JSON


def server_version() -> str:
    try:
        from importlib.metadata import version

        return version("mstt")
    except Exception:
        return "0.0.0+unknown"


# --------------------------------------------------------------------------- mask cache


class MaskCache:
    """A bounded LRU of demo contexts (``BasePlanner.encode_demo``) keyed by ``mask_id``: a content
    hash of the demo, scoped to the artifacts, so two demos never share an entry."""

    def __init__(self, capacity: int = 1024):
        self.capacity = max(1, int(capacity))
        self._d: "OrderedDict[str, DemoContext]" = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = self.evictions = 0

    def get(self, key: str) -> Optional[DemoContext]:
        with self._lock:
            e = self._d.get(key)
            if e is None:
                self.misses += 1
                return None
            self._d.move_to_end(key)
            self.hits += 1
            return e

    def put(self, key: str, entry: DemoContext) -> None:
        with self._lock:
            self._d[key] = entry
            self._d.move_to_end(key)
            while len(self._d) > self.capacity:
                self._d.popitem(last=False)
                self.evictions += 1

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)

    def __contains__(self, key: str) -> bool:
        with self._lock:
            return key in self._d

    def stats(self) -> dict:
        with self._lock:
            return {"size": len(self._d), "capacity": self.capacity, "hits": self.hits,
                    "misses": self.misses, "evictions": self.evictions}


# --------------------------------------------------------------------------- stats


class _Window:
    """The last ``n`` samples of a latency, for percentiles."""

    def __init__(self, n: int):
        self._d: deque = deque(maxlen=n)
        self.count = 0

    def add(self, v: float) -> None:
        self._d.append(v)
        self.count += 1

    def summary(self) -> dict:
        if not self._d:
            return {"count": self.count, "window": 0}
        a = np.fromiter(self._d, dtype=np.float64)
        p50, p90, p99 = np.percentile(a, [50, 90, 99])
        return {"count": self.count, "window": int(a.size), "mean": float(a.mean()), "p50": float(p50),
                "p90": float(p90), "p99": float(p99), "max": float(a.max())}


class EnvStats:
    def __init__(self, window: int = 4096):
        self._lock = threading.Lock()
        self.started = time.time()
        self.requests: dict[str, int] = defaultdict(int)
        self.ok: dict[str, int] = defaultdict(int)
        self.errors: dict[str, int] = defaultdict(int)
        self.batches = 0
        self.batch_rows = 0
        self.batch_hist: dict[int, int] = defaultdict(int)
        self.lat = {k: _Window(window) for k in ("plan_server_ms", "plan_queue_ms", "plan_compute_ms", "mask_ms")}

    def request(self, kind: str) -> None:
        with self._lock:
            self.requests[kind] += 1

    def done(self, kind: str, err: Optional[str] = None) -> None:
        with self._lock:
            if err is None:
                self.ok[kind] += 1
            else:
                self.errors[err] += 1

    def batch(self, n: int) -> None:
        with self._lock:
            self.batches += 1
            self.batch_rows += n
            self.batch_hist[n] += 1

    def latency(self, name: str, ms: float) -> None:
        with self._lock:
            self.lat[name].add(ms)

    def snapshot(self) -> dict:
        with self._lock:
            return {
                "uptime_s": time.time() - self.started,
                "requests": dict(self.requests),
                "ok": dict(self.ok),
                "errors": dict(self.errors),
                "batches": self.batches,
                "batch_rows": self.batch_rows,
                "mean_batch": (self.batch_rows / self.batches) if self.batches else 0.0,
                "batch_hist": {str(k): v for k, v in sorted(self.batch_hist.items())},
                "latency_ms": {k: w.summary() for k, w in self.lat.items()},
            }


# --------------------------------------------------------------------------- per-env server


@dataclass
class _Item:
    kind: str                 # info | mask | plan | stats
    query: Any                # zenoh.Query
    t: float                  # perf_counter at arrival
    key: str                  # the queryable's key expression (replies go there)
    json: bool = False        # the selector asked for format=json
    queued: bool = False      # counted in the env's in-flight gauge until answered


@dataclass
class _Ready:
    item: _Item
    state: np.ndarray
    context: DemoContext
    mask_id: str
    request_id: Any
    seed: Optional[int]
    n_candidates: Optional[int]
    candidates: bool = False
    goal: Optional[np.ndarray] = None      # the request's goal (a planner whose info says takes_goal)


def _payload_bytes(query) -> Optional[bytes]:
    p = query.payload
    return None if p is None else p.to_bytes()


class _EnvServer:
    def __init__(self, svc: "PlannerService", planner: BasePlanner):
        if not isinstance(planner, BasePlanner):
            raise TypeError(f"the service serves planner_server.methods.base.BasePlanner objects, "
                            f"got {type(planner).__name__}")
        self.svc = svc
        self.planner = planner
        self.pinfo = planner.info()
        self.spec = self.pinfo.spec
        self.env = self.spec.name
        self.dims = Dims.from_spec(self.spec)
        self.L = int(self.pinfo.codebook_size)
        self.manifest_hash = str(self.pinfo.manifest_hash)
        # SimpleQueue: put and a blocked get are C calls, so a waiting worker wakes sooner than
        # through Queue's Python Condition (docs/deploy.md)
        self.plan_q: "queue.SimpleQueue" = queue.SimpleQueue()
        self.control_q: "queue.SimpleQueue" = queue.SimpleQueue()
        self.cache = MaskCache(svc.mask_cache_size)
        self.stats = EnvStats(svc.stats_window)
        self.lock = threading.Lock()      # one planner call at a time per env (workers share the planner)
        self.threads: list[threading.Thread] = []
        self.queryables: list = []
        self.token = None
        self.in_flight = 0            # plan requests accepted and not yet answered
        self.in_flight_lock = threading.Lock()
        pinfo = self.pinfo.to_dict()
        self.info = info_reply(
            env=self.env, spec=self.spec, codebook_size=self.L, manifest_hash=self.manifest_hash,
            server_version=svc.version, server_id=svc.server_id, planner_info=pinfo, limits=svc.limits,
            batching={"max_batch": svc.max_batch, "max_wait_ms": svc.max_wait_s * 1e3, "workers": svc.workers,
                      "queue_limit": svc.queue_limit, "mask_cache": svc.mask_cache_size},
            device=svc.device, host=host_info(),
        )
        self.obs_dim = self.pinfo.obs_dim
        codec.encode(self.info)                     # fails fast if planner.info() is not encodable

    def load(self) -> dict:
        """What a balancing client reads: queue depth, in-flight, batch limits, device."""
        return {"queue_depth": self.plan_q.qsize(), "in_flight": self.in_flight,
                "max_batch": self.svc.max_batch, "queue_limit": self.svc.queue_limit,
                "workers": self.svc.workers, "device": self.svc.device}

    def info_now(self) -> dict:
        return dict(self.info, load=self.load())

    def track(self, delta: int) -> None:
        with self.in_flight_lock:
            self.in_flight += delta

    # ---------------------------------------------------------------- demos
    def context_for_demo(self, demo: np.ndarray) -> tuple[str, DemoContext, bool]:
        """(mask_id, the planner's context of ``demo``, whether it came from the cache)."""
        mid = mask_id_for(self.env, self.manifest_hash, demo)
        e = self.cache.get(mid)
        if e is not None:
            return mid, e, True
        t0 = time.perf_counter()
        try:
            with self.lock:
                ctx = self.planner.encode_demo(demo)
        except ValueError as ex:
            raise ProtocolError(ErrorCode.BAD_VALUE, f"planner rejected the demo: {ex}") from None
        if not isinstance(ctx, DemoContext):
            raise ProtocolError(ErrorCode.INTERNAL, f"planner's encode_demo returned {type(ctx).__name__}, "
                                                    "not a DemoContext")
        if np.shape(ctx.mask) != (self.L,):
            raise ProtocolError(ErrorCode.INTERNAL, f"planner's context has a mask of shape {np.shape(ctx.mask)}, "
                                                    f"expected ({self.L},)")
        self.cache.put(mid, ctx)
        self.stats.latency("mask_ms", (time.perf_counter() - t0) * 1e3)
        return mid, ctx, False


# --------------------------------------------------------------------------- the service


class PlannerService:
    """Serve planners over a zenoh session. ``start()`` declares everything; ``close()`` undoes it."""

    def __init__(
        self,
        session: zenoh.Session,
        planners: Iterable | Mapping,
        *,
        prefix: str = DEFAULT_PREFIX,
        max_batch: int = 16,
        max_wait_ms: float = 2.0,
        workers: int = 1,
        queue_limit: int = 256,
        mask_cache_size: int = 1024,
        limits: RequestLimits = DEFAULT_REQUEST_LIMITS,
        server_id: Optional[str] = None,
        max_queue_age_s: float = 30.0,
        stats_window: int = 4096,
        version: Optional[str] = None,
        device: str = "cpu",
        metrics=None,
    ):
        """``device`` is reported in info/load (the planners were loaded on it by the caller);
        ``metrics``: a ``planner_server.metrics.ServiceMetrics`` (Prometheus) or None (off)."""
        if isinstance(planners, Mapping):
            planners = list(planners.values())
        planners = list(planners)
        if not planners:
            raise ValueError("no planners to serve")
        self.session = session
        self.keys = Keys(prefix)
        self.max_batch = max(1, int(max_batch))
        self.max_wait_s = max(0.0, float(max_wait_ms)) / 1e3
        self.workers = max(1, int(workers))
        self.queue_limit = max(1, int(queue_limit))
        self.mask_cache_size = int(mask_cache_size)
        self.limits = limits
        self.max_queue_age_s = float(max_queue_age_s)
        self.stats_window = int(stats_window)
        self.version = version or server_version()
        self.device = str(device)
        self.metrics = metrics
        self.server_id = check_replica_id(sanitize_chunk(server_id or str(session.zid())))
        self._reject_q: "queue.SimpleQueue" = queue.SimpleQueue()
        self._closing = False
        self._drain_deadline = float("inf")
        self._started = False
        self._closed = False
        self._reject_thread: Optional[threading.Thread] = None
        self.envs: dict[str, _EnvServer] = {}
        for p in planners:
            es = _EnvServer(self, p)
            if es.env in self.envs:
                raise ValueError(f"two planners for env {es.env!r}")
            self.envs[es.env] = es
        if metrics is not None:
            for es in self.envs.values():
                metrics.add_env(es.env, manifest_hash=es.manifest_hash, server_version=self.version,
                                server_id=self.server_id, device=self.device,
                                queue_depth=es.plan_q.qsize, in_flight=lambda es=es: es.in_flight)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "PlannerService":
        if self._started:
            return self
        self._started = True
        close_at_exit(self)
        self._reject_thread = threading.Thread(target=self._reject_worker, name="mstt-reject", daemon=True)
        self._reject_thread.start()
        for es in self.envs.values():       # before any queryable: the first requests answer at full speed
            t0 = time.perf_counter()
            try:
                es.planner.warmup()
                log.debug("%s: planner warmed up in %.0f ms", es.env, (time.perf_counter() - t0) * 1e3)
            except Exception as e:           # a planner that cannot warm up still serves
                log.warning("%s: warm-up failed (%r); serving anyway", es.env, e)
        for env, es in self.envs.items():
            for i in range(self.workers):
                t = threading.Thread(target=self._plan_worker, args=(es,), name=f"mstt-plan-{env}-{i}", daemon=True)
                t.start()
                es.threads.append(t)
            t = threading.Thread(target=self._control_worker, args=(es,), name=f"mstt-control-{env}", daemon=True)
            t.start()
            es.threads.append(t)
            shared = {"info": self.keys.info(env), "mask": self.keys.mask(env), "plan": self.keys.plan(env),
                      "stats": self.keys.stats(env)}
            for kind in REPLICA_KINDS:
                for key in (shared[kind], self.keys.replica(env, self.server_id, kind)):
                    es.queryables.append(self.session.declare_queryable(key, self._callback(es, kind, key),
                                                                        complete=True))
        # liveliness last: a client that sees the token can query right away
        for env, es in self.envs.items():
            es.token = self.session.liveliness().declare_token(self.keys.alive(env, self.server_id))
        return self

    def close(self, timeout: float = 5.0, drain_s: float = 1.0) -> None:
        """Withdraw the token and queryables, keep answering what is already queued for up to
        ``drain_s`` seconds, answer the rest ``shutting_down``, join the workers."""
        if self._closed:
            return
        self._closed = True
        self._drain_deadline = time.perf_counter() + max(0.0, drain_s)
        for es in self.envs.values():
            if es.token is not None:
                _quiet(es.token.undeclare)
                es.token = None
        for es in self.envs.values():
            for q in es.queryables:
                _quiet(q.undeclare)
            es.queryables.clear()
        self._closing = True
        for es in self.envs.values():
            for _ in range(self.workers):
                es.plan_q.put(_STOP)
            es.control_q.put(_STOP)
        deadline = time.monotonic() + timeout
        for es in self.envs.values():
            for t in es.threads:
                t.join(max(0.0, deadline - time.monotonic()))
        self._reject_q.put(_STOP)
        if self._reject_thread is not None:
            self._reject_thread.join(max(0.1, deadline - time.monotonic()))
        # anything still queued (workers that did not stop in time): finalize it anyway
        for es in self.envs.values():
            self._drain(es.plan_q, es)
            self._drain(es.control_q, es)
        self._drain(self._reject_q, None)

    def __enter__(self) -> "PlannerService":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def stats(self, env: str) -> dict:
        es = self.envs[env]
        snap = es.stats.snapshot()
        snap.update({
            "schema": es.info["schema"],
            "env": env,
            "server_id": self.server_id,
            "manifest_hash": es.manifest_hash,
            "queue_depth": {"plan": es.plan_q.qsize(), "control": es.control_q.qsize()},
            "mask_cache": es.cache.stats(),
            "batching": es.info["batching"],
            "load": es.load(),
            "device": self.device,
        })
        return snap

    # ---------------------------------------------------------------- intake (zenoh callbacks)
    def _callback(self, es: _EnvServer, kind: str, key: str):
        q = es.plan_q if kind == "plan" else es.control_q
        limit = self.queue_limit

        def on_query(query) -> None:
            try:
                item = _Item(kind, query, time.perf_counter(), key, wants_json(query.parameters))
                if self._closing:
                    self._reject_q.put((es, item, ErrorCode.SHUTTING_DOWN, "the server is shutting down"))
                elif q.qsize() >= limit:
                    self._reject_q.put((es, item, ErrorCode.OVERLOADED,
                                        f"{q.qsize()} requests waiting (limit {limit}) on replica "
                                        f"{self.server_id}; retry later or on another replica"))
                else:
                    if kind == "plan":
                        item.queued = True
                        es.track(1)
                    q.put(item)
            except BaseException:       # never let a query leak un-finalized
                _quiet(query.drop)

        return on_query

    # ---------------------------------------------------------------- replies
    def _encode(self, item: _Item, msg: Any) -> bytes:
        return json_bytes(msg) if item.json else codec.encode(msg)

    def _finish(self, es: Optional[_EnvServer], item: _Item, payload: Any = None,
                err: Optional[ProtocolError] = None) -> None:
        """Reply (``payload``: bytes, or a message to encode as the query asked) and finalize."""
        query = item.query
        if es is not None:          # counted first so a client never sees stats lag its own reply
            es.stats.done(item.kind, None if err is None else err.code)
            if item.queued:
                item.queued = False
                es.track(-1)
            if self.metrics is not None:
                self.metrics.request(es.env, item.kind, "ok" if err is None else err.code,
                                     time.perf_counter() - item.t)
        try:
            with query:
                enc = _JSON if item.json else None
                if err is None:
                    data = payload if isinstance(payload, (bytes, bytearray)) else self._encode(item, payload)
                    query.reply(item.key, data, encoding=enc)
                else:
                    query.reply_err(json_bytes(err.to_dict()) if item.json else err.to_bytes(), encoding=enc)
        except Exception as e:          # the querier may be gone; nothing else to do
            log.debug("reply on %s failed: %r", item.key, e)

    def _fail(self, es: _EnvServer, item: _Item, e: BaseException) -> None:
        if isinstance(e, ProtocolError):
            self._finish(es, item, err=e)
        else:
            log.error("internal error on %s: %s", item.key, "".join(traceback.format_exception(e)).strip())
            self._finish(es, item, err=ProtocolError(ErrorCode.INTERNAL, f"{type(e).__name__}: {e}"))

    def _drain(self, q: "queue.SimpleQueue", es: Optional[_EnvServer]) -> None:
        while True:
            try:
                x = q.get_nowait()
            except queue.Empty:
                return
            if x is _STOP:
                continue
            if isinstance(x, tuple):
                x_es, item, code, msg = x
                self._finish(x_es, item, err=ProtocolError(code, msg))
            else:
                self._finish(es, x, err=ProtocolError(ErrorCode.SHUTTING_DOWN, "the server is shutting down"))

    def _reject_worker(self) -> None:
        while True:
            x = self._reject_q.get()
            if x is _STOP:
                return
            es, item, code, msg = x
            es.stats.request(item.kind)
            self._finish(es, item, err=ProtocolError(code, msg))

    # ---------------------------------------------------------------- control: info, stats, mask
    def _control_worker(self, es: _EnvServer) -> None:
        while True:
            item = es.control_q.get()
            if item is _STOP:
                break
            es.stats.request(item.kind)
            try:
                if item.kind == "info":
                    self._finish(es, item, es.info_now())
                elif item.kind == "stats":
                    self._finish(es, item, self.stats(es.env))
                else:
                    req = parse_mask_request(_payload_bytes(item.query), es.dims, self.limits)
                    mid, ctx, cached = es.context_for_demo(req.demo)
                    paths = None
                    if req.paths:               # what the demo admits, to draw (None: the planner has no paths)
                        with es.lock:
                            paths = es.planner.token_paths(ctx)
                    self._finish(es, item, mask_reply(mask_id=mid, mask=ctx.mask, n_windows=ctx.n_windows,
                                                      cached=cached, paths=paths))
            except BaseException as e:
                self._fail(es, item, e)
        self._drain(es.control_q, es)

    # ---------------------------------------------------------------- plan: batching workers
    def _admit(self, es: _EnvServer, item: _Item, batch: list) -> None:
        es.stats.request("plan")
        try:
            if time.perf_counter() > self._drain_deadline:
                raise ProtocolError(ErrorCode.SHUTTING_DOWN, "the server is shutting down; retry on a live server")
            if time.perf_counter() - item.t > self.max_queue_age_s:
                raise ProtocolError(ErrorCode.OVERLOADED, f"request waited over {self.max_queue_age_s:.0f} s in the queue")
            req = parse_plan_request(_payload_bytes(item.query), es.dims, self.limits)
            if req.demo is not None:
                mid, ctx, _ = es.context_for_demo(req.demo)
            else:
                mid, ctx = req.mask_id, es.cache.get(req.mask_id)
                if ctx is None:
                    raise ProtocolError(ErrorCode.UNKNOWN_MASK,
                                        f"mask_id {req.mask_id!r} is not known to server {self.server_id} "
                                        f"(evicted, or the server restarted): send the demo again")
            if req.goal is not None and not es.pinfo.takes_goal:
                raise ProtocolError(ErrorCode.GOAL_NOT_TAKEN, f"the {es.env} planner plans for the world's fixed goal: "
                                                              f"its info says takes_goal false, so a request takes no 'goal'")
            batch.append(_Ready(item, req.state, ctx, mid, req.request_id, req.seed, req.n_candidates,
                                req.candidates, req.goal))
        except BaseException as e:
            self._fail(es, item, e)

    def _plan_worker(self, es: _EnvServer) -> None:
        prev = 1                # rows in the previous batch
        idle_since = 0.0        # when the previous batch was answered
        stop = False
        while not stop:
            item = es.plan_q.get()
            if item is _STOP:
                break
            batch: list[_Ready] = []
            # wait for company only when there is evidence of concurrency: the request came in while
            # we were busy, others are already waiting, or the last batch had several rows
            busy = item.t < idle_since or prev > 1 or not es.plan_q.empty()
            self._admit(es, item, batch)
            wait = self.max_wait_s if busy else 0.0
            # stop waiting once as many rows as last time are in (the clients we know of)
            target = min(self.max_batch, max(prev, 2))
            deadline = time.perf_counter() + wait
            while len(batch) < self.max_batch:
                if len(batch) >= target and es.plan_q.empty():
                    break
                remaining = deadline - time.perf_counter()
                try:
                    nxt = es.plan_q.get(timeout=remaining) if remaining > 0 else es.plan_q.get_nowait()
                except queue.Empty:
                    break
                if nxt is _STOP:
                    stop = True
                    break
                self._admit(es, nxt, batch)
            if batch:
                idle_since = time.perf_counter()
                try:
                    idle_since = self._run_batch(es, batch)
                except BaseException as e:      # _run_batch replies itself; this is the last guard
                    for r in batch:
                        self._fail(es, r.item, e)
                prev = len(batch)
        self._drain(es.plan_q, es)

    def _call_planner(self, es: _EnvServer, rows: list[_Ready], key: tuple) -> list:
        n_candidates, candidates = key
        states = np.stack([r.state for r in rows]).astype(np.float32, copy=False)
        goals = [r.goal for r in rows]
        with es.lock:
            outs = es.planner.plan_batch(states, [r.context for r in rows], seeds=[r.seed for r in rows],
                                         n_candidates=n_candidates, candidates=candidates,
                                         goals=goals if any(g is not None for g in goals) else None)
        outs = list(outs)
        if len(outs) != len(rows):
            raise RuntimeError(f"plan_batch returned {len(outs)} rows for {len(rows)} requests")
        return outs

    def _run_batch(self, es: _EnvServer, batch: list[_Ready]) -> float:
        """Plan and reply; returns when the first replies started going out (requests that arrive
        after that may be answers to our replies, not concurrent load)."""
        first_reply = None
        groups: dict[tuple, list[_Ready]] = defaultdict(list)
        for r in batch:
            groups[(r.n_candidates, r.candidates)].append(r)
        for key, rows in groups.items():
            t0 = time.perf_counter()
            try:
                outs: list = self._call_planner(es, rows, key)
            except Exception as e:
                if len(rows) == 1:
                    self._fail(es, rows[0].item, e)
                    continue
                log.warning("batch of %d failed (%r); retrying row by row", len(rows), e)
                outs = []
                for r in rows:
                    try:
                        outs.append(self._call_planner(es, [r], key)[0])
                    except Exception as e1:
                        outs.append(e1)
            t1 = time.perf_counter()
            if first_reply is None:
                first_reply = t1
            es.stats.batch(len(rows))
            compute_ms = (t1 - t0) * 1e3
            es.stats.latency("plan_compute_ms", compute_ms)
            if self.metrics is not None:
                self.metrics.batch(es.env, len(rows), t1 - t0,
                                   "ok" if not any(isinstance(o, BaseException) for o in outs) else "partial")
            for r, out in zip(rows, outs):
                if isinstance(out, BaseException):
                    self._fail(es, r.item, out)
                    continue
                queue_ms = (t0 - r.item.t) * 1e3
                try:
                    timing = {"queue_ms": queue_ms, "compute_ms": compute_ms, "batch_size": len(rows),
                              "server_ms": (time.perf_counter() - r.item.t) * 1e3}
                    msg = plan_reply(out, mask_id=r.mask_id, request_id=r.request_id, timing=timing, spec=es.spec,
                                     replica=self.server_id, obs_dim=es.obs_dim,
                                     load={"queue_depth": es.plan_q.qsize(), "in_flight": es.in_flight})
                    try:
                        payload = self._encode(r.item, msg)
                    except (codec.CodecError, TypeError) as ce:      # diagnostics are best effort
                        msg["diagnostics"] = {"unencodable": str(ce)}
                        payload = self._encode(r.item, msg)
                except Exception as e:
                    self._fail(es, r.item, RuntimeError(f"unusable planner output: {e}"))
                    continue
                es.stats.latency("plan_queue_ms", queue_ms)
                if self.metrics is not None:
                    self.metrics.queue_wait(es.env, "ok", queue_ms / 1e3)
                es.stats.latency("plan_server_ms", (time.perf_counter() - r.item.t) * 1e3)
                self._finish(es, r.item, payload)
        return first_reply if first_reply is not None else time.perf_counter()


def _quiet(fn) -> None:
    try:
        fn()
    except Exception as e:
        log.debug("ignored during shutdown: %r", e)
