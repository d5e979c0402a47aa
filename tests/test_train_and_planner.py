import json
import shutil

import numpy as np
import pytest
import torch

from planner_server import artifacts as art
from planner_server.methods.mstt.config import ConfigError, MSTTConfig, preset
from planner_server.methods.mstt.planner import load_planner
from planner_server.methods.mstt.progress import resample_polyline
from sim_client.worlds import get_world
from planner_server.train_cli import main as train_main
from sim_client.demos import polyline
from sim_client.worlds.maze2d.demo import maze2d_demo
from planner_server.methods.base import DemoContext


def C(mask) -> DemoContext:
    """A bare mask as a demo context (no guide: Q alone ranks the feasible candidates)."""
    return DemoContext(mask=np.asarray(mask, bool))


def test_artifact_folder_layout(tiny_artifacts):
    names = {p.name for p in tiny_artifacts.iterdir()}
    assert {"config.json", "manifest.json", "tokenizer.safetensors", "diffuser.safetensors",
            "critic.safetensors"} <= names
    man = json.loads((tiny_artifacts / "manifest.json").read_text())
    assert man["seed"] == 0 and man["dataset_id"] == "mstt/maze2d-source-v0"
    assert len(man["dataset_sha256"]) == 64
    for name, digest in man["files"].items():
        assert art.sha256_file(tiny_artifacts / name) == digest
    assert not any(n.startswith(".") for n in names)            # no temp leftovers


def test_corrupt_and_missing_files_are_clear_errors(tiny_artifacts, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny_artifacts, bad)
    p = bad / "critic.safetensors"
    p.write_bytes(p.read_bytes()[:-8] + b"00000000")
    with pytest.raises(art.ArtifactError, match="critic.safetensors is corrupt"):
        load_planner(bad)
    p.unlink()
    with pytest.raises(art.ArtifactError, match="missing file critic.safetensors"):
        load_planner(bad)
    with pytest.raises(art.ArtifactError, match="not an artifact folder"):
        load_planner(tmp_path)


def test_only_one_stage_and_resume(maze_data_dir, tiny_artifacts, tmp_path):
    work = tiny_artifacts.with_name(tiny_artifacts.name + ".work")
    tok_before = (work / "stage_tokenizer.safetensors").read_bytes()
    out = tmp_path / "again"
    assert train_main(["--data", str(maze_data_dir), "--out", str(out), "--work", str(work), "--tiny",
                       "--quiet", "--only", "critic", "--resume"]) == 0
    assert (work / "stage_tokenizer.safetensors").read_bytes() == tok_before   # not retrained
    assert load_planner(out).codebook_size == 240
    log = (work / "critic_log.csv").read_text().splitlines()
    assert log[0].startswith("step,time_s,loss")


def test_config_validation():
    cfg = preset(get_world("maze2d").spec, size="tiny")
    d = cfg.to_dict()
    assert MSTTConfig.from_dict(d).critic.steps == cfg.critic.steps
    d["critic"]["mask_kind"] = "nonsense"
    with pytest.raises(ConfigError, match="mask_kind"):
        MSTTConfig.from_dict(d)
    with pytest.raises(ConfigError, match="unknown MSTTConfig field"):
        MSTTConfig.from_dict({"bogus": 1})


def test_mask_inference_and_errors(tiny_artifacts):
    p = load_planner(tiny_artifacts)
    demo = maze2d_demo("T1")
    mask = p.infer_mask(demo)
    assert mask.dtype == bool and mask.shape == (240,) and 0 < mask.sum() < 240
    # any demo of two or more points is accepted when it is resampled (corners only, here)
    corners = p.infer_mask(np.array([[1.0, 1.0], [1.0, 4.0], [4.0, 4.0]]))
    assert corners.any() and (corners & mask).any()
    with pytest.raises(ValueError, match="at least 2"):
        p.infer_mask(demo[:1])
    with pytest.raises(ValueError, match="no length"):
        p.infer_mask(np.repeat(demo[:1], 5, 0))
    as_given = load_planner(tiny_artifacts, plan_overrides={"demo_speeds": []})
    with pytest.raises(ValueError, match="at least H=32"):
        as_given.infer_mask(demo[:10])
    with pytest.raises(ValueError, match=r"must be \(T, 2\)"):
        p.infer_mask(np.zeros((50, 3)))


def test_resample_polyline_spacing():
    pts = polyline([(1, 1), (1, 4), (4, 4)], 0.11)
    r = resample_polyline(pts, 0.04)
    gaps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert np.allclose(gaps[:-1], 0.04, atol=2e-3)           # corners cut slightly; spacing otherwise exact
    assert np.allclose(r[0], pts[0]) and np.allclose(r[-1], pts[-1])


def test_plan_contract_determinism_and_batching(tiny_artifacts):
    p = load_planner(tiny_artifacts)
    mask = p.infer_mask(maze2d_demo("T2"))
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    a = p.plan(s, C(mask), seed=7)
    assert a["observations"].shape == (32, 4) and a["actions"].shape == (32, 2)
    assert np.allclose(a["observations"][0], s, atol=1e-5)
    assert 0 <= a["token"] < 240 and np.isfinite(a["q"])
    if a["fallback"] is None:
        assert mask[a["token"]]
    b = p.plan(s, C(mask), seed=7)
    assert np.array_equal(a["observations"], b["observations"])
    batch = p.plan_batch(np.stack([s, s + 0.1]), [C(mask), C(mask)], seeds=[7, 8])
    assert np.array_equal(batch[0]["observations"], a["observations"])


def test_fallbacks_are_reported(tiny_artifacts):
    p = load_planner(tiny_artifacts)
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    r = p.plan(s, C(np.zeros(240, bool)), seed=1)
    assert r["fallback"] == "empty_mask" and r["n_feasible"] == 0
    # a mask whose only token is one the generator never produces here
    seen = set()
    for sd in range(3):
        for rr in p.plan_batch(np.stack([s]), [C(np.ones(240, bool))], seeds=[sd], n_candidates=64):
            seen.add(rr["token"])
    cand = p._candidates(torch.tensor(s)[None].repeat(64, 1), p._noise([5], 64))[2].numpy()
    unseen = [t for t in range(240) if t not in set(cand.tolist()) | seen]
    m = np.zeros(240, bool)
    m[unseen[0]] = True
    r = p.plan(s, C(m), seed=5, n_candidates=8)
    if r["n_feasible"] == 0:
        assert r["fallback"] == "nearest_feasible_code"
    else:
        assert r["token"] == unseen[0]


def test_eval_cli_in_process(tiny_artifacts, tmp_path, capsys):
    from sim_client.cli import main as sim_main

    out = tmp_path / "eval.json"
    rc = sim_main(["eval", "--env", "maze2d", "--targets", "T1", "--episodes", "1", "--in-process",
                   "--artifacts", str(tiny_artifacts), "--json", str(out), "--png-dir", str(tmp_path), "--quiet"])
    assert rc == 0
    res = json.loads(out.read_text())["maze2d"]["T1"]
    assert set(res) >= {"episodes", "goal_rate", "return_mean", "return_std", "steps_mean", "steps_std"}
    assert res["episodes"] == 1 and 0 <= res["goal_rate"] <= 1 and res["steps_mean"] <= 350
    assert (tmp_path / "maze2d_T1.png").stat().st_size > 5000
    assert "paper MSTT" in capsys.readouterr().out


def test_assemble_rebuilds_without_training(maze_data_dir, tiny_artifacts, tmp_path):
    work = tiny_artifacts.with_name(tiny_artifacts.name + ".work")
    out = tmp_path / "assembled"
    assert train_main(["--data", str(maze_data_dir), "--out", str(out), "--work", str(work), "--tiny", "--quiet",
                       "--assemble", "--set", "plan.n_candidates=8"]) == 0
    p = load_planner(out)
    assert p.config.plan.n_candidates == 8
    from safetensors.torch import load_file

    a, b = load_file(str(out / "critic.safetensors")), load_file(str(work / "stage_critic.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)     # same weights, no training
    with pytest.raises(SystemExit):
        train_main(["--data", str(maze_data_dir), "--out", str(out), "--assemble", "--only", "bogus"])


def test_code_error_table_and_check(tiny_artifacts, tmp_path):
    """Artifacts carry the dataset's code-error quantiles; with the check on, fewer candidates pass
    and every chosen feasible option lies within the quantile's distance of its code's trajectory."""
    cfg = json.loads((tiny_artifacts / "config.json").read_text())
    table = cfg["code_error"]
    assert len(table["quantiles"]) == len(table["values"]) and table["quantiles"][0] == 0.5
    assert all(a <= b for a, b in zip(table["values"], table["values"][1:])) and table["values"][0] > 0
    mask = np.ones(240, bool)
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    off = load_planner(tiny_artifacts)
    on = load_planner(tiny_artifacts, plan_overrides={"code_error_quantile": 0.5})
    assert off.max_code_error == 0 and on.max_code_error == pytest.approx(table["values"][0])
    a = off.plan(s, C(mask), seed=3, n_candidates=64)
    b = on.plan(s, C(mask), seed=3, n_candidates=64)
    assert a["n_feasible"] == 64 and b["n_feasible"] < 64
    if b["fallback"] is None:
        skill = on.tok_norm(torch.from_numpy(b["observations"][None, :, :2]))
        err = float(((skill - on._code_traj[b["token"]]) ** 2).mean())
        assert err <= on.max_code_error + 1e-6
    # an artifact folder without the table: a clear error only when the check is asked for
    old = tmp_path / "old"
    shutil.copytree(tiny_artifacts, old)
    del cfg["code_error"]
    (old / "config.json").write_text(json.dumps(cfg))
    man = json.loads((old / "manifest.json").read_text())
    man["files"]["config.json"] = art.sha256_file(old / "config.json")
    (old / "manifest.json").write_text(json.dumps(man))
    assert load_planner(old).max_code_error == 0
    with pytest.raises(art.ArtifactError, match="code-error table"):
        load_planner(old, plan_overrides={"code_error_quantile": 0.9})
    with pytest.raises(ConfigError, match="code_error_quantile"):
        load_planner(tiny_artifacts, plan_overrides={"code_error_quantile": 0.2})


def test_known_reward_decomposes_the_return(maze_data_dir, tiny_artifacts, tmp_path):
    """With critic.known_reward the tables' in-option part plus the end state's reward is exactly the
    option's return, training runs through the CLI, and the planner adds the candidates' own rewards."""
    from planner_server.components.normalize import Normalizer
    from planner_server.methods.mstt.train.common import Windows
    from planner_server.methods.mstt.train.critic import build_tables
    from shared.dataset import load_offline

    spec = get_world("maze2d").spec
    win = Windows.from_data(load_offline(maze_data_dir), spec, spec.horizon)
    norm = Normalizer.fit(win.obs)
    tokens = torch.zeros(len(win.starts), dtype=torch.long)
    tab = build_tables(win, tokens, norm, 2, spec.gamma, show_progress=False, known_reward=True)
    rew = torch.from_numpy(spec.reward(win.obs[:, :2].numpy())).float()
    end_r = rew[win.starts + spec.horizon] * (1 - spec.gamma) * spec.gamma ** (spec.horizon - 1)
    assert torch.allclose(tab.known + end_r, tab.ret, atol=1e-5)
    assert (tab.ret != 0).any()
    work = tiny_artifacts.with_name(tiny_artifacts.name + ".work")
    out = tmp_path / "kr"
    assert train_main(["--data", str(maze_data_dir), "--out", str(out), "--work", str(tmp_path / "kr.work"), "--tiny",
                       "--quiet", "--set", "critic.known_reward=true", "--set", "critic.absorb_best_reward=false"]) == 0
    p = load_planner(out)
    assert p.config.critic.known_reward
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    obs = torch.from_numpy(np.stack([np.tile(s, (32, 1)), np.tile([4.0, 4.0, 0, 0], (32, 1))]).astype(np.float32))
    kr = p.compose_q(torch.zeros(2), obs)      # heads 0: the known in-option return alone
    assert kr[0] == 0 and kr[1] == pytest.approx((1 - spec.gamma ** 31))   # 31 steps inside the goal
    p.config.critic.absorb_best_reward, p.reward_max = True, 1.0            # the maze preset's rule:
    assert p.compose_q(torch.zeros(2), obs)[1] == pytest.approx(1.0)        # staying is worth r_max forever
    r = p.plan(s, C(np.ones(240, bool)), seed=2)
    assert np.isfinite(r["q"])


def test_stay_tokens_admit_resting_at_the_demo_end(tiny_artifacts):
    p = load_planner(tiny_artifacts, plan_overrides={"stay_tokens": False})
    demo = maze2d_demo("T1")
    stay = p.stay_tokens(demo[-1])
    rest = torch.from_numpy(np.repeat(demo[-1:], p.spec.horizon, 0)[None]).float()
    assert int(p.tokenizer.tokens(p.tok_norm(rest))[0]) in set(stay.tolist())
    # every stay code other than the resting window's lies within the radius of the end point
    traj = p.tok_norm.inverse(p._code_traj).numpy()
    far = np.linalg.norm(traj - demo[-1], axis=-1).max(1)
    assert set(np.nonzero(far <= p.spec.goal_radius)[0].tolist()) <= set(stay.tolist())
    with_stay = load_planner(tiny_artifacts, plan_overrides={"stay_tokens": True})
    m0, m1 = p.infer_mask(demo), with_stay.infer_mask(demo)
    assert (m1 >= m0).all() and m1[stay].all() and set(np.nonzero(m1 & ~m0)[0]) <= set(stay.tolist())


def test_route_masks_hold_the_path_to_the_best_reward():
    from planner_server.methods.mstt.config import CriticConfig
    from planner_server.methods.mstt.train.critic import MaskSampler

    tokens = torch.arange(100) % 50                  # window k has token k % 50
    arrival = torch.zeros(100, dtype=torch.bool)
    arrival[60] = True
    stay = torch.zeros(1, 50, dtype=torch.bool)
    stay[0, 7] = True
    cfg = CriticConfig(mask_kind="bernoulli", route_masks=1.0, route_max=30, stretch_min=4, mask_extra=0.0)
    s = MaskSampler(tokens, 50, cfg, horizon=4, arrival=arrival, arrival_stay=stay)
    m = s(torch.tensor([40, 45, 10, 61]))
    for row, pos in ((0, 40), (1, 45)):              # arrival within 30 windows: the path to window 60
        on = set(torch.nonzero(m[row]).flatten().tolist())
        assert {t % 50 for t in range(pos, 61)} | {7} <= on and len(on) <= 61 - pos + 4 + 1
    assert m[2].sum() > 10 and m[3].sum() > 10        # too far / no later arrival: Bernoulli masks


def test_planner_device_auto_is_the_cpu_here_and_plans_the_same(tiny_artifacts):
    import torch

    from planner_server.devices import DeviceError
    from planner_server.methods import load_planner as load_any

    if torch.cuda.is_available():
        pytest.skip("a CUDA machine: the CPU-only expectations do not hold")
    a, b = load_planner(tiny_artifacts), load_any(tiny_artifacts, device="auto")
    assert b.info().to_dict()["device"] == "cpu"
    mask = a.infer_mask(maze2d_demo("T1"))
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    assert np.array_equal(a.plan(s, C(mask), seed=4)["observations"], b.plan(s, C(mask), seed=4)["observations"])
    with pytest.raises(DeviceError, match="no CUDA device"):
        load_any(tiny_artifacts, device="cuda")


def test_train_device_flag(maze_data_dir, tmp_path, capsys, monkeypatch):
    """``mstt-train --device``: auto is the CPU here; cuda without a CUDA device, and a device the
    method does not train on, are clear errors (exit 2) before any data is read."""
    import torch

    from planner_server import devices

    if torch.cuda.is_available():
        pytest.skip("a CUDA machine: the CPU-only expectations do not hold")
    out = tmp_path / "a"
    assert train_main(["--data", str(maze_data_dir), "--out", str(out), "--tiny", "--quiet", "--device", "auto"]) == 0
    assert json.loads(capsys.readouterr().out)["device"] == "cpu"
    assert train_main(["--data", str(maze_data_dir), "--out", str(tmp_path / "b"), "--tiny", "--device", "cuda"]) == 2
    assert "no CUDA device" in capsys.readouterr().err
    monkeypatch.setattr(devices, "resolve_device", lambda name: "cuda")      # as on a CUDA machine
    assert train_main(["--method", "bc", "--data", str(maze_data_dir), "--out", str(tmp_path / "c"), "--tiny",
                       "--device", "cuda"]) == 2
    assert "trains on cpu only" in capsys.readouterr().err


def test_bfloat16_sampling_plans_nearly_the_same(tiny_artifacts):
    a = load_planner(tiny_artifacts, plan_overrides={"sample_dtype": "float32"})
    b = load_planner(tiny_artifacts, plan_overrides={"sample_dtype": "bfloat16"})
    assert a.info().extra["sample_dtype"] == "float32" and b.info().extra["sample_dtype"] == "bfloat16"
    mask = np.ones(a.codebook_size, bool)
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    pa, pb = a.plan(s, C(mask), seed=3, n_candidates=1), b.plan(s, C(mask), seed=3, n_candidates=1)
    assert np.abs(pa["observations"] - pb["observations"]).max() < 0.1
    assert np.array_equal(pb["observations"], b.plan(s, C(mask), seed=3, n_candidates=1)["observations"])


def test_sample_steps_override_plans_and_is_checked(tiny_artifacts):
    """``plan.sample_steps`` at load time: fewer denoising steps than trained, reported in ``info``,
    deterministic per seed; more than trained is refused with the trained count in the message."""
    chain = {"sampler": "ddpm"}          # the diffuser's own chain (the preset samples by the student)
    full = load_planner(tiny_artifacts, plan_overrides=chain)
    n = full.diffuser.n_steps
    half = load_planner(tiny_artifacts, plan_overrides={**chain, "sample_steps": max(1, n // 2)})
    assert full.info().extra["sample_steps"] == n and half.info().extra["sample_steps"] == max(1, n // 2)
    mask = full.infer_mask(maze2d_demo("T2"))
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    a, b = half.plan(s, C(mask), seed=4), half.plan(s, C(mask), seed=4)
    assert np.array_equal(a["observations"], b["observations"]) and np.isfinite(a["q"])
    assert not np.array_equal(a["observations"], full.plan(s, C(mask), seed=4)["observations"])
    with pytest.raises(ValueError, match="diffuser.n_steps"):
        load_planner(tiny_artifacts, plan_overrides={**chain, "sample_steps": n + 1})


def test_ddim_sampler_override_plans_from_one_draw(tiny_artifacts):
    """``plan.sampler=ddim`` at load time: reported in ``info``, one Gaussian draw per candidate,
    deterministic per seed and independent of batching; an unknown sampler is refused."""
    ddpm = load_planner(tiny_artifacts, plan_overrides={"sampler": "ddpm"})
    ddim = load_planner(tiny_artifacts, plan_overrides={"sampler": "ddim"})
    assert ddpm.info().extra["sampler"] == "ddpm" and ddim.info().extra["sampler"] == "ddim"
    assert ddim._noise([1], 5).shape == (1, 5, ddim.diffuser.x_dim)
    assert ddpm._noise([1], 5).shape[0] == ddpm.sample_steps + 1
    mask = ddim.infer_mask(maze2d_demo("T2"))
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    a = ddim.plan(s, C(mask), seed=4)
    assert np.array_equal(a["observations"], ddim.plan(s, C(mask), seed=4)["observations"]) and np.isfinite(a["q"])
    batch = ddim.plan_batch(np.stack([s, s + 0.5]), [C(mask), C(mask)], seeds=[4, 5])
    assert np.array_equal(batch[0]["observations"], a["observations"])
    assert not np.array_equal(a["observations"], ddpm.plan(s, C(mask), seed=4)["observations"])
    with pytest.raises(ValueError, match="plan.sampler"):
        load_planner(tiny_artifacts, plan_overrides={"sampler": "euler"})


@pytest.mark.parametrize("dtype", ["bfloat16", "float32"])
def test_bench_decision_runs_and_checks_the_loop_variants(tiny_artifacts, capsys, dtype):
    """``benchmarks/bench_decision.py`` on tiny artifacts: the stage table and the sampling-loop
    variants, the scripted loop giving the same numbers as the Python one; on the float32 path too
    (whose plain weights require grad: it once crashed there), and it says where it ran."""
    import importlib.util
    import re
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_decision.py"
    spec = importlib.util.spec_from_file_location("bench_decision", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--env", "maze2d", "--artifacts", str(tiny_artifacts), "--plans", "3", "--calls", "3",
                     "--set", f"plan.sample_dtype={dtype}", "--clock", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "stages" in out and "sampling" in out and "TorchScript loop" in out
    assert "ran on: CPU" in out and f"sampling in {dtype}" in out
    assert re.search(r"host speed now: float32 320x384x384 products \(12 weights\) at \d+ GFLOPS", out)
    assert "DIFFERENT numbers" not in out and "same numbers" in out
    # each stage's operations per decision, which add up to the decision's
    rows = dict(re.findall(r"^  ([a-z ]+?)\s+[-\d.]+\s+(\d+)$", out.split("sampling loop")[0], re.M))
    assert int(rows["sampling"]) > 0 and int(rows["critic"]) > 0
    assert int(rows["decision"]) == sum(int(v) for k, v in rows.items() if k != "decision")


def test_warmup_compiles_without_changing_later_decisions(tiny_artifacts):
    """``Planner.warmup`` (the service calls it before declaring its queryables) runs seeded
    decisions only: a warmed planner plans exactly as a fresh one, seeded or not."""
    cold = load_planner(tiny_artifacts)
    warm = load_planner(tiny_artifacts)
    warm.warmup()
    demo = maze2d_demo("T2")
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    for seed in (3, None):
        a = cold.plan(s, cold.encode_demo(demo), seed=seed)
        b = warm.plan(s, warm.encode_demo(demo), seed=seed)
        assert np.array_equal(a["observations"], b["observations"]) and a["q"] == b["q"]
