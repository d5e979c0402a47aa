"""VisualNav evaluation (Table 3 protocol): one image demo per target, N episodes, Goal and Cost.

Cost of an episode = the mean, over every position the agent occupied (start included), of its
distance to the demonstrated path (the polyline of the poses the demo frames were seen from).
Steps = steps to the goal (500 when never reached). The planner is reached in-process or over
Zenoh through the same two calls (``mask(demo)`` once, then ``plan_fn(state, seed)``).

Frames are never stored per episode (500 x 12288 bytes each); positions, tokens and timings are.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, List, Optional

import numpy as np

from sim_client.worlds.visualnav import layout as L


def run_episode(plan_fn: Callable, target: str, seed: int, demo_path: np.ndarray, replan_every: Optional[int] = None,
                env=None) -> dict:
    from sim_client.worlds.visualnav.env import VisualNavEnv

    own = env is None
    env = env or VisualNavEnv(target)
    obs, info = env.reset(seed=seed)
    positions, tokens, fallbacks, plan_ms = [info["pos"].copy()], [], [], []
    H = 8
    steps_per = min(H, replan_every or H)
    t, k, first, done = 0, 0, None, False
    while not done:
        t0 = time.perf_counter()
        plan = plan_fn(obs["observation"], seed * 1000 + k)
        plan_ms.append((time.perf_counter() - t0) * 1000)
        k += 1
        tokens.append(int(plan["token"]))
        fallbacks.append(plan.get("fallback"))
        acts = np.asarray(plan["actions"])
        for h in range(min(steps_per, len(acts))):
            obs, r, term, trunc, info = env.step(acts[h])
            t += 1
            positions.append(info["pos"].copy())
            if info["success"] and first is None:
                first = t
            if term or trunc:
                done = True
                break
    if own:
        env.close()
    pos = np.asarray(positions)
    return {"seed": seed, "target": target, "goal": first is not None, "steps": int(first or t),
            "path_cost": float(L.point_to_polyline(pos, demo_path).mean()), "positions": pos,
            "final_room": L.room_of(*pos[-1]), "tokens": tokens, "fallbacks": fallbacks, "plan_ms": plan_ms}


def summarize(episodes: List[dict]) -> dict:
    cost = np.array([e["path_cost"] for e in episodes])
    steps = np.array([e["steps"] for e in episodes])
    ms = np.concatenate([e["plan_ms"] for e in episodes])
    rooms = {}
    for e in episodes:
        rooms[e["final_room"]] = rooms.get(e["final_room"], 0) + 1
    return {"episodes": len(episodes), "goal_rate": float(np.mean([e["goal"] for e in episodes])),
            "path_cost_mean": float(cost.mean()), "path_cost_std": float(cost.std()),
            "steps_mean": float(steps.mean()), "steps_std": float(steps.std()),
            "plan_ms_p50": float(np.percentile(ms, 50)), "plan_ms_p90": float(np.percentile(ms, 90)),
            "decisions": int(len(ms)), "fallbacks": int(sum(f is not None for e in episodes for f in e["fallbacks"])),
            "final_rooms": rooms}


class InProcess:
    def __init__(self, artifacts: str, plan_overrides: Optional[dict] = None):
        import torch

        from planner_server.methods import get_method
        from planner_server.artifacts import load_config

        torch.set_num_threads(1)
        method = load_config(Path(artifacts)).get("method", "mstt")
        self.planner = get_method(method).load(artifacts, plan_overrides)

    def info(self) -> dict:
        return self.planner.info()

    def mask(self, demo, all_open: bool = False):
        m = np.ones(self.planner.codebook_size, bool) if all_open else self.planner.infer_mask(demo)
        return m, int(m.sum())

    def plan_fn(self, handle):
        return lambda state, seed: self.planner.plan(state, handle, seed=seed)

    def close(self):
        pass


class OverZenoh:
    def __init__(self, connect: str, timeout: float = 20.0, run: str = "visualnav-eval", prefix: str = "mstt"):
        from sim_client.remote import RemotePlanner

        self.remote = RemotePlanner(env="visualnav", connect=[connect], prefix=prefix, run_id=run, wait_s=timeout)

    def info(self) -> dict:
        return self.remote.info()

    def mask(self, demo, all_open: bool = False):
        if all_open:
            raise ValueError("an all-open mask is an in-process diagnostic; over Zenoh send a demo")
        mask_id, feasible = self.remote.infer_mask(np.ascontiguousarray(demo, dtype=np.uint8).reshape(len(demo), -1))
        return mask_id, len(feasible)

    def plan_fn(self, handle):
        return lambda state, seed: self.remote.plan(state, mask_id=handle, seed=seed)

    def close(self):
        self.remote.close()


def evaluate(planner, target: str, episodes: int, demo_frames: np.ndarray, demo_path: np.ndarray,
             replan_every: Optional[int] = None, all_open: bool = False, progress: bool = True) -> tuple:
    from tqdm import tqdm

    from sim_client.worlds.visualnav.env import VisualNavEnv

    handle, n_feasible = planner.mask(demo_frames.reshape(len(demo_frames), -1), all_open=all_open)
    replan = replan_every or planner.info().get("replan_every")
    env = VisualNavEnv(target)
    eps = [run_episode(planner.plan_fn(handle), target, s, demo_path, replan, env=env)
           for s in tqdm(range(episodes), desc=f"eval {target}", disable=not progress)]
    env.close()
    summ = summarize(eps)
    summ.update(target=target, feasible_tokens=n_feasible, replan_every=replan, mask="all-open" if all_open else "demo")
    return summ, eps


def add_eval_arguments(e) -> None:
    e.add_argument("--target", default="Target", choices=["Target", "Source"])
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--artifacts", help="artifact folder (in-process); default: the embedded visualnav artifacts")
    e.add_argument("--connect", help="a Zenoh endpoint of a planner server (then the planner is remote)")
    e.add_argument("--timeout", type=float, default=20.0)
    e.add_argument("--demo", help="an image demo (.npy or a folder of PNGs); default: the built-in one")
    e.add_argument("--replan-every", type=int, default=None, help="steps per decision (default: the planner's)")
    e.add_argument("--all-open", action="store_true", help="ignore the demo: every token feasible (the source policy)")
    e.add_argument("--png", help="write the top-down map of the executed trajectories here")
    e.add_argument("--json", help="write the summary here")
    e.add_argument("--quiet", action="store_true")


def embedded_path() -> Optional[str]:
    p = Path(__file__).resolve().parents[3] / "planner_server" / "embedded" / "visualnav"
    return str(p) if (p / "config.json").is_file() else None


def main_eval(args) -> int:
    from sim_client.worlds.visualnav import PAPER
    from sim_client.worlds.visualnav.demo import load_demo, record_demo

    frames, path = record_demo(args.target if args.target != "Source" else "Target")
    if args.demo:
        frames = load_demo(args.demo)
    if args.connect:
        planner = OverZenoh(args.connect, timeout=args.timeout)
    else:
        art = args.artifacts or embedded_path()
        if art is None:
            raise FileNotFoundError("no --artifacts given and no embedded visualnav artifacts")
        planner = InProcess(art)
    try:
        summ, eps = evaluate(planner, args.target, args.episodes, frames, path, args.replan_every,
                             all_open=args.all_open, progress=not args.quiet)
    finally:
        planner.close()
    paper = PAPER["MSTT"].get("Target", {})
    print(f"visualnav {args.target} ({summ['episodes']} episodes, mask {summ['mask']}, "
          f"{summ['feasible_tokens']} feasible tokens, {summ['replan_every']} steps per decision):")
    print(f"  Goal {summ['goal_rate'] * 100:.0f}%   Cost {summ['path_cost_mean']:.2f} ± {summ['path_cost_std']:.2f} m   "
          f"Steps {summ['steps_mean']:.1f} ± {summ['steps_std']:.1f}   decision p50 {summ['plan_ms_p50']:.1f} ms   "
          f"fallbacks {summ['fallbacks']}   final rooms {summ['final_rooms']}")
    print(f"  paper (Habitat, MSTT): Goal {paper.get('Goal')}  Cost {paper.get('Cost')}")
    if args.png:
        from sim_client.worlds.visualnav.plots import plot_target

        plot_target(args.target, path, eps, args.png,
                    title=f"VisualNav {args.target}: goal {summ['goal_rate'] * 100:.0f}%, "
                          f"cost {summ['path_cost_mean']:.2f} m ({summ['mask']} mask)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summ, indent=2))
    return 0
