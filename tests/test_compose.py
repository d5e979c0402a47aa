"""compose/: the compose file's commands exist in our CLIs, the zenoh configs load and do what they
say (plain, TLS, access control), and the local launcher runs the same topology as processes."""
from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from planner_server.service import PlannerService
from shared import codec
from shared.protocol import Keys
from shared.zenoh_config import free_port, make_config
from tests.fakes import FakePlanner, demo_for

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "compose"
CONFIG = COMPOSE / "config"
NONE = zenoh.ConsolidationMode.NONE


def _launcher():
    spec = importlib.util.spec_from_file_location("mstt_launch_local", COMPOSE / "launch_local.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


LAUNCH = _launcher()


@pytest.fixture(scope="module")
def services():
    return LAUNCH.load_compose(COMPOSE / "docker-compose.yml")["services"]


def test_compose_file_has_the_topology(services):
    assert set(services) == {"router", "planner", "sim-client", "recorder"}
    assert services["router"]["image"].startswith("eclipse/zenoh")
    assert services["sim-client"]["deploy"]["replicas"] >= 2               # scalable clients
    assert LAUNCH.order(services).index("router") < LAUNCH.order(services).index("planner")
    for name in ("planner", "sim-client", "recorder"):
        assert services[name]["image"] == "mstt:latest"
        assert isinstance(services[name]["command"], list)
    assert (ROOT / services["planner"]["build"]["context"].replace("..", ".")).exists()
    assert (COMPOSE / "Dockerfile").is_file()


def test_the_compose_reader_is_pyyaml_and_rejects_duplicate_keys(tmp_path):
    for bad in ("a: 1\na: 2\n", "a: [unclosed\n", "a:\n\tb: 1\n", "- just\n- a list\n"):
        p = tmp_path / "bad.yml"
        p.write_text(bad)
        with pytest.raises(ValueError):
            LAUNCH.load_compose(p)
    p = tmp_path / "ok.yml"
    p.write_text('# c\nx: &base\n  y: "q # not a comment"  # a comment\n  z: [1, "a"]\n  w:\n    - "i"\n    - j\n'
                 '  e: {}\nv:\n  <<: *base\n  y: 2\n')
    assert LAUNCH.load_compose(p) == {"x": {"y": "q # not a comment", "z": [1, "a"], "w": ["i", "j"], "e": {}},
                                      "v": {"y": 2, "z": [1, "a"], "w": ["i", "j"], "e": {}}}


def test_two_hosts_compose_file_links_two_routers():
    svcs = LAUNCH.load_compose(COMPOSE / "docker-compose.two-hosts.yml")["services"]
    routers = [n for n, s in svcs.items() if LAUNCH.is_router(s)]
    assert routers == ["router-a", "router-b"]
    assert LAUNCH.router_of("planner", svcs, routers) == "router-a"
    for name in ("sim-client", "recorder"):
        assert LAUNCH.router_of(name, svcs, routers) == "router-b"
    assert svcs["planner"]["deploy"]["replicas"] == 2 and svcs["planner"]["image"] == "mstt:latest"
    b = zenoh.Config.from_file(str(CONFIG / "router-b.json5"))
    assert json.loads(b.get_json("connect/endpoints")) == ["tcp/router-a:7447"]
    for name in ("router-a.json5", "router-b.json5"):
        lease = json.loads(zenoh.Config.from_file(str(CONFIG / name)).get_json("transport/link/tx/lease"))
        assert lease <= 3000                                                 # short leases
    from planner_server.cli import build_parser as planner_parser
    from sim_client.cli import build_parser as sim_parser

    args = planner_parser().parse_args(svcs["planner"]["command"][1:])
    assert args.connect == ["tcp/router-a:7447"] and args.metrics_port == 9464
    assert sim_parser().parse_args(svcs["recorder"]["command"][1:]).connect == ["tcp/router-b:7447"]


def _container_paths_exist(svc, cmd):
    """Every /etc/mstt/... or /etc/zenoh/... path in a command maps onto a file we ship."""
    vols = LAUNCH.volume_map(svc, COMPOSE, Path("/nonexistent-run-dir"))
    for tok in cmd:
        if str(tok).startswith("/etc/"):
            hosts = [h + str(tok)[len(d):] for d, h in vols if str(tok).startswith(d)]
            assert hosts and Path(hosts[0]).exists(), (tok, hosts)


def test_planner_and_recorder_commands_parse_with_our_clis(services):
    from planner_server.cli import build_parser as planner_parser
    from sim_client.cli import build_parser as sim_parser

    cmd = services["planner"]["command"]
    assert cmd[0] == "planner-server"
    args = planner_parser().parse_args(cmd[1:])
    assert args.config and Path(args.config).name == "server.json5"
    _container_paths_exist(services["planner"], cmd)

    cmd = services["recorder"]["command"]
    assert cmd[:2] == ["sim-client", "record"]
    args = sim_parser().parse_args(cmd[1:])
    assert args.func.__module__ == "sim_client.recorder" and args.out == "/data/records"
    _container_paths_exist(services["recorder"], cmd)

    rcmd = services["router"]["command"]
    assert rcmd[0] == "-c"
    _container_paths_exist(services["router"], rcmd)


def test_sim_client_eval_command_parses_with_our_cli(services):
    from sim_client.cli import build_parser as sim_parser

    cmd = services["sim-client"]["command"]
    assert cmd[:2] == ["sim-client", "eval"]
    try:
        import sim_client.evaluate  # noqa: F401
    except ImportError:
        pytest.skip("sim_client.evaluate (sim-client eval) is not there yet")
    args = sim_parser().parse_args(cmd[1:])
    assert args.cmd == "eval" and not args.in_process and args.connect == ["tcp/router:7447"]


def test_console_scripts_point_at_our_mains():
    text = (ROOT / "pyproject.toml").read_text()
    assert 'planner-server = "planner_server.cli:main"' in text
    assert 'sim-client = "sim_client.cli:main"' in text


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIG.glob("*.json5")))
def test_every_json5_config_loads(name):
    cfg = zenoh.Config.from_file(str(CONFIG / name))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    mode = json.loads(cfg.get_json("mode"))
    assert mode == ("router" if name.startswith("router") else "client")


# ---------------------------------------------------------------------------- the variants, enforced


def _open(config, *, listen=None, connect=None, extra=None, mode=None, timeout=5.0):
    return zenoh.open(make_config(mode, listen=listen, connect=connect, config_file=config, extra=extra,
                                  connect_timeout_s=timeout if connect else None))


def test_acl_variant_only_lets_the_planner_declare_planner_queryables():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _open(CONFIG / "router-acl.json5", listen=[ep], mode="router",
                   extra={"transport/auth/usrpwd/dictionary_file": str(CONFIG / "credentials.txt")})
    opened = [router]
    try:
        planner = _open(CONFIG / "server-acl.json5", connect=[ep])
        impostor = _open(CONFIG / "client-acl.json5", connect=[ep])                      # user "sim"
        user = _open(CONFIG / "client-acl.json5", connect=[ep])
        opened += [planner, impostor, user]
        with pytest.raises(Exception):
            _open(None, connect=[ep], mode="client", timeout=1.0)                          # no login
        svc = PlannerService(planner, [FakePlanner("maze2d")]).start()
        opened.insert(1, svc)

        def fake(query):
            with query:
                query.reply(str(query.key_expr), b"impostor")

        impostor.declare_queryable("mstt/planner/maze2d/plan", fake)
        impostor.liveliness().declare_token("mstt/planner/maze2d/alive/impostor")
        impostor.declare_queryable("mstt/sim/maze2d/imp/manifest", fake)                  # allowed for sims
        time.sleep(0.5)
        k = Keys()
        body = codec.encode({"state": np.zeros(4, np.float32), "demo": demo_for(FakePlanner().spec)})
        replies = [r.ok.payload.to_bytes() for r in user.get(k.plan("maze2d"), payload=body, consolidation=NONE,
                                                              target=zenoh.QueryTarget.ALL, timeout=3)
                   if r.ok is not None]
        assert len(replies) == 1 and codec.decode(replies[0])["observations"].shape == (32, 4)
        alive = [str(r.ok.key_expr) for r in user.liveliness().get(k.alive("maze2d"), timeout=2) if r.ok]
        assert alive == [k.alive("maze2d", svc.server_id)]
        sims = [r.ok.payload.to_bytes() for r in user.get("mstt/sim/**", consolidation=NONE, timeout=2) if r.ok]
        assert sims == [b"impostor"]
    finally:
        for x in reversed(opened):
            x.close()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make certificates")
def test_tls_variant_serves_plans_and_refuses_plain_clients(tmp_path):
    subprocess.run(["bash", str(COMPOSE / "make_certs.sh"), str(tmp_path)], check=True, capture_output=True,
                   timeout=60)
    ep = f"tls/127.0.0.1:{free_port()}"
    tls = {"transport/link/tls/listen_certificate": str(tmp_path / "router.pem"),
           "transport/link/tls/listen_private_key": str(tmp_path / "router-key.pem"),
           "transport/link/tls/root_ca_certificate": str(tmp_path / "ca.pem")}
    ca = {"transport/link/tls/root_ca_certificate": str(tmp_path / "ca.pem")}
    router = _open(CONFIG / "router-tls.json5", listen=[ep], mode="router", extra=tls)
    opened = [router]
    try:
        srv = _open(CONFIG / "client-tls.json5", connect=[ep], extra=ca)
        opened.append(srv)
        svc = PlannerService(srv, [FakePlanner("maze2d")]).start()
        opened.insert(1, svc)
        from sim_client.remote import RemotePlanner

        client_conf = tmp_path / "client-tls.json5"           # the shipped file, with this test's CA
        client_conf.write_text((CONFIG / "client-tls.json5").read_text().replace("/etc/mstt/certs", str(tmp_path)))
        rp = RemotePlanner("maze2d", connect=ep, config_file=str(client_conf), wait_s=5)
        opened.append(rp)
        assert rp.plan(np.zeros(4), demo=demo_for(rp.spec), seed=1)["observations"].shape == (32, 4)
        with pytest.raises(Exception):
            _open(None, connect=[ep], mode="client", timeout=1.0)   # no CA: the handshake fails
    finally:
        for x in reversed(opened):
            x.close()


# ---------------------------------------------------------------------------- the launcher


def test_launcher_runs_the_compose_topology_as_processes(tmp_path):
    port = free_port()
    cmd = [sys.executable, str(COMPOSE / "launch_local.py"), "--port", str(port), "--run-dir", str(tmp_path),
           "--sim-clients", "2", "--ready-timeout", "30", "--timeout", "60",
           "--append", "planner=--planner-factory tests.fakes:fake_maze2d",
           "--set", "sim-client=python examples/external_client.py --connect {connect} --publish-run ext-{i} --steps 2"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["ok"] and summary["exit_codes"] == {"planner": [0], "recorder": [0], "sim-client": [0, 0]}
    from sim_client.recorder import load_message, read_index

    rows = read_index(tmp_path / "records")
    assert sorted((r["run"], r["kind"], r["name"]) for r in rows) == [      # both clients' messages, once
        ("ext-0", "demo", "line"), ("ext-0", "traj", "0"), ("ext-1", "demo", "line"), ("ext-1", "traj", "0")]
    for r in rows:
        assert load_message(tmp_path / "records" / r["file"])["sha256"] == r["sha256"]
    assert "planner-server" in (tmp_path / "logs" / "planner-0.log").read_text()


def test_launcher_runs_two_linked_routers(tmp_path):
    port = free_port()
    while free_port() == port + 1:                  # pragma: no cover - the next port must be free too
        port = free_port()
    cmd = [sys.executable, str(COMPOSE / "launch_local.py"), "--compose", str(COMPOSE / "docker-compose.two-hosts.yml"),
           "--port", str(port), "--run-dir", str(tmp_path), "--sim-clients", "2", "--ready-timeout", "40",
           "--timeout", "60", "--append", "planner=--planner-factory tests.fakes:fake_maze2d --metrics-port 0",
           "--set", "sim-client=python examples/external_client.py --connect {connect} --publish-run h2-{i} --steps 2"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"router router-b: tcp/127.0.0.1:{port + 1}" in p.stdout and "linked to ['tcp/127.0.0.1:%d']" % port in p.stdout
    assert "planner alive (2 replica(s))" in p.stdout
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["exit_codes"] == {"planner": [0, 0], "recorder": [0], "sim-client": [0, 0]}
    from sim_client.recorder import read_index

    assert sorted((r["run"], r["kind"]) for r in read_index(tmp_path / "records")) == [
        ("h2-0", "demo"), ("h2-0", "traj"), ("h2-1", "demo"), ("h2-1", "traj")]
    for i in range(2):                               # each replica connected to host 1's router
        assert f"connect=['tcp/127.0.0.1:{port}']" in (tmp_path / "logs" / f"planner-{i}.log").read_text()


def test_launcher_keeps_each_sim_clients_table_and_a_merged_one(tmp_path):
    """The compose file's own sim-client command (real ``sim-client eval``), two clients on their own
    seeds: a results file per run id and one merged table holding both runs."""
    port = free_port()
    cmd = [sys.executable, str(COMPOSE / "launch_local.py"), "--port", str(port), "--run-dir", str(tmp_path),
           "--sim-clients", "2", "--ready-timeout", "30", "--timeout", "120",
           "--append", "planner=--planner-factory tests.fakes:fake_maze2d",
           "--append", "sim-client=--episodes 2 --targets T1 --seed {i}0"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    files = sorted((tmp_path / "eval").glob("*.json"))
    runs = [json.loads(f.read_text()) for f in files if f.name != "merged.json"]
    assert len(runs) == 2 and {r["meta"]["seed"] for r in runs} == {0, 10}
    assert {f.stem for f in files} == {r["meta"]["run"] for r in runs} | {"merged"}       # named by run id
    merged = json.loads((tmp_path / "eval" / "merged.json").read_text())
    assert merged["meta"]["runs"] == sorted(r["meta"]["run"] for r in runs)
    assert merged["maze2d"]["T1"]["episodes"] == 4
    assert {d.name for d in (tmp_path / "eval" / "png").iterdir()} == {r["meta"]["run"] for r in runs}
