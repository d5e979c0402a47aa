"""Helpers of the fault benchmarks (``soak.py``, ``partition.py``): the processes of a deployment on
this machine, their resident memory, and a TCP link that can be cut and restored.

Every process is separate (``subprocess``), started from the repository root with this interpreter:
a zenoh router (an in-process router in a small ``python -c`` program, optionally linked to other
routers), planner replicas (``planner-server``), a recorder (``sim-client record``).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]
ROUTER = ("import json, sys, time; from shared.zenoh_config import make_config; import zenoh; "
          "a = json.loads(sys.argv[1]); "
          "r = zenoh.open(make_config('router', listen=a['listen'], connect=a['connect'], extra=a['extra'])); "
          "time.sleep(1e9)")
LEASE = {"transport/link/tx/lease": 3000, "transport/link/tx/keep_alive": 4}    # as compose/config/router-*.json5


def env(extra: Optional[dict] = None) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_WAIT_POLICY="PASSIVE", **(extra or {}))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_router(listen: str, connect=(), log=None, lease: Optional[dict] = None) -> subprocess.Popen:
    arg = json.dumps({"listen": [listen], "connect": list(connect), "extra": lease or LEASE})
    return subprocess.Popen([sys.executable, "-c", ROUTER, arg], cwd=ROOT, env=env(), stdout=log or subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)


def start_replica(ep: str, rid: str, prefix: str, *, artifacts: Optional[str], fake: bool = False,
                  env_name: str = "maze2d", log=None, extra_env: Optional[dict] = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "planner_server.cli", "--connect", ep, "--server-id", rid, "--prefix", prefix,
           "--log-level", "WARNING"]
    cmd += ["--planner-factory", f"tests.fakes:fake_{env_name}"] if fake else ["--artifacts", artifacts, "--torch-threads", "1"]
    return subprocess.Popen(cmd, cwd=ROOT, env=env(extra_env), stdout=log or subprocess.DEVNULL, stderr=subprocess.STDOUT)


def start_recorder(ep: str, out: Path, prefix: str, log=None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "sim_client.cli", "record", "--out", str(out), "--connect", ep, "--prefix", prefix,
           "--no-fsync", "--log-level", "WARNING"]
    return subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=log or subprocess.DEVNULL, stderr=subprocess.STDOUT)


def stop(p: Optional[subprocess.Popen], sig=signal.SIGTERM, timeout: float = 20.0) -> Optional[int]:
    if p is None:
        return None
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(10)


def rss_kb(pid: int) -> Optional[int]:
    """Resident set size of a process (``VmRSS`` in /proc), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def wait_replicas(ep: str, prefix: str, env_name: str, ids, timeout: float = 180.0) -> float:
    """Seconds until every replica id in ``ids`` is alive (liveliness tokens on the router)."""
    import zenoh

    from shared.protocol import Keys
    from shared.zenoh_config import make_config

    keys = Keys(prefix)
    t0 = time.monotonic()
    s = zenoh.open(make_config("client", connect=[ep], connect_timeout_s=timeout))
    try:
        while True:
            alive = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in s.liveliness().get(keys.alive(env_name), timeout=1.0)
                     if r.ok is not None}
            if set(ids) <= alive:
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                raise SystemExit(f"replicas {sorted(set(ids) - alive)} did not come up in {timeout:.0f} s")
            time.sleep(0.2)
    finally:
        s.close()


def load_avg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


class CuttableLink:
    """A TCP proxy ``127.0.0.1:port`` -> ``upstream`` that can be cut and restored.

    ``cut("close")`` closes every connection through it and refuses new ones (both ends see the
    link drop at once); ``cut("blackhole")`` keeps the sockets open but forwards nothing and holds
    new connections unanswered (the ends notice only when their lease expires). ``restore()``
    forwards again; connections made during a blackhole are then connected upstream."""

    def __init__(self, upstream_port: int, port: Optional[int] = None):
        self.upstream = ("127.0.0.1", int(upstream_port))
        self.port = port or free_port()
        self.state = "open"
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._held: list[socket.socket] = []
        self._srv = socket.create_server(("127.0.0.1", self.port), reuse_port=False)
        self._srv.settimeout(0.2)
        self._closed = False
        self.events: list[tuple[float, str]] = []
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while not self._closed:
            try:
                c, _ = self._srv.accept()
            except (socket.timeout, OSError):
                continue
            with self._lock:
                state = self.state
            if state == "close":
                c.close()
            elif state == "blackhole":
                with self._lock:
                    self._held.append(c)
            else:
                self._join(c)

    def _join(self, c: socket.socket) -> None:
        try:
            u = socket.create_connection(self.upstream, timeout=5)
        except OSError:
            c.close()
            return
        u.settimeout(None)
        with self._lock:
            self._conns += [c, u]
        for a, b in ((c, u), (u, c)):
            threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                with self._lock:
                    state = self.state
                if state == "open":
                    dst.sendall(data)
                elif state == "close":
                    break
                # blackhole: read and drop
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def cut(self, mode: str = "close") -> None:
        if mode not in ("close", "blackhole"):
            raise ValueError("mode is 'close' or 'blackhole'")
        with self._lock:
            self.state = mode
            conns = list(self._conns) if mode == "close" else []
            if mode == "close":
                self._conns.clear()
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self.events.append((time.time(), f"cut ({mode})"))

    def restore(self) -> None:
        with self._lock:
            self.state = "open"
            held, self._held = self._held, []
        for c in held:
            self._join(c)
        self.events.append((time.time(), "restored"))

    def close(self) -> None:
        self._closed = True
        self.cut("close")
        self._srv.close()
