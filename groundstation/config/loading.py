"""From YAML files to the one Config a run uses.

Layers, later wins: `config/default.yaml` (every key, documented) → a scenario
(`config/scenarios/NAME.yaml`) → a user file (`--config`) → `--set key=value` overrides → `--uavs N`.
Each layer is a partial mapping deep-merged into the one before; `uavs` is replaced whole, since
merging two fleets by name would silently fly UAVs nobody asked for. Which layer set each key is
kept (an `Origin`) so that every error names the file. Loading uses a `yaml.SafeLoader` that also
refuses a key written twice, so a config cannot execute code nor lose a line silently.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from groundstation.config.checks import auto_a_m2, check_config
from groundstation.config.messages import Origin, of, validate
from groundstation.config.schema import CONFIG_VERSION, Config
from groundstation.core.errors import ConfigError

REPLACED_WHOLE = frozenset({"uavs"})


def config_dir() -> Path:
    """The shipped config folder (override with GS_CONFIG_DIR): inside an installed wheel it is
    groundstation/defaults/; in a source checkout (editable install) the top-level config/."""
    env = os.environ.get("GS_CONFIG_DIR")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]
    shipped = package / "defaults"
    return shipped if shipped.is_dir() else package.parent / "config"


# --- reading ---------------------------------------------------------------------------------------


class _DuplicateKey(Exception):
    def __init__(self, key, line: int):
        super().__init__(key, line)
        self.key, self.line = key, line


class _UniqueKeys:
    """A SafeLoader that refuses a mapping with the same key twice (safe_load keeps the last one
    silently, so `cf2:` written twice would fly one UAV nobody meant)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # `<<:` merges may be overridden by explicit keys
                key = self.construct_object(key_node, deep=True)
                try:
                    if key in seen:
                        raise _DuplicateKey(key, key_node.start_mark.line + 1)
                    seen.add(key)
                except TypeError:  # unhashable: SafeLoader reports it below
                    pass
        return super().construct_mapping(node, deep=deep)


class _UniqueKeyLoader(_UniqueKeys, yaml.SafeLoader):
    pass


# libyaml's parser (~10x faster than PyYAML's own: the shipped default.yaml alone took ~50 ms) with the
# same constructor; a file it refuses is read again by the pure-Python loader, whose error we report.
_FastUniqueKeyLoader = (
    type("_FastUniqueKeyLoader", (_UniqueKeys, yaml.CSafeLoader), {}) if yaml.__with_libyaml__ else None
)


def _load_yaml(text: str):
    if _FastUniqueKeyLoader is not None:
        try:
            data = yaml.load(text, Loader=_FastUniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
        except yaml.YAMLError:
            pass  # said in PyYAML's words below
        else:
            # A config is a mapping; anything else (rare, and cheap to read twice) is PyYAML's answer:
            # the two differ on some degenerate documents (a lone `!` is '' to libyaml, None to PyYAML).
            if isinstance(data, dict):
                return data
    return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass


def read_yaml(path: Path) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not valid YAML: not UTF-8 text ({exc.reason})") from None
    try:
        data = _load_yaml(text)
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}: duplicate key {exc.key!r} (line {exc.line}); each key may appear once") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    version = data.get("version", CONFIG_VERSION)
    if version != CONFIG_VERSION:
        raise ConfigError(f"{path}: version: {version!r} is not supported (this gs reads version {CONFIG_VERSION})")
    return data


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def scenario_path(name: str) -> Path:
    path = config_dir() / "scenarios" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"scenario {name!r} does not exist (available: {', '.join(scenario_names())})")
    return path


# --- layers ----------------------------------------------------------------------------------------


def deep_merge(base: dict, overlay: Mapping) -> dict:
    """Merge `overlay` into a copy of `base`; mappings merge, everything else (and `uavs`) replaces."""
    out = copy.deepcopy(base)
    for k, v in overlay.items():
        if k in out and isinstance(out[k], dict) and isinstance(v, Mapping) and k not in REPLACED_WHOLE:
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """`a.b.c=value` → (['a','b','c'], YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"--set: {text!r} must look like key=value")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set: {key!r} is not a dotted key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set: {key}: {raw!r} is not a YAML value: {exc}") from None
    return parts, value


def apply_override(data: dict, parts: list[str], value) -> dict:
    out = copy.deepcopy(data)
    node = out
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict):
            node[p] = {} if p not in node else node[p]
            if not isinstance(node[p], dict):
                raise ConfigError(f"--set: {'.'.join(parts)}: {p!r} is not a section")
        node = node[p]
    node[parts[-1]] = value
    return out


def _nest(parts: list[str], value) -> dict:
    out = value
    for p in reversed(parts):
        out = {p: out}
    return out


def _leaves(data, prefix=""):
    if isinstance(data, Mapping) and data:
        for k, v in data.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    else:
        yield prefix


def _record(keys: dict, data: Mapping, origin: str) -> None:
    """Note `origin` as the layer that set every key in `data` (a replaced-whole key forgets the
    layers below it)."""
    for top in REPLACED_WHOLE & set(data):
        for k in [k for k in keys if k == top or k.startswith(top + ".")]:
            del keys[k]
    for leaf in _leaves(data):
        keys[leaf] = origin


def generate_uavs(existing: Mapping[str, Mapping], n: int, spacing_m: float, around_xy) -> dict:
    """Keep the first `n` UAVs of the config; add more on a grid beside them (`cf<k>`)."""
    names = list(existing)[:n]
    out = {k: dict(existing[k]) for k in names}
    taken = [tuple(v.get("initial_pos_m", (0, 0, 0))[:2]) for v in out.values()]
    side = max(1, math.ceil(math.sqrt(n)))
    x0 = around_xy[0] - spacing_m * (side - 1) / 2
    y0 = around_xy[1] - spacing_m * (side - 1) / 2 - spacing_m * (side + 1)
    k, idx = 0, len(out) + 1
    while len(out) < n:
        x = x0 + spacing_m * (k % side)
        y = y0 + spacing_m * (k // side)
        k += 1
        if any(math.hypot(x - tx, y - ty) < spacing_m * 0.99 for tx, ty in taken):
            continue
        while f"cf{idx}" in out or f"cf{idx}" in existing and f"cf{idx}" not in names:
            idx += 1
        out[f"cf{idx}"] = {"initial_pos_m": [round(x, 3), round(y, 3), 0.0]}
        taken.append((x, y))
        idx += 1
    return out


def load_config(
    scenario: str | None = None, file: str | Path | None = None, overrides: list[str] = (), uavs: int | None = None
) -> Config:
    """Build the one Config a run uses from the layers described in the module docstring."""
    default = config_dir() / "default.yaml"
    sources = [str(default)]
    keys: dict[str, str] = {}
    data = read_yaml(default)
    _record(keys, data, str(default))
    for path in ([scenario_path(scenario)] if scenario else []) + ([file] if file else []):
        layer = read_yaml(Path(path))
        data = deep_merge(data, layer)
        _record(keys, layer, str(path))
        sources.append(str(path))
    for text in overrides:
        parts, value = parse_override(text)
        data = apply_override(data, parts, value)
        _record(keys, _nest(parts, value), f"--set {text}")
    if overrides:
        sources.append("--set")
    if uavs is not None:
        if uavs < 1:
            raise ConfigError(f"--uavs: {uavs!r} must be >= 1")
        spacing = data.get("swarm", {}).get("grid_spacing_m", 0.6)
        start = data.get("target", {}).get("start_pos_m", [0.0, 0.0])
        data["uavs"] = generate_uavs(data.get("uavs") or {}, uavs, spacing, start)
    return build_config(data, Origin(" + ".join(sources), keys), tuple(sources))


def _merge_uavs(data: Mapping, source) -> dict:
    """Each UAV's keys over `uav_defaults` (and its name), after checking the fleet's shape."""
    raw_uavs = data.get("uavs")
    if not isinstance(raw_uavs, Mapping) or not raw_uavs:
        raise ConfigError(
            f"{of(source, 'uavs')}: uavs: {raw_uavs!r} must be a non-empty mapping of UAV name → settings"
        )
    defaults = data.get("uav_defaults") or {}
    if not isinstance(defaults, Mapping):
        raise ConfigError(f"{of(source, 'uav_defaults')}: uav_defaults: {defaults!r} must be a mapping")
    merged = {}
    for name, spec in raw_uavs.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise ConfigError(f"{of(source, 'uavs')}: uavs: {name!r} is not a valid UAV name (letters, digits, _)")
        if spec is None:
            spec = {}
        if not isinstance(spec, Mapping):
            raise ConfigError(f"{of(source, f'uavs.{name}')}: uavs.{name}: {spec!r} must be a mapping")
        merged[name] = {"name": name, **defaults, **spec}
    return merged


def build_config(data: Mapping, source: str = "<config>", sources: tuple[str, ...] = ()) -> Config:
    """A Config from one merged mapping (YAML-shaped); `source` names where it came from."""
    data = {**data, "uavs": _merge_uavs(data, source)}
    cfg = validate(Config, data, source)
    a_m2 = auto_a_m2(len(cfg.uavs)) if cfg.controller.a == "auto" else float(cfg.controller.a)
    controller = dataclasses.replace(cfg.controller, a=a_m2)  # a number from here on
    cfg = dataclasses.replace(cfg, controller=controller, sources=sources)
    check_config(cfg, source)
    return cfg
