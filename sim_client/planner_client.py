"""``PlannerClient``: the planner over Zenoh — plan RPC across replicas, liveliness, retries (no torch).

    pc = PlannerClient("maze2d", connect="tcp/127.0.0.1:7447")
    pc.wait_for_planner()                       # PlannerUnavailable with a clear message after wait_s
    spec = pc.spec                              # a shared.specs.WorldSpec from the info handshake
    mask_id, feasible = pc.infer_mask(demo)     # demo (T, skill_dim)
    out = pc.plan(state, mask_id=mask_id, seed=7)   # {"observations" (H, state_dim), "actions", "token", ...}
    pc.close()

Replicas. Every ``planner-server`` declares a liveliness token ``<prefix>/planner/<env>/alive/<id>``
and its own queryables ``<prefix>/planner/<env>/<id>/{info,mask,plan,stats}``. The client keeps the
set of live replicas from a liveliness subscriber (with history), asks each new one for its info
(load and ``manifest_hash``) and sends every request to one replica's own key, chosen by
power-of-two-choices: two replicas at random, the one with less load (this client's requests in
flight there plus the queue depth and in-flight count the replica reported in its last reply).

Manifest pinning. A run plans with one set of artifacts: the client pins the manifest hash of the
first replica it hears from (or ``manifest_hash=``, e.g. a parent process's) and logs it; replicas
serving another manifest are left out (logged once each), and if only those are live the client
raises ``ManifestMismatch`` after ``wait_s`` instead of mixing artifacts silently.

Failover. A timeout, an ``overloaded`` or ``shutting_down`` reply, a query that ends with zero
replies (the replica died mid-query), or the replica's token vanishing while the query is out
(the query is cancelled then) sends the same request to another replica. Planning from a state
is idempotent (the seed travels with the request), so a retried request gets the same answer.
Mask ids are content hashes scoped to the manifest, so they are the same on every replica; where
a replica has not seen a mask yet (or answers ``unknown_mask`` after a restart) the client sends
the demo it remembers for that mask inline with the plan request. Timeouts and overload replies use
up ``retries``; a vanished replica does not, but the client waits at most ``wait_s`` for a live one.
"""
from __future__ import annotations

import logging
import queue
import random
import threading
import time
from collections import OrderedDict
from typing import Any, Callable, Optional, Sequence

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
)
from shared.specs import WorldSpec
from shared.zenoh_config import close_at_exit, make_config

log = logging.getLogger("mstt.planner_client")

ZENOH_TIMEOUT = b"Timeout"
REPLY_LIMITS = CodecLimits(max_bytes=64 << 20, max_elements=16 << 20)
LOAD_TTL_S = 1.0            # a replica's reported load older than this is not trusted
SUSPECT_S = 1.0             # how long a replica that answered with nothing is left out
INFO_RETRY_S = 0.5          # how soon to ask a replica for its info again after a failed ask


class PlannerUnavailable(RuntimeError):
    """No live planner answered within the wait."""


class ManifestMismatch(PlannerUnavailable):
    """Live planners exist, but none serves the manifest this run is pinned to."""


class PlannerTimeout(TimeoutError):
    """A request got no reply after all retries."""


class _Replica:
    __slots__ = ("rid", "info", "manifest_hash", "in_flight", "load", "load_t", "known_masks", "next_info",
                 "calls", "warned", "suspect_until")

    def __init__(self, rid: str):
        self.rid = rid
        self.info: Optional[dict] = None
        self.manifest_hash: Optional[str] = None
        self.in_flight = 0              # this client's requests out there now
        self.load = 0.0                 # queue depth + in-flight, as the replica last reported it
        self.load_t = 0.0
        self.known_masks: set = set()
        self.next_info = 0.0
        self.calls: set = set()         # cancellation tokens of queries out there now
        self.warned = False
        self.suspect_until = 0.0        # left out until then (it answered with nothing, or is stopping)

    def score(self, now: float) -> float:
        return self.in_flight + (self.load if now - self.load_t < LOAD_TTL_S else 0.0)


class PlannerClient:
    def __init__(
        self,
        env: str,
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
        manifest_hash: Optional[str] = None,
        rng: Optional[random.Random] = None,
        scouting: Optional[bool] = None,
    ):
        """
        env: the world to plan for; connect: router/planner endpoint(s) (default tcp/127.0.0.1:7447).
        session: use this open zenoh session (it is then not closed here).
        timeout_s: per-query timeout; retries: how many timed-out / overloaded tries may be re-sent.
        wait_s: how long to wait for a router at start and for a live planner (at start and after
            the replicas went away).
        manifest_hash: pin the run to these artifacts (default: the first replica's, logged).
        config_file / mode / listen / scouting: the zenoh settings of ``shared.zenoh_config.make_config``
            (the flags of ``add_zenoh_arguments``), when no ``session`` is given.
        """
        self.env = check_chunk(env, "env")
        self.keys = Keys(prefix)
        self.prefix = self.keys.prefix
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.wait_s = float(wait_s)
        self.pinned: Optional[str] = manifest_hash
        self._pin_given = manifest_hash is not None
        if connect is None and config_file is None and session is None:
            connect = DEFAULT_ENDPOINT
        self.connect = [connect] if isinstance(connect, str) else list(connect or [])
        self._owns_session = session is None
        if session is None:
            session = open_client_session(self.connect, config_file=config_file, mode=mode, listen=listen,
                                          wait_s=self.wait_s, scouting=scouting)
        self.session = session
        self._closed = False
        self._rng = rng or random.Random()
        self.counters = {"requests": 0, "retries": 0, "timeouts": 0, "no_route": 0, "resent_demo": 0,
                         "errors": 0, "failovers": 0, "vanished": 0, "overloaded": 0}
        self.by_replica: dict[str, int] = {}                          # plans answered, per replica
        self._demos: "OrderedDict[str, np.ndarray]" = OrderedDict()   # mask_id -> demo (for re-sends)
        self._req_n = 0
        self._lock = threading.RLock()
        self._cv = threading.Condition(self._lock)
        self._replicas: dict[str, _Replica] = {}                      # live ones
        self._cancel_q: "queue.Queue" = queue.Queue()
        self._watch = threading.Thread(target=self._watcher, name="mstt-planner-watch", daemon=True)
        self._watch.start()
        self._live_sub = self.session.liveliness().declare_subscriber(
            self.keys.alive(self.env), self._on_alive, history=True)
        close_at_exit(self)

    # ------------------------------------------------------------------ liveliness
    def _on_alive(self, sample) -> None:        # zenoh callback: bookkeeping only
        rid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._replicas.setdefault(rid, _Replica(rid))
            else:
                rep = self._replicas.pop(rid, None)
                if rep is not None and rep.calls:
                    self._cancel_q.put(list(rep.calls))      # cancelled off the callback thread
            self._cv.notify_all()

    def _watcher(self) -> None:
        while True:
            toks = self._cancel_q.get()
            if toks is None:
                return
            for t in toks:
                try:
                    t.cancel()
                except Exception as e:
                    log.debug("cancel failed: %r", e)

    def _poll_alive(self) -> None:
        """Ask the router for the tokens (the subscriber may lag a reconnect)."""
        found = []
        try:
            for r in self.session.liveliness().get(self.keys.alive(self.env), timeout=1.0):
                if r.ok is not None:
                    found.append(str(r.ok.key_expr).rsplit("/", 1)[-1])
        except Exception as e:
            log.debug("liveliness get failed: %r", e)
        with self._cv:
            for rid in found:
                self._replicas.setdefault(rid, _Replica(rid))

    def live_planners(self) -> list[str]:
        """Ids of the replicas currently alive for this env (whatever artifacts they serve)."""
        with self._lock:
            ids = sorted(self._replicas)
        if not ids:
            self._poll_alive()
            with self._lock:
                ids = sorted(self._replicas)
        return ids

    def _fetch_info(self, rep: _Replica) -> None:
        status, data, _ = self._get_once(rep, "info", None, min(self.timeout_s, 5.0))
        if status != "ok":
            rep.next_info = time.monotonic() + INFO_RETRY_S
            return
        try:
            info = codec.decode(data, limits=REPLY_LIMITS)
            if not isinstance(info, dict) or info.get("schema") != SCHEMA_VERSION or info.get("env") != self.env:
                raise ValueError(f"schema {info.get('schema') if isinstance(info, dict) else '?'} "
                                 f"(this client speaks {SCHEMA_VERSION}), env "
                                 f"{info.get('env') if isinstance(info, dict) else '?'!r}")
        except Exception as e:                   # never used; said once
            rep.next_info = float("inf")
            log.warning("replica %s is not usable for env %s: its info says %s", rep.rid, self.env, e)
            return
        with self._lock:
            rep.info = info
            rep.manifest_hash = str(info["manifest_hash"])
            self._note_load(rep, info.get("load"))
            if self.pinned is None:
                self.pinned = rep.manifest_hash
                log.info("run pinned to manifest %s (first replica heard: %s)", self.pinned[:16], rep.rid)
            if rep.manifest_hash != self.pinned and not rep.warned:
                rep.warned = True
                log.warning("replica %s serves manifest %s, this run is pinned to %s: not used",
                            rep.rid, rep.manifest_hash[:16], self.pinned[:16])

    def _note_load(self, rep: _Replica, load: Any) -> None:
        if isinstance(load, dict):
            try:
                rep.load = float(load.get("queue_depth", 0)) + float(load.get("in_flight", 0))
                rep.load_t = time.monotonic()
            except (TypeError, ValueError):
                pass

    def _usable(self) -> list[_Replica]:
        """Live replicas serving the pinned manifest (asks new ones for their info first)."""
        with self._lock:
            reps = list(self._replicas.values())
        now = time.monotonic()
        for rep in reps:
            if rep.info is None and now >= rep.next_info:
                self._fetch_info(rep)
        with self._lock:
            return [r for r in reps if r.rid in self._replicas and r.info is not None
                    and r.manifest_hash == self.pinned and now >= r.suspect_until]

    def wait_for_planner(self, timeout: Optional[float] = None) -> str:
        """Block until a replica serving the pinned manifest is alive; returns its id."""
        timeout = self.wait_s if timeout is None else float(timeout)
        deadline = time.monotonic() + timeout
        next_poll = 0.0
        while True:
            usable = self._usable()
            if usable:
                return sorted(r.rid for r in usable)[0]
            now = time.monotonic()
            if now >= next_poll:
                self._poll_alive()
                next_poll = time.monotonic() + 0.25
                if self._usable():
                    continue
            if now >= deadline:
                with self._lock:
                    other = {r.rid: r.manifest_hash for r in self._replicas.values() if r.info is not None}
                if other:
                    raise ManifestMismatch(
                        f"live planner(s) for env {self.env!r} serve other artifacts than this run: "
                        + ", ".join(f"{k} (manifest {v[:16]})" for k, v in sorted(other.items()))
                        + f"; this run is pinned to manifest {str(self.pinned)[:16]}"
                        + (" (given)" if self._pin_given else " (the first replica's)"))
                raise PlannerUnavailable(
                    f"no live planner for env {self.env!r} (no liveliness token on "
                    f"'{self.keys.alive(self.env)}') after {timeout:.1f} s via {self.connect or 'the zenoh config'}; "
                    f"start one with `planner-server` (serving env {self.env!r}) or check --connect / --prefix")
            with self._cv:
                self._cv.wait(min(0.1, max(0.0, deadline - time.monotonic())))

    # ------------------------------------------------------------------ one query
    def _get_once(self, rep: _Replica, kind: str, payload: Optional[bytes],
                  timeout: float) -> tuple[str, Optional[bytes], float]:
        """('ok'|'err'|'none'|'timeout'|'vanished', bytes, seconds) for one query to one replica."""
        key = self.keys.replica(self.env, rep.rid, kind)
        tok = zenoh.CancellationToken()
        with self._lock:
            gone = rep.rid not in self._replicas
            rep.calls.add(tok)
            rep.in_flight += 1
        t0 = time.perf_counter()
        try:
            if gone:
                return "vanished", None, 0.0
            kw = {"consolidation": zenoh.ConsolidationMode.NONE, "timeout": timeout, "cancellation_token": tok}
            if payload is not None:
                kw["payload"] = payload
            for r in self.session.get(key, **kw):
                dt = time.perf_counter() - t0
                if r.ok is not None:
                    return "ok", r.ok.payload.to_bytes(), dt
                data = r.err.payload.to_bytes()
                if data == ZENOH_TIMEOUT:            # zenoh's own error reply when the query times out
                    return "timeout", None, dt
                return "err", data, dt
            dt = time.perf_counter() - t0
            with self._lock:
                gone = rep.rid not in self._replicas
            if tok.is_cancelled or gone:
                return "vanished", None, dt
            return ("timeout" if dt >= 0.9 * timeout else "none"), None, dt
        finally:
            with self._lock:
                rep.calls.discard(tok)
                rep.in_flight -= 1

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def _pick(self, avoid: set) -> _Replica:
        usable = self._usable()
        if not usable:
            self.wait_for_planner()
            usable = self._usable()
        fresh = [r for r in usable if r.rid not in avoid] or usable
        if not fresh:
            raise PlannerUnavailable(f"no live planner for env {self.env!r}")
        if len(fresh) == 1:
            return fresh[0]
        a, b = self._rng.sample(fresh, 2)
        now = time.monotonic()
        with self._lock:
            sa, sb = a.score(now), b.score(now)
        return a if sa <= sb else b

    def _request(self, kind: str, make_payload: Callable[[_Replica], Optional[bytes]], *,
                 timeout: Optional[float] = None,
                 on_error: Optional[Callable[[_Replica, ProtocolError], bool]] = None) -> tuple[_Replica, bytes, float]:
        """Send to a replica, failing over as the module docstring says; returns (replica, reply, seconds).

        ``on_error(replica, error)`` may return True to have the request sent again at once (after it
        changed what ``make_payload`` builds, e.g. to send the demo inline)."""
        timeout = self.timeout_s if timeout is None else timeout
        attempt = 0
        backoff = 0.05
        no_route_deadline = None
        avoid: set = set()
        self._count("requests")
        while True:
            rep = self._pick(avoid)
            status, data, dt = self._get_once(rep, kind, make_payload(rep), timeout)
            if status == "ok":
                if kind == "plan":
                    with self._lock:
                        self.by_replica[rep.rid] = self.by_replica.get(rep.rid, 0) + 1
                return rep, data, dt
            others = len([r for r in self._usable() if r.rid != rep.rid]) > 0
            if status in ("none", "vanished"):
                # the replica is gone (or going): another one right away, else wait for one
                self._count("vanished" if status == "vanished" else "no_route")
                now = time.monotonic()
                if no_route_deadline is None:
                    no_route_deadline = now + self.wait_s
                if now >= no_route_deadline:
                    raise PlannerUnavailable(f"nobody answers {kind} for env {self.env!r} (no live planner for "
                                             f"{self.wait_s:.1f} s); start `planner-server` or check --connect / --prefix")
                with self._lock:                 # its token may lag its death: leave it out a while
                    rep.suspect_until = time.monotonic() + SUSPECT_S
                avoid.add(rep.rid)
                if others:
                    self._count("failovers")
                    log.warning("replica %s gone mid-%s: failing over", rep.rid, kind)
                    continue
                self.wait_for_planner(max(0.1, no_route_deadline - now))
                time.sleep(min(backoff, 0.2))
                backoff = min(1.0, backoff * 2)
                continue
            if status == "err":
                err = ProtocolError.from_bytes(data)
                if on_error is not None and on_error(rep, err):
                    continue
                if err.code not in RETRYABLE_CODES:
                    self._count("errors")
                    raise err
                reason = err.code
                if reason == ErrorCode.OVERLOADED.value:
                    self._count("overloaded")
                    with self._lock:                     # it told us: treat it as loaded for a while
                        rep.load, rep.load_t = max(rep.load, 1e6), time.monotonic()
            else:
                reason = status
                self._count("timeouts")
            attempt += 1
            if attempt > self.retries:
                if status == "err":
                    raise ProtocolError.from_bytes(data)
                raise PlannerTimeout(f"no reply to {kind} for env {self.env!r} after {attempt} tries "
                                     f"(timeout {timeout:.1f} s each)")
            self._count("retries")
            avoid.add(rep.rid)
            if reason == ErrorCode.SHUTTING_DOWN.value:
                with self._lock:
                    rep.suspect_until = time.monotonic() + SUSPECT_S
            if others:
                self._count("failovers")
                log.info("%s on replica %s (%s): trying another, try %d of %d", kind, rep.rid, reason,
                         attempt + 1, self.retries + 1)
                continue
            log.info("retrying %s on %s (%s), try %d of %d", kind, rep.rid, reason, attempt + 1, self.retries + 1)
            if reason in ("timeout", ErrorCode.SHUTTING_DOWN.value):
                self.wait_for_planner()
            time.sleep(backoff)
            backoff = min(1.0, backoff * 2)

    # ------------------------------------------------------------------ the planner surface
    def _pinned_info(self) -> dict:
        self.wait_for_planner()
        for rep in sorted(self._usable(), key=lambda r: r.rid):
            return rep.info
        raise PlannerUnavailable(f"no live planner for env {self.env!r}")

    def info(self, refresh: bool = False) -> dict:
        """The info handshake of a replica serving the pinned manifest (dims, spec, load, ...)."""
        if refresh:
            with self._lock:
                for rep in self._replicas.values():
                    rep.info, rep.next_info = None, 0.0
        return self._pinned_info()

    def replicas(self) -> dict:
        """{replica id: {"manifest_hash", "usable", "load", "in_flight"}} of the live replicas."""
        self._usable()
        now = time.monotonic()
        with self._lock:
            return {r.rid: {"manifest_hash": r.manifest_hash, "usable": r.manifest_hash == self.pinned,
                            "load": r.score(now), "in_flight": r.in_flight} for r in self._replicas.values()}

    @property
    def spec(self) -> WorldSpec:
        return WorldSpec.from_dict(self.info()["spec"])

    @property
    def codebook_size(self) -> int:
        return int(self.info()["codebook_size"])

    @property
    def manifest_hash(self) -> str:
        return str(self.info()["manifest_hash"])

    def stats(self, replica: Optional[str] = None) -> dict:
        """One replica's stats (default: the pinned info's replica)."""
        rid = replica or self._pinned_info()["server_id"]
        with self._lock:
            rep = self._replicas.get(rid) or _Replica(rid)
        status, data, _ = self._get_once(rep, "stats", None, self.timeout_s)
        if status == "ok":
            return codec.decode(data, limits=REPLY_LIMITS)
        if status == "err":
            raise ProtocolError.from_bytes(data)
        raise PlannerTimeout(f"no stats reply from replica {rid} ({status})")

    def stats_all(self) -> dict:
        """{replica id: stats} of every usable replica."""
        return {r.rid: self.stats(r.rid) for r in self._usable()}

    def _remember(self, mask_id: str, demo: np.ndarray, rep: Optional[_Replica] = None) -> None:
        with self._lock:
            self._demos[mask_id] = demo
            self._demos.move_to_end(mask_id)
            while len(self._demos) > 64:
                self._demos.popitem(last=False)
            if rep is not None:
                rep.known_masks.add(mask_id)

    def infer_mask(self, demo) -> tuple[str, list[int]]:
        """Send a demo (T, skill_dim); returns (mask_id, feasible token ids)."""
        reply = self.mask_reply(demo)
        return reply["mask_id"], list(reply["feasible_tokens"])

    def mask_reply(self, demo, paths: bool = False) -> dict:
        """The whole mask reply for a demo; ``paths=True`` asks for the admitted tokens' paths too
        (present as ``paths`` where the planner has them)."""
        demo = _float_demo(demo)
        payload = codec.encode({"demo": demo, "paths": True} if paths else {"demo": demo})
        rep, data, _ = self._request("mask", lambda rep: payload)
        reply = codec.decode(data, limits=REPLY_LIMITS)
        self._remember(reply["mask_id"], demo, rep)
        return reply

    def plan(self, state, mask_id: Optional[str] = None, demo=None, seed: Optional[int] = None,
             n_candidates: Optional[int] = None, request_id: Any = None, candidates: bool = False,
             goal=None) -> dict:
        """One option for ``state`` under the mask of ``mask_id`` (or of ``demo``, sent inline);
        ``candidates=True``: the reply also holds the candidates the decision ranked; ``goal``
        (skill_dim,): plan for it (a planner whose info says ``takes_goal``)."""
        if (mask_id is None) == (demo is None):
            raise ValueError("pass exactly one of mask_id= or demo=")
        state = np.asarray(state)
        # a frame travels as its uint8 pixels (a quarter of float32's bytes; the server reads them
        # exactly), flattened row-major; anything else as float32
        state = np.ascontiguousarray(state if state.dtype == np.uint8 else state.astype(np.float32)).reshape(-1)
        with self._lock:
            self._req_n += 1
            rid = request_id if request_id is not None else f"{id(self):x}:{self._req_n}"
        body: dict[str, Any] = {"state": state, "request_id": rid}
        if seed is not None:
            body["seed"] = int(seed)
        if n_candidates is not None:
            body["n_candidates"] = int(n_candidates)
        if candidates:
            body["candidates"] = True
        if goal is not None:
            body["goal"] = np.ascontiguousarray(goal, dtype=np.float32).reshape(-1)
        inline = _float_demo(demo) if demo is not None else None

        def make_payload(rep: _Replica) -> bytes:
            msg = dict(body)
            with self._lock:
                known = mask_id in rep.known_masks or mask_id not in self._demos
                d = inline if inline is not None else (None if known else self._demos[mask_id])
            if d is not None:
                if inline is None:
                    self._count("resent_demo")
                    log.info("replica %s has not seen mask %s: sending the demo inline", rep.rid, mask_id[:12])
                msg["demo"] = d
            else:
                msg["mask_id"] = mask_id
            return codec.encode(msg)

        def on_error(rep: _Replica, err: ProtocolError) -> bool:
            # a restarted replica (same id) lost its cache: forget it knew the mask, send the demo
            if err.code == ErrorCode.UNKNOWN_MASK.value and inline is None:
                with self._lock:
                    if mask_id in rep.known_masks and mask_id in self._demos:
                        rep.known_masks.discard(mask_id)
                        return True
            return False

        t0 = time.perf_counter()
        rep, data, dt = self._request("plan", make_payload, on_error=on_error)
        reply = codec.decode(data, limits=REPLY_LIMITS)
        info = rep.info
        obs_dim = (info.get("option_obs_dim") or info["state_dim"]) if info else None   # latents of an image world
        check_plan_reply(reply, Dims(obs_dim, info["skill_dim"], info["horizon"]) if info else None,
                         info["action_dim"] if info else None)
        with self._lock:
            self._note_load(rep, reply.get("load"))
        if inline is not None:
            self._remember(reply["mask_id"], inline, rep)
        else:
            with self._lock:
                rep.known_masks.add(mask_id)            # it has the mask now (sent inline or cached)
        reply.setdefault("timing", {})
        reply["timing"]["client_ms"] = (time.perf_counter() - t0) * 1e3
        reply["timing"]["rtt_ms"] = dt * 1e3
        return reply

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._live_sub.undeclare()
        except Exception:
            pass
        self._cancel_q.put(None)
        self._watch.join(2.0)
        if self._owns_session:
            try:
                self.session.close()
            except Exception:
                pass

    def __enter__(self) -> "PlannerClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _float_demo(demo) -> np.ndarray:
    """Demos travel as float arrays, except uint8 frames of an image world (pixels, 4x smaller)."""
    demo = np.ascontiguousarray(demo)
    return demo if demo.dtype.kind == "f" or demo.dtype == np.uint8 else demo.astype(np.float64)


def open_client_session(connect: Sequence[str], *, config_file: Optional[str] = None, mode: Optional[str] = None,
                        listen=None, wait_s: float = 30.0, scouting: Optional[bool] = None) -> zenoh.Session:
    """A zenoh session for a client; ``PlannerUnavailable`` (saying what to do) if no router answers."""
    cfg = make_config(mode if (mode or config_file) else "client", connect=list(connect) or None,
                      listen=listen, config_file=config_file, connect_timeout_s=wait_s, scouting=scouting)
    try:
        return zenoh.open(cfg)
    except Exception as e:
        raise PlannerUnavailable(
            f"no zenoh router or planner reachable at {list(connect) or config_file} after {wait_s:.0f} s ({e}); "
            f"start `planner-server` (it listens on {DEFAULT_ENDPOINT} by default) or point --connect at "
            f"your router") from None
