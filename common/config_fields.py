"""Type checks of configuration values against the field types of the dataclass configs.

TOML hands over strings, integers, floats, booleans, arrays and tables; each frozen config
dataclass says, by its annotations, which kind every field takes. Checking a value against its
field's annotation *before* the dataclass is built turns a value of the wrong kind into one line
naming the field (``simulator.fps: expected a number, got 'fast'``) instead of a ``TypeError``
deep inside the first code that uses it. The loaders of all three packages use it, so a wrong
kind reads the same everywhere; each loader prefixes the file and raises its own error class.

Rules (strict, as TOML is typed): a ``bool`` field takes only ``true``/``false`` (never ``"no"``
or 1); an ``int`` field an integer (not a boolean; numpy's integers count, as code passes them);
a ``float`` field an integer or a float, and
only a finite one (``inf``/``nan`` would slip past every range check); a ``str`` field a string;
``X | None`` what X takes; ``tuple[X, ...]``/``list[X]`` an array of X; a nested config
dataclass a table, checked field by field. Unknown keys are left to the loaders (they list the
known ones).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Mapping
from typing import Any

_REPR_MAX = 40


def shown(value: Any) -> str:
    """A value as an error message quotes it: its repr, cut to a readable length."""
    text = repr(value)
    return text if len(text) <= _REPR_MAX else text[: _REPR_MAX - 3] + "..."


@functools.lru_cache(maxsize=128)
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of every field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def value_problem(value: Any, kind: Any) -> str | None:
    """What is wrong with ``value`` for a field annotated ``kind``, or None if nothing is.

    Kinds it does not know (``Any``, other classes) are not checked: the dataclass does that.
    """
    problem = _problem(value, kind, "")
    return None if problem is None else problem[1]


def named_problem(value: Any, kind: Any, name: str) -> tuple[str, str] | None:
    """Like `value_problem`, with the name of the wrong part: ``points_m[2][0]``,
    ``acsd.quantise``."""
    return _problem(value, kind, name)


def table_problem(cls: type, data: Mapping[str, Any]) -> tuple[str, str] | None:
    """The first (dotted field name, problem) of the table ``data`` for the dataclass ``cls``.

    Nested config dataclasses are checked field by field (``perception.acsd.lateral_bins``);
    keys that are not fields of ``cls`` are skipped.
    """
    types_ = field_types(cls)
    for key, value in data.items():
        if key in types_:
            problem = _problem(value, types_[key], str(key))
            if problem is not None:
                return problem
    return None


def _problem(value: Any, kind: Any, name: str) -> tuple[str, str] | None:
    origin = typing.get_origin(kind)
    if origin is typing.Union or origin is types.UnionType:
        options = typing.get_args(kind)
        if value is None and type(None) in options:
            return None
        rest = [k for k in options if k is not type(None)]
        if len(rest) == 1:
            return _problem(value, rest[0], name)
        return None  # a real union of several kinds: left to the dataclass
    if origin in (tuple, list) or kind in (tuple, list):
        args = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            return name, f"expected an array, got {shown(value)}"
        element = (
            args[0]
            if args and (origin is list or (len(args) == 2 and args[1] is Ellipsis))
            else None
        )
        if element is not None:
            for i, item in enumerate(value):
                problem = _problem(item, element, f"{name}[{i}]")
                if problem is not None:
                    return problem
        return None
    if kind is bool:
        return (
            None
            if isinstance(value, bool)
            else (name, f"expected true or false, got {shown(value)}")
        )
    if kind is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return None
        return name, f"expected an integer, got {shown(value)}"
    if kind is float:
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            if isinstance(value, numbers.Integral) or math.isfinite(value):
                return None
            return name, f"expected a finite number, got {value}"
        return name, f"expected a number, got {shown(value)}"
    if kind is str:
        return None if isinstance(value, str) else (name, f"expected a string, got {shown(value)}")
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        if not isinstance(value, Mapping):
            return name, f"expected a table, got {shown(value)}"
        problem = table_problem(kind, value)
        if problem is None:
            return None
        return (f"{name}.{problem[0]}" if name else problem[0]), problem[1]
    if kind in (dict, Mapping) or origin in (dict, Mapping):
        return (
            None if isinstance(value, Mapping) else (name, f"expected a table, got {shown(value)}")
        )
    return None


def positive_int_arg(text: str) -> int:
    """argparse type for a count given on the command line: an integer >= 1."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
