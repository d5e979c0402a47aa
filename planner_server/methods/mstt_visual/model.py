"""MSTT on pixels: nearest neighbours in latent space, the option tables on frame latents and the
masked critic solved exactly on the dataset's option graph. Pure computation, no I/O."""
from __future__ import annotations

from typing import Dict, Optional

import numpy as np
import torch


def knn(query: np.ndarray, keys: np.ndarray, k: int) -> np.ndarray:
    """(Q, d), (K, d) -> (Q, k) indices of the k nearest keys, nearest first."""
    d = ((query[:, None, :] - keys[None, :, :]) ** 2).sum(-1) if len(query) * len(keys) < 4e6 else \
        torch.cdist(torch.as_tensor(query), torch.as_tensor(keys)).numpy() ** 2
    k = min(k, keys.shape[0])
    idx = np.argpartition(d, k - 1, axis=1)[:, :k]
    order = np.take_along_axis(d, idx, 1).argsort(1)
    return np.take_along_axis(idx, order, 1)


def pooled_frames(frames: np.ndarray, grid: int, side: int = 64, channels: int = 3) -> np.ndarray:
    """(N, side*side*channels) uint8 frames (row-major H, W, C) -> (N, grid*grid*channels) int64 block
    sums: exact integers, so distances between them are the same on every CPU."""
    r = side // grid
    f = np.asarray(frames).reshape(len(frames), grid, r, grid, r, channels).astype(np.int64)
    return f.sum((2, 4)).reshape(len(frames), -1)


def coarser(blocks: np.ndarray, grid: int, to: int, channels: int = 3) -> np.ndarray:
    """Block sums on a grid x grid raster -> on a to x to raster (``to`` divides ``grid``), exactly."""
    r = grid // to
    b = np.asarray(blocks, np.int64).reshape(len(blocks), to, r, to, r, channels)
    return b.sum((2, 4)).reshape(len(blocks), -1)


def ranked(d: np.ndarray, ties: str, rng=None) -> np.ndarray:
    """Indices of ``d`` nearest first. Exactly equal distances (options starting on the same frame)
    keep the dataset's order (``index``), are shuffled by ``rng`` (``random``), or are left to
    numpy's default argsort (``sort``: its order of equal keys depends on the CPU's SIMD path)."""
    if ties == "sort":
        return np.argsort(d)
    if ties == "random":
        perm = rng.permutation(len(d))
        return perm[np.argsort(d[perm], kind="stable")]
    return np.argsort(d, kind="stable")


def masked_values(succ: np.ndarray, tokens: np.ndarray, ret: np.ndarray, terminal: np.ndarray, mask: np.ndarray,
                  gamma_h: float, iters: int = 200, tol: float = 1e-7, dead_end: Optional[np.ndarray] = None) -> np.ndarray:
    """The masked Bellman backup (paper Eq. 1-2) solved on the dataset's option graph.

    Option i earns ``ret[i]`` (its discounted in-option reward) and ends where the options
    ``succ[i]`` (K nearest starts, -1 = no successor in that slot) begin; under mask ``m`` only successors whose token the mask admits
    may follow: ``Q_m(i) = ret_i + gamma^H max_{j in succ(i), m[tok_j]} Q_m(j)``; with no admitted
    successor, or after a terminal option, nothing follows (``dead_end`` value, 0 by default).
    Returns (n_options,) values.
    """
    feas = (succ >= 0) & mask[tokens][np.maximum(succ, 0)]   # (N, K) successor kept and admitted (-1: none)
    succ = np.maximum(succ, 0)
    any_feas = feas.any(1)
    cont = (~terminal) & any_feas
    dead = np.zeros(len(ret)) if dead_end is None else dead_end
    q = ret.astype(np.float64).copy()
    for _ in range(iters):
        nxt = np.where(feas, q[succ], -np.inf).max(1)
        new = ret + np.where(cont, gamma_h * np.where(np.isfinite(nxt), nxt, 0.0), np.where(terminal, 0.0, gamma_h * dead))
        if np.max(np.abs(new - q)) < tol:
            q = new
            break
        q = new
    return q


def option_tables(z: np.ndarray, actions: np.ndarray, rewards: np.ndarray, starts: np.ndarray, tokens: np.ndarray,
                  horizon: int, gamma: float, bank: int, succ_radius: float = 3.0) -> Dict[str, np.ndarray]:
    """Per option (dataset window): start index, token, H action ids, discounted reward until the
    first rewarded step (terminal there: the task ends at the goal), successors (bank nearest starts
    to the end latent; the option that really follows comes first when it exists)."""
    H = horizon
    r = rewards[starts[:, None] + np.arange(H)]                       # (n, H)
    hit = r > 0
    terminal = hit.any(1)
    first = np.where(terminal, hit.argmax(1), H)
    ret = np.where(terminal, gamma ** first, 0.0)
    succ = knn(z[starts + H], z[starts], bank)
    # the latent distance one step of driving moves (median): the scale of "the same state"
    step = float(np.median(np.linalg.norm(z[starts + 1] - z[starts], axis=1)))
    succ_d = np.linalg.norm(z[starts][succ] - z[starts + H][:, None, :], axis=-1)
    pos = {int(t): i for i, t in enumerate(starts)}
    true_next = np.array([pos.get(int(t) + H, -1) for t in starts])
    has = true_next >= 0
    # put the real continuation first (replacing the farthest neighbour when it is not among them)
    for i in np.nonzero(has)[0]:
        row = succ[i]
        if true_next[i] in row:
            row = np.r_[true_next[i], row[row != true_next[i]]]
        else:
            row = np.r_[true_next[i], row[:-1]]
        succ[i] = row
    succ_d = np.linalg.norm(z[starts][succ] - z[starts + H][:, None, :], axis=-1)
    # successors farther than ``radius`` steps of driving are not the same state: dropped from the graph
    # (marked -1), except the true continuation
    far = succ_d > succ_radius * step
    far[has, 0] = False
    succ = np.where(far, -1, succ)
    return {"starts": starts.astype(np.int64), "tokens": tokens.astype(np.int64),
            "actions": actions[starts[:, None] + np.arange(H)].astype(np.int64),
            "ret": ret.astype(np.float64), "terminal": terminal, "succ": succ.astype(np.int64),
            "step_scale": np.array([step])}
