"""Episodes in N processes: ``sim-client eval --workers N``.

    with EpisodePool(worker_spec, workers=2) as pool:
        records = pool.run([{"env": "maze2d", "target": "T1", "seed": 0, "demo": demo, ...}, ...])

Each worker is a fresh interpreter (``spawn``: nothing of the parent's zenoh session or threads
is inherited) that builds its own planner from ``worker_spec`` once and opens its own Zenoh
session there, after the start:

- ``{"kind": "zenoh", "env", "connect", "prefix", "wait", "n_candidates", "manifest_hash"}``: a
  ``PlannerClient`` pinned to the parent's manifest hash, so all workers plan with the artifacts
  the parent's run is pinned to (and spread over the replicas like any client);
- ``{"kind": "in_process", "env", "artifacts", "n_candidates", "plan_overrides"}``: the planner
  loaded in the worker (``sim_client.evaluate.InProcess``, one torch thread).

An episode is a pure function of (env, target, demo, seed, execution, replan_every) and the
planner's per-seed determinism, so which worker runs it does not change it: the records come back
in job order and the table equals the ``--workers 1`` table for the same seeds. Records travel
between processes msgpack-encoded (``shared.codec``), not pickled; the parent does the publishing,
so the run's messages are the same as with one worker.
"""
from __future__ import annotations

import multiprocessing
from typing import Iterable, Optional

from shared import codec

_LIMITS = codec.Limits(max_bytes=1 << 30, max_elements=1 << 28, max_container_len=1 << 24)
_W: dict = {}           # the worker's planner and its masks (one per demo)


def worker_spec(*, in_process: bool, env: str, n_candidates: Optional[int], artifacts: Optional[str] = None,
                plan_overrides: Optional[dict] = None, connect: Optional[str] = None, prefix: str = "mstt",
                wait: float = 30.0, manifest_hash: Optional[str] = None) -> dict:
    """How a worker builds its planner (see the module docstring), and its world where it was
    built from a description (``World.source``: a maze's ``--map``)."""
    from sim_client.worlds import get_world

    source = get_world(env).source
    if in_process:
        return {"kind": "in_process", "env": env, "artifacts": artifacts, "n_candidates": n_candidates,
                "plan_overrides": plan_overrides or None, "world_source": source}
    return {"kind": "zenoh", "env": env, "connect": connect, "prefix": prefix, "wait": float(wait),
            "n_candidates": n_candidates, "manifest_hash": manifest_hash, "world_source": source}


def _world(env: str, source: Optional[str]) -> None:
    """In a worker: the parent's configured world (``World.source``), built again."""
    if source:
        from sim_client.worlds import configure_world

        configure_world(env, source)


def _init(spec_bytes: bytes) -> None:
    spec = codec.decode(spec_bytes, limits=_LIMITS)
    _world(spec["env"], spec.get("world_source"))
    if spec["kind"] == "zenoh":
        from sim_client.planner_client import PlannerClient

        pc = PlannerClient(spec["env"], spec["connect"], prefix=spec["prefix"], wait_s=spec["wait"],
                           manifest_hash=spec["manifest_hash"])
        nc = spec["n_candidates"]
        _W["mask"] = lambda demo: pc.infer_mask(demo)[0]
        _W["plan_fn"] = lambda handle: (lambda state, seed: pc.plan(state, mask_id=handle, seed=seed,
                                                                     n_candidates=nc))
        _W["close"] = pc.close
    else:
        from sim_client.evaluate import InProcess

        ip = InProcess(spec["artifacts"], spec["env"], spec["n_candidates"], plan_overrides=spec["plan_overrides"])
        _W["mask"] = lambda demo: ip.mask(demo)[0]
        _W["plan_fn"] = ip.plan_fn
        _W["close"] = ip.close
    _W["masks"] = {}
    import atexit

    atexit.register(_W["close"])


def _run(job_bytes: bytes) -> bytes:
    from shared.protocol import demo_digest
    from sim_client.runner import run_episode

    job = codec.decode(job_bytes, limits=_LIMITS)
    key = demo_digest(job["demo"])
    if key not in _W["masks"]:
        _W["masks"][key] = _W["mask"](job["demo"])
    rec = run_episode(job["env"], job["target"], _W["plan_fn"](_W["masks"][key]), seed=job["seed"],
                      execution=job["execution"], replan_every=job.get("replan_every"), tracking=job.get("tracking"))
    return codec.encode(rec)


class EpisodePool:
    """``workers`` processes that run episodes; ``run(jobs)`` returns their records in job order."""

    def __init__(self, spec: dict, workers: int):
        if workers < 2:
            raise ValueError("EpisodePool wants at least 2 workers (run episodes in this process otherwise)")
        ctx = multiprocessing.get_context("spawn")
        self._pool = ctx.Pool(int(workers), initializer=_init, initargs=(codec.encode(spec),))
        self.workers = int(workers)

    def run(self, jobs: Iterable[dict], progress=None) -> list[dict]:
        """``progress``: a callable called once per finished episode (a tqdm's ``update``)."""
        out = []
        for data in self._pool.imap(_run, [codec.encode(j) for j in jobs], chunksize=1):
            out.append(codec.decode(data, limits=_LIMITS))
            if progress is not None:
                progress(1)
        return out

    def close(self) -> None:
        self._pool.close()
        self._pool.join()

    def __enter__(self) -> "EpisodePool":
        return self

    def __exit__(self, *exc) -> None:
        if exc and exc[0] is not None:
            self._pool.terminate()
            self._pool.join()
        else:
            self.close()


# ---------------------------------------------------------------------------- collection


def worker_seeds(seed: int, workers: int) -> list[int]:
    """Worker k collects with seed ``seed + 1_000_003 * k`` (worker 0 with ``seed`` itself, so one
    worker collects exactly what ``sim-client collect`` without ``--workers`` does)."""
    return [int(seed) + 1_000_003 * k for k in range(int(workers))]


def _collect_part(job_bytes: bytes) -> bytes:
    from sim_client.worlds import get_world

    job = codec.decode(job_bytes, limits=_LIMITS)
    _world(job["env"], job.get("world_source"))
    world = get_world(job["env"])
    world.register()
    stream, meta = world.collect(steps=job["steps"], seed=job["seed"], progress=False)
    return codec.encode({"stream": stream, "meta": meta})


def collect_parallel(env: str, steps: int, seed: int, workers: int) -> tuple[dict, dict, list]:
    """Collect ``steps`` steps in ``workers`` processes (``worker_seeds``), one stream each, merged
    into one stream for ``sim_client.data.write_minari``: the parts follow each other, joined by one
    placeholder step that no episode contains (``segments`` lists the real action ranges
    ``[start, stop)``, each chunked into episodes on its own). Returns (stream, meta, segments)."""
    import numpy as np

    workers = int(workers)
    sizes = [steps // workers + (1 if k < steps % workers else 0) for k in range(workers)]
    seeds = worker_seeds(seed, workers)
    from sim_client.worlds import get_world

    source = get_world(env).source
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers) as pool:
        parts = [codec.decode(b, limits=_LIMITS) for b in
                 pool.map(_collect_part, [codec.encode({"env": env, "steps": n, "seed": s, "world_source": source})
                                          for n, s in zip(sizes, seeds)], chunksize=1)]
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
