"""The studio's logic, free of any web framework: planners, demos, masks, episodes streamed as plain
JSON-able messages (``docs/studio.md`` has the schema). ``Session.handle(msg)`` takes one message of
the page; everything the page is told goes through ``send(msg)`` (thread-safe, given by the server).

Generic: worlds come from the registry and are drawn from their geometry (``World.geometry``),
planners are the project's clients (``sim_client.planners.InProcess`` / ``OverZenoh``) and episodes
the project's runner (``sim_client.runner.run_episode`` with its ``on_decision`` hook).
"""
from __future__ import annotations

import base64
import io
import logging
import math
import queue
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from shared.protocol import DEFAULT_REQUEST_LIMITS, demo_digest
from sim_client.scene import STYLE, positions
from sim_client.worlds import get_world, world_names

log = logging.getLogger("mstt.studio")

MAX_UPLOAD_BYTES = DEFAULT_REQUEST_LIMITS.max_payload_bytes      # the planner service's own payload limit
MAX_DRAWN_POINTS = 5000
DEMO_SUFFIXES = (".csv", ".txt", ".json", ".npy")
REPLAY_SUFFIX = ".mpk"
ROUND = 4                      # decimals of the positions sent to the page
MAX_CANDIDATES_SENT = 512
SCHEMA = 1


class StudioError(ValueError):
    """A bad input from the page: shown there as an error, the studio keeps serving."""


class Stopped(Exception):
    """The page stopped (or reset) a running episode."""


def _r(a) -> list:
    return np.round(np.asarray(a, dtype=np.float64), ROUND).tolist()


def _png(frame: np.ndarray, shape) -> str:
    from PIL import Image

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8).reshape(shape))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


# ----------------------------------------------------------------------------------- planners

class PlannerEntry:
    """One planner the page can pick: built on first use (a service client, or artifacts loaded here)."""

    def __init__(self, key: str, env: str, label: str, make: Callable[[], Any]):
        self.key, self.env, self.label, self._make = key, env, label, make
        self._obj = None
        self._lock = threading.Lock()
        self._masks: Dict[str, tuple] = {}

    def get(self):
        with self._lock:
            if self._obj is None:
                self._obj = self._make()
            return self._obj

    def info(self) -> dict:
        return self.get().info()

    def mask(self, demo: np.ndarray):
        """(handle, feasible tokens) of a demo, cached by its content."""
        key = demo_digest(demo)
        with self._lock:
            hit = self._masks.get(key)
        if hit is None:
            hit = self.get().mask(demo)
            with self._lock:
                self._masks[key] = hit
                while len(self._masks) > 64:
                    self._masks.pop(next(iter(self._masks)))
        return hit

    def drop(self) -> None:
        """Forget the client (after a failure: the next use builds it again)."""
        with self._lock:
            obj, self._obj = self._obj, None
            self._masks.clear()
        if obj is not None:
            try:
                obj.close()
            except Exception:
                pass

    def close(self) -> None:
        self.drop()


class Planners:
    """Every planner of every world the studio offers, by world."""

    def __init__(self, entries: List[PlannerEntry]):
        self.entries = {(e.env, e.key): e for e in entries}

    def for_env(self, env: str) -> List[PlannerEntry]:
        return [e for e in self.entries.values() if e.env == env]

    def get(self, key: Any, env: str) -> PlannerEntry:
        e = self.entries.get((env, key)) if isinstance(key, str) else None
        if e is None:
            names = ", ".join(x.key for x in self.for_env(env)) or "none"
            raise StudioError(f"unknown planner {key!r} for {env} (known: {names})")
        return e

    def close(self) -> None:
        for e in self.entries.values():
            e.close()


def service_planners(zenoh: dict, prefixes: List[str], run_id: str) -> Planners:
    """Clients of a running planner service, one per world and key prefix (``zenoh``: the settings
    of ``shared.zenoh_config.add_zenoh_arguments``, ``zenoh_settings``)."""
    from sim_client.planners import OverZenoh

    entries = []
    for env in world_names():
        for prefix in prefixes:
            label = "planner service" + ("" if prefixes == ["mstt"] else f" ({prefix})")
            entries.append(PlannerEntry(f"service:{prefix}", env, label,
                                        lambda env=env, prefix=prefix: OverZenoh(env, {**zenoh, "prefix": prefix},
                                                                                 None, run_id)))
    return Planners(entries)


def _warm(client):
    """A planner loaded here, warmed up (the contract's ``warmup``) so that the first Run's first
    decision does not pay for compiling it."""
    client.planner.warmup()
    return client


def in_process_planners(artifacts_root: Optional[str]) -> Planners:
    """Planners loaded here: every method whose artifacts are under ROOT/<env>/<method> or embedded."""
    from planner_server.methods import method_names
    from sim_client.evaluate import method_artifacts
    from sim_client.planners import InProcess

    entries = []
    for env in world_names():
        for m in method_names():
            path = method_artifacts(env, m, Path(artifacts_root or "artifacts"))
            if path is None:
                continue
            entries.append(PlannerEntry(m, env, f"{m} (in-process)",
                                        lambda env=env, path=path: _warm(InProcess(str(path), env))))
    return Planners(entries)


# ----------------------------------------------------------------------------------- episodes

class Control:
    """Pause, single step, speed and stop of the running episodes, shared by their lanes."""

    def __init__(self, speed: float = 0.0):
        self.speed = float(speed)         # decisions per second; 0 = as fast as they come
        self.paused = False
        self.steps = 0
        self.stopped = False
        self._cv = threading.Condition()
        self._last: Dict[int, float] = {}

    def set(self, action: str, speed: Optional[float] = None) -> None:
        with self._cv:
            if action == "pause":
                self.paused = True
            elif action == "resume":
                self.paused, self.steps = False, 0
            elif action == "step":
                self.paused, self.steps = True, self.steps + 1
            elif action == "stop":
                self.stopped = True
            if speed is not None:
                self.speed = float(speed)
            self._cv.notify_all()

    def gate(self, lane: int) -> None:
        """Between two decisions of a lane: wait while paused (a single step lets one through) and
        keep the pace; raises Stopped when the page stopped the run."""
        with self._cv:
            while True:
                if self.stopped:
                    raise Stopped()
                if self.paused:
                    if self.steps > 0:
                        self.steps -= 1
                        break
                    self._cv.wait(0.5)
                    continue
                wait = (self._last.get(lane, 0.0) + 1.0 / self.speed - time.monotonic()) if self.speed > 0 else 0.0
                if wait <= 0:
                    break
                self._cv.wait(min(wait, 0.5))
            self._last[lane] = time.monotonic()


def check_speed(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 1000:
        raise StudioError("speed must be a number of decisions per second in [0, 1000] (0 = as fast as possible)")
    return float(v)


def candidates_of(plan: dict, geometry: dict) -> Optional[dict]:
    """The plan's other candidates as positions, when the planner sent them (``candidates`` in a plan
    reply: per candidate its planned observations, token, feasibility and Q)."""
    c = plan.get("candidates")
    if not isinstance(c, dict) or "observations" not in c:
        return None
    obs = np.asarray(c["observations"])
    n = min(len(obs), MAX_CANDIDATES_SENT)
    paths = [positions(geometry, o) for o in obs[:n]]
    if not paths or paths[0] is None:
        return None
    feas = np.asarray(c.get("feasible", np.ones(len(obs), bool)), dtype=bool)[:n]
    q = np.asarray(c.get("q", np.full(len(obs), np.nan)), dtype=np.float64)[:n]
    return {"paths": [_r(p) for p in paths], "feasible": feas.tolist(),
            "q": [None if not math.isfinite(v) else round(float(v), 4) for v in q],
            "tokens": [int(t) for t in np.asarray(c.get("tokens", np.zeros(n)), dtype=np.int64)[:n]]}


class LaneWorker:
    """One lane's thread: its runs and its simulators (made, used and closed on this thread only:
    an OpenGL-rendered world keeps its context on the thread that made it)."""

    def __init__(self, name: str):
        self._q: "queue.Queue" = queue.Queue()
        self._worlds: Dict[tuple, Any] = {}
        self._t = threading.Thread(target=self._loop, name=name, daemon=True)
        self._t.start()

    def submit(self, fn: Callable[[], None]) -> threading.Event:
        done = threading.Event()
        self._q.put((fn, done))
        return done

    def _loop(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                self.drop_worlds()
                return
            fn, done = item
            try:
                fn()
            except Exception as e:          # a failed warm-up: the run that needs the world says why
                log.warning("studio lane job failed: %r", e)
            finally:
                done.set()

    def world(self, env: str, target: str):
        """The target's simulator, made once (so a Run does not pay for it); call on this lane only."""
        from sim_client.runner import make_world

        if (env, target) not in self._worlds:
            self._worlds[(env, target)] = make_world(env, target)
        return self._worlds[(env, target)]

    def drop_worlds(self, keep: Optional[tuple] = None) -> None:
        for k in [k for k in self._worlds if k != keep]:
            try:
                self._worlds.pop(k).close()
            except Exception:
                pass

    def close(self) -> None:
        self._q.put(None)


# ----------------------------------------------------------------------------------- a page's session

class Session:
    """What one page has chosen (world, target, demo) and runs; ``handle`` one message at a time."""

    def __init__(self, studio: "Studio", send: Callable[[dict], None]):
        self.studio, self.send = studio, send
        self.env: Optional[str] = None
        self.target: Optional[str] = None
        self.geometry: Optional[dict] = None
        self.demo: Optional[np.ndarray] = None          # what the planner gets: positions or frames
        self.demo_points: Optional[np.ndarray] = None   # what the page draws (None: not a position demo)
        self.demo_source = ""
        self.control: Optional[Control] = None
        self.runs: List[threading.Event] = []
        self._lock = threading.Lock()
        self._lanes: List[LaneWorker] = []

    def lane(self, i: int) -> "LaneWorker":
        while len(self._lanes) <= i:
            self._lanes.append(LaneWorker(f"studio-lane-{len(self._lanes)}"))
        return self._lanes[i]

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: Any) -> None:
        if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
            raise StudioError("a message is a JSON object with a 'type'")
        kind = msg["type"]
        fn = {"select": self.select, "set_demo": self.set_demo, "upload": self.upload, "pick_demo": self.pick_demo,
              "clear": self.clear, "mask": self.mask, "run": self.run, "control": self.on_control,
              "replays": self.replays, "replay": self.replay, "ping": self.ping, "info": self.planner_info}.get(kind)
        if fn is None:
            raise StudioError(f"unknown message type {kind!r}")
        fn(msg)

    def ping(self, msg) -> None:
        self.send({"type": "pong", "id": msg.get("id")})

    def _world(self):
        if self.env is None:
            raise StudioError("pick a world first")
        return get_world(self.env)

    # ------------------------------------------------------------------ world
    def select(self, msg) -> None:
        env, target = msg.get("world"), msg.get("target")
        if env not in world_names():
            raise StudioError(f"unknown world {env!r}; choose from {', '.join(world_names())}")
        world = get_world(env)
        if target is None:
            target = world.targets[0]
        if target not in world.targets:
            raise StudioError(f"unknown target {target!r} for {env}; choose from {', '.join(world.targets)}")
        if world.geometry is None:
            raise StudioError(f"{env} has no geometry to draw (World.geometry)")
        self.stop_runs()
        changed = env != self.env
        self.env, self.target = env, target
        self.geometry = world.geometry(target)
        if changed:
            self._set_demo(None, None, "")
        spec = world.spec
        planners = []
        for e in self.studio.planners.for_env(env):
            planners.append({"key": e.key, "label": e.label})
        self.send({"type": "world", "world": env, "target": target, "targets": list(world.targets),
                   "geometry": self.geometry, "planners": planners, "demos": self.studio.demo_list(env, target),
                   "frame_shape": list(spec.obs_shape) if len(spec.obs_shape or ()) == 3 else None,
                   "episode_len": spec.episode_len})
        self._send_demo()
        for w in self._lanes:
            w.submit(lambda w=w: w.drop_worlds(keep=(env, target)))
        self.lane(0).submit(lambda: self.lane(0).world(env, target))     # made before the first Run

    # ------------------------------------------------------------------ demos
    def _set_demo(self, demo, points, source: str) -> None:
        self.demo = None if demo is None else np.asarray(demo)
        self.demo_points = None if points is None else np.asarray(points, dtype=np.float64)
        self.demo_source = source

    def _send_demo(self) -> None:
        msg = {"type": "demo", "source": self.demo_source, "n_points": 0 if self.demo is None else int(len(self.demo)),
               "points": None if self.demo_points is None else _r(self.demo_points), "frames": None}
        spec = self._world().spec
        if self.demo is not None and len(spec.obs_shape or ()) == 3:
            idx = np.linspace(0, len(self.demo) - 1, min(8, len(self.demo))).round().astype(int)
            msg["frames"] = [_png(self.demo[i], spec.obs_shape) for i in idx]
        self.send(msg)

    def set_demo(self, msg) -> None:
        """A demo drawn on the map: points in the geometry's position coordinates."""
        world = self._world()
        g = self.geometry
        pts = msg.get("points")
        if not isinstance(pts, list) or len(pts) > MAX_DRAWN_POINTS:
            raise StudioError(f"a drawn demo is a list of at most {MAX_DRAWN_POINTS} points")
        try:
            arr = np.asarray(pts, dtype=np.float64)
        except (TypeError, ValueError):
            raise StudioError("a drawn demo's points must be lists of numbers") from None
        dims = len(g["dims"])
        if arr.ndim != 2 or arr.shape[1] != dims:
            raise StudioError(f"a drawn demo's points have {dims} coordinates ({', '.join(g['dims'])}), "
                              f"got shape {list(arr.shape)}")
        if len(arr) < 2:
            raise StudioError(f"a demo needs at least 2 points, this one has {len(arr)}: draw a path")
        if not np.isfinite(arr).all():
            raise StudioError("a drawn demo holds a non-finite number")
        lo, hi = np.asarray(g["draw_low"]), np.asarray(g["draw_high"])
        out = ((arr < lo) | (arr > hi)).any(axis=1)
        if out.any():
            i = int(np.argmax(out))
            raise StudioError(f"point {i + 1} {np.round(arr[i], 3).tolist()} lies outside the map "
                              f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()}")
        if not np.linalg.norm(np.diff(arr, axis=0), axis=1).sum() > 0:
            raise StudioError("a demo needs length: all its points coincide")
        if g.get("demo") == "path":
            if world.demo_from_path is None:
                raise StudioError(f"{self.env} turns no drawn path into a demo (World.demo_from_path)")
            try:
                demo, seen = world.demo_from_path(self.target, arr)
            except ValueError as e:
                raise StudioError(str(e)) from None
            self._set_demo(demo, seen, "drawn")
        else:
            from sim_client.demos import DemoError, validate_demo

            try:
                demo = validate_demo(arr, world.spec, "drawn demo")
            except DemoError as e:
                raise StudioError(str(e)) from None
            self._set_demo(demo, demo, "drawn")
        self._send_demo()

    def upload(self, msg) -> None:
        """A file's content (never a path): a demo in a format ``--demo`` reads, or a recorded ``.mpk``."""
        self._world()
        name, data = msg.get("name"), msg.get("data")
        if not isinstance(name, str) or not isinstance(data, str):
            raise StudioError("an upload has a file 'name' and its content as base64 'data'")
        if len(data) > (MAX_UPLOAD_BYTES * 4) // 3 + 8:
            raise StudioError(f"{name}: the file is larger than {MAX_UPLOAD_BYTES >> 20} MiB")
        try:
            raw = base64.b64decode(data, validate=True)
        except (ValueError, TypeError):
            raise StudioError(f"{name}: the content is not base64") from None
        if len(raw) > MAX_UPLOAD_BYTES:
            raise StudioError(f"{name}: the file is larger than {MAX_UPLOAD_BYTES >> 20} MiB")
        suffix = Path(name).suffix.lower()
        if suffix == REPLAY_SUFFIX:
            return self._replay_bytes(raw, name)
        if suffix not in DEMO_SUFFIXES:
            raise StudioError(f"{name}: a demo file is {', '.join(DEMO_SUFFIXES)} (or a recorded {REPLAY_SUFFIX})")
        from sim_client.demos import DemoError, load_demo

        with tempfile.TemporaryDirectory(prefix="mstt-studio-") as tmp:
            path = Path(tmp) / f"upload{suffix}"
            path.write_bytes(raw)
            try:
                demo = load_demo(path, self.env)
            except (DemoError, ValueError, OSError) as e:
                raise StudioError(str(e).replace(str(path), name)) from None
        points = demo if self.geometry.get("demo") == "positions" else None
        if points is not None and (points.ndim != 2 or points.shape[1] != len(self.geometry["dims"])):
            points = None
        self._set_demo(demo, points, f"file {Path(name).name}")
        self._send_demo()

    def pick_demo(self, msg) -> None:
        name = msg.get("name")
        demo, points = self.studio.named_demo(self.env or "", self.target or "", name)
        self._set_demo(demo, points, str(name))
        self._send_demo()

    def clear(self, msg) -> None:
        self.stop_runs()
        self._set_demo(None, None, "")
        self._send_demo()

    def planner_info(self, msg) -> None:
        """What the page needs to know of a planner: its method, whether it uses a mask, takes a goal."""
        entry = self.studio.planners.get(msg.get("planner"), self.env or "")
        try:
            info = entry.info()
        except Exception as e:
            entry.drop()
            raise StudioError(f"{entry.label}: {e}") from None
        self.send({"type": "planner", "planner": entry.key, "method": info.get("method"),
                   "needs_mask": bool(info.get("needs_mask", True)), "takes_goal": bool(info.get("takes_goal", False)),
                   "codebook_size": int(info.get("codebook_size", 0)), "horizon": info.get("horizon"),
                   "replan_every": info.get("replan_every"), "execution": info.get("execution")})

    # ------------------------------------------------------------------ mask
    def mask(self, msg) -> None:
        entry = self.studio.planners.get(msg.get("planner"), self.env or "")
        if self.demo is None:
            raise StudioError("draw, load or pick a demo first")
        try:
            info = entry.info()
            handle, n_feasible = entry.mask(self.demo)
        except StudioError:
            raise
        except Exception as e:
            entry.drop()
            raise StudioError(f"the planner refused the demo: {e}") from None
        paths = None
        g = self.geometry
        if (g.get("position") or {}).get("from") == "state":
            try:
                p = entry.get().token_paths(self.demo)
            except Exception as e:
                log.warning("token paths failed: %r", e)
                p = None
            if p is not None:
                sl = info.get("skill_slice") or [0, 0]
                idx = [i - sl[0] for i in g["position"]["index"]]       # the position within the skill
                p = np.asarray(p)
                if p.ndim == 3 and idx and min(idx) >= 0 and max(idx) < p.shape[2]:
                    paths = [_r(x[:, idx]) for x in p[:MAX_CANDIDATES_SENT]]
        out = {"type": "mask", "planner": entry.key, "n_feasible": int(n_feasible),
               "codebook_size": int(info.get("codebook_size", 0)), "needs_mask": bool(info.get("needs_mask", True)),
               "paths": paths}
        self.send(out)

    # ------------------------------------------------------------------ episodes
    def on_control(self, msg) -> None:
        action = msg.get("action")
        if action not in ("pause", "resume", "step", "stop", "speed"):
            raise StudioError(f"unknown control {action!r} (pause, resume, step, stop, speed)")
        speed = check_speed(msg["speed"]) if "speed" in msg else None
        if self.control is not None:
            self.control.set(action, speed)
        if action == "stop":
            self.stop_runs()

    def stop_runs(self) -> None:
        if self.control is not None:
            self.control.set("stop")
        for done in self.runs:
            done.wait(timeout=10.0)
        self.runs = []

    def run(self, msg) -> None:
        world = self._world()
        keys = [msg.get("planner")] + ([msg["compare"]] if msg.get("compare") else [])
        entries = [self.studio.planners.get(k, self.env) for k in keys]
        seed = msg.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 31:
            raise StudioError("seed must be an integer in [0, 2**31)")
        speed = check_speed(msg.get("speed", 0))
        goal = msg.get("goal")
        if goal is not None:
            try:
                goal = np.asarray(goal, dtype=np.float64).reshape(len(self.geometry["dims"]))
            except (TypeError, ValueError):
                raise StudioError(f"a goal is {len(self.geometry['dims'])} numbers") from None
            lo, hi = np.asarray(self.geometry["draw_low"]), np.asarray(self.geometry["draw_high"])
            if not np.isfinite(goal).all() or (goal < lo).any() or (goal > hi).any():
                raise StudioError(f"the goal {np.round(goal, 3).tolist()} lies outside the map")
        infos = []
        for e in entries:
            try:
                info = e.info()
            except Exception as err:
                e.drop()
                raise StudioError(f"{e.label}: {err}") from None
            if self.demo is None and bool(info.get("needs_demo", info.get("needs_mask", True))):
                raise StudioError("draw, load or pick a demo first")
            if goal is not None and not info.get("takes_goal"):
                raise StudioError(f"{e.label} plans for the world's fixed goal (its info has no 'takes_goal')")
            infos.append(info)
        self.stop_runs()
        self.control = Control(speed)
        ctl = self.control
        what = (self.env, self.target, self.geometry, self.demo)      # as they are now, whatever comes next
        self.runs = [self.lane(i).submit(lambda i=i, e=e, info=info: self._lane(i, e, info, seed, goal, ctl, world, what))
                     for i, (e, info) in enumerate(zip(entries, infos))]

    def _lane(self, lane: int, entry: PlannerEntry, info: dict, seed: int, goal, ctl: Control, world,
              what: tuple) -> None:
        from sim_client.runner import run_episode

        env, target, g, demo = what
        if ctl.stopped:
            return self.send({"type": "stopped", "lane": lane})
        t_run = time.perf_counter()
        try:
            handle, n_feasible = entry.mask(demo) if demo is not None else (None, 0)
            planner = entry.get()
            # the ranked candidates, where the map can draw them (a planner with none leaves them out)
            want = (g.get("position") or {}).get("from") == "state"
            kw = {"candidates": True} if want else {}
            if goal is not None:             # only a planner that takes one (checked in run)
                kw["goal"] = goal
            plan_fn = planner.plan_fn(handle, **kw)
            self.send({"type": "start", "lane": lane, "planner": entry.key, "label": entry.label,
                       "method": info.get("method"), "world": env, "target": target, "seed": seed,
                       "n_feasible": int(n_feasible), "codebook_size": int(info.get("codebook_size", 0)),
                       "episode_len": world.spec.episode_len,
                       "goal": None if goal is None else [float(v) for v in goal]})
            frame_shape = world.spec.obs_shape if len(world.spec.obs_shape or ()) == 3 else None

            def on_decision(ev: dict) -> None:
                plan = ev["plan"]
                trail = positions(g, np.asarray(ev["states"]), ev["info"])
                option = positions(g, np.asarray(plan["observations"]))
                if option is not None and option.shape[1] != len(g["dims"]):
                    option = None
                q = plan.get("q")
                out = {"type": "decision", "lane": lane, "k": ev["k"], "t": ev["t"],
                       "trail": None if trail is None else _r(trail),
                       "option": None if option is None else _r(option),
                       "candidates": candidates_of(plan, g),
                       "q": None if q is None or not math.isfinite(float(q)) else round(float(q), 4),
                       "token": int(plan.get("token", -1)), "n_feasible": int(plan.get("n_feasible", 0)),
                       "fallback": plan.get("fallback"), "loop_break": bool(ev.get("loop_break")),
                       "return": round(ev["return"], 4),
                       "cost": ev["cost"], "failed": bool(ev["failed"]),
                       "goal_reached": ev["goal_step"] is not None, "goal_step": ev["goal_step"],
                       "step": ev["t"] + len(ev["states"]) - 1, "done": bool(ev["done"]),
                       "plan_ms": round(float(ev["plan_ms"]), 2),
                       "ms_since_run": round((time.perf_counter() - t_run) * 1000, 1)}
                if frame_shape is not None:
                    out["frame"] = _png(np.asarray(ev["states"][-1]), frame_shape)
                self.send(out)
                if not ev["done"]:
                    ctl.gate(lane)

            rec = run_episode(env, target, plan_fn, seed=seed, execution=info.get("execution", "open_loop"),
                              replan_every=info.get("replan_every"), tracking=info.get("tracking"),
                              on_decision=on_decision, world=self.lane(lane).world(env, target),
                              goal=goal)          # the episode's goal: "goal reached" counts against it
            publish = getattr(planner, "publish", None)
            if callable(publish):
                try:
                    publish(rec, f"studio-{self.studio.next_run():04d}-{target}-s{seed}-{lane}")
                except Exception as e:            # the run stands; its record did not go out
                    log.warning("publishing the studio run failed: %s", e)
            self.send({"type": "end", "lane": lane, "goal": bool(rec["goal"]), "return": round(rec["return"], 4),
                       "steps": int(rec["steps"]), "decisions": len(rec["tokens"]), "cost": rec["cost"],
                       "loop_breaks": len(rec["loop_breaks"]),
                       "failed": bool(rec["failed"]),
                       "plan_ms_p50": round(float(np.median(rec["plan_ms"])), 2) if rec["plan_ms"] else None,
                       "seconds": round(time.perf_counter() - t_run, 3)})
        except Stopped:
            self.send({"type": "stopped", "lane": lane})
        except StudioError as e:
            self.send({"type": "error", "lane": lane, "message": str(e)})
        except Exception as e:       # a planner that died, a refused request: shown, and the next Run starts afresh
            log.warning("episode failed: %r", e)
            entry.drop()
            self.send({"type": "error", "lane": lane, "message": f"the episode failed: {type(e).__name__}: {e}"})

    # ------------------------------------------------------------------ replays
    def replays(self, msg) -> None:
        self.send({"type": "replays", "runs": self.studio.replay_list(self.env)})

    def replay(self, msg) -> None:
        data = self.studio.replay_bytes(msg.get("id"))
        self._replay_bytes(data, f"replay {msg.get('id')}")

    def _replay_bytes(self, raw: bytes, name: str) -> None:
        from sim_client.recorder import load_message

        with tempfile.TemporaryDirectory(prefix="mstt-studio-") as tmp:
            path = Path(tmp) / "replay.mpk"
            path.write_bytes(raw)
            try:
                m = load_message(path)
            except Exception as e:
                raise StudioError(f"{name}: not a message the recorder wrote ({e})") from None
        if m.get("env") != self.env:
            raise StudioError(f"{name} is a {m.get('env')} run; pick that world first")
        arrays = m.get("arrays") or {}
        if m.get("kind") == "demo":
            demo = np.asarray(arrays.get("demo"))
            pts = positions(self.geometry, demo) if self.geometry.get("demo") == "positions" else None
            self._set_demo(demo, None if pts is None else demo, name)
            return self._send_demo()
        states = arrays.get("states")
        if states is None or len(states) < 2:
            raise StudioError(f"{name}: the trajectory holds no states")
        trail = positions(self.geometry, np.asarray(states))
        self.stop_runs()
        self.control = Control(check_speed(20.0))
        ctl = self.control
        rewards = np.asarray(arrays.get("rewards", np.zeros(len(states) - 1)), dtype=np.float64)
        self.runs = [self.lane(0).submit(lambda: self._replay_lane(m, np.asarray(states), trail, rewards, ctl))]

    def _replay_lane(self, m: dict, states, trail, rewards, ctl: Control) -> None:
        world = self._world()
        frame_shape = world.spec.obs_shape if len(world.spec.obs_shape or ()) == 3 else None
        chunk = max(1, world.spec.horizon)
        self.send({"type": "start", "lane": 0, "planner": None, "label": f"replay of {m['run']}/{m['episode']}",
                   "method": None, "world": self.env, "target": (m.get("meta") or {}).get("target"),
                   "seed": None, "replay": True, "episode_len": int(len(states) - 1)})
        try:
            n = len(states) - 1
            k = 0
            for t0 in range(0, n, chunk):
                t1 = min(n, t0 + chunk)
                out = {"type": "decision", "lane": 0, "k": k, "t": t0, "replay": True,
                       "trail": None if trail is None else _r(trail[t0:t1 + 1]), "option": None, "candidates": None,
                       "q": None, "token": -1, "n_feasible": 0, "fallback": None,
                       "return": round(float(rewards[:t1].sum()), 4), "cost": 0.0, "failed": False,
                       "goal_reached": False, "goal_step": None, "step": t1, "done": t1 >= n, "plan_ms": 0.0}
                if frame_shape is not None:
                    out["frame"] = _png(states[t1], frame_shape)
                self.send(out)
                k += 1
                if t1 < n:
                    ctl.gate(0)
            self.send({"type": "end", "lane": 0, "replay": True, "goal": None, "return": round(float(rewards.sum()), 4),
                       "steps": int(n), "decisions": k, "cost": 0.0, "failed": False, "plan_ms_p50": None})
        except Stopped:
            self.send({"type": "stopped", "lane": 0})

    def close(self) -> None:
        self.stop_runs()
        for w in self._lanes:
            w.close()


# ----------------------------------------------------------------------------------- the studio

class Studio:
    """What every page shares: the planners, the demo lists, the replay folder."""

    def __init__(self, planners: Planners, replay_dir: Optional[str] = None, default_world: Optional[str] = None):
        self.planners = planners
        self.replay_dir = Path(replay_dir) if replay_dir else None
        names = world_names()
        if default_world is not None and default_world not in names:
            raise ValueError(f"unknown world {default_world!r}; choose from {', '.join(names)}")
        self.default_world = default_world or names[0]
        self._demos: Dict[tuple, tuple] = {}
        self._suites: Dict[str, list] = {}
        self._lock = threading.Lock()
        self._suite_lock = threading.Lock()
        self._runs = 0
        # the demo suites are generated in code (simulated demos): ready before the first page asks
        threading.Thread(target=self._warm_suites, name="studio-suites", daemon=True).start()

    def _warm_suites(self) -> None:
        for name in world_names():
            try:
                if get_world(name).demo_suite is not None:
                    self._suite(name)
            except Exception as e:          # said when a page asks for it
                log.warning("demo suite of %s: %r", name, e)

    def next_run(self) -> int:
        with self._lock:
            self._runs += 1
            return self._runs

    def hello(self) -> dict:
        worlds = []
        for name in world_names():
            w = get_world(name)
            if w.geometry is None:
                continue
            worlds.append({"name": name, "targets": list(w.targets), "description": w.description})
        return {"type": "hello", "schema": SCHEMA, "worlds": worlds, "world": self.default_world, "style": STYLE,
                "limits": {"max_upload_bytes": MAX_UPLOAD_BYTES, "max_drawn_points": MAX_DRAWN_POINTS,
                           "demo_suffixes": list(DEMO_SUFFIXES), "replay_suffix": REPLAY_SUFFIX},
                "replays": self.replay_dir is not None}

    def _suite(self, env: str) -> list:
        with self._suite_lock:
            if env not in self._suites:
                w = get_world(env)
                self._suites[env] = list(w.demo_suite(0)) if w.demo_suite is not None else []
            return self._suites[env]

    def demo_list(self, env: str, target: str) -> List[dict]:
        """The built-in demo of the target and its demo-suite entries (names the page may pick)."""
        out = [{"name": f"builtin:{target}", "label": f"built-in demo of {target}"}]
        if get_world(env).demo_suite is not None:
            out += [{"name": f"suite:{d.name}", "label": f"suite: {d.name} ({d.category})"}
                    for d in self._suite(env) if d.target == target]
        return out

    def named_demo(self, env: str, target: str, name: Any):
        if not isinstance(name, str) or ":" not in name:
            raise StudioError(f"unknown demo {name!r}")
        kind, _, rest = name.partition(":")
        g_demo = get_world(env).geometry(target).get("demo")
        if kind == "builtin":
            if rest != target:
                raise StudioError(f"the built-in demo of {rest!r} is not one of {target}'s")
            key = (env, rest)
            with self._lock:
                hit = self._demos.get(key)
            if hit is None:
                from sim_client.demos import builtin_demo

                demo = builtin_demo(env, rest)
                hit = (demo, demo if g_demo == "positions" else None)
                with self._lock:
                    self._demos[key] = hit
            return hit
        if kind == "suite":
            for d in self._suite(env):
                if d.name == rest and d.target == target:
                    return d.points, (d.points if g_demo == "positions" else None)
        raise StudioError(f"unknown demo {name!r} for {env}/{target}")

    # replays: the page names a run by its index in the recorder's index, never by a path
    def _replay_rows(self) -> list:
        if self.replay_dir is None:
            return []
        from sim_client.recorder import read_index

        return [r for r in read_index(self.replay_dir) if r.get("kind") == "traj" and ".conflict-" not in r.get("file", "")]

    def replay_list(self, env: Optional[str]) -> List[dict]:
        if self.replay_dir is None:
            raise StudioError("this studio has no --replay-dir (a folder written by 'sim-client record')")
        return [{"id": i, "env": r["env"], "run": r["run"], "episode": r["episode"], "n_steps": r.get("n_steps")}
                for i, r in enumerate(self._replay_rows()) if env is None or r["env"] == env]

    def replay_bytes(self, rid: Any) -> bytes:
        rows = self._replay_rows()
        if self.replay_dir is None:
            raise StudioError("this studio has no --replay-dir (a folder written by 'sim-client record')")
        if isinstance(rid, bool) or not isinstance(rid, int) or not 0 <= rid < len(rows):
            raise StudioError(f"unknown replay {rid!r}")
        root = self.replay_dir.resolve()
        path = (root / rows[rid]["file"]).resolve()
        if root not in path.parents or not path.is_file():
            raise StudioError(f"replay {rid} is not in the replay folder")
        if path.stat().st_size > MAX_UPLOAD_BYTES * 8:
            raise StudioError(f"replay {rid} is too large to show")
        return path.read_bytes()

    def close(self) -> None:
        self.planners.close()
