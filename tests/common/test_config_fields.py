"""The typed-field checker every config loader uses: TOML values against dataclass annotations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from common.config_fields import named_problem, shown, table_problem, value_problem


@dataclass(frozen=True)
class Inner:
    bins: int = 3
    rows: tuple[int, ...] | None = None


@dataclass(frozen=True)
class Outer:
    rate_hz: float = 1.0
    name: str = "a"
    on: bool = True
    inner: Inner = field(default_factory=Inner)


@pytest.mark.parametrize(
    ("value", "kind", "problem"),
    [
        ("x", int, "expected an integer, got 'x'"),
        (True, int, "expected an integer, got True"),
        (2.0, int, "expected an integer, got 2.0"),
        ("x", float, "expected a number, got 'x'"),
        (False, float, "expected a number, got False"),
        (float("inf"), float, "expected a finite number, got inf"),
        (float("nan"), float, "expected a finite number, got nan"),
        ("no", bool, "expected true or false, got 'no'"),
        (1, bool, "expected true or false, got 1"),
        (5, str, "expected a string, got 5"),
        (5, list[float], "expected an array, got 5"),
        ("x", float | None, "expected a number, got 'x'"),
        (3, Inner, "expected a table, got 3"),
    ],
)
def test_wrong_kinds_are_named(value: Any, kind: Any, problem: str) -> None:
    assert value_problem(value, kind) == problem


@pytest.mark.parametrize(
    ("value", "kind"),
    [
        (3, int),
        (3, float),
        (2.5, float),
        (True, bool),
        ("s", str),
        (None, float | None),
        ([1, 2.5], list[float]),
        ({}, Inner),
        ("anything", Any),
    ],
)
def test_right_kinds_pass(value: Any, kind: Any) -> None:
    assert value_problem(value, kind) is None


def test_nested_tables_and_arrays_name_the_wrong_part() -> None:
    assert table_problem(Outer, {"rate_hz": 2, "inner": {"rows": [1, "b"]}}) == (
        "inner.rows[1]",
        "expected an integer, got 'b'",
    )
    assert table_problem(Outer, {"inner": {"bins": 2.5}}) == (
        "inner.bins",
        "expected an integer, got 2.5",
    )
    assert (
        table_problem(Outer, {"on": False, "unknown": object()}) is None
    )  # unknown keys are the loader's
    assert named_problem([[0, 0], [1, "y"]], list[list[float]], "points_m") == (
        "points_m[1][1]",
        "expected a number, got 'y'",
    )


def test_long_values_are_cut_in_messages() -> None:
    text = shown("z" * 500)
    assert len(text) == 40 and text.endswith("...")
