"""How a bad config is said: which file (or --set) set a key (`Origin`), and pydantic's validation
errors turned into our one line, `FILE: KEY: VALUE must be ...` (or `FILE: unknown key KEY (valid
keys here: ...)`, `FILE: missing key KEY`). Of several errors the one reported is the first in the
schema's order (a section's unknown keys before its fields, fields in declaration order, a list's
elements before its length), as the hand-written validation did.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import re
import typing
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal

import annotated_types
from pydantic import TypeAdapter, ValidationError
from pydantic.fields import FieldInfo

from groundstation.config.schema import NOT_KEYS, OWN_ERRORS, Elements
from groundstation.core.errors import ConfigError


class Origin(str):
    """The layers a config came from (its str), plus which layer set each key (for error messages)."""

    def __new__(cls, text: str, keys: Mapping[str, str] | None = None):
        obj = super().__new__(cls, text)
        obj.keys = dict(keys or {})
        return obj

    def of(self, path: str) -> str:
        """The file (or --set) that set `path`, or the closest enclosing key that was set."""
        path = re.sub(r"\[\d+\]", "", path).strip(".")
        parts = path.split(".")
        for k in range(len(parts), 0, -1):
            hit = self.keys.get(".".join(parts[:k]))
            if hit:
                return hit
        # A section nobody set directly: the latest layer that set anything below it.
        below = [v for k, v in self.keys.items() if k.startswith(path + ".")]
        return below[-1] if below else str(self)


def of(source, path: str) -> str:
    """Where the value at `path` came from: a file, `--set ...`, or `source` itself."""
    return source.of(path) if isinstance(source, Origin) else str(source)


def bad_value(source, path: str, value, what: str) -> ConfigError:
    return ConfigError(f"{of(source, path)}: {path}: {value!r} {what}")


@functools.cache
def _adapter(tp) -> TypeAdapter:
    return TypeAdapter(tp)


def validate(tp, data, source, path_of: Callable[[str], str] = lambda p: p):
    """`data` (YAML-shaped) as a `tp`, or a ConfigError naming key, value and file of its first error.
    Fields named in NOT_KEYS are refused like any unknown key. `path_of` renames the error's key path
    (a caller validating a piece of a config gives its place in the whole)."""
    extra = [k for k in NOT_KEYS if isinstance(data, Mapping) and k in data]
    if extra:
        data = {k: v for k, v in data.items() if k not in NOT_KEYS}
    try:
        out = _adapter(tp).validate_python(data, by_alias=True, by_name=False)
        errors = []
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
    errors += [{"type": "extra_forbidden", "loc": (k,), "input": data} for k in sorted(extra)]
    if not errors:
        return out
    wheres = [_Where(tp, data, e["loc"], e["type"]) for e in errors]
    i = min(range(len(errors)), key=lambda k: wheres[k].rank)
    raise _message(wheres[i], errors[i], source, path_of)


_LAST = frozenset({"too_short", "too_long"})  # a list's length is looked at after its elements


class _Where:
    """An error's place in the schema: its rank (for ordering), its key path, and the type (with
    the Annotated metadata) and section it points at."""

    def __init__(self, root, data, loc, kind: str):
        self.loc, self.kind = tuple(loc), kind
        self.rank: list[tuple] = []
        self.path, self.section, self.meta = "", None, []
        tp = root
        bad_key = self.loc[-1:] == ("[key]",)  # (..., mapping, key, "[key]"): said at the mapping
        for key in self.loc[:-2] if bad_key else self.loc:
            tp, data = self._step(tp, data, key)
        self.tp, self.meta = _strip(tp, self.meta)
        if kind in _LAST:
            self.rank.append((2,))

    def _step(self, tp, data, key):
        tp, self.meta = _strip(tp, self.meta)
        sub = data.get(key) if isinstance(data, Mapping) else None
        if dataclasses.is_dataclass(tp):
            self.section = tp
            fields = list(tp.__pydantic_fields__.items())
            keys = [fi.alias or name for name, fi in fields]
            self.path = f"{self.path}.{key}" if self.path else str(key)
            if key not in keys:
                self.rank.append((0, str(key)))
                return Any, sub
            i = keys.index(key)
            self.rank.append((1, i))
            self.meta = list(fields[i][1].metadata)
            return fields[i][1].annotation, sub
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin is tuple and isinstance(key, int):
            self.rank.append((1, key))
            self.path += f"[{key}]"
            self.meta = []
            item = data[key] if isinstance(data, (list, tuple)) and key < len(data) else None
            return args[0], item
        if origin in (Mapping, dict):
            self.rank.append((1, list(data).index(key) if isinstance(data, Mapping) and key in data else 0))
            self.path = f"{self.path}.{key}" if self.path else str(key)
            self.meta = []
            return args[1], sub
        self.rank.append((1, 0))  # a union's member: nothing below to order
        return Any, None


def _strip(tp, meta: list):
    """`tp` without Annotated and Optional around it; the Annotated metadata added to `meta`."""
    while True:
        if typing.get_origin(tp) is Annotated:
            meta = [*meta, *tp.__metadata__]
            tp = tp.__origin__
            continue
        args = typing.get_args(tp)
        if type(None) in args and typing.get_origin(tp) is not Literal:
            rest = [a for a in args if a is not type(None)]
            if len(rest) == 1:
                tp = rest[0]
                continue
        return tp, meta


_TYPES = {
    "bool_type": "must be true or false",
    "int_type": "must be an integer",
    "int_from_float": "must be an integer",
    "float_type": "must be a number",
    "finite_number": "must be finite",
    "string_type": "must be a string",
    "tuple_type": "must be a list",
    "list_type": "must be a list",
    "dict_type": "must be a mapping",
    "mapping_type": "must be a mapping",
    "dataclass_type": "must be a mapping",
    "dataclass_args_type": "must be a mapping",
}
_BOUNDS = frozenset({"greater_than", "greater_than_equal", "less_than", "less_than_equal"})


def _message(where: _Where, err: dict, source, path_of) -> ConfigError:
    path = path_of(where.path)
    kind, value = err["type"], err.get("input")
    if kind == "missing":
        return ConfigError(f"{of(source, path)}: missing key {path}")
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        keys = sorted(fi.alias or n for n, fi in where.section.__pydantic_fields__.items() if n not in NOT_KEYS)
        return ConfigError(f"{of(source, path)}: unknown key {path} (valid keys here: {', '.join(keys)})")
    if where.loc and where.loc[-1] == "[key]":
        return bad_value(source, path, value, "is not a valid key: must be a string")
    return bad_value(source, path, value, _what(where, err))


def _what(where: _Where, err: dict) -> str:
    """What the value should have been, in the words of the hand-written checks."""
    kind = err["type"]
    if kind in _TYPES:
        return _TYPES[kind]
    if kind in _BOUNDS:
        return _bounds(where.meta)
    if kind in _LAST:
        names = next((m.names for m in where.meta if isinstance(m, Elements)), "")
        n = err["ctx"].get("min_length", err["ctx"].get("max_length"))
        return f"must have {n} elements {names}".rstrip()
    if kind == "enum" and isinstance(where.tp, type) and issubclass(where.tp, enum.Enum):
        return f"is not one of {[m.value for m in where.tp]}"
    if kind == "literal_error":
        choices = list(typing.get_args(where.tp))
        if all(isinstance(c, str) for c in choices) and not isinstance(err.get("input"), str):
            return "must be a string"
        return f"is not one of {choices}"
    if kind in OWN_ERRORS:
        return err["msg"]  # raised by schema.py's validators, already in these words
    return f"is not valid ({err['msg']})"


def _bounds(meta: list) -> str:
    """The bounds declared on the field (Field(gt=0) ...), as the message says them."""
    b = {}
    flat = [x for m in meta for x in (m.metadata if isinstance(m, FieldInfo) else [m])]
    for m in flat:
        if isinstance(m, (annotated_types.Gt, annotated_types.Ge, annotated_types.Lt, annotated_types.Le)):
            b.update(dataclasses.asdict(m))
    if "ge" in b and "le" in b:
        return f"must be between {b['ge']} and {b['le']}"
    op, v = next((op, b[k]) for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")) if k in b)
    return f"must be {op} {v}"
