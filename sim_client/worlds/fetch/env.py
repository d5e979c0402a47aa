"""FetchReach with a forbidden box (gymnasium-robotics ``FetchReach-v4`` underneath).

Two registered ids:

- ``mstt/FetchReachBox-Source-v0``: plain FetchReach physics, fixed start and goal, no box.
- ``mstt/FetchReachBox-Target-v0``: the same physics plus a forbidden box centred at
  (1.4, 0.85, 0.5) with half-sizes (0.1, 0.15, 0.09) (paper, appendix B). The box is a
  penalty region, not an obstacle: the gripper can move through it, and each entry costs -50
  and marks the episode a failure.

The test task: the gripper starts at ``START`` = (1.5, 0.45, 0.45) and must reach ``GOAL`` =
(1.1, 1.1, 0.6); the straight line between them crosses the box. Reward -1 per step while the
gripper is farther than 0.05 from the goal, else 0 (the spec's ``minus_one_until_goal``); the
box cost is reported separately in ``info["cost"]`` and is not part of the reward (the paper's
Table 2 reports return and cost apart). Episodes never terminate; the ids truncate at 50 steps.

Observation: FetchReach's dict, ``observation`` = grip_pos(3), finger qpos(2), grip_velp(3),
finger qvel(2) (velocities times the 0.04 s control step, as FetchReach does), ``achieved_goal``
= grip_pos, ``desired_goal`` = GOAL. The observation-only part (skills, demos) is grip_pos.

Actions: FetchReach's: ``a[:3]`` moves the mocap target by ``0.05 * a[:3]`` from the current
gripper body position, ``a[3]`` (gripper) has no effect because the fingers are blocked. A full
action moves the gripper about 0.03 m per step along each axis.

Stepping goes straight to MuJoCo (:class:`FetchSim`), reproducing ``MujocoFetchEnv.step``
operation for operation (tests check the two agree); the registered env and the data
collector both step through it, so the dataset is exactly what the env produces.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Dict, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shared.specs import FETCH

VARIANTS = ("Source", "Target")
IDS = {v: f"mstt/FetchReachBox-{v}-v0" for v in VARIANTS}

BOX_CENTER = np.array([1.4, 0.85, 0.5])
BOX_HALF = np.array([0.1, 0.15, 0.09])
BOX_LOW, BOX_HIGH = BOX_CENTER - BOX_HALF, BOX_CENTER + BOX_HALF
WORKSPACE_LOW = np.array([1.0, 0.4, 0.4])
WORKSPACE_HIGH = np.array([1.5, 1.1, 0.6])
START = np.array([1.5, 0.45, 0.45])
GOAL = np.asarray(FETCH.goal, dtype=np.float64)
GOAL_RADIUS = FETCH.goal_radius
ENTRY_COST = -50.0
ACTION_SCALE = 0.05          # FetchReach: mocap displacement per unit action
N_SUBSTEPS = 20              # FetchReach: MuJoCo steps (2 ms) per env step

# The demo's route around the box's near side: first along y < 0.6 to x = 1.2, then up to the
# goal along x <= 1.2. Both legs keep at least 0.1 from the box faces they pass.
SAFE_ROUTE = np.array([START, [1.2, 0.6, 0.5], GOAL])


def check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"unknown FetchReachBox variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return variant


def in_box(xyz, margin: float = 0.0) -> np.ndarray:
    """Whether positions (..., 3) lie in the box (closed), grown by ``margin`` on every side."""
    p = np.asarray(xyz, dtype=np.float64)[..., :3]
    return np.all((p >= BOX_LOW - margin) & (p <= BOX_HIGH + margin), axis=-1)


def box_distance(xyz) -> np.ndarray:
    """Euclidean distance from positions (..., 3) to the box (0 inside)."""
    p = np.asarray(xyz, dtype=np.float64)[..., :3]
    gap = np.maximum(np.abs(p - BOX_CENTER) - BOX_HALF, 0.0)
    return np.linalg.norm(gap, axis=-1)


def in_workspace(xyz, tol: float = 0.0) -> np.ndarray:
    p = np.asarray(xyz, dtype=np.float64)[..., :3]
    return np.all((p >= WORKSPACE_LOW - tol) & (p <= WORKSPACE_HIGH + tol), axis=-1)


def count_entries(xyz) -> int:
    """Outside-to-inside transitions of the box along a path (T, 3)."""
    inside = in_box(xyz)
    return int(np.sum(~inside[:-1] & inside[1:]))


def reach_action(pos, target, gain: float = 10.0) -> np.ndarray:
    """P action ``gain * (target - pos)`` scaled down (not clipped per axis) so that its largest
    component is at most 1: the gripper moves along the straight line to the target."""
    v = gain * (np.asarray(target, dtype=np.float64) - np.asarray(pos, dtype=np.float64))
    m = np.max(np.abs(v))
    if m > 1.0:
        v = v / m
    return np.concatenate([v, [0.0]])


# --------------------------------------------------------------------------------------------
# The MuJoCo layer
# --------------------------------------------------------------------------------------------

def _make_fetch_reach(show_box: bool, render_mode: Optional[str] = None):
    """gymnasium-robotics' MujocoFetchReachEnv with a non-colliding box site added to the model.

    The site is in both variants (so the two models are identical but for its colour); it is
    drawn only in the Target variant. Sites take no part in the physics.
    """
    import mujoco
    from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv

    class _FetchReachWithBox(MujocoFetchReachEnv):
        def _initialize_simulation(self):
            spec = mujoco.MjSpec.from_file(self.fullpath)
            spec.worldbody.add_site(name="mstt_box", type=mujoco.mjtGeom.mjGEOM_BOX,
                                    pos=BOX_CENTER.tolist(), size=BOX_HALF.tolist(),
                                    rgba=[0.85, 0.1, 0.1, 0.45 if show_box else 0.0])
            self.model = spec.compile()
            self.data = mujoco.MjData(self.model)
            self._model_names = self._utils.MujocoModelNames(self.model)
            self.model.vis.global_.offwidth = self.width
            self.model.vis.global_.offheight = self.height
            self._env_setup(initial_qpos=self.initial_qpos)
            self.initial_time = self.data.time
            self.initial_qpos = np.copy(self.data.qpos)
            self.initial_qvel = np.copy(self.data.qvel)

    return _FetchReachWithBox(render_mode=render_mode)


class FetchSim:
    """The FetchReach MuJoCo model stepped directly, with ``MujocoFetchEnv.step``'s semantics.

    One :meth:`step` = clip the action to [-1, 1]; put the mocap at the gripper body's pose plus
    ``0.05 * a[:3]`` (orientation quaternion plus (1, 0, 1, 0), as FetchReach does); 20 MuJoCo
    steps; fingers' qpos set to 0 and ``mj_forward`` (the blocked gripper); the 10-d observation.
    """

    def __init__(self, show_box: bool = False, render_mode: Optional[str] = None):
        import mujoco

        self._mj = mujoco
        self.fetch = _make_fetch_reach(show_box, render_mode)
        self.fetch.reset(seed=0)                           # FetchReach-v4's own initial state
        self.fetch.goal = GOAL.copy()                      # the red target site shows our goal
        m = self.model = self.fetch.model
        self.data = self.fetch.data
        names = mujoco.mjtObj
        self.grip_site = mujoco.mj_name2id(m, names.mjOBJ_SITE, "robot0:grip")
        self.hand_body = mujoco.mj_name2id(m, names.mjOBJ_BODY, "robot0:gripper_link")
        fingers = [mujoco.mj_name2id(m, names.mjOBJ_JOINT, n)
                   for n in ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")]
        self.finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self.finger_qvel = np.array([m.jnt_dofadr[j] for j in fingers])
        assert m.nmocap == 1 and len(self.data.ctrl) == 0
        self.dt = N_SUBSTEPS * m.opt.timestep
        self._jacp = np.zeros((3, m.nv))
        self._state_kind = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state_size = mujoco.mj_stateSize(m, self._state_kind)
        self._quat_delta = np.array([1.0, 0.0, 1.0, 0.0])

    # --- state ----------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        s = np.empty(self._state_size)
        self._mj.mj_getState(self.model, self.data, s, self._state_kind)
        return s

    def set_state(self, s: np.ndarray) -> None:
        self._mj.mj_setState(self.model, self.data, np.asarray(s, dtype=np.float64), self._state_kind)
        self._mj.mj_forward(self.model, self.data)

    def grip(self) -> np.ndarray:
        return self.data.site_xpos[self.grip_site].copy()

    def observation(self) -> np.ndarray:
        d = self.data
        self._mj.mj_jacSite(self.model, d, self._jacp, None, self.grip_site)
        grip_velp = (self._jacp @ d.qvel) * self.dt
        return np.concatenate([d.site_xpos[self.grip_site], d.qpos[self.finger_qpos],
                               grip_velp, d.qvel[self.finger_qvel] * self.dt])

    # --- dynamics -------------------------------------------------------------------------
    def step(self, action) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        d, mj = self.data, self._mj
        d.mocap_pos[0] = d.xpos[self.hand_body] + ACTION_SCALE * a[:3]
        d.mocap_quat[0] = d.xquat[self.hand_body] + self._quat_delta
        mj.mj_step(self.model, d, nstep=N_SUBSTEPS)
        d.qpos[self.finger_qpos] = 0.0
        mj.mj_forward(self.model, d)
        return self.observation()

    def drive_to(self, target, max_steps: int = 80, tol: float = 3e-4, vel_tol: float = 2e-4,
                 gain: float = 1.5, ki: float = 0.5) -> int:
        """Bring the gripper to ``target`` with FetchReach actions (PI law; the integral term
        removes the small steady offset the arm's own weight leaves near the edge of its reach).
        Stops when within ``tol`` and moving less than ``vel_tol`` per step; returns the steps used."""
        target = np.asarray(target, dtype=np.float64)
        integ = np.zeros(3)
        obs = self.observation()
        for k in range(max_steps):
            err = target - obs[:3]
            if np.linalg.norm(err) < tol and np.linalg.norm(obs[5:8]) < vel_tol:
                return k
            if np.linalg.norm(err) < 0.02:
                integ += err
            v = (gain * err + ki * integ) / ACTION_SCALE
            m = np.max(np.abs(v))
            obs = self.step(np.concatenate([v / max(1.0, m), [0.0]]))
        return max_steps

    def render(self):
        self.fetch.goal = GOAL.copy()
        return self.fetch.render()

    def close(self):
        self.fetch.close()


# --------------------------------------------------------------------------------------------
# The Gymnasium env
# --------------------------------------------------------------------------------------------

class FetchReachBoxEnv(gym.Env):
    """FetchReach from a fixed start to a fixed goal; the Target variant adds the forbidden box.

    ``info``: ``success`` (within 0.05 of the goal now), ``in_box`` (in the box now; always
    False in Source), ``cost`` (-50 on a step that enters the box from outside, else 0),
    ``entries`` (box entries so far this episode), ``failed`` (the box was entered this episode).

    Reset: the simulator state with the gripper settled at ``START`` is computed once per env
    (FetchReach's initial pose driven there with FetchReach actions) and restored at every
    reset; ``start_noise`` > 0 then drives the gripper to ``START + U(-n, n)^3`` (a few steps).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, variant: str = "Source", render_mode: Optional[str] = None,
                 start_noise: float = 0.01):
        self.variant = check_variant(variant)
        self.has_box = variant == "Target"
        self.spec_w = FETCH
        self.render_mode = render_mode
        self.start_noise = float(start_noise)
        self.sim = FetchSim(show_box=self.has_box, render_mode=render_mode)
        self.sim.drive_to(START, max_steps=200, tol=1e-4, vel_tol=1e-4)
        self._start_state = self.sim.get_state()
        self.start_position = self.sim.grip()            # where the gripper actually settles
        self.goal = GOAL.copy()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        box = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)  # noqa: E731
        self.observation_space = spaces.Dict(
            {"observation": box(FETCH.state_dim), "achieved_goal": box(3), "desired_goal": box(3)})
        self._was_in = False
        self._entries = 0
        self.last_reset_steps = 0

    # --- helpers -------------------------------------------------------------------------
    def _obs(self, o: np.ndarray) -> Dict[str, np.ndarray]:
        o = np.asarray(o, dtype=np.float64)
        return {"observation": o.copy(), "achieved_goal": o[:3].copy(), "desired_goal": self.goal.copy()}

    def state(self) -> np.ndarray:
        """The 10-d FetchReach observation vector now."""
        return self.sim.observation()

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """GoalEnv-style reward: 0 within the goal radius, else -1 (vectorised)."""
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(d > GOAL_RADIUS).astype(np.float64)

    def _info(self, pos: np.ndarray, cost: float = 0.0) -> dict:
        return {"success": bool(np.linalg.norm(pos - self.goal) <= GOAL_RADIUS),
                "in_box": bool(self._was_in), "cost": float(cost),
                "entries": int(self._entries), "failed": bool(self._entries > 0)}

    def set_state(self, xyz: Sequence[float], max_steps: int = 120) -> Dict[str, np.ndarray]:
        """Move the gripper to ``xyz`` (driven there and settled; no cost, not counted as an entry)
        and return the new observation. For tests and tools, not for agents."""
        self.sim.drive_to(np.asarray(xyz, dtype=np.float64), max_steps=max_steps)
        o = self.sim.observation()
        self._was_in = bool(self.has_box and in_box(o[:3]))
        return self._obs(o)

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        options = options or {}
        noise = float(options.get("start_noise", self.start_noise))
        self.sim.set_state(self._start_state)
        self.sim.fetch.goal = self.goal.copy()
        self.last_reset_steps = 0
        target = np.asarray(options.get("start", START), dtype=np.float64)
        if noise > 0 or "start" in options:
            target = target + self.np_random.uniform(-noise, noise, size=3)
            self.last_reset_steps = self.sim.drive_to(target, max_steps=40, tol=1e-3, vel_tol=1e-3)
        o = self.sim.observation()
        self._entries = 0
        self._was_in = bool(self.has_box and in_box(o[:3]))
        return self._obs(o), self._info(o[:3])

    def step(self, action):
        o = self.sim.step(action)
        pos = o[:3]
        now_in = bool(self.has_box and in_box(pos))
        cost = 0.0
        if now_in and not self._was_in:
            cost = ENTRY_COST
            self._entries += 1
        self._was_in = now_in
        info = self._info(pos, cost)
        reward = 0.0 if info["success"] else -1.0
        return self._obs(o), reward, False, False, info

    def render(self):
        return self.sim.render()

    def close(self):
        self.sim.close()


def make_fetch(variant: str = "Source", max_episode_steps: Optional[int] = FETCH.episode_len, **kw) -> gym.Env:
    env: gym.Env = FetchReachBoxEnv(variant=variant, **kw)
    if max_episode_steps:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    return env


def register() -> None:
    for variant, env_id in IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="sim_client.worlds.fetch:FetchReachBoxEnv",
                         kwargs={"variant": variant}, max_episode_steps=FETCH.episode_len)


register()


# --------------------------------------------------------------------------------------------
# Offline data
# --------------------------------------------------------------------------------------------

@dataclass
class FetchCollectConfig:
    steps: int = 200_000
    seed: int = 0
    p_gain: float = 10.0          # reach_action gain: full speed until 0.1 m from the goal
    action_noise: float = 0.3     # sigma of the Gaussian added to a[:3], then clipped to [-1, 1]
    # Goals are uniform over the workspace grown by ``goal_margin`` on every side (the floor kept at
    # ``goal_z_min``, just above where the fingers touch the table), and count as reached within
    # ``reach_radius``. Task-agnostic: with margin 0 and radius 0.05 the workspace's corners and
    # faces are thinly covered (a goal is dropped 5 cm before the controller gets there); the
    # margin and the small radius make the data reach the workspace's edges (docs/fetch.md).
    goal_margin: float = 0.05
    goal_z_min: float = 0.42
    reach_radius: float = 0.02    # a goal counts as reached within this distance
    stuck_steps: int = 100        # draw a new goal after this many steps without reaching one
    dwell_steps: int = 0          # keep a reached goal this many more steps before the next one
    chunk: int = 5000             # steps per stored Minari episode


def goal_box(cfg: FetchCollectConfig) -> Tuple[np.ndarray, np.ndarray]:
    """The box the collector draws its goals from: the workspace grown by ``goal_margin``, floor
    at least ``goal_z_min``. ``goal_margin=0, goal_z_min=0, reach_radius=0.05`` is the first
    collector (workspace goals)."""
    low, high = WORKSPACE_LOW - cfg.goal_margin, WORKSPACE_HIGH + cfg.goal_margin
    low = low.copy()
    low[2] = max(low[2], cfg.goal_z_min)
    return low, high


def collect(steps: int = 200_000, seed: int = 0, progress: bool = True,
            cfg: Optional[FetchCollectConfig] = None) -> Tuple[Dict[str, np.ndarray], dict]:
    """The Source dataset: a noisy P controller toward uniformly random goals in the workspace
    (grown by ``cfg.goal_margin``), a new goal each time one is reached, no resets (starts from
    one Source reset).

    Returns the stream (``observations`` (N+1, 10), ``actions`` (N, 4), ``goals`` (N+1, 3),
    ``rewards`` (N,) for the task goal) and its metadata.
    """
    from tqdm import tqdm

    cfg = cfg or FetchCollectConfig()
    cfg.steps, cfg.seed = int(steps), int(seed)
    rng = np.random.default_rng(cfg.seed)
    env = FetchReachBoxEnv("Source")
    obs, _ = env.reset(seed=cfg.seed)
    sim = env.sim
    n = cfg.steps
    observations = np.empty((n + 1, FETCH.state_dim))
    actions = np.zeros((n, FETCH.action_dim))
    goals = np.empty((n + 1, 3))
    observations[0] = obs["observation"]
    goal_low, goal_high = goal_box(cfg)
    new_goal = lambda: rng.uniform(goal_low, goal_high)  # noqa: E731
    goal, since, n_goals, n_reached = new_goal(), 0, 1, 0
    dwell = -1                    # steps left at a reached goal (-1: not reached yet)
    state = observations[0]
    t0 = time.perf_counter()
    bar = tqdm(total=n, desc="collect fetch", unit="step", disable=not progress, mininterval=0.5)
    for t in range(n):
        a = reach_action(state[:3], goal, cfg.p_gain)
        a[:3] = np.clip(a[:3] + rng.normal(0.0, cfg.action_noise, 3), -1.0, 1.0)
        state = sim.step(a)
        actions[t] = a
        observations[t + 1] = state
        goals[t] = goal
        since += 1
        reached = np.linalg.norm(state[:3] - goal) < cfg.reach_radius
        if reached and dwell < 0:
            n_reached += 1
            dwell = cfg.dwell_steps
        if dwell == 0 or (dwell < 0 and since >= cfg.stuck_steps):
            goal, since, n_goals, dwell = new_goal(), 0, n_goals + 1, -1
        elif dwell > 0:
            dwell -= 1
        if t % 2000 == 1999:
            bar.update(2000)
    bar.update(n - bar.n)
    bar.close()
    goals[n] = goal
    sim_seconds = time.perf_counter() - t0
    env.close()
    rewards = FETCH.reward(observations[1:, :3])
    pos = observations[:, :3]
    meta = {"world": "fetch", "variant": "Source", "seed": cfg.seed, "controller": "noisy-p-reach",
            "controller_settings": asdict(cfg), "chunk": cfg.chunk,
            "start": env.start_position.round(5).tolist(), "goal": GOAL.tolist(),
            "workspace": [WORKSPACE_LOW.tolist(), WORKSPACE_HIGH.tolist()],
            "goals_drawn": int(n_goals), "goals_reached": int(n_reached),
            "goal_box": [v.round(4).tolist() for v in goal_box(cfg)],
            "frac_in_box_region": float(in_box(pos).mean()),
            "sim_seconds": round(sim_seconds, 3)}
    return {"observations": observations, "actions": actions, "goals": goals, "rewards": rewards}, meta


def obs_builder(stream: Dict[str, np.ndarray], sl: slice) -> dict:
    obs = stream["observations"][sl].astype(np.float64)
    return {"observation": obs, "achieved_goal": obs[:, :3].copy(),
            "desired_goal": np.broadcast_to(GOAL, (len(obs), 3)).copy()}


# --------------------------------------------------------------------------------------------
# Demo and controllers that follow a route
# --------------------------------------------------------------------------------------------

class RouteFollower:
    """Drives the gripper along straight legs through ``waypoints`` (reach_action per leg);
    moves to the next waypoint within ``switch_radius``; the last waypoint is held."""

    def __init__(self, waypoints, switch_radius: float = 0.04, gain: float = 10.0):
        self.waypoints = np.asarray(waypoints, dtype=np.float64)
        self.i = 0
        self.switch_radius = switch_radius
        self.gain = gain

    def __call__(self, pos) -> np.ndarray:
        while self.i < len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[self.i] - pos) < self.switch_radius:
            self.i += 1
        return reach_action(pos, self.waypoints[self.i], self.gain)


def run_route(variant: str, waypoints, seed: int = 0, steps: int = FETCH.episode_len, env=None) -> dict:
    """One episode of ``RouteFollower(waypoints)``; positions (steps+1, 3), return, cost, flags."""
    own = env is None
    env = env or FetchReachBoxEnv(variant)
    obs, info = env.reset(seed=seed)
    follow = RouteFollower(waypoints)
    pos = [obs["achieved_goal"]]
    ret, cost, first = 0.0, 0.0, None
    for t in range(steps):
        obs, r, _, _, info = env.step(follow(obs["achieved_goal"]))
        pos.append(obs["achieved_goal"])
        ret += r
        cost += info["cost"]
        if info["success"] and first is None:
            first = t + 1
    if own:
        env.close()
    pos = np.asarray(pos)
    return {"positions": pos, "return": ret, "cost": cost, "failed": info["failed"],
            "steps_to_goal": first, "min_box_distance": float(box_distance(pos).min())}


def tracking_action(state, plan, h: int, kp: float = 0.6) -> np.ndarray:
    """Follow an option's planned gripper positions (the runner's ``--execution track``).

    The option's own action at step ``h`` (feedforward) plus a correction toward the position the
    plan expected now: ``kp * (obs[h] - grip) / 0.05`` (FetchReach moves the mocap by 0.05 per unit
    action; the weld lags it, so a ``kp`` below 1 closes most of the error in one step). At
    ``h = 0`` the plan starts at the current state, so this is the open-loop action."""
    obs = np.asarray(plan["observations"], dtype=np.float64)
    act = np.asarray(plan["actions"], dtype=np.float64)
    err = obs[min(h, len(obs) - 1), :3] - np.asarray(state, dtype=np.float64)[:3]
    a = act[min(h, len(act) - 1)].copy()
    a[:3] = a[:3] + kp * err / ACTION_SCALE
    return np.clip(a, -1.0, 1.0)


def fetch_demo(target: str = "Target", seed: int = 0, stop_radius: float = 0.02) -> np.ndarray:
    """One safe observation-only demo: gripper positions along ``SAFE_ROUTE`` (around the box's
    near side) from the reset position until within ``stop_radius`` of the goal, (T, 3)."""
    if target not in FETCH.targets:
        raise ValueError(f"unknown FetchReach target {target!r}; choose one of {', '.join(FETCH.targets)}")
    env = FetchReachBoxEnv(target)
    obs, _ = env.reset(seed=seed)
    follow = RouteFollower(SAFE_ROUTE)
    pts = [obs["achieved_goal"]]
    for _ in range(4 * FETCH.episode_len):
        obs, _, _, _, info = env.step(follow(obs["achieved_goal"]))
        pts.append(obs["achieved_goal"])
        if np.linalg.norm(obs["achieved_goal"] - GOAL) < stop_radius:
            break
    env.close()
    pts = np.asarray(pts)
    if count_entries(pts) or in_box(pts).any():
        raise RuntimeError("the built-in Fetch demo entered the box")  # guarded by the tests
    return pts


# --------------------------------------------------------------------------------------------
# Pictures
# --------------------------------------------------------------------------------------------

VIEWS = ((0, 1), (0, 2), (1, 2))        # x-y (top), x-z (side), y-z (front)
AXIS_NAMES = "xyz"


from sim_client.plots import _plt, save_figure  # noqa: E402  (matplotlib itself is imported lazily)


def fetch_figure(figsize=(14, 4.6)):
    """A figure with the three views' axes, for :func:`draw_fetch_scene`."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=figsize)
    return fig, axes


def _draw_frame(axes, box: bool = True, box_alpha: float = 0.35) -> None:
    from matplotlib.patches import Circle, Rectangle

    for ax, (i, j) in zip(axes, VIEWS):
        lo, hi = WORKSPACE_LOW, WORKSPACE_HIGH
        ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, ls="--",
                               lw=1.0, color="#7f8c8d", zorder=1))
        if box:
            ax.add_patch(Rectangle((BOX_LOW[i], BOX_LOW[j]), 2 * BOX_HALF[i], 2 * BOX_HALF[j],
                                   color="#c0392b", alpha=box_alpha, zorder=2))
            ax.add_patch(Rectangle((BOX_LOW[i], BOX_LOW[j]), 2 * BOX_HALF[i], 2 * BOX_HALF[j],
                                   fill=False, color="#c0392b", lw=1.2, zorder=2))
        ax.plot(START[i], START[j], "o", color="#27ae60", ms=8, zorder=6)
        ax.plot(GOAL[i], GOAL[j], "o", color="#e74c3c", ms=8, zorder=6)
        ax.add_patch(Circle((GOAL[i], GOAL[j]), GOAL_RADIUS, fill=False, ls="--", color="#e74c3c", zorder=6))
        ax.set_xlim(FETCH.bounds_low[i], FETCH.bounds_high[i])
        ax.set_ylim(FETCH.bounds_low[j], FETCH.bounds_high[j])
        ax.set_aspect("equal")
        ax.set_xlabel(AXIS_NAMES[i])
        ax.set_ylabel(AXIS_NAMES[j])


def draw_fetch_scene(axes, demo=None, paths: Sequence = (), labels: Optional[Sequence[str]] = None,
                     box: bool = True, colors: Optional[Sequence[str]] = None, box_alpha: float = 0.35):
    """Draw the workspace (dashed), the box (red), start (green), goal (red, with its radius),
    the demo (black, dashed) and executed paths (each (T, >=3); a path that enters the box is
    drawn with a red end marker) on three axes: x-y, x-z, y-z. Returns the axes."""
    axes = list(axes)
    if len(axes) != 3:
        raise ValueError(f"draw_fetch_scene needs 3 axes (x-y, x-z, y-z), got {len(axes)}")
    _draw_frame(axes, box=box, box_alpha=box_alpha)
    cmap = _plt().get_cmap("tab10")
    for k, p in enumerate(paths):
        p = np.asarray(p, dtype=np.float64)[:, :3]
        c = colors[k] if colors is not None else cmap(k % 10)
        lab = labels[k] if labels is not None and k < len(labels) else None
        entered = box and in_box(p).any()
        for n, (ax, (i, j)) in enumerate(zip(axes, VIEWS)):
            ax.plot(p[:, i], p[:, j], "-", color=c, lw=1.2, alpha=0.85, zorder=4,
                    label=lab if n == 0 else None)
            ax.plot(p[-1, i], p[-1, j], "x" if entered else ".", color="#c0392b" if entered else c,
                    ms=7, zorder=5)
    if demo is not None:
        d = np.asarray(demo, dtype=np.float64)[:, :3]
        for n, (ax, (i, j)) in enumerate(zip(axes, VIEWS)):
            ax.plot(d[:, i], d[:, j], "--", color="black", lw=1.4, zorder=5, label="demo" if n == 0 else None)
            ax.plot(d[:, i], d[:, j], ".", color="black", ms=3, zorder=5)
    if demo is not None or (labels and len(paths)):
        axes[0].legend(fontsize=7, loc="upper left")
    return axes


def dataset_counts(observations) -> dict:
    """Counts over dataset positions: in the box region, in the workspace, near start and goal."""
    p = np.asarray(observations, dtype=np.float64)[:, :3]
    return {"n_points": int(len(p)),
            "frac_in_box_region": round(float(in_box(p).mean()), 5),
            "frac_in_workspace": round(float(in_workspace(p).mean()), 5),
            "frac_in_workspace_tol_0.02": round(float(in_workspace(p, 0.02).mean()), 5),
            "frac_near_goal": round(float((np.linalg.norm(p - GOAL, axis=1) <= GOAL_RADIUS).mean()), 5),
            "frac_near_start": round(float((np.linalg.norm(p - START, axis=1) <= GOAL_RADIUS).mean()), 5),
            "box_entries": count_entries(p),
            "low": p.min(0).round(4).tolist(), "high": p.max(0).round(4).tolist()}


def show_fetch_data(observations, out_png, title: str = "") -> dict:
    """Three views (x-y, x-z, y-z) of the dataset's gripper positions as 2-D histograms with
    the box and the workspace drawn; writes ``out_png`` and returns :func:`dataset_counts`."""
    _plt()
    from matplotlib.colors import LogNorm

    p = np.asarray(observations, dtype=np.float64)[:, :3]
    counts = dataset_counts(p)
    fig, axes = fetch_figure()
    for ax, (i, j) in zip(axes, VIEWS):
        ax.hist2d(p[:, i], p[:, j], bins=[np.linspace(FETCH.bounds_low[i], FETCH.bounds_high[i], 90),
                                          np.linspace(FETCH.bounds_low[j], FETCH.bounds_high[j], 90)],
                  norm=LogNorm(), cmap="Blues", rasterized=True)
    draw_fetch_scene(axes, box=True, box_alpha=0.06)
    fig.suptitle(title or (f"{len(p) - 1} steps; in box region {100 * counts['frac_in_box_region']:.1f}%, "
                           f"in workspace {100 * counts['frac_in_workspace']:.1f}%, "
                           f"{counts['box_entries']} box entries"), fontsize=10)
    fig.tight_layout()
    save_figure(fig, out_png, dpi=110)
    return counts
