"""The config's validator: each field's annotation (schema.py's aliases Float, Positive, Vec3, ...,
Literal choices, enums, nested sections, tuples, mappings, `X | None`) compiled once, when its
section class is made, into a plain-Python check that returns the value as stored (an int taken as a
float, a list as a tuple, a mapping read-only) or raises `Invalid` saying what was wrong in the
words the error messages use. A section validates on construction too (`dataclasses.replace`
checks again). The first error in the schema's order is the one raised: a section's unknown keys
(alphabetically) before its fields, fields in declaration order, a list's elements before its
length, a mapping's keys before its values. messages.py says an `Invalid` as our one line.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping

NOT_KEYS = frozenset({"sources"})  # fields that are not YAML keys (refused in a file like any unknown key)


# --- what an annotation may carry ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Bounds:
    """A number's bounds (gt, ge, lt, le: as pydantic's Field(gt=...) said them)."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None


@dataclasses.dataclass(frozen=True)
class Length:
    """A list of fixed length `n`, and what its elements are, for the message ("[x, y, z]")."""

    n: int
    names: str = ""


@dataclasses.dataclass(frozen=True)
class OrAuto:
    """`auto` or a number: one message for every wrong value (null, a bool, a list, .inf ...)."""

    what: str  # "a number > 0"


# --- errors --------------------------------------------------------------------------------------


class Invalid(ValueError):
    """A value the schema refuses: `kind` is "value" (`what` says why), "missing", "unknown" (`keys`:
    the valid keys of its section) or "key" (a mapping's key that is not a string). `parts` is its
    place, outermost first: keys (str) and list indices (int)."""

    def __init__(self, kind: str, value=None, what: str = "", keys: tuple[str, ...] = ()):
        super().__init__(kind, value, what)
        self.kind, self.value, self.what, self.keys = kind, value, what, keys
        self.parts: list = []

    def at(self, part) -> Invalid:
        self.parts.insert(0, part)
        return self

    @property
    def path(self) -> str:
        out = ""
        for p in self.parts:
            out += f"[{p}]" if isinstance(p, int) else (f"{out and '.'}{p}")
        return out

    def __str__(self) -> str:
        return say(self)


def say(err: Invalid, path: str | None = None) -> str:
    """The error without its file: `KEY: VALUE must be ...`, `missing key KEY`, `unknown key KEY (...)`."""
    path = err.path if path is None else path
    if err.kind == "missing":
        return f"missing key {path}"
    if err.kind == "unknown":
        return f"unknown key {path} (valid keys here: {', '.join(err.keys)})"
    if err.kind == "key":
        return f"{path}: {err.value!r} is not a valid key: must be a string"
    return f"{path}: {err.value!r} {err.what}"


def _bad(value, what: str) -> Invalid:
    return Invalid("value", value, what)


# --- scalars -------------------------------------------------------------------------------------


def _bounds_text(b: dict) -> str:
    if "ge" in b and "le" in b:
        return f"must be between {b['ge']} and {b['le']}"
    op, v = next((op, b[k]) for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")) if k in b)
    return f"must be {op} {v}"


def _bounded(check, bounds: dict):
    """`check` followed by the bounds; the message names the bounds declared (all of them, merged)."""
    if not bounds:
        return check
    text = _bounds_text(bounds)
    gt, ge, lt, le = (bounds.get(k) for k in ("gt", "ge", "lt", "le"))

    def bounded(v):
        out = check(v)
        if (
            (gt is not None and not out > gt)
            or (ge is not None and not out >= ge)
            or (lt is not None and not out < lt)
            or (le is not None and not out <= le)
        ):
            raise _bad(v, text)
        return out

    return bounded


def _bool(v):
    if v is True or v is False:
        return v
    raise _bad(v, "must be true or false")


def _int(v):
    """Strict: an int (an IntEnum is taken as its int); a bool or a float is not one."""
    if type(v) is int:
        return v
    if isinstance(v, int) and not isinstance(v, bool):
        return int(v)
    raise _bad(v, "must be an integer")


def _float(v):
    """Strict: a float, or an int taken as a float; finite; a bool or a string is not a number. (A
    numpy scalar is taken as pydantic's strict float took it.)"""
    if type(v) is float:
        out = v
    elif isinstance(v, bool) or not (isinstance(v, (int, float)) or hasattr(type(v), "__index__")):
        raise _bad(v, "must be a number")
    else:
        try:
            out = float(v)
        except (OverflowError, TypeError, ValueError):  # an int too large for a float
            raise _bad(v, "must be a number") from None
    if not math.isfinite(out):
        raise _bad(v, "must be finite")
    return out


def _str(v):
    if type(v) is str:
        return v
    if isinstance(v, str):
        return str.__str__(v)
    raise _bad(v, "must be a string")


def _any(v):
    return v


def _literal(choices: tuple):
    """One of some strings (a string subclass is taken as its plain value)."""
    if not all(isinstance(c, str) for c in choices):
        raise TypeError(f"config Literal choices must be strings: {choices!r}")
    text = f"is not one of {list(choices)}"

    def literal(v):
        if not isinstance(v, str):
            raise _bad(v, "must be a string")
        for c in choices:
            if v == c:
                return c
        raise _bad(v, text)

    return literal


def _enum(cls: type[enum.Enum]):
    text = f"is not one of {[m.value for m in cls]}"

    def member(v):
        if isinstance(v, cls):
            return v
        try:
            return cls(v)
        except (ValueError, TypeError):
            raise _bad(v, text) from None

    return member


def _optional(check):
    def optional(v):
        return None if v is None else check(v)

    return optional


def _or_auto(check, what: str):
    text = f"must be {what} or auto"

    def or_auto(v):
        if type(v) is str and v == "auto":
            return v
        try:
            return check(v)
        except Invalid:
            raise _bad(v, text) from None

    return or_auto


# --- containers ----------------------------------------------------------------------------------


def _tuple(check, length: Length | None):
    """A YAML list (a tuple from code), not a set or a string; the elements, then the length."""
    text = f"must have {length.n} elements {length.names}".rstrip() if length else ""

    def as_tuple(v):
        if not isinstance(v, (list, tuple)):
            raise _bad(v, "must be a list")
        out = []
        for i, item in enumerate(v):
            try:
                out.append(check(item))
            except Invalid as e:
                raise e.at(i) from None
        if length is not None and len(out) != length.n:
            raise _bad(v, text)
        return tuple(out)

    return as_tuple


def _mapping(check):
    """A mapping with string keys (kept read-only): every key, then every value."""

    def as_mapping(v):
        if not isinstance(v, Mapping):
            raise _bad(v, "must be a mapping")
        for k in v:
            if not isinstance(k, str):
                raise Invalid("key", k)
        out = {}
        for k, item in v.items():
            try:
                out[k] = check(item)
            except Invalid as e:
                raise e.at(k) from None
        return types.MappingProxyType(out)

    return as_mapping


# --- sections ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Rule:
    """One field of a section: its name, YAML key, check, and default (`MISSING`: required)."""

    name: str
    key: str
    check: typing.Callable
    default: object


def compile_annotation(tp, meta: tuple = (), by_name: bool = False):
    """The check of annotation `tp` (with Annotated metadata `meta` from around it). A section given as
    a mapping takes its YAML keys; `by_name`: its field names too (construction from code)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        return compile_annotation(tp.__origin__, (*meta, *tp.__metadata__), by_name)
    or_auto = next((m for m in meta if isinstance(m, OrAuto)), None)
    if or_auto is not None:
        rest = tuple(m for m in meta if m is not or_auto)
        return _or_auto(_union(args, rest, by_name), or_auto.what)
    if origin in (typing.Union, types.UnionType):
        return _union(args, meta, by_name)
    if origin is typing.Literal:
        return _literal(args)
    if origin is tuple:
        length = next((m for m in meta if isinstance(m, Length)), None)
        return _tuple(compile_annotation(args[0], (), by_name), length)
    if origin in (Mapping, dict):
        return _mapping(compile_annotation(args[1], (), by_name))
    if tp is typing.Any:
        return _any
    bounds: dict = {}
    for m in meta:
        if isinstance(m, Bounds):
            bounds.update({k: v for k, v in dataclasses.asdict(m).items() if v is not None})
    if tp is bool:
        return _bool
    if tp is int:
        return _bounded(_int, bounds)
    if tp is float:
        return _bounded(_float, bounds)
    if tp is str:
        return _str
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return _enum(tp)
    if isinstance(tp, type) and hasattr(tp, "__config_rules__"):
        return from_mapping(tp, by_name)
    raise TypeError(f"no config check for {tp!r}")


def _union(args: tuple, meta: tuple, by_name: bool):
    """`X | None` (null taken), or the first of several members that takes the value."""
    rest = [a for a in args if a is not type(None)]
    checks = [compile_annotation(a, meta, by_name) for a in rest]
    if len(checks) == 1:
        one = checks[0]
    else:

        def one(v):
            for check in checks[:-1]:
                try:
                    return check(v)
                except Invalid:
                    pass
            return checks[-1](v)

    return _optional(one) if len(rest) < len(args) else one


def from_mapping(cls, by_name: bool = False):
    """The check of a nested section: a mapping of YAML keys (or an instance, taken as it is)."""

    def section_of(v):
        if isinstance(v, cls):
            return v
        return build(cls, v, by_name)

    return section_of


def build(cls, data, by_name: bool = False):
    """A `cls` section from `data`, a mapping of its YAML keys (`by_name`: or field names); raises
    `Invalid`."""
    if not isinstance(data, Mapping):
        raise _bad(data, "must be a mapping")
    rules, keys = cls.__config_rules__, cls.__config_keys__
    if by_name:
        rules, keys = _code_rules(cls), keys | {r.name for r in rules}
    extra = [k for k in data if k not in keys]
    if extra:
        k = min(extra, key=str)
        if not isinstance(k, str):
            raise _bad(k, "is not valid (Keys should be strings)").at(str(k))
        raise Invalid("unknown", keys=tuple(sorted(keys))).at(k)
    values = {}
    for r in rules:
        key = r.key if r.key in data or not by_name else r.name
        if key in data:
            try:
                values[r.name] = r.check(data[key])
            except Invalid as e:
                raise e.at(key) from None
        elif r.default is dataclasses.MISSING:
            raise Invalid("missing").at(r.key)
        else:
            values[r.name] = r.default
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


def _code_rules(cls) -> tuple[Rule, ...]:
    """The rules of construction from code, where a nested section may come as a mapping of field
    names too (compiled when first needed: a config load replaces two sections only)."""
    rules = cls.__dict__.get("__config_code_rules__")
    if rules is None:
        fields = dataclasses.fields(cls)
        rules = tuple(
            dataclasses.replace(r, check=compile_annotation(f.type, by_name=True))
            for r, f in zip(cls.__config_rules__, fields)
        )
        cls.__config_code_rules__ = rules
    return rules


def _post_init(self):
    """Construction from code (and `dataclasses.replace`) checks every field as YAML would."""
    cls = type(self)
    for r in _code_rules(cls):
        v = self.__dict__[r.name]
        try:
            out = r.check(v)
        except Invalid as e:
            raise e.at(r.key) from None
        if out is not v:
            object.__setattr__(self, r.name, out)


def section(cls):
    """A config section: a frozen dataclass whose fields are checked by their annotations (unknown
    keys refused). A field's YAML key is its name, or `metadata={"key": ...}` (`lambda` for `lambda_`)."""
    cls.__post_init__ = _post_init
    cls = dataclasses.dataclass(frozen=True)(cls)
    rules = []
    for f in dataclasses.fields(cls):
        rules.append(Rule(f.name, f.metadata.get("key", f.name), compile_annotation(f.type), f.default))
    cls.__config_rules__ = tuple(rules)
    cls.__config_keys__ = frozenset(r.key for r in rules if r.name not in NOT_KEYS)
    return cls


def yaml_key(cls, name: str) -> str:
    """The YAML key of field `name` of section `cls` (e.g. `lambda` for `lambda_`)."""
    return next(r.key for r in cls.__config_rules__ if r.name == name)
