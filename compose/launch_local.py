#!/usr/bin/env python3
"""Run compose/docker-compose.yml as plain processes (no Docker), on 127.0.0.1 only.

    python compose/launch_local.py                           # router + planner + recorder + 2 sim-clients
    python compose/launch_local.py --sim-clients 4 --port 7500 --run-dir runs/local
    python compose/launch_local.py --append planner="--planner-factory tests.fakes:fake_maze2d" \\
        --set sim-client="python examples/external_client.py --connect {connect} --publish-run ext-{i}"

How the compose file maps onto processes:

- the ``eclipse/zenoh`` service becomes an in-process zenoh router (a Python session in router mode)
  loaded from the same JSON5 config, listening on ``tcp/127.0.0.1:PORT`` instead;
- ``planner-server`` / ``sim-client`` commands run as ``python -m planner_server.cli`` /
  ``python -m sim_client.cli`` with the same arguments, where ``tcp/router:7447`` becomes the local
  router, bind-mounted container paths become the host paths and named volumes become folders
  under ``--run-dir``; ``--connect`` to the local router is added where the command has none;
- services with a ``restart`` policy are daemons (started first, stopped with SIGTERM at the end);
  the others are jobs, run ``deploy.replicas`` times (or ``--sim-clients``), and the launcher
  returns when they have all finished: exit status 0 when every job and every daemon exited 0.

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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MODULES = {"planner-server": "planner_server.cli", "sim-client": "sim_client.cli"}


# ---------------------------------------------------------------------------- a small YAML subset


def _strip_comment(line: str) -> str:
    out, quote = [], None
    for i, ch in enumerate(line):
        if quote:
            if ch == "\\" and quote == '"':
                out.append(ch)
                continue
            if ch == quote and (i == 0 or line[i - 1] != "\\"):
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            break
        out.append(ch)
    return "".join(out).rstrip()


def _scalar(text: str, where: str):
    t = text.strip()
    if t == "":
        return None
    if t[0] in "[\"" or t == "{}":
        try:
            return json.loads(t)
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}: not in the supported YAML subset ({e}): {t}") from None
    if t[0] in "'{&*!|>":
        raise ValueError(f"{where}: unsupported YAML construct: {t}")
    if t in ("true", "false"):
        return t == "true"
    if t.lstrip("-").isdigit():
        return int(t)
    return t


def load_compose(path) -> dict:
    """Parse the subset of YAML our compose file uses (block maps, '- scalar' lists, JSON flow values)."""
    rows = []
    for n, raw in enumerate(Path(path).read_text().splitlines(), 1):
        if "\t" in raw[: len(raw) - len(raw.lstrip())]:
            raise ValueError(f"{path}:{n}: tabs in indentation")
        line = _strip_comment(raw)
        if line.strip():
            rows.append((n, len(line) - len(line.lstrip(" ")), line.strip()))

    def block(i: int, indent: int):
        if rows[i][2].startswith("- ") or rows[i][2] == "-":
            out = []
            while i < len(rows) and rows[i][1] == indent and rows[i][2].startswith("-"):
                n, _, text = rows[i]
                item = text[1:].strip()
                if ":" in item and not item.startswith(("\"", "[")):
                    raise ValueError(f"{path}:{n}: lists of maps are not in the supported subset")
                out.append(_scalar(item, f"{path}:{n}"))
                i += 1
            return out, i
        out = {}
        while i < len(rows) and rows[i][1] == indent:
            n, _, text = rows[i]
            if text.startswith("-"):
                raise ValueError(f"{path}:{n}: a list item where a key was expected")
            key, sep, rest = text.partition(":")
            if not sep or not key or key[0] in "\"'":
                raise ValueError(f"{path}:{n}: expected 'key: value'")
            key = key.strip()
            if key in out:
                raise ValueError(f"{path}:{n}: duplicate key {key!r}")
            if rest.strip():
                out[key] = _scalar(rest, f"{path}:{n}")
                i += 1
            elif i + 1 < len(rows) and rows[i + 1][1] > indent:
                out[key], i = block(i + 1, rows[i + 1][1])
            else:
                out[key] = None
                i += 1
        if i < len(rows) and rows[i][1] > indent:
            raise ValueError(f"{path}:{rows[i][0]}: unexpected indentation")
        return out, i

    if not rows:
        return {}
    doc, i = block(0, rows[0][1])
    if i != len(rows):
        raise ValueError(f"{path}:{rows[i][0]}: unexpected indentation")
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


def translate(cmd: list, svc: dict, *, connect: str, compose_dir: Path, run_dir: Path) -> list[str]:
    """A compose command as a local command line."""
    vols = volume_map(svc, compose_dir, run_dir)
    out = []
    for tok in cmd:
        tok = str(tok)
        for scheme in ("tcp", "tls", "udp", "quic"):
            tok = tok.replace(f"{scheme}/router:7447", connect)
        for dst, host in vols:
            if tok == dst or tok.startswith(dst.rstrip("/") + "/"):
                tok = host + tok[len(dst):]
                break
        out.append(tok)
    if out and out[0] in MODULES:
        if "--connect" not in out:
            out += ["--connect", connect]
        out = [sys.executable, "-m", MODULES[out[0]]] + out[1:]
    elif out and out[0] in ("python", "python3"):
        out[0] = sys.executable
    return out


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
    connect = f"tcp/127.0.0.1:{args.port}"

    routers = [n for n, s in services.items() if is_router(s)]
    if len(routers) != 1:
        raise SystemExit(f"expected one eclipse/zenoh router service, found {routers}")
    rsvc = services[routers[0]]
    rcmd = [str(x) for x in rsvc.get("command") or []]
    rconf = None
    if "-c" in rcmd:
        rconf = translate([rcmd[rcmd.index("-c") + 1]], rsvc, connect=connect, compose_dir=compose_dir,
                          run_dir=run_dir)[0]
    router = zenoh.open(make_config("router", listen=[connect], connect=[], config_file=rconf, scouting=False))
    print(f"router: {connect} (config {rconf})", flush=True)

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    daemons: list[tuple[str, subprocess.Popen]] = []
    jobs: list[tuple[str, subprocess.Popen]] = []
    logs = []

    def spawn(name: str, i: int) -> subprocess.Popen:
        svc = services[name]
        fill = {"connect": connect, "i": i, "run_dir": run_dir}
        if name in sets:
            cmd = translate(shlex.split(_fill(sets[name], **fill)), svc, connect=connect,
                            compose_dir=compose_dir, run_dir=run_dir)
        else:
            cmd = translate(list(svc.get("command") or []), svc, connect=connect, compose_dir=compose_dir,
                            run_dir=run_dir)
        if name in appends:
            cmd += shlex.split(_fill(appends[name], **fill))
        for _, host in volume_map(svc, compose_dir, run_dir):
            if host.startswith(str(run_dir)):
                Path(host).mkdir(parents=True, exist_ok=True)
        log = open(run_dir / "logs" / f"{name}-{i}.log", "wb")
        logs.append(log)
        print(f"start {name}[{i}]: {shlex.join(cmd)}", flush=True)
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)

    watcher = zenoh.open(make_config("client", connect=[connect], connect_timeout_s=10))
    rc = 0
    status: dict[str, list] = {}
    try:
        names = [n for n in order(services) if n not in routers]
        for name in names:
            if services[name].get("restart"):
                daemons.append((name, spawn(name, 0)))
        keys = Keys(args.prefix)
        deadline = time.monotonic() + args.ready_timeout
        while not [r for r in watcher.liveliness().get(keys.alive("*"), timeout=1.0) if r.ok is not None]:
            dead = [(n, pr.returncode) for n, pr in daemons if pr.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise SystemExit(f"no planner became alive (exited: {dead}); see {run_dir / 'logs'}")
            time.sleep(0.2)
        print("planner alive", flush=True)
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
        router.close()
        for log in logs:
            log.close()
    ok = all(c == 0 for codes in status.values() for c in codes)
    print(json.dumps({"run_dir": str(run_dir), "exit_codes": status, "ok": ok}, sort_keys=True), flush=True)
    return rc or (0 if ok else 1)


if __name__ == "__main__":
    sys.exit(main())
