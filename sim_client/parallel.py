"""Episodes and collection chunks in parallel: a local process pool or Ray, one interface.

    ex = make_executor(workers=2)                        # spawned local processes (no extra needed)
    ex = make_executor(ray="auto", cpus=1)               # Ray tasks (mstt[cluster], sim_client/cluster.py)
    outs = ex.map("sim_client.parallel:episode_task", payloads, progress=bar.update)

    with EpisodePool(worker_spec, workers=2) as pool:    # episodes: records in job order
        records = pool.run([{"env": env, "target": target, "seed": 0, "demo": demo, ...}, ...])

Both executors apply the same module-level functions (``episode_task``, ``collect_task``) to
msgpack payloads (``shared.codec``; nothing is pickled but the function's name) and return the
outputs in input order; the local pool is the dependency-free default, Ray the way past one
machine. A worker builds its planner from ``worker_spec`` once (cached by the spec's digest) and
opens its own Zenoh session there, after its start:

- ``{"kind": "zenoh", "env", "connect", "config", "mode", "scouting", "prefix", "wait", "n_candidates",
  "manifest_hash"}``: a
  ``PlannerClient`` pinned to the parent's manifest hash, so all workers plan with the artifacts
  the parent's run is pinned to (and spread over the replicas like any client);
- ``{"kind": "in_process", "env", "artifacts", "n_candidates", "plan_overrides", "device"}``: the
  planner loaded in the worker (``sim_client.planners.InProcess``, one torch thread; on Ray the
  artifact folder must be readable at that path on every node, as the embedded ones are).

An episode is a pure function of (env, target, demo, seed, execution, replan_every) and the
planner's per-seed determinism, so which worker runs it (or reruns it, after its first worker
died) does not change it: the table equals the ``--workers 1`` table for the same seeds. The
parent does the publishing, so the run's messages are the same as with one worker.
"""
from __future__ import annotations

import multiprocessing
from typing import Callable, Iterable, Optional, Protocol, Sequence

from shared import codec

_LIMITS = codec.Limits(max_bytes=1 << 30, max_elements=1 << 28, max_container_len=1 << 24)
_PLANNERS: dict = {}     # spec digest -> this worker's planner, its masks (one per demo) and close()

EPISODE = "sim_client.parallel:episode_task"
COLLECT = "sim_client.parallel:collect_task"


class Executor(Protocol):
    """Applies ``module:function`` to payloads in parallel; outputs in input order."""

    workers: int

    def map(self, fn: str, payloads: Sequence[bytes], progress: Optional[Callable[[int], None]] = None) -> list[bytes]:
        ...

    def close(self) -> None:
        ...


class LocalPool:
    """``workers`` spawned processes (nothing of the parent's zenoh session or threads is inherited)."""

    def __init__(self, workers: int):
        if workers < 2:
            raise ValueError("a local pool wants at least 2 workers (run the work in this process otherwise)")
        self.workers = int(workers)
        self._pool = multiprocessing.get_context("spawn").Pool(self.workers)

    def map(self, fn: str, payloads: Sequence[bytes], progress=None) -> list[bytes]:
        out = []
        for data in self._pool.imap(_call_pair, [(fn, p) for p in payloads], chunksize=1):
            out.append(data)
            if progress is not None:
                progress(1)
        return out

    def terminate(self) -> None:
        self._pool.terminate()
        self._pool.join()

    def close(self) -> None:
        self._pool.close()
        self._pool.join()


def _call_pair(pair) -> bytes:
    from sim_client.cluster import call

    return call(*pair)


def make_executor(workers: int = 1, ray: Optional[str] = None, cpus: float = 1.0, gpus: float = 0.0) -> Executor:
    """The local pool (``ray`` None; ``workers`` >= 2) or Ray tasks asking for ``cpus``/``gpus`` each
    (``ray``: ``"local"``, ``"auto"`` or ``HOST:PORT``; a local instance gets ``workers`` CPUs when
    ``workers`` > 1, else all of this machine's)."""
    if ray is None:
        return LocalPool(workers)
    from sim_client.cluster import RayExecutor

    return RayExecutor(ray, cpus=cpus, gpus=gpus, local_cpus=workers if workers > 1 else None)


# ---------------------------------------------------------------------------- episodes


def worker_spec(*, in_process: bool, env: str, n_candidates: Optional[int], artifacts: Optional[str] = None,
                plan_overrides: Optional[dict] = None, zenoh: Optional[dict] = None,
                manifest_hash: Optional[str] = None, device: str = "cpu") -> dict:
    """How a worker builds its planner (see the module docstring). ``zenoh``: the parent's zenoh
    flags (``shared.zenoh_config.zenoh_settings``); a worker uses them but listens nowhere. Both
    carry the world's ``source`` where it was built from a description (a maze's ``--map``), so
    the worker builds the same world."""
    from sim_client.worlds import get_world

    source = get_world(env).source
    if in_process:
        return {"kind": "in_process", "env": env, "artifacts": artifacts, "n_candidates": n_candidates,
                "plan_overrides": plan_overrides or None, "device": device, "world_source": source}
    z = dict(zenoh or {})
    return {"kind": "zenoh", "env": env, "connect": z.get("connect"), "config": z.get("config"),
            "mode": z.get("mode"), "scouting": bool(z.get("scouting")), "prefix": z.get("prefix") or "mstt",
            "wait": float(z.get("wait") or 30.0), "n_candidates": n_candidates, "manifest_hash": manifest_hash,
            "world_source": source}


def _world(env: str, source: Optional[str]) -> None:
    """In a worker: the parent's configured world (``World.source``), built again where it differs."""
    if source:
        from sim_client.worlds import configure_world, get_world

        if get_world(env).source != source:
            configure_world(env, source)


def _planner(spec: dict) -> dict:
    key = codec.digest(spec)
    if key in _PLANNERS:
        return _PLANNERS[key]
    _world(spec["env"], spec.get("world_source"))
    w: dict = {"masks": {}}
    if spec["kind"] == "zenoh":
        from sim_client.planner_client import PlannerClient

        pc = PlannerClient(spec["env"], spec["connect"], config_file=spec["config"], mode=spec["mode"],
                           listen=[], scouting=True if spec["scouting"] else None, prefix=spec["prefix"],
                           wait_s=spec["wait"], manifest_hash=spec["manifest_hash"])
        nc = spec["n_candidates"]
        w["mask"] = lambda demo: pc.infer_mask(demo)[0]
        w["plan_fn"] = lambda handle, goal=None: (lambda state, seed: pc.plan(state, mask_id=handle, seed=seed,
                                                                               n_candidates=nc, goal=goal))
        w["close"] = pc.close
    else:
        from sim_client.planners import InProcess

        ip = InProcess(spec["artifacts"], spec["env"], spec["n_candidates"], plan_overrides=spec["plan_overrides"],
                       device=spec.get("device") or "cpu")
        w["mask"] = lambda demo: ip.mask(demo)[0]
        w["plan_fn"] = ip.plan_fn
        w["close"] = ip.close
    import atexit

    atexit.register(w["close"])
    _PLANNERS[key] = w
    return w


def episode_task(job_bytes: bytes) -> bytes:
    """One episode: ``{"spec": worker_spec, "env", "target", "seed", "demo", "execution",
    "replan_every", "tracking"}`` and optionally ``"goal"`` (the episode's), ``"plan_goal"`` (the one
    sent to the planner) and ``"loop_break"`` (``run_episode``'s) -> its record (msgpack)."""
    from shared.protocol import demo_digest
    from sim_client.runner import run_episode

    job = codec.decode(job_bytes, limits=_LIMITS)
    w = _planner(job["spec"])
    key = demo_digest(job["demo"])
    if key not in w["masks"]:
        w["masks"][key] = w["mask"](job["demo"])
    plan_goal = job.get("plan_goal")
    plan_fn = w["plan_fn"](w["masks"][key], goal=plan_goal) if plan_goal is not None else w["plan_fn"](w["masks"][key])
    rec = run_episode(job["env"], job["target"], plan_fn, seed=job["seed"], execution=job["execution"],
                      replan_every=job.get("replan_every"), tracking=job.get("tracking"), goal=job.get("goal"),
                      loop_break=job.get("loop_break"))
    return codec.encode(rec)


class EpisodePool:
    """Episodes on an executor; ``run(jobs)`` returns their records in job order. ``workers`` >= 2
    local processes, or Ray tasks when ``ray`` is given (see ``make_executor``)."""

    def __init__(self, spec: dict, workers: int = 1, ray: Optional[str] = None, cpus: float = 1.0,
                 gpus: float = 0.0, executor: Optional[Executor] = None):
        if executor is None and ray is None and workers < 2:
            raise ValueError("EpisodePool wants at least 2 workers (run episodes in this process otherwise)")
        self.spec = dict(spec)
        self._own = executor is None
        self.executor = executor or make_executor(workers, ray=ray, cpus=cpus, gpus=gpus)
        self.workers = self.executor.workers

    def run(self, jobs: Iterable[dict], progress=None) -> list[dict]:
        """``progress``: a callable called with the number of episodes just finished (a tqdm's ``update``)."""
        payloads = [codec.encode(dict(j, spec=self.spec)) for j in jobs]
        return [codec.decode(b, limits=_LIMITS) for b in self.executor.map(EPISODE, payloads, progress=progress)]

    def close(self) -> None:
        if self._own:
            self.executor.close()

    def __enter__(self) -> "EpisodePool":
        return self

    def __exit__(self, *exc) -> None:
        if exc and exc[0] is not None and isinstance(self.executor, LocalPool):
            self.executor.terminate()
        else:
            self.close()


# ---------------------------------------------------------------------------- collection


def worker_seeds(seed: int, workers: int) -> list[int]:
    """Part k is collected with seed ``seed + 1_000_003 * k`` (part 0 with ``seed`` itself, so one
    part is exactly what ``sim-client collect`` without ``--workers`` collects)."""
    return [int(seed) + 1_000_003 * k for k in range(int(workers))]


def collect_task(job_bytes: bytes) -> bytes:
    """One collection part: ``{"env", "steps", "seed", "world_source"}`` -> ``{"stream", "meta"}`` (msgpack)."""
    from sim_client.worlds import get_world

    job = codec.decode(job_bytes, limits=_LIMITS)
    _world(job["env"], job.get("world_source"))
    world = get_world(job["env"])
    world.register()
    stream, meta = world.collect(steps=job["steps"], seed=job["seed"], progress=False)
    return codec.encode({"stream": stream, "meta": meta})


def collect_parallel(env: str, steps: int, seed: int, workers: int, executor: Optional[Executor] = None,
                     progress=None) -> tuple[dict, dict, list]:
    """Collect ``steps`` steps in ``workers`` parts (``worker_seeds``), one stream each, merged
    into one stream for ``sim_client.data.write_minari``: the parts follow each other, joined by one
    placeholder step that no episode contains (``segments`` lists the real action ranges
    ``[start, stop)``, each chunked into episodes on its own). The parts run on ``executor``
    (default: a local pool of ``workers`` processes); the dataset depends on ``workers`` only, not on
    where the parts ran. Returns (stream, meta, segments)."""
    import numpy as np

    workers = int(workers)
    sizes = [steps // workers + (1 if k < steps % workers else 0) for k in range(workers)]
    seeds = worker_seeds(seed, workers)
    from sim_client.worlds import get_world

    source = get_world(env).source
    own = executor is None
    executor = executor or LocalPool(workers)
    try:
        parts = [codec.decode(b, limits=_LIMITS) for b in
                 executor.map(COLLECT, [codec.encode({"env": env, "steps": n, "seed": s, "world_source": source})
                                        for n, s in zip(sizes, seeds)], progress=progress)]
    finally:
        if own:
            executor.close()
    merged: dict = {}
    segments, offset = [], 0
    for k, part in enumerate(parts):
        st = part["stream"]
        n = len(st["actions"])
        segments.append((offset, offset + n))
        last = k == len(parts) - 1
        for key, arr in st.items():
            arr = np.asarray(arr)
            if len(arr) == n + 1:           # per-state (observations, goals): all of them
                piece = arr
            elif len(arr) == n:             # per-step (actions, rewards): one placeholder after the part
                piece = arr if last else np.concatenate([arr, np.zeros((1,) + arr.shape[1:], arr.dtype)])
            else:
                raise ValueError(f"collector stream {key!r} has {len(arr)} rows for {n} steps")
            merged.setdefault(key, []).append(piece)
        offset += n + 1
    stream = {k: np.concatenate(v) for k, v in merged.items()}
    meta = dict(parts[0]["meta"], seed=int(seed), workers=workers, worker_seeds=seeds, worker_steps=sizes)
    return stream, meta, segments
