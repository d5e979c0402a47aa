"""The two planners an evaluation runs against, with one interface (``info``, ``mask``, ``plan_fn``,
``token_paths``, ``close``): ``InProcess``, artifacts loaded in this process (torch imported here,
on demand), and ``OverZenoh``, a ``planner-server`` reached through ``sim_client.remote``.
``sim-client eval``, the episode workers (``sim_client.parallel``) and the studio take either."""
from __future__ import annotations

from typing import Optional

import numpy as np


class InProcess:
    """The planner loaded in this process (torch imported here, on demand). A demo's handle is the
    planner's ``DemoContext`` (what the service's cache holds for it)."""

    def __init__(self, artifacts: Optional[str], env: str, n_candidates: Optional[int] = None,
                 plan_overrides: Optional[dict] = None, device: str = "cpu"):
        import torch

        from planner_server.methods import embedded_artifacts, load_planner

        torch.set_num_threads(1)        # measured fastest for one planner on 2 cores

        if artifacts is None:
            found = [p for p in embedded_artifacts() if p.name == env]
            if not found:
                raise FileNotFoundError(f"no embedded artifacts for {env}; pass --artifacts DIR (from mstt-train)")
            artifacts = str(found[0])
        self.planner = load_planner(artifacts, plan_overrides=plan_overrides, device=device)
        self.pinfo = self.planner.info()
        if self.pinfo.spec.name != env:
            raise ValueError(f"{artifacts} holds {self.pinfo.spec.name} artifacts, not {env}")
        self.n_candidates = n_candidates

    def info(self) -> dict:
        return self.pinfo.to_dict()

    def mask(self, demo: np.ndarray):
        """(handle, feasible tokens): the handle is the planner's context of the demo."""
        ctx = self.planner.encode_demo(demo)
        return ctx, ctx.n_feasible

    def plan_fn(self, handle, candidates: bool = False, goal=None):
        """A planner run without a demo (the source world's sanity row of a mask-free method) gets an
        open mask and no demo data. ``candidates``: plans carry the candidates the decision ranked;
        ``goal``: plan for it (a planner whose info says ``takes_goal``)."""
        from planner_server.methods.base import DemoContext

        ctx = handle if handle is not None else DemoContext(mask=np.ones(self.pinfo.codebook_size, dtype=bool))
        g = None if goal is None else np.asarray(goal, dtype=np.float32)
        return lambda state, seed: self.planner.plan(state, ctx, seed=seed, n_candidates=self.n_candidates, goal=g,
                                                     candidates=candidates)

    def token_paths(self, demo: np.ndarray):
        """(F, H, skill_dim) paths of the tokens the demo admits (None where the planner has none)."""
        return self.planner.token_paths(self.planner.encode_demo(demo))

    def close(self):
        pass


class OverZenoh:
    """A planner server reached over Zenoh (sim_client.remote.RemotePlanner)."""

    def __init__(self, env: str, zenoh: dict, n_candidates: Optional[int], run: str):
        """``zenoh``: the flags of ``shared.zenoh_config.add_zenoh_arguments`` (``zenoh_settings``)."""
        from sim_client.remote import RemotePlanner

        self.remote = RemotePlanner(env=env, connect=zenoh.get("connect"), config_file=zenoh.get("config"),
                                    mode=zenoh.get("mode"), listen=zenoh.get("listen"),
                                    scouting=True if zenoh.get("scouting") else None,
                                    prefix=zenoh.get("prefix") or "mstt", run_id=run,
                                    wait_s=float(zenoh.get("wait") or 10.0))
        self.n_candidates = n_candidates

    def info(self) -> dict:
        return self.remote.info()

    def mask(self, demo: np.ndarray):
        self.remote.publish_demo(demo)      # its own demo id (a content hash); trajectories name it
        mask_id, feasible = self.remote.infer_mask(demo)
        return mask_id, len(feasible)

    def plan_fn(self, handle, candidates: bool = False, goal=None):
        return lambda state, seed: self.remote.plan(state, mask_id=handle, seed=seed, n_candidates=self.n_candidates,
                                                    candidates=candidates, goal=goal)

    def token_paths(self, demo: np.ndarray):
        """(F, H, skill_dim) paths of the tokens the demo admits, where the planner has them."""
        return self.remote.planner.mask_reply(demo, paths=True).get("paths")

    def publish(self, rec: dict, episode: str) -> None:
        self.remote.publish_traj(episode, {k: rec[k] for k in ("states", "actions", "rewards")})

    def close(self):
        self.remote.close()
