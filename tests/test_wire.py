"""The wire: round trips and every rejection path of `decode`."""

import math

import msgpack
import numpy as np
import pytest

from common.bus import codec, wire
from common.bus.session import DropLog
from common.config import preset
from common.run.acting import ActingPolicy
from services.context import run_schemas
from services.schemas import schemas_without_weights


@pytest.fixture(scope="module")
def schemas():
    cfg = preset("bagsac").validate()
    return run_schemas(cfg)


def transitions(n=4, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "history": rng.uniform(-1, 1, (n, 75)), "action": rng.uniform(-1, 1, (n, 2)),
        "reward": rng.random(n), "terminal": np.zeros(n), "next_history": rng.uniform(-1, 1, (n, 75)),
        "state": rng.uniform(-1, 1, (n, 25)), "next_state": rng.uniform(-1, 1, (n, 25)),
        "policy_version": np.arange(n), "guided_step": np.array([1, 0] * (n // 2)),
    }


def raw_message(schemas, **changes):
    payload = wire.encode(schemas.transitions, {"sender": "a", "seq": 0, "first_batch": True}, transitions())
    raw = msgpack.unpackb(payload, raw=False)
    for key, value in changes.items():
        if value is DELETE:
            del raw[key]
        else:
            raw[key] = value
    return raw


DELETE = object()


def pack(raw):
    return msgpack.packb(raw, use_bin_type=True)


def test_transitions_round_trip(schemas):
    data = transitions()
    msg = wire.decode(wire.encode(schemas.transitions, {"sender": "actor-0", "seq": 3, "first_batch": True}, data),
                      schemas.transitions)
    assert msg.sender == "actor-0" and msg.scalars["seq"] == 3
    for k, v in data.items():
        spec = schemas.transitions.arrays[k]
        assert msg.arrays[k].dtype == np.dtype(spec.dtype)
        assert np.array_equal(msg.arrays[k], v.astype(spec.dtype))


def test_every_schema_round_trips(schemas):
    shapes = codec.array_shapes(ActingPolicy.fresh(preset("bagsac").validate()).modules())
    weights = {k: np.ones(v, dtype=np.float32) for k, v in shapes.items()}
    cases = [
        (schemas.weights, {"sender": "l", "policy_version": 5, "env_step": 9}, weights),
        (schemas.lam, {"sender": "e", "env_step": 1, "lambda": 0.5, "u": 0.1, "u_lo": None,
                       "u_hi": None, "calibrated": False}, {}),
        (schemas.lam, {"sender": "e", "env_step": 900, "lambda": 0.5, "u": None, "u_lo": None,
                       "u_hi": None, "calibrated": False}, {}),  # an ensemble that just joined
        (schemas.progress, {"sender": "l", "env_step": 1, "updates": 0, "policy_version": 0,
                            "lambda": 0.5, "updates_per_s": 0.0, "env_steps_per_s": 1.0,
                            "done": False, "inserted": {"actor-0": 1}, "starved_s": 0.5,
                            "held_s": 0.0}, {}),
        (schemas.episode, {"sender": "a", "env_step": 3, "episode_return": 1.5, "length": 3,
                           "crashed": True, "mean_speed": 20.0, "mean_abs_jerk": 1.0,
                           "policy_version": 0}, {}),
        (schemas.eval, {"sender": "a", "env_step": 3, "mean_return": 1.0, "std_return": 0.0,
                        "collision_rate": 0.0, "mean_speed": 1.0, "mean_length": 2.0,
                        "mean_abs_jerk": 0.5, "policy_version": 1, "seconds": 2.5,
                        "spells": {"blind_steps": 12, "blind_reward_per_step": 0.25}},
         {"returns": np.ones(5)}),
        (schemas.control, {"sender": "c", "command": "stop", "reason": "test"}, {}),
    ]
    for schema, scalars, arrays in cases:
        msg = wire.decode(wire.encode(schema, scalars, arrays), schema)
        assert msg.scalars == scalars
        assert msg.arrays.keys() == arrays.keys()


def test_vanilla_schema_has_no_state_columns():
    cfg = preset("sac").validate()
    s = run_schemas(cfg)
    assert not {"state", "next_state"} & s.transitions.arrays.keys()
    assert s.transitions.arrays["history"].shape == (wire.BATCH, 25)
    assert not any(k.startswith("guiding.") for k in s.weights.arrays)


def bad_array(schemas, name, **fields):
    raw = raw_message(schemas)
    raw["arrays"][name] = {**raw["arrays"][name], **fields}
    return pack(raw)


REJECTIONS = [
    ("garbage", lambda s: b"\xc1\xff\x00garbage", "not msgpack"),
    ("not a map", lambda s: pack([1, 2, 3]), "not a msgpack map"),
    ("wrong schema", lambda s: pack(raw_message(s, schema="bagsac.weights")), "schema"),
    ("wrong version", lambda s: pack(raw_message(s, version=3)), "version 3"),
    ("missing field", lambda s: pack(raw_message(s, seq=DELETE)), "missing field 'seq'"),
    ("wrong field type", lambda s: pack(raw_message(s, seq="x")), "field 'seq'"),
    ("bool as number", lambda s: pack(raw_message(s, seq=True)), "bool"),
    ("row offset beyond any actor's share", lambda s: pack(raw_message(s, seq=10**9)), "'seq'"),
    ("unknown field", lambda s: pack(raw_message(s, extra=1)), "unknown fields"),
    ("unknown column", lambda s: pack({**raw_message(s), "arrays": {
        **raw_message(s)["arrays"], "bonus": wire.encode_array(np.zeros(4, np.float32))}}),
     "arrays"),
    ("missing column", lambda s: pack({**raw_message(s), "arrays": {
        k: v for k, v in raw_message(s)["arrays"].items() if k != "reward"}}), "arrays"),
    ("wrong dtype", lambda s: bad_array(s, "reward", dtype="<f8"), "dtype"),
    ("wrong width", lambda s: bad_array(s, "history", shape=[4, 74]), "shape"),
    ("wrong rank", lambda s: bad_array(s, "reward", shape=[4, 1]), "shape"),
    ("batch mismatch", lambda s: bad_array(s, "reward", shape=[3],
                                           data=np.zeros(3, np.float32).tobytes()), "batch size"),
    ("short data", lambda s: bad_array(s, "reward", data=b"\x00" * 3), "bytes"),
    ("array not a map", lambda s: pack({**raw_message(s), "arrays": {
        **raw_message(s)["arrays"], "reward": [1.0, 2.0]}}), "array reward"),
    ("nan in array", lambda s: bad_array(s, "reward", data=np.array(
        [0, math.nan, 0, 0], np.float32).tobytes()), "non-finite"),
    ("inf in array", lambda s: bad_array(s, "action", data=np.full(
        (4, 2), np.inf, np.float32).tobytes()), "non-finite"),
]


@pytest.mark.parametrize("name, make, reason", REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_bad_payloads_are_rejected_with_a_reason(schemas, name, make, reason):
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(make(schemas), schemas.transitions)


def test_size_cap(schemas):
    payload = wire.encode(schemas.transitions, {"sender": "a", "seq": 0, "first_batch": True}, transitions(n=64))
    with pytest.raises(wire.WireError, match="exceeds the cap"):
        wire.decode(payload, schemas.transitions, max_bytes=len(payload) - 1)


def test_non_finite_scalars_and_bad_maps_are_rejected(schemas):
    good = {"sender": "e", "env_step": 1, "lambda": 0.5, "u": 0.1, "u_lo": 0.0, "u_hi": 1.0,
            "calibrated": True}
    for bad in ({"u": math.nan}, {"lambda": math.inf}):
        with pytest.raises(wire.WireError, match="non-finite"):
            wire.decode(wire.encode(schemas.lam, {**good, **bad}, {}), schemas.lam)
    progress = {"sender": "l", "env_step": 1, "updates": 0, "policy_version": 0, "lambda": 0.5,
                "updates_per_s": 0.0, "env_steps_per_s": 1.0, "done": False,
                "inserted": {"actor-0": "many"}, "starved_s": 0.0, "held_s": 0.0}
    with pytest.raises(wire.WireError, match="map of names to integers"):
        wire.decode(wire.encode(schemas.progress, progress, {}), schemas.progress)


def test_reserved_field_names_are_refused():
    with pytest.raises(ValueError, match="reserved"):
        wire.Schema("x", 1, {"version": int})


def test_drop_log_counts_per_key_and_prints_once(capsys):
    log = DropLog("learner-0", "bagsac/r/")
    for _ in range(3):
        log.drop("bagsac/r/transitions/actor-9", "bad shape")
    log.drop("bagsac/r/lambda", "not msgpack")
    assert log.counts == {"transitions/actor-9": 3, "lambda": 1} and log.total == 4
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and "transitions/actor-9" in lines[0] and "bad shape" in lines[0]


def test_map_fields_hold_names_to_finite_numbers_of_their_kind():
    """The progress message's `inserted` maps names to integers, the eval's `spells` to finite
    numbers: anything else in either is refused with a line naming the field."""
    schemas = schemas_without_weights(preset("bagsac").validate())
    base = {"sender": "a", "env_step": 3, "mean_return": 1.0, "std_return": 0.0,
            "collision_rate": 0.0, "mean_speed": 1.0, "mean_length": 2.0, "mean_abs_jerk": 0.5,
            "policy_version": 1, "seconds": 2.5}
    for bad in ({"blind_steps": "12"}, {"blind_steps": float("nan")}, {"x": True}, [1]):
        payload = wire.encode(schemas.eval, {**base, "spells": bad}, {"returns": np.ones(2)})
        with pytest.raises(wire.WireError, match="field 'spells'"):
            wire.decode(payload, schemas.eval)
    progress = {"sender": "l", "env_step": 1, "updates": 0, "policy_version": 0, "lambda": 0.5,
                "updates_per_s": 0.0, "env_steps_per_s": 1.0, "done": False,
                "inserted": {"actor-0": 1.5}, "starved_s": 0.5, "held_s": 0.0}
    with pytest.raises(wire.WireError, match="field 'inserted'.*integers"):
        wire.decode(wire.encode(schemas.progress, progress, {}), schemas.progress)
