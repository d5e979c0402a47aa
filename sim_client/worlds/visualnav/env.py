"""The VisualNav Gymnasium env on MiniWorld: first-person 64x64 RGB, three discrete actions.

Headless rendering goes through pyglet's EGL mode, which must be switched on before pyglet opens
anything, so this module sets ``pyglet.options["headless"]`` before it imports miniworld (set
``MSTT_PYGLET_WINDOW=1`` to get a normal window instead).

Spaces:

- observation: ``Box(0, 255, (64, 64, 3), uint8)`` — the RGB frame, as an image (so Gymnasium's
  image wrappers apply); nothing else. Position and heading are in ``info`` only (``pos`` (x, z),
  ``dir`` radians, ``room``), for evaluation and plots. A method that wants a vector flattens it
  (row-major: ``state_dim`` = 12288 in the world's spec).
- action: ``Box(-1, 1, (3,))``, read as the argmax over (turn_left, turn_right, move_forward) — a
  one-hot vector is exactly one discrete action; a plain int 0/1/2 is accepted too.

Reward: 1 at the step the agent first comes within ``GOAL_RADIUS`` of the goal (the episode then
terminates), else 0; truncated at 500 steps. ``info["success"]`` says whether the goal is reached.
"""
from __future__ import annotations

import math
import os
import threading

import numpy as np

import pyglet

if not os.environ.get("MSTT_PYGLET_WINDOW"):
    pyglet.options["headless"] = True

import gymnasium as gym  # noqa: E402
from gymnasium import spaces  # noqa: E402
import miniworld.miniworld as _mw  # noqa: E402
from miniworld.entity import Box as MWBox  # noqa: E402
from miniworld.miniworld import MiniWorldEnv  # noqa: E402
from miniworld.opengl import FrameBuffer as _FrameBuffer  # noqa: E402
from miniworld.params import DEFAULT_PARAMS  # noqa: E402

from sim_client.worlds.visualnav import layout as L  # noqa: E402

IMG = 64
OBS_SHAPE = (IMG, IMG, 3)
OBS_DIM = IMG * IMG * 3
# pyglet's GL state (its current context, its function table, the frame-buffer class patched below)
# is process-global, not per thread ("XXX not per-thread" in pyglet's Context.set_current), and an EGL
# context is current in one thread only: two threads building or rendering MiniWorld envs (the
# studio's lanes and its page handler) made frame buffers incomplete and raised "No GL context". So
# every MiniWorld call of this module runs on one thread per process, made on first use.
_GL_THREAD = {"pool": None, "ident": None}
_GL_START = threading.Lock()


def on_gl_thread(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` on this process's GL thread (at once where called from it)."""
    if threading.get_ident() == _GL_THREAD["ident"]:
        return fn(*args, **kwargs)
    with _GL_START:
        if _GL_THREAD["pool"] is None:
            from concurrent.futures import ThreadPoolExecutor

            pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="visualnav-gl")
            _GL_THREAD["ident"] = pool.submit(threading.get_ident).result()
            _GL_THREAD["pool"] = pool
    return _GL_THREAD["pool"].submit(fn, *args, **kwargs).result()


def _gl_max_samples():
    """The GL context's multisample limit (None where multisampled frame buffers are unsupported)."""
    from pyglet.gl import GLint, gl_info, glGetIntegerv

    if not gl_info.have_extension("GL_EXT_framebuffer_multisample"):
        return None
    v = GLint()
    glGetIntegerv(0x8D57, v)            # GL_MAX_SAMPLES_EXT
    return int(v.value) or None


class _FittedFrameBuffer(_FrameBuffer):
    """MiniWorld's frame buffer with its sample count fitted to the context beforehand: MiniWorld
    asks for 8 and 16 samples and, where the context allows fewer (4 under headless EGL here),
    prints "Falling back to num_samples=4" for each buffer of each env it builds. The buffers are
    the same either way (MiniWorld then uses the limit too); only that print is gone."""

    def __init__(self, width, height, num_samples=1):
        m = _gl_max_samples()
        super().__init__(width, height, num_samples if m is None else min(num_samples, m))


def make_params():
    p = DEFAULT_PARAMS.no_random()
    p.set("forward_step", L.FORWARD_STEP)
    p.set("forward_drift", 0.0)
    p.set("turn_step", L.TURN_DEG)
    return p


def action_id(action) -> int:
    """Action vector (argmax) or int -> MiniWorld action id 0 (left), 1 (right), 2 (forward)."""
    a = np.asarray(action)
    if a.ndim == 0:
        k = int(a)
        if k not in (0, 1, 2):
            raise ValueError(f"VisualNav action must be 0, 1 or 2, got {k}")
        return k
    if a.shape != (3,):
        raise ValueError(f"VisualNav action vector must have shape (3,), got {a.shape}")
    return int(np.argmax(a))


def one_hot(k: int) -> np.ndarray:
    v = np.zeros(3, np.float32)
    v[k] = 1.0
    return v


class VisualNavEnv(MiniWorldEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, variant: str = "Source", max_episode_steps: int = L.EPISODE_LEN,
                 start=None, start_dir=None, render_mode=None):
        L.boxes(variant)             # validates the variant
        self.variant = variant
        self.start = tuple(start) if start is not None else L.START
        self.start_dir = float(start_dir) if start_dir is not None else L.START_DIR
        on_gl_thread(self._build, max_episode_steps, render_mode)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = spaces.Box(0, 255, OBS_SHAPE, np.uint8)

    def _build(self, max_episode_steps, render_mode):
        _mw.FrameBuffer = _FittedFrameBuffer          # for the two buffers MiniWorld builds here
        try:
            super().__init__(max_episode_steps=max_episode_steps, obs_width=IMG, obs_height=IMG,
                             window_width=256, window_height=256, params=make_params(),
                             domain_rand=False, render_mode=render_mode)
        finally:
            _mw.FrameBuffer = _FrameBuffer

    # MiniWorld builds the world in reset() through this hook
    def _gen_world(self):
        rooms = {}
        for name, ((x0, x1, z0, z1), wall, floor) in L.ROOMS.items():
            rooms[name] = self.add_rect_room(min_x=x0, max_x=x1, min_z=z0, max_z=z1,
                                             wall_tex=wall, floor_tex=floor, ceil_tex="ceiling_tiles")
        for a, b, axis, lo, hi in L.DOORS:
            kw = {"min_z": lo, "max_z": hi} if axis == "z" else {"min_x": lo, "max_x": hi}
            self.connect_rooms(rooms[a], rooms[b], max_y=2.2, **kw)
        for bx in L.boxes(self.variant):
            self.place_entity(MWBox(color=bx.color, size=list(bx.size)),
                              pos=np.array([bx.pos[0], 0.0, bx.pos[1]]), dir=0.0)
        self.agent.radius = L.AGENT_RADIUS      # MiniWorld's Agent ignores the bot_radius param
        self.place_agent(pos=np.array([self.start[0], 0.0, self.start[1]]), dir=self.start_dir)

    def pose(self):
        return float(self.agent.pos[0]), float(self.agent.pos[2]), float(self.agent.dir)

    def _info(self, success: bool) -> dict:
        x, z, d = self.pose()
        return {"pos": np.array([x, z]), "dir": d, "room": L.room_of(x, z), "success": success}

    def _goal_dist(self) -> float:
        x, z, _ = self.pose()
        return math.hypot(x - L.GOAL[0], z - L.GOAL[1])

    def reset(self, *, seed=None, options=None):
        frame, _ = on_gl_thread(super().reset, seed=seed, options=options)
        return frame, self._info(self._goal_dist() <= L.GOAL_RADIUS)

    def step(self, action):
        frame, _, _, trunc, _ = on_gl_thread(super().step, action_id(action))
        success = self._goal_dist() <= L.GOAL_RADIUS
        return frame, float(success), bool(success), bool(trunc and not success), self._info(success)

    def close(self):
        on_gl_thread(super().close)

    def frame(self) -> np.ndarray:
        """The current (64, 64, 3) uint8 view."""
        return on_gl_thread(self.render_obs)

