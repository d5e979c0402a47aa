"""``RemotePlanner``: the planner over Zenoh, with the surface the runner needs (no torch).

    rp = RemotePlanner("maze2d", connect="tcp/127.0.0.1:7447")
    rp.wait_for_planner()                       # PlannerUnavailable with a clear message after wait_s
    spec = rp.spec                              # a shared.specs.WorldSpec from the info handshake
    mask_id, feasible = rp.infer_mask(demo)     # demo (T, skill_dim)
    out = rp.plan(state, mask_id=mask_id, seed=7)   # {"observations" (H, state_dim), "actions" (H, action_dim),
                                                    #  "token", "q", "n_feasible", "fallback", "mask_id", "timing", ...}
    rp.publish_demo(demo); rp.publish_traj(episode, {"observations": ..., "actions": ..., "rewards": ...})
    rp.close()                                  # waits (bounded) until live recorders hold what was published

Resilience: a query that times out (or finds no queryable) is retried up to ``retries`` times, each
time after waiting (up to ``wait_s``) for a live planner; ``overloaded`` / ``shutting_down`` replies
are retried with back-off; an ``unknown_mask`` reply (a restarted server has an empty cache) makes
the client send the demo it remembers for that mask id once, inline with the plan request. Seeds
travel with every request, so a retried request gets the same answer.

Publishing: trajectories and the demo go out reliably with congestion control BLOCK, and the client
keeps them (bounded) in a history that answers queries on ``<prefix>/sim/<env>/<run>/**`` — that is
how a recorder that was down catches up on what it missed (see ``sim_client.recorder``).
"""
from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections import OrderedDict
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np
import zenoh

from shared import codec
from shared.codec import Limits as CodecLimits
from shared.protocol import (
    DEFAULT_ENDPOINT,
    DEFAULT_PREFIX,
    RETRYABLE_CODES,
    SCHEMA_VERSION,
    Dims,
    ErrorCode,
    Keys,
    ProtocolError,
    check_chunk,
    check_plan_reply,
    demo_message,
    sanitize_chunk,
    traj_message,
)
from shared.specs import WorldSpec
from shared.zenoh_config import close_at_exit, make_config

log = logging.getLogger("mstt.remote")

ZENOH_TIMEOUT = b"Timeout"
REPLY_LIMITS = CodecLimits(max_bytes=64 << 20, max_elements=16 << 20)


class PlannerUnavailable(RuntimeError):
    """No live planner answered within the wait."""


class PlannerTimeout(TimeoutError):
    """A request got no reply after all retries."""


def default_run_id() -> str:
    return sanitize_chunk(f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")


class RemotePlanner:
    def __init__(
        self,
        env: str = "maze2d",
        connect: Optional[Sequence[str] | str] = None,
        *,
        session: Optional[zenoh.Session] = None,
        config_file: Optional[str] = None,
        mode: Optional[str] = None,
        listen: Optional[Sequence[str] | str] = None,
        prefix: str = DEFAULT_PREFIX,
        timeout_s: float = 10.0,
        retries: int = 3,
        wait_s: float = 30.0,
        run_id: Optional[str] = None,
        history: bool = True,
        history_limit: int = 100_000,
        history_max_bytes: int = 512 << 20,
        flush_timeout_s: float = 10.0,
    ):
        """
        env: the world to plan for (``maze2d``, ``fetch``, ...).
        connect: router/planner endpoint(s); default ``tcp/127.0.0.1:7447`` (the file's with ``config_file``).
        session: use this open zenoh session instead of opening one (it is then not closed here).
        config_file, mode, listen: a zenoh JSON5 config and overrides (default: client mode).
        prefix: key-expression prefix (``mstt``).
        timeout_s: per-query timeout; retries: how many times a timed-out / overloaded query is re-sent.
        wait_s: how long to wait for a router at start and for a live planner (at start and after
            a planner goes away).
        run_id: the ``<run>`` chunk of published keys (default: host-pid-random).
        history, history_limit, history_max_bytes: keep published messages to answer recorders'
            catch-up queries (oldest dropped first beyond the limits).
        flush_timeout_s: how long ``close()`` waits for live recorders to hold everything.
        """
        self.env = check_chunk(env, "env")
        self.keys = Keys(prefix)
        self.prefix = self.keys.prefix
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.wait_s = float(wait_s)
        self.flush_timeout_s = float(flush_timeout_s)
        self.run_id = check_chunk(run_id, "run id") if run_id else default_run_id()
        if connect is None and config_file is None and session is None:
            connect = DEFAULT_ENDPOINT              # with a config file, its endpoints are used
        self.connect = [connect] if isinstance(connect, str) else list(connect or [])
        self._owns_session = session is None
        if session is None:
            cfg = make_config(mode if (mode or config_file) else "client",
                              connect=self.connect or None,
                              listen=listen, config_file=config_file, connect_timeout_s=self.wait_s)
            try:
                session = zenoh.open(cfg)
            except Exception as e:
                raise PlannerUnavailable(
                    f"no zenoh router or planner reachable at {self.connect or config_file} after "
                    f"{self.wait_s:.0f} s ({e}); start `planner-server` (it listens on {DEFAULT_ENDPOINT} "
                    f"by default) or point --connect at your router") from None
        self.session = session
        self._closed = False
        close_at_exit(self)
        self.counters = {"requests": 0, "retries": 0, "timeouts": 0, "no_route": 0, "resent_demo": 0,
                         "errors": 0, "published": 0}
        self._info: Optional[dict] = None
        self._demos: "OrderedDict[str, np.ndarray]" = OrderedDict()   # mask_id -> demo (for re-sends)
        self._alias: dict[str, str] = {}                                # old mask_id -> new (artifacts changed)
        self._req_n = 0
        self._lock = threading.Lock()

        # liveliness of planners for this env
        self._live: set[str] = set()
        self._live_cv = threading.Condition()
        self._live_sub = self.session.liveliness().declare_subscriber(
            self.keys.alive(self.env), self._on_alive, history=True)

        # history of what this run published (answers recorders' catch-up queries)
        self._history_enabled = history
        self._history_limit = int(history_limit)
        self._history_max_bytes = int(history_max_bytes)
        self._history_bytes = 0
        self._history: "OrderedDict[str, tuple[str, bytes, str]]" = OrderedDict()  # key -> (episode, bytes, sha)
        self._dropped = 0
        self._seq = 0
        self._hist_lock = threading.Lock()
        self._hist_q: list = []
        self._hist_cv = threading.Condition()
        self._hist_thread = None
        self._hist_queryable = None
        if history:
            self._hist_thread = threading.Thread(target=self._history_worker, name="mstt-history", daemon=True)
            self._hist_thread.start()
            self._hist_queryable = self.session.declare_queryable(
                self.keys.sim_run_all(self.env, self.run_id), self._on_history_query)

    # ------------------------------------------------------------------ liveliness
    def _on_alive(self, sample) -> None:
        key = str(sample.key_expr)
        with self._live_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(key)
            else:
                self._live.discard(key)
            self._live_cv.notify_all()

    def _poll_alive(self) -> set:
        found = set()
        try:
            for r in self.session.liveliness().get(self.keys.alive(self.env), timeout=1.0):
                if r.ok is not None:
                    found.add(str(r.ok.key_expr))
        except Exception as e:
            log.debug("liveliness get failed: %r", e)
        return found

    def live_planners(self) -> list[str]:
        """Server ids of the planners currently alive for this env."""
        with self._live_cv:
            keys = set(self._live)
        if not keys:
            keys = self._poll_alive()
        return sorted(k.rsplit("/", 1)[-1] for k in keys)

    def wait_for_planner(self, timeout: Optional[float] = None) -> str:
        """Block until a planner for this env is alive; returns its server id."""
        timeout = self.wait_s if timeout is None else float(timeout)
        deadline = time.monotonic() + timeout
        next_poll = 0.0
        while True:
            with self._live_cv:
                if self._live:
                    return sorted(self._live)[0].rsplit("/", 1)[-1]
            now = time.monotonic()
            if now >= next_poll:                      # the subscriber may lag a reconnect: ask too
                found = self._poll_alive()
                if found:
                    with self._live_cv:
                        self._live |= found
                    continue
                next_poll = time.monotonic() + 0.25
            if now >= deadline:
                raise PlannerUnavailable(
                    f"no live planner for env {self.env!r} (no liveliness token on "
                    f"'{self.keys.alive(self.env)}') after {timeout:.1f} s via {self.connect or 'the zenoh config'}; "
                    f"start one with `planner-server` (serving env {self.env!r}) or check --connect / --prefix")
            with self._live_cv:
                self._live_cv.wait(min(0.1, max(0.0, deadline - time.monotonic())))

    # ------------------------------------------------------------------ requests
    def _get_once(self, key: str, payload: Optional[bytes], timeout: float) -> tuple[str, Optional[bytes], float]:
        """('ok'|'err'|'none'|'timeout', bytes, seconds) for one query."""
        t0 = time.perf_counter()
        kw = {"consolidation": zenoh.ConsolidationMode.NONE, "timeout": timeout}
        if payload is not None:
            kw["payload"] = payload
        replies = self.session.get(key, **kw)
        for r in replies:
            dt = time.perf_counter() - t0
            if r.ok is not None:
                return "ok", r.ok.payload.to_bytes(), dt
            data = r.err.payload.to_bytes()
            if data == ZENOH_TIMEOUT:            # zenoh's own error reply when the query times out
                return "timeout", None, dt
            return "err", data, dt
        dt = time.perf_counter() - t0
        return ("timeout" if dt >= 0.9 * timeout else "none"), None, dt

    def _request(self, key: str, payload: Optional[bytes], *, timeout: Optional[float] = None) -> tuple[bytes, float]:
        """Send with retries; returns (reply bytes, seconds of the successful try) or raises.

        A timeout or an ``overloaded``/``shutting_down`` reply uses up one of ``retries``; finding
        no queryable at all (the planner is gone, e.g. restarting) does not, but waits for a live
        planner for at most ``wait_s`` in total.
        """
        timeout = self.timeout_s if timeout is None else timeout
        attempt = 0
        backoff = 0.05
        no_route_deadline = None
        self.counters["requests"] += 1
        while True:
            status, data, dt = self._get_once(key, payload, timeout)
            if status == "ok":
                return data, dt
            if status == "none":
                self.counters["no_route"] += 1
                now = time.monotonic()
                if no_route_deadline is None:
                    no_route_deadline = now + self.wait_s
                if now >= no_route_deadline:
                    raise PlannerUnavailable(f"nobody answers {key} (no live planner for {self.wait_s:.1f} s); "
                                             f"start `planner-server` or check --connect / --prefix")
                self._forget_live()          # the token we saw may be stale: ask the router again
                self.wait_for_planner(max(0.1, no_route_deadline - now))
                time.sleep(min(backoff, 0.2))
                backoff = min(1.0, backoff * 2)
                continue
            if status == "err":
                err = ProtocolError.from_bytes(data)
                if err.code not in RETRYABLE_CODES:
                    self.counters["errors"] += 1
                    raise err
                reason = err.code
            else:
                reason = status
                self.counters["timeouts"] += 1
            attempt += 1
            if attempt > self.retries:
                if status == "err":
                    raise ProtocolError.from_bytes(data)
                raise PlannerTimeout(f"no reply on {key} after {attempt} tries (timeout {timeout:.1f} s each)")
            self.counters["retries"] += 1
            log.info("retrying %s (%s), try %d of %d", key, reason, attempt + 1, self.retries + 1)
            if reason == ErrorCode.SHUTTING_DOWN.value:
                self._forget_live()
            if reason in ("timeout", ErrorCode.SHUTTING_DOWN.value):
                self.wait_for_planner()
            time.sleep(backoff)
            backoff = min(1.0, backoff * 2)

    def _forget_live(self) -> None:
        with self._live_cv:
            self._live.clear()

    # ------------------------------------------------------------------ the planner surface
    def info(self, refresh: bool = False) -> dict:
        """The info handshake (schema, env, H, dims, skill slice, codebook size, manifest hash, ...)."""
        if self._info is None or refresh:
            self.wait_for_planner()
            data, _ = self._request(self.keys.info(self.env), None)
            info = codec.decode(data, limits=REPLY_LIMITS)
            if info.get("schema") != SCHEMA_VERSION:
                raise ProtocolError(ErrorCode.SCHEMA_MISMATCH,
                                    f"planner speaks schema {info.get('schema')}, this client {SCHEMA_VERSION}")
            if info.get("env") != self.env:
                raise ProtocolError(ErrorCode.BAD_VALUE, f"info reply is for env {info.get('env')!r}")
            if self._info is not None and info["manifest_hash"] != self._info["manifest_hash"]:
                log.warning("planner artifacts changed: manifest %s -> %s", self._info["manifest_hash"][:12],
                            info["manifest_hash"][:12])
            self._info = info
        return self._info

    @property
    def spec(self) -> WorldSpec:
        return WorldSpec.from_dict(self.info()["spec"])

    @property
    def codebook_size(self) -> int:
        return int(self.info()["codebook_size"])

    @property
    def manifest_hash(self) -> str:
        return str(self.info()["manifest_hash"])

    def stats(self) -> dict:
        self.wait_for_planner()
        data, _ = self._request(self.keys.stats(self.env), None)
        return codec.decode(data, limits=REPLY_LIMITS)

    def _remember(self, mask_id: str, demo: np.ndarray) -> None:
        self._demos[mask_id] = demo
        self._demos.move_to_end(mask_id)
        while len(self._demos) > 64:
            self._demos.popitem(last=False)

    def infer_mask(self, demo) -> tuple[str, list[int]]:
        """Send a demo (T, skill_dim); returns (mask_id, feasible token ids)."""
        demo = np.ascontiguousarray(demo)
        if demo.dtype.kind != "f" and demo.dtype != np.uint8:     # uint8: image frames travel as pixels
            demo = demo.astype(np.float64)
        self.wait_for_planner()
        data, _ = self._request(self.keys.mask(self.env), codec.encode({"demo": demo}))
        rep = codec.decode(data, limits=REPLY_LIMITS)
        self._remember(rep["mask_id"], demo)
        return rep["mask_id"], list(rep["feasible_tokens"])

    def plan(self, state, mask_id: Optional[str] = None, demo=None, seed: Optional[int] = None,
             n_candidates: Optional[int] = None, request_id: Any = None) -> dict:
        """One option for ``state`` under the mask of ``mask_id`` (or of ``demo``, sent inline)."""
        if (mask_id is None) == (demo is None):
            raise ValueError("pass exactly one of mask_id= or demo=")
        state = np.ascontiguousarray(state, dtype=np.float32).reshape(-1)
        with self._lock:
            self._req_n += 1
            rid = request_id if request_id is not None else f"{self.run_id}:{self._req_n}"
        body: dict[str, Any] = {"state": state, "request_id": rid}
        if seed is not None:
            body["seed"] = int(seed)
        if n_candidates is not None:
            body["n_candidates"] = int(n_candidates)
        if demo is not None:
            demo = np.ascontiguousarray(demo)
            if demo.dtype.kind != "f":
                demo = demo.astype(np.float64)
        else:
            mask_id = self._alias.get(mask_id, mask_id)
        self.wait_for_planner()
        resent = False
        t0 = time.perf_counter()
        while True:
            msg = dict(body)
            if demo is not None:
                msg["demo"] = demo
            else:
                msg["mask_id"] = mask_id
            try:
                data, dt = self._request(self.keys.plan(self.env), codec.encode(msg))
            except ProtocolError as e:
                if e.code == ErrorCode.UNKNOWN_MASK.value and demo is None and not resent and mask_id in self._demos:
                    log.info("planner does not know mask %s (restarted?): sending the demo again", mask_id[:12])
                    self.counters["resent_demo"] += 1
                    demo, resent = self._demos[mask_id], True
                    old_mask_id = mask_id
                    continue
                raise
            break
        rep = codec.decode(data, limits=REPLY_LIMITS)
        info = self._info
        obs_dim = (info.get("option_obs_dim") or info["state_dim"]) if info else None   # latents of an image world
        check_plan_reply(rep, Dims(obs_dim, info["skill_dim"], info["horizon"]) if info else None,
                         info["action_dim"] if info else None)
        if demo is not None:
            self._remember(rep["mask_id"], demo)
            if resent and rep["mask_id"] != old_mask_id:
                self._alias[old_mask_id] = rep["mask_id"]
        rep.setdefault("timing", {})
        rep["timing"]["client_ms"] = (time.perf_counter() - t0) * 1e3
        rep["timing"]["rtt_ms"] = dt * 1e3
        return rep

    # ------------------------------------------------------------------ publishing
    def _publish(self, key: str, episode: str, msg: dict) -> str:
        data = codec.encode(msg)
        if self._history_enabled:
            with self._hist_lock:
                old = self._history.pop(key, None)
                if old is not None:
                    self._history_bytes -= len(old[1])
                self._history[key] = (episode, data, msg["sha256"])
                self._history_bytes += len(data)
                while len(self._history) > 1 and (len(self._history) > self._history_limit
                                                  or self._history_bytes > self._history_max_bytes):
                    _, (_, gone, _) = self._history.popitem(last=False)
                    self._history_bytes -= len(gone)
                    self._dropped += 1
        self.session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
        self.counters["published"] += 1
        return msg["sha256"]

    def publish_demo(self, demo, meta: Optional[Mapping] = None) -> str:
        """Publish the run's demo on ``<prefix>/sim/<env>/<run>/demo``; returns its sha256."""
        msg = demo_message(env=self.env, run=self.run_id, demo=np.asarray(demo), meta=meta)
        return self._publish(self.keys.sim_demo(self.env, self.run_id), "demo", msg)

    def publish_traj(self, episode, arrays: Mapping[str, Any], meta: Optional[Mapping] = None) -> str:
        """Publish one executed trajectory (dict of arrays) on ``.../traj/<episode>``; returns its sha256."""
        ep = check_chunk(episode, "episode")
        with self._lock:
            self._seq += 1
            seq = self._seq
        msg = traj_message(env=self.env, run=self.run_id, episode=ep, arrays=arrays, meta=meta, seq=seq)
        return self._publish(self.keys.sim_traj(self.env, self.run_id, ep), ep, msg)

    def published(self) -> dict:
        """{"demo": sha|None, "episodes": {episode: sha}, "count", "dropped"} of this run."""
        with self._hist_lock:
            eps = {ep: sha for (ep, _, sha) in self._history.values() if ep != "demo"}
            demo = next((sha for (ep, _, sha) in self._history.values() if ep == "demo"), None)
            return {"env": self.env, "run": self.run_id, "demo": demo, "episodes": eps,
                    "count": len(eps), "dropped": self._dropped}

    def _on_history_query(self, query) -> None:     # zenoh callback: enqueue only
        with self._hist_cv:
            self._hist_q.append(query)
            self._hist_cv.notify()

    def _history_worker(self) -> None:
        while True:
            with self._hist_cv:
                while not self._hist_q:
                    self._hist_cv.wait()
                query = self._hist_q.pop(0)
            if query is None:
                with self._hist_cv:
                    rest, self._hist_q = self._hist_q, []
                for q in rest:
                    if q is not None:
                        try:
                            q.drop()
                        except Exception:
                            pass
                return
            try:
                with query:
                    qk = query.key_expr
                    mk = self.keys.sim_manifest(self.env, self.run_id)
                    if qk.intersects(zenoh.KeyExpr(mk)):
                        query.reply(mk, codec.encode(self.published()))
                    with self._hist_lock:
                        items = [(k, data) for k, (_, data, _) in self._history.items()]
                    for k, data in items:
                        if qk.intersects(zenoh.KeyExpr(k)):
                            query.reply(k, data)
            except Exception as e:
                log.debug("history query failed: %r", e)

    def flush(self, timeout: Optional[float] = None) -> bool:
        """Wait until every live recorder reports holding all of this run's publications."""
        timeout = self.flush_timeout_s if timeout is None else timeout
        want = self.published()
        if not want["episodes"] and want["demo"] is None:
            return True
        deadline = time.monotonic() + timeout
        while True:
            recorders = []
            try:
                for r in self.session.liveliness().get(self.keys.recorder_alive("*"), timeout=1.0):
                    if r.ok is not None:
                        recorders.append(str(r.ok.key_expr).rsplit("/", 1)[-1])
            except Exception:
                pass
            if not recorders:
                return True
            done = True
            for rid in recorders:
                try:
                    status, data, _ = self._get_once(self.keys.recorder_written(rid),
                                                     codec.encode({"env": self.env, "run": self.run_id}), 2.0)
                    have = codec.decode(data) if status == "ok" else {}
                except Exception:
                    have = {}
                eps = have.get("episodes", {}) if isinstance(have, dict) else {}
                if any(eps.get(ep) != sha for ep, sha in want["episodes"].items()) or \
                        (want["demo"] is not None and have.get("demo") != want["demo"]):
                    done = False
            if done:
                return True
            if time.monotonic() >= deadline:
                log.warning("recorder(s) %s do not hold all of run %s after %.1f s", recorders, self.run_id, timeout)
                return False
            time.sleep(0.1)

    # ------------------------------------------------------------------ lifecycle
    def close(self, flush: bool = True) -> None:
        if self._closed:
            return
        if flush and self._history_enabled:
            try:
                self.flush()
            except Exception as e:
                log.warning("flush failed: %r", e)
        self._closed = True
        for obj in (self._hist_queryable, self._live_sub):
            if obj is not None:
                try:
                    obj.undeclare()
                except Exception:
                    pass
        if self._hist_thread is not None:
            with self._hist_cv:
                self._hist_q.append(None)
                self._hist_cv.notify()
            self._hist_thread.join(2.0)
        if self._owns_session:
            try:
                self.session.close()
            except Exception:
                pass

    def __enter__(self) -> "RemotePlanner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
