"""Configs: frozen dataclasses loaded from YAML, checked before anything is compiled.

A config file has one mapping per section (`env:`, ...). Every key must be a field of that
section's dataclass, with a value of the field's type; `--set section.key=value` overrides
use the same checks. Errors name the key and the reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
from typing import Any, Callable, Dict, Tuple, Type

import yaml

from .env.params import EnvParams, ParamsError, check_env_params
from .safety.params import FilterParams, check_filter_params
from .train_config import AgentConfig, TrainConfig, check_agent, check_train

ConfigError = ParamsError  # one error type for every bad key, in files, overrides and params


class _Loader(yaml.SafeLoader):
    """YAML 1.2 booleans: only true/false. PyYAML's 1.1 rules read `mode: off` as False."""


_Loader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:bool"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
for _first in "tTfF":
    _Loader.yaml_implicit_resolvers.setdefault(_first, []).insert(
        0, ("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")))


def yaml_load(text):
    return yaml.load(text, Loader=_Loader)


def _coerce(key: str, value: Any, default: Any) -> Any:
    """Check `value` against the type of the field's default, converting YAML's int -> float."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {value!r}")
        inner = default[0] if default else value[0] if value else None
        return tuple(_coerce(f"{key}[{i}]", v, inner) if inner is not None else v for i, v in enumerate(value))
    return value


def build(cls: Type, values: Dict[str, Any], section: str):
    """An instance of dataclass `cls` from a mapping, rejecting unknown keys and wrong types."""
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(section, f"expected a mapping of keys, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    kwargs = {}
    for k, v in values.items():
        if k not in fields:
            near = ", ".join(sorted(fields))
            raise ConfigError(f"{section}.{k}", f"unknown key; known keys: {near}")
        kwargs[k] = _coerce(f"{section}.{k}", v, getattr(defaults, k))
    return cls(**kwargs)


# Section name -> (dataclass, checker).
SECTIONS: Dict[str, Tuple[Type, Callable]] = {
    "env": (EnvParams, lambda p: check_env_params(p, "env.")),
    "filter": (FilterParams, lambda p: check_filter_params(p, "filter.")),
    "agent": (AgentConfig, check_agent),
    "train": (TrainConfig, check_train),
}


def parse_override(text: str) -> Tuple[str, str, Any]:
    """'section.key=value' -> (section, key, YAML-parsed value)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(text, "an override must look like section.key=value")
    path, raw = text.split("=", 1)
    section, key = path.split(".", 1)
    try:
        value = yaml_load(raw)
    except yaml.YAMLError as e:
        raise ConfigError(path, f"cannot parse value {raw!r}: {e}") from None
    return section, key, value


def load_dict(raw: Dict[str, Any], overrides=()) -> Dict[str, Any]:
    """Checked section objects from a raw mapping plus 'section.key=value' overrides."""
    raw = {k: dict(v or {}) for k, v in (raw or {}).items()}
    for text in overrides:
        section, key, value = parse_override(text)
        raw.setdefault(section, {})[key] = value
    for section in raw:
        if section not in SECTIONS:
            raise ConfigError(section, f"unknown section; known sections: {', '.join(SECTIONS)}")
    out = {}
    for section, (cls, check) in SECTIONS.items():
        out[section] = check(build(cls, raw.get(section), section))
    return out


def _read(path: str) -> Dict[str, Any]:
    with open(path) as f:
        try:
            raw = yaml_load(f) or {}
        except yaml.YAMLError as e:  # one line: the problem and where
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            raise ConfigError(path, f"not valid YAML{where}: {getattr(e, 'problem', None) or e}") from None
    if not isinstance(raw, dict):
        raise ConfigError(path, "a config file must be a mapping of sections")
    return raw


def load(path: str, overrides=()) -> Dict[str, Any]:
    return load_dict(_read(path), overrides)


def overlay(path: str) -> list:
    """A config file (some sections, some keys) as 'section.key=value' overrides, for `--overlay`: a named
    set of keys to lay over a run's or a config's, checked like `--set` when loaded."""
    out = []
    for section, values in _read(path).items():
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: {section}", f"expected a mapping of keys, got {values!r}")
        out += [f"{section}.{k}={json.dumps(v)}" for k, v in values.items()]  # JSON is YAML: parse_override reads it back
    return out


def overlay_tag(path: str) -> str:
    """What an overlay adds to an evaluation's file names: its file's name without the extension."""
    return os.path.splitext(os.path.basename(path))[0]


def eval_tags(overlays=(), overrides=()) -> list:
    """What names an evaluation's files after its config changes (report.overrides_tag joins them): each
    overlay's `overlay_tag`, then each override as given. jaxform.evaluate writes, the summaries read."""
    return [overlay_tag(path) for path in overlays] + list(overrides)


def to_dict(sections: Dict[str, Any]) -> Dict[str, Any]:
    """Plain mapping (tuples as lists) for writing the resolved config back to YAML."""
    def plain(v):
        return list(v) if isinstance(v, tuple) else v
    return {name: {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
            for name, obj in sections.items()}


class ArgumentParser(argparse.ArgumentParser):
    """The CLIs' parser: a bad flag ends in one line, `error: ...`, and exit status 2 (argparse's own
    prints its usage first). `--help` still prints the usage and every option."""

    def __init__(self, **kw):
        kw.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(**kw)

    def error(self, message):
        self.exit(2, f"error: {message}\n")
