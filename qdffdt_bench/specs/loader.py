"""Loading a suite's spec file and merging its layers into one :class:`TaskSpec` (docs/design.md §4).

A suite's spec file has four kinds of tables, merged in this order over the core's defaults
(``specs/defaults.toml``: the paper's values and those most suites share, so a suite writes only what differs):

    [defaults]            the suite's values (every key the core does not give, and any it changes)
    [tasks.<task>]        per-task overrides (λ from Table 5, reference scores, ...)
    [variants.<variant>]  per-variant overrides (e.g. DFFDT's Table 6 hyperparameters)
    [presets.<preset>]    ``paper`` (the paper's values), ``smoke`` (minutes on 2 CPU cores), ...
    [presets.<preset>.variants.<variant>]   a variant's values under that preset (e.g. DT's own budget,
                          scaled like the preset's)
    (the variant's forced values, e.g. ssdt's K = 1: a preset's K does not undo what defines SSDT)

then the command line's overrides (``--context``, ``--bellman``, ``--set a.b=c`` ...). A validation
error is reported against the layer that supplied the bad value (:mod:`.render`).
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ..util.errors import BenchError, SpecError, UnknownNameError
from .render import error_lines, field_paths
from .schema import SuiteFile, TaskSpec

M = TypeVar("M", bound=BaseModel)


def deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


TOML_MAX_BYTES = 4 << 20  # a suite's spec file is ~10 kB; a sweep file less
MAX_DEPTH = 16  # tables and arrays within each other: our deepest is 4 (variants.dt.train.steps)


def parse_toml(text: str, where: str) -> dict:
    """TOML text as plain data, or a one-line :class:`SpecError`: invalid TOML, or nested deeper than
    :data:`MAX_DEPTH` (tomllib recurses per level, so 10⁵ brackets would end in a RecursionError)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError([f"{where}: invalid TOML: {exc}"]) from None
    except RecursionError:
        raise SpecError([f"{where}: nested deeper than the {MAX_DEPTH} levels a spec may have"]) from None
    stack: list[tuple[Any, int]] = [(raw, 1)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        for child in children:
            if isinstance(child, dict | list):
                if depth >= MAX_DEPTH:
                    raise SpecError([f"{where}: nested deeper than the {MAX_DEPTH} levels a spec may have"])
                stack.append((child, depth + 1))
    return raw


def load_toml_model(path: str | Path, model: type[M]) -> M:
    """A TOML file validated by ``model``; one line per problem (file not found, not a regular file or too
    large — a FIFO would hang the read —, invalid TOML or too deep, each field)."""
    from ..util.errors import BenchError
    from ..util.files import read_regular

    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        raise SpecError([f"{path}: file not found"])
    try:
        data = read_regular(path, TOML_MAX_BYTES, follow_links=True)
    except BenchError as exc:
        raise SpecError([str(exc)]) from None
    try:
        text = data.decode()
    except UnicodeDecodeError as exc:
        raise SpecError([f"{path}: not UTF-8 text (byte {exc.start})"]) from None
    raw = parse_toml(text, str(path))
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise SpecError(error_lines(path, exc, [("", raw)], known=field_paths(model))) from None


CORE_DEFAULTS = Path(__file__).with_name("defaults.toml")
"""The layer under every suite file's ``[defaults]`` (the same tables: data, model, value, train, eval)."""


def core_defaults() -> dict:
    """:data:`CORE_DEFAULTS` as plain data (a package file, read through the same bounded TOML reader)."""
    from ..util.files import read_regular

    return parse_toml(read_regular(CORE_DEFAULTS, TOML_MAX_BYTES, follow_links=True).decode(), str(CORE_DEFAULTS))


def load_suite_file(path: str | Path) -> SuiteFile:
    return load_toml_model(path, SuiteFile)


def resolve_spec(
    path: str | Path,
    task: str,
    variant: dict[str, Any],
    preset: str = "paper",
    overrides: dict[str, Any] | None = None,
    variant_overrides: dict[str, Any] | None = None,
    options_model: type[BaseModel] | None = None,
) -> TaskSpec:
    """Merge core defaults ← defaults ← task ← variant ← preset ← preset's variant ← forced ← CLI overrides and
    validate.

    Args:
        variant: the variant's structure (``VariantSpec`` fields), from ``algo.variants``.
        variant_overrides: spec overrides the variant itself forces (e.g. ssdt's K = 1).
        options_model: the suite's model of ``options``; the validated instance stays on the spec
            (``spec.suite_options``).
    """
    from .variants import with_fused_alpha

    path = Path(path)
    sf = load_suite_file(path)
    if task not in sf.tasks:
        raise UnknownNameError("task", task, sf.tasks, owner=f"suite '{sf.suite}'")
    if preset not in sf.presets:
        raise UnknownNameError("preset", preset, sf.presets, owner=f"suite '{sf.suite}'")
    preset_layer = {k: v for k, v in sf.presets[preset].items() if k != "variants"}
    preset_variants = sf.presets[preset].get("variants", {})
    if not isinstance(preset_variants, dict):
        raise SpecError([f"{path}: presets.{preset}.variants: expected a table of variants (got {preset_variants!r})"])
    layers = [
        ("core defaults", core_defaults()),
        ("defaults", sf.defaults),
        (f"tasks.{task}", sf.tasks[task]),
        (f"variants.{variant['name']}", sf.variants.get(variant["name"], {})),
        (f"presets.{preset}", preset_layer),
        (f"presets.{preset}.variants.{variant['name']}", preset_variants.get(variant["name"], {})),
        (f"variant '{variant['name']}'", variant_overrides or {}),
        ("command line", overrides or {}),
    ]
    merged: dict[str, Any] = {}
    for _, layer in layers:
        merged = deep_merge(merged, layer)
    try:
        variant = with_fused_alpha(variant, merged.pop("fused_alpha", None))
    except BenchError as exc:
        raise SpecError([f"{path}: {exc}"]) from None
    merged.update(suite=sf.suite, task=task, variant=variant)
    if isinstance(merged.get("data", {}).get("dataset_id"), str):
        merged["data"]["dataset_id"] = merged["data"]["dataset_id"].replace("{task}", task)
    try:
        spec = TaskSpec.model_validate(merged)
    except ValidationError as exc:
        raise SpecError(error_lines(path, exc, layers, known=field_paths(TaskSpec))) from None
    try:
        return spec.with_options_model(options_model)
    except ValidationError as exc:
        raise SpecError(error_lines(path, exc, layers, prefix=("options",),
                                    known=field_paths(options_model, "options.") if options_model else None)) from None


def validate_file(path: str | Path, variants: dict[str, tuple[dict, dict]],
                  options_model: type[BaseModel] | None = None) -> list[str]:
    """Resolve every task × variant × preset of a spec file; return all error lines (empty = valid)."""
    try:
        sf = load_suite_file(path)
    except SpecError as exc:
        return exc.lines
    errors: list[str] = []
    for task in sf.tasks:
        for structure, forced in variants.values():
            for preset in sf.presets:
                try:
                    resolve_spec(path, task, structure, preset, None, forced, options_model)
                except SpecError as exc:
                    errors.extend(line for line in exc.lines if line not in errors)
    named = [(f"variants.{v}", v) for v in sf.variants] + [
        (f"presets.{p}.variants.{v}", v) for p, table in sf.presets.items()
        if isinstance(table.get("variants"), dict) for v in table["variants"]]
    errors += [f"{path}: {where}: unknown variant (known: {', '.join(sorted(variants))})"
               for where, v in named if v not in variants]
    return errors
