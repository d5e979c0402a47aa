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

This module holds the geometry, the MuJoCo layer and the env; the collector, controllers, demo and
pictures live beside it (``collect``, ``control``, ``demo``, ``plots``).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim_client.worlds.fetch.spec import SPEC as FETCH

VARIANTS = ("Source", "Target")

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


# --------------------------------------------------------------------------------------------
# The MuJoCo layer
# --------------------------------------------------------------------------------------------

def _make_fetch_reach(show_box: bool, render_mode: Optional[str] = None):
    """gymnasium-robotics' MujocoFetchReachEnv with a non-colliding box site added to the model.

    The site is in both variants (so the two models are identical but for its colour); it is
    drawn only in the Target variant. Sites take no part in the physics.
    """
    import mujoco

    from sim_client.worlds.base import import_gymnasium_robotics

    import_gymnasium_robotics()        # (quietly: see there)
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
