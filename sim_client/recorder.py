"""``sim-client record``: subscribe to what sim clients publish and write it to disk, losing none.

On-disk format (documented in ``docs/protocol.md`` too; no pickle, no npz)::

    OUT/
      index.jsonl                       one JSON line per file written (append-only):
                                        {"env", "run", "kind", "name", "episode", "demo_id", "sha256",
                                         "file", "bytes", "file_sha256", "n_steps", "seq", "time"}
      summary.json                      counts per env/run, rewritten on every catch-up and at exit;
                                        a run's "published"/"missing" refer to the last manifest the
                                        recorder got from it (a run that has ended is not asked again)
      <env>/<run>/demo/<demo_id>.mpk    one demo of the run (a run has one per target it evaluated)
      <env>/<run>/traj/<episode>.mpk    one trajectory message
      <name>.conflict-<sha12>.mpk       beside them: a different message published under the same name
      .lock                             held (flock) while a recorder writes here

Each ``.mpk`` file is exactly the msgpack message that was published (``shared.codec`` format):
``{"schema", "kind", "env", "run", "episode", "demo_id", "seq", "arrays": {name: array}, "meta", "sha256"}``
where ``sha256 = shared.protocol.traj_digest(arrays, meta)``. Read one with ``load_message(path)``.
Files are written to a temporary name, fsynced and renamed, so a crash leaves no half file.

Losing none: messages arrive on the subscriber (reliable, congestion control BLOCK on the
publisher side). Every ``resync_s`` seconds (and at start) the recorder asks each live run for its
manifest (``<prefix>/sim/<env>/<run>/manifest``: episode -> sha256) and fetches anything it lacks
from the run's history queryable — that covers messages published while the recorder was down or
restarting. A message is identified by (env, run, kind, name), name being the episode of a
trajectory or the id of a demo. One already on disk with the same checksum is a duplicate and is
not rewritten (restarts are idempotent); one with a different checksum is kept beside it as a
conflict, once: a conflict already on disk (or seen) is a duplicate too, and catch-up does not fetch
it again. So each distinct message is written, and counted, once. Publishers ask
``<prefix>/recorder/<id>/written`` before closing (``RunPublisher.flush``).

Wiring into ``sim_client/cli.py``: ``add_parser(subparsers)`` adds the ``record`` sub-command whose
``func`` is ``run(args)``.
"""
from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import logging
import os
import queue
import signal
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Optional

import zenoh

from shared import codec
from shared.codec import Limits as CodecLimits
from shared.zenoh_config import close_at_exit
from shared.protocol import (
    DEFAULT_PREFIX,
    Keys,
    ProtocolError,
    check_chunk,
    check_sim_message,
    message_name,
    sanitize_chunk,
)

log = logging.getLogger("mstt.recorder")

MESSAGE_LIMITS = CodecLimits(max_bytes=256 << 20, max_elements=64 << 20, max_container_len=1 << 20)
_STOP = object()


def load_message(path) -> dict:
    """Read one recorded ``.mpk`` file (verifies its checksum)."""
    data = Path(path).read_bytes()
    return check_sim_message(codec.decode(data, limits=MESSAGE_LIMITS))


def read_index(out) -> list[dict]:
    """The lines of ``OUT/index.jsonl`` (skipping a torn last line)."""
    p = Path(out) / "index.jsonl"
    rows = []
    if p.is_file():
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _n_steps(msg: dict) -> int:
    arrs = msg.get("arrays") or {}
    for name in ("observations", "actions", "demo"):
        a = arrs.get(name)
        if a is not None and getattr(a, "ndim", 0) >= 1:
            return int(a.shape[0])
    for a in arrs.values():
        if getattr(a, "ndim", 0) >= 1:
            return int(a.shape[0])
    return 0


class Recorder:
    def __init__(self, session: zenoh.Session, out_dir, *, prefix: str = DEFAULT_PREFIX, env: str = "*",
                 recorder_id: Optional[str] = None, resync_s: float = 2.0, fsync: bool = True):
        self.session = session
        self.out = Path(out_dir)
        self.keys = Keys(prefix)
        self.env = env if env == "*" else check_chunk(env, "env")
        self.recorder_id = sanitize_chunk(recorder_id or f"rec-{uuid.uuid4().hex[:8]}")
        self.resync_s = float(resync_s)
        self.fsync = fsync
        self._q: "queue.Queue" = queue.Queue()
        self._have: dict[tuple, str] = {}          # (env, run, kind, name) -> sha256 of the file kept
        self._conflicts: set = set()               # (env, run, kind, name, sha256) kept as conflicts
        self._published: dict[tuple, dict] = {}    # (env, run) -> last manifest seen
        self._lock = threading.Lock()
        self.counts = {"received": 0, "written": 0, "duplicates": 0, "conflicts": 0, "rejected": 0,
                       "fetched": 0, "recovered_on_start": 0}
        self._stop = threading.Event()
        self._decls: list = []
        self._threads: list[threading.Thread] = []
        self._lock_fd: Optional[int] = None
        self._started = False

    # ------------------------------------------------------------------ disk
    def _path(self, env: str, run: str, kind: str, name: str) -> Path:
        return self.out / env / run / kind / f"{name}.mpk"

    def _scan(self) -> None:
        """Rebuild what is on disk: the index first, then any file the index misses."""
        indexed = {}
        for row in read_index(self.out):
            f = self.out / row.get("file", "")
            if f.is_file() and f.stat().st_size == row.get("bytes"):
                indexed[row["file"]] = row
        for tmp in self.out.glob("*/*/**/.*.tmp"):
            tmp.unlink(missing_ok=True)
        for f in sorted(self.out.glob("*/*/demo/*.mpk")) + sorted(self.out.glob("*/*/traj/*.mpk")):
            rel = str(f.relative_to(self.out))
            row = indexed.get(rel)
            if row is not None and "name" not in row:      # an index line of an older schema
                row = None
            if row is None:
                try:
                    msg = load_message(f)
                except Exception as e:
                    log.warning("ignoring unreadable %s: %s", f, e)
                    continue
                data = f.read_bytes()
                row = self._index_row(msg, rel, data)
                self._append_index(row)
                self.counts["recovered_on_start"] += 1
            ident = (row["env"], row["run"], row["kind"], row["name"])
            if ".conflict-" in f.name:
                self._conflicts.add(ident + (row["sha256"],))
            else:
                self._have[ident] = row["sha256"]

    def _index_row(self, msg: dict, rel: str, data: bytes) -> dict:
        return {"env": msg["env"], "run": msg["run"], "episode": msg["episode"], "kind": msg["kind"],
                "name": message_name(msg), "demo_id": msg["demo_id"],
                "sha256": msg["sha256"], "file": rel, "bytes": len(data),
                "file_sha256": hashlib.sha256(data).hexdigest(), "n_steps": _n_steps(msg),
                "seq": int(msg.get("seq", 0)), "time": time.time()}

    def _append_index(self, row: dict) -> None:
        with open(self.out / "index.jsonl", "a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")
            f.flush()
            if self.fsync:
                os.fsync(f.fileno())

    def _write_atomic(self, path: Path, data: bytes) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{path.name}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if self.fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)

    def _store(self, data: bytes, key: Optional[str], source: str) -> None:
        try:
            msg = check_sim_message(codec.decode(data, limits=MESSAGE_LIMITS))
            if key is not None:
                parsed = self.keys.parse_sim_key(key)
                if parsed is None or parsed[0] != msg["kind"] or parsed[1] != msg["env"] or parsed[2] != msg["run"] \
                        or parsed[3] != message_name(msg):
                    raise ProtocolError("bad_value", f"{msg['kind']} message for {msg['env']}/{msg['run']}/"
                                                     f"{message_name(msg)} arrived on key {key}")
        except Exception as e:
            self.counts["rejected"] += 1
            log.warning("rejected a message on %s: %s", key, e)
            return
        ident = (msg["env"], msg["run"], msg["kind"], message_name(msg))
        with self._lock:
            old = self._have.get(ident)
            seen = old == msg["sha256"] or ident + (msg["sha256"],) in self._conflicts
        if seen:
            self.counts["duplicates"] += 1
            return
        path = self._path(*ident)
        if old is not None:
            self.counts["conflicts"] += 1
            path = path.with_name(f"{path.stem}.conflict-{msg['sha256'][:12]}.mpk")
            log.warning("conflicting content for %s (kept as %s)", "/".join(ident), path.name)
        self._write_atomic(path, data)
        self._append_index(self._index_row(msg, str(path.relative_to(self.out)), data))
        with self._lock:
            if old is None:
                self._have[ident] = msg["sha256"]
            else:
                self._conflicts.add(ident + (msg["sha256"],))
        self.counts["written"] += 1
        if source == "fetch":
            self.counts["fetched"] += 1

    def write_summary(self) -> dict:
        with self._lock:
            have = dict(self._have)
            conflicts = set(self._conflicts)
            published = {k: dict(v) for k, v in self._published.items()}

        def new_run():
            return {"trajectories": 0, "demos": 0, "conflicts": 0}

        runs: dict[str, dict] = {}
        for (env, run, kind, _name) in have:
            r = runs.setdefault(f"{env}/{run}", new_run())
            r["demos" if kind == "demo" else "trajectories"] += 1
        for (env, run, *_rest) in conflicts:
            runs.setdefault(f"{env}/{run}", new_run())["conflicts"] += 1
        for (env, run), man in published.items():
            r = runs.setdefault(f"{env}/{run}", new_run())
            missing = [ep for ep, sha in (man.get("episodes") or {}).items()
                       if have.get((env, run, "traj", ep)) != sha]
            missing += [f"demo/{d}" for d, sha in (man.get("demos") or {}).items()
                        if have.get((env, run, "demo", d)) != sha]
            r["published"] = int(man.get("count", 0))
            r["missing"] = sorted(missing)
        summary = {"recorder_id": self.recorder_id, "counts": dict(self.counts), "runs": runs,
                   "total_trajectories": sum(r["trajectories"] for r in runs.values())}
        tmp = self.out / ".summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=1, sort_keys=True))
        os.replace(tmp, self.out / "summary.json")
        return summary

    # ------------------------------------------------------------------ zenoh
    def _on_sample(self, sample) -> None:       # callback: enqueue only
        self._q.put(("sample", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_written(self, query) -> None:       # callback: enqueue only
        self._q.put(("written", None, query))

    def _writer(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP:
                self._q.task_done()
                return
            kind, key, x = item
            try:
                if kind == "written":
                    self._answer_written(x)
                else:
                    self.counts["received"] += kind == "sample"
                    self._store(x, key, kind)
            except Exception as e:
                log.error("recorder failed on %s: %r", key, e)
            finally:
                self._q.task_done()

    def _answer_written(self, query) -> None:
        with query:
            try:
                req = codec.decode(query.payload.to_bytes()) if query.payload is not None else {}
                env, run = str(req.get("env", "")), str(req.get("run", ""))
            except Exception:
                env = run = ""
            with self._lock:
                mine = [(k, n, sha) for (e, r, k, n), sha in self._have.items() if e == env and r == run]
            eps = {n: sha for k, n, sha in mine if k == "traj"}
            demos = {n: sha for k, n, sha in mine if k == "demo"}
            query.reply(str(query.key_expr), codec.encode({"recorder_id": self.recorder_id, "env": env, "run": run,
                                                           "episodes": eps, "demos": demos, "count": len(eps)}))

    def resync(self, timeout: float = 3.0) -> int:
        """Ask live runs what they published and fetch what is missing; returns how many were fetched."""
        fetched = 0
        manifests = []
        try:
            for r in self.session.get(self.keys.sim_manifest(self.env, "*"),
                                      consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
                if r.ok is not None:
                    try:
                        manifests.append(codec.decode(r.ok.payload.to_bytes()))
                    except Exception:
                        pass
        except Exception as e:
            log.debug("manifest query failed: %r", e)
        for man in manifests:
            try:
                env, run = check_chunk(man["env"], "env"), check_chunk(man["run"], "run")
            except Exception:
                continue
            with self._lock:
                self._published[(env, run)] = man
                have = dict(self._have)
                conflicts = set(self._conflicts)
            want = [("traj", ep, sha) for ep, sha in (man.get("episodes") or {}).items()]
            want += [("demo", d, sha) for d, sha in (man.get("demos") or {}).items()]
            for kind, name, sha in want:
                ident = (env, run, kind, name)
                if have.get(ident) == sha or ident + (sha,) in conflicts:
                    continue
                try:
                    key = self.keys.sim_demo(env, run, name) if kind == "demo" else self.keys.sim_traj(env, run, name)
                except ValueError:
                    continue
                try:
                    for r in self.session.get(key, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
                        if r.ok is not None:
                            self._q.put(("fetch", str(r.ok.key_expr), r.ok.payload.to_bytes()))
                            fetched += 1
                except Exception as e:
                    log.debug("fetch of %s failed: %r", key, e)
        return fetched

    def _resync_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.resync()
                self.write_summary()
            except Exception as e:
                log.warning("resync failed: %r", e)
            self._stop.wait(self.resync_s)

    def start(self) -> "Recorder":
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise RuntimeError(f"another recorder is writing to {self.out}") from None
        self._scan()
        t = threading.Thread(target=self._writer, name="mstt-recorder-writer", daemon=True)
        t.start()
        self._threads.append(t)
        self._decls.append(self.session.declare_subscriber(self.keys.sim_traj(self.env, "*", "*"), self._on_sample))
        self._decls.append(self.session.declare_subscriber(self.keys.sim_demo(self.env, "*", "*"), self._on_sample))
        self._decls.append(self.session.declare_queryable(self.keys.recorder_written(self.recorder_id), self._on_written))
        self._decls.append(self.session.liveliness().declare_token(self.keys.recorder_alive(self.recorder_id)))
        t = threading.Thread(target=self._resync_loop, name="mstt-recorder-resync", daemon=True)
        t.start()
        self._threads.append(t)
        self._started = True
        close_at_exit(self)
        return self

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until everything received so far is on disk (for tests and clean exits)."""
        deadline = time.monotonic() + timeout
        while self._q.unfinished_tasks:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def have(self) -> dict:
        with self._lock:
            return dict(self._have)

    def close(self, timeout: float = 5.0) -> dict:
        if not self._started:
            return {}
        self._started = False
        self._stop.set()
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except Exception:
                pass
        self._decls.clear()
        self._q.put(_STOP)
        for t in self._threads:
            t.join(timeout)
        # queries still queued after the writer stopped must be finalized
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP and item[0] == "written":
                try:
                    item[2].drop()
                except Exception:
                    pass
        summary = self.write_summary()
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None
        return summary

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------- CLI


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``record`` to a ``sim-client`` sub-parser set; ``func`` is ``run``."""
    from shared.cliargs import HelpFormatter, add_log_level
    from shared.zenoh_config import add_zenoh_arguments

    p = subparsers.add_parser("record", help="record published demos and trajectories to disk (msgpack + index)",
                              description="Subscribe to <prefix>/sim/<env>/*/traj/* and demos and write them "
                                          "to OUT (format: see sim_client/recorder.py and docs/protocol.md).",
                              formatter_class=HelpFormatter)
    p.add_argument("--out", required=True, help="output folder (created; reused idempotently on restart)")
    p.add_argument("--env", default="*", help="only this env (default: all)")
    p.add_argument("--recorder-id", default=None, help="liveliness id (default: random)")
    p.add_argument("--resync-s", type=float, default=2.0, help="catch-up period in seconds")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (default: run until SIGINT/SIGTERM)")
    p.add_argument("--no-fsync", action="store_true", help="do not fsync each file (faster, less durable)")
    add_log_level(p)
    add_zenoh_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from shared.zenoh_config import config_from_args, config_summary, open_session

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper()),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if logging.getLogger().level > logging.DEBUG:
        logging.getLogger("zenoh").setLevel(logging.WARNING)
    cfg = config_from_args(args, default_mode="client")
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        session = open_session(lambda: config_from_args(args, default_mode="client"), wait_s=args.wait,
                               what="sim-client record", logger=log, stop=stop)
    except Exception as e:
        print(f"sim-client record: cannot open a zenoh session ({config_summary(cfg)}): {e}")
        for s, h in old.items():
            signal.signal(s, h)
        return 1
    if session is None:            # stopped while waiting for the router
        for s, h in old.items():
            signal.signal(s, h)
        return 0
    try:
        rec = Recorder(session, args.out, prefix=args.prefix, env=args.env, recorder_id=args.recorder_id,
                       resync_s=args.resync_s, fsync=not args.no_fsync).start()
        log.info("recorder %s writing %s to %s (%s); %d already on disk", rec.recorder_id,
                 rec.keys.sim_traj(rec.env, "*", "*"), rec.out, config_summary(cfg), len(rec.have()))
        deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
        while not stop.wait(0.2):
            if deadline is not None and time.monotonic() >= deadline:
                break
        rec.resync()
        rec.wait_idle(5.0)
        summary = rec.close()
        log.info("recorder stopped: %s", json.dumps(summary["counts"], sort_keys=True))
        print(json.dumps({"out": str(rec.out), "total_trajectories": summary["total_trajectories"],
                          "counts": summary["counts"]}, sort_keys=True), flush=True)
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def main(argv=None) -> int:
    """``python -m sim_client.recorder [record] --out DIR``: the same as ``sim-client record`` (for images without the CLI scripts)."""
    p = argparse.ArgumentParser(prog="sim-client")
    sub = p.add_subparsers(dest="cmd", required=True)
    add_parser(sub)
    argv = list(argv) if argv is not None else None
    import sys

    if argv is None:
        argv = sys.argv[1:]
    if not argv or argv[0] != "record":
        argv = ["record"] + argv
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
