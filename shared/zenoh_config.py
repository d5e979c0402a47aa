"""Build a ``zenoh.Config`` from the handful of knobs our CLIs expose (no torch, no mujoco).

Rules shared by every MSTT process:

- multicast scouting is off unless asked for (``scouting=True`` or a config file that enables it);
- a client connects to explicit endpoints (default ``tcp/127.0.0.1:7447``) and listens nowhere;
- a router or peer listens on explicit endpoints only (never the zenoh default ``[::]``);
- an explicit ``--config FILE.json5`` is the base; flags given on the command line override it.
"""
from __future__ import annotations

import atexit
import json
import logging
import socket
import threading
import time
import weakref
from pathlib import Path
from typing import Iterable, Optional, Sequence

import zenoh

from shared.protocol import DEFAULT_ENDPOINT, DEFAULT_PREFIX

MODES = ("client", "peer", "router")
RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}


def _as_list(v: Optional[Iterable[str] | str]) -> list[str]:
    if v is None:
        return []
    if isinstance(v, str):
        return [v]
    return [str(x) for x in v]


def make_config(
    mode: Optional[str] = None,
    *,
    connect: Optional[Sequence[str] | str] = None,
    listen: Optional[Sequence[str] | str] = None,
    config_file: Optional[str | Path] = None,
    scouting: Optional[bool] = None,
    extra: Optional[dict] = None,
    connect_timeout_s: Optional[float] = None,
) -> zenoh.Config:
    """A zenoh config.

    ``mode``/``connect``/``listen`` left as None keep what the file says (or the defaults below when
    there is no file). ``scouting=None`` means "off unless the file turns it on".
    ``connect_timeout_s`` (clients): how long ``zenoh.open`` keeps trying to reach a router that is
    not up yet. Clients retry a lost router every 0.1-1 s.
    ``extra`` maps config paths (``"transport/link/tx/lease"``) to JSON-able values.
    """
    if config_file is not None:
        cfg = zenoh.Config.from_file(str(config_file))
    else:
        cfg = zenoh.Config()
        if mode is None:
            mode = "client"
        if connect is None and mode == "client":
            connect = [DEFAULT_ENDPOINT]
        if listen is None:
            listen = [DEFAULT_ENDPOINT] if mode == "router" else []
        if scouting is None:
            scouting = False
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        cfg.insert_json5("mode", json.dumps(mode))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(_as_list(connect)))
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(_as_list(listen)))
    if scouting is not None:
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(scouting)))
    if mode == "client" or (mode is None and config_file is None):
        # come back quickly after a router restart (zenoh's defaults back off to longer periods)
        cfg.insert_json5("connect/retry", json.dumps(RETRY))
        if connect_timeout_s is not None:
            # open() keeps trying this long for a router that is not up yet, then fails
            cfg.insert_json5("connect/timeout_ms", json.dumps(int(connect_timeout_s * 1000)))
    for key, value in (extra or {}).items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(make_cfg, *, wait_s: Optional[float] = None, what: str = "zenoh session",
                 logger: Optional[logging.Logger] = None, attempt_s: float = 2.0,
                 stop: Optional[threading.Event] = None) -> Optional[zenoh.Session]:
    """Open a session, retrying while its router is not up yet (daemons started before their router).

    ``make_cfg()`` builds a fresh config for each try; a client-mode config gets
    ``connect/timeout_ms`` = ``attempt_s`` so each try is bounded (zenoh retries the endpoints
    within it, every 0.1-1 s). Each failed try is logged. ``wait_s=None`` tries forever, otherwise
    the last error is raised after ``wait_s`` seconds. Returns None if ``stop`` is set meanwhile.
    """
    logger = logger or logging.getLogger("mstt.zenoh")
    deadline = None if wait_s is None else time.monotonic() + max(0.0, float(wait_s))
    n = 0
    while True:
        n += 1
        cfg = make_cfg()
        left = None if deadline is None else deadline - time.monotonic()
        per_try = attempt_s if left is None else max(0.2, min(attempt_s, left))
        try:
            if json.loads(cfg.get_json("mode")) == "client":
                cfg.insert_json5("connect/timeout_ms", json.dumps(int(per_try * 1000)))
        except Exception:
            pass
        try:
            return zenoh.open(cfg)
        except Exception as e:
            summary = config_summary(cfg)
            if deadline is not None and time.monotonic() >= deadline:
                raise
            logger.warning("%s: try %d to reach %s failed (%s); retrying%s", what, n, summary.get("connect"),
                           str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__,
                           "" if deadline is None else f" for {max(0.0, deadline - time.monotonic()):.0f} s more")
            if stop is not None and stop.wait(0.1):
                return None


def config_summary(cfg: zenoh.Config) -> dict:
    """mode / connect / listen / multicast as plain values, for start-up logs."""
    def get(key):
        try:
            return json.loads(cfg.get_json(key))
        except Exception:
            return None

    return {
        "mode": get("mode"),
        "connect": get("connect/endpoints"),
        "listen": get("listen/endpoints"),
        "multicast_scouting": get("scouting/multicast/enabled"),
    }


def add_zenoh_arguments(parser, *, default_mode: str = "client", mode_help: Optional[str] = None,
                        connect_help: Optional[str] = None, listen_help: Optional[str] = None,
                        wait: Optional[float] = None, wait_help: Optional[str] = None,
                        prefix: bool = True):
    """The Zenoh flags every MSTT process takes, in one ``zenoh`` argument group (returned, so a
    program may add its own, e.g. ``planner-server --router``):

    ``--config FILE.json5`` (the base), repeatable ``--connect`` and ``--listen``, ``--mode``,
    ``--scouting``, ``--wait SECONDS`` and ``--prefix``. The flags override the file; without a
    file a client connects to ``tcp/127.0.0.1:7447`` and listens nowhere, multicast scouting off.
    ``*_help`` replace the role-specific parts of the help texts; ``wait`` is ``--wait``'s default
    (None: keep trying forever)."""
    g = parser.add_argument_group("zenoh", "Where the process meets the others (a zenoh JSON5 file, then flags "
                                           "that override it).")
    g.add_argument("--config", metavar="FILE.json5", default=None,
                   help="a zenoh JSON5 config file as the base, e.g. compose/config/client-tls.json5; the flags "
                        "below override it (default: none, the rules of shared/zenoh_config.py)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help=connect_help or f"endpoint to connect to (repeatable; default: {DEFAULT_ENDPOINT} "
                                        "without --config)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help=listen_help or "endpoint to listen on (repeatable; default: none as a client, "
                                       f"{DEFAULT_ENDPOINT} as a router)")
    g.add_argument("--mode", choices=MODES, default=None,
                   help=mode_help or f"zenoh mode (default: {default_mode}, or the config file's)")
    g.add_argument("--scouting", action="store_true", default=None,
                   help="turn multicast scouting on (default: off)")
    g.add_argument("--wait", type=float, default=wait, metavar="SECONDS",
                   help=wait_help or ("seconds to keep trying to reach the router at start (default: "
                                      + ("forever, logging each try)" if wait is None else f"{wait:g})")))
    if prefix:
        g.add_argument("--prefix", default=DEFAULT_PREFIX, help=f"key-expression prefix (default: {DEFAULT_PREFIX})")
    return g


def config_from_args(args, *, default_mode: str = "client", connect_timeout_s: Optional[float] = None) -> zenoh.Config:
    """The zenoh config for the flags of :func:`add_zenoh_arguments`."""
    mode = args.mode
    if mode is None and args.config is None:
        mode = default_mode
    return make_config(mode, connect=args.connect, listen=args.listen, config_file=args.config,
                       scouting=True if args.scouting else None, connect_timeout_s=connect_timeout_s)


def zenoh_settings(args) -> dict:
    """The zenoh flags as given (for ``--print-config`` and worker processes)."""
    return {"config": args.config, "connect": list(args.connect) if args.connect else None,
            "listen": list(args.listen) if args.listen else None, "mode": args.mode,
            "scouting": bool(args.scouting), "wait": args.wait, "prefix": getattr(args, "prefix", DEFAULT_PREFIX)}


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free right now on ``host`` (for tests and local launchers)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def open_router(listen: Sequence[str] | str, *, config_file: Optional[str | Path] = None) -> zenoh.Session:
    """An in-process zenoh router (a Python session in router mode is a full router)."""
    return zenoh.open(make_config("router", listen=listen, connect=[], config_file=config_file,
                                  scouting=False if config_file is None else None))


def close_at_exit(obj) -> None:
    """Call ``obj.close()`` at interpreter exit if it is still alive.

    A zenoh session with Python callbacks still declared keeps the interpreter from exiting;
    closing it first avoids that (for objects a caller forgot to close).
    """
    ref = weakref.ref(obj)

    def hook():
        o = ref()
        if o is not None:
            try:
                o.close()
            except Exception:
                pass

    # zenoh runs Python callbacks on non-daemon threads, which the interpreter joins *before* the
    # atexit hooks run; threading's own exit hooks run before that join (concurrent.futures uses them)
    reg = getattr(threading, "_register_atexit", None)
    try:
        if reg is None:
            raise RuntimeError
        reg(hook)
    except RuntimeError:        # no such hook, or the interpreter is already shutting down
        atexit.register(hook)
