"""Checkpoint files: atomic writes (write, then rename) of tensors and plain values, read back
with `torch.load(weights_only=True)`: no pickle of arbitrary objects, on disk or anywhere.

numpy arrays and random-generator states are converted to tensors and plain ints here, so
every component's `state_dict()` may return them as they are.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.run.errors import CheckpointError


def to_storable(value: Any) -> Any:
    """numpy arrays -> tensors, numpy scalars -> Python numbers, recursively."""
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: to_storable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_storable(v) for v in value]
    return value


def save(path: Path, state: dict[str, Any]) -> float:
    """Write `state` to `path` atomically; returns the seconds it took."""
    start = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        torch.save(to_storable(state), f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return time.perf_counter() - start


def load(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by `save` (tensors and plain values only); CheckpointError
    naming the file when it is missing, truncated or not a checkpoint."""
    try:
        state = torch.load(Path(path), weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as exc:  # torch's unpickler and zip reader raise many kinds for a bad file
        raise CheckpointError(f"{path}: not a readable checkpoint, truncated or corrupted "
                              f"({type(exc).__name__}); nothing was changed") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a checkpoint (a {type(state).__name__})")
    return state


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's bit-generator state, as plain values."""
    return rng.bit_generator.state


def set_generator_state(rng: np.random.Generator, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state


def global_rng_state() -> dict[str, Any]:
    """torch's and numpy's global generators."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "numpy": {"kind": kind, "keys": keys, "pos": pos, "has_gauss": has_gauss,
                      "cached": cached}}


def set_global_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], np.asarray(n["keys"], dtype=np.uint32), n["pos"],
                         n["has_gauss"], n["cached"]))


@dataclass(frozen=True)
class Declared:
    """What one process checkpoints, declared once and used both ways by `capture`/`restore`:
    `components` are attributes with state_dict()/load_state_dict() (None: the method has none),
    `values` plain attributes, `counters` Counter attributes (stored as dicts). The global
    random generators are always saved, and restored last."""

    components: tuple[str, ...] = ()
    values: tuple[str, ...] = ()
    counters: tuple[str, ...] = ()


def capture(owner: Any, declared: Declared, **extra: Any) -> dict[str, Any]:
    """The state `declared` names on `owner`, plus `extra` values only the owner can derive."""
    state: dict[str, Any] = {}
    for name in declared.components:
        component = getattr(owner, name)
        state[name] = component.state_dict() if component is not None else None
    state.update({name: getattr(owner, name) for name in declared.values})
    state.update({name: dict(getattr(owner, name)) for name in declared.counters})
    return {**state, **extra, "rng": global_rng_state()}


def restore(owner: Any, declared: Declared, state: dict[str, Any]) -> None:
    """Put `capture`'s state back onto `owner`; the owner reads its own `extra` values."""
    for name in declared.components:
        component = getattr(owner, name)
        if component is not None:
            component.load_state_dict(state[name])
    for name in declared.values:
        setattr(owner, name, state[name])
    for name in declared.counters:
        setattr(owner, name, Counter(state[name]))
    set_global_rng_state(state["rng"])
