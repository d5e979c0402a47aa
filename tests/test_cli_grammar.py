"""One CLI grammar: the same Zenoh flags in every Zenoh process, help text with defaults on every
flag, ``--log-level`` with choices, ``--threads``, ``--print-config``, and ``--set plan.FIELD=VALUE``
on the server and (per request, or a one-line error) on an evaluation over Zenoh."""
from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shared.cliargs import HelpFormatter
from shared.zenoh_config import add_zenoh_arguments

ROOT = Path(__file__).resolve().parents[1]
ZENOH_FLAGS = {"--config", "--connect", "--listen", "--mode", "--scouting", "--wait", "--prefix"}


def _server_parser():
    from planner_server.cli import build_parser

    return build_parser()


def _sim_parsers() -> dict:
    from sim_client.cli import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _external_parser():
    spec = importlib.util.spec_from_file_location("external_client", ROOT / "examples" / "external_client.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    p = argparse.ArgumentParser()
    mod.zenoh_arguments(p)
    return p


def _zenoh_group(parser) -> dict:
    g = next(g for g in parser._action_groups if g.title == "zenoh")
    return {s: a for a in g._group_actions for s in a.option_strings}


def _reference() -> dict:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return _zenoh_group(p)


@pytest.mark.parametrize("program", ["planner-server", "sim-client eval", "sim-client record", "sim-client studio",
                                     "external_client"])
def test_every_zenoh_process_takes_the_same_zenoh_flags(program):
    parser = {"planner-server": _server_parser, "external_client": _external_parser,
              "sim-client eval": lambda: _sim_parsers()["eval"],
              "sim-client record": lambda: _sim_parsers()["record"],
              "sim-client studio": lambda: _sim_parsers()["studio"]}[program]()
    got, ref = _zenoh_group(parser), _reference()
    assert ZENOH_FLAGS <= set(got)
    flags = ZENOH_FLAGS
    if program == "sim-client studio":  # its --prefix repeats (several services side by side for Compare)
        assert isinstance(got["--prefix"], argparse._AppendAction) and got["--prefix"].dest == "prefix"
        flags = ZENOH_FLAGS - {"--prefix"}
    for flag in flags:                  # same kind of flag: repeatable lists, choices, types
        a, b = got[flag], ref[flag]
        assert type(a) is type(b) and a.dest == b.dest and a.choices == b.choices and a.type == b.type, flag


def test_connect_and_listen_repeat_and_the_server_keeps_router():
    args = _sim_parsers()["eval"].parse_args(["--env", "maze2d", "--connect", "tcp/a:1", "--connect", "tcp/b:2"])
    assert args.connect == ["tcp/a:1", "tcp/b:2"] and args.wait == 10.0
    s = _server_parser().parse_args(["--router", "--listen", "tcp/127.0.0.1:7000", "--listen", "tcp/127.0.0.1:7001"])
    assert s.router and s.listen == ["tcp/127.0.0.1:7000", "tcp/127.0.0.1:7001"]


def _all_parsers():
    yield "planner-server", _server_parser()
    for name, p in _sim_parsers().items():
        yield f"sim-client {name}", p


@pytest.mark.parametrize("name,parser", list(_all_parsers()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_flag_has_help_that_shows_its_default(name, parser):
    assert parser.formatter_class is HelpFormatter, name
    for a in parser._actions:
        if not a.option_strings or a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
            continue
        assert a.help, f"{name} {a.option_strings[0]} has no help text"
        text = HelpFormatter(name)._get_help_string(a) % {"default": a.default}
        if a.default not in (None, False, [], argparse.SUPPRESS) and not a.required:
            assert "default" in text, f"{name} {a.option_strings[0]}: the help does not show the default"


@pytest.mark.parametrize("argv", [["planner-server", "--log-level", "BOGUS"],
                                  ["sim-client", "record", "--out", "x", "--log-level", "BOGUS"]])
def test_log_level_is_checked(argv, capsys):
    from planner_server.cli import build_parser as server
    from sim_client.cli import build_parser as sim

    parser = server() if argv[0] == "planner-server" else sim()
    with pytest.raises(SystemExit) as e:
        parser.parse_args(argv[1:])
    assert e.value.code == 2 and "invalid choice: 'BOGUS'" in capsys.readouterr().err
    ok = parser.parse_args([x if x != "BOGUS" else "warning" for x in argv[1:]])
    assert ok.log_level == "WARNING"


def test_threads_is_the_one_name_and_torch_threads_stays_a_hidden_alias():
    p = _server_parser()
    assert p.parse_args([]).threads == 1
    assert p.parse_args(["--threads", "3"]).threads == 3 and p.parse_args(["--torch-threads", "2"]).threads == 2
    assert "--torch-threads" not in p.format_help()


def _run(*argv, timeout=60):
    return subprocess.run([sys.executable, "-c", "import sys; from " + argv[0] + " import main; sys.exit(main(sys.argv[1:]))",
                           *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_server_print_config_resolves_the_rules():
    r = _run("planner_server.cli", "--print-config", "--set", "plan.n_candidates=64", "--threads", "2")
    assert r.returncode == 0, r.stderr
    cfg = json.loads(r.stdout)
    assert cfg["plan_overrides"] == {"n_candidates": 64} and cfg["threads"] == 2
    assert cfg["zenoh"]["resolved"]["mode"] == "router" and cfg["zenoh"]["resolved"]["listen"] == ["tcp/127.0.0.1:7447"]
    assert {Path(a).name for a in cfg["artifacts"]} >= {"maze2d", "fetch"}       # the embedded ones
    r = _run("planner_server.cli", "--print-config", "--connect", "tcp/router:7447")
    assert json.loads(r.stdout)["zenoh"]["resolved"] == {"mode": "client", "connect": ["tcp/router:7447"],
                                                          "listen": [], "multicast_scouting": False}
    r = _run("planner_server.cli", "--print-config", "--set", "critic.steps=3")
    assert r.returncode != 0 and "mstt-train --set critic.steps" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_eval_print_config_with_a_compose_config_file():
    r = _run("sim_client.cli", "eval", "--env", "maze2d", "--print-config", "--config",
             "compose/config/client-tls.json5", "--set", "plan.n_candidates=12")
    assert r.returncode == 0, r.stderr
    cfg = json.loads(r.stdout)
    assert cfg["transport"] == "zenoh" and cfg["per_request"] == {"n_candidates": 12}
    assert cfg["zenoh"]["config"] == "compose/config/client-tls.json5"
    assert cfg["zenoh"]["resolved"]["connect"] == ["tls/router:7447"] and cfg["targets"] == ["T1", "T2", "T3"]
    r = _run("sim_client.cli", "eval", "--env", "maze2d", "--print-config", "--in-process", "--set", "plan.max_rounds=2")
    cfg = json.loads(r.stdout)
    assert cfg["transport"] == "in-process" and cfg["plan_overrides"] == {"max_rounds": 2}
    assert Path(cfg["artifacts"]).name == "maze2d"


def test_eval_set_of_a_server_setting_over_zenoh_is_a_one_line_error():
    r = _run("sim_client.cli", "eval", "--env", "maze2d", "--episodes", "1", "--set", "plan.max_rounds=2",
             "--connect", "tcp/127.0.0.1:9", "--wait", "0.5")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "planner-server --set plan.max_rounds=2" in lines[0], r.stderr


def test_server_set_reaches_every_artifact_folder_it_loads():
    from planner_server.cli import build_parser, load_planners

    emb = ROOT / "planner_server" / "embedded"
    args = build_parser().parse_args(["--artifacts", str(emb / "maze2d"), "--artifacts", str(emb / "fetch"),
                                      "--set", "plan.n_candidates=7"])
    loaded = load_planners(args)
    assert [p.info().to_dict()["n_candidates"] for p, _ in loaded] == [7, 7]
    args = build_parser().parse_args(["--artifacts", str(emb / "maze2d"), "--set", "plan.no_such_field=1"])
    with pytest.raises(SystemExit) as e:
        load_planners(args)
    assert "plan.no_such_field=1" in str(e.value) and "maze2d" in str(e.value)


class CountingPlanner:
    """A FakePlanner that remembers the n_candidates of every row it planned."""

    def __new__(cls, env="maze2d"):
        from tests.fakes import FakePlanner

        p = FakePlanner(env)
        p.seen = []
        orig = p.plan_batch

        def plan_batch(states, contexts, seeds=None, n_candidates=None, **kw):
            p.seen.append(n_candidates)
            return orig(states, contexts, seeds=seeds, n_candidates=n_candidates, **kw)

        p.plan_batch = plan_batch
        return p


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make certificates")
def test_eval_over_tls_with_the_compose_client_config_and_set_per_request(tmp_path):
    """``sim-client eval --config compose/config/client-tls.json5`` (its CA path pointed at this
    test's certificates) reaches a TLS router; ``--set plan.n_candidates`` travels per request."""
    import zenoh

    from planner_server.service import PlannerService
    from shared.zenoh_config import free_port, make_config

    compose = ROOT / "compose"
    subprocess.run(["bash", str(compose / "make_certs.sh"), str(tmp_path)], check=True, capture_output=True, timeout=60)
    ep = f"tls/127.0.0.1:{free_port()}"
    tls = {"transport/link/tls/listen_certificate": str(tmp_path / "router.pem"),
           "transport/link/tls/listen_private_key": str(tmp_path / "router-key.pem"),
           "transport/link/tls/root_ca_certificate": str(tmp_path / "ca.pem")}
    conf = tmp_path / "client-tls.json5"
    conf.write_text((compose / "config" / "client-tls.json5").read_text().replace("/etc/mstt/certs", str(tmp_path)))
    router = zenoh.open(make_config("router", listen=[ep], config_file=compose / "config" / "router-tls.json5",
                                    extra=tls))
    planner = CountingPlanner()
    srv = zenoh.open(make_config(None, connect=[ep], config_file=conf, connect_timeout_s=5))
    svc = PlannerService(srv, [planner], prefix="tlseval").start()
    try:
        r = _run("sim_client.cli", "eval", "--env", "maze2d", "--targets", "T1", "--episodes", "1", "--config",
                 str(conf), "--connect", ep, "--prefix", "tlseval", "--set", "plan.n_candidates=7", "--png-dir", "",
                 "--quiet", "--json", str(tmp_path / "out.json"), timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        assert planner.seen and set(planner.seen) == {7}
        res = json.loads((tmp_path / "out.json").read_text())
        assert res["meta"]["transport"] == "zenoh" and res["maze2d"]["T1"]["episodes"] == 1
    finally:
        svc.close()
        srv.close()
        router.close()
