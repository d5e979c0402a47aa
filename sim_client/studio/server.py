"""The studio's web server: one page, its script and style (served from the package: no CDN, no
build step) and one websocket per page, on Starlette + uvicorn. The only module that imports them.

Safety: bound to loopback unless ``--host`` says otherwise, which needs ``--token``; the token is
checked on the page load (``?token=``, then a same-site cookie) and on the websocket; a websocket
from another origin is refused; a message is at most the upload limit (bigger ones close the
socket with 1009, the page says so and reconnects); every bad message is answered with an error.
"""
from __future__ import annotations

import asyncio
import hmac
import json
import logging
import socket
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Optional
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.responses import FileResponse, PlainTextResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from sim_client.studio.core import MAX_UPLOAD_BYTES, Session, Studio, StudioError

log = logging.getLogger("mstt.studio")

STATIC = Path(__file__).resolve().parent / "static"
FILES = {"studio.js": "text/javascript", "studio.css": "text/css"}
COOKIE = "mstt_studio_token"
WS_MAX_BYTES = (MAX_UPLOAD_BYTES * 4) // 3 + (64 << 10)       # a base64 upload at the limit, plus its JSON
IMMEDIATE = ("control", "ping")                               # answered even while another message is handled


def _token_ok(expected: Optional[str], given: Optional[str]) -> bool:
    return expected is None or (given is not None and hmac.compare_digest(expected.encode(), given.encode()))


def _origin_ok(ws: WebSocket) -> bool:
    """A browser's websocket must come from the page this studio served (same host:port)."""
    origin = ws.headers.get("origin")
    if origin is None:                  # not a browser (scripts, tests): the token is the check
        return True
    return urlsplit(origin).netloc == ws.headers.get("host")


def build_app(studio: Studio, token: Optional[str] = None) -> Starlette:
    async def page(request):
        given = request.query_params.get("token") or request.cookies.get(COOKIE)
        if not _token_ok(token, given):
            return PlainTextResponse("error: this studio needs its token (open the address with ?token=...)",
                                     status_code=403)
        resp = FileResponse(STATIC / "index.html", media_type="text/html")
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["Content-Security-Policy"] = ("default-src 'self'; img-src 'self' data:; "
                                                   "connect-src 'self' ws: wss:; style-src 'self'; script-src 'self'")
        if token is not None:
            resp.set_cookie(COOKIE, given, httponly=True, samesite="strict")
        return resp

    async def static(request):
        name = request.path_params["name"]
        if name not in FILES:
            return PlainTextResponse("not found", status_code=404)
        if not _token_ok(token, request.cookies.get(COOKIE) or request.query_params.get("token")):
            return PlainTextResponse("error: token needed", status_code=403)
        return FileResponse(STATIC / name, media_type=FILES[name], headers={"Cache-Control": "no-store"})

    async def health(request):
        return PlainTextResponse("ok")

    async def favicon(request):
        return Response(status_code=204)

    async def ws_endpoint(ws: WebSocket):
        given = ws.query_params.get("token") or ws.cookies.get(COOKIE)
        if not _token_ok(token, given) or not _origin_ok(ws):
            await ws.close(code=4403)
            return
        await ws.accept()
        loop = asyncio.get_running_loop()
        outbox: asyncio.Queue = asyncio.Queue()

        def send(msg: dict) -> None:            # from any thread
            loop.call_soon_threadsafe(outbox.put_nowait, msg)

        session = Session(studio, send)
        work = ThreadPoolExecutor(1, thread_name_prefix="studio-session")
        quick = ThreadPoolExecutor(1, thread_name_prefix="studio-control")

        def run(msg) -> None:
            try:
                session.handle(msg)
            except StudioError as e:
                send({"type": "error", "message": str(e), "in_reply_to": msg.get("type") if isinstance(msg, dict) else None})
            except Exception as e:               # a bug, not the page's fault: said, and the studio goes on
                log.exception("studio: handling %s failed", msg.get("type") if isinstance(msg, dict) else msg)
                send({"type": "error", "message": f"internal error: {type(e).__name__}: {e}"})

        async def sender():
            while True:
                msg = await outbox.get()
                if msg is None:
                    return
                await ws.send_text(json.dumps(msg, allow_nan=False, separators=(",", ":")))

        task = asyncio.create_task(sender())
        send(studio.hello())
        try:
            while True:
                text = await ws.receive_text()
                try:
                    msg = json.loads(text)
                except ValueError:
                    send({"type": "error", "message": "a message must be JSON"})
                    continue
                kind = msg.get("type") if isinstance(msg, dict) else None
                (quick if kind in IMMEDIATE else work).submit(run, msg)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            threading.Thread(target=session.close, daemon=True).start()
            work.shutdown(wait=False, cancel_futures=True)
            quick.shutdown(wait=False, cancel_futures=True)
            outbox.put_nowait(None)
            try:
                await task
            except Exception:
                pass

    routes = [Route("/", page), Route("/static/{name}", static), Route("/health", health),
              Route("/favicon.ico", favicon), WebSocketRoute("/ws", ws_endpoint)]
    return Starlette(routes=routes)


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def serve(args) -> int:
    """``sim-client studio``: build the planners, then serve until interrupted."""
    import uvicorn

    from sim_client.run_publisher import default_run_id
    from sim_client.studio.core import in_process_planners, service_planners

    if args.in_process:
        planners = in_process_planners(args.artifacts_root)
        where = "planners loaded here"
    else:
        from shared.protocol import DEFAULT_ENDPOINT
        from shared.zenoh_config import zenoh_settings

        zs = zenoh_settings(args)
        planners = service_planners(zs, args.prefix or ["mstt"], f"studio-{default_run_id()}")
        where = f"the planner service at {', '.join(zs['connect'] or [args.config or DEFAULT_ENDPOINT])}"
    studio = Studio(planners, replay_dir=args.replay_dir, default_world=args.world)
    port = args.port or _free_port(args.host)
    app = build_app(studio, token=args.token)
    shown = f"[{args.host}]" if ":" in args.host else args.host
    url = f"http://{shown}:{port}/" + (f"?token={args.token}" if args.token else "")
    print(f"sim-client studio: {url} ({where})", flush=True)
    config = uvicorn.Config(app, host=args.host, port=port, ws_max_size=WS_MAX_BYTES, log_level="warning",
                            access_log=not args.quiet, ws="websockets-sansio", lifespan="off")
    try:
        uvicorn.Server(config).run()
    finally:
        studio.close()
    return 0
