import pytest
import numpy as np
import torch

from planner_server.methods.mstt.models.critic import MaskedCritic, in_option_return, option_features
from planner_server.methods.mstt.models.diffuser import OptionDiffuser
from planner_server.components.tokenizer import FSQ, EMAVectorQuantizer, SkillTokenizer
from planner_server.components.normalize import TrajCodec


def test_fsq_levels_give_240_distinct_codes():
    q = FSQ([8, 6, 5])
    assert q.codebook_size == 240
    lat = q.code_latents()
    assert lat.shape == (240, 3) and lat.min() >= -1 and lat.max() <= 1
    # the code latents quantize back to their own token
    z = torch.atanh(lat.clamp(-0.999, 0.999))
    assert torch.equal(q(z).tokens, torch.arange(240))


def test_tokenizer_contract_and_gradients():
    for quant in ("fsq", "vq"):
        tok = SkillTokenizer(horizon=8, obs_dim=2, hidden=32, quantizer=quant, codebook_size=16, latent_dim=4)
        x = torch.randn(64, 8, 2)
        out = tok(x)
        assert out["recon"].shape == x.shape
        assert out["tokens"].dtype == torch.int64
        assert int(out["tokens"].min()) >= 0 and int(out["tokens"].max()) < tok.codebook_size
        out["loss"].backward()
        assert tok.encoder[0].weight.grad is not None and tok.encoder[0].weight.grad.abs().sum() > 0
        assert tok.code_trajectories().shape == (tok.codebook_size, 8, 2)


def test_vq_reseeds_dead_codes():
    vq = EMAVectorQuantizer(codebook_size=32, dim=2, decay=0.5)
    vq.codebook.fill_(100.0)          # every code far from the data: all dead
    vq.codebook[0] = 0.0
    vq.train()
    z = torch.randn(256, 2)
    for _ in range(20):
        vq(z)
    assert len(torch.unique(vq(z).tokens)) > 8


def test_diffuser_shapes_and_seeded_noise():
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=32, n_layers=2, n_steps=4)
    x0 = torch.randn(16, 8 * 6)
    cond = torch.randn(16, 4)
    loss = d.loss(x0, cond)
    loss.backward()
    noise = torch.randn(5, 3, 48, generator=torch.Generator().manual_seed(0))
    c = torch.randn(3, 4)
    a, b = d.sample(c, noise=noise), d.sample(c, noise=noise)
    assert torch.equal(a, b)
    assert a.shape == (3, 8 * 6)
    with pytest.raises(ValueError, match="predict"):
        OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, predict="v")


def test_traj_codec_round_trip_and_start_imposed():
    obs = torch.randn(50, 8, 4).cumsum(1)
    act = torch.rand(50, 8, 2) * 2 - 1
    codec = TrajCodec.fit(obs, act)
    x = codec.encode(obs, act)
    assert x.shape == (50, 8 * 6)
    o2, a2 = codec.decode(x, obs[:, 0])
    assert torch.allclose(o2, obs, atol=1e-4) and torch.allclose(a2, act, atol=1e-5)
    start = torch.randn(50, 4)
    o3, _ = codec.decode(x + 0.3, start)
    assert torch.equal(o3[:, 0], start)           # the start state is imposed exactly


def test_critic_heads_and_shared_mask_embedding():
    c = MaskedCritic(state_dim=4, option_dim=20, codebook_size=240, hidden=32, mask_emb=8)
    s, o = torch.randn(5, 4), torch.randn(5, 20)
    m = (torch.rand(5, 240) < 0.1).float()
    q1, q2 = c(s, o, m)
    assert q1.shape == (5,) and q2.shape == (5,)
    e = (c.q1.embed(m), c.q2.embed(m))
    assert torch.allclose(c.q_min(s, o, emb=e), torch.minimum(q1, q2))
    feats = option_features(torch.randn(5, 32, 4), (0, 2))
    assert feats.shape == (5, 20)


def test_in_option_return_discounts_and_scales():
    r = torch.tensor([[-1.0, -1.0, 0.0], [1.0, 0.0, 1.0]])
    g = 0.9
    out = in_option_return(r, g)
    assert torch.allclose(out, torch.tensor([(-1 - 0.9) * 0.1, (1 + 0.81) * 0.1]))


def _reference_sample(d, cond, noise):
    """The DDPM posterior loop written plainly through ``eps`` (what ``sample`` must reproduce exactly)."""
    x = noise[d.n_steps]
    for i in reversed(range(d.n_steps)):
        t = torch.full((len(cond),), i, dtype=torch.long)
        out = d.eps(x, cond, t)
        ab, ab_prev, beta = d.abar[i], d.abar_prev[i], d.betas[i]
        x0 = out if d.predict == "x0" else (x - (1 - ab).sqrt() * out) / ab.sqrt()
        x0 = x0.clamp(-6, 6)
        mean = (ab_prev.sqrt() * beta / (1 - ab)) * x0 + ((1 - beta).sqrt() * (1 - ab_prev) / (1 - ab)) * x
        x = mean + (beta * (1 - ab_prev) / (1 - ab)).sqrt() * noise[i] if i > 0 else mean
    return x


@pytest.mark.parametrize("predict", ["x0", "eps"])
def test_fast_sampler_equals_the_plain_loop_bit_for_bit(predict):
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=32, n_layers=3, n_steps=6, predict=predict).eval()
    cond = torch.randn(5, 4)
    noise = torch.randn(7, 5, 48, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = _reference_sample(d, cond, noise)
    assert torch.equal(d.sample(cond, noise=noise), ref)


def test_bfloat16_sampling_stays_close_to_float32_and_is_deterministic():
    """``plan.sample_dtype=bfloat16`` runs the denoiser network in bfloat16 (the posterior in float32):
    the same noise gives nearly the same trajectories, and the same ones every call."""
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=64, n_layers=3, n_steps=6).eval()
    cond = torch.randn(16, 4)
    noise = torch.randn(7, 16, 48, generator=torch.Generator().manual_seed(1))
    ref = d.sample(cond, noise=noise)
    a = d.sample(cond, noise=noise, net_dtype=torch.bfloat16)
    b = d.sample(cond, noise=noise, net_dtype=torch.bfloat16)
    assert a.dtype == torch.float32 and torch.equal(a, b)
    assert not torch.equal(a, ref)                       # it really ran in another precision
    assert (a - ref).abs().mean() < 0.05 * ref.abs().mean()
    # the cached bfloat16 weights follow a change of the float32 ones
    with torch.no_grad():
        d.net[0].weight.mul_(0.5)
    assert not torch.equal(d.sample(cond, noise=noise, net_dtype=torch.bfloat16), a)


def test_sample_dtype_setting_is_validated_and_resolved():
    from planner_server.devices import resolve_dtype
    from planner_server.methods.mstt.config import PlanConfig

    with pytest.raises(ValueError, match="sample_dtype"):
        PlanConfig(sample_dtype="float16").validate()
    assert resolve_dtype("float32", "cpu") is None
    assert resolve_dtype("bfloat16", "cpu") is torch.bfloat16
    assert resolve_dtype("auto", "cuda") is torch.bfloat16
    assert resolve_dtype("auto", "cpu") in (None, torch.bfloat16)
    assert resolve_dtype("int8", "cpu") is torch.qint8
    with pytest.raises(ValueError, match="CPU only"):
        resolve_dtype("int8", "cuda")


def test_product_gflops_counts_the_products_it_times(monkeypatch):
    """``devices.product_gflops`` (the host-speed line of the benchmarks) on a clock that advances
    exactly 1 ms per product: a 100 x 100 x 100 product then reads as 2 GFLOPS (2 * 100^3 flop per
    millisecond), whatever the number of weights and repetitions; the real product gives a
    positive finite figure."""
    import math
    import time as _time

    import planner_server.devices as devices

    real = devices.product_gflops(rows=32, width=32, n_weights=2, seconds=0.01)
    assert math.isfinite(real) and real > 0
    clock = [0.0]

    def mm(a, b):
        assert a.shape == (100, 100) and b.shape == (100, 100)
        clock[0] += 1e-3

    monkeypatch.setattr(torch, "mm", mm)
    monkeypatch.setattr(_time, "perf_counter", lambda: clock[0])
    for n_weights, seconds in ((3, 0.05), (1, 0.2)):
        assert devices.product_gflops(rows=100, width=100, n_weights=n_weights, seconds=seconds) == pytest.approx(2.0)


@pytest.mark.parametrize("fast", [True, False])
def test_auto_int8_is_bfloat16_where_fast_and_int8_on_other_cpus(monkeypatch, fast):
    """``plan.sample_dtype=auto_int8``: bfloat16 where the hardware runs it fast (as ``auto``), else
    int8 on a CPU and float32 on other devices; training dtypes do not take either int8 value."""
    import planner_server.devices as devices
    from planner_server.components.training import train_dtype

    monkeypatch.setattr(devices, "fast_bfloat16", lambda device: fast)
    assert devices.resolve_dtype("auto_int8", "cpu") is (torch.bfloat16 if fast else torch.qint8)
    assert devices.resolve_dtype("auto", "cpu") is (torch.bfloat16 if fast else None)
    for name in ("int8", "auto_int8"):
        with pytest.raises(ValueError, match="float32, bfloat16 or auto"):
            train_dtype(name, "diffuser.train_dtype")


def test_strided_sampling_schedule():
    """``steps`` < n_steps visits that many trained timesteps (0 and n_steps - 1 among them) by the DDPM
    posterior between them; with every step its coefficients are the trained chain's."""
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=32, n_layers=3, n_steps=16).eval()
    assert d.sample_timesteps(16) == list(range(16))
    taus = d.sample_timesteps(8)
    assert len(taus) == 8 and taus[0] == 0 and taus[-1] == 15 and taus == sorted(set(taus))
    with pytest.raises(ValueError, match="sampling steps"):
        d.sample_timesteps(17)
    full = d._schedule("cpu", 16)[1]
    # the general pair formula (abar_prev = abar of the previous visited step) gives the same chain
    for i, step in enumerate(full):
        ab = d.abar[i]
        ab_prev = d.abar[i - 1] if i > 0 else torch.ones(())
        beta = 1 - ab / ab_prev
        assert torch.allclose(step[2], ab_prev.sqrt() * beta / (1 - ab), atol=1e-6)
        assert torch.allclose(step[3], (ab / ab_prev).sqrt() * (1 - ab_prev) / (1 - ab), atol=1e-6)
        assert torch.allclose(step[4], (beta * (1 - ab_prev) / (1 - ab)).sqrt(), atol=1e-6)
    # the last step of a strided chain lands on the clean trajectory: x = the x0 prediction
    last = d._schedule("cpu", 8)[1][0]
    assert float(last[3]) == pytest.approx(0.0, abs=1e-7) and float(last[4]) == pytest.approx(0.0, abs=1e-7)
    cond = torch.randn(6, 4)
    noise = torch.randn(9, 6, 48, generator=torch.Generator().manual_seed(2))
    a = d.sample(cond, noise=noise, steps=8)
    assert a.shape == (6, 48) and torch.isfinite(a).all() and torch.equal(a, d.sample(cond, noise=noise, steps=8))
    with pytest.raises(ValueError, match="noise has shape"):
        d.sample(cond, noise=noise, steps=16)


def test_ddim_sampler_is_deterministic_given_its_start_and_lands_on_x0():
    """``sampler="ddim"``: one draw per row (x_T), the eta = 0 update (sigma 0), and the last step
    lands on the x0 prediction; with every trained step it is a different chain from DDPM's."""
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=32, n_layers=3, n_steps=16).eval()
    assert d.noise_slices(16, "ddim") == 1 and d.noise_slices(8, "ddpm") == 9
    with pytest.raises(ValueError, match="sampler"):
        d.noise_slices(8, "euler")
    tembs, coefs = d._schedule("cpu", 16, "ddim")
    assert len(tembs) == len(coefs) == 16
    for i, (sqrt_ab, sqrt_1m_ab, c_x0, c_x, sigma) in enumerate(coefs):
        ab = d.abar[i]
        ab_s = d.abar[i - 1] if i > 0 else torch.ones(())
        assert float(sigma) == 0.0
        # x_s = sqrt(ab_s) x0 + sqrt(1 - ab_s) eps_hat, eps_hat = (x_t - sqrt(ab_t) x0) / sqrt(1 - ab_t)
        assert torch.allclose(c_x, ((1 - ab_s) / (1 - ab)).sqrt(), atol=1e-6)
        assert torch.allclose(c_x0 + sqrt_ab * c_x, ab_s.sqrt(), atol=1e-6)
    assert float(coefs[0][3]) == 0.0 and float(coefs[0][2]) == pytest.approx(1.0)
    cond = torch.randn(6, 4)
    x_t = torch.randn(1, 6, 48, generator=torch.Generator().manual_seed(3))
    a = d.sample(cond, noise=x_t, sampler="ddim")
    assert torch.equal(a, d.sample(cond, noise=x_t, sampler="ddim", steps=16))
    # the chain written out through ``eps``: the same numbers up to float rounding
    x = x_t[0]
    for i in reversed(range(16)):
        x0 = d.eps(x, cond, torch.full((6,), i, dtype=torch.long)).clamp(-6, 6)
        ab, ab_s = d.abar[i], (d.abar[i - 1] if i > 0 else torch.ones(()))
        x = ab_s.sqrt() * x0 + (1 - ab_s).sqrt() * (x - ab.sqrt() * x0) / (1 - ab).sqrt()
    assert torch.allclose(a, x, atol=1e-5)
    with pytest.raises(ValueError, match="noise has shape"):
        d.sample(cond, noise=torch.randn(17, 6, 48), sampler="ddim")
    # fewer steps are allowed and deterministic too
    b = d.sample(cond, noise=x_t, sampler="ddim", steps=6)
    assert torch.isfinite(b).all() and torch.equal(b, d.sample(cond, noise=x_t, sampler="ddim", steps=6))


def test_prepacked_bfloat16_sampling_equals_plain_linear_bit_for_bit():
    """On a CPU with native bfloat16 the denoiser's weights are prepacked for oneDNN: the same
    numbers as ``F.linear`` on the plain bfloat16 weights, through the scripted loop and in Python."""
    from planner_server.methods.mstt.models import diffuser as dm

    assert dm._chain.scripted
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=64, n_layers=3, n_steps=6).eval()
    w, b, packed = d._layers(torch.bfloat16, rows=16)
    if not packed:
        pytest.skip("this CPU / torch has no native bfloat16 oneDNN path")
    plain_w = [m.weight.detach().bfloat16() for m in d.net if isinstance(m, torch.nn.Linear)]
    tembs, coefs = d._schedule("cpu", 6)
    for rows in (1, 16, 37):        # any batch size, not only the one the packing was tuned for
        cond = torch.randn(rows, 4)
        noise = torch.randn(7, rows, 48, generator=torch.Generator().manual_seed(rows))
        got = d.sample(cond, noise=noise, net_dtype=torch.bfloat16)
        ref = dm._chain_impl(noise[-1], cond, noise, tembs, coefs, plain_w, b, True, False, True)
        assert torch.equal(got, ref)
        assert torch.equal(dm._chain_impl(noise[-1], cond, noise, tembs, coefs, w, b, True, True, True), ref)


def test_grouped_critic_equals_the_repeated_rows():
    torch.manual_seed(0)
    c = MaskedCritic(state_dim=4, option_dim=10, codebook_size=16, hidden=32, n_layers=3, mask_emb=8).eval()
    s, opt = torch.randn(3, 4), torch.randn(3 * 7, 10)
    mask = (torch.rand(3, 16) < 0.4).float()
    emb = (c.q1.embed(mask), c.q2.embed(mask))
    with torch.no_grad():
        ref = c.q_min(s.repeat_interleave(7, 0), opt, emb=(emb[0].repeat_interleave(7, 0), emb[1].repeat_interleave(7, 0)))
        got = c.q_min_grouped(s, opt, emb)
    assert got.shape == (21,) and torch.allclose(got, ref, atol=1e-6)
    # any subset of the options, each with its state's index (the planner's feasible candidates)
    pick = torch.tensor([0, 3, 8, 9, 20])
    with torch.no_grad():
        sub = c.q_min_grouped(s, opt[pick], emb, group=pick // 7)
    assert torch.allclose(sub, ref[pick], atol=1e-6)


def test_sample_steps_setting_is_validated():
    from planner_server.methods.mstt.config import MSTTConfig, PlanConfig

    with pytest.raises(ValueError, match="sample_steps"):
        PlanConfig(sample_steps=-1).validate()
    cfg = MSTTConfig()
    cfg.plan.sample_steps = cfg.diffuser.n_steps + 1
    with pytest.raises(ValueError, match="must not exceed the trained diffuser.n_steps"):
        cfg.validate()


def test_int8_sampling_is_close_to_float32_and_follows_the_weights():
    """``plan.sample_dtype=int8``: the same chain with the network's linears dynamically quantized.
    Not the same numbers, but close to float32's (a few per cent of the samples' spread), for both
    samplers; its quantized copy is rebuilt when the weights change."""
    torch.manual_seed(0)
    d = OptionDiffuser(horizon=8, obs_dim=4, act_dim=2, hidden=64, n_layers=3, n_steps=6).eval()
    cond = torch.randn(256, 4)
    for sampler in ("ddim", "ddpm"):
        noise = torch.randn(d.noise_slices(3, sampler), 256, d.x_dim)
        f = d.sample(cond, noise=noise, steps=3, sampler=sampler)
        q = d.sample(cond, noise=noise, steps=3, sampler=sampler, net_dtype=torch.qint8)
        assert q.shape == f.shape and torch.isfinite(q).all() and not torch.equal(q, f)
        assert (q - f).abs().mean() < 0.05 * f.std()
    with torch.no_grad():
        for p_ in d.net.parameters():
            p_.mul_(0.5)
    noise = torch.randn(1, 256, d.x_dim)
    f2 = d.sample(cond, noise=noise, steps=1, sampler="ddim")
    q2 = d.sample(cond, noise=noise, steps=1, sampler="ddim", net_dtype=torch.qint8)
    assert (q2 - f2).abs().mean() < 0.05 * f2.std()


def test_int8_is_a_plan_setting_of_the_shipped_fetch_planner():
    from planner_server.methods import embedded_artifacts, load_planner
    from sim_client.demos import builtin_demo

    folder = next(p for p in embedded_artifacts() if p.name == "fetch")
    pl = load_planner(folder, {"sample_dtype": "int8"})
    assert pl.info().to_dict()["sample_dtype"] == "int8"
    ctx = pl.encode_demo(builtin_demo("fetch", "Target"))
    state = pl.obs_norm.mean.cpu().numpy()
    out = pl.plan(state, ctx, seed=3)
    assert out["observations"].shape == (pl.spec.horizon, pl.spec.state_dim) and out["n_feasible"] > 0
    # the shipped setting, auto_int8: bfloat16 where it is native, int8 on other CPUs
    from planner_server.devices import fast_bfloat16

    assert load_planner(folder).info().to_dict()["sample_dtype"] == ("bfloat16" if fast_bfloat16("cpu") else "int8")
    with pytest.raises(Exception, match="sample_dtype"):
        load_planner(folder, {"sample_dtype": "int4"})


@pytest.mark.parametrize("act", [torch.nn.SiLU, torch.nn.ReLU])
def test_linear_stack_runs_an_mlp_bit_for_bit(act):
    """The planner's hot path calls an mlp's layers without their modules: the same numbers and
    the same gradients; a network of other modules is refused (None), so callers keep the modules."""
    from planner_server.components.nn import linear_stack, mlp, run_linear_stack

    torch.manual_seed(0)
    net = mlp(6, 16, 3, n_layers=4, act=act)
    x = torch.randn(9, 6, requires_grad=True)
    layers = linear_stack(net)
    assert [a is not None for a, _, _ in layers] == [False, True, True, True]
    got, ref = run_linear_stack(layers, x), net(x)
    assert torch.equal(got, ref)
    g1 = torch.autograd.grad(got.sum(), [x, net[0].weight])
    g2 = torch.autograd.grad(ref.sum(), [x, net[0].weight])
    assert all(torch.equal(a, b) for a, b in zip(g1, g2))
    assert linear_stack(list(net)[1:]) is not None            # a tail that starts with its activation
    assert linear_stack(torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.LayerNorm(2))) is None
    assert linear_stack(torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.SiLU())) is None


def test_the_planners_kept_weights_follow_the_critic():
    """What the planner keeps between decisions (the mask embeddings per demo, the critic's split
    first layer) is dropped when the critic's weights change: a planner whose critic changes after
    it planned gives what a fresh planner with that critic gives."""
    from planner_server.methods import embedded_artifacts, load_planner
    from sim_client.demos import builtin_demo

    folder = next(p for p in embedded_artifacts() if p.name == "maze2d")
    used, fresh = load_planner(folder), load_planner(folder)
    demo = builtin_demo("maze2d", used.spec.targets[0])
    state = np.zeros(used.spec.state_dim, np.float32)
    state[: used.spec.skill_dim] = demo[0]
    before = used.plan(state, used.encode_demo(demo), seed=4)
    for pl in (used, fresh):        # new storage (as loading other weights or moving devices gives)
        for p_ in pl.critic.parameters():
            p_.data = p_.data * 0.5
    after = used.plan(state, used.encode_demo(demo), seed=4)
    ref = fresh.plan(state, fresh.encode_demo(demo), seed=4)
    assert after["q"] == ref["q"] and after["token"] == ref["token"]
    assert np.array_equal(after["observations"], ref["observations"])
    assert after["q"] != before["q"]
