"""A maze world's Gymnasium environment: gymnasium-robotics's PointMaze on a layout's map, in the
maze frame (:mod:`sim_client.worlds.maze.layout`).

Observation: ``{"observation": [x, y, vx, vy], "achieved_goal": [x, y], "desired_goal": goal}``.
Reward 1.0 while within 0.5 of the goal cell's centre, else 0; never terminates (the agent keeps
earning); the registered ids truncate at the world's episode length. A reset puts the ball at a
start cell (one drawn at random when the map has several) plus uniform noise of ``position_noise``.
``reset(options={"goal": (x, y)})`` sets the episode's goal (reward, ``success``, ``desired_goal``, the
target site; checked against the maze's goal bounds, the box inside the outer walls); without it the
goal is the map's goal cell.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim_client.worlds.maze.layout import GOAL_RADIUS, MazeLayout


class MazeEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, layout: Union[MazeLayout, Mapping], variant: str = "Source", render_mode: Optional[str] = None,
                 position_noise: float = 0.25):
        from sim_client.worlds.base import import_gymnasium_robotics

        import_gymnasium_robotics()        # (quietly: see there)
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

        self.layout = layout if isinstance(layout, MazeLayout) else MazeLayout.from_dict(layout)
        self.variant = self.layout.check_variant(variant)
        self.offset = self.layout.offset
        self.render_mode = render_mode
        self.position_noise = float(position_noise)
        self._pm = PointMazeEnv(maze_map=self.layout.maze_map(variant), render_mode=render_mode,
                                continuing_task=True, reset_target=False)
        # gymnasium-robotics writes the maze's XML to /tmp/ant_maze<time>.xml and never removes it
        # (one file per environment built); the model is in memory now, so the file can go.
        xml = getattr(self._pm, "tmp_xml_file_path", None)
        if xml and Path(xml).name.startswith("ant_maze"):
            Path(xml).unlink(missing_ok=True)
        self.goal = np.asarray(self.layout.goal, dtype=np.float64)
        self.spec_w = None                 # the world's spec (its goal check); default: the layout's
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        box = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)  # noqa: E731
        self.observation_space = spaces.Dict(
            {"observation": box(4), "achieved_goal": box(2), "desired_goal": box(2)})

    # --- helpers -------------------------------------------------------------------------
    @property
    def sim(self):
        """The underlying MuJoCo PointEnv (no task logic)."""
        return self._pm.point_env

    def _obs(self, point_obs: np.ndarray) -> Dict[str, np.ndarray]:
        o = np.asarray(point_obs, dtype=np.float64).copy()
        o[:2] += self.offset
        return {"observation": o, "achieved_goal": o[:2].copy(), "desired_goal": self.goal.copy()}

    def sim_step(self, action) -> np.ndarray:
        """One step of the point alone (same dynamics as :meth:`step`, no task logic): the new
        state [x, y, vx, vy] in the maze frame."""
        state = np.asarray(self.sim.step(action)[0], dtype=np.float64).copy()
        state[:2] += self.offset
        return state

    def set_state(self, xy: Sequence[float], vel: Sequence[float] = (0.0, 0.0)) -> Dict[str, np.ndarray]:
        """Teleport the ball (maze frame); returns the new observation."""
        qpos = np.asarray(xy, dtype=np.float64) - self.offset
        self.sim.set_state(qpos, np.asarray(vel, dtype=np.float64))
        return self._obs(np.concatenate([self.sim.data.qpos, self.sim.data.qvel]))

    def state(self) -> np.ndarray:
        return self._obs(np.concatenate([self.sim.data.qpos, self.sim.data.qvel]))["observation"]

    def _info(self, xy: np.ndarray) -> dict:
        return {"success": bool(np.linalg.norm(xy - self.goal) <= GOAL_RADIUS)}

    def check_goal(self, goal) -> np.ndarray:
        """An episode's goal (x, y) in the maze frame, inside the goal bounds; ``ValueError`` if not."""
        spec = self.spec_w
        if spec is None:
            from sim_client.worlds.maze.world import maze_spec

            spec = self.spec_w = maze_spec(self.layout, "maze")
        return np.asarray(spec.check_goal(goal), dtype=np.float64)

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        starts = self.layout.starts
        cell = starts[0] if len(starts) == 1 else starts[int(self.np_random.integers(len(starts)))]
        start = np.asarray(cell, dtype=np.float64)
        if options and "start" in options:
            start = np.asarray(options["start"], dtype=np.float64)
        noise = self.np_random.uniform(-self.position_noise, self.position_noise, size=2)
        # the episode's goal: options["goal"] (a point of the goal bounds), else the map's goal cell
        goal = options.get("goal") if options else None
        self.goal = np.asarray(self.layout.goal, dtype=np.float64) if goal is None else self.check_goal(goal)
        # Let PointMaze seed its own generators, then put the ball and goal where we want them.
        self._pm.reset(seed=None if seed is None else int(seed),
                       options={"reset_cell": np.array(self.layout.cell_rowcol(cell)),
                                "goal_cell": np.array(self.layout.cell_rowcol(self.layout.goal))})
        self._pm.goal = self.goal - self.offset
        self._pm.update_target_site_pos()
        obs = self.set_state(start + noise, (0.0, 0.0))
        return obs, self._info(obs["achieved_goal"])

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        point_obs, _, _, _, _ = self.sim.step(a)
        obs = self._obs(point_obs)
        info = self._info(obs["achieved_goal"])
        reward = 1.0 if info["success"] else 0.0
        return obs, reward, False, False, info

    def render(self):
        return self.sim.render()

    def close(self):
        self._pm.close()
