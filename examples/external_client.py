#!/usr/bin/env python3
"""A minimal MSTT planner client written from docs/protocol.md alone.

Dependencies: eclipse-zenoh, msgpack, numpy (nothing from this repository).

    python examples/external_client.py --connect tcp/127.0.0.1:7447 --env maze2d --steps 3
    python examples/external_client.py --publish-run my-run     # also publish the executed trajectory

It waits for a live planner (liveliness), reads the info handshake, sends a straight-line demo to
``/mask``, asks ``/plan`` for a few options (chaining each option's last observation as the next
state, a stand-in for a simulator), and can publish the result as a trajectory message that a
``sim-client record`` recorder will store.
"""
import argparse
import hashlib
import json
import sys
import time

import msgpack
import numpy as np
import zenoh

SCHEMA = 2
DTYPES = {"float32": "<f4", "float64": "<f8", "int32": "<i4", "int64": "<i8", "bool": "|b1"}


# -- arrays on the wire: {"__nd__": dtype, "shape": [...], "data": little-endian C-order bytes}
def nd(a):
    a = np.asarray(a)
    name = {"f4": "float32", "f8": "float64", "i4": "int32", "i8": "int64", "b1": "bool"}[a.dtype.str[1:]]
    return {"__nd__": name, "shape": list(a.shape), "data": np.ascontiguousarray(a, DTYPES[name]).tobytes()}


def _hook(d):
    if "__nd__" in d:
        return np.frombuffer(d["data"], DTYPES[d["__nd__"]]).reshape(d["shape"]).copy()
    return d


def _default(o):
    if isinstance(o, np.ndarray):
        return nd(o)
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot send {type(o).__name__}")


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True, default=_default)


def unpack(data):
    return msgpack.unpackb(data, raw=False, object_hook=_hook)


def canonical(obj):
    """Maps with sorted keys, arrays as their tagged maps (the checksum input)."""
    if isinstance(obj, np.ndarray):
        obj = nd(obj)
    if isinstance(obj, dict):
        return {k: canonical(obj[k]) for k in sorted(obj)}
    if isinstance(obj, list):
        return [canonical(v) for v in obj]
    return obj


class PlannerError(Exception):
    pass


def query(session, key, body=None, timeout=10.0):
    kw = {"consolidation": zenoh.ConsolidationMode.NONE, "timeout": timeout}
    if body is not None:
        kw["payload"] = pack(body)
    for reply in session.get(key, **kw):
        if reply.ok is not None:
            return unpack(reply.ok.payload.to_bytes())
        raw = reply.err.payload.to_bytes()
        try:
            err = msgpack.unpackb(raw, raw=False)
            raise PlannerError(f"[{err['code']}] {err['message']}")
        except (ValueError, TypeError, KeyError, msgpack.UnpackException):
            raise PlannerError(raw.decode("utf-8", "replace")) from None    # e.g. zenoh's "Timeout"
    raise PlannerError(f"no reply on {key}")


def zenoh_arguments(p):
    """The Zenoh flags every MSTT process takes (docs/deploy.md, "One CLI grammar"), written out
    here so this file needs nothing from the repository."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--config", metavar="FILE.json5", default=None,
                   help="a zenoh JSON5 config file as the base; the flags below override it (default: none)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to connect to (repeatable; default: tcp/127.0.0.1:7447 without --config)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="endpoint to listen on (repeatable; default: none)")
    g.add_argument("--mode", choices=("client", "peer", "router"), default=None,
                   help="zenoh mode (default: client, or the config file's)")
    g.add_argument("--scouting", action="store_true", default=None, help="turn multicast scouting on (default: off)")
    g.add_argument("--wait", type=float, default=30.0, metavar="SECONDS",
                   help="seconds to wait for a router and a live planner (default: 30)")
    g.add_argument("--prefix", default="mstt", help="key-expression prefix (default: mstt)")


def zenoh_config(args):
    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    if args.mode or not args.config:
        conf.insert_json5("mode", json.dumps(args.mode or "client"))
    if args.connect or not args.config:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect or ["tcp/127.0.0.1:7447"]))
    if args.listen or not args.config:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen or []))
    if args.scouting or not args.config:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(args.scouting)))
    conf.insert_json5("connect/timeout_ms", str(int(args.wait * 1000)))
    return conf


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="maze2d", help="the world to plan for (default: maze2d)")
    p.add_argument("--steps", type=int, default=3, help="options to ask for (default: 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first plan request (default: 0)")
    p.add_argument("--publish-run", default=None, help="publish the trajectory under this run id (default: none)")
    zenoh_arguments(p)
    args = p.parse_args(argv)

    session = zenoh.open(zenoh_config(args))
    base = f"{args.prefix}/planner/{args.env}"
    try:
        deadline = time.monotonic() + args.wait
        while not [r for r in session.liveliness().get(f"{base}/alive/*", timeout=2.0) if r.ok is not None]:
            if time.monotonic() > deadline:
                print(f"no live planner for {args.env} at {args.connect or args.config}", file=sys.stderr)
                return 1
            time.sleep(0.2)

        info = query(session, f"{base}/info")
        H, sd, ad = info["horizon"], info["state_dim"], info["action_dim"]
        a, b = info["skill_slice"]
        print(f"planner {info['server_id']}: env={info['env']} H={H} state_dim={sd} action_dim={ad} "
              f"skill_slice=[{a},{b}) L={info['codebook_size']} manifest={info['manifest_hash'][:12]}")

        lo, hi = np.array(info["spec"]["bounds_low"]), np.array(info["spec"]["bounds_high"])
        t = np.linspace(0.0, 1.0, 2 * H)[:, None]
        demo = lo + (hi - lo) * (0.3 + 0.4 * t)                     # (2H, skill_dim), inside the bounds
        m = query(session, f"{base}/mask", {"demo": demo})
        print(f"mask {m['mask_id'][:12]}: {len(m['feasible_tokens'])} feasible tokens from {m['n_windows']} windows")

        state = np.zeros(sd, np.float32)
        state[a:b] = demo[0]
        observations, actions = [state[None]], []
        for step in range(args.steps):
            out = query(session, f"{base}/plan", {"state": state, "mask_id": m["mask_id"], "seed": args.seed + step})
            print(f"step {step}: token={out['token']} q={out['q']} n_feasible={out['n_feasible']} "
                  f"fallback={out['fallback']} server_ms={out['timing']['server_ms']:.2f}")
            observations.append(out["observations"])
            actions.append(out["actions"])
            state = out["observations"][-1].astype(np.float32)

        if args.publish_run:
            run = f"{args.prefix}/sim/{args.env}/{args.publish_run}"

            def publish(key, kind, episode, demo_id, arrays, meta, seq):
                sha = hashlib.sha256(pack(canonical({"arrays": arrays, "meta": meta}))).hexdigest()
                msg = {"schema": SCHEMA, "kind": kind, "env": args.env, "run": args.publish_run, "episode": episode,
                       "demo_id": demo_id, "seq": seq, "arrays": {k: nd(v) for k, v in arrays.items()},
                       "meta": meta, "sha256": sha}
                session.put(key, pack(msg), congestion_control=zenoh.CongestionControl.BLOCK)
                return sha

            sha = publish(f"{run}/demo/line", "demo", None, "line", {"demo": demo}, {"source": "external_client"}, 0)
            print(f"published demo {args.publish_run}/demo/line sha256={sha[:12]}")
            arrays = {"observations": np.concatenate(observations).astype(np.float32),
                      "actions": np.concatenate(actions).astype(np.float32)}
            sha = publish(f"{run}/traj/0", "traj", "0", "line", arrays,
                          {"source": "external_client", "steps": args.steps}, 1)
            print(f"published trajectory {args.publish_run}/0 (demo line) sha256={sha[:12]}")
            time.sleep(0.5)        # let the puts leave before the session closes
        return 0
    except PlannerError as e:
        print(f"planner error: {e}", file=sys.stderr)
        return 2
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
