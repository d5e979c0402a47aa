#!/usr/bin/env python3
"""The studio's targets, measured by the page itself in headless Chromium (Debian's package, driven
by Playwright): the time from pressing Run to the first decision drawn, and the decisions per
second streamed to the page over the planner service, for a Maze2D episode at full speed.

    python benchmarks/bench_studio.py --runs 5 [--world maze2d] [--target T1] [--json OUT]

It starts a ``planner-server`` (the embedded artifacts of ``--world``, its own router on a free
loopback port, ``--torch-threads 1``) and ``sim-client studio --connect`` to it, opens the page,
picks the built-in demo, sets the speed to "as fast as possible" and presses Run ``--runs`` times
(seeds 0, 1, ...). Per run, the page reports (``#status`` data attributes, ``performance.now()``):
``data-first-decision-ms`` (Run pressed -> the first decision message handled) and
``data-decisions-per-s`` (decisions after the first over the time from the first to the last).
For reference the same episodes are then run without the studio, by the project's runner over the
same service (``sim_client.planners.OverZenoh`` + ``run_episode``): decisions per second there.
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", default="maze2d", help="world whose embedded artifacts are served (default maze2d)")
    ap.add_argument("--target", default=None, help="target world (default: the world's first)")
    ap.add_argument("--runs", type=int, default=5, help="episodes through the page (default 5)")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()

    from playwright.sync_api import expect, sync_playwright

    from shared.zenoh_config import free_port
    from sim_client.worlds import get_world

    target = args.target or get_world(args.world).targets[0]
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("bench_studio: no chromium (apt-get install chromium)")
    ep = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    planner = subprocess.Popen([sys.executable, "-m", "planner_server.cli", "--artifacts",
                                str(ROOT / "planner_server" / "embedded" / args.world), "--listen", ep,
                                "--torch-threads", "1"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    studio = subprocess.Popen([sys.executable, "-m", "sim_client.cli", "studio", "--connect", ep, "--port", str(port),
                               "--quiet", "--world", args.world, "--wait", "60"], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    out = {"world": args.world, "target": target, "runs": [], "cpu": platform.processor() or platform.machine()}
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                urllib.request.urlopen(url + "health", timeout=2).read()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise SystemExit("bench_studio: the studio did not start")
                time.sleep(0.3)
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=ARGS)
            page = b.new_page(viewport={"width": 1180, "height": 760})
            page.goto(url)
            status = page.locator("#status")
            expect(status).to_contain_text("ready (", timeout=120000)
            page.select_option("#target", target)
            expect(status).to_contain_text("ready", timeout=60000)
            page.select_option("#demo", f"builtin:{target}")
            page.click("#pick")
            expect(page.locator("#demo-info")).to_contain_text("points", timeout=60000)
            page.select_option("#speed", "0")
            for seed in range(args.runs):
                page.fill("#seed", str(seed))
                page.click("#run")
                expect(status).to_have_attribute("data-state", re.compile("goal|done|error"), timeout=120000)
                out["runs"].append({"seed": seed, "status": page.inner_text("#status"),
                                    "first_decision_ms": float(status.get_attribute("data-first-decision-ms")),
                                    "decisions": int(status.get_attribute("data-decisions")),
                                    "decisions_per_s": float(status.get_attribute("data-decisions-per-s"))})
                print(json.dumps(out["runs"][-1]), flush=True)
            b.close()
        # the same episodes without the studio: the runner over the same service
        from sim_client.planners import OverZenoh
        from sim_client.demos import builtin_demo
        from sim_client.runner import make_world, run_episode

        client = OverZenoh(args.world, {"connect": [ep], "wait": 30.0}, None, "bench-studio")
        info = client.info()
        handle, _ = client.mask(builtin_demo(args.world, target))
        world = make_world(args.world, target)
        direct = []
        for seed in range(args.runs):
            t0 = time.perf_counter()
            rec = run_episode(args.world, target, client.plan_fn(handle), seed=seed, world=world,
                              execution=info.get("execution", "open_loop"), replan_every=info.get("replan_every"),
                              tracking=info.get("tracking"))
            direct.append(len(rec["tokens"]) / (time.perf_counter() - t0))
        world.close()
        client.close()
        runs = out["runs"]
        out["summary"] = {
            "first_decision_ms_median": float(np.median([r["first_decision_ms"] for r in runs])),
            "first_decision_ms_max": float(np.max([r["first_decision_ms"] for r in runs])),
            "decisions_per_s_median": float(np.median([r["decisions_per_s"] for r in runs])),
            "decisions_per_s_min": float(np.min([r["decisions_per_s"] for r in runs])),
            "runner_alone_decisions_per_s_median": float(np.median(direct))}
        print(json.dumps(out["summary"], indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=1))
    finally:
        for proc in (studio, planner):
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
