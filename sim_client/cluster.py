"""Ray for the work around the planner: episodes, collection chunks and sweep jobs as Ray tasks.

    ex = RayExecutor(address="auto", cpus=1)           # or None: a local Ray instance
    outs = ex.map("sim_client.parallel:episode_task", [payload, ...], progress=bar.update)
    ex.close()

Ray is the ``mstt[cluster]`` extra and imported only here, on demand. What travels between the
driver and the tasks is msgpack bytes (``shared.codec``), as between the local pool's processes:
a task is ``module:function`` applied to one payload, the same functions the local pool calls
(``sim_client.parallel``), so the pool and Ray run one code path. Outputs come back in input order
whatever order the tasks finish in.

A task whose worker process dies (killed, out of memory, its node gone) is retried by Ray on
another worker, ``retries`` times (every task here is a pure function of its payload, so a retry
gives the same output and nothing is counted twice); an exception raised inside a task is not
retried and ends the map with a one-line ``TaskError``.

``address``: ``None`` / ``"local"`` starts a Ray instance in this process (loopback only, no
dashboard, ``num_cpus`` = ``local_cpus``); ``"auto"`` joins the cluster this machine belongs to
(``ray start`` ran here, or ``RAY_ADDRESS``); ``"HOST:PORT"`` joins that head node's GCS. The
console stays quiet: no usage-stats prompt, Ray's own logging at ERROR, workers' output not
forwarded to the driver.
"""
from __future__ import annotations

import importlib
import logging
import os
from typing import Callable, Optional, Sequence

DEFAULT_RETRIES = 3
LOCAL_OBJECT_STORE = 512 << 20      # bytes of shared memory for a local instance's object store


class TaskError(RuntimeError):
    """A task raised (not a dead worker, which is retried): its function, and the cause in one line."""


def quiet_ray_env() -> None:
    """Environment for Ray started from here: no usage-stats prompt or upload, and workers at this
    process's own priority (Ray lowers its workers' by 15 by default, ``RAY_worker_niceness``,
    which on a busy host starves exactly the work it was given)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("RAY_worker_niceness", "0")


def import_ray():
    """``ray``, or a clear one-line error naming the extra that installs it."""
    quiet_ray_env()
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install 'mstt[cluster]'") from None
    return ray


def connect(address: Optional[str] = None, local_cpus: Optional[int] = None) -> bool:
    """Connect this process to Ray (see the module docstring for ``address``). Returns True when
    this call started or joined it (so the caller disconnects), False when it was already up."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    kw = dict(log_to_driver=False, logging_level=logging.ERROR, configure_logging=True)
    if address in (None, "", "local"):
        ray.init(num_cpus=local_cpus, include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE,
                 _node_ip_address="127.0.0.1", **kw)
    else:
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise ValueError(f"cannot reach a Ray cluster at {address!r}: {e}") from None
    return True


def call(fn: str, payload: bytes) -> bytes:
    """Apply ``module:function`` to one payload (the body of every task, local or on Ray). An
    exception becomes a ``TaskError`` carrying its type and message (always picklable, one line)."""
    module, _, name = fn.partition(":")
    try:
        return getattr(importlib.import_module(module), name)(payload)
    except Exception as e:
        raise TaskError(f"{fn} failed: {type(e).__name__}: {e}") from None


def cluster_cpus() -> float:
    """CPUs of the connected Ray cluster (all nodes)."""
    import ray

    return float(ray.cluster_resources().get("CPU", 0.0))


class RayExecutor:
    """Tasks on Ray; ``map`` keeps input order (see the module docstring)."""

    def __init__(self, address: Optional[str] = None, *, cpus: float = 1.0, gpus: float = 0.0,
                 retries: int = DEFAULT_RETRIES, local_cpus: Optional[int] = None):
        self._owned = connect(address, local_cpus=local_cpus)
        ray = import_ray()
        self._remote = ray.remote(call)
        self.cpus, self.gpus, self.retries = float(cpus), float(gpus), int(retries)
        self.workers = max(1, int(cluster_cpus() // max(self.cpus, 1e-9)))

    def submit(self, fn: str, payload, *, cpus: Optional[float] = None, gpus: Optional[float] = None,
               name: Optional[str] = None):
        """One task (``payload``: bytes or an ObjectRef of bytes); returns its ObjectRef."""
        opts = dict(num_cpus=self.cpus if cpus is None else float(cpus),
                    num_gpus=self.gpus if gpus is None else float(gpus),
                    max_retries=self.retries, retry_exceptions=False)
        if name:
            opts["name"] = name
        return self._remote.options(**opts).remote(fn, payload)

    def map(self, fn: str, payloads: Sequence[bytes], progress: Optional[Callable[[int], None]] = None) -> list[bytes]:
        ray = import_ray()
        refs = [self.submit(fn, p) for p in payloads]
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for r in done:
                    get(r, fn)              # raise a task's error as soon as it is known
                if progress is not None:
                    progress(len(done))
            return [get(r, fn) for r in refs]
        except BaseException:
            for r in pending:
                ray.cancel(r, force=True)
            raise

    def close(self) -> None:
        if self._owned:
            import ray

            ray.shutdown()
            self._owned = False

    def __enter__(self) -> "RayExecutor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def get(ref, fn: str = "task"):
    """``ray.get`` with a task's exception as one line (``TaskError``)."""
    import ray
    from ray.exceptions import RayError, RayTaskError, WorkerCrashedError

    try:
        return ray.get(ref)
    except RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, TaskError):
            raise TaskError(f"{cause} (on a Ray worker)") from None
        raise TaskError(f"{fn} failed on a Ray worker: {type(cause or e).__name__}: {cause or e}") from None
    except WorkerCrashedError as e:
        raise TaskError(f"{fn}: its worker died more often than the {DEFAULT_RETRIES} retries allow ({e})") from None
    except RayError as e:
        raise TaskError(f"{fn} failed on Ray: {type(e).__name__}: {str(e).splitlines()[0]}") from None


def add_ray_arguments(p, what: str = "episodes") -> None:
    """``--ray [ADDRESS]``, ``--ray-cpus``, ``--ray-gpus`` for a CLI that maps work over Ray."""
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help=f"run the {what} as Ray tasks: no ADDRESS = a Ray instance started here, 'auto' = "
                        "the cluster this machine joined ('ray start'), HOST:PORT = that head node "
                        "(needs mstt[cluster])")
    p.add_argument("--ray-cpus", type=float, default=1.0, help="with --ray: CPUs each task asks for (default 1)")
    p.add_argument("--ray-gpus", type=float, default=0.0,
                   help="with --ray: GPUs each task asks for (default 0; fractions share a GPU)")
