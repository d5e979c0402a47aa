#!/usr/bin/env python3
"""Run compose/docker-compose.yml as plain processes (no Docker), on 127.0.0.1 only.

    python compose/launch_local.py                           # router + planner + recorder + 2 sim-clients
    python compose/launch_local.py --sim-clients 4 --port 7500 --run-dir runs/local
    python compose/launch_local.py --append planner="--planner-factory tests.fakes:fake_maze2d" \\
        --set sim-client="python examples/external_client.py --connect {connect} --publish-run ext-{i}"

    python compose/launch_local.py --compose compose/docker-compose.two-hosts.yml   # two linked routers

How the compose file maps onto processes:

- each ``eclipse/zenoh`` service becomes an in-process zenoh router (a Python session in router
  mode) loaded from the same JSON5 config, listening on ``tcp/127.0.0.1:PORT`` instead (PORT,
  PORT+1, ... in the file's order); the endpoints its config connects to (``tcp/router-a:7447``)
  become those routers' local endpoints, so linked routers stay linked;
- ``planner-server`` / ``sim-client`` commands run as ``python -m planner_server.cli`` /
  ``python -m sim_client.cli`` with the same arguments, where ``tcp/<router service>:7447`` becomes
  that router's local endpoint, ``0.0.0.0`` becomes ``127.0.0.1``, bind-mounted container paths
  become the host paths and named volumes become folders under ``--run-dir``; ``--connect`` to the
  service's router (the one it depends on, else the first) is added where the command has none;
- services with a ``restart`` policy are daemons (started first, stopped with SIGTERM at the end),
  ``deploy.replicas`` of them (a ``--metrics-port P`` becomes P+i for replica i, as they share
  one host here); the others are jobs, run ``deploy.replicas`` times (or ``--sim-clients``), and
  the launcher returns when they have all finished: exit status 0 when every job and every daemon
  exited 0.

``--set SERVICE=CMD`` replaces a command and ``--append SERVICE=ARGS`` extends one; both may use
``{connect}`` (the local router endpoint), ``{i}`` (the replica index) and ``{run_dir}``, and a
leading ``python`` means this interpreter. Logs go to RUN_DIR/logs/<service>-<i>.log.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MODULES = {"planner-server": "planner_server.cli", "sim-client": "sim_client.cli"}


# ---------------------------------------------------------------------------- the compose file


def load_compose(path) -> dict:
    """Read a compose file with PyYAML (safe loader; a duplicated key is an error, as in compose)."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":          # "<<: *anchor" merges, not a key
                continue
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise ValueError(f"{path}:{key_node.start_mark.line + 1}: duplicate key {key!r}")
            seen.add(key)
        loader.flatten_mapping(node)
        return loader.construct_mapping(node, deep=deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    try:
        doc = yaml.load(Path(path).read_text(), Loader=Loader)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a compose file is a mapping at the top level")
    return doc


# ---------------------------------------------------------------------------- topology


def is_router(svc: dict) -> bool:
    return str(svc.get("image", "")).startswith("eclipse/zenoh")


def volume_map(svc: dict, compose_dir: Path, run_dir: Path) -> list[tuple[str, str]]:
    """[(container path, host path)] for a service's volumes, longest container path first."""
    out = []
    for v in svc.get("volumes") or []:
        parts = str(v).split(":")
        src, dst = parts[0], parts[1]
        host = (compose_dir / src).resolve() if src.startswith((".", "/")) else (run_dir / src)
        out.append((dst, str(host)))
    return sorted(out, key=lambda x: -len(x[0]))


def order(services: dict) -> list[str]:
    done, seq = set(), []

    def visit(name, stack=()):
        if name in done:
            return
        if name in stack:
            raise ValueError(f"depends_on cycle through {name}")
        for dep in services[name].get("depends_on") or []:
            visit(dep, stack + (name,))
        done.add(name)
        seq.append(name)

    for name in services:
        visit(name)
    return seq


def map_endpoint(tok: str, routers: dict) -> str:
    """``tcp/<router service>:7447`` (any scheme) -> that router's local endpoint."""
    for name, local in routers.items():
        for scheme in ("tcp", "tls", "udp", "quic"):
            tok = tok.replace(f"{scheme}/{name}:7447", local)
    return tok


def translate(cmd: list, svc: dict, *, connect: str, compose_dir: Path, run_dir: Path,
              routers: Optional[dict] = None, replica: int = 0) -> list[str]:
    """A compose command as a local command line (``connect``: the service's own router)."""
    vols = volume_map(svc, compose_dir, run_dir)
    routers = routers if routers is not None else {"router": connect}
    out = []
    for tok in cmd:
        tok = map_endpoint(str(tok), routers)
        if tok == "0.0.0.0":
            tok = "127.0.0.1"
        for dst, host in vols:
            if tok == dst or tok.startswith(dst.rstrip("/") + "/"):
                tok = host + tok[len(dst):]
                break
        out.append(tok)
    if "--metrics-port" in out[:-1] and replica:
        i = out.index("--metrics-port") + 1
        out[i] = str(int(out[i]) + replica)
    if out and out[0] in MODULES:
        if "--connect" not in out:
            out += ["--connect", connect]
        out = [sys.executable, "-m", MODULES[out[0]]] + out[1:]
    elif out and out[0] in ("python", "python3"):
        out[0] = sys.executable
    return out


def router_of(name: str, services: dict, routers: list) -> str:
    """The router a service talks to: the first router it depends on, else the first router."""
    for dep in services[name].get("depends_on") or []:
        if dep in routers:
            return dep
    return routers[0]


def _fill(text: str, **kw) -> str:
    for k, v in kw.items():
        text = text.replace("{" + k + "}", str(v))
    return text


def parse_kv(items) -> dict:
    out = {}
    for it in items or []:
        k, sep, v = it.partition("=")
        if not sep:
            raise SystemExit(f"expected SERVICE=VALUE, got {it!r}")
        out[k] = v
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--compose", default=str(HERE / "docker-compose.yml"))
    p.add_argument("--port", type=int, default=7447, help="local router port on 127.0.0.1 (default 7447)")
    p.add_argument("--run-dir", default=str(ROOT / "runs" / "local"), help="named volumes and logs go here")
    p.add_argument("--sim-clients", type=int, default=None, help="replicas of sim-client (default: the compose file)")
    p.add_argument("--set", action="append", metavar="SERVICE=CMD", help="replace a service's command")
    p.add_argument("--append", action="append", metavar="SERVICE=ARGS", help="append arguments to a command")
    p.add_argument("--timeout", type=float, default=3600.0, help="give up on the jobs after this many seconds")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="wait this long for the planner to be alive")
    p.add_argument("--prefix", default="mstt")
    args = p.parse_args(argv)

    import zenoh

    sys.path.insert(0, str(ROOT))
    from shared.protocol import Keys
    from shared.zenoh_config import make_config

    compose_path = Path(args.compose).resolve()
    compose_dir = compose_path.parent
    run_dir = Path(args.run_dir).resolve()
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    services = load_compose(compose_path)["services"]
    sets, appends = parse_kv(args.set), parse_kv(args.append)

    routers = [n for n, s in services.items() if is_router(s)]
    if not routers:
        raise SystemExit("expected at least one eclipse/zenoh router service")
    local = {name: f"tcp/127.0.0.1:{args.port + i}" for i, name in enumerate(routers)}
    connect = local[routers[0]]
    opened_routers = []
    for name in order({n: services[n] for n in routers}):
        rsvc = services[name]
        rcmd = [str(x) for x in rsvc.get("command") or []]
        rconf, links = None, []
        if "-c" in rcmd:
            rconf = translate([rcmd[rcmd.index("-c") + 1]], rsvc, connect=connect, compose_dir=compose_dir,
                              run_dir=run_dir, routers=local)[0]
            try:
                links = json.loads(zenoh.Config.from_file(rconf).get_json("connect/endpoints")) or []
            except Exception:
                links = []
        for flag in ("-e", "--connect"):
            links += [rcmd[i + 1] for i, x in enumerate(rcmd[:-1]) if x == flag]
        links = [map_endpoint(str(e), local) for e in links]
        opened_routers.append(zenoh.open(make_config("router", listen=[local[name]], connect=links,
                                                     config_file=rconf, scouting=False)))
        print(f"router {name}: {local[name]} (config {rconf}; linked to {links or 'nothing'})", flush=True)

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    daemons: list[tuple[str, subprocess.Popen]] = []
    jobs: list[tuple[str, subprocess.Popen]] = []
    logs = []

    def spawn(name: str, i: int) -> subprocess.Popen:
        svc = services[name]
        mine = local[router_of(name, services, routers)]
        fill = {"connect": mine, "i": i, "run_dir": run_dir}
        kw = {"connect": mine, "compose_dir": compose_dir, "run_dir": run_dir, "routers": local, "replica": i}
        if name in sets:
            cmd = translate(shlex.split(_fill(sets[name], **fill)), svc, **kw)
        else:
            cmd = translate(list(svc.get("command") or []), svc, **kw)
        if name in appends:
            cmd += shlex.split(_fill(appends[name], **fill))
        for _, host in volume_map(svc, compose_dir, run_dir):
            if host.startswith(str(run_dir)):
                Path(host).mkdir(parents=True, exist_ok=True)
        log = open(run_dir / "logs" / f"{name}-{i}.log", "wb")
        logs.append(log)
        print(f"start {name}[{i}]: {shlex.join(cmd)}", flush=True)
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)

    watcher = zenoh.open(make_config("client", connect=[local[routers[-1]]], connect_timeout_s=10))
    rc = 0
    status: dict[str, list] = {}
    try:
        names = [n for n in order(services) if n not in routers]
        for name in names:
            if services[name].get("restart"):
                n = int(((services[name].get("deploy") or {}).get("replicas")) or 1)
                daemons += [(name, spawn(name, i)) for i in range(n)]
        keys = Keys(args.prefix)
        deadline = time.monotonic() + args.ready_timeout
        n_planners = sum(1 for n, pr in daemons if "planner_server.cli" in " ".join(map(str, pr.args)))

        def alive():
            return len([r for r in watcher.liveliness().get(keys.alive("*"), timeout=1.0) if r.ok is not None])

        while alive() < max(1, n_planners):
            dead = [(n, pr.returncode) for n, pr in daemons if pr.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise SystemExit(f"no planner became alive (exited: {dead}); see {run_dir / 'logs'}")
            time.sleep(0.2)
        print(f"planner alive ({max(1, n_planners)} replica(s))", flush=True)
        time.sleep(0.3)      # let daemons (the recorder) finish declaring
        for name in names:
            if not services[name].get("restart"):
                n = args.sim_clients if (name == "sim-client" and args.sim_clients is not None) else \
                    int(((services[name].get("deploy") or {}).get("replicas")) or 1)
                jobs += [(name, spawn(name, i)) for i in range(n)]
        deadline = time.monotonic() + args.timeout
        for name, pr in jobs:
            try:
                pr.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pr.kill()
                pr.wait()
            status.setdefault(name, []).append(pr.returncode)
    except KeyboardInterrupt:
        rc = 130
    finally:
        for name, pr in jobs:
            if pr.poll() is None:
                pr.terminate()
        for name, pr in reversed(daemons):
            if pr.poll() is None:
                pr.send_signal(signal.SIGTERM)
            try:
                pr.wait(15)
            except subprocess.TimeoutExpired:
                pr.kill()
                pr.wait()
            status.setdefault(name, []).append(pr.returncode)
        watcher.close()
        for r in reversed(opened_routers):
            r.close()
        for log in logs:
            log.close()
    ok = all(c == 0 for codes in status.values() for c in codes)
    print(json.dumps({"run_dir": str(run_dir), "exit_codes": status, "ok": ok}, sort_keys=True), flush=True)
    return rc or (0 if ok else 1)


if __name__ == "__main__":
    sys.exit(main())
