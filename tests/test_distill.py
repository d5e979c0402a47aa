"""The few-step student of the option diffuser (``plan.sampler=distilled``, ``mstt-train --only
distill``) and where benchmarks say they ran (``shared.hostinfo``)."""
import json

import numpy as np
import pytest
import torch

from planner_server.artifacts import ArtifactError
from planner_server.methods.mstt.config import ConfigError
from planner_server.methods.mstt.models.diffuser import OptionDiffuser
from planner_server.methods.mstt.models.student import ddim_chain
from planner_server.methods.mstt.planner import load_planner
from planner_server.train_cli import main as train_main
from sim_client.worlds.maze2d.demo import maze2d_demo


def test_isa_path_from_cpuinfo_flags_and_the_footer_line():
    from shared.hostinfo import _cpuinfo, describe, host_info, isa_path

    assert isa_path("fpu avx avx2 fma".split()) == "AVX2"
    assert isa_path("avx2 avx512f avx512bw".split()) == "AVX-512"
    assert isa_path("avx2 avx512f avx512_bf16".split()) == "AVX-512 (BF16)"
    assert isa_path("avx2 avx512f avx512_bf16 amx_tile amx_bf16 amx_int8".split()) == "AMX"
    assert isa_path(["sse2"]) == "other"
    text = "processor\t: 0\nmodel name\t: Some CPU 9000\nflags\t\t: fpu avx2\n\nprocessor\t: 1\nmodel name\t: other\n"
    assert _cpuinfo(text) == {"model name": "Some CPU 9000", "flags": "fpu avx2"}
    info = host_info("bfloat16")
    assert info["dtype"] == "bfloat16" and info["isa"] and info["cpu"]
    assert info["torch_kernels"] == torch.backends.cpu.get_cpu_capability()      # torch is loaded here
    line = describe({"cpu": "Some CPU", "isa": "AVX2", "torch_kernels": "AVX2", "dtype": "bfloat16",
                     "native_bfloat16": False})
    assert line == "CPU Some CPU, AVX2 path (torch kernels AVX2), sampling in bfloat16 (emulated: no native bfloat16)"


def test_the_differentiable_student_chain_is_the_sampler():
    """``ddim_chain`` (what distillation trains) computes what ``OptionDiffuser.sample`` runs at
    plan time, for 1 to 4 steps, and carries gradients to the weights."""
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=4, obs_dim=3, act_dim=2, hidden=32, n_layers=3, n_steps=16)
    cond, x_t = torch.randn(5, 3), torch.randn(5, d.x_dim)
    for k in (1, 2, 4):
        a = d.sample(cond, noise=x_t[None], steps=k, sampler="ddim")    # fills the schedule cache in inference mode
        b = ddim_chain(d, x_t, cond, k)
        assert torch.allclose(a, b, atol=1e-6)
        b.sum().backward()
        assert d.net[0].weight.grad is not None and torch.isfinite(d.net[0].weight.grad).all()
        d.zero_grad()


@pytest.fixture(scope="module")
def distilled(tiny_artifacts, maze_data_dir, tmp_path_factory):
    """A student of the tiny artifacts' diffuser, trained by ``mstt-train --from ... --only distill``,
    with ``plan.sampler=distilled`` the folder's default."""
    root = tmp_path_factory.mktemp("distill")
    out, work = root / "art", root / "work"
    assert train_main(["--env", "maze2d", "--data", str(maze_data_dir), "--from", str(tiny_artifacts),
                       "--work", str(work), "--out", str(out), "--only", "distill", "--quiet",
                       "--set", "plan.sampler=distilled", "--set", "distill.student_steps=2",
                       "--set", "distill.pool=4096", "--set", "distill.steps=150"]) == 0
    return out, work


def test_distill_stage_from_shipped_weights_makes_a_student_that_beats_the_teachers_own_short_chain(distilled,
                                                                                                   tiny_artifacts):
    out, work = distilled
    manifest = json.loads((out / "manifest.json").read_text())
    assert "student.safetensors" in manifest["files"]
    # the other components are the given folder's, unchanged
    src = json.loads((tiny_artifacts / "manifest.json").read_text())["files"]
    for name in ("tokenizer.safetensors", "diffuser.safetensors", "critic.safetensors"):
        assert manifest["files"][name] == src[name]
    st = json.loads((out / "train_stats.json").read_text())["distill"]
    assert st["student_steps"] == 2 and st["from_teacher_weights"]
    # trained: closer to the teacher's long chain than the teacher's own 2-step chain is
    assert st["holdout_mse"] < st["teacher_same_steps_mse"]


def test_distilled_sampler_plans_from_one_draw_in_its_own_steps(distilled, tiny_artifacts, maze_data_dir):
    out, _ = distilled
    p = load_planner(out)
    info = p.info().to_dict()
    assert info["sampler"] == "distilled" and info["sample_steps"] == 2
    assert p.sampling_model is p.student and p.chain_sampler == "ddim"
    assert p._noise([1], 5).shape == (1, 5, p.diffuser.x_dim)
    demo = maze2d_demo("T2")
    ctx = p.encode_demo(demo)
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    a = p.plan(s, ctx, seed=4)
    assert np.array_equal(a["observations"], p.plan(s, ctx, seed=4)["observations"])
    assert np.isfinite(a["q"]) and a["actions"].shape == (p.spec.horizon, 2)
    # the teacher still plans from the same folder
    t = load_planner(out, plan_overrides={"sampler": "ddim"})
    assert t.sampling_model is t.diffuser and t.info().to_dict()["sampler"] == "ddim"
    # the student takes its own step count only; a folder without a student says how to get one
    with pytest.raises(ConfigError, match="student_steps"):
        load_planner(out, plan_overrides={"sample_steps": 3})
    plain = out.parent / "no_student"                 # a folder trained without the student
    assert train_main(["--env", "maze2d", "--data", str(maze_data_dir), "--out", str(plain), "--tiny", "--quiet",
                       "--set", "plan.sampler=ddim"]) == 0
    assert "student.safetensors" not in json.loads((plain / "manifest.json").read_text())["files"]
    with pytest.raises(ArtifactError, match="only distill"):
        load_planner(plain, plan_overrides={"sampler": "distilled"})


def test_assembly_keeps_a_fitting_student_and_refuses_a_stale_one(distilled, maze_data_dir, tmp_path):
    from planner_server.methods.mstt.config import MSTTConfig
    from planner_server.methods.mstt.train.distill import student_mismatch

    out, work = distilled
    again = tmp_path / "again"
    assert train_main(["--env", "maze2d", "--data", str(maze_data_dir), "--from", str(out), "--work", str(work),
                       "--out", str(again), "--assemble", "--quiet"]) == 0
    assert json.loads((again / "manifest.json").read_text())["files"]["student.safetensors"] == \
        json.loads((out / "manifest.json").read_text())["files"]["student.safetensors"]
    cfg = MSTTConfig.from_dict(json.loads((out / "config.json").read_text())["mstt"])
    assert student_mismatch(cfg, work) is None
    cfg.distill.student_steps = 1
    assert "student_steps=2" in student_mismatch(cfg, work)
    # a student of another shape cannot be assembled as the sampler
    assert train_main(["--env", "maze2d", "--data", str(maze_data_dir), "--from", str(out), "--work", str(work),
                       "--out", str(tmp_path / "bad"), "--assemble", "--quiet",
                       "--set", "distill.student_steps=1"]) == 2


@pytest.mark.parametrize("quantizer", ["vq", "fsq"])
def test_the_planners_token_path_is_the_encoders(quantizer):
    """``SkillTokenizer.tokens`` outside training takes the quantizer's token alone
    (``quant.tokens``): the same tokens as the full ``encode``; in training mode nothing moves."""
    from planner_server.components.tokenizer import SkillTokenizer

    torch.manual_seed(0)
    tok = SkillTokenizer(8, 2, hidden=32, n_layers=3, quantizer=quantizer, codebook_size=64).eval()
    w = torch.randn(300, 8, 2)
    with torch.no_grad():
        assert torch.equal(tok.tokens(w), tok.encode(w).tokens)
    tok.train()
    before = {k: v.clone() for k, v in tok.state_dict().items()}
    with torch.no_grad():
        t = tok.tokens(w)
    assert tok.training and all(torch.equal(before[k], v) for k, v in tok.state_dict().items())
    tok.eval()
    with torch.no_grad():
        assert torch.equal(t, tok.encode(w).tokens)


def test_grouped_critic_keeps_its_numbers():
    """``QHead.grouped`` (the planner's call; the layers after the first run from a kept list)
    gives the numbers of the same products through the Sequential's slice, bit for bit."""
    from planner_server.methods.mstt.models.critic import QHead

    torch.manual_seed(0)
    q = QHead(4, 6, 16, hidden=32, n_layers=3, mask_emb=8).eval()
    s, o, m = torch.randn(3, 4), torch.randn(12, 6), (torch.rand(3, 16) > 0.5).float()
    group = torch.arange(3).repeat_interleave(4)
    with torch.no_grad():
        emb = q.embed(m)
        first = q.net[0]
        w_s, w_o, w_e = first.weight.split([4, 6, 8], 1)
        shared = torch.addmm(first.bias, s, w_s.t()) + emb @ w_e.t()
        ref = q.net[1:](torch.addmm(shared[group], o, w_o.t())).squeeze(-1)
        assert torch.equal(q.grouped(s, o, emb, group), ref)
        assert torch.equal(q.grouped(s, o, emb), ref)


def test_the_student_trained_beside_the_critic_is_the_one_trained_after_it(maze_data_dir, tmp_path, capsys):
    """``--jobs 2``: the distill stage in a second process while the critic trains; the artifacts are
    the same tensors as ``--jobs 1`` (each stage seeds itself), and the summary gives both stages' times."""
    from safetensors.torch import load_file

    folders = {}
    for jobs in (1, 2):
        folders[jobs] = tmp_path / f"jobs{jobs}"
        assert train_main(["--env", "maze2d", "--data", str(maze_data_dir), "--out", str(folders[jobs]), "--tiny",
                           "--quiet", "--jobs", str(jobs)]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["timings"]["distill_s"] > 0 and summary["timings"]["critic_s"] > 0
        assert ("critic_and_distill_s" in summary["timings"]) == (jobs == 2)
    for part in ("student", "critic", "diffuser", "tokenizer"):
        a, b = (load_file(str(folders[j] / f"{part}.safetensors")) for j in (1, 2))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), part
