"""The declarative configuration layer: kinds, ranges, choices, nesting, the one wording."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import pytest

from common.config import Config, ConfigError, setting


class InnerError(ValueError):
    pass


@dataclass(frozen=True)
class Inner(Config):
    section: ClassVar[str] = "inner"
    error: ClassVar[type[Exception]] = InnerError

    rate_hz: float = setting(25.0, gt=0.0, le=1000.0)
    mode: str = setting("even", choices=("even", "odd", "both"))
    band: int = setting(1, ge=1, test=lambda v: v % 2 == 1, test_says="must be odd")


@dataclass(frozen=True)
class Outer(Config):
    section: ClassVar[str] = "outer"

    count: int = setting(3, ge=2, lt=10)
    rows: tuple[int, ...] | None = None
    limit: float | None = setting(None, ge=0.0)
    inner: Inner = setting(factory=Inner)
    flag: bool = False

    def check(self) -> None:
        if self.rows is not None and len(self.rows) > self.count:
            raise self.invalid("rows", f"needs at most count={self.count} rows")


def test_defaults_and_coercion() -> None:
    o = Outer.from_mapping({"rows": [1, 2], "inner": {"rate_hz": 50}, "limit": 3})
    assert o.rows == (1, 2)
    assert o.inner == Inner(rate_hz=50.0)
    assert isinstance(o.inner.rate_hz, float) and isinstance(o.limit, float)
    assert Outer.from_mapping(o.to_mapping()) == o


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"count": 1}, r"^outer\.count: must be in \[2, 10\), got 1$"),
        ({"count": 10}, r"^outer\.count: must be in \[2, 10\), got 10$"),
        ({"count": 2.5}, r"^outer\.count: expected an integer, got 2\.5$"),
        ({"count": True}, r"^outer\.count: expected an integer, got True$"),
        ({"flag": "no"}, r"^outer\.flag: expected true or false, got 'no'$"),
        ({"limit": -1.0}, r"^outer\.limit: must be >= 0, got -1\.0$"),
        ({"limit": float("nan")}, r"^outer\.limit: expected a finite number, got nan$"),
        ({"rows": [1, "x"]}, r"^outer\.rows\[1\]: expected an integer, got 'x'$"),
        ({"rows": [1, 2, 3, 4]}, r"^outer\.rows: needs at most count=3 rows, got \(1, 2, 3, 4\)$"),
        (
            {"colour": 1, "count": 3},
            r"^outer: unknown field 'colour' \(known: count, flag, inner, limit, rows\)$",
        ),
        ({"inner": 5}, r"^outer\.inner: expected a table, got 5$"),
    ],
)
def test_one_wording_for_every_problem(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Outer.from_mapping(data)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"rate_hz": 0}, r"^outer\.inner\.rate_hz: must be in \(0, 1000\], got 0\.0$"),
        ({"mode": "all"}, r"^outer\.inner\.mode: must be one of even, odd, both, got 'all'$"),
        ({"band": 2}, r"^outer\.inner\.band: must be odd, got 2$"),
        (
            {"x": 1, "y": 2},
            r"^outer\.inner: unknown fields 'x', 'y' \(known: band, mode, rate_hz\)$",
        ),
    ],
)
def test_nested_tables_name_their_path(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Outer.from_mapping({"inner": data})


def test_direct_construction_is_checked_like_a_table() -> None:
    with pytest.raises(InnerError, match=r"^inner\.rate_hz: must be in \(0, 1000\], got -1\.0$"):
        Inner(rate_hz=-1.0)
    with pytest.raises(ConfigError, match=r"^outer: expected a table, got \[1\]$"):
        Outer.from_mapping([1])
    with pytest.raises(InnerError, match=r"^inner\.mode"):
        dataclasses.replace(Inner(), mode="x")  # a copy is checked like a new one


@dataclass(frozen=True)
class Tuned(Config):
    section: ClassVar[str] = "tuned"

    inner: Inner = setting(factory=lambda: Inner(rate_hz=50.0, band=3))
    outer: Outer = setting(factory=lambda: Outer(count=5, inner=Inner(mode="odd")))


def test_a_partial_sub_table_goes_on_top_of_the_fields_default() -> None:
    t = Tuned.from_mapping({"inner": {"mode": "both"}, "outer": {"inner": {"band": 5}}})
    assert t.inner == Inner(rate_hz=50.0, band=3, mode="both")
    assert t.outer == Outer(count=5, inner=Inner(mode="odd", band=5))
    assert Tuned.from_mapping({}) == Tuned()


class OuterError(ValueError):
    pass


@dataclass(frozen=True)
class Reader(Config):
    section: ClassVar[str] = "reader"
    error: ClassVar[type[Exception]] = OuterError

    inner: Inner = setting(factory=Inner)


def test_a_problem_in_a_nested_table_is_the_readers_error() -> None:
    with pytest.raises(OuterError, match=r"^reader\.inner\.band: must be odd, got 4$"):
        Reader.from_mapping({"inner": {"band": 4}})
    with pytest.raises(InnerError):
        Inner(band=4)  # built on its own: its own error
