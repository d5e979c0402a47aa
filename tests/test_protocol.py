"""shared.protocol: keys, request validation (every error class), ids, digests, replies."""
import numpy as np
import pytest

from shared import codec
from shared.protocol import (
    SCHEMA_VERSION,
    Dims,
    ErrorCode,
    Keys,
    ProtocolError,
    RequestLimits,
    check_plan_reply,
    check_sim_message,
    demo_message,
    info_reply,
    mask_id_for,
    mask_reply,
    parse_mask_request,
    parse_plan_request,
    plan_reply,
    traj_digest,
    traj_message,
)
from sim_client.worlds import get_world

SPEC = get_world("maze2d").spec
DIMS = Dims.from_spec(SPEC)          # state 4, skill 2, H 32
STATE = [1.0, 1.0, 0.0, 0.0]
DEMO = np.linspace(1.0, 3.0, 2 * 40).reshape(40, 2)


def test_keys_default_and_custom_prefix():
    k = Keys()
    assert k.plan("maze2d") == "mstt/planner/maze2d/plan"
    assert k.info("fetch") == "mstt/planner/fetch/info"
    assert k.mask("maze2d") == "mstt/planner/maze2d/mask"
    assert k.stats("maze2d") == "mstt/planner/maze2d/stats"
    assert k.alive("maze2d") == "mstt/planner/maze2d/alive/*"
    assert k.alive("maze2d", "abc") == "mstt/planner/maze2d/alive/abc"
    assert k.sim_demo("maze2d", "run1", "T1") == "mstt/sim/maze2d/run1/demo/T1"
    assert k.sim_demo("*", "*") == "mstt/sim/*/*/demo/*"
    assert k.replica("maze2d", "r1", "plan") == "mstt/planner/maze2d/r1/plan"
    with pytest.raises(ValueError):
        k.replica("maze2d", "r1", "bogus")
    for reserved in ("alive", "info", "plan"):                  # would collide with the shared keys
        with pytest.raises(ValueError):
            k.alive("maze2d", reserved)
    assert k.sim_traj("maze2d", "run1", 7) == "mstt/sim/maze2d/run1/traj/7"
    assert k.sim_traj("*", "*") == "mstt/sim/*/*/traj/*"
    assert k.sim_manifest("maze2d", "*") == "mstt/sim/maze2d/*/manifest"
    assert k.recorder_alive() == "mstt/recorder/alive/*"
    k2 = Keys("lab/a1")
    assert k2.plan("maze2d") == "lab/a1/planner/maze2d/plan"
    assert k2.parse_sim_key("lab/a1/sim/maze2d/r/traj/3") == ("traj", "maze2d", "r", "3")
    assert k2.parse_sim_key("lab/a1/sim/maze2d/r/demo/T2") == ("demo", "maze2d", "r", "T2")
    assert k2.parse_sim_key("lab/a1/sim/maze2d/r/manifest") == ("manifest", "maze2d", "r", None)
    assert k2.parse_sim_key("lab/a1/sim/maze2d/r/demo") is None               # schema 1's one demo per run
    assert k2.parse_sim_key("mstt/sim/maze2d/r/demo/T1") is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "..", "a b", "x?y"])
def test_chunks_are_validated(bad):
    with pytest.raises(ValueError):
        Keys().sim_traj("maze2d", bad, 0)
    with pytest.raises(ValueError):
        Keys().plan(bad)


@pytest.mark.parametrize("bad", ["", "/", "a//b", "m*", "a/$*"])
def test_prefix_is_validated(bad):
    with pytest.raises(ValueError):
        Keys(bad)


def enc(obj):
    return codec.encode(obj)


def test_good_plan_requests():
    r = parse_plan_request(enc({"state": np.asarray(STATE, np.float32), "mask_id": "m1", "seed": 5,
                                "n_candidates": 16, "request_id": "abc", "schema": SCHEMA_VERSION}), DIMS)
    assert r.state.dtype == np.float32 and r.mask_id == "m1" and r.seed == 5 and r.n_candidates == 16
    r = parse_plan_request(enc({"state": STATE, "demo": DEMO.tolist()}), DIMS)      # plain lists
    assert r.state.dtype == np.float32 and r.demo.dtype == np.float64 and r.demo.shape == (40, 2)
    r = parse_plan_request(enc({"state": np.asarray(STATE), "demo": DEMO.astype(np.float32)}), DIMS)
    assert r.demo.dtype == np.float32           # a float32 demo stays float32 (same mask as in-process)
    assert not r.candidates
    assert parse_plan_request(enc({"state": STATE, "mask_id": "m", "candidates": True}), DIMS).candidates


PLAN_CASES = {
    "undecodable": b"\xc1\x00",
    "not a map": enc([1, 2, 3]),
    "empty": b"",
    "missing state": enc({"mask_id": "m"}),
    "missing demo and mask": enc({"state": STATE}),
    "unknown field": enc({"state": STATE, "mask_id": "m", "temperature": 1}),
    "state wrong length": enc({"state": [1.0, 2.0], "mask_id": "m"}),
    "state 2-d": enc({"state": [STATE], "mask_id": "m"}),
    "state ragged": enc({"state": [[1, 2], [3]], "mask_id": "m"}),
    "state int array": enc({"state": np.zeros(4, np.int32), "mask_id": "m"}),
    "state bool array": enc({"state": np.zeros(4, bool), "mask_id": "m"}),
    "state strings": enc({"state": ["a", "b", "c", "d"], "mask_id": "m"}),
    "state a string": enc({"state": "1,2,3,4", "mask_id": "m"}),
    "state nan": enc({"state": [1.0, float("nan"), 0.0, 0.0], "mask_id": "m"}),
    "state inf array": enc({"state": np.array([1, np.inf, 0, 0], np.float32), "mask_id": "m"}),
    "state overflows float32": enc({"state": [1e300, 0.0, 0.0, 0.0], "mask_id": "m"}),
    "demo nan": enc({"state": STATE, "demo": np.where(np.arange(80).reshape(40, 2) == 7, np.nan, 1.0)}),
    "demo wrong width": enc({"state": STATE, "demo": np.zeros((40, 3))}),
    "demo too short": enc({"state": STATE, "demo": np.zeros((1, 2))}),
    "demo and mask": enc({"state": STATE, "demo": DEMO, "mask_id": "m"}),
    "mask id not str": enc({"state": STATE, "mask_id": 12}),
    "seed negative": enc({"state": STATE, "mask_id": "m", "seed": -1}),
    "seed float": enc({"state": STATE, "mask_id": "m", "seed": 1.5}),
    "n_candidates zero": enc({"state": STATE, "mask_id": "m", "n_candidates": 0}),
    "request_id list": enc({"state": STATE, "mask_id": "m", "request_id": [1]}),
    "candidates not a bool": enc({"state": STATE, "mask_id": "m", "candidates": 1}),
    "schema other": enc({"state": STATE, "mask_id": "m", "schema": 99}),
    "too large": b"\xc0" * (RequestLimits().max_payload_bytes + 1),
}
PLAN_CODES = {
    "undecodable": "undecodable", "not a map": "undecodable", "empty": "undecodable",
    "missing state": "missing_field", "missing demo and mask": "missing_field", "unknown field": "unknown_field",
    "state wrong length": "bad_shape", "state 2-d": "bad_shape", "state ragged": "bad_shape",
    "state int array": "bad_dtype", "state bool array": "bad_dtype", "state strings": "bad_dtype",
    "state a string": "bad_dtype", "state nan": "not_finite", "state inf array": "not_finite",
    "state overflows float32": "not_finite", "demo nan": "not_finite", "demo wrong width": "bad_shape",
    "demo too short": "demo_too_short", "demo and mask": "bad_value", "mask id not str": "bad_value",
    "seed negative": "bad_value", "seed float": "bad_value", "n_candidates zero": "bad_value",
    "request_id list": "bad_value", "candidates not a bool": "bad_value", "schema other": "schema_mismatch", "too large": "too_large",
}


@pytest.mark.parametrize("name", sorted(PLAN_CASES))
def test_bad_plan_requests_raise_the_right_code(name):
    with pytest.raises(ProtocolError) as ei:
        parse_plan_request(PLAN_CASES[name], DIMS)
    assert ei.value.code == PLAN_CODES[name], ei.value.message


def test_mask_requests():
    assert parse_mask_request(enc({"demo": DEMO}), DIMS).demo.shape == (40, 2)
    for payload, code in [(enc({}), "missing_field"), (enc({"demo": DEMO, "state": STATE}), "unknown_field"),
                          (enc({"demo": DEMO[:1]}), "demo_too_short"), (enc({"demo": DEMO[:, :1]}), "bad_shape")]:
        with pytest.raises(ProtocolError) as ei:
            parse_mask_request(payload, DIMS)
        assert ei.value.code == code


def test_demo_length_limit():
    lim = RequestLimits(max_demo_len=50)
    with pytest.raises(ProtocolError) as ei:
        parse_mask_request(enc({"demo": np.zeros((51, 2))}), DIMS, lim)
    assert ei.value.code == "too_large"


def test_error_codes_are_stable_strings_and_round_trip():
    assert {c.value for c in ErrorCode} >= {"undecodable", "missing_field", "unknown_field", "bad_shape", "bad_dtype",
                                            "not_finite", "demo_too_short", "unknown_mask", "too_large", "overloaded"}
    e = ProtocolError(ErrorCode.UNKNOWN_MASK, "gone")
    back = ProtocolError.from_bytes(e.to_bytes())
    assert back.code == "unknown_mask" and back.message == "gone"
    junk = ProtocolError.from_bytes(b"\xffnot msgpack")
    assert junk.code == "internal"
    newer = ProtocolError.from_bytes(codec.encode({"code": "from_the_future", "message": "m"}))
    assert newer.code == "from_the_future"


def test_mask_ids_are_content_hashes_scoped_to_artifacts():
    a = mask_id_for("maze2d", "h1", DEMO)
    assert a == mask_id_for("maze2d", "h1", DEMO.copy())
    assert a != mask_id_for("maze2d", "h2", DEMO)
    assert a != mask_id_for("fetch", "h1", DEMO)
    d2 = DEMO.copy()
    d2[3, 1] += 1e-9
    assert a != mask_id_for("maze2d", "h1", d2)


def test_info_mask_and_plan_replies():
    info = info_reply(env="maze2d", spec=SPEC, codebook_size=240, manifest_hash="abc", server_version="1",
                      server_id="s1")
    info = codec.decode(codec.encode(info))
    assert info["schema"] == SCHEMA_VERSION and info["horizon"] == 32 and info["skill_slice"] == [0, 2]
    assert info["state_dim"] == 4 and info["action_dim"] == 2 and info["codebook_size"] == 240
    mask = np.zeros(240, bool)
    mask[[3, 17]] = True
    assert mask_reply(mask_id="m", mask=mask, n_windows=9, cached=False)["feasible_tokens"] == [3, 17]
    out = {"observations": np.zeros((32, 4)), "actions": np.zeros((32, 2)), "token": np.int64(3), "q": np.float32(0.5),
           "n_feasible": 2, "fallback": None, "diagnostics": {"rounds": 1}}
    rep = codec.decode(codec.encode(plan_reply(out, mask_id="m", request_id=7, timing={"server_ms": 1.0}, spec=SPEC)))
    assert rep["observations"].dtype == np.float32 and rep["token"] == 3 and rep["request_id"] == 7
    check_plan_reply(rep, DIMS, 2)
    with pytest.raises(ValueError):
        plan_reply({**out, "actions": np.zeros((31, 2))}, mask_id="m", request_id=None, timing={}, spec=SPEC)
    with pytest.raises(ProtocolError):
        check_plan_reply({**rep, "observations": np.zeros((5, 4), np.float32)}, DIMS, 2)
    assert "candidates" not in rep
    cands = {"observations": np.zeros((6, 32, 4)), "tokens": np.arange(6), "feasible": np.arange(6) % 2 == 0,
             "q": np.full(6, np.nan), "chosen": 2}
    rep = codec.decode(codec.encode(plan_reply({**out, "candidates": cands}, mask_id="m", request_id=None,
                                               timing={}, spec=SPEC)))
    c = rep["candidates"]
    assert c["observations"].shape == (6, 32, 4) and c["tokens"].dtype == np.int64 and c["chosen"] == 2
    assert c["feasible"].tolist() == [True, False] * 3 and np.isnan(c["q"]).all()
    with pytest.raises(ValueError, match="candidates"):
        plan_reply({**out, "candidates": {**cands, "tokens": np.arange(5)}}, mask_id="m", request_id=None,
                   timing={}, spec=SPEC)


def test_sim_messages_carry_a_checksum_that_detects_tampering():
    arrays = {"observations": np.zeros((5, 4), np.float32), "actions": np.ones((5, 2), np.float32)}
    msg = traj_message(env="maze2d", run="r1", episode=3, arrays=arrays, meta={"success": True}, seq=1)
    assert msg["sha256"] == traj_digest(arrays, {"success": True})
    back = check_sim_message(codec.decode(codec.encode(msg)))
    assert back["episode"] == "3"
    tampered = codec.decode(codec.encode(msg))
    tampered["arrays"]["actions"][0, 0] = 0.5
    with pytest.raises(ProtocolError):
        check_sim_message(tampered)
    assert back["demo_id"] is None
    d = demo_message(env="maze2d", run="r1", demo=DEMO, demo_id="T1")
    back = check_sim_message(codec.decode(codec.encode(d)))
    assert back["kind"] == "demo" and back["demo_id"] == "T1" and back["episode"] is None
    with pytest.raises(ProtocolError):
        check_sim_message({**d, "run": "a/b"})
    with pytest.raises(ProtocolError):
        check_sim_message({**d, "demo_id": "a b"})
    with pytest.raises(ProtocolError, match="schema"):
        check_sim_message({**d, "schema": 1})
    t = traj_message(env="maze2d", run="r1", episode="T1-0000", arrays=arrays, demo_id="T1")
    assert check_sim_message(codec.decode(codec.encode(t)))["demo_id"] == "T1"


def test_json_replies_for_stock_tools():
    import json

    from shared.protocol import json_bytes, wants_json

    assert wants_json("format=json") and wants_json("a=1;format=JSON") and not wants_json("")
    assert not wants_json("format=msgpack") and not wants_json(None)
    info = info_reply(env="maze2d", spec=SPEC, codebook_size=240, manifest_hash="abc", server_version="1",
                      server_id="s1")
    back = json.loads(json_bytes({**info, "x": np.arange(3), "q": float("nan")}))
    assert back["env"] == "maze2d" and back["x"] == [0, 1, 2] and back["q"] is None


def test_an_image_state_travels_as_its_frame_or_flattened():
    """VisualNav's env gives (64, 64, 3) uint8 frames: a plan request may carry one as it is or
    flattened row-major, as uint8 or float32; the server reads the same (state_dim,) float32 state."""
    from shared.protocol import Dims, parse_plan_request
    from sim_client.worlds import get_world

    spec = get_world("visualnav").spec
    dims = Dims.from_spec(spec)
    assert dims.obs_shape == (64, 64, 3)
    frame = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    states = [parse_plan_request(codec.encode({"state": s, "mask_id": "m"}), dims).state
              for s in (frame, frame.reshape(-1), frame.astype(np.float32), frame.reshape(-1).astype(np.float32))]
    for s in states:
        assert s.dtype == np.float32 and s.shape == (spec.state_dim,) and np.array_equal(s, states[0])
    assert np.array_equal(states[0], frame.reshape(-1).astype(np.float32))
    with pytest.raises(ProtocolError):                  # any other shape is still refused
        parse_plan_request(codec.encode({"state": frame[:32], "mask_id": "m"}), dims)
