"""The README's main job: a planner server (acting as the Zenoh router) on the embedded default
artifacts, ``sim-client eval`` through Zenoh on every target of every world that has embedded
artifacts, and the tables.

Plain processes, the same topology as ``compose/``: ``planner-server --router`` listens on a
loopback endpoint (serving every embedded env); the evaluation client connects to it.
Environment knobs: ``MSTT_EPISODES`` (default 100), ``MSTT_PORT`` (default 7447), ``MSTT_OUT``
(default ``out/``), ``MSTT_ENVS`` (default: every registered world with embedded artifacts).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from sim_client.worlds import get_world, world_names


def _bin(name: str) -> str:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else (shutil.which(name) or name)


def embedded_worlds() -> list:
    """Registered worlds with an artifact folder shipped in the package (found without importing torch)."""
    import planner_server

    root = Path(planner_server.__file__).parent / "embedded"
    return [w for w in world_names() if (root / w / "manifest.json").is_file()]


def main() -> int:
    episodes = os.environ.get("MSTT_EPISODES", "100")
    port = os.environ.get("MSTT_PORT", "7447")
    out = Path(os.environ.get("MSTT_OUT", "out"))
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{port}"
    log = open(out / "planner-server.log", "w")
    server = subprocess.Popen([_bin("planner-server"), "--router", "--listen", endpoint], stdout=log,
                              stderr=subprocess.STDOUT)
    print(f"planner-server (router) starting on {endpoint}; log: {out / 'planner-server.log'}", flush=True)
    targets = {name: ",".join(get_world(name).targets) for name in embedded_worlds()}
    envs = [e.strip() for e in os.environ.get("MSTT_ENVS", ",".join(targets)).split(",") if e.strip()]
    unknown = [e for e in envs if e not in targets]
    if unknown:
        print(f"MSTT_ENVS: no embedded artifacts for {', '.join(unknown)} (choose from {', '.join(targets)})")
        return 2
    try:
        rc = 0
        for env in envs:
            rc = rc or subprocess.call([_bin("sim-client"), "eval", "--env", env, "--targets", targets[env],
                                        "--episodes", episodes, "--connect", endpoint, "--wait", "120",
                                        "--json", str(out / f"eval_{env}.json"), "--png-dir", str(out)])
            if server.poll() is not None:
                print(f"planner-server exited early with code {server.returncode}; see {out / 'planner-server.log'}")
                return 1
            print(f"results: {out / f'eval_{env}.json'}; pictures: {out}/{env}_*.png", flush=True)
        return rc
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


if __name__ == "__main__":
    sys.exit(main())
