"""A cheaper `__init__` for the frozen dataclasses built every tick.

A frozen dataclass's generated `__init__` sets each field through `object.__setattr__` (to get past
its own `__setattr__`, which refuses): ~3.5 µs for a 16-field `TickRecord`, several such values a
tick. `fast_init` replaces it with one that stores the fields into the instance's `__dict__`
directly (~1 µs): the same signature (names, order, defaults), the same `__post_init__` call, and
the class stays frozen (assignment still raises `FrozenInstanceError`); eq, repr, hash, pickling
and `dataclasses.replace` are the dataclass's own.
"""

from __future__ import annotations

import dataclasses
import inspect


def fast_init(cls):
    """Decorate a `@dataclass(frozen=True)` class (put it above the dataclass decorator). Only plain
    fields with plain defaults: a class with `default_factory`, keyword-only fields, `InitVar`s or
    `__slots__` is refused (TypeError)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" in vars(cls):
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen dataclass without slots")
    fields = dataclasses.fields(cls)
    if any(not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING for f in fields):
        raise TypeError(f"fast_init: {cls.__name__} has a field fast_init cannot build")
    if list(inspect.signature(cls.__init__).parameters)[1:] != [f.name for f in fields]:
        raise TypeError(f"fast_init: {cls.__name__}'s __init__ takes more than its fields (an InitVar?)")
    ns = {f"_d_{f.name}": f.default for f in fields if f.default is not dataclasses.MISSING}
    args = ", ".join(f.name if f.default is dataclasses.MISSING else f"{f.name}=_d_{f.name}" for f in fields)
    body = "".join(f"    d[{f.name!r}] = {f.name}\n" for f in fields)
    post = "    self.__post_init__()\n" if hasattr(cls, "__post_init__") else ""
    exec(f"def __init__(self, {args}):\n    d = self.__dict__\n{body}{post}", ns)  # noqa: S102
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls
