"""MSTT's training pipeline (``mstt-train --method mstt``): tokenizer -> diffuser -> critic from an
offline dataset, into an artifact folder.

Stages write their weights into a work folder (``OUT.work`` by default: logs, checkpoints, stage
outputs), so a stage can be re-run alone (``--only critic``) and an interrupted run resumes
(``--resume``). The artifact folder is assembled at the end, atomically.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from planner_server import artifacts as art
from planner_server.methods.mstt.config import MSTTConfig, preset
from planner_server.artifacts import prefixed
from planner_server.methods.mstt.models import load_components
from shared.overrides import apply_overrides

STAGES = ("tokenizer", "diffuser", "critic")
# trained when asked (--only distill) or when the config samples with it (plan.sampler=distilled)
OPTIONAL_STAGES = ("distill",)


def make_config(args, spec, world_preset) -> MSTTConfig:
    """The run's configuration: ``--config FILE``, the config of ``--from`` 's artifact folder, or the
    world's preset (``--tiny``), then ``--set``."""
    src = getattr(args, "from_artifacts", None)
    if args.config or src:
        d = json.loads(Path(args.config).read_text()) if args.config else art.load_config(src).get("mstt")
        if not isinstance(d, dict):
            raise ValueError(f"--from {src}: not an MSTT artifact folder (its config.json has no 'mstt' section)")
        cfg = MSTTConfig.from_dict(d)
        if args.overrides:
            cfg = MSTTConfig.from_dict(apply_overrides(cfg.to_dict(), args.overrides, "mstt config"))
    else:
        cfg = preset(spec, world_preset, "tiny" if args.tiny else "full", args.overrides)
    cfg.seed = args.seed
    return cfg.validate()


def train(args, spec, data, world_preset=None) -> dict:
    """``mstt-train --method mstt``: tokenizer -> diffuser -> critic, then the artifact folder."""
    cfg = make_config(args, spec, world_preset)
    out = Path(args.out)
    work = Path(args.work) if args.work else out.with_name(out.name + ".work")
    work.mkdir(parents=True, exist_ok=True)
    show = not args.quiet
    device = getattr(args, "device", "cpu")
    t_all = time.perf_counter()
    from planner_server.methods.mstt.train.common import Windows

    win = Windows.from_data(data, spec, cfg.horizon)
    if getattr(args, "from_artifacts", None):
        seed_work(Path(args.from_artifacts), work, spec)
    timings, stats = {}, {}
    stages = [] if args.assemble else [args.only] if args.only else list(STAGES) + (
        ["distill"] if cfg.plan.sampler == "distilled" else [])

    def done(name):
        return (work / f"stage_{name}.safetensors").is_file()

    if args.assemble:
        missing = [n for n in STAGES if not done(n)]
        if missing:
            raise ValueError(f"--assemble: {work} has no finished {', '.join(missing)} stage")

    # --- tokenizer -----------------------------------------------------------------------------
    from planner_server.methods.mstt.train.tokenizer import code_error_table, encode_all, train_tokenizer

    if "tokenizer" in stages or not done("tokenizer"):
        t0, c0 = time.perf_counter(), time.process_time()
        tok, tok_norm, st = train_tokenizer(win, cfg.tokenizer, cfg.seed, work, args.resume, show, device)
        save_file({**prefixed("model", tok.state_dict()), **tok_norm.state_dict("norm.skill")},
                  str(work / "stage_tokenizer.safetensors"))
        timings["tokenizer_s"] = round(time.perf_counter() - t0, 1)
        timings["tokenizer_cpu_s"] = round(time.process_time() - c0, 1)
        (work / "stage_tokenizer.json").write_text(json.dumps({**st, "seconds": timings["tokenizer_s"],
                                                               "cpu_seconds": timings["tokenizer_cpu_s"]}))
    tt = load_file(str(work / "stage_tokenizer.safetensors"))
    loaded = load_components(cfg, spec, {"tokenizer": tt}, where=str(work))
    tok, tok_norm = loaded.tokenizer, loaded.tok_norm
    stats["tokenizer"] = json.loads((work / "stage_tokenizer.json").read_text())

    # --- diffuser ------------------------------------------------------------------------------
    from planner_server.methods.mstt.train.diffuser import train_diffuser

    if "diffuser" in stages or not done("diffuser"):
        t0, c0 = time.perf_counter(), time.process_time()
        dif, obs_norm, codec, st = train_diffuser(win, cfg.diffuser, cfg.seed, work, args.resume, show, device)
        save_file({**prefixed("model", dif.state_dict()), **obs_norm.state_dict("norm.obs"),
                   **codec.state_dict("norm.traj")}, str(work / "stage_diffuser.safetensors"))
        timings["diffuser_s"] = round(time.perf_counter() - t0, 1)
        timings["diffuser_cpu_s"] = round(time.process_time() - c0, 1)
        (work / "stage_diffuser.json").write_text(json.dumps({**st, "seconds": timings["diffuser_s"],
                                                              "cpu_seconds": timings["diffuser_cpu_s"]}))
    dt = load_file(str(work / "stage_diffuser.safetensors"))
    obs_norm = load_components(cfg, spec, {"diffuser": dt}, where=str(work)).obs_norm
    stats["diffuser"] = json.loads((work / "stage_diffuser.json").read_text())

    # --- distill beside the critic (--jobs 2): the student needs only the diffuser stage ------
    from planner_server.methods.mstt.train.distill import student_mismatch

    why_not = student_mismatch(cfg, work) if done("distill") else "there is none"
    train_student = "distill" in stages or (cfg.plan.sampler == "distilled" and bool(why_not))
    if args.assemble and train_student:
        raise ValueError(f"--assemble: plan.sampler=distilled, but {work} holds no student of its diffuser "
                         f"stage for this config ({why_not}): run 'mstt-train --only distill' first")
    child, t_par = None, time.perf_counter()
    if (train_student and getattr(args, "jobs", 1) >= 2 and ("critic" in stages or not done("critic"))
            and getattr(args, "data", None)):
        child = start_distill_process(args, spec, cfg, work, device)
        if show:
            print(f"mstt-train: the distill stage runs in a second process (--jobs {args.jobs}), "
                  f"beside the critic; its progress is in {work / 'distill_log.csv'}", file=sys.stderr)

    # --- critic --------------------------------------------------------------------------------
    from planner_server.methods.mstt.train.critic import train_critic

    try:
        if "critic" in stages or not done("critic"):
            t0, c0 = time.perf_counter(), time.process_time()
            tokens = encode_all(tok, win, tok_norm)
            critic, st = train_critic(win, tokens, tok.codebook_size, obs_norm, cfg.critic, spec.gamma, cfg.seed,
                                      work, args.resume, show, stay_fn=stay_function(tok, tok_norm, cfg, spec),
                                      device=device)
            goal_dim = spec.goal_dim if cfg.critic.goal_conditioned else 0
            option_dim = critic.q1.net[0].in_features - spec.state_dim - goal_dim - cfg.critic.mask_emb
            save_file(prefixed("model", critic.state_dict()), str(work / "stage_critic.safetensors"))
            timings["critic_s"] = round(time.perf_counter() - t0, 1)
            timings["critic_cpu_s"] = round(time.process_time() - c0, 1)
            (work / "stage_critic.json").write_text(json.dumps({**st, "seconds": timings["critic_s"],
                                                                "cpu_seconds": timings["critic_cpu_s"],
                                                                "option_dim": option_dim}))
        ct = load_file(str(work / "stage_critic.safetensors"))
        stats["critic"] = json.loads((work / "stage_critic.json").read_text())
        trained_gc = bool(stats["critic"].get("goal_conditioned", False))
        if trained_gc != bool(cfg.critic.goal_conditioned):
            raise ValueError(f"{work}: its critic stage was trained with critic.goal_conditioned={str(trained_gc).lower()}, "
                             f"this configuration says {str(cfg.critic.goal_conditioned).lower()}: retrain it "
                             f"(--only critic) or --set critic.goal_conditioned={str(trained_gc).lower()}")
    except BaseException:
        if child is not None:        # the critic failed: the student's process goes with it
            child.terminate()
            child.join()
        raise

    # --- distill (optional): the few-step student of the diffuser ------------------------------
    if child is not None:
        child.join()
        if child.exitcode != 0:
            raise ValueError(f"the distill stage's process failed (exit code {child.exitcode}; its error is "
                             f"printed above): rerun with --jobs 1, or 'mstt-train --only distill'")
        st = json.loads((work / "stage_distill.json").read_text())
        timings["critic_and_distill_s"] = round(time.perf_counter() - t_par, 1)
    elif train_student:
        st = distill_stage(cfg, spec, win, dt, obs_norm, work, args.resume, show, device)
    if train_student:
        timings["distill_s"], timings["distill_cpu_s"] = st["seconds"], st["cpu_seconds"]
        why_not = None
    tensors = {"tokenizer": tt, "diffuser": dt, "critic": ct}
    if not why_not:                  # a student of this diffuser stage, of this config's shape
        stats["distill"] = json.loads((work / "stage_distill.json").read_text())
        tensors["student"] = load_file(str(work / "stage_distill.safetensors"))

    config = {"method": "mstt", "mstt": cfg.to_dict(), "spec": spec.to_dict(), "data_speed": stats["tokenizer"]["data_speed"],
              "critic_option_dim": stats["critic"]["option_dim"],
              "code_error": code_error_table(tok, win, tok_norm), "reward_max": stats["critic"].get("reward_max")}
    art.write_artifacts(out, config, tensors,
                        extra_json={"train_stats": stats},
                        manifest_extra={"seed": cfg.seed, "dataset_id": data.meta.get("dataset_id"),
                                        "dataset_sha256": data.meta.get("content_sha256"),
                                        "env": spec.name})
    summary = {"out": str(out), "device": device, "timings": timings, "total_s": round(time.perf_counter() - t_all, 1),
               "tokenizer": {k: stats["tokenizer"].get(k) for k in ("codebook_used", "perplexity", "recon_mse")},
               "critic": {k: stats["critic"].get(k) for k in ("holdout_masked_bellman_loss", "final_train_loss")}}
    if "distill" in stats:
        summary["distill"] = {k: stats["distill"].get(k) for k in ("student_steps", "holdout_mse",
                                                                   "teacher_same_steps_mse")}
    return summary


def distill_stage(cfg: MSTTConfig, spec, win, diffuser_tensors: dict, obs_norm, work: Path, resume: bool,
                  show: bool, device: str) -> dict:
    """Train the few-step student of the work folder's diffuser stage and write ``stage_distill.*``;
    returns the stage's statistics (with its wall and CPU seconds)."""
    from planner_server.methods.mstt.train.distill import student_identity, train_distill

    t0, c0 = time.perf_counter(), time.process_time()
    teacher = load_components(cfg, spec, {"diffuser": diffuser_tensors}, where=str(work)).diffuser
    student, st = train_distill(win, teacher, obs_norm, cfg, cfg.seed, work, resume, show, device)
    save_file(prefixed("model", student.state_dict()), str(work / "stage_distill.safetensors"))
    st = {**st, "seconds": round(time.perf_counter() - t0, 1), "cpu_seconds": round(time.process_time() - c0, 1),
          **student_identity(cfg, work)}
    (work / "stage_distill.json").write_text(json.dumps(st))
    return st


def _distill_process(data_path: str, spec_dict: dict, cfg_dict: dict, work: str, resume: bool, device: str,
                     threads: int) -> None:
    """The distill stage in a process of its own (``--jobs 2``): it reloads the dataset and the diffuser
    stage from disk, so nothing but these plain arguments crosses the process boundary."""
    from shared.dataset import load_offline
    from shared.specs import WorldSpec
    from planner_server.methods.mstt.train.common import Windows

    torch.set_num_threads(max(1, threads))
    spec = WorldSpec.from_dict(spec_dict)
    cfg = MSTTConfig.from_dict(cfg_dict).validate()
    win = Windows.from_data(load_offline(data_path), spec, cfg.horizon)
    work = Path(work)
    dt = load_file(str(work / "stage_diffuser.safetensors"))
    obs_norm = load_components(cfg, spec, {"diffuser": dt}, where=str(work)).obs_norm
    distill_stage(cfg, spec, win, dt, obs_norm, work, resume, False, device)


def start_distill_process(args, spec, cfg: MSTTConfig, work: Path, device: str):
    """Start :func:`_distill_process` (a fresh interpreter: ``spawn``, never a fork of this process's
    thread pools) and return it."""
    import multiprocessing as mp

    proc = mp.get_context("spawn").Process(
        target=_distill_process, name="mstt-distill",
        args=(str(args.data), spec.to_dict(), cfg.to_dict(), str(work), bool(args.resume), device,
              int(getattr(args, "threads", 1))))
    proc.start()
    return proc


def seed_work(src: Path, work: Path, spec) -> list:
    """``--from DIR``: the stages the work folder lacks, taken from a (verified) artifact folder of the
    same world (its tensors and its train_stats), so that ``--only distill`` or ``--assemble`` work
    on shipped weights without their original work folder. Returns the stages copied."""
    manifest = art.verify(src)
    cfg_all = art.load_config(src)
    if cfg_all.get("method", "mstt") != "mstt" or cfg_all.get("spec", {}).get("name") != spec.name:
        raise ValueError(f"--from {src}: holds {cfg_all.get('method')} artifacts of {cfg_all.get('spec', {}).get('name')!r}, "
                         f"not mstt of {spec.name!r}")
    stats = json.loads((src / "train_stats.json").read_text()) if (src / "train_stats.json").is_file() else {}
    copied = []
    pairs = [(n, n) for n in STAGES] + ([("distill", "student")] if "student.safetensors" in manifest["files"] else [])
    for stage, component in pairs:
        dst = work / f"stage_{stage}.safetensors"
        if dst.is_file():
            continue
        st = dict(stats.get(stage, {}))
        if stage == "critic":
            st.setdefault("option_dim", cfg_all["critic_option_dim"])
            st.setdefault("reward_max", cfg_all.get("reward_max"))
        if stage == "tokenizer":
            st.setdefault("data_speed", cfg_all["data_speed"])
        save_file(art.load_tensors(src, component), str(dst))
        (work / f"stage_{stage}.json").write_text(json.dumps(st))
        copied.append(stage)
    return copied


def stay_function(tok, tok_norm, cfg: MSTTConfig, spec):
    """(B, skill_dim) raw points -> (B, L) bool: the planner's stay codes (``Planner.stay_tokens``)."""
    from planner_server.components.tokenizer import stay_codes

    traj = tok_norm.inverse(tok.code_trajectories())
    radius = cfg.plan.stay_radius or spec.goal_radius

    def fn(points):
        codes = stay_codes(traj, points, radius)
        codes[torch.arange(len(points)), tok.rest_tokens(tok_norm(points))] = True
        return codes
    return fn


def default_jobs() -> int:
    """2 where this process may run on two or more cores (the critic and the student side by side), else 1."""
    import os

    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return 2 if n >= 2 else 1


def add_arguments(p) -> None:
    """MSTT's own ``mstt-train`` flags."""
    p.add_argument("--work", help="logs, checkpoints and stage outputs (default OUT.work)")
    p.add_argument("--only", choices=STAGES + OPTIONAL_STAGES,
                   help="(re)train one component; the others come from the work folder (distill: the "
                        "few-step student of the diffuser, for plan.sampler=distilled)")
    p.add_argument("--resume", action="store_true", help="resume interrupted stages from their checkpoints")
    p.add_argument("--jobs", type=int, default=default_jobs(), metavar="N",
                   help="processes for the stages that can run side by side: with 2, the few-step student "
                        "(distill) trains in a second process beside the critic (default: 2 where this "
                        "process may use 2 or more cores, else 1)")
    p.add_argument("--assemble", action="store_true",
                   help="train nothing: rebuild the artifact folder from the work folder's finished stages "
                        "(e.g. after changing a plan.* setting)")
    p.add_argument("--config", help="a JSON config (MSTTConfig.to_dict() layout) instead of the world's preset")
    p.add_argument("--from", dest="from_artifacts", metavar="DIR",
                   help="start from a trained artifact folder (e.g. the embedded one): its config instead of the "
                        "world's preset, and its weights for the stages the work folder lacks (then e.g. "
                        "--only distill trains a student of the shipped diffuser)")
