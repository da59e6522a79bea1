"""The one configuration layer: every frozen config dataclass declares its fields' types and
ranges once, and reads the same way from code, from TOML tables and from the command line.

A config class derives from `Config`, names its section and error class, and declares each
field with `setting` when it has a range or a set of choices::

    @dataclass(frozen=True)
    class AgentConfig(Config):
        section: ClassVar[str] = "agent"
        error: ClassVar[type[Exception]] = AgentConfigError

        alpha: float = setting(0.1, gt=0.0, le=1.0)
        method: str = setting("sarsa", choices=("sarsa", "qlearning"))

        def check(self) -> None:  # constraints between fields, if any
            if ...:
                raise self.invalid("alpha", "must be ... when ...")

Building one (``AgentConfig(alpha=2)``, ``AgentConfig.from_mapping(table)`` or
``AgentConfig.layered(layers)``) checks, in order, every field's kind (by its annotation, with
the `common.config_fields` rules: TOML is typed, so an ``int`` field takes no ``1.5`` and no
``true``), then its range and choices, then `Config.check`. A float field given an integer
stores the float, an array given for a tuple field the tuple, a table given for a nested config
field that config: the table goes on top of the field's default, sub-table by sub-table (so a
partial ``[learner.agent]`` table changes only the fields it names).

Every problem is one line in the same wording everywhere, prefixed by the dotted path of the
field (``learner.agent.alpha: must be in (0, 1], got 2.0``, ``perception.marks: unknown field
'rowz' (known: band_rows, far_m, ...)``), raised as the class's own ``error`` (a ``ValueError``
of its package's exception tree); a problem inside a nested table is raised as the error of
the class that read the table.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import numbers
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, ClassVar, Self, get_args, get_origin

from common.config_fields import field_types, named_problem, shown

_PREFIX: contextvars.ContextVar[str | None] = contextvars.ContextVar("config_prefix", default=None)
"""The dotted section of the config being built by `Config.from_mapping` (for nested tables)."""

_META = "rlsteer.setting"


@dataclasses.dataclass(frozen=True)
class Rule:
    """What a field accepts beyond its kind: bounds (inclusive ``ge``/``le``, exclusive
    ``gt``/``lt``), a set of ``choices``, and an extra ``test`` with the message of its failure."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[Any, ...] | None = None
    test: Callable[[Any], bool] | None = None
    test_says: str = ""

    def problem(self, value: Any) -> str | None:
        """What is wrong with a value of the right kind, or None (None values pass)."""
        if value is None:
            return None
        if self.choices is not None and value not in self.choices:
            return f"must be one of {', '.join(str(c) for c in self.choices)}, got {shown(value)}"
        is_number = isinstance(value, numbers.Real) and not isinstance(value, bool)
        if is_number and not self._in_range(value):
            return f"must be {self.range_text()}, got {shown(value)}"
        if self.test is not None and not self.test(value):
            return f"{self.test_says}, got {shown(value)}"
        return None

    def _in_range(self, v: Any) -> bool:
        return not (
            (self.ge is not None and v < self.ge)
            or (self.gt is not None and v <= self.gt)
            or (self.le is not None and v > self.le)
            or (self.lt is not None and v >= self.lt)
        )

    def range_text(self) -> str:
        """The range in interval notation: ``in (0, 1]``, ``>= 1``, ``< 200``."""
        low = self.ge if self.ge is not None else self.gt
        high = self.le if self.le is not None else self.lt
        if low is not None and high is not None:
            left = "[" if self.ge is not None else "("
            right = "]" if self.le is not None else ")"
            return f"in {left}{_num(low)}, {_num(high)}{right}"
        if low is not None:
            return f"{'>=' if self.ge is not None else '>'} {_num(low)}"
        if high is not None:
            return f"{'<=' if self.le is not None else '<'} {_num(high)}"
        return "any value"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(x)


def setting(
    default: Any = dataclasses.MISSING,
    *,
    factory: Callable[[], Any] | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
    test: Callable[[Any], bool] | None = None,
    test_says: str = "is not allowed",
) -> Any:
    """A dataclass field with its rule (see `Rule`); ``factory`` for a mutable or nested default."""
    options = tuple(choices) if choices is not None else None
    rule = Rule(ge, gt, le, lt, options, test, test_says)
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata={_META: rule})
    return dataclasses.field(default=default, metadata={_META: rule})


def rule_of(field: dataclasses.Field[Any]) -> Rule | None:
    """The `Rule` a field was declared with, or None."""
    rule = field.metadata.get(_META)
    return rule if isinstance(rule, Rule) else None


class ConfigError(ValueError):
    """Base of the config errors when a class names no error of its own package."""


@contextlib.contextmanager
def _section(prefix: str) -> Iterator[None]:
    token = _PREFIX.set(prefix)
    try:
        yield
    finally:
        _PREFIX.reset(token)


class Config:
    """Base of every frozen configuration dataclass (see the module docstring)."""

    section: ClassVar[str] = "config"
    """The table's name in TOML and in error messages (``agent``, ``marks``)."""
    error: ClassVar[type[Exception]] = ConfigError
    """The exception a problem raises: the package's own config error class."""

    def __post_init__(self) -> None:
        cls: type = type(self)
        types = field_types(cls)
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            kind = types[f.name]
            nested = _config_class(kind)
            if dataclasses.is_dataclass(kind) and isinstance(value, kind):  # type: ignore[arg-type]
                pass  # an instance of the field's class (a nested config: built and checked)
            elif nested is not None and isinstance(value, Mapping):
                table = _merged(_default_table(f), value)
                try:
                    value = nested.from_mapping(table, section=f"{self._where()}.{f.name}")
                except nested.error as exc:
                    if isinstance(exc, self.error):
                        raise
                    raise self.error(str(exc)) from exc  # the table's reader reports it
            else:
                problem = named_problem(value, kind, f.name)
                if problem is not None:
                    raise self.error(f"{self._where()}.{problem[0]}: {problem[1]}")
                value = _coerce(value, kind)
            why = _rule_problem(f, value)
            if why is not None:
                raise self.error(f"{self._where()}.{f.name}: {why}")
            object.__setattr__(self, f.name, value)
        self.check()

    def check(self) -> None:
        """Constraints between fields; raise ``self.invalid(name, why)``. None by default."""

    def invalid(self, name: str, why: str) -> Exception:
        """The error for field ``name``, its value quoted: ``raise self.invalid("n", "must …")``."""
        return self.error(f"{self._where()}.{name}: {why}, got {shown(getattr(self, name, None))}")

    @classmethod
    def _where(cls) -> str:
        return _PREFIX.get() or cls.section

    @classmethod
    def known_fields(cls) -> tuple[str, ...]:
        """The field names a table for this class may hold, sorted."""
        return tuple(sorted(f.name for f in dataclasses.fields(cls)))  # type: ignore[arg-type]

    @classmethod
    def from_mapping(cls, data: Any, *, section: str | None = None) -> Self:
        """Build from a TOML/JSON table: unknown keys, wrong kinds and out-of-range values are
        one-line errors of ``cls.error`` naming the dotted field."""
        where = section or _PREFIX.get() or cls.section
        if not isinstance(data, Mapping):
            raise cls.error(f"{where}: expected a table, got {shown(data)}")
        known = cls.known_fields()
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            names = ", ".join(f"'{k}'" for k in unknown)
            raise cls.error(
                f"{where}: unknown field{'s' if len(unknown) > 1 else ''} {names}"
                f" (known: {', '.join(known)})"
            )
        with _section(where):
            return cls(**dict(data))

    @classmethod
    def field_problem(cls, name: str, value: Any) -> str | None:
        """What is wrong with ``value`` for the field ``name`` on its own (kind, then rule), as
        ``field: problem`` (the field may be a nested path: ``rows[2]``), or None."""
        f = {f.name: f for f in dataclasses.fields(cls)}[name]  # type: ignore[arg-type]
        kind = field_types(cls)[name]  # type: ignore[arg-type]
        if _config_class(kind) is not None and isinstance(value, Mapping):
            return None  # a nested table is checked when it is built, with its own path
        problem = named_problem(value, kind, name)
        if problem is not None:
            return f"{problem[0]}: {problem[1]}"
        why = _rule_problem(f, _coerce(value, kind))
        return None if why is None else f"{name}: {why}"

    @classmethod
    def layered(cls, layers: Sequence[tuple[str, Mapping[str, Any] | None]]) -> Self:
        """The one place of precedence: defaults < each layer in order (a file's table, the
        environment, the command line …); a later layer's value wins.

        ``layers`` are ``(source, table)`` pairs; a None value in a table means "not given".
        A problem with one value is an error naming its source, the dotted field and the
        problem (``run.toml: simulator.fps: must be in [1, 1000], got 0.0``); constraints
        between fields are checked once everything is merged.
        """
        merged: dict[str, Any] = {}
        known = cls.known_fields()
        for source, table in layers:
            if table is None:
                continue
            if not isinstance(table, Mapping):
                raise cls.error(f"{source}: [{cls.section}] must be a table, got {shown(table)}")
            for key, value in table.items():
                if value is None:
                    continue
                if key not in known:
                    raise cls.error(
                        f"{source}: {cls.section}: unknown field '{key}' "
                        f"(known: {', '.join(known)})"
                    )
                problem = cls.field_problem(key, value)
                if problem is not None:
                    raise cls.error(f"{source}: {cls.section}.{problem}")
                merged[key] = value
        return cls(**merged)

    def to_mapping(self) -> dict[str, Any]:
        """A plain dict (TOML/JSON-ready; None fields left out) that `from_mapping` reads back."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None:
                continue
            if isinstance(value, Config):
                value = value.to_mapping()
            elif isinstance(value, tuple):
                value = [list(v) if isinstance(v, tuple) else v for v in value]
            out[f.name] = value
        return out


def _default_table(f: dataclasses.Field[Any]) -> dict[str, Any]:
    """The table of a nested config field's default (what a partial sub-table goes on top of)."""
    factory = f.default_factory
    default = factory() if factory is not dataclasses.MISSING else f.default
    return default.to_mapping() if isinstance(default, Config) else {}


def _merged(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``, sub-table by sub-table (a key of ``top`` wins, tables merge)."""
    out = dict(base)
    for key, value in top.items():
        below = out.get(key)
        if isinstance(value, Mapping) and isinstance(below, Mapping):
            out[key] = _merged(below, value)
        else:
            out[key] = value
    return out


def _rule_problem(f: dataclasses.Field[Any], value: Any) -> str | None:
    rule = rule_of(f)
    return None if rule is None else rule.problem(value)


def _config_class(kind: Any) -> type[Config] | None:
    """The `Config` subclass a field holds (``X`` or ``X | None``), or None."""
    if isinstance(kind, type) and issubclass(kind, Config):
        return kind
    args = [a for a in get_args(kind) if a is not type(None)]
    if len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], Config):
        return args[0]
    return None


def _coerce(value: Any, kind: Any) -> Any:
    """The stored form of a value that passed its kind's check: Python floats for float fields,
    ints for int fields, tuples for tuple fields (element by element)."""
    if value is None:
        return None
    args = [a for a in get_args(kind) if a is not type(None)]
    if get_origin(kind) is not tuple and len(args) == 1 and get_origin(kind) not in (list, dict):
        kind = args[0]  # X | None
    if isinstance(value, bool):
        return value
    if kind is float and isinstance(value, numbers.Real):
        return float(value)
    if kind is int and isinstance(value, numbers.Integral):
        return int(value)
    if get_origin(kind) is tuple and isinstance(value, list | tuple):
        targs = get_args(kind)
        if len(targs) == 2 and targs[1] is Ellipsis:
            return tuple(_coerce(v, targs[0]) for v in value)
        if targs and len(targs) == len(value):
            return tuple(_coerce(v, t) for v, t in zip(value, targs, strict=True))
        return tuple(value)
    return value


__all__ = ["Config", "ConfigError", "Rule", "rule_of", "setting"]
