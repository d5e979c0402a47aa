"""``planner-server``: serve planners over Zenoh.

    planner-server                                   # embedded artifacts, a router on tcp/127.0.0.1:7447
    planner-server --artifacts runs/maze2d --artifacts runs/fetch
    planner-server --connect tcp/router:7447         # a client of an existing router (compose)
    planner-server --config compose/config/server.json5

Without ``--connect`` (and without ``--mode``/``--config``) the server is its own router listening
on ``--listen`` (default tcp/127.0.0.1:7447), so sim clients and a recorder can connect to it
directly. ``--router`` forces that even with ``--connect`` (a router that also joins another one).
Multicast scouting stays off unless ``--scouting`` (or the config file) turns it on.

``--planner-factory MODULE:CALLABLE`` loads planners from a callable returning one planner or a
list (tests, benchmarks, baselines): it replaces the artifact loader and needs no torch.
SIGINT/SIGTERM: the liveliness token and queryables are withdrawn, queued requests are answered
``shutting_down``, the session is closed, exit status 0.

As a zenoh client (``--connect``) the server keeps trying to reach its router until ``--wait``
seconds (default: forever), logging each try, so it may be started before the router.
Several servers may serve the same env (replicas): give each its own ``--server-id`` (default:
the zenoh session id). ``--metrics-port P`` serves Prometheus metrics on 127.0.0.1:P
(``--metrics-addr`` to change; off by default). ``--device cpu|cuda|auto`` picks where artifact
planners run (auto: cuda when torch sees one).
"""
from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Optional

from shared.overrides import OverrideError, plan_overrides
from shared.cliargs import HelpFormatter, add_log_level, add_threads, print_config
from shared.protocol import DEFAULT_ENDPOINT, RequestLimits
from shared.zenoh_config import add_zenoh_arguments, config_summary, make_config, zenoh_settings

log = logging.getLogger("mstt.planner_server")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="planner-server", description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("--artifacts", action="append", metavar="DIR", default=None,
                   help="an artifact folder (repeatable: one env each; default: the embedded artifacts)")
    p.add_argument("--planner-factory", action="append", metavar="MODULE:CALLABLE", default=None,
                   help="load planners from a callable instead of artifacts (repeatable)")
    p.add_argument("--set", action="append", metavar="plan.FIELD=VALUE", default=[], dest="overrides",
                   help="override a test-time setting of every artifact folder loaded, e.g. --set "
                        "plan.n_candidates=64 (repeatable; default: the folders' own settings)")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration as JSON and exit (loads nothing, opens no session)")
    z = add_zenoh_arguments(
        p, mode_help="zenoh mode (default: router, or client when --connect is given, or the config file's)",
        connect_help="router endpoint to connect to (repeatable; default: none, the server is its own router); "
                     "makes the server a zenoh client",
        listen_help=f"endpoint to listen on (repeatable; default: {DEFAULT_ENDPOINT} when routing)",
        wait_help="as a client: seconds to keep trying to reach the router (default: forever, logging each try)")
    z.add_argument("--router", action="store_true", help="also act as a zenoh router listening on --listen")
    z.add_argument("--method-prefixes", action="store_true",
                   help="serve each method under PREFIX/<method> (several methods of one env side by side; "
                        "clients use --prefix PREFIX/<method>)")
    b = p.add_argument_group("service")
    b.add_argument("--max-batch", type=int, default=16, help="rows per plan_batch call (1 = no batching)")
    b.add_argument("--max-wait-ms", type=float, default=2.0, help="longest wait to fill a batch, in ms")
    b.add_argument("--workers", type=int, default=1, help="plan workers per env")
    b.add_argument("--queue-limit", type=int, default=256, help="waiting requests per env before 'overloaded'")
    b.add_argument("--mask-cache", type=int, default=1024, help="masks kept per env (LRU)")
    b.add_argument("--max-payload-bytes", type=int, default=RequestLimits.max_payload_bytes,
                   help="largest request accepted, in bytes")
    b.add_argument("--server-id", default=None, help="replica id in keys and liveliness (default: the zenoh session id)")
    b.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu",
                   help="where artifact planners run (auto = cuda when available)")
    b.add_argument("--metrics-port", type=int, default=None,
                   help="serve Prometheus metrics on this port (default: off; 0 = any free port)")
    b.add_argument("--metrics-addr", default="127.0.0.1", help="address for --metrics-port")
    add_threads(b, 1, help="torch.set_num_threads for artifact planners (1: measured fastest on 2 cores)")
    b.add_argument("--cpus", default=None, metavar="LIST",
                   help="pin the server's threads to these CPUs, e.g. 0 or 0,2 or 0-3 (Linux sched_setaffinity; "
                        "default: no pinning). One replica per core keeps a decision's weights in that core's "
                        "cache (docs/deploy.md)")
    add_log_level(p)
    return p


def zenoh_config_from_args(args):
    """The zenoh config for these flags (see the module docstring for the rules)."""
    mode, listen, connect = args.mode, args.listen, args.connect
    if args.router:
        mode = "router"
        listen = listen or [DEFAULT_ENDPOINT]
        connect = connect or []
    elif args.config is None and mode is None:
        if connect:
            mode, listen = "client", listen or []
        else:
            mode, listen, connect = "router", listen or [DEFAULT_ENDPOINT], []
    elif args.config is None and mode in ("router", "peer"):
        listen = listen or ([DEFAULT_ENDPOINT] if mode == "router" else [])
        connect = connect or []
    return make_config(mode, connect=connect, listen=listen, config_file=args.config,
                       scouting=True if args.scouting else None)


def _load_factory(spec: str):
    if ":" not in spec:
        raise SystemExit(f"planner-server: --planner-factory wants MODULE:CALLABLE, got {spec!r}")
    mod, _, attr = spec.partition(":")
    fn = getattr(importlib.import_module(mod), attr)
    out = fn()
    return list(out) if isinstance(out, (list, tuple)) else [out]


def resolve_device(name: str) -> str:
    """cpu | cuda | auto -> the device artifact planners are loaded on (a clear exit where it cannot be had)."""
    from planner_server.devices import DeviceError, resolve_device as resolve

    try:
        return resolve(name)
    except DeviceError as e:
        raise SystemExit(f"planner-server: --device: {e}") from None


def load_planners(args) -> list[tuple[object, str]]:
    """[(planner, source)] from --planner-factory, --artifacts, or the embedded artifacts."""
    found: list[tuple[object, str]] = []
    for spec in args.planner_factory or []:
        found += [(p, f"factory {spec}") for p in _load_factory(spec)]
    paths = [Path(a) for a in (args.artifacts or [])]
    if not paths and not found:
        try:
            from planner_server.methods import embedded_artifacts
        except (ImportError, AttributeError) as e:
            raise SystemExit("planner-server: no --artifacts given and the embedded artifacts are unavailable "
                             f"(planner_server.methods.embedded_artifacts: {e}); pass --artifacts DIR") from None
        paths = list(embedded_artifacts())
        if not paths:
            raise SystemExit("planner-server: no --artifacts given and no embedded artifacts are installed "
                             "(planner_server/embedded/<env>/); train some with mstt-train and pass --artifacts DIR")
    for path in paths:
        if not path.is_dir():
            raise SystemExit(f"planner-server: --artifacts {path}: not a folder")
    if paths:
        if args.threads:
            import torch

            torch.set_num_threads(int(args.threads))
        from planner_server.methods import load_planner

        device = resolve_device(getattr(args, "device", "cpu"))
        args.resolved_device = device
        over = server_plan_overrides(args) or None
        for path in paths:
            try:
                found.append((load_planner(path, plan_overrides=over, device=device), str(path)))
            except Exception as e:
                if not over:
                    raise
                sets = " ".join(f"--set {x}" for x in args.overrides)
                raise SystemExit(f"planner-server: {sets}: cannot load {path} with it: {type(e).__name__}: {e}") from None
    elif args.overrides:
        raise SystemExit("planner-server: --set changes the settings of artifact folders; planners from "
                         "--planner-factory take their own")
    return found


def server_plan_overrides(args) -> dict:
    """``--set plan.FIELD=VALUE`` -> ``{FIELD: VALUE}`` (a clear exit for anything else)."""
    try:
        return plan_overrides(args.overrides)
    except OverrideError as e:
        raise SystemExit(f"planner-server: {e}") from None


def artifact_paths(args) -> list:
    """The artifact folders this command would load (the embedded ones when none is named)."""
    if args.artifacts or args.planner_factory:
        return [str(Path(a)) for a in args.artifacts or []]
    try:
        from planner_server.methods import embedded_artifacts
    except (ImportError, AttributeError):
        return []
    return [str(p) for p in embedded_artifacts()]


def resolved_config(args) -> dict:
    """What ``--print-config`` prints: every setting after defaults and rules are applied."""
    return {
        "program": "planner-server",
        "artifacts": artifact_paths(args),
        "planner_factory": list(args.planner_factory or []),
        "plan_overrides": server_plan_overrides(args),
        "zenoh": {**zenoh_settings(args), "router": bool(args.router), "method_prefixes": bool(args.method_prefixes),
                  "resolved": config_summary(zenoh_config_from_args(args))},
        "service": {"max_batch": args.max_batch, "max_wait_ms": args.max_wait_ms, "workers": args.workers,
                    "queue_limit": args.queue_limit, "mask_cache": args.mask_cache,
                    "max_payload_bytes": args.max_payload_bytes, "server_id": args.server_id},
        "device": args.device, "threads": args.threads, "cpus": args.cpus,
        "metrics": None if args.metrics_port is None else {"port": args.metrics_port, "addr": args.metrics_addr},
        "log_level": args.log_level,
    }


def parse_cpus(spec: str) -> set:
    """``0`` | ``0,2`` | ``0-3`` | ``0-1,4`` -> a set of CPU numbers (ValueError with the reason)."""
    out = set()
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"{spec!r}: want CPU numbers like 0 or 0,2 or 0-3")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"{spec!r}: range {part} runs backwards")
        out.update(range(a, b + 1))
    if not out:
        raise ValueError(f"{spec!r}: no CPUs")
    return out


def pin_cpus(spec: str) -> set:
    """Pin this process's threads (those started from now on inherit it) to ``spec``'s CPUs."""
    if not hasattr(os, "sched_setaffinity"):
        raise SystemExit("planner-server: --cpus needs Linux (os.sched_setaffinity)")
    try:
        cpus = parse_cpus(spec)
    except ValueError as e:
        raise SystemExit(f"planner-server: --cpus {e}") from None
    allowed = os.sched_getaffinity(0)
    if not cpus <= allowed:
        raise SystemExit(f"planner-server: --cpus {spec}: CPUs {sorted(cpus - allowed)} are not available "
                         f"(this process may use {sorted(allowed)})")
    os.sched_setaffinity(0, cpus)
    return cpus


def main(argv: Optional[list] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_config:
        return print_config(resolved_config(args))
    server_plan_overrides(args)            # a malformed --set fails before anything loads
    cpus = pin_cpus(args.cpus) if args.cpus is not None else None     # before torch and zenoh start threads
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    if logging.getLogger().level > logging.DEBUG:
        logging.getLogger("zenoh").setLevel(logging.WARNING)
    if cpus is not None:
        log.info("pinned to CPUs %s", sorted(cpus))
    stop = threading.Event()

    def on_signal(signum, frame):
        log.info("signal %d: shutting down", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    try:
        loaded = load_planners(args)
    except SystemExit:
        raise
    except Exception as e:
        print(f"planner-server: cannot load planners: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    groups: dict = {}
    for p, src in loaded:
        key = f"{args.prefix}/{p.info().method}" if args.method_prefixes else args.prefix
        groups.setdefault(key, []).append((p, src))
    for key, members in groups.items():
        envs = [p.info().spec.name for p, _ in members]
        if len(set(envs)) != len(envs):
            print(f"planner-server: two planners for the same env under {key} in {envs}"
                  + ("" if args.method_prefixes else " (--method-prefixes serves each method under its own prefix)"),
                  file=sys.stderr)
            return 2

    from planner_server.service import PlannerService
    from shared.zenoh_config import open_session

    cfg = zenoh_config_from_args(args)
    summary = config_summary(cfg)
    try:
        session = open_session(lambda: zenoh_config_from_args(args), wait_s=args.wait, what="planner-server",
                               logger=log, stop=stop)
    except Exception as e:
        print(f"planner-server: cannot open the zenoh session ({json.dumps(summary)}): {e}", file=sys.stderr)
        return 1
    if session is None:
        log.info("stopped before the router was reached")
        return 0
    svcs = []
    metrics = None
    try:
        if args.metrics_port is not None:
            from planner_server.metrics import ServiceMetrics

            metrics = ServiceMetrics(args.metrics_port, addr=args.metrics_addr)
            log.info("metrics on http://%s:%d/metrics", args.metrics_addr, metrics.port)
        for key, members in groups.items():
            svc = PlannerService(session, [p for p, _ in members], prefix=key, max_batch=args.max_batch,
                                 max_wait_ms=args.max_wait_ms, workers=args.workers, queue_limit=args.queue_limit,
                                 mask_cache_size=args.mask_cache, server_id=args.server_id,
                                 limits=RequestLimits(max_payload_bytes=args.max_payload_bytes),
                                 device=getattr(args, "resolved_device", "cpu"), metrics=metrics).start()
            svcs.append(svc)
            log.info("planner-server %s up: server_id=%s mode=%s listen=%s connect=%s multicast=%s prefix=%s",
                     svc.version, svc.server_id, summary["mode"], summary["listen"], summary["connect"],
                     summary["multicast_scouting"], key)
            for planner, source in members:
                pi = planner.info()
                s = pi.spec
                log.info("serving env=%s method=%s H=%d state_dim=%d action_dim=%d skill_slice=%s L=%d manifest=%s from %s",
                         s.name, pi.method, s.horizon, s.state_dim, s.action_dim, list(s.skill_slice), pi.codebook_size,
                         pi.manifest_hash, source)
            log.info("ready: %s", ", ".join(svc.keys.plan(p.info().spec.name) for p, _ in members))
        while not stop.wait(0.5):
            pass
    finally:
        for svc in svcs:
            svc.close()
        session.close()
        if metrics is not None:
            metrics.close()
        log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
