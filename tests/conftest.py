import warnings

import pytest

warnings.filterwarnings("ignore", message=".*Adroit.*")
warnings.filterwarnings("ignore", category=UserWarning, module="glfw")


@pytest.fixture(scope="session")
def maze_data_dir(tmp_path_factory):
    """A small Maze2D source dataset shared by the tests (20k steps, ~2 s)."""
    from sim_client.data import collect_to_minari

    out = tmp_path_factory.mktemp("data") / "maze2d"
    collect_to_minari("maze2d", out, steps=20_000, seed=0, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_artifacts(maze_data_dir, tmp_path_factory):
    """Tiny Maze2D artifacts trained by the real CLI (seconds)."""
    from planner_server.train_cli import main

    out = tmp_path_factory.mktemp("art") / "maze2d"
    assert main(["--env", "maze2d", "--data", str(maze_data_dir), "--out", str(out), "--tiny", "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def router():
    """An in-process Zenoh router on a free loopback port (one per test module), its endpoint."""
    from shared.zenoh_config import free_port, open_router

    ep = f"tcp/127.0.0.1:{free_port()}"
    r = open_router(ep)
    yield ep
    r.close()


@pytest.fixture
def prefix():
    """A fresh key prefix per test, so tests sharing a router never see each other's keys."""
    import uuid

    return f"t{uuid.uuid4().hex[:8]}"


@pytest.fixture
def serve(router, prefix):
    """``serve(planners, key_prefix=None)`` starts a ``PlannerService`` for ``planners`` on this
    module's router (its own client session), under ``key_prefix`` (default: the test's prefix),
    and returns ``(endpoint, key_prefix)``. Everything it started is closed after the test."""
    zenoh = pytest.importorskip("zenoh")
    from planner_server.service import PlannerService
    from shared.zenoh_config import make_config

    opened = []

    def _serve(planners, key_prefix=None):
        key_prefix = key_prefix or prefix
        s = zenoh.open(make_config("client", connect=[router], connect_timeout_s=5))
        svc = PlannerService(s, list(planners), prefix=key_prefix)
        opened.append((svc, s))
        svc.start()
        return router, key_prefix

    yield _serve
    for svc, s in reversed(opened):
        svc.close()
        s.close()
