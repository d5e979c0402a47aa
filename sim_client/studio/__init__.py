"""``sim-client studio``: a browser page to draw a demo, see what it admits and watch an episode as
it is planned, a client of the planner service like any other (``--connect EP``) or of planners
loaded here (``--in-process``). ``docs/studio.md`` has the page's hooks and the message schema.

The web server (Starlette on uvicorn, websockets) is imported only by ``sim_client.studio.server``,
when the studio runs; this module adds the sub-command and nothing heavier.
"""
from __future__ import annotations

import ipaddress

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_parser(sub) -> None:
    from shared.cliargs import HelpFormatter
    from shared.zenoh_config import add_zenoh_arguments

    s = sub.add_parser("studio", help="a browser studio: draw a demo, run an episode, watch every decision",
                       formatter_class=HelpFormatter)
    s.add_argument("--in-process", action="store_true",
                   help="load the planners here: the embedded artifacts, and every method under --artifacts-root "
                        "(default: reach a running planner service through the zenoh flags)")
    s.add_argument("--artifacts-root", default="artifacts",
                   help="with --in-process: more planners from ROOT/<env>/<method> (for Compare)")
    s.add_argument("--host", default=DEFAULT_HOST, help="address to listen on (any but loopback needs --token)")
    s.add_argument("--port", type=int, default=DEFAULT_PORT, help="port to listen on (0 = any free)")
    s.add_argument("--token", default=None,
                   help="a secret the page must present (?token=... on the page's address); required off loopback")
    s.add_argument("--replay-dir", default=None,
                   help="a folder written by 'sim-client record' whose trajectories the page may replay")
    s.add_argument("--world", default=None, help="the world the page opens with (default: the first)")
    s.add_argument("--quiet", action="store_true", help="no access log")
    g = add_zenoh_arguments(s, wait=5.0, wait_help="seconds to wait for a live planner of a world", prefix=False)
    g.add_argument("--prefix", action="append", default=None,
                   help="the key prefix of a planner service (repeat it for several, e.g. two methods to "
                        "compare; default: mstt)")
    s.set_defaults(func=_run)


def _run(args) -> int:
    if args.in_process and (args.connect or args.config or args.listen or args.prefix):
        raise ValueError("--in-process loads the planners here: it takes none of --connect, --listen, --config, "
                         "--prefix")
    if not is_loopback(args.host) and not args.token:
        raise ValueError(f"--host {args.host} is not a loopback address: add --token SECRET (the page then needs "
                         f"?token=SECRET), or keep the default --host 127.0.0.1")
    from sim_client.studio.server import serve

    return serve(args)
