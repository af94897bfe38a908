"""Command-line overrides: ``--set section.key=value`` (values parsed as TOML)."""

from __future__ import annotations

import tomllib
from typing import Any

from ..util.errors import SpecError


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["train.steps=300", "eval.targets=[20, 10]"]`` → nested dict (values parsed as TOML)."""
    flat: dict[str, Any] = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise SpecError([f"--set: expected KEY=VALUE (got {item!r})"])
        try:
            flat[key.strip()] = tomllib.loads(f"v = {val.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            flat[key.strip()] = val.strip()  # bare strings need no quotes
        except RecursionError:
            raise SpecError([f"--set {key.strip()}: its value is nested too deeply to be a spec value"]) from None
    return nest(flat)


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"train.steps": 5}`` → ``{"train": {"steps": 5}}``; nested values merge in (``{"train": {...}}``
    passes through)."""
    out: dict[str, Any] = {}
    for key, value in flatten(flat).items():
        node = out
        *head, last = key.split(".")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"train": {"steps": 5}}`` → ``{"train.steps": 5}`` (the inverse of :func:`parse_set`'s nesting)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out
