"""``RunPublisher``: what one simulator run publishes — demos, trajectories, their history (no torch).

    pub = RunPublisher(session, "maze2d", run_id="lab-1")
    pub.publish_demo(demo, demo_id="T1")                # <prefix>/sim/maze2d/lab-1/demo/T1
    pub.publish_traj("T1-0000", {"states": ..., "actions": ..., "rewards": ...})   # planned under demo T1
    pub.close()                                         # waits (bounded) until live recorders hold it all

Every demo of a run has its own identity (``demo_id``: the caller's, e.g. the target name, or
``demo_id_for(demo)``, a content hash), and a trajectory names the demo it was planned under
(``demo_id``; default: the demo published last). Messages go out reliably with congestion control
BLOCK and stay (bounded) in a history that answers queries on ``<prefix>/sim/<env>/<run>/**``:
``manifest`` (what this run published, with checksums), each ``traj/<episode>`` and
``demo/<demo_id>``. That is how a recorder that was down catches up (``sim_client.recorder``).
``flush()`` asks the live recorders (``<prefix>/recorder/<id>/written``) whether they hold
everything. Republishing the same name with the same content is a no-op on the recorder's side.
"""
from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections import OrderedDict
from typing import Any, Mapping, Optional

import numpy as np
import zenoh

from shared import codec
from shared.protocol import (
    DEFAULT_PREFIX,
    Keys,
    check_chunk,
    demo_digest,
    demo_message,
    sanitize_chunk,
    traj_message,
)
from shared.zenoh_config import close_at_exit

log = logging.getLogger("mstt.run_publisher")


def default_run_id() -> str:
    return sanitize_chunk(f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")


def demo_id_for(demo) -> str:
    """A demo's default identity: ``d-`` and 16 hex digits of its content hash."""
    return "d-" + demo_digest(np.asarray(demo))[:16]


class RunPublisher:
    def __init__(self, session: zenoh.Session, env: str, *, run_id: Optional[str] = None,
                 prefix: str = DEFAULT_PREFIX, history: bool = True, history_limit: int = 100_000,
                 history_max_bytes: int = 512 << 20, flush_timeout_s: float = 10.0):
        """
        run_id: the ``<run>`` chunk of published keys (default: host-pid-random).
        history, history_limit, history_max_bytes: keep published messages to answer recorders'
            catch-up queries (oldest dropped first beyond the limits).
        flush_timeout_s: how long ``close()`` waits for live recorders to hold everything.
        """
        self.session = session
        self.env = check_chunk(env, "env")
        self.keys = Keys(prefix)
        self.run_id = check_chunk(run_id, "run id") if run_id else default_run_id()
        self.flush_timeout_s = float(flush_timeout_s)
        self.current_demo: Optional[str] = None
        self.published_count = 0
        self._closed = False
        self._history_enabled = history
        self._history_limit = int(history_limit)
        self._history_max_bytes = int(history_max_bytes)
        self._history_bytes = 0
        # key -> (kind, name, bytes, sha)
        self._history: "OrderedDict[str, tuple[str, str, bytes, str]]" = OrderedDict()
        self._dropped = 0
        self._seq = 0
        self._lock = threading.Lock()
        self._q: list = []
        self._cv = threading.Condition()
        self._thread = None
        self._queryable = None
        if history:
            self._thread = threading.Thread(target=self._history_worker, name="mstt-history", daemon=True)
            self._thread.start()
            self._queryable = self.session.declare_queryable(self.keys.sim_run_all(self.env, self.run_id),
                                                             self._on_query)
        close_at_exit(self)

    # ------------------------------------------------------------------ publishing
    def _publish(self, key: str, kind: str, name: str, msg: dict) -> str:
        data = codec.encode(msg)
        if self._history_enabled:
            with self._lock:
                old = self._history.pop(key, None)
                if old is not None:
                    self._history_bytes -= len(old[2])
                self._history[key] = (kind, name, data, msg["sha256"])
                self._history_bytes += len(data)
                while len(self._history) > 1 and (len(self._history) > self._history_limit
                                                  or self._history_bytes > self._history_max_bytes):
                    _, gone = self._history.popitem(last=False)
                    self._history_bytes -= len(gone[2])
                    self._dropped += 1
        self.session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
        self.published_count += 1
        return msg["sha256"]

    def publish_demo(self, demo, meta: Optional[Mapping] = None, demo_id: Optional[str] = None) -> str:
        """Publish a demo of this run on ``.../demo/<demo_id>``; it becomes the current demo.
        Returns its sha256; ``current_demo`` is its id."""
        demo = np.asarray(demo)
        did = check_chunk(demo_id, "demo id") if demo_id is not None else demo_id_for(demo)
        msg = demo_message(env=self.env, run=self.run_id, demo=demo, demo_id=did, meta=meta)
        self.current_demo = did
        return self._publish(self.keys.sim_demo(self.env, self.run_id, did), "demo", did, msg)

    def publish_traj(self, episode, arrays: Mapping[str, Any], meta: Optional[Mapping] = None,
                     demo_id: Optional[str] = None) -> str:
        """Publish one executed trajectory on ``.../traj/<episode>``; returns its sha256.
        ``demo_id``: the demo it followed (default: the current demo)."""
        ep = check_chunk(episode, "episode")
        with self._lock:
            self._seq += 1
            seq = self._seq
        msg = traj_message(env=self.env, run=self.run_id, episode=ep, arrays=arrays, meta=meta, seq=seq,
                           demo_id=demo_id if demo_id is not None else self.current_demo)
        return self._publish(self.keys.sim_traj(self.env, self.run_id, ep), "traj", ep, msg)

    def published(self) -> dict:
        """The run's manifest: {"env", "run", "demos": {id: sha}, "episodes": {episode: sha}, "count", "dropped"}."""
        with self._lock:
            eps = {name: sha for (kind, name, _, sha) in self._history.values() if kind == "traj"}
            demos = {name: sha for (kind, name, _, sha) in self._history.values() if kind == "demo"}
            return {"env": self.env, "run": self.run_id, "demos": demos, "episodes": eps,
                    "count": len(eps), "dropped": self._dropped}

    # ------------------------------------------------------------------ history queries
    def _on_query(self, query) -> None:     # zenoh callback: enqueue only
        with self._cv:
            self._q.append(query)
            self._cv.notify()

    def _history_worker(self) -> None:
        while True:
            with self._cv:
                while not self._q:
                    self._cv.wait()
                query = self._q.pop(0)
            if query is None:
                with self._cv:
                    rest, self._q = self._q, []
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
                    with self._lock:
                        items = [(k, v[2]) for k, v in self._history.items()]
                    for k, data in items:
                        if qk.intersects(zenoh.KeyExpr(k)):
                            query.reply(k, data)
            except Exception as e:
                log.debug("history query failed: %r", e)

    # ------------------------------------------------------------------ flush and close
    def flush(self, timeout: Optional[float] = None) -> bool:
        """Wait until every live recorder reports holding all of this run's publications."""
        timeout = self.flush_timeout_s if timeout is None else timeout
        want = self.published()
        if not want["episodes"] and not want["demos"]:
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
                have = self._written(rid)
                eps, demos = have.get("episodes", {}), have.get("demos", {})
                if any(eps.get(ep) != sha for ep, sha in want["episodes"].items()) or \
                        any(demos.get(d) != sha for d, sha in want["demos"].items()):
                    done = False
            if done:
                return True
            if time.monotonic() >= deadline:
                log.warning("recorder(s) %s do not hold all of run %s after %.1f s", recorders, self.run_id, timeout)
                return False
            time.sleep(0.1)

    def _written(self, recorder_id: str) -> dict:
        try:
            for r in self.session.get(self.keys.recorder_written(recorder_id),
                                      payload=codec.encode({"env": self.env, "run": self.run_id}),
                                      consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0):
                if r.ok is not None:
                    have = codec.decode(r.ok.payload.to_bytes())
                    return have if isinstance(have, dict) else {}
        except Exception as e:
            log.debug("written query to %s failed: %r", recorder_id, e)
        return {}

    def close(self, flush: bool = True) -> None:
        if self._closed:
            return
        if flush and self._history_enabled:
            try:
                self.flush()
            except Exception as e:
                log.warning("flush failed: %r", e)
        self._closed = True
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:
                pass
        if self._thread is not None:
            with self._cv:
                self._q.append(None)
                self._cv.notify()
            self._thread.join(2.0)
