"""A small deterministic stand-in for a real planner (no torch): a ``BasePlanner``.

It implements exactly the contract the service codes against (``planner_server/methods/base.py``):

- ``info()``: a ``PlannerInfo`` (the world's spec, codebook size, manifest hash)
- ``encode_demo(demo)``: a context whose bool (L,) mask is derived from the demo's content;
  ValueError if T < 2
- ``plan_batch(states, contexts, seeds=None, n_candidates=None)``: one dict per row, each row a
  pure function of (state, mask, seed, n_candidates) so batching never changes an answer

Knobs for tests and benchmarks: ``delay_s`` (per ``plan_batch`` call) and ``per_row_s`` (per row)
simulate a batched forward pass (``time.sleep`` releases the GIL like torch does); a state whose
first coordinate equals ``POISON`` makes ``plan_batch`` raise, to test error isolation.
``batch_sizes`` records the size of every ``plan_batch`` call.

Factories for ``planner-server --planner-factory tests.fakes:fake_maze2d`` read
``MSTT_FAKE_DELAY_MS`` and ``MSTT_FAKE_PER_ROW_MS`` from the environment.
"""
from __future__ import annotations

import hashlib
import os
import threading
import time
from typing import Optional

import numpy as np

from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts
from shared.specs import WorldSpec
from sim_client.worlds import get_world

POISON = -777.0


class FakePlanner(BasePlanner):
    def __init__(self, env: str = "maze2d", *, codebook_size: int = 240, delay_s: float = 0.0,
                 per_row_s: float = 0.0, version: str = "fake-1", default_candidates: int = 64):
        self.spec: WorldSpec = get_world(env).spec
        self.codebook_size = int(codebook_size)
        self.manifest_hash = hashlib.sha256(f"fake-manifest:{env}:{version}:{codebook_size}".encode()).hexdigest()
        self.delay_s = float(delay_s)
        self.per_row_s = float(per_row_s)
        self.default_candidates = int(default_candidates)
        self.batch_sizes: list[int] = []
        self.mask_calls = 0
        self._lock = threading.Lock()

    def info(self) -> PlannerInfo:
        return PlannerInfo(spec=self.spec, method="fake", manifest_hash=self.manifest_hash,
                           codebook_size=self.codebook_size,
                           extra={"kind": "fake", "default_candidates": self.default_candidates,
                                  "delay_s": self.delay_s, "per_row_s": self.per_row_s})

    # ------------------------------------------------------------------ masks
    def encode_demo(self, demo: np.ndarray) -> DemoContext:
        mask = self._mask(demo)
        return DemoContext(mask=mask, n_windows=max(0, len(demo) - self.spec.horizon + 1))

    def _mask(self, demo: np.ndarray) -> np.ndarray:
        demo = np.asarray(demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[1] != self.spec.skill_dim:
            raise ValueError(f"demo must be (T, {self.spec.skill_dim}), got {demo.shape}")
        if demo.shape[0] < 2:
            raise ValueError(f"demo has {demo.shape[0]} point(s), needs at least 2")
        H = min(self.spec.horizon, demo.shape[0])
        with self._lock:
            self.mask_calls += 1
        h = hashlib.sha256(np.ascontiguousarray(demo.astype("<f8")).tobytes()).digest()
        rng = np.random.default_rng(int.from_bytes(h[:8], "little"))
        mask = rng.random(self.codebook_size) < 0.15
        # tokens "seen" in the demo windows: one per window start, a function of the window mean
        for t in range(0, demo.shape[0] - H + 1, H):
            m = float(np.abs(demo[t:t + H]).mean())
            mask[int(m * 997.0) % self.codebook_size] = True
        return mask

    # ------------------------------------------------------------------ planning
    def _row(self, state: np.ndarray, mask: np.ndarray, seed: Optional[int], n_candidates: int) -> dict:
        spec = self.spec
        if float(state[0]) == POISON:
            raise RuntimeError("poisoned state (test hook)")
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(state, dtype="<f4").tobytes())
        h.update(np.packbits(mask).tobytes())
        h.update(str((0 if seed is None else int(seed), n_candidates)).encode())
        rng = np.random.default_rng(int.from_bytes(h.digest()[:8], "little"))
        feasible = np.flatnonzero(mask)
        if feasible.size:
            token = int(feasible[rng.integers(feasible.size)])
            fallback = None
        else:
            token = int(rng.integers(self.codebook_size))
            fallback = "no_feasible_token"
        actions = rng.uniform(-1.0, 1.0, size=(spec.horizon, spec.action_dim)).astype(np.float32)
        obs = np.repeat(state[None, :].astype(np.float32), spec.horizon, axis=0)
        k = min(spec.action_dim, spec.skill_dim)
        lo = spec.skill_slice[0]
        obs[:, lo:lo + k] += np.cumsum(actions[:, :k] * spec.max_step, axis=0)
        return {
            "observations": obs,
            "actions": actions,
            "token": token,
            "q": float(rng.normal()),
            "n_feasible": int(feasible.size),
            "fallback": fallback,
            "diagnostics": {"n_candidates": int(n_candidates)},
        }

    def plan_batch(self, states: np.ndarray, contexts, seeds=None, n_candidates=None, goals=None,
                   candidates=False) -> list[dict]:
        states = np.asarray(states, dtype=np.float32)
        B = states.shape[0]
        masks = np.stack([c.mask for c in check_contexts(contexts, B, self.codebook_size)]).astype(bool)
        if states.shape != (B, self.spec.state_dim) or masks.shape != (B, self.codebook_size):
            raise ValueError(f"bad batch shapes {states.shape} {masks.shape}")
        if seeds is None:
            seeds = [None] * B
        if len(seeds) != B:
            raise ValueError("one seed per row")
        nc = self.default_candidates if n_candidates is None else int(n_candidates)
        with self._lock:
            self.batch_sizes.append(B)
        if self.delay_s or self.per_row_s:
            time.sleep(self.delay_s + self.per_row_s * B)
        out = [self._row(states[i], masks[i], seeds[i], nc) for i in range(B)]
        for row in out:
            row["diagnostics"]["batch_size"] = B
        return out


def _env_ms(name: str) -> float:
    try:
        return float(os.environ.get(name, "0")) / 1000.0
    except ValueError:
        return 0.0


def fake_maze2d() -> FakePlanner:
    return FakePlanner("maze2d", delay_s=_env_ms("MSTT_FAKE_DELAY_MS"), per_row_s=_env_ms("MSTT_FAKE_PER_ROW_MS"))


def fake_fetch() -> FakePlanner:
    return FakePlanner("fetch", delay_s=_env_ms("MSTT_FAKE_DELAY_MS"), per_row_s=_env_ms("MSTT_FAKE_PER_ROW_MS"))


def fake_both() -> list:
    return [fake_maze2d(), fake_fetch()]


def demo_for(spec: WorldSpec, T: Optional[int] = None, seed: int = 0) -> np.ndarray:
    """A smooth in-bounds demo (T, skill_dim) for tests."""
    T = T or 3 * spec.horizon
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(spec.bounds_low), np.asarray(spec.bounds_high)
    a, b = lo + (hi - lo) * rng.uniform(0.2, 0.4, lo.size), lo + (hi - lo) * rng.uniform(0.6, 0.8, lo.size)
    t = np.linspace(0.0, 1.0, T)[:, None]
    return (a + (b - a) * t).astype(np.float64)


# ---------------------------------------------------------------------------- real planner-server processes

def server_proc(args, prefix, env=None, log_level="INFO"):
    """A real ``planner-server`` process serving the fake Maze2D planner under ``prefix``."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    e = dict(os.environ, PYTHONPATH=str(root), **(env or {}))
    return subprocess.Popen([sys.executable, "-m", "planner_server.cli", "--planner-factory", "tests.fakes:fake_maze2d",
                             "--prefix", prefix, "--log-level", log_level, *args], cwd=root, env=e,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def stop(p, sig=None, timeout=10.0):
    """Signal a process (SIGTERM by default) and wait for its exit code; a hang fails the test."""
    import signal
    import subprocess

    if p.poll() is None:
        p.send_signal(signal.SIGTERM if sig is None else sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:       # pragma: no cover - a hang is a failure
        p.kill()
        p.wait(5)
        raise AssertionError("process did not stop in time")
