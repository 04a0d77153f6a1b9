"""The parameter declaration machinery: ``spec`` fields and dataclass <-> nested-dict conversion.

A parameter is a dataclass field made with :func:`spec`; its metadata (unit, source, range,
description, run-time mutability) is the one definition that the YAML file, the ROS 2
declarations and the documentation are derived from. Nothing here reads files (``io.param_file``
does) or knows a node.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import field
from typing import Any, Iterator


class ParameterError(ValueError):
    """A parameter file or value is invalid; the message names the parameter."""


def spec(default, unit: str, source: str, description: str,
         low: float | None = None, high: float | None = None,
         choices: tuple[str, ...] | None = None, low_open: bool = False, high_open: bool = False,
         mutable: tuple[str, ...] = ()):
    """A dataclass field carrying what a user needs to tune it.

    ``low``/``high`` bound the value (for lists: every element); ``low_open`` /
    ``high_open`` make a bound exclusive (``> low``, ``< high``). ``mutable``: the nodes
    (detector, evaluator, bench) that apply a change of it at run time; elsewhere, and for any
    parameter without it, a change is refused until the node restarts.
    """
    meta = dict(unit=unit, source=source, description=description, low=low,
                high=high, choices=choices, low_open=low_open, high_open=high_open, mutable=mutable)
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def iter_fields(obj_or_cls, prefix: str = "") -> Iterator[tuple[str, dataclasses.Field, Any]]:
    """Yield (dotted name, field, value or default) for every leaf parameter."""
    for f in dataclasses.fields(obj_or_cls):
        name = f"{prefix}{f.name}"
        if isinstance(obj_or_cls, type):
            value = f.default_factory() if f.default is dataclasses.MISSING else f.default
        else:
            value = getattr(obj_or_cls, f.name)
        if dataclasses.is_dataclass(value):
            yield from iter_fields(value, name + ".")
        else:
            yield name, f, value


def _check_number(name: str, value, meta: dict, want_int: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"parameter '{name}': expected a number, got {value!r}")
    if want_int and not isinstance(value, int):  # ROS 2 types 200.0 as a double: refuse it here too
        raise ParameterError(f"parameter '{name}': expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"parameter '{name}': must be finite, got {value!r}")
    low, high = meta.get("low"), meta.get("high")
    if low is not None and (value < low or (meta.get("low_open") and value == low)):
        op = ">" if meta.get("low_open") else ">="
        raise ParameterError(f"parameter '{name}': must be {op} {low}, got {value!r}")
    if high is not None and (value > high or (meta.get("high_open") and value == high)):
        op = "<" if meta.get("high_open") else "<="
        raise ParameterError(f"parameter '{name}': must be {op} {high}, got {value!r}")
    return int(value) if want_int else float(value)


def check_value(name: str, f: dataclasses.Field, value):
    """Validate one value against its field; return it converted, or raise ParameterError."""
    meta = f.metadata
    if f.type in ("str", str):
        if not isinstance(value, str):
            raise ParameterError(f"parameter '{name}': expected a string, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ParameterError(f"parameter '{name}': must be one of {list(meta['choices'])}, got {value!r}")
        return value
    if f.type in ("list", list):
        if not isinstance(value, (list, tuple)) or not value:
            raise ParameterError(f"parameter '{name}': expected a non-empty list of numbers, got {value!r}")
        return [_check_number(f"{name}[{i}]", v, meta, False) for i, v in enumerate(value)]
    if f.type in ("bool", bool):
        if not isinstance(value, bool):
            raise ParameterError(f"parameter '{name}': expected true/false, got {value!r}")
        return value
    return _check_number(name, value, meta, f.type in ("int", int))


def from_dict(cls, data: dict, prefix: str = ""):
    """Build dataclass ``cls`` from a nested dict, rejecting unknown keys and bad values."""
    if not isinstance(data, dict):
        raise ParameterError(f"parameter section '{prefix.rstrip('.') or '/'}': expected a mapping")
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ParameterError(f"unknown parameter '{prefix}{key}'")
    kwargs = {}
    for name, f in known.items():
        if name not in data:
            continue
        sub = f.default_factory if f.default is dataclasses.MISSING else None
        if sub is not None and dataclasses.is_dataclass(sub):
            kwargs[name] = from_dict(sub, data[name], f"{prefix}{name}.")
        else:
            kwargs[name] = check_value(f"{prefix}{name}", f, data[name])
    return cls(**kwargs)


def to_dict(obj) -> dict:
    """Nested plain dict of a parameter dataclass (the ``ros__parameters`` body)."""
    return dataclasses.asdict(obj)


def flat_dict(obj) -> dict:
    """Dotted-name -> value, as ROS 2 declares them."""
    return {name: value for name, _, value in iter_fields(obj)}


def unflatten(flat: dict) -> dict:
    """Dotted-name dict -> nested dict."""
    nested: dict = {}
    for name, value in flat.items():
        node = nested
        *parents, leaf = name.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return nested


def split_sections(params: dict, classes: dict[str, type]) -> dict:
    """Split a merged ros__parameters dict into dataclasses by top-level section.

    ``classes`` maps section name -> dataclass; a top-level key no class claims is an error.
    """
    for key in params:
        if key not in classes:
            raise ParameterError(f"unknown parameter '{key}'")
    return {name: from_dict(cls, params.get(name, {}), f"{name}.") for name, cls in classes.items()}
