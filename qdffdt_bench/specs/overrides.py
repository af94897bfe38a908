"""Command-line overrides: ``--set section.key=value`` (values parsed as TOML)."""

from __future__ import annotations

from typing import Any

import tomllib

from ..errors import SpecError


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["train.steps=300", "eval.targets=[20, 10]"]`` → nested dict (values parsed as TOML)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise SpecError([f"--set: expected KEY=VALUE (got {item!r})"])
        try:
            value = tomllib.loads(f"v = {val.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = val.strip()  # bare strings need no quotes
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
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
