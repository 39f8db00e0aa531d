"""Command-line flags for every config field: ``--train.batch 16``, ``--objective.scales.reward 1000``.

Flags are generated from the dataclasses in :mod:`tpc_core.config` (help text from each field's metadata),
so a new field is a new flag without further code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Any

from .config import Config


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def _parser_for(value: Any):
    if isinstance(value, bool):
        return _parse_bool
    if isinstance(value, int):
        return int
    if isinstance(value, float):
        return float
    return str


def _none_or(parse):
    return lambda text: None if text.lower() == "none" else parse(text)


def add_config_flags(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ("preset", "method")) -> None:
    """Add one flag per leaf field of :class:`Config` (defaults shown are the ``cpu`` preset's)."""
    default = Config()

    def walk(obj: Any, prefix: str, group: argparse._ArgumentGroup) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            name = f"{prefix}{f.name}"
            if name in skip:
                continue
            if dataclasses.is_dataclass(value):
                walk(value, name + ".", parser.add_argument_group(f"{name} ({type(value).__name__})"))
            elif isinstance(value, dict):
                group.add_argument(f"--{name}", type=json.loads, default=None, metavar="JSON",
                                   help=f"{f.metadata.get('help', '')} Whole dict as JSON, or set one key "
                                        f"with --{name}.KEY VALUE.")
            else:
                parse = _parser_for(value) if value is not None else str
                group.add_argument(f"--{name}", type=_none_or(parse), default=None,
                                   metavar=type(value).__name__.upper() if value is not None else "STR",
                                   help=f.metadata.get("help", ""))

    walk(default, "", parser.add_argument_group("config"))


def flatten(values: dict[str, Any], keep: tuple[str, ...] = (), prefix: str = "") -> dict[str, Any]:
    """Nested dicts to dotted keys (``{"model": {"depth": 8}}`` -> ``{"model.depth": 8}``), the inverse of
    :func:`put`; a dict at a dotted path in ``keep`` stays one value (a dict-valued field such as ``replay``)."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and path not in keep:
            out.update(flatten(value, keep, path + "."))
        else:
            out[path] = value
    return out


def put(tree: dict[str, Any], path: str, value: Any) -> None:
    """Set the dotted ``path`` (``"objective.scales.reward"``) in a nested dict of config changes."""
    node = tree
    *parents, leaf = path.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value


def overrides_from(args: argparse.Namespace, extra: list[str]) -> dict[str, Any]:
    """Nested dict of the flags given on the command line, plus ``--a.b.KEY VALUE`` dict entries."""
    out: dict[str, Any] = {}

    for key, value in vars(args).items():
        if "." in key or key in ("env", "model", "objective", "behavior", "train"):
            if value is not None:
                put(out, key, value)
    it = iter(extra)
    for token in it:
        if not token.startswith("--") or token.count(".") < 2:
            raise SystemExit(f"unrecognised argument {token!r} (see --help)")
        try:
            value = next(it)
        except StopIteration:
            raise SystemExit(f"{token} needs a value") from None
        put(out, token[2:], float(value))
    return out


def merge_dict_overrides(cfg: Config, changes: dict[str, Any]) -> dict[str, Any]:
    """Turn partial dict entries (e.g. one scale) into whole dicts based on ``cfg``'s current values."""
    for section, fields in changes.items():
        if not isinstance(fields, dict):
            continue
        current = getattr(cfg, section)
        for key, value in list(fields.items()):
            base = getattr(current, key, None)
            if isinstance(base, dict) and isinstance(value, dict):
                unknown = set(value) - set(base)
                if unknown:
                    raise SystemExit(f"--{section}.{key}: unknown keys {sorted(unknown)}; valid: {sorted(base)}")
                fields[key] = {**base, **value}
    return changes


def background_setting(text: str) -> str:
    """An argparse type: a background name or a dial setting ``dial@p`` (:func:`tpc_core.envs.backgrounds.
    parse_setting`), with its error as the message."""
    from .envs.backgrounds import parse_setting

    try:
        parse_setting(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text
