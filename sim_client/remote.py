"""``RemotePlanner``: a planner client and a run publisher on one zenoh session (no torch).

    rp = RemotePlanner("maze2d", connect="tcp/127.0.0.1:7447")
    spec = rp.spec                              # a shared.specs.WorldSpec from the info handshake
    mask_id, feasible = rp.infer_mask(demo)     # demo (T, skill_dim)
    out = rp.plan(state, mask_id=mask_id, seed=7)
    rp.publish_demo(demo, demo_id="T1"); rp.publish_traj("T1-0000", {"states": ..., "actions": ..., "rewards": ...})
    rp.close()                                  # waits (bounded) until live recorders hold what was published

The two jobs live in their own classes, usable alone:

- ``sim_client.planner_client.PlannerClient``: plan RPC over the live replicas (liveliness,
  power-of-two-choices balancing, failover and retries, manifest pinning);
- ``sim_client.run_publisher.RunPublisher``: the run's demos and trajectories, the history
  queryable recorders catch up from, and the flush before closing.

``RemotePlanner`` only opens the session and forwards to them (``rp.planner``, ``rp.publisher``).
"""
from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence

import zenoh

from shared.protocol import DEFAULT_ENDPOINT, DEFAULT_PREFIX
from shared.zenoh_config import close_at_exit
from sim_client.planner_client import (  # noqa: F401  (re-exported)
    ManifestMismatch,
    PlannerClient,
    PlannerTimeout,
    PlannerUnavailable,
    open_client_session,
)
from sim_client.run_publisher import RunPublisher, default_run_id, demo_id_for  # noqa: F401

__all__ = ["RemotePlanner", "PlannerClient", "RunPublisher", "PlannerUnavailable", "PlannerTimeout",
           "ManifestMismatch", "default_run_id", "demo_id_for", "open_client_session"]


class RemotePlanner:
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
        run_id: Optional[str] = None,
        history: bool = True,
        history_limit: int = 100_000,
        history_max_bytes: int = 512 << 20,
        flush_timeout_s: float = 10.0,
        manifest_hash: Optional[str] = None,
        scouting: Optional[bool] = None,
    ):
        """See ``PlannerClient`` (env, connect, session, zenoh settings, timeouts, retries, wait_s, manifest_hash)
        and ``RunPublisher`` (run_id, history limits, flush_timeout_s)."""
        if connect is None and config_file is None and session is None:
            connect = DEFAULT_ENDPOINT
        connect = [connect] if isinstance(connect, str) else list(connect or [])
        self._owns_session = session is None
        if session is None:
            session = open_client_session(connect, config_file=config_file, mode=mode, listen=listen,
                                          wait_s=float(wait_s), scouting=scouting)
        self.session = session
        self._closed = False
        try:
            self.planner = PlannerClient(env, connect, session=session, prefix=prefix, timeout_s=timeout_s,
                                         retries=retries, wait_s=wait_s, manifest_hash=manifest_hash)
            self.publisher = RunPublisher(session, env, run_id=run_id, prefix=prefix, history=history,
                                          history_limit=history_limit, history_max_bytes=history_max_bytes,
                                          flush_timeout_s=flush_timeout_s)
        except BaseException:
            if self._owns_session:
                session.close()
            raise
        self.env, self.keys, self.prefix = self.planner.env, self.planner.keys, self.planner.prefix
        self.run_id = self.publisher.run_id
        close_at_exit(self)

    # the planner side
    def info(self, refresh: bool = False) -> dict:
        return self.planner.info(refresh)

    @property
    def spec(self):
        return self.planner.spec

    @property
    def codebook_size(self) -> int:
        return self.planner.codebook_size

    @property
    def manifest_hash(self) -> str:
        return self.planner.manifest_hash

    def stats(self, replica: Optional[str] = None) -> dict:
        return self.planner.stats(replica)

    def live_planners(self) -> list[str]:
        return self.planner.live_planners()

    def wait_for_planner(self, timeout: Optional[float] = None) -> str:
        return self.planner.wait_for_planner(timeout)

    def infer_mask(self, demo) -> tuple[str, list[int]]:
        return self.planner.infer_mask(demo)

    def plan(self, state, mask_id: Optional[str] = None, demo=None, seed: Optional[int] = None,
             n_candidates: Optional[int] = None, request_id: Any = None, candidates: bool = False,
             goal=None) -> dict:
        return self.planner.plan(state, mask_id=mask_id, demo=demo, seed=seed, n_candidates=n_candidates,
                                 request_id=request_id, candidates=candidates, goal=goal)

    @property
    def counters(self) -> dict:
        return dict(self.planner.counters, published=self.publisher.published_count)

    # the publishing side
    def publish_demo(self, demo, meta: Optional[Mapping] = None, demo_id: Optional[str] = None) -> str:
        return self.publisher.publish_demo(demo, meta=meta, demo_id=demo_id)

    def publish_traj(self, episode, arrays: Mapping[str, Any], meta: Optional[Mapping] = None,
                     demo_id: Optional[str] = None) -> str:
        return self.publisher.publish_traj(episode, arrays, meta=meta, demo_id=demo_id)

    def published(self) -> dict:
        return self.publisher.published()

    def flush(self, timeout: Optional[float] = None) -> bool:
        return self.publisher.flush(timeout)

    # lifecycle
    def close(self, flush: bool = True) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.publisher.close(flush=flush)
        finally:
            self.planner.close()
            if self._owns_session:
                try:
                    self.session.close()
                except Exception:
                    pass

    def __enter__(self) -> "RemotePlanner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
