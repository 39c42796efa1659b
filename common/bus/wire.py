"""The wire format: msgpack maps with a schema name and version; numpy arrays as
{"dtype", "shape", "data"} maps, batched by column. No pickle.

    {"schema": "bagsac.transitions", "version": 1, "sender": "actor-0", ...scalars...,
     "arrays": {"history": {"dtype": "<f4", "shape": [B, 75], "data": <bytes>}, ...}}

`decode` validates everything against the run's config (schema, version, fields, dtypes,
shapes, at least one row, finite values within the env's and the method's bounds, size cap) and
raises WireError with a one-line reason. The `sender` field is a label only: who sent a message
is what its key says (common.bus.session.Inbox).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from common.algo.transitions import columns as transition_columns
from common.algo.transitions import row_shape
from common.bus.bounds import COUNT, ValueBounds, actor_share
from common.config import RunConfig
from common.env.spec import dims

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
BATCH = "B"  # a shape entry that stands for the batch size (same for all arrays of a message)


class WireError(ValueError):
    """A payload that must be dropped; the message says why."""


@dataclass(frozen=True)
class MapOf:
    """A scalar field holding a map of names to values of `kind` (finite numbers)."""

    kind: type | tuple[type, ...]


@dataclass(frozen=True)
class ArraySpec:
    dtype: str  # numpy dtype string, little-endian, e.g. "<f4"
    shape: tuple[int | str, ...]
    bounds: tuple[float, float] | None = None  # every element within [low, high]


@dataclass(frozen=True)
class Schema:
    """Scalar fields by Python type, and array fields by spec."""

    name: str
    version: int
    scalars: dict[str, type | tuple[type, ...]] = field(default_factory=dict)
    arrays: dict[str, ArraySpec] = field(default_factory=dict)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)  # numeric scalars

    def __post_init__(self) -> None:
        reserved = {"schema", "version", "arrays"} & set(self.scalars)
        if reserved:
            raise ValueError(f"schema {self.name}: field names {sorted(reserved)} are reserved")


def encode_array(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array)
    return {"dtype": array.dtype.str, "shape": list(array.shape), "data": array.tobytes()}


def encode(schema: Schema, scalars: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """Serialise a message of `schema`; arrays are cast to the schema's dtype."""
    message = {"schema": schema.name, "version": schema.version, **scalars,
               "arrays": {k: encode_array(np.asarray(v, dtype=schema.arrays[k].dtype))
                          for k, v in arrays.items()}}
    return msgpack.packb(message, use_bin_type=True)


@dataclass
class Message:
    schema: str
    scalars: dict[str, Any]
    arrays: dict[str, np.ndarray]
    origin: str = ""  # the sender, from the key it came on (set by the inbox)

    @property
    def sender(self) -> str:
        return str(self.scalars.get("sender", "?"))


def _decode_array(name: str, raw: Any, spec: ArraySpec, batch: list[int | None]) -> np.ndarray:
    if not isinstance(raw, dict) or set(raw) != {"dtype", "shape", "data"}:
        raise WireError(f"array {name}: expected a map of dtype, shape, data")
    if raw["dtype"] != spec.dtype:
        raise WireError(f"array {name}: dtype {raw['dtype']!r}, expected {spec.dtype!r}")
    shape = raw["shape"]
    if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise WireError(f"array {name}: bad shape {shape!r}")
    if len(shape) != len(spec.shape):
        raise WireError(f"array {name}: shape {shape}, expected {list(spec.shape)}")
    for got, want in zip(shape, spec.shape):
        if want == BATCH:
            if got == 0:
                raise WireError(f"array {name}: a batch of zero rows")
            if batch[0] is None:
                batch[0] = got
            if got != batch[0]:
                raise WireError(f"array {name}: batch size {got}, other columns have {batch[0]}")
        elif got != want:
            raise WireError(f"array {name}: shape {shape}, expected {list(spec.shape)}")
    data = raw["data"]
    dtype = np.dtype(spec.dtype)
    if not isinstance(data, bytes) or len(data) != dtype.itemsize * math.prod(shape):
        raise WireError(f"array {name}: data is not {math.prod(shape)} x {dtype.itemsize} bytes")
    array = np.frombuffer(data, dtype=dtype).reshape(shape)
    if dtype.kind == "f" and not np.isfinite(array).all():
        raise WireError(f"array {name}: non-finite values")
    if spec.bounds is not None and array.size and (
            array.min() < spec.bounds[0] or array.max() > spec.bounds[1]):
        raise WireError(f"array {name}: values in [{array.min():.4g}, {array.max():.4g}], "
                        f"outside [{spec.bounds[0]:.4g}, {spec.bounds[1]:.4g}]")
    return array


def decode(payload: bytes, schema: Schema, max_bytes: int = MAX_PAYLOAD_BYTES) -> Message:
    """Parse and validate one payload; raises WireError (never anything else) when it is bad."""
    if len(payload) > max_bytes:
        raise WireError(f"payload of {len(payload)} bytes exceeds the cap of {max_bytes}")
    try:
        raw = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(raw, dict):
        raise WireError("not a msgpack map")
    if raw.get("schema") != schema.name:
        raise WireError(f"schema {raw.get('schema')!r}, expected {schema.name!r}")
    if raw.get("version") != schema.version:
        raise WireError(f"{schema.name} version {raw.get('version')!r}, expected {schema.version}")
    scalars: dict[str, Any] = {}
    for name, kind in schema.scalars.items():
        if name not in raw:
            raise WireError(f"missing field {name!r}")
        value = raw[name]
        if isinstance(kind, MapOf):
            if not isinstance(value, dict) or not all(
                    isinstance(k, str) and isinstance(v, kind.kind) and not isinstance(v, bool)
                    and math.isfinite(v) for k, v in value.items()):
                raise WireError(f"field {name!r}: expected a map of names to "
                                f"{'integers' if kind.kind is int else 'finite numbers'}")
            scalars[name] = value
            continue
        if isinstance(value, bool) and kind in (int, float, (int, float)):
            raise WireError(f"field {name!r}: expected a number, got a bool")
        if not isinstance(value, kind):
            raise WireError(f"field {name!r}: wrong type {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise WireError(f"field {name!r}: non-finite value")
        low, high = schema.ranges.get(name, (-math.inf, math.inf))
        if isinstance(value, (int, float)) and not low <= value <= high:
            raise WireError(f"field {name!r}: {value!r} outside [{low:.4g}, {high:.4g}]")
        scalars[name] = value
    unknown = set(raw) - set(schema.scalars) - {"schema", "version", "arrays"}
    if unknown:
        raise WireError(f"unknown fields {sorted(unknown)}")
    arrays_raw = raw.get("arrays", {})
    if not isinstance(arrays_raw, dict) or set(arrays_raw) != set(schema.arrays):
        got = sorted(arrays_raw) if isinstance(arrays_raw, dict) else arrays_raw
        raise WireError(f"arrays {got}, expected {sorted(schema.arrays)}")
    batch: list[int | None] = [None]
    arrays = {name: _decode_array(name, arrays_raw[name], spec, batch)
              for name, spec in schema.arrays.items()}
    return Message(schema.name, scalars, arrays)


NUMBER = (int, float)
CONTROL = Schema("bagsac.control", 1, {"sender": str, "command": str, "reason": str})


class Schemas:
    """Every schema of a run, with shapes and value bounds resolved from its config."""

    def __init__(self, cfg: RunConfig, weight_shapes: dict[str, tuple[int, ...]],
                 bounds: ValueBounds, ensemble_shapes: dict[str, tuple[int, ...]] | None = None):
        total = cfg.train.total_steps
        lam, count, step = bounds.lam, COUNT, (0, total)
        widths = dims(cfg)
        columns = {c.name: ArraySpec(c.dtype, (BATCH, *row_shape(c, widths)), bounds.interval(c.bound))
                   for c in transition_columns(cfg)}
        # seq: the row offset of the batch's first row among its sender's rows; first_batch:
        # the first batch of this actor process (a restarted actor numbers from the learner's count)
        self.transitions = Schema("bagsac.transitions", 2, {"sender": str, "seq": int,
                                                           "first_batch": bool}, columns,
                                  {"seq": (0, actor_share(cfg))})
        self.episode = Schema("bagsac.episode", 1, {
            "sender": str, "env_step": int, "episode_return": NUMBER, "length": int,
            "crashed": bool, "mean_speed": NUMBER, "mean_abs_jerk": NUMBER, "policy_version": int},
            ranges={"env_step": count, "length": (1, math.inf), "policy_version": count})
        self.weights = Schema("bagsac.weights", 1, {"sender": str, "policy_version": int,
                                                     "env_step": int},
                              {k: ArraySpec("<f4", v) for k, v in weight_shapes.items()},
                              {"policy_version": count, "env_step": step})
        # the ensemble's forward models, for a learner that scores its own minibatch rows
        self.ensemble_weights = Schema(
            "bagsac.ensemble_weights", 1, {"sender": str, "env_step": int, "updates": int},
            {k: ArraySpec("<f4", v) for k, v in (ensemble_shapes or {}).items()},
            {"env_step": step, "updates": count})
        self.lam = Schema("bagsac.lambda", 1, {
            "sender": str, "env_step": int, "lambda": NUMBER, "u": (int, float, type(None)),
            "u_lo": (int, float, type(None)), "u_hi": (int, float, type(None)),
            "calibrated": bool},
            ranges={"env_step": step, "lambda": lam, "u": count, "u_lo": count, "u_hi": count})
        self.progress = Schema("bagsac.progress", 1, {
            "sender": str, "env_step": int, "updates": int, "policy_version": int, "lambda": NUMBER,
            "updates_per_s": NUMBER, "env_steps_per_s": NUMBER, "done": bool,
            "inserted": MapOf(int),  # inserted: transitions taken into replay, per actor id
            "starved_s": NUMBER,  # seconds the learner waited for data or lambda_t in training
            "held_s": NUMBER},  # and those it was held at an evaluation or checkpoint step
            ranges={"env_step": step, "updates": count, "policy_version": count, "lambda": lam,
                    "starved_s": count, "held_s": count})
        self.eval = Schema("bagsac.eval", 2, {
            "sender": str, "env_step": int, "mean_return": NUMBER, "std_return": NUMBER,
            "collision_rate": NUMBER, "mean_speed": NUMBER, "mean_length": NUMBER,
            "mean_abs_jerk": NUMBER, "policy_version": int, "seconds": NUMBER,
            "spells": MapOf(NUMBER)},  # inside and outside blind spells (blackout), else empty
            {"returns": ArraySpec("<f8", (BATCH,))},
            {"env_step": step, "collision_rate": (0.0, 1.0), "policy_version": count,
             "seconds": count})
        self.control = CONTROL
