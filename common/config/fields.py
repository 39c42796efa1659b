"""Setting, loading and comparing config fields by dotted name (`sac.tau`), with values
converted to the field's declared type."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any

from common.config.schema import ConfigError, RunConfig


def _coerce(path: str, value: Any, hint: Any) -> Any:
    """Convert `value` (possibly a CLI string) to the field type `hint`, or raise naming `path`."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            return None
        hint = next(arg for arg in typing.get_args(hint) if arg is not type(None))
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{path}: expected true/false, got {value!r}")
    if typing.get_origin(hint) is dict:
        if isinstance(value, str):
            try:
                value = json.loads(value)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{path}: expected a JSON object, got {value!r}") from exc
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping, got {value!r}")
        return value
    if hint in (int, float):
        try:
            if isinstance(value, bool):
                raise ValueError
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: expected a number, got {value!r}") from None
        if hint is int:
            if not number.is_integer():
                raise ConfigError(f"{path}: expected an integer, got {value!r}")
            return int(number)
        return number
    if not isinstance(value, str):
        raise ConfigError(f"{path}: expected a string, got {value!r}")
    return value


def set_field(cfg: RunConfig, dotted: str, value: Any) -> None:
    """Set `cfg.<dotted>` from a (string) value, converting to the field's declared type."""
    node: Any = cfg
    parts = dotted.split(".")
    for i, name in enumerate(parts):
        hints = typing.get_type_hints(type(node))
        if name not in hints:
            prefix = ".".join(parts[:i]) or "config"
            raise ConfigError(f"{dotted}: unknown field {name!r} in {prefix} "
                              f"(known: {', '.join(hints)})")
        if dataclasses.is_dataclass(hints[name]):
            if i == len(parts) - 1:
                raise ConfigError(f"{dotted}: is a section; set one of its fields")
            node = getattr(node, name)
        elif i == len(parts) - 1:
            setattr(node, name, _coerce(dotted, value, hints[name]))
        else:
            raise ConfigError(f"{dotted}: {'.'.join(parts[:i + 1])} is not a section")


def update_from_dict(cfg: RunConfig, values: dict[str, Any]) -> RunConfig:
    """Apply a nested mapping (e.g. a saved config.json) onto `cfg`; unknown keys are errors."""
    for key, value in values.items():
        if isinstance(value, dict) and dataclasses.is_dataclass(getattr(cfg, key, None)):
            for inner_key, inner_value in value.items():
                set_field(cfg, f"{key}.{inner_key}", inner_value)
        else:
            set_field(cfg, key, value)
    return cfg


def from_saved(values: dict[str, Any]) -> tuple[RunConfig, list[str]]:
    """A saved config.json of any earlier version, validated, and the dotted fields it holds
    that this version no longer knows (ignored: a removed field changes nothing here)."""
    cfg, removed = RunConfig(), []
    hints = typing.get_type_hints(RunConfig)
    for key, value in values.items():
        if key not in hints:
            removed.append(key)
        elif isinstance(value, dict) and dataclasses.is_dataclass(hints[key]):
            known = typing.get_type_hints(hints[key])
            for inner_key, inner_value in value.items():
                if inner_key in known:
                    set_field(cfg, f"{key}.{inner_key}", inner_value)
                else:
                    removed.append(f"{key}.{inner_key}")
        else:
            set_field(cfg, key, value)
    return cfg.validate(), removed


def from_dict(values: dict[str, Any]) -> RunConfig:
    """Rebuild a RunConfig from `to_dict()` output, validated."""
    return update_from_dict(RunConfig(), values).validate()


# Fields that may differ between the processes of one run: they change speed or paths, not
# results (env.accelerated's and env.compiled's trajectories are bit-identical to stock
# highway-env's).
PROCESS_LOCAL_FIELDS = ("runs_dir", "train.progress_every", "train.torch_threads",
                        "env.accelerated", "env.compiled", "cluster.placement")


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict) and key != "highway_config":
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def field_table(cfg: Any) -> list[tuple[str, str, Any]]:
    """Every field of `cfg` as (dotted name, declared type, value), in declaration order."""
    rows = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            rows += [(f"{f.name}.{name}", kind, v) for name, kind, v in field_table(value)]
        else:
            kind = typing.get_type_hints(type(cfg))[f.name]
            rows.append((f.name, getattr(kind, "__name__", str(kind)), value))
    return rows


_REQUIRED = object()


def lookup(values: dict[str, Any], dotted: str, default: Any = _REQUIRED) -> Any:
    """`values["a"]["b"]` for "a.b" in a nested dict (e.g. `to_dict()`); `default` if absent."""
    node: Any = values
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            if default is _REQUIRED:
                raise KeyError(dotted)
            return default
        node = node[part]
    return node


def config_differences(mine: dict[str, Any], theirs: dict[str, Any],
                       across_versions: bool = False) -> list[str]:
    """Fields (dotted) where two configs of one run disagree, ignoring process-local ones.

    `across_versions`: the configs may come from different versions of the code (a saved run
    against this code), so a field that only one side has (added or removed since, its default
    being the old behaviour) is no difference."""
    a, b = _flatten(mine), _flatten(theirs)
    keys = set(a) & set(b) if across_versions else set(a) | set(b)
    return sorted(k for k in keys if k not in PROCESS_LOCAL_FIELDS and a.get(k) != b.get(k))
