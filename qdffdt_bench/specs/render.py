"""One line per validation error, naming the file, the layer that supplied the value, the field and
the value: ``toy.toml: presets.smoke.train.batch_size: Input should be greater than 0 (got 0)``."""

from __future__ import annotations

import difflib
import json
import types
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError


def _fmt_value(v: Any) -> str:
    return json.dumps(v) if isinstance(v, (str, int, float, bool, list, type(None))) else repr(v)


def _has_path(d: Any, loc: tuple) -> bool:
    for part in loc:
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def field_paths(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every dotted field path of ``model`` ("train", "train.steps", ...), into its fields that are models
    themselves (or optional ones); not into dicts and lists, whose keys are the user's."""
    out = []
    for name, field in model.model_fields.items():
        out.append(prefix + name)
        for sub in _models(field.annotation):
            out += field_paths(sub, f"{prefix}{name}.")
    return out


def _models(tp: Any) -> list[type[BaseModel]]:
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return [m for arg in typing.get_args(tp) for m in _models(arg)]
    return []


def error_lines(path: Path, exc: ValidationError, layers: list[tuple[str, dict]], prefix: tuple[str, ...] = (),
                known: list[str] | None = None) -> list[str]:
    """One line per error: ``file: layer.field.path: message (got value)``. The layer is the last one
    that holds the field; a missing key belongs in the suite's ``[defaults]`` (else the first layer), not in the
    core's defaults under it. An unknown key gets
    "did you mean" from ``known``, the model's dotted field paths (:func:`field_paths`)."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = prefix + tuple(str(p) for p in err["loc"])
        layer = next((name for name, d in reversed(layers) if _has_path(d, loc)), None)
        if layer is None:
            names = [name for name, _ in layers]
            layer = ("defaults" if "defaults" in names else names[0]) if err["type"] == "missing" else ""
        where = ".".join(x for x in (layer, ".".join(loc)) if x)
        got = "" if err["type"] == "missing" else f" (got {_fmt_value(err.get('input'))})"
        close = []
        if err["type"] == "extra_forbidden":  # among the keys at the same depth: train.stepz → train.steps
            same_depth = [k for k in known or [] if k.count(".") == len(loc) - 1]
            close = difflib.get_close_matches(".".join(loc), same_depth, n=3, cutoff=0.75)
        hint = f". Did you mean: {', '.join(close)}?" if close else ""
        lines.append(f"{path}: {where}: {err['msg']}{got}{hint}")
    return lines
