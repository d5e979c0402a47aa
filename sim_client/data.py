"""Offline data collection (source worlds only) and the Minari writer.

Each world's collector (``World.collect``) returns a contiguous stream; it is cut into fixed-length
chunks only because Minari stores episodes (chunk k+1 starts where chunk k ended).
"""
from __future__ import annotations

import hashlib
import inspect
import json
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np

from shared.dataset import DATASET_META
from sim_client.worlds import get_world


def _hash_arrays(arrays: Dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_minari(out: Path, dataset_id: str, env_id: str, stream: Dict[str, np.ndarray],
                 obs_builder: Callable[[Dict[str, np.ndarray], slice], dict], chunk: int,
                 meta: dict, description: str, segments: Optional[list] = None,
                 eval_env_id: Optional[str] = None) -> Path:
    """Store a contiguous stream as a Minari dataset under ``out`` (written to a temp dir, then moved).

    ``obs_builder(stream, sl)`` returns the env's observations for rows ``sl`` of the stream (a dict
    observation, or an array such as an image world's frames, stored losslessly).
    ``eval_env_id``: the env Minari records as the dataset's evaluation env (default: ``env_id``);
    ``sim-client collect`` names the world's first target, where the methods are evaluated.
    ``segments``: the action ranges ``[start, stop)`` to store (default: all of it), each cut into
    episodes of ``chunk`` steps on its own (``sim_client.parallel.collect_parallel`` joins parts so).
    Also writes ``out/mstt_dataset.json`` with the metadata and a content hash.
    """
    segments = segments or [(0, len(stream["actions"]))]
    pieces = [(stream, st, min(st + chunk, b)) for a, b in segments for st in range(a, b, chunk)]
    content = {k: stream[k] for k in ("observations", "actions")}
    return _write_pieces(Path(out), dataset_id, env_id, pieces, obs_builder, meta, description, content,
                         eval_env_id=eval_env_id)


def write_minari_episodes(out: Path, dataset_id: str, env_id: str, episodes, obs_builder, meta: dict,
                          description: str) -> Path:
    """Store separate episodes (each a stream: ``observations`` (T+1, S), ``actions`` (T, A),
    ``rewards`` (T,)) as a Minari dataset; the loader keeps the episode boundaries as dead steps."""
    pieces = [(ep, 0, len(ep["actions"])) for ep in episodes]
    content = {k: np.concatenate([ep[k] for ep in episodes]) for k in ("observations", "actions")}
    return _write_pieces(Path(out), dataset_id, env_id, pieces, obs_builder, meta, description, content)


def _write_pieces(out: Path, dataset_id: str, env_id: str, pieces, obs_builder, meta: dict, description: str,
                  content: Dict[str, np.ndarray], eval_env_id: Optional[str] = None) -> Path:
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    out = Path(out).resolve()          # Minari resolves its own paths: a relative one would nest
    buffers = []
    for k, (stream, start, stop) in enumerate(pieces):
        buffers.append(EpisodeBuffer(
            id=k,
            observations=obs_builder(stream, slice(start, stop + 1)),
            actions=stream["actions"][start:stop].astype(np.float32),
            rewards=stream["rewards"][start:stop].astype(np.float64),
            terminations=np.zeros(stop - start, dtype=bool),
            truncations=np.r_[np.zeros(stop - start - 1, dtype=bool), True],
            infos={},
        ))
    n = sum(stop - start for _, start, stop in pieces)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-dataset-", dir=out.parent))
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp)
    try:
        env = gym.make(env_id)
        kw = {}
        if "jpeg_encoding" in inspect.signature(minari.create_dataset_from_buffers).parameters:
            kw["jpeg_encoding"] = False     # image observations stay exact (Minari's default JPEG is lossy)
        with warnings.catch_warnings():
            # written here, by whoever runs the collector: there is no author e-mail or public code link
            # to record (the dataset's mstt_dataset.json carries the world's spec and collector settings)
            for field in ("author_email", "code_permalink"):
                warnings.filterwarnings("ignore", message=rf"`{field}` is set to None", category=UserWarning)
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id, buffer=buffers, env=env, eval_env=eval_env_id or env_id,
                algorithm_name=meta.get("controller", "scripted"), author="mstt", description=description, **kw,
            )
        env.close()
        meta = dict(meta, dataset_id=dataset_id, n_steps=int(n), n_episodes=len(buffers),
                    content_sha256=_hash_arrays(content))
        (tmp / DATASET_META).write_text(json.dumps(meta, indent=2))
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def collect_to_minari(env: str, out: Path, steps: int, seed: int, progress: bool = True, workers: int = 1,
                      ray: Optional[str] = None, ray_cpus: float = 1.0) -> dict:
    """The ``sim-client collect`` job: the world's collector, stored as a Minari dataset whose
    ``mstt_dataset.json`` also carries the world's spec and training presets (so training needs
    nothing but the dataset). ``workers`` > 1: that many parts (``sim_client.parallel.collect_parallel``),
    in local processes or as Ray tasks (``ray``: "local", "auto" or HOST:PORT). Returns the metadata
    written (with the collection time)."""
    world = get_world(env)
    world.register()
    t0 = time.perf_counter()
    segments = None
    if workers > 1:                 # one stream per part (sim_client/parallel.py)
        from sim_client.parallel import collect_parallel, make_executor

        ex = make_executor(workers, ray=ray, cpus=ray_cpus) if ray is not None else None
        try:
            stream, meta, segments = collect_parallel(env, steps, seed, workers, executor=ex)
        finally:
            if ex is not None:
                ex.close()
    elif ray is not None:
        raise ValueError("--ray runs the --workers N collection parts as Ray tasks: give --workers 2 or more")
    else:
        stream, meta = world.collect(steps=steps, seed=seed, progress=progress)
    meta = dict(meta, world=world.name, collect_seconds=round(time.perf_counter() - t0, 3),
                spec=world.spec.to_dict(), train_presets={k: dict(v) for k, v in world.train_presets.items()})
    if world.source is not None:            # a world built from a description (--map): how to build it again
        meta["world_source"] = world.source
    write_minari(out, world.dataset_id, world.env_id("Source"), stream, world.obs_builder,
                 int(meta.get("chunk", 5000)), meta, world.description, segments=segments,
                 eval_env_id=world.env_id(world.targets[0]) if world.targets else None)
    meta = json.loads((Path(out) / DATASET_META).read_text())
    meta["total_seconds"] = round(time.perf_counter() - t0, 3)
    return meta


def collect_expert_to_minari(env: str, variant: str, out: Path, episodes: int, seed: int,
                             progress: bool = True) -> dict:
    """``sim-client collect --expert``: action-labelled episodes of the world's scripted expert
    (``World.expert``) in one of its target worlds, for the baselines that use target actions
    (BC_ta, DARA). Each episode is one Minari episode. Returns the metadata written."""
    world = get_world(env)
    if world.expert is None:
        raise ValueError(f"{env} has no scripted expert (World.expert)")
    world.check_target(variant)
    world.register()
    t0 = time.perf_counter()
    eps = world.expert(variant, episodes, seed=seed, progress=progress)
    meta = {"world": world.name, "variant": variant, "seed": seed, "controller": "scripted-expert",
            "episodes": episodes, "steps_per_episode": int(len(eps[0]["actions"])) if eps else 0,
            "collect_seconds": round(time.perf_counter() - t0, 3), "spec": world.spec.to_dict()}
    if world.source is not None:
        meta["world_source"] = world.source
    base = world.dataset_id.rsplit("-v", 1)[0]
    base = base[: -len("-source")] if base.endswith("-source") else base      # mstt/maze2d-t1-expert-v0
    write_minari_episodes(out, f"{base}-{variant.lower()}-expert-v0",
                          world.env_id(variant), eps, world.obs_builder, meta,
                          f"Scripted expert in the {world.name} {variant} world (action-labelled target data).")
    meta = json.loads((Path(out) / DATASET_META).read_text())
    meta["total_seconds"] = round(time.perf_counter() - t0, 3)
    return meta
