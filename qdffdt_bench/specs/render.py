"""One line per validation error, naming the file, the layer that supplied the value, the field and
the value: ``specs/toy.toml: presets.smoke.train.batch_size: Input should be greater than 0 (got 0)``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError


def _fmt_value(v: Any) -> str:
    return json.dumps(v) if isinstance(v, (str, int, float, bool, list, type(None))) else repr(v)


def _has_path(d: Any, loc: tuple) -> bool:
    for part in loc:
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def error_lines(path: Path, exc: ValidationError, layers: list[tuple[str, dict]], prefix=()) -> list[str]:
    """One line per error: ``file: layer.field.path: message (got value)``. The layer is the last one
    that holds the field; a missing key belongs in the first layer (``[defaults]``)."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = prefix + tuple(str(p) for p in err["loc"])
        layer = next((name for name, d in reversed(layers) if _has_path(d, loc)), None)
        if layer is None:
            layer = layers[0][0] if err["type"] == "missing" else ""
        where = ".".join(x for x in (layer, ".".join(loc)) if x)
        got = "" if err["type"] == "missing" else f" (got {_fmt_value(err.get('input'))})"
        lines.append(f"{path}: {where}: {err['msg']}{got}")
    return lines
