"""The one config idiom: param(...) fields in Section tables, composed by Sections."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import pytest

from dmrac.adaptive.config import AdaptiveConfig
from dmrac.companion.config import CompanionConfig
from dmrac.configtools import Section, Sections, Spec, fail, param, subtable, text
from dmrac.errors import ConfigError
from dmrac.experiment import config as experiment_config
from dmrac.plant_sitl.config import PlantConfig, Px4Config


def _odd(key: str, value: Any, spec: Spec) -> int:
    if not isinstance(value, int) or value % 2 == 0:
        raise fail(key, "an odd integer", value)
    return value


@dataclasses.dataclass(frozen=True)
class Demo(Section):
    section: ClassVar[str] = "demo"
    rate_hz: float = param(50.0, lo=0.0, hi=100.0, unit="Hz", source="a datasheet")
    ratio: float = param(0.5, lo=0.0, hi=1.0, interval=False)
    count: int = param(3, integer=True, lo=1)
    mode: int = param(0, lo=0, hi=7, choices=(0, 3, 7))
    angle: int = param(45, lo=0, hi=90, whole=True, parameter=False)
    gains: tuple[float, ...] = param([1.0, 2.0, 3.0], size=3, scalar=True, positive=True)
    rows: tuple = param([[0.0, 0.0], [1.0, 1.0]], rows=2, size=2)
    name: str = param("a", choices=("a", "b"))
    path: str = param("", empty=True, expected='a path or ""')
    on: bool = param(True, expected="a bool")
    limit: float | None = param(None, nonneg=True, optional=True)
    odd: int = param(1, kind=_odd)

    def check(self) -> None:
        if self.limit is not None and self.limit > self.rate_hz:
            raise fail(f"{self.section}.limit", "at most rate_hz", self.limit)


def test_each_kind_is_normalised():
    demo = Demo.from_dict(
        {"rate_hz": 10, "mode": 3.0, "angle": 30.0, "gains": 2, "rows": [[1, 2], [3, 4]]}
    )
    assert demo.rate_hz == 10.0 and isinstance(demo.rate_hz, float)
    assert demo.mode == 3 and isinstance(demo.mode, int)
    assert demo.angle == 30 and isinstance(demo.angle, int)
    assert demo.gains == (2.0, 2.0, 2.0)
    assert demo.rows == ((1.0, 2.0), (3.0, 4.0))
    assert Demo().to_dict() == {
        "rate_hz": 50.0,
        "ratio": 0.5,
        "count": 3,
        "mode": 0,
        "angle": 45,
        "gains": [1.0, 2.0, 3.0],
        "rows": [[0.0, 0.0], [1.0, 1.0]],
        "name": "a",
        "path": "",
        "on": True,
        "odd": 1,
    }


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("rate_hz", 200, "config demo.rate_hz: expected a number in [0, 100], got 200"),
        ("rate_hz", "fast", "config demo.rate_hz: expected a finite number, got 'fast'"),
        ("ratio", 2, "config demo.ratio: expected a number >= 0 and <= 1, got 2"),
        ("count", 1.0, "config demo.count: expected an integer >= 1, got 1.0"),
        ("mode", 4, "config demo.mode: expected one of [0, 3, 7], got 4"),
        ("mode", "x", "config demo.mode: expected a finite number, got 'x'"),
        ("angle", 30.5, "config demo.angle: expected a whole number, got 30.5"),
        ("gains", [1, 2], "config demo.gains: expected a list of 3 numbers, got [1, 2]"),
        ("gains", [1, 0, 1], "config demo.gains[1]: expected a positive number, got 0"),
        ("rows", [[1, 2]], "config demo.rows: expected a list of 2 lists of 2 numbers"),
        ("name", "c", "config demo.name: expected one of ['a', 'b'], got 'c'"),
        ("path", 3, 'config demo.path: expected a path or "", got 3'),
        ("on", 1, "config demo.on: expected a bool, got 1"),
        ("limit", -1, "config demo.limit: expected a non-negative number, got -1"),
        ("limit", 60, "config demo.limit: expected at most rate_hz, got 60"),
        ("odd", 2, "config demo.odd: expected an odd integer, got 2"),
        ("nope", 1, "config demo.nope: unknown key (known: ["),
    ],
)
def test_errors_name_the_key_and_the_value(key, value, message):
    with pytest.raises(ConfigError) as err:
        Demo.from_dict({key: value})
    assert str(err.value).startswith(message)


def test_direct_construction_and_replace_are_checked_too():
    with pytest.raises(ConfigError, match=r"demo\.count"):
        Demo(count=0)
    with pytest.raises(ConfigError, match=r"demo\.rate_hz"):
        Demo().replace(rate_hz=-1.0)
    assert Demo().replace(limit=5).limit == 5.0


def test_describe_lists_each_key_with_its_spec():
    rows = {key: (default, spec) for key, default, spec in Demo.describe()}
    default, spec = rows["demo.rate_hz"]
    assert (default, spec.unit, spec.source, spec.hi) == (50.0, "Hz", "a datasheet", 100.0)
    assert rows["demo.angle"][1].parameter is False


@dataclasses.dataclass(frozen=True)
class Inner(Sections):
    where: ClassVar[str] = "inner"
    top: ClassVar[bool] = False

    level: float = param(1.0, positive=True)
    demo: Demo = Demo()


@dataclasses.dataclass(frozen=True, kw_only=True)
class Outer(Sections):
    DEFAULTS: ClassVar[dict[str, Any]] = {"inner": {"demo": {"count": 7}}}
    what: ClassVar[str] = "section"

    title: str = param(kind=text)
    extra: dict = param({}, kind=subtable)
    inner: Inner = Inner()
    derived: int = dataclasses.field(init=False, default=0)

    def check(self) -> None:
        self._set("derived", len(self.title))


def test_sections_compose_tables_keys_defaults_and_derived_values():
    cfg = Outer.from_dict({"title": "abc", "inner": {"level": 2, "demo": {"rate_hz": 5}}})
    assert cfg.inner.level == 2.0
    assert cfg.inner.demo.count == 7  # DEFAULTS under the given table
    assert cfg.inner.demo.rate_hz == 5.0
    assert cfg.derived == 3
    data = cfg.to_dict()
    assert "derived" not in data
    assert Outer.from_dict(data) == cfg
    assert Outer.from_dict({"title": "x"}).inner == Inner()  # absent table: the default


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "config: missing keys ['title']"),
        ({"title": ""}, "config title: expected a non-empty string, got ''"),
        ({"title": "x", "extra": 3}, "config extra: expected a table, got 3"),
        ({"title": "x", "nope": {}}, "config nope: unknown section (known: ["),
        ({"title": "x", "derived": 1}, "config derived: unknown section (known: ["),
        ({"title": "x", "inner": {"level": 0}}, "config inner.level: expected a positive"),
        ({"title": "x", "inner": {"zz": 0}}, "config inner.zz: unknown key (known: ["),
        ({"title": "x", "inner": 3}, "config inner: expected a table of keys, got 3"),
    ],
)
def test_sections_errors_name_the_key(data, message):
    with pytest.raises(ConfigError) as err:
        Outer.from_dict(data)
    assert str(err.value).startswith(message)


def test_a_table_of_the_wrong_type_is_refused():
    with pytest.raises(ConfigError, match=r"config inner\.demo: expected Demo, got 3"):
        Inner(demo=3)  # type: ignore[arg-type]


def _sections(root: type) -> list[type]:
    out, todo = [], [root]
    while todo:
        kind = todo.pop()
        out.append(kind)
        todo += list(kind.tables().values()) if issubclass(kind, Sections) else []
        todo += [get() for get in getattr(kind, "INLINE", {}).values()]
    return out


ROOTS = [PlantConfig, CompanionConfig, AdaptiveConfig, experiment_config.ExperimentConfig]


@pytest.mark.parametrize("root", ROOTS, ids=lambda r: r.__name__)
def test_every_config_key_is_declared_with_param(root):
    """One idiom: each key of each table is a param(...) field (tables and derived values
    aside)."""
    for kind in _sections(root):
        tables = {*kind.tables(), *kind.INLINE} if issubclass(kind, Sections) else set()
        for f in dataclasses.fields(kind):
            if f.init and f.name not in tables:
                assert "spec" in f.metadata, f"{kind.__name__}.{f.name} is not a param(...)"


@pytest.mark.parametrize(
    "build",
    [
        lambda: PlantConfig.from_dict({}),
        lambda: CompanionConfig(),
        lambda: AdaptiveConfig(),
        lambda: experiment_config.load(),
    ],
    ids=["plant", "companion", "adaptive", "experiment"],
)
def test_to_dict_round_trips(build):
    cfg = build()
    assert type(cfg).from_dict(cfg.to_dict()) == cfg


def test_autopilot_parameters_are_the_fields_not_marked_otherwise():
    params = Px4Config().params()
    assert "COM_OF_LOSS_T" in params and "HOME_S" not in params and "READY_S" not in params
    assert Px4Config.is_integer("COM_OBL_RC_ACT") and Px4Config.is_integer("RTL_CONE_ANG")
    assert not Px4Config.is_integer("COM_OF_LOSS_T")
    assert Px4Config.check_param("RTL_CONE_ANG", 30.0) == 30.0
    with pytest.raises(ConfigError, match=r"config px4\.rtl_cone_ang: expected a whole number"):
        Px4Config.check_param("RTL_CONE_ANG", 30.5)
