"""Every configuration class of the three packages speaks through the one configuration layer."""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import re

import pytest

from common.config import Config, rule_of


def _all_modules() -> list[str]:
    names = []
    for package in ("common", "bridge", "simulator_pc", "system_pc"):
        mod = importlib.import_module(package)
        names.append(package)
        for info in pkgutil.walk_packages(mod.__path__, prefix=f"{package}."):
            if info.name.endswith("__main__"):
                continue
            names.append(info.name)
    return names


def _config_like_classes() -> list[type]:
    """Dataclasses that configure something: named *Config / *Settings / *Params, or read from
    a table (``from_mapping`` / ``from_toml``)."""
    found: dict[str, type] = {}
    for name in _all_modules():
        module = importlib.import_module(name)
        for value in vars(module).values():
            if not (isinstance(value, type) and dataclasses.is_dataclass(value)):
                continue
            if value.__module__ != module.__name__ or value.__module__.startswith("tests"):
                continue
            if value.__name__.startswith("_"):
                continue
            named = re.search(r"(Config|Settings|Params)$", value.__name__)
            loads = "from_mapping" in vars(value) or "from_toml" in vars(value)
            if named or loads or issubclass(value, Config):
                found[f"{value.__module__}.{value.__qualname__}"] = value
    return [found[k] for k in sorted(found)]


CLASSES = _config_like_classes()


def test_the_scan_finds_the_config_classes() -> None:
    names = {c.__name__ for c in CLASSES}
    assert {"AgentConfig", "MarkConfig", "NoiseConfig", "CameraConfig", "ZenohConfig"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_config_class_derives_from_the_one_layer(cls: type) -> None:
    assert issubclass(cls, Config), f"{cls.__module__}.{cls.__name__} does not derive from Config"
    assert cls.__dataclass_params__.frozen  # type: ignore[attr-defined]
    assert issubclass(cls.error, ValueError)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_an_unknown_field_reads_the_same_everywhere(cls: type[Config]) -> None:
    with pytest.raises(cls.error, match=r": unknown field 'no_such_field' \(known: "):
        cls.from_mapping({"no_such_field": 1})


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_a_table_that_is_no_table_reads_the_same_everywhere(cls: type[Config]) -> None:
    with pytest.raises(cls.error, match=r": expected a table, got 3$"):
        cls.from_mapping(3)


def _ranged_fields() -> list[tuple[type[Config], str, float]]:
    """(class, field, a value just outside its declared range) for every ranged numeric field
    of a class that builds from defaults alone."""
    out = []
    for cls in CLASSES:
        try:
            cls()
        except (TypeError, ValueError):
            continue  # required fields, or defaults that need a value (zenoh's endpoints)
        for f in dataclasses.fields(cls):
            rule = rule_of(f)
            if rule is None:
                continue
            if rule.gt is not None:
                out.append((cls, f.name, rule.gt))
            elif rule.ge is not None:
                out.append((cls, f.name, rule.ge - 1.0))
            elif rule.lt is not None:
                out.append((cls, f.name, rule.lt))
            elif rule.le is not None:
                out.append((cls, f.name, rule.le + 1.0))
    return out


@pytest.mark.parametrize(
    ("cls", "name", "bad"), _ranged_fields(), ids=lambda v: getattr(v, "__name__", str(v))
)
def test_a_value_out_of_its_declared_range_is_refused_with_its_range(
    cls: type[Config], name: str, bad: float
) -> None:
    assert dataclasses.is_dataclass(cls)
    kinds = {f.name: f.type for f in dataclasses.fields(cls)}
    value: float | int = int(bad) if "int" in str(kinds[name]) and float(bad).is_integer() else bad
    if isinstance(value, float) and "int" in str(kinds[name]) and "float" not in str(kinds[name]):
        pytest.skip("an integer field whose bound is not an integer")
    with pytest.raises(cls.error, match=rf"\.{name}: must be "):
        cls.from_mapping({name: value})
