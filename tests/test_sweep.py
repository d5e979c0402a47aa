"""mstt-sweep (sim_client/sweep.py): the plan follows the methods' recipes and the CLIs' flags, the
statistics, bundles, and a tiny sweep on a local Ray instance that is interrupted and resumed
without redoing what finished."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_client import sweep

ROOT = Path(__file__).resolve().parents[1]


def _args(*extra):
    return sweep.build_parser().parse_args(["tables", "--env", "maze2d", *extra])


def test_the_plan_follows_each_methods_recipe_and_parses_with_the_real_clis(tmp_path):
    from planner_server.methods import get_method
    from planner_server.train_cli import build_parser as train_parser
    from sim_client.cli import build_parser as sim_parser

    args = _args("--seeds", "3,4", "--work", str(tmp_path))
    jobs = sweep.plan_jobs(args)
    names = {j.name for j in jobs}
    by = {j.name: j for j in jobs}
    from sim_client.worlds import get_world

    methods, rows = sweep.table_methods(get_world("maze2d"), args)
    assert set(rows) <= set(methods) and rows
    for j in jobs:
        assert all(u in names for u in j.inputs.values())
        assert [jobs.index(by[u]) < jobs.index(j) for u in j.inputs.values()] == [True] * len(j.inputs)
        argv = [a.replace("{out}", "/o").replace("{in:", "/i/").replace("}", "") for a in j.argv]
        if argv[0] == "mstt-train":
            a = train_parser(j.method).parse_args(argv[1:])
            r = get_method(j.method).recipe
            assert a.seed == j.seed and getattr(a, "target", None) == j.target and a.threads == 1
            assert bool(getattr(a, "target_data", None)) == r.target_data and bool(getattr(a, "demo", None)) == r.demo
            assert bool(getattr(a, "init", None)) == bool(r.init)
            if r.init:
                up = by[j.inputs["init"]]
                assert up.method == r.init and up.seed == j.seed
        else:
            sim_parser().parse_args(argv[1:])
    # per-target methods: one folder per target and seed; every row evaluated on every target and seed
    for s in (3, 4):
        for m in methods:
            per = get_method(m).recipe.per_target
            for t in ("T1", "T2", "T3"):
                assert (f"train-s{s}-{m}-{t}" in names) == per and (f"train-s{s}-{m}" in names) != per
        assert {(j.method, j.target) for j in jobs if j.kind == "eval" and j.seed == s} == \
            {(m, t) for m in rows for t in ("T1", "T2", "T3")}
    with pytest.raises(ValueError, match="unknown method"):
        sweep.plan_jobs(_args("--methods", "nope", "--work", str(tmp_path)))
    with pytest.raises(ValueError, match="no training recipe"):
        sweep.plan_jobs(_args("--methods", "mstt_visual", "--work", str(tmp_path)))
    with pytest.raises(SystemExit):
        _args("--seeds", "1,1")


def test_mean_and_95_percent_interval():
    m, ci = sweep.mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and ci == pytest.approx(4.303 * 1.0 / math.sqrt(3))
    m, ci = sweep.mean_ci([5.0])
    assert m == 5.0 and math.isnan(ci)
    assert sweep.t975(40) == 1.96 and sweep.t975(2) == 12.706


def test_bundles_round_trip_and_refuse_escapes(tmp_path):
    from shared import codec

    src = tmp_path / "src"
    (src / "a" / "b").mkdir(parents=True)
    (src / "a" / "b" / "w.safetensors").write_bytes(b"\x00\x01" * 100)
    (src / "config.json").write_text("{}")
    dest = tmp_path / "dest" / "art"
    sweep.install(sweep.pack(src), dest)
    assert (dest / "a" / "b" / "w.safetensors").read_bytes() == b"\x00\x01" * 100 and (dest / "config.json").is_file()
    f = tmp_path / "x.json"
    f.write_text('{"k": 1}')
    sweep.install(sweep.pack(f), tmp_path / "dest" / "y.json")
    assert json.loads((tmp_path / "dest" / "y.json").read_text()) == {"k": 1}
    evil = codec.encode({"kind": "dir", "files": {"../escape": b"x"}})
    with pytest.raises(ValueError, match="outside"):
        sweep.unpack(evil, tmp_path / "u")
    assert not (tmp_path / "escape").exists()


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_without_redoing_what_finished(tmp_path):
    pytest.importorskip("ray")
    work = tmp_path / "work"
    cmd = [sys.executable, "-m", "sim_client.sweep", "tables", "--env", "maze2d", "--seeds", "0,1", "--work", str(work),
           "--methods", "bc_ta", "--targets", "T1", "--tiny", "--steps", "3000", "--episodes", "2",
           "--expert-episodes", "2", "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    first = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    marker = work / "seed0" / "artifacts" / "maze2d" / "bc"
    deadline = time.monotonic() + 300
    while not (marker / "manifest.json").is_file():
        assert first.poll() is None, first.communicate()[0]
        assert time.monotonic() < deadline, "the sweep trained nothing in time"
        time.sleep(0.2)
    first.send_signal(signal.SIGTERM)                    # stopped like Ctrl-C, with jobs still to run
    out1, _ = first.communicate(timeout=120)
    assert first.returncode == 130 and "resume" in out1, out1
    jobs = sweep.plan_jobs(sweep.build_parser().parse_args(cmd[3:]))
    have = {j.name: j.dest for j in jobs if sweep._done(j)}
    assert "data" in have and "train-s0-bc" in have and len(have) < len(jobs)
    stamp = {n: (p.stat().st_ino, p.stat().st_mtime_ns) for n, p in have.items()}

    second = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stdout + second.stderr
    assert f"({len(have)} jobs kept from {work}, {len(jobs) - len(have)} run, 0 failed, 0 skipped" in second.stdout
    for n, p in have.items():                            # what finished before was not redone
        assert (p.stat().st_ino, p.stat().st_mtime_ns) == stamp[n], n
    table = json.loads((work / "table.json").read_text())
    cell = table["maze2d"]["bc_ta"]["T1"]
    assert cell["seeds"] == [0, 1] and len(cell["Return"]["per_seed"]) == 2
    assert "bc_ta" in (work / "table.txt").read_text() and (work / "logs" / "train-s1-bc_ta-T1.log").is_file()
    assert set(json.loads((work / "jobs.json").read_text())) == {j.name for j in jobs}
