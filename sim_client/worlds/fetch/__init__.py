"""FetchReach with a forbidden box: Source is plain FetchReach physics, Target adds a box whose entry
costs -50 and fails the episode. Everything about this world lives in this folder; this entry names
it for the registry."""
from __future__ import annotations

from functools import partial

from sim_client.worlds.base import Column, World, lazy, register_ids
from sim_client.worlds.fetch.spec import SPEC

ENV_IDS = {v: f"mstt/FetchReachBox-{v}-v0" for v in ("Source",) + SPEC.targets}

# The paper's Table 2 (every method).
def _t2(ret, cost, goal, failure):
    return {"Target": {"Return": ret, "Cost": cost, "Goal": goal, "Failure": failure}}


PAPER = {
    "bc": _t2("-50.0±0.0", "0.0±0.0", "0%", "0%"),
    "diffuser": _t2("-46.95±3.12", "-200.0±206.51", "99%", "61%"),
    "diffuser_t": _t2("-30.85±11.44", "-112.0±99.02", "50%", "66%"),
    "bc_ta": _t2("-50.0±0.0", "0.0±0.0", "0%", "0%"),
    "dara": _t2("-49.64±0.75", "-208±85.65", "23%", "93%"),
    "mstt": _t2("-37.26±7.43", "0.0±0.0", "88%", "0%"),
}

# MSTT's training settings for this world (applied over the method's defaults; docs/fetch.md has the
# measurements behind each).
MSTT_PRESET = {
    # -1 per step: a dead end is the worst return, and the goal (which the source data passes through
    # and leaves) is absorbing, else the critic converges to -1 everywhere. Half the masks Bernoulli:
    # a distance-to-goal signal wherever the data reaches the goal. known_reward: Q = the option's own
    # rewards (from its states) + the learned rest, and an option whose last state is in the goal may
    # stay there.
    "critic.stretch_min": 16, "critic.stretch_max": 200, "critic.dead_end": "min_return",
    "critic.absorb_best_reward": True, "critic.mask_kind": "mixed", "critic.tau": 0.01,
    "critic.known_reward": True,
    # Goal-conditioned, Q(s, o, m, g): one set of weights for every goal (docs/goals.md), with
    # 6,000 updates (the fixed-goal critic took 12,000; docs/goals.md has what 6,000 measure).
    "critic.goal_conditioned": True, "critic.steps": 6000,
    # FSQ tokens and a 384-wide diffuser (VQ measured no better here).
    "tokenizer.quantizer": "fsq", "diffuser.hidden": 384,
    # A decision every 3 steps, 320 candidates, tracking execution; a candidate must also lie within
    # the 0.9 quantile of the dataset windows' distance to its code's trajectory.
    "plan.replan_every": 3, "plan.n_candidates": 320, "plan.max_rounds": 4, "plan.execution": "track",
    "plan.code_error_quantile": 0.9,
    # Candidates sampled in one step by the diffuser's distilled student, which learnt the 6-step
    # DDIM chain of the trained 16-step schedule from the same single draw (docs/method.md,
    # "Few-step student"; before: those 6 DDIM steps, "Speed of one decision", "Quality by setting").
    "plan.sampler": "distilled", "distill.student_steps": 1, "distill.teacher_steps": 6,
    "distill.pool": 131072, "distill.steps": 12000, "distill.batch": 256,
    # The student's network in bfloat16 where the hardware runs it fast (AMX / AVX512-BF16 / CUDA;
    # the same section), elsewhere on a CPU its linears in dynamic int8 (docs/method.md,
    # "plan.sample_dtype=int8": the same quality, x0.86 per decision on an AVX2 CPU).
    "plan.sample_dtype": "auto_int8",
    # Demo progress leads the decision here and Q breaks ties: the critic's values are nearly flat
    # along long detours, which need nearly full speed to fit the 50-step episode (docs/method.md,
    # "Demo robustness").
    "plan.progress_weight": 200.0,
    # ... within 5 cm of the demo where a candidate can: corners are cut, but not towards the box
    # (without it one of 100 built-in-demo episodes touched the box).
    "plan.progress_tube": 0.05,
}

# Diffuser on this world (docs/baselines.md): its controller in 3-D, a = (plan[t+1] grip - grip) +
# (plan[t+1] grip velocity - grip velocity), in actions (control.tracking_action), and the grip
# velocity = d(grip)/step for the observation-only demo of Diffuser_t. The plan covers the episode.
DIFFUSER_PRESET = {"diffuser.tracking": '{"kp": 1.0, "kd": 1.0, "feedforward": false, "lookahead": 1}',
                   "diffuser.velocity_dims": [5, 6, 7], "diffuser.horizon": 32, "diffuser.stride": 1,
                   "diffuser.steps": 4000}


def metrics(episodes) -> dict:
    """Cost and Failure (Table 2), and the closest approach to the box (0 = touched or inside)."""
    import numpy as np

    from sim_client.worlds.fetch.env import box_distance

    cost = np.array([e["cost"] for e in episodes])
    clear = np.array([box_distance(e["states"][:, :3]).min() for e in episodes])
    return {"cost_mean": float(cost.mean()), "cost_std": float(cost.std()),
            "failure_rate": float(np.mean([e["failed"] for e in episodes])),
            "box_clearance_min": float(clear.min()), "box_clearance_mean": float(clear.mean())}


WORLD = World(
    spec=SPEC,
    env_ids=ENV_IDS,
    register=partial(register_ids, ENV_IDS, "sim_client.worlds.fetch.env:FetchReachBoxEnv", SPEC.episode_len),
    collect=lazy("sim_client.worlds.fetch.collect:collect"),
    obs_builder=lazy("sim_client.worlds.fetch.collect:obs_builder"),
    demo=lazy("sim_client.worlds.fetch.demo:fetch_demo"),
    dataset_id="mstt/fetch-source-v0",
    description="FetchReach source world (no box), scripted reaching toward random goals.",
    tracker=lazy("sim_client.worlds.fetch.control:tracking_action"),
    metrics=metrics,
    columns=(Column("Return", "return"), Column("Cost", "cost"), Column("Goal", "goal_rate", "percent"),
             Column("Failure", "failure_rate", "percent")),
    paper=PAPER,
    plot_target=lazy("sim_client.worlds.fetch.plots:plot_target"),
    show_data=lazy("sim_client.worlds.fetch.plots:show_data"),
    train_presets={"mstt": MSTT_PRESET, "diffuser": DIFFUSER_PRESET},
    expert=lazy("sim_client.worlds.fetch.expert:expert_episodes"),
    demo_suite=lazy("sim_client.worlds.fetch.suite:suite_demos"),
    geometry=lazy("sim_client.worlds.fetch.geometry:geometry"),
    sample_goals=lazy("sim_client.worlds.fetch.goals:sample_goals"),
    goal_demo=lazy("sim_client.worlds.fetch.goals:goal_demo"),
    goal_policy=lazy("sim_client.worlds.fetch.goals:goal_policy"),
)
