"""Episodes and collection parts as Ray tasks (sim_client/cluster.py): the same table and dataset as
one process, a SIGKILLed Ray worker's task retried with nothing lost or counted twice, task errors
as one line. One local Ray instance (2 CPUs, loopback) for the module; planners are FakePlanners
served over Zenoh from this process, so the Ray workers import no torch."""
from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from tests.fakes import FakePlanner

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    from sim_client.cluster import connect

    started = connect("local", local_cpus=2)
    yield
    if started:
        ray.shutdown()


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _title(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
    except OSError:
        return ""


def _table(path) -> dict:
    doc = json.loads(Path(path).read_text())
    return {t: {k: v for k, v in r.items() if k != "plan_ms_p50"} for t, r in doc["maze2d"].items()}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds Ray's worker processes in /proc")
def test_eval_on_ray_gives_the_one_process_table_even_when_a_worker_is_killed(ray_local, serve, tmp_path):
    from sim_client import cli

    ep, prefix = serve([FakePlanner("maze2d", delay_s=0.002)])
    base = ["eval", "--env", "maze2d", "--targets", "T1,T2", "--episodes", "5", "--connect", ep, "--prefix", prefix,
            "--wait", "30", "--png-dir", "", "--quiet"]
    assert cli.main(base + ["--json", str(tmp_path / "one.json")]) == 0

    killed, stop = [], threading.Event()

    def killer():           # SIGKILL the first Ray worker seen running a task (``ray::call``), once
        deadline = time.monotonic() + 120
        while not stop.is_set() and time.monotonic() < deadline:
            busy = [p for p in _descendants(os.getpid()) if _title(p) == "ray::call"]
            if busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
                return
            time.sleep(0.02)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    t0 = time.monotonic()
    try:
        assert cli.main(base + ["--json", str(tmp_path / "ray.json"), "--ray"]) == 0
    finally:
        stop.set()
        t.join(5)
    assert killed, "no Ray worker was seen running an episode"
    assert not Path(f"/proc/{killed[0]}").exists() or _title(killed[0]) != "ray::call"
    assert time.monotonic() - t0 < 180
    one, on_ray = _table(tmp_path / "one.json"), _table(tmp_path / "ray.json")
    assert on_ray == one and all(r["episodes"] == 5 for r in on_ray.values())      # none lost, none twice
    meta = json.loads((tmp_path / "ray.json").read_text())["meta"]
    assert meta["ray"] == "local" and meta["run"]


def test_collect_parts_on_ray_make_the_local_dataset(ray_local, tmp_path):
    from sim_client.data import collect_to_minari

    local = collect_to_minari("maze2d", tmp_path / "pool", steps=2000, seed=3, progress=False, workers=2)
    on_ray = collect_to_minari("maze2d", tmp_path / "ray", steps=2000, seed=3, progress=False, workers=2, ray="local")
    assert on_ray["content_sha256"] == local["content_sha256"] and on_ray["worker_steps"] == [1000, 1000]
    with pytest.raises(ValueError, match="--workers 2 or more"):
        collect_to_minari("maze2d", tmp_path / "x", steps=100, seed=3, progress=False, workers=1, ray="local")


def test_a_task_that_raises_ends_the_map_with_one_line(ray_local):
    from sim_client.cluster import RayExecutor, TaskError

    ex = RayExecutor("local")
    with pytest.raises(TaskError) as e:
        ex.map("sim_client.parallel:collect_task", [b"\x01\x02"])
    assert "CodecError" in str(e.value) and "\n" not in str(e.value)
    ex.close()
    assert ray.is_initialized()                 # the module's instance is not this executor's to stop
