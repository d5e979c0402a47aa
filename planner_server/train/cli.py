"""``mstt-train``: tokenizer -> diffuser -> critic from an offline dataset, into an artifact folder.

Stages write their weights into a work folder (``OUT.work`` by default: logs, checkpoints, stage
outputs), so a stage can be re-run alone (``--only critic``) and an interrupted run resumes
(``--resume``). The artifact folder is assembled at the end, atomically.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from planner_server import artifacts as art
from planner_server.config import MSTTConfig, preset
from planner_server.normalize import Normalizer
from shared.dataset import load_offline
from shared.specs import get_spec

STAGES = ("tokenizer", "diffuser", "critic")


def _prefixed(prefix, sd):
    return {f"{prefix}.{k}": v for k, v in sd.items()}


def _sub(t, prefix):
    return {k[len(prefix) + 1:]: v for k, v in t.items() if k.startswith(prefix + ".")}


def run(args) -> dict:
    torch.set_num_threads(max(1, args.threads))
    spec = get_spec(args.env)
    if args.config:
        cfg = MSTTConfig.from_dict(json.loads(Path(args.config).read_text()))
    else:
        cfg = preset(args.env, "tiny" if args.tiny else "full")
    cfg.seed = args.seed
    for override in args.set or []:
        key, _, val = override.partition("=")
        part, _, field = key.partition(".")
        obj = getattr(cfg, part)
        cur = getattr(obj, field)
        setattr(obj, field, type(cur)(json.loads(val)) if not isinstance(cur, str) else val)
    cfg.validate()
    out = Path(args.out)
    work = Path(args.work) if args.work else out.with_name(out.name + ".work")
    work.mkdir(parents=True, exist_ok=True)
    show = not args.quiet
    t_all = time.perf_counter()
    data = load_offline(args.data)
    from planner_server.train.common import Windows

    win = Windows.from_data(data, spec, cfg.horizon)
    timings, stats = {}, {}
    stages = [] if args.assemble else [args.only] if args.only else list(STAGES)

    def done(name):
        return (work / f"stage_{name}.safetensors").is_file()

    if args.assemble:
        missing = [n for n in STAGES if not done(n)]
        if missing:
            raise ValueError(f"--assemble: {work} has no finished {', '.join(missing)} stage")

    # --- tokenizer -----------------------------------------------------------------------------
    from planner_server.train.tokenizer import build_tokenizer, code_error_table, encode_all, train_tokenizer

    if "tokenizer" in stages or not done("tokenizer"):
        t0 = time.perf_counter()
        tok, tok_norm, st = train_tokenizer(win, cfg.tokenizer, cfg.seed, work, args.resume, show)
        save_file({**_prefixed("model", tok.state_dict()), **tok_norm.state_dict("norm.skill")},
                  str(work / "stage_tokenizer.safetensors"))
        timings["tokenizer_s"] = round(time.perf_counter() - t0, 1)
        (work / "stage_tokenizer.json").write_text(json.dumps({**st, "seconds": timings["tokenizer_s"]}))
    tt = load_file(str(work / "stage_tokenizer.safetensors"))
    tok = build_tokenizer(cfg.tokenizer, cfg.horizon, spec.skill_dim)
    tok.load_state_dict(_sub(tt, "model"))
    tok.eval()
    tok_norm = Normalizer.from_state(tt, "norm.skill")
    stats["tokenizer"] = json.loads((work / "stage_tokenizer.json").read_text())

    # --- diffuser ------------------------------------------------------------------------------
    from planner_server.train.diffuser import train_diffuser

    if "diffuser" in stages or not done("diffuser"):
        t0 = time.perf_counter()
        dif, obs_norm, codec, st = train_diffuser(win, cfg.diffuser, cfg.seed, work, args.resume, show)
        save_file({**_prefixed("model", dif.state_dict()), **obs_norm.state_dict("norm.obs"),
                   **codec.state_dict("norm.traj")}, str(work / "stage_diffuser.safetensors"))
        timings["diffuser_s"] = round(time.perf_counter() - t0, 1)
        (work / "stage_diffuser.json").write_text(json.dumps({**st, "seconds": timings["diffuser_s"]}))
    dt = load_file(str(work / "stage_diffuser.safetensors"))
    obs_norm = Normalizer.from_state(dt, "norm.obs")
    stats["diffuser"] = json.loads((work / "stage_diffuser.json").read_text())

    # --- critic --------------------------------------------------------------------------------
    from planner_server.train.critic import train_critic

    if "critic" in stages or not done("critic"):
        t0 = time.perf_counter()
        tokens = encode_all(tok, win, tok_norm)
        critic, st = train_critic(win, tokens, tok.codebook_size, obs_norm, cfg.critic, spec.gamma, cfg.seed,
                                  work, args.resume, show, stay_fn=stay_function(tok, tok_norm, cfg, spec))
        option_dim = critic.q1.net[0].in_features - spec.state_dim - cfg.critic.mask_emb
        save_file(_prefixed("model", critic.state_dict()), str(work / "stage_critic.safetensors"))
        timings["critic_s"] = round(time.perf_counter() - t0, 1)
        (work / "stage_critic.json").write_text(json.dumps({**st, "seconds": timings["critic_s"],
                                                            "option_dim": option_dim}))
    ct = load_file(str(work / "stage_critic.safetensors"))
    stats["critic"] = json.loads((work / "stage_critic.json").read_text())

    config = {"mstt": cfg.to_dict(), "spec": spec.to_dict(), "data_speed": stats["tokenizer"]["data_speed"],
              "critic_option_dim": stats["critic"]["option_dim"],
              "code_error": code_error_table(tok, win, tok_norm), "reward_max": stats["critic"].get("reward_max")}
    art.write_artifacts(out, config, {"tokenizer": tt, "diffuser": dt, "critic": ct},
                        extra_json={"train_stats": stats},
                        manifest_extra={"seed": cfg.seed, "dataset_id": data.meta.get("dataset_id"),
                                        "dataset_sha256": data.meta.get("content_sha256"),
                                        "dataset_path": str(Path(args.data).resolve()),
                                        "env": spec.name})
    summary = {"out": str(out), "timings": timings, "total_s": round(time.perf_counter() - t_all, 1),
               "tokenizer": {k: stats["tokenizer"].get(k) for k in ("codebook_used", "perplexity", "recon_mse")},
               "critic": {k: stats["critic"].get(k) for k in ("holdout_masked_bellman_loss", "final_train_loss")}}
    return summary


def stay_function(tok, tok_norm, cfg: MSTTConfig, spec):
    """(B, skill_dim) raw points -> (B, L) bool: the planner's stay codes (``Planner.stay_tokens``)."""
    from planner_server.models.tokenizer import stay_codes

    traj = tok_norm.inverse(tok.code_trajectories())
    radius = cfg.plan.stay_radius or spec.goal_radius

    def fn(points):
        codes = stay_codes(traj, points, radius)
        codes[torch.arange(len(points)), tok.rest_tokens(tok_norm(points))] = True
        return codes
    return fn


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mstt-train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="maze2d", choices=["maze2d", "fetch"])
    p.add_argument("--data", required=True, help="dataset folder from 'sim-client collect'")
    p.add_argument("--out", required=True, help="artifact folder to write")
    p.add_argument("--work", help="logs, checkpoints and stage outputs (default OUT.work)")
    p.add_argument("--only", choices=STAGES, help="(re)train one component; the others come from the work folder")
    p.add_argument("--resume", action="store_true", help="resume interrupted stages from their checkpoints")
    p.add_argument("--assemble", action="store_true",
                   help="train nothing: rebuild the artifact folder from the work folder's finished stages "
                        "(e.g. after changing a plan.* setting)")
    p.add_argument("--tiny", action="store_true", help="tiny configuration (tests: seconds)")
    p.add_argument("--config", help="a JSON config (MSTTConfig.to_dict() layout) instead of a preset")
    p.add_argument("--set", action="append", metavar="PART.FIELD=VALUE",
                   help="override one config field, e.g. --set critic.steps=2000")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: two spinning OpenMP pools on 2 shared cores are far slower)")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        summary = run(args)
    except (ValueError, FileNotFoundError, art.ArtifactError) as e:
        print(f"mstt-train: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
