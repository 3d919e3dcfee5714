"""How a bad config is said: which file (or --set) set a key (`Origin`), and the schema's refusals
(rules.py's `Invalid`) as our one line, `FILE: KEY: VALUE must be ...` (or `FILE: unknown key KEY
(valid keys here: ...)`, `FILE: missing key KEY`). Of several errors the one reported is the first in
the schema's order (a section's unknown keys before its fields, fields in declaration order, a list's
elements before its length), as the hand-written validation did.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping

from groundstation.config.rules import Invalid, build, say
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


def validate(tp, data, source, path_of: Callable[[str], str] = lambda p: p):
    """`data` (YAML-shaped) as a `tp` section, or a ConfigError naming key, value and file of its first
    error. Fields named in NOT_KEYS are refused like any unknown key. `path_of` renames the error's key
    path (a caller validating a piece of a config gives its place in the whole)."""
    try:
        return build(tp, data)
    except Invalid as exc:
        path = path_of(exc.path)
        raise ConfigError(f"{of(source, path)}: {say(exc, path)}") from None
