"""One episode: a world, any planner (in-process or over Zenoh), and optional publishing.

The planner side is reached through two callables so the runner never knows which it is:
``plan_fn(state, seed) -> plan dict`` (observations (H, state_dim), actions (H, action_dim), token,
q, n_feasible, fallback) and, optionally, ``publish(episode_record)``. ``on_decision(event)``, when
given, is called after each option has been executed (the studio streams it; it may block to pause
the episode, or raise to stop it): ``event`` holds ``k`` (decision index), ``t`` (the step it was
taken at), ``plan``, ``states`` (the states from the decision on, first included), ``rewards`` of its
steps, ``info`` (per ``info_keys`` entry, as ``states``), ``return``, ``cost``, ``failed``,
``goal_step`` (first step in the goal, or None), ``done``, ``plan_ms`` and ``loop_break`` (whether
the option's first action was the runner's, below).

Loop breaking (worlds with ``World.repeat_action``, deterministic dynamics): when a decision's
observation is byte for byte that of an earlier decision of the episode, a deterministic planner
answers as before and the episode goes round the same cycle until it times out (a pixel agent
pressed against a door jamb: its frame, and so its option, never change). There the runner takes
one action drawn by ``repeat_action`` (seeded by the episode's seed and the decision index) in
place of the plan's first, then the rest of the plan; ``rec["loop_breaks"]`` lists those decisions.
An episode that never repeats an observation is untouched.
"""
from __future__ import annotations

import hashlib
import time
from typing import Callable, Optional

import gymnasium as gym
import numpy as np

from sim_client.worlds import get_world
from sim_client.worlds.base import state_of


def make_world(env: str, variant: str) -> gym.Env:
    """The registered Gymnasium env of a world's variant ("Source" or a target)."""
    world = get_world(env)
    world.register()
    return gym.make(world.env_id(variant))


def reset_options(goal) -> Optional[dict]:
    """The reset options of an episode with ``goal`` (None: the task's own goal)."""
    return None if goal is None else {"goal": np.asarray(goal, dtype=np.float64)}


def run_episode(env: str, target: str, plan_fn: Callable, seed: int, execution: str = "open_loop",
                publish: Optional[Callable[[dict], None]] = None, world: Optional[gym.Env] = None,
                replan_every: Optional[int] = None, tracking: Optional[dict] = None,
                on_decision: Optional[Callable[[dict], None]] = None, goal=None,
                loop_break: Optional[bool] = None) -> dict:
    """Run one episode; each plan is executed for ``replan_every`` steps (default: all of it).

    A plan's length is the planner's own horizon (``len(plan["actions"])``: H for MSTT, 1 for a
    reactive policy, the episode for Diffuser's open-loop plan). ``tracking``: keyword arguments of
    the world's tracker (a planner's ``info()["tracking"]``, e.g. Diffuser's gains). ``goal``: the
    episode's goal (the world's reset option; None = the task's); success, return and first arrival
    count against it (the planner learns of it through ``plan_fn``). ``loop_break``: the rule of the
    module docstring (None: where the world has ``repeat_action``)."""
    entry = get_world(env)
    if loop_break is None:
        loop_break = entry.repeat_action is not None
    elif loop_break and entry.repeat_action is None:
        raise ValueError(f"{env} has no repeat_action: loop breaking is only for worlds with deterministic dynamics")
    own = world is None
    world = world or make_world(env, target)
    if execution == "track":
        if entry.tracker is None:
            raise ValueError(f"execution 'track' is not available for {env}; use --execution open_loop")
        track = entry.tracker
    else:
        track = None
    try:
        obs, info = world.reset(seed=seed, options=reset_options(goal))
        states, actions, rewards = [np.array(state_of(obs))], [], []
        infos = {key: [np.asarray(info[key]).copy()] for key in entry.info_keys}
        options, tokens, fallbacks, plan_ms, n_feas, plan_t, n_samp = [], [], [], [], [], [], []
        cands = []                                      # per decision, where the planner sent its candidates
        cost, failed, first = 0.0, False, None
        seen: set = set()                               # the observations decisions were taken at
        breaks: list = []                               # the decisions whose first action was drawn
        t, k = 0, 0
        done = False
        while not done:
            state = state_of(obs)
            t0 = time.perf_counter()
            plan = plan_fn(state, seed * 1000 + k)
            plan_ms.append((time.perf_counter() - t0) * 1000)
            k += 1
            plan_t.append(t)
            options.append(np.asarray(plan["observations"], dtype=np.float32))
            tokens.append(int(plan["token"]))
            fallbacks.append(plan.get("fallback"))
            n_feas.append(int(plan.get("n_feasible", 0)))
            n_samp.append(int((plan.get("diagnostics") or {}).get("n_sampled", 0)))
            cands.append(plan.get("candidates"))
            first_action = None
            if loop_break:
                key = hashlib.blake2b(np.ascontiguousarray(state).tobytes(), digest_size=16).digest()
                if key in seen:
                    first_action = np.asarray(entry.repeat_action(np.random.default_rng((seed, k - 1))),
                                              dtype=np.float64)
                    breaks.append(k - 1)
                seen.add(key)
            acts = np.asarray(plan["actions"], dtype=np.float64)
            steps_per_option = min(len(acts), replan_every or len(acts))
            seg = len(states) - 1
            for h in range(steps_per_option):
                s = state_of(obs)
                if h == 0 and first_action is not None:
                    a = np.clip(first_action, -1, 1)
                else:
                    a = track(s, plan, h, **(tracking or {})) if track else np.clip(acts[h], -1, 1)
                obs, r, term, trunc, info = world.step(a)
                t += 1
                states.append(np.array(state_of(obs)))
                actions.append(np.asarray(a, dtype=np.float32))
                rewards.append(float(r))
                for key in entry.info_keys:
                    infos[key].append(np.asarray(info[key]).copy())
                cost += float(info.get("cost", 0.0))
                failed = failed or bool(info.get("failed", False))
                if info.get("success") and first is None:
                    first = t
                if term or trunc:
                    done = True
                    break
            if on_decision is not None:
                on_decision({"k": k - 1, "t": plan_t[-1], "plan": plan, "states": states[seg:], "rewards": rewards[seg:],
                             "info": {key: v[seg:] for key, v in infos.items()}, "return": float(np.sum(rewards)),
                             "cost": cost, "failed": failed, "goal_step": first, "done": done, "plan_ms": plan_ms[-1],
                             "loop_break": first_action is not None})
    finally:
        if own:
            world.close()
    rec = {
        "seed": seed, "target": target, "goal_point": None if goal is None else np.asarray(goal, np.float32),
        "return": float(np.sum(rewards)), "steps": int(first if first is not None else t),
        "goal": first is not None, "cost": cost, "failed": failed,
        # pixel states stay uint8 (a 500-step episode of 64x64x3 frames is 6 MB, 25 MB as float32)
        "states": np.asarray(states, dtype=np.uint8 if states[0].dtype == np.uint8 else np.float32), "actions": np.asarray(actions, dtype=np.float32),
        "rewards": np.asarray(rewards, dtype=np.float32), "options": options, "tokens": tokens,
        "fallbacks": fallbacks, "plan_ms": plan_ms, "n_feasible": n_feas, "plan_t": plan_t,
        "n_sampled": n_samp, "info": {k: np.asarray(v) for k, v in infos.items()},
        "loop_breaks": breaks,
    }
    if any(c is not None for c in cands):
        rec["candidates"] = cands
    if publish is not None:
        publish(rec)
    return rec


def run_policy(env: str, target: str, policy: Callable, seed: int, goal=None, world: Optional[gym.Env] = None) -> dict:
    """One episode of a scripted policy ``obs -> action`` (a world's route-knowing expert), counted as
    ``run_episode`` counts a planner's: return, first arrival (``steps``), goal, cost, failure."""
    own = world is None
    world = world or make_world(env, target)
    try:
        obs, info = world.reset(seed=seed, options=reset_options(goal))
        states, rewards = [np.array(state_of(obs))], []
        cost, failed, first, t = 0.0, False, None, 0
        while True:
            obs, r, term, trunc, info = world.step(np.clip(np.asarray(policy(obs), dtype=np.float64), -1, 1))
            t += 1
            states.append(np.array(state_of(obs)))
            rewards.append(float(r))
            cost += float(info.get("cost", 0.0))
            failed = failed or bool(info.get("failed", False))
            if info.get("success") and first is None:
                first = t
            if term or trunc:
                break
    finally:
        if own:
            world.close()
    return {"seed": seed, "target": target, "goal_point": None if goal is None else np.asarray(goal, np.float32),
            "return": float(np.sum(rewards)), "steps": int(first if first is not None else t),
            "goal": first is not None, "cost": cost, "failed": failed,
            "states": np.asarray(states, dtype=np.float32), "rewards": np.asarray(rewards, dtype=np.float32)}
