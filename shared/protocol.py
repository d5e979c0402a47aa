"""The MSTT wire protocol: key expressions, request parsing, replies and error codes.

Imports numpy + msgpack only. ``docs/protocol.md`` is the human-readable version of this file;
keep the two in step (``SCHEMA_VERSION`` changes when a message shape changes incompatibly).

Key expressions (``<prefix>`` defaults to ``mstt``)::

    <prefix>/planner/<env>/info            query   -> info map
    <prefix>/planner/<env>/mask            query   {"demo"} -> {"mask_id", "feasible_tokens", "n_windows", ...}
    <prefix>/planner/<env>/plan            query   {"state", "demo" | "mask_id", ...} -> option
    <prefix>/planner/<env>/stats           query   -> counters and latency percentiles
    <prefix>/planner/<env>/alive/<id>      liveliness token, one per server process (replica)
    <prefix>/planner/<env>/<id>/info|mask|plan|stats   the same queries on one replica only
    <prefix>/sim/<env>/<run>/demo/<demo>   put     demo message (one identity per demo of a run)
    <prefix>/sim/<env>/<run>/traj/<ep>     put     trajectory message (also answerable as a query
                                                   from the publisher's history)
    <prefix>/sim/<env>/<run>/manifest      query   what this run published (episodes and checksums)
    <prefix>/recorder/alive/<id>           liveliness token of a recorder
    <prefix>/recorder/<id>/written         query   {"env", "run"} -> what the recorder holds on disk
"""
from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Mapping, Optional

import numpy as np

from shared import codec
from shared.codec import CodecError, Limits as CodecLimits
from shared.specs import within_bounds

SCHEMA_VERSION = 3
DEFAULT_PREFIX = "mstt"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

_CHUNK_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


class ErrorCode(str, Enum):
    """Error codes carried in ``reply_err`` payloads ``{"code", "message"}``."""

    UNDECODABLE = "undecodable"          # not msgpack, not a map, forbidden types (ext, bad array map)
    TOO_LARGE = "too_large"              # payload, array or demo over a limit
    MISSING_FIELD = "missing_field"      # a required field is absent
    UNKNOWN_FIELD = "unknown_field"      # a field this schema does not define
    BAD_VALUE = "bad_value"              # a field of the wrong type or out of range, conflicting fields
    BAD_SHAPE = "bad_shape"              # an array of the wrong shape (or a ragged list)
    BAD_DTYPE = "bad_dtype"              # an array of a dtype outside the whitelist or the field's kind
    NOT_FINITE = "not_finite"            # NaN or infinity in state or demo
    DEMO_TOO_SHORT = "demo_too_short"    # fewer than 2 demo points
    GOAL_WIDTH = "goal_width"            # a goal with the wrong number of coordinates (the spec's goal_dim)
    GOAL_OUT_OF_BOUNDS = "goal_out_of_bounds"   # a goal outside the world's goal bounds
    GOAL_NOT_TAKEN = "goal_not_taken"    # a goal sent to a planner whose info says takes_goal: false
    UNKNOWN_MASK = "unknown_mask"        # mask_id not in this server's cache: send the demo again
    SCHEMA_MISMATCH = "schema_mismatch"  # the request names a schema version this server does not speak
    OVERLOADED = "overloaded"            # queue full (or the request waited too long): retry later
    SHUTTING_DOWN = "shutting_down"      # the server is stopping: retry on another / restarted server
    INTERNAL = "internal"                # the planner failed on a valid request (a bug: please report)

    def __str__(self) -> str:
        return self.value


#: codes after which the same request may succeed later unchanged
RETRYABLE_CODES = frozenset({ErrorCode.OVERLOADED.value, ErrorCode.SHUTTING_DOWN.value})


class ProtocolError(Exception):
    """A request the server rejects (or a reply a client cannot use)."""

    def __init__(self, code: ErrorCode | str, message: str):
        self.code = ErrorCode(code).value if not isinstance(code, ErrorCode) else code.value
        self.message = message
        super().__init__(f"[{self.code}] {message}")

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message}

    def to_bytes(self) -> bytes:
        return codec.encode(self.to_dict())

    @classmethod
    def from_codec(cls, e: CodecError) -> "ProtocolError":
        return cls(e.code, e.message)

    @classmethod
    def from_bytes(cls, payload: bytes) -> "ProtocolError":
        """Parse an error reply; anything unparsable becomes an ``internal`` error with the raw text."""
        try:
            d = codec.decode(payload)
            code, message = d["code"], d["message"]
            try:
                return cls(code, str(message))
            except ValueError:          # a code from a newer schema
                e = cls(ErrorCode.INTERNAL, str(message))
                e.code = str(code)
                return e
        except Exception:
            text = bytes(payload)[:200].decode("utf-8", "replace")
            return cls(ErrorCode.INTERNAL, f"unparsable error reply: {text!r}")


# --------------------------------------------------------------------------- key expressions


def check_chunk(value: Any, what: str) -> str:
    """A single key-expression chunk (env, run, episode, server id): ``[A-Za-z0-9_.-]+``."""
    s = str(value)
    if not _CHUNK_RE.match(s) or s in (".", ".."):
        raise ValueError(f"{what} {s!r} must match [A-Za-z0-9_.-]+ (one key-expression chunk)")
    return s


#: the per-replica queries; a replica id may not be one of these words (nor ``alive``)
REPLICA_KINDS = ("info", "mask", "plan", "stats")


def check_replica_id(value: Any) -> str:
    """A server (replica) id: one chunk, and not a word the shared keys use at that level."""
    s = check_chunk(value, "server id")
    if s in REPLICA_KINDS or s == "alive":
        raise ValueError(f"server id {s!r} is reserved (it would collide with <prefix>/planner/<env>/{s})")
    return s


def sanitize_chunk(value: Any) -> str:
    """Best-effort conversion of any string into a valid chunk (used for generated ids)."""
    s = re.sub(r"[^A-Za-z0-9_.\-]", "-", str(value)).strip("-.") or "x"
    return s


class Keys:
    """Key-expression builders under a prefix (``mstt`` by default)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX):
        prefix = prefix.strip("/")
        if not prefix or any(not _CHUNK_RE.match(c) for c in prefix.split("/")):
            raise ValueError(f"prefix {prefix!r} must be '/'-separated chunks of [A-Za-z0-9_.-]")
        self.prefix = prefix

    def _k(self, *parts: str) -> str:
        return "/".join((self.prefix,) + parts)

    @staticmethod
    def _env(env: str) -> str:
        return env if env == "*" else check_chunk(env, "env")

    # planner side
    def info(self, env: str) -> str:
        return self._k("planner", self._env(env), "info")

    def mask(self, env: str) -> str:
        return self._k("planner", self._env(env), "mask")

    def plan(self, env: str) -> str:
        return self._k("planner", self._env(env), "plan")

    def stats(self, env: str) -> str:
        return self._k("planner", self._env(env), "stats")

    def alive(self, env: str, server_id: str = "*") -> str:
        sid = server_id if server_id == "*" else check_replica_id(server_id)
        return self._k("planner", self._env(env), "alive", sid)

    def replica(self, env: str, server_id: str, kind: str) -> str:
        """One replica's own queryable: ``<prefix>/planner/<env>/<server_id>/<kind>``."""
        if kind not in REPLICA_KINDS:
            raise ValueError(f"replica query kind {kind!r} is not one of {REPLICA_KINDS}")
        return self._k("planner", self._env(env), check_replica_id(server_id), kind)

    # sim side
    def sim_demo(self, env: str, run: str, demo_id: str = "*") -> str:
        did = demo_id if demo_id == "*" else check_chunk(demo_id, "demo id")
        return self._k("sim", self._env(env), run if run == "*" else check_chunk(run, "run"), "demo", did)

    def sim_traj(self, env: str, run: str, episode: Any = "*") -> str:
        ep = episode if episode == "*" else check_chunk(episode, "episode")
        return self._k("sim", self._env(env), run if run == "*" else check_chunk(run, "run"), "traj", ep)

    def sim_manifest(self, env: str, run: str) -> str:
        return self._k("sim", self._env(env), run if run == "*" else check_chunk(run, "run"), "manifest")

    def sim_run_all(self, env: str, run: str) -> str:
        """Everything under one run (the publisher's history queryable)."""
        return self._k("sim", self._env(env), check_chunk(run, "run"), "**")

    # recorder
    def recorder_alive(self, recorder_id: str = "*") -> str:
        rid = recorder_id if recorder_id == "*" else check_chunk(recorder_id, "recorder id")
        return self._k("recorder", "alive", rid)

    def recorder_written(self, recorder_id: str) -> str:
        return self._k("recorder", check_chunk(recorder_id, "recorder id"), "written")

    def parse_sim_key(self, key: str) -> Optional[tuple]:
        """``("demo", env, run, demo_id)`` / ``("traj", env, run, episode)`` / ``("manifest", env, run, None)`` or None."""
        parts = str(key).split("/")
        n = len(self.prefix.split("/"))
        if parts[:n] != self.prefix.split("/") or len(parts) < n + 4 or parts[n] != "sim":
            return None
        rest = parts[n + 1:]
        if len(rest) == 3 and rest[2] == "manifest":
            return ("manifest", rest[0], rest[1], None)
        if len(rest) == 4 and rest[2] in ("traj", "demo"):
            return (rest[2], rest[0], rest[1], rest[3])
        return None


# --------------------------------------------------------------------------- request parsing


@dataclass(frozen=True)
class RequestLimits:
    """What the server accepts; also reported in the info handshake."""

    max_payload_bytes: int = 8 << 20       # admits a 500-frame 64x64x3 uint8 demo (6.1 MB)
    max_demo_len: int = 20_000
    max_candidates: int = 4096
    max_request_id_len: int = 128

    def codec_limits(self) -> CodecLimits:
        return CodecLimits(max_bytes=self.max_payload_bytes,
                           max_elements=max(self.max_demo_len * 64, self.max_payload_bytes, 1 << 16))

    def to_dict(self) -> dict:
        return {"max_payload_bytes": self.max_payload_bytes, "max_demo_len": self.max_demo_len,
                "max_candidates": self.max_candidates, "max_request_id_len": self.max_request_id_len}


DEFAULT_REQUEST_LIMITS = RequestLimits()


@dataclass(frozen=True)
class Dims:
    """The dimensions a request is checked against (taken from a WorldSpec): a goal has ``goal_dim``
    coordinates within ``goal_low`` .. ``goal_high`` (None: unchecked)."""

    state_dim: int
    skill_dim: int
    horizon: int
    obs_shape: tuple = ()                 # an image world's frame shape: a state may come in it too
    goal_dim: Optional[int] = None
    goal_low: Optional[tuple] = None
    goal_high: Optional[tuple] = None

    @classmethod
    def from_spec(cls, spec) -> "Dims":
        low, high = spec.goal_bounds
        return cls(state_dim=int(spec.state_dim), skill_dim=int(spec.skill_dim), horizon=int(spec.horizon),
                   obs_shape=tuple(int(n) for n in getattr(spec, "obs_shape", ()) or ()),
                   goal_dim=int(spec.goal_dim), goal_low=tuple(float(v) for v in low),
                   goal_high=tuple(float(v) for v in high))


@dataclass(frozen=True)
class MaskRequest:
    demo: np.ndarray                      # (T, skill_dim) float32 or float64, T >= 2, finite
    paths: bool = False                   # reply with the admitted tokens' paths too (``paths``)


@dataclass(frozen=True)
class PlanRequest:
    state: np.ndarray                     # (state_dim,) float32, finite (an image frame flattened row-major)
    demo: Optional[np.ndarray] = None     # exactly one of demo / mask_id
    mask_id: Optional[str] = None
    request_id: Optional[Any] = None      # str or int, echoed back
    n_candidates: Optional[int] = None
    seed: Optional[int] = None
    candidates: bool = False              # also return the candidates the decision ranked
    goal: Optional[np.ndarray] = None     # (goal_dim,) float32: plan for this goal (planners that take one)


MASK_FIELDS_REQUIRED = frozenset({"demo"})
MASK_FIELDS_OPTIONAL = frozenset({"schema", "request_id", "paths"})
PLAN_FIELDS_OPTIONAL = frozenset({"schema", "demo", "mask_id", "request_id", "n_candidates", "seed", "candidates",
                                  "goal"})
MAX_PATH_ELEMENTS = 1 << 20               # a mask reply's token paths: at most this many floats


def decode_map(payload: Optional[bytes], limits: RequestLimits = DEFAULT_REQUEST_LIMITS) -> dict:
    """Decode a request payload into a dict (or raise ProtocolError)."""
    if payload is None or len(payload) == 0:
        raise ProtocolError(ErrorCode.UNDECODABLE, "empty payload: a msgpack map is expected")
    if len(payload) > limits.max_payload_bytes:
        raise ProtocolError(ErrorCode.TOO_LARGE,
                            f"payload is {len(payload)} bytes (limit {limits.max_payload_bytes})")
    try:
        obj = codec.decode(payload, limits=limits.codec_limits())
    except CodecError as e:
        raise ProtocolError.from_codec(e) from None
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.UNDECODABLE, f"payload must be a msgpack map, got {type(obj).__name__}")
    return obj


def _check_fields(obj: dict, required: frozenset, optional: frozenset, what: str) -> None:
    for k in required:
        if k not in obj:
            raise ProtocolError(ErrorCode.MISSING_FIELD, f"{what} request needs field {k!r}")
    unknown = sorted(set(obj) - required - optional)
    if unknown:
        raise ProtocolError(ErrorCode.UNKNOWN_FIELD,
                            f"{what} request has unknown field(s) {unknown}; allowed: {sorted(required | optional)}")
    if "schema" in obj:
        v = obj["schema"]
        if not _is_int(v):
            raise ProtocolError(ErrorCode.BAD_VALUE, "'schema' must be an integer")
        if v != SCHEMA_VERSION:
            raise ProtocolError(ErrorCode.SCHEMA_MISMATCH, f"request schema {v}, server speaks {SCHEMA_VERSION}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def as_float_array(value: Any, name: str, shape: tuple, *, keep_float64: bool) -> np.ndarray:
    """Turn a wire value (typed array or nested list of numbers) into a finite float array.

    ``shape`` entries of ``None`` are free. Typed arrays must be float32/float64; lists of
    numbers become float64 (or float32 when ``keep_float64`` is False). A uint8 array (the pixels
    of an image world) becomes float32 (exact).
    """
    if isinstance(value, np.ndarray) and value.dtype == np.uint8:
        value = value.astype(np.float32)
    if isinstance(value, np.ndarray):
        if value.dtype.kind != "f":
            raise ProtocolError(ErrorCode.BAD_DTYPE, f"{name!r} must be a float32 or float64 array, got {value.dtype}")
        arr = value
    elif isinstance(value, list):
        try:
            arr = np.array(value, dtype=object)
        except Exception:
            raise ProtocolError(ErrorCode.BAD_SHAPE, f"{name!r} is a ragged nested list") from None
        if arr.dtype == object and arr.ndim != len(shape):
            raise ProtocolError(ErrorCode.BAD_SHAPE,
                                f"{name!r} must be a {len(shape)}-d list, got {arr.ndim}-d (or ragged)")
        for v in arr.reshape(-1):
            if isinstance(v, (list, np.ndarray)):
                raise ProtocolError(ErrorCode.BAD_SHAPE, f"{name!r} is a ragged or too deeply nested list")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ProtocolError(ErrorCode.BAD_DTYPE, f"{name!r} must contain only numbers, found {type(v).__name__}")
        try:
            arr = np.array(arr.tolist(), dtype=np.float64)
        except (OverflowError, ValueError):
            raise ProtocolError(ErrorCode.BAD_VALUE, f"{name!r} holds numbers out of float range") from None
    else:
        raise ProtocolError(ErrorCode.BAD_DTYPE, f"{name!r} must be a float array or a list of numbers, "
                                                 f"got {type(value).__name__}")
    if arr.ndim != len(shape) or any(want is not None and got != want for got, want in zip(arr.shape, shape)):
        want = "(" + ", ".join("?" if w is None else str(w) for w in shape) + ")"
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"{name!r} must have shape {want}, got {tuple(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{name!r} contains NaN or infinity")
    if not keep_float64 and arr.dtype != np.float32:
        with np.errstate(over="ignore"):
            arr32 = arr.astype(np.float32)
        if not np.all(np.isfinite(arr32)):
            raise ProtocolError(ErrorCode.NOT_FINITE, f"{name!r} overflows float32")
        arr = arr32
    return arr


def _parse_demo(value: Any, dims: Dims, limits: RequestLimits) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.ndim == 2 and value.shape[0] > limits.max_demo_len:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"demo has {value.shape[0]} steps (limit {limits.max_demo_len})")
    demo = as_float_array(value, "demo", (None, dims.skill_dim), keep_float64=True)
    T = demo.shape[0]
    if T > limits.max_demo_len:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"demo has {T} steps (limit {limits.max_demo_len})")
    if T < 2:       # a path needs two points; the planner resamples it (its own checks follow)
        raise ProtocolError(ErrorCode.DEMO_TOO_SHORT, f"demo has {T} point(s), at least 2 are needed")
    return demo


def parse_goal(value: Any, dims: Dims) -> np.ndarray:
    """A request's goal: a float array (or list of numbers) of ``dims.goal_dim`` finite coordinates within
    the goal bounds; ``goal_width`` / ``goal_out_of_bounds`` / the array codes otherwise."""
    width = dims.goal_dim if dims.goal_dim is not None else dims.skill_dim
    if isinstance(value, (list, np.ndarray)) and np.ndim(value) == 1 and len(value) != width:
        raise ProtocolError(ErrorCode.GOAL_WIDTH, f"'goal' must have {width} coordinates (the world's goal "
                                                  f"coordinates), got {len(value)}")
    goal = as_float_array(value, "goal", (width,), keep_float64=False)
    if dims.goal_low is not None and dims.goal_high is not None:
        if not within_bounds(goal, dims.goal_low, dims.goal_high):
            raise ProtocolError(ErrorCode.GOAL_OUT_OF_BOUNDS,
                                f"'goal' {np.round(goal.astype(np.float64), 4).tolist()} lies outside the world's "
                                f"goal bounds {list(dims.goal_low)} .. {list(dims.goal_high)}")
    return goal


def _parse_request_id(obj: dict, limits: RequestLimits) -> Any:
    rid = obj.get("request_id")
    if rid is None:
        return None
    if _is_int(rid):
        return rid
    if isinstance(rid, str) and len(rid) <= limits.max_request_id_len:
        return rid
    raise ProtocolError(ErrorCode.BAD_VALUE,
                        f"'request_id' must be an integer or a string of at most {limits.max_request_id_len} chars")


def parse_mask_request(payload: Optional[bytes], dims: Dims,
                       limits: RequestLimits = DEFAULT_REQUEST_LIMITS) -> MaskRequest:
    obj = decode_map(payload, limits)
    _check_fields(obj, MASK_FIELDS_REQUIRED, MASK_FIELDS_OPTIONAL, "mask")
    _parse_request_id(obj, limits)
    paths = obj.get("paths", False)
    if not isinstance(paths, bool):
        raise ProtocolError(ErrorCode.BAD_VALUE, "'paths' must be true or false")
    return MaskRequest(demo=_parse_demo(obj["demo"], dims, limits), paths=paths)


def parse_plan_request(payload: Optional[bytes], dims: Dims,
                       limits: RequestLimits = DEFAULT_REQUEST_LIMITS) -> PlanRequest:
    obj = decode_map(payload, limits)
    _check_fields(obj, frozenset({"state"}), PLAN_FIELDS_OPTIONAL, "plan")
    raw = obj["state"]
    if dims.obs_shape and isinstance(raw, np.ndarray) and tuple(raw.shape) == dims.obs_shape:
        raw = raw.reshape(-1)               # an image world's frame as the env gives it: flattened row-major
    state = as_float_array(raw, "state", (dims.state_dim,), keep_float64=False)
    demo = obj.get("demo")
    mask_id = obj.get("mask_id")
    if demo is None and mask_id is None:
        raise ProtocolError(ErrorCode.MISSING_FIELD, "plan request needs 'demo' or 'mask_id'")
    if demo is not None and mask_id is not None:
        raise ProtocolError(ErrorCode.BAD_VALUE, "plan request takes 'demo' or 'mask_id', not both")
    if mask_id is not None and (not isinstance(mask_id, str) or not 0 < len(mask_id) <= 128):
        raise ProtocolError(ErrorCode.BAD_VALUE, "'mask_id' must be a non-empty string (as returned by /mask)")
    n_candidates = obj.get("n_candidates")
    if n_candidates is not None and (not _is_int(n_candidates) or not 1 <= n_candidates <= limits.max_candidates):
        raise ProtocolError(ErrorCode.BAD_VALUE,
                            f"'n_candidates' must be an integer in [1, {limits.max_candidates}]")
    seed = obj.get("seed")
    if seed is not None and (not _is_int(seed) or not 0 <= seed < 2 ** 63):
        raise ProtocolError(ErrorCode.BAD_VALUE, "'seed' must be an integer in [0, 2**63)")
    cands = obj.get("candidates", False)
    if not isinstance(cands, bool):
        raise ProtocolError(ErrorCode.BAD_VALUE, "'candidates' must be true or false")
    goal = obj.get("goal")
    if goal is not None:
        goal = parse_goal(goal, dims)
    return PlanRequest(
        state=state,
        demo=_parse_demo(demo, dims, limits) if demo is not None else None,
        mask_id=mask_id,
        request_id=_parse_request_id(obj, limits),
        n_candidates=n_candidates,
        seed=seed,
        candidates=cands,
        goal=goal,
    )


# --------------------------------------------------------------------------- ids and digests


def demo_digest(demo: np.ndarray) -> str:
    """sha256 over a demo's dtype, shape and little-endian bytes."""
    demo = np.asarray(demo)
    name = codec._wire_name(demo.dtype)
    h = hashlib.sha256(b"mstt-demo-v1\0")
    h.update(name.encode() + b"\0" + ",".join(str(n) for n in demo.shape).encode() + b"\0")
    h.update(np.ascontiguousarray(demo, dtype=codec.WIRE_DTYPES[name]).tobytes())
    return h.hexdigest()


def mask_id_for(env: str, manifest_hash: str, demo: np.ndarray) -> str:
    """The id a server gives the mask inferred from ``demo`` (content hash, scoped to the artifacts)."""
    h = hashlib.sha256(f"mstt-mask-v1\0{env}\0{manifest_hash}\0".encode())
    h.update(demo_digest(demo).encode())
    return h.hexdigest()[:32]


def traj_digest(arrays: Mapping[str, np.ndarray], meta: Optional[Mapping] = None) -> str:
    """The checksum of a trajectory message: sha256 of the canonical encoding of {arrays, meta}."""
    return codec.digest({"arrays": dict(arrays), "meta": dict(meta or {})})


# --------------------------------------------------------------------------- replies


def info_reply(*, env: str, spec, codebook_size: int, manifest_hash: str, server_version: str,
               server_id: str, planner_info: Optional[dict] = None, limits: RequestLimits = DEFAULT_REQUEST_LIMITS,
               batching: Optional[dict] = None, device: str = "cpu", host: Optional[dict] = None) -> dict:
    info = {
        "schema": SCHEMA_VERSION,
        "env": env,
        "horizon": int(spec.horizon),
        "state_dim": int(spec.state_dim),
        "action_dim": int(spec.action_dim),
        "skill_slice": [int(spec.skill_slice[0]), int(spec.skill_slice[1])],
        "skill_dim": int(spec.skill_dim),
        "codebook_size": int(codebook_size),
        "manifest_hash": str(manifest_hash),
        "server_version": str(server_version),
        "server_id": str(server_id),
        "spec": spec.to_dict(),
        "goal": goal_info(spec),
        "planner": planner_info or {},
        "limits": limits.to_dict(),
        "batching": batching or {},
        "device": str(device),
        # where the server runs (shared.hostinfo.host_info: CPU model, ISA path, torch's kernel level)
        "host": dict(host or {}),
    }
    # the planner's own metadata also appears flat (as in-process callers see it), never
    # overriding a protocol field
    for k, v in (planner_info or {}).items():
        info.setdefault(str(k), v)
    return info


def goal_info(spec) -> dict:
    """What a client needs to send a goal: the state entries it is given in, its width, the bounds it
    must lie in, the radius of "at the goal", and the task's own goal (used when a request has none and
    its demo's end is not a goal)."""
    low, high = spec.goal_bounds
    a, b = spec.goal_dims
    return {"dims": [int(a), int(b)], "dim": int(spec.goal_dim), "low": [float(v) for v in low],
            "high": [float(v) for v in high], "radius": float(spec.goal_radius),
            "default": [float(v) for v in spec.goal]}


def mask_reply(*, mask_id: str, mask: np.ndarray, n_windows: int, cached: bool,
               paths: Optional[np.ndarray] = None) -> dict:
    """``paths`` (asked with ``"paths": true``, where the planner has them): (F, H, d) float32, the path
    in skill coordinates of each feasible token, in the order of ``feasible_tokens``."""
    feasible = np.flatnonzero(np.asarray(mask, dtype=bool))
    out = {
        "mask_id": mask_id,
        "feasible_tokens": [int(i) for i in feasible],
        "n_feasible": int(feasible.size),
        "n_windows": int(n_windows),
        "cached": bool(cached),
    }
    if paths is not None:
        p = np.ascontiguousarray(paths, dtype=np.float32)
        if p.ndim != 3 or len(p) != feasible.size or p.size > MAX_PATH_ELEMENTS:
            raise ValueError(f"planner returned token paths of shape {p.shape} for {feasible.size} feasible tokens")
        out["paths"] = p
    return out


def plan_reply(out: Mapping[str, Any], *, mask_id: str, request_id: Any, timing: dict, spec=None,
               replica: Optional[str] = None, load: Optional[dict] = None, obs_dim: Optional[int] = None) -> dict:
    """Turn one ``Planner.plan_batch`` row into the wire reply (checks shapes against ``spec``;
    ``obs_dim``: the width of an option's observations when the planner's info says
    ``option_obs_dim``, e.g. latents of an image world; default ``spec.state_dim``)."""
    obs = np.asarray(out["observations"], dtype=np.float32)
    act = np.asarray(out["actions"], dtype=np.float32)
    if spec is not None:
        H = int(spec.horizon)
        width = int(obs_dim or spec.state_dim)
        if obs.shape != (H, width) or act.shape != (H, spec.action_dim):
            raise ValueError(f"planner returned observations {obs.shape} / actions {act.shape}, "
                             f"expected ({H}, {width}) / ({H}, {spec.action_dim})")
    q = float(out["q"])
    fallback = out.get("fallback")
    reply = {
        "observations": obs,
        "actions": act,
        "token": int(out["token"]),
        "q": q if math.isfinite(q) else None,
        "n_feasible": int(out["n_feasible"]),
        "fallback": None if fallback is None else str(fallback),
        "mask_id": mask_id,
        "request_id": request_id,
        "timing": timing,
        "diagnostics": out.get("diagnostics") or {},
        "replica": replica,
        "load": load or {},
    }
    if out.get("candidates") is not None:
        reply["candidates"] = candidates_reply(out["candidates"], obs.shape)
    return reply


def candidates_reply(c: Mapping[str, Any], option_shape: tuple) -> dict:
    """The ranked candidates of one decision on the wire: ``observations`` (n, H, obs_dim) float32,
    ``tokens`` (n,) int64, ``feasible`` (n,) bool, ``q`` (n,) float32 (NaN = not scored), ``chosen``
    (index of the executed one, -1 if it was not among them)."""
    obs = np.asarray(c["observations"], dtype=np.float32)
    if obs.ndim != 3 or obs.shape[1:] != tuple(option_shape):
        raise ValueError(f"candidates' observations must be (n, {option_shape[0]}, {option_shape[1]}), "
                         f"got {obs.shape}")
    n = obs.shape[0]
    tok = np.asarray(c["tokens"], dtype=np.int64).reshape(-1)
    feas = np.asarray(c["feasible"], dtype=bool).reshape(-1)
    q = np.asarray(c["q"], dtype=np.float32).reshape(-1)
    if not (len(tok) == len(feas) == len(q) == n):
        raise ValueError(f"candidates: {n} paths, {len(tok)} tokens, {len(feas)} flags, {len(q)} values")
    return {"observations": obs, "tokens": tok, "feasible": feas, "q": q, "chosen": int(c.get("chosen", -1))}


PLAN_REPLY_FIELDS = ("observations", "actions", "token", "q", "n_feasible", "fallback", "mask_id", "timing")


def check_plan_reply(obj: Any, dims: Optional[Dims] = None, action_dim: Optional[int] = None) -> dict:
    """Client-side sanity check of a decoded plan reply."""
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.UNDECODABLE, "plan reply is not a map")
    missing = [k for k in PLAN_REPLY_FIELDS if k not in obj]
    if missing:
        raise ProtocolError(ErrorCode.MISSING_FIELD, f"plan reply lacks {missing}")
    for k in ("observations", "actions"):
        if not isinstance(obj[k], np.ndarray) or obj[k].ndim != 2:
            raise ProtocolError(ErrorCode.BAD_SHAPE, f"plan reply {k!r} is not a 2-d array")
    if dims is not None and obj["observations"].shape != (dims.horizon, dims.state_dim):
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"plan reply observations shape {obj['observations'].shape}")
    if action_dim is not None and obj["actions"].shape[1] != action_dim:
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"plan reply actions shape {obj['actions'].shape}")
    return obj


def traj_message(*, env: str, run: str, episode: Any, arrays: Mapping[str, np.ndarray],
                 meta: Optional[Mapping] = None, seq: int = 0, demo_id: Optional[str] = None) -> dict:
    """A trajectory as published on ``<prefix>/sim/<env>/<run>/traj/<episode>``.

    ``demo_id`` names the demo of this run the trajectory was planned under (or None)."""
    arrays = {str(k): np.asarray(v) for k, v in arrays.items()}
    meta = dict(meta or {})
    return {
        "schema": SCHEMA_VERSION,
        "kind": "traj",
        "env": env,
        "run": run,
        "episode": str(episode),
        "demo_id": None if demo_id is None else check_chunk(demo_id, "demo id"),
        "seq": int(seq),
        "arrays": arrays,
        "meta": meta,
        "sha256": traj_digest(arrays, meta),
    }


def demo_message(*, env: str, run: str, demo: np.ndarray, demo_id: str, meta: Optional[Mapping] = None) -> dict:
    """A demo as published on ``<prefix>/sim/<env>/<run>/demo/<demo_id>`` (same layout as a trajectory)."""
    arrays = {"demo": np.asarray(demo)}
    meta = dict(meta or {})
    return {
        "schema": SCHEMA_VERSION,
        "kind": "demo",
        "env": env,
        "run": run,
        "episode": None,
        "demo_id": check_chunk(demo_id, "demo id"),
        "seq": 0,
        "arrays": arrays,
        "meta": meta,
        "sha256": traj_digest(arrays, meta),
    }


def message_name(msg: Mapping) -> str:
    """The name a sim message has within its run: the episode of a trajectory, the id of a demo."""
    return str(msg["demo_id"] if msg["kind"] == "demo" else msg["episode"])


def check_sim_message(obj: Any) -> dict:
    """Validate a decoded demo/trajectory message and its checksum (raises ProtocolError)."""
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.UNDECODABLE, "sim message is not a map")
    need = ("schema", "kind", "env", "run", "episode", "demo_id", "arrays", "meta", "sha256")
    missing = [k for k in need if k not in obj]
    if missing:
        raise ProtocolError(ErrorCode.MISSING_FIELD, f"sim message lacks {missing}")
    if obj["schema"] != SCHEMA_VERSION:
        raise ProtocolError(ErrorCode.SCHEMA_MISMATCH, f"sim message schema {obj['schema']!r}, "
                                                       f"this side speaks {SCHEMA_VERSION}")
    if obj["kind"] not in ("traj", "demo"):
        raise ProtocolError(ErrorCode.BAD_VALUE, f"sim message kind {obj['kind']!r}")
    if not isinstance(obj["arrays"], dict) or not all(isinstance(v, np.ndarray) for v in obj["arrays"].values()):
        raise ProtocolError(ErrorCode.BAD_VALUE, "sim message 'arrays' must map names to arrays")
    if not isinstance(obj["meta"], dict):
        raise ProtocolError(ErrorCode.BAD_VALUE, "sim message 'meta' must be a map")
    chunks = ["env", "run"] + (["demo_id"] if obj["kind"] == "demo" else ["episode"])
    if obj["kind"] == "demo" and obj["episode"] is not None:
        raise ProtocolError(ErrorCode.BAD_VALUE, "a demo message has 'episode': nil")
    if obj["kind"] == "traj" and obj["demo_id"] is not None:
        chunks.append("demo_id")
    for k in chunks:
        try:
            check_chunk(obj[k], k)
        except ValueError as e:
            raise ProtocolError(ErrorCode.BAD_VALUE, str(e)) from None
    got = traj_digest(obj["arrays"], obj["meta"])
    if got != obj["sha256"]:
        raise ProtocolError(ErrorCode.BAD_VALUE, f"checksum mismatch: message says {obj['sha256']}, content is {got}")
    return obj


# --------------------------------------------------------------------------- JSON for stock tools


def wants_json(parameters: Any) -> bool:
    """True when a query's selector parameters ask for JSON (``...?format=json``)."""
    text = str(parameters or "")
    for part in text.replace("&", ";").split(";"):
        k, _, v = part.partition("=")
        if k.strip() == "format" and v.strip().lower() == "json":
            return True
    return False


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (bytes, bytearray)):
        return {"__bytes__": len(o)}
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def json_bytes(obj: Any) -> bytes:
    """UTF-8 JSON of a reply (arrays as nested lists; non-finite floats as null)."""
    import json

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(obj), default=_jsonable, sort_keys=True).encode()
