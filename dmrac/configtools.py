"""Validation at the edge: every error names the key path and the value, as ConfigError.

The one config idiom of the adaptive core, the companion, the vehicle model, the plant and
the experiment: a table is a frozen dataclass :class:`Section` whose fields are made with
:func:`param` (default, range, kind, unit, source, doc: a :class:`Spec`), checked and
normalised when it is built, with :meth:`Section.check` for rules between fields; a config
is a :class:`Sections` of such tables (and top-level keys), with one from_dict / to_dict.

Underneath, pure functions check one value each and return it normalised (an int or float
as ``float``, a list as a tuple); a bad value raises :class:`dmrac.errors.ConfigError`
worded ``config KEY: expected WHAT, got VALUE``. The one I/O helper, :func:`read_toml`,
reads a config file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from dmrac.errors import ConfigError

T = TypeVar("T")


def fail(key: str, expected: str, value: Any) -> ConfigError:
    """The error for ``key``: ``config KEY: expected EXPECTED, got VALUE``."""
    return ConfigError(f"config {key}: expected {expected}, got {value!r}")


def unknown(key: str, known: Iterable[str], what: str = "key") -> ConfigError:
    """The error for a key (or section) ``key`` that is none of ``known``."""
    return ConfigError(f"config {key}: unknown {what} (known: {sorted(known)})")


def table(
    key: str, data: Any, known: Iterable[str], *, what: str = "key", top: bool = False
) -> Mapping[str, Any]:
    """``data`` as a table whose keys (or sections) are all in ``known``; ``key`` names the
    table, and prefixes the names of its keys unless ``top`` (the file's own level)."""
    if not isinstance(data, Mapping):
        raise fail(key, f"a table of {what}s", data)
    known = set(known)
    for name in data:
        if name not in known:
            raise unknown(name if top else f"{key}.{name}", known, what)
    return data


def _bound(x: float) -> str:
    return f"{x:g}"


def number(
    key: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
    nonneg: bool = False,
    interval: bool = True,
) -> float:
    """A finite number as ``float``, optionally > 0, >= 0, and in the closed range [lo, hi].

    A range with both bounds is worded ``a number in [lo, hi]`` or, with ``interval=False``,
    ``a number >= lo and <= hi``; a range with one bound ``a number >= lo`` / ``<= hi``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise fail(key, "a finite number", value)
    if positive and value <= 0:
        raise fail(key, "a positive number", value)
    if nonneg and value < 0:
        raise fail(key, "a non-negative number", value)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        if lo is not None and hi is not None and interval:
            raise fail(key, f"a number in [{_bound(lo)}, {_bound(hi)}]", value)
        parts = []
        if lo is not None:
            parts.append(f">= {_bound(lo)}")
        if hi is not None:
            parts.append(f"<= {_bound(hi)}")
        raise fail(key, "a number " + " and ".join(parts), value)
    return float(value)


def integer(key: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (not a bool) in [lo, hi]: ``an integer in [lo, hi]`` / ``>= lo`` / ``<= hi``."""
    if isinstance(value, bool) or not isinstance(value, int):
        ok = False
    else:
        ok = (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        if lo is not None and hi is not None:
            raise fail(key, f"an integer in [{lo}, {hi}]", value)
        if lo is not None:
            raise fail(key, f"an integer >= {lo}", value)
        if hi is not None:
            raise fail(key, f"an integer <= {hi}", value)
        raise fail(key, "an integer", value)
    return int(value)


def vector(
    key: str,
    value: Any,
    size: int | None = None,
    *,
    scalar: bool = False,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
    nonneg: bool = False,
    interval: bool = True,
) -> tuple[float, ...]:
    """A list of ``size`` numbers (any length when ``size`` is None) as a tuple of floats.

    With ``scalar``, one number stands for ``size`` equal ones (one, when ``size`` is None).
    Each entry is checked by :func:`number` (same keywords), named ``key[i]``.
    """
    if scalar and not isinstance(value, list | tuple):
        value = [value] * (1 if size is None else size)
    if not isinstance(value, list | tuple) or (size is not None and len(value) != size):
        raise fail(key, "a list of numbers" if size is None else f"a list of {size} numbers", value)
    return tuple(
        number(f"{key}[{i}]", v, lo=lo, hi=hi, positive=positive, nonneg=nonneg, interval=interval)
        for i, v in enumerate(value)
    )


def choice(key: str, value: T, choices: Iterable[T]) -> T:
    """``value`` if it is one of ``choices``: ``expected one of [...]``."""
    choices = list(choices)
    if value not in choices:
        raise fail(key, f"one of {choices}", value)
    return value


def flag(key: str, value: Any) -> bool:
    """A bool: ``expected true or false``."""
    if not isinstance(value, bool):
        raise fail(key, "true or false", value)
    return value


def plain(obj: Any, *, skip_none: bool = False) -> dict[str, Any]:
    """A dataclass's fields as a dict, tuples (and tuples of tuples) as lists (TOML-ready)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None and skip_none:
            continue
        if isinstance(v, tuple):
            v = [list(x) if isinstance(x, tuple) else x for x in v]
        out[f.name] = v
    return out


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` table by table (values in ``over`` win)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


#: what a checker of a custom kind is: (key, value, its Spec) -> the value normalised
Kind = Callable[[str, Any, "Spec"], Any]


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@dataclasses.dataclass(frozen=True)
class Spec:
    """How one config field is checked, and what it means: its range and unit, where its
    default comes from, one line of documentation. Made by :func:`param`.

    The kind follows the default: a bool is a flag, a str one of ``choices`` (or any
    string: non-empty unless ``empty``), an int with ``integer`` an integer, a number with
    ``whole`` or numeric ``choices`` a whole number (stored as int, given as an int or a
    whole float), a float a number, a tuple of numbers a vector (``size`` numbers, or any
    number when ``size`` is None; with ``scalar`` one number stands for all), a tuple of
    tuples ``rows`` rows of vectors. ``kind``: a checker for anything else (it gets the
    key, the value and this Spec, and words its own errors). ``optional``: None is allowed
    (and is then the value). ``expected``: how a wrong string or flag is worded, in place
    of ``a non-empty string`` / ``true or false``. ``parameter``: in an autopilot's
    parameter section, whether the field is one of its parameters (False: e.g. boot
    timing).
    """

    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    nonneg: bool = False
    interval: bool = True
    choices: tuple[Any, ...] = ()
    integer: bool = False
    whole: bool = False
    size: int | None = None
    rows: int | None = None
    scalar: bool = False
    optional: bool = False
    empty: bool = False
    expected: str = ""
    kind: Kind | None = None
    parameter: bool = True
    unit: str = ""
    doc: str = ""
    source: str = ""

    def check(self, key: str, value: Any, default: Any) -> Any:
        """``value`` for ``key`` normalised, or a ConfigError naming ``key``."""
        if value is None and self.optional:
            return None
        if self.kind is not None:
            return self.kind(key, value, self)
        bounds = {"lo": self.lo, "hi": self.hi, "positive": self.positive, "nonneg": self.nonneg}
        if self.choices and not _is_number(default):
            return choice(key, value, self.choices)
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise fail(key, self.expected or "true or false", value)
            return value
        if isinstance(default, str):
            return text(key, value, self)
        if self.integer:
            lo = None if self.lo is None else int(self.lo)
            hi = None if self.hi is None else int(self.hi)
            return integer(key, value, lo=lo, hi=hi)
        if self.rows is not None:
            if not isinstance(value, list | tuple) or len(value) != self.rows:
                raise fail(key, f"a list of {self.rows} lists of {self.size} numbers", value)
            return tuple(
                vector(f"{key}[{i}]", row, self.size, interval=self.interval, **bounds)
                for i, row in enumerate(value)
            )
        if isinstance(default, tuple) or self.size is not None or self.scalar:
            return vector(
                key, value, self.size, scalar=self.scalar, interval=self.interval, **bounds
            )
        if self.whole or self.choices:
            number(key, value)
            if self.choices:
                choice(key, value, self.choices)
            value = number(key, value, interval=self.interval, **bounds)
            if value != int(value):
                raise fail(key, "a whole number", value)
            return int(value)
        return number(key, value, interval=self.interval, **bounds)


def text(key: str, value: Any, spec: Spec) -> str:
    """The kind of a string field: a str, non-empty unless ``spec.empty``."""
    if not isinstance(value, str) or (not value and not spec.empty):
        raise fail(key, spec.expected or "a non-empty string", value)
    return value


def subtable(key: str, value: Any, spec: Spec) -> dict[str, Any]:
    """The kind of a free-form table (checked by whoever reads it) as a dict."""
    if not isinstance(value, Mapping):
        raise fail(key, spec.expected or "a table", value)
    return dict(value)


def param(default: Any = dataclasses.MISSING, **spec: Any) -> Any:
    """A validated config field: ``default`` and its :class:`Spec` (range, unit, source,
    doc; see there). Lists become tuples (sections are frozen); a dict default is copied
    for each instance. Without a default the key is required (:class:`Sections` only),
    and its kind is a number unless ``integer``, ``size`` or ``kind`` say otherwise."""
    metadata = {"spec": Spec(**spec)}
    if isinstance(default, dict):
        return dataclasses.field(default_factory=default.copy, metadata=metadata)
    if isinstance(default, list):
        default = tuple(tuple(v) if isinstance(v, list) else v for v in default)
    return dataclasses.field(default=default, metadata=metadata)


def spec_of(field: dataclasses.Field) -> Spec | None:
    return field.metadata.get("spec")


class _Frozen:
    """What a frozen config dataclass can do: be copied with changes, set a value of its
    own while it is built (a normalised or derived one)."""

    def replace(self, **changes: Any) -> Any:
        """A copy with some fields (or whole tables) changed, checked again."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)


def _check_params(obj: _Frozen, prefix: str) -> None:
    """Check each :func:`param` field of dataclass ``obj`` (named ``prefix + name``) and
    store it normalised."""
    for f in dataclasses.fields(obj):
        spec = spec_of(f)
        if spec is not None:
            obj._set(f.name, spec.check(prefix + f.name, getattr(obj, f.name), f.default))


class Section(_Frozen):
    """Mixin for a flat, frozen dataclass section named ``section`` whose fields are made
    with :func:`param`: ``__post_init__`` checks each field by its :class:`Spec` (errors name
    ``section.key`` and the value) and stores it normalised; :meth:`check` is the hook for
    rules between fields."""

    section: ClassVar[str]

    def __post_init__(self) -> None:
        _check_params(self, f"{self.section}.")
        self.check()

    def check(self) -> None:
        """Rules between fields (each raising a ConfigError naming its key)."""

    @classmethod
    def from_dict(cls, data: Any) -> Any:
        names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
        return cls(**table(cls.section, {} if data is None else data, names))

    def to_dict(self) -> dict[str, Any]:
        return plain(self, skip_none=True)

    @classmethod
    def describe(cls) -> list[tuple[str, Any, Spec]]:
        """(key, default, spec) of each field: what a reference table of the keys shows."""
        return [
            (f"{cls.section}.{f.name}", f.default, spec_of(f) or Spec())
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        ]


class Sections(_Frozen):
    """Mixin for a frozen dataclass config made of tables (the fields whose default is a
    :class:`Section` or another Sections: :meth:`tables`) and top-level keys (its other
    fields, made with :func:`param` and checked like a section's; those without a default
    are required): one from_dict / to_dict for all of them, :meth:`check` for rules
    between them.

    ``where`` names the config in its errors; with ``top`` (a file's own level) its keys are
    named alone, else ``where.key``; ``what`` is what an unknown entry is called.
    ``DEFAULTS``: per table, values a given table is merged over. ``INLINE``: fields holding
    a Sections config whose tables sit at this level (field -> a function returning its
    class, called when first needed: its import may be costly). Fields with ``init=False``
    are derived, not keys."""

    DEFAULTS: ClassVar[dict[str, Mapping[str, Any]]] = {}
    INLINE: ClassVar[dict[str, Callable[[], type]]] = {}
    where: ClassVar[str] = "(top level)"
    top: ClassVar[bool] = True
    what: ClassVar[str] = "key"

    def __post_init__(self) -> None:
        for name, kind in self.tables().items():
            if not isinstance(getattr(self, name), kind):
                raise fail(self._key(name), kind.__name__, getattr(self, name))
        _check_params(self, "" if self.top else f"{self.where}.")
        self.check()

    def check(self) -> None:
        """Rules between tables and keys (each raising a ConfigError naming its key)."""

    @classmethod
    def tables(cls) -> dict[str, type]:
        """Table name -> its class: the fields whose default is a table."""
        return {
            f.name: type(f.default)
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if isinstance(f.default, Section | Sections)
        }

    @classmethod
    def _key(cls, name: str) -> str:
        return name if cls.top else f"{cls.where}.{name}"

    @classmethod
    def _keys(cls) -> list[str]:
        """The top-level keys that are neither tables nor derived."""
        tables = cls.tables()
        return [
            f.name
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if f.init and f.name not in tables and f.name not in cls.INLINE
        ]

    @classmethod
    def from_dict(cls, data: Any) -> Any:
        inline = {name: get() for name, get in cls.INLINE.items()}
        owner = {t: name for name, kind in inline.items() for t in kind.tables()}
        tables = cls.tables()
        keys = cls._keys()
        known = [*owner, *tables, *keys]
        data = table(cls.where, {} if data is None else data, known, what=cls.what, top=cls.top)
        required = [
            f.name
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if f.name in keys
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ]
        missing = sorted(set(required) - set(data))
        if missing:
            where = "" if cls.top else f" {cls.where}"
            raise ConfigError(f"config{where}: missing keys {missing}")
        kwargs: dict[str, Any] = {
            name: kind.from_dict({t: v for t, v in data.items() if owner.get(t) == name})
            for name, kind in inline.items()
        }
        for name, kind in tables.items():
            if name in data:
                value = data[name]
                if name in cls.DEFAULTS and isinstance(value, Mapping):
                    value = merge(cls.DEFAULTS[name], value)
                kwargs[name] = kind.from_dict(value)
        kwargs.update({k: data[k] for k in keys if k in data})
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (TOML-ready) that :meth:`from_dict` turns back into ``self``."""
        out: dict[str, Any] = {}
        tables = self.tables()
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if not f.init:
                continue
            value = getattr(self, f.name)
            if f.name in self.INLINE:
                out.update(value.to_dict())
            elif f.name in tables:
                out[f.name] = value.to_dict()
            else:
                out[f.name] = value
        return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """A config file's tables; a missing or malformed file is a ConfigError naming it."""
    try:
        with Path(path).open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r}: not found") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file {str(path)!r}: not valid TOML ({exc})") from None
