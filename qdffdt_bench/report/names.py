"""What a table calls a run: the overrides its label names (``store.runs.run_label``: ``variant_key=value_...``) and
the method name made of them (the variant's paper name and what changes its training or headline), which every
Markdown table and plot of runs shows; the CSVs keep the labels themselves (what ``--compare`` takes)."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Iterable

_LABEL_KEY = re.compile(r"(?:^|_)([A-Za-z][\w.]*?)=")


def label_parts(label: str, variant: str) -> list[tuple[str, str]]:
    """The (key, value) overrides a run label names (``runs.run_label``: ``variant_key=value_key=value``, keys
    sorted, dotted, possibly with underscores, e.g. ``train.lambda_bc``), each value up to the next key."""
    rest = label[len(variant):]
    found = list(_LABEL_KEY.finditer(rest))
    ends = [m.start() for m in found[1:]] + [len(rest)] * bool(found)
    return [(m.group(1), rest[m.end():end]) for m, end in zip(found, ends, strict=True)]


def label_keys(label: str, variant: str) -> set[str]:
    """The override keys a run label names (:func:`label_parts`)."""
    return {k for k, _ in label_parts(label, variant)}


FIG_NAMES = {"dt": "DT", "rc-mlp": "RC-MLP", "dffdt": "DFFDT", "qrc-transformer": "QRC-Transformer",
             "qrc-mlp": "QRC-MLP", "qdffdt": "QDFFDT", "dt-noact": "DT (remove actions)", "ssdt": "SSDT", "qt": "QT"}
# label keys that say what a run records beside its headline (more rules scored, checkpoints kept), not what it
# trains or how its headline is scored: a table's method name leaves them out (its provenance line names every label)
RECORD_KEYS = {"eval.rules", "train.keep_checkpoints"}


def method_label(label: str, variant: str) -> str:
    """A run label as a table's method: the variant's paper name and the overrides that change what it trains
    or how it is scored (``QDFFDT (preset=cpu)``, ``QDFFDT (preset=cpu, train.q_ramp_steps=2000)``), not
    :data:`RECORD_KEYS`."""
    parts = [f"{k}={v}" for k, v in label_parts(label, variant) if k not in RECORD_KEYS]
    name = FIG_NAMES.get(variant, variant)
    return f"{name} ({', '.join(parts)})" if parts else name


def display_names(runs: Iterable[dict]) -> dict[str, str]:
    """label → the name a table shows for it: :func:`method_label` of its variant, or the label itself where two
    labels of ``runs`` (summaries: ``label`` and ``variant``) would share a name (they differ only in
    :data:`RECORD_KEYS`), so no two rows of a table read alike."""
    variant_of = {r["label"]: r["variant"] for r in runs}
    named = {label: method_label(label, v) for label, v in variant_of.items()}
    counts = Counter(named.values())
    return {label: n if counts[n] == 1 else label for label, n in named.items()}


def namer(names: dict[str, str] | None) -> Callable[[str], str]:
    """label → the name a table or plot shows for it: ``names``' (:func:`display_names`), else the label."""
    return lambda label: (names or {}).get(label, label)
