"""Variants of docs/design.md §2.8, all presets of the one core (never copies of it).

| variant         | branches                   | α̂            | Q-learning |
|-----------------|----------------------------|---------------|------------|
| qdffdt          | global + local             | learned       | yes        |
| dffdt           | global + local             | learned       | no         |
| qrc-transformer | global                     | ≡ 1           | yes        |
| qrc-mlp         | local                      | ≡ 0           | yes        |
| rc-mlp          | local                      | ≡ 0           | no         |
| dt              | global, with action tokens | —             | no         |
| dt-noact        | global (DT without actions, Fig. 5) | —    | no         |
| ssdt            | dt with K = 1              | —             | no         |
| qt              | global, with action tokens | —             | yes        |

``qrc-transformer`` is our QT re-implementation on (R̂, s) tokens, as QDFFDT's global branch is; ``qt``
keeps QT's own (R̂, s, a) tokens (the paper's "unified codebase" allows either).

Hyperparameters that a variant changes (e.g. DFFDT's Table 6) live in the suite's spec file
under ``[variants.<name>]`` so they stay visible; only structure lives here.

α̂ is decided here, once per spec, in this order: ``--alpha-fixed`` (Table 3), then a spec's
``fused_alpha`` table (Atari's Table 7 α̂ per game), then the variant's own kind. Both options
apply to *fused* variants only (:func:`is_fused`); at run time the learner's ``alpha_hat`` is the
one function that turns the result into α̂(s), in training and at evaluation alike.
"""

from __future__ import annotations

from typing import Any

from ..util.errors import BenchError, UnknownNameError


def _variant(*, branches: str, action_tokens: bool = False, q_learning: bool, alpha: float | None) -> dict[str, Any]:
    """A variant's structure: ``branches`` "global", "local" or "both"; ``alpha=None``: α̂ is learned (Eq. 3),
    else fixed at that value."""
    return dict(use_global=branches in ("global", "both"), use_local=branches in ("local", "both"),
                action_tokens=action_tokens, q_learning=q_learning,
                alpha="learned" if alpha is None else "fixed", alpha_fixed=alpha)


VARIANTS: dict[str, dict[str, Any]] = {
    "qdffdt": _variant(branches="both", q_learning=True, alpha=None),
    "dffdt": _variant(branches="both", q_learning=False, alpha=None),
    # single branch: the fusion weight is moot
    "qrc-transformer": _variant(branches="global", q_learning=True, alpha=1.0),
    "qrc-mlp": _variant(branches="local", q_learning=True, alpha=0.0),
    "rc-mlp": _variant(branches="local", q_learning=False, alpha=0.0),
    "dt": _variant(branches="global", action_tokens=True, q_learning=False, alpha=1.0),
    "dt-noact": _variant(branches="global", q_learning=False, alpha=1.0),  # App. C.1: the fair baseline of SSDT
    "ssdt": _variant(branches="global", action_tokens=True, q_learning=False, alpha=1.0),
    "qt": _variant(branches="global", action_tokens=True, q_learning=True, alpha=1.0),  # QT's tokens: (R̂, s, a)
}

# Spec values a variant forces, applied after the presets (a preset's K does not undo what defines SSDT)
# and before the command line.
FORCED: dict[str, dict[str, Any]] = {"ssdt": {"model": {"context_len": 1}}}


def is_fused(structure: dict[str, Any]) -> bool:
    """The one rule for "fused": both branches, so α̂ actually weighs one against the other."""
    return bool(structure["use_global"] and structure["use_local"])


def variant_structure(name: str, alpha_fixed: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(VariantSpec fields, forced spec overrides) for ``name`` and the ``--alpha-fixed`` option."""
    if name not in VARIANTS:
        raise UnknownNameError("variant", name, VARIANTS)
    structure = dict(VARIANTS[name], name=name)
    if alpha_fixed is not None:
        if not is_fused(structure):
            raise BenchError(f"--alpha-fixed needs a variant with both branches (qdffdt, dffdt), not '{name}'")
        structure.update(alpha="fixed", alpha_fixed=float(alpha_fixed))
    return structure, FORCED.get(name, {})


def with_fused_alpha(structure: dict[str, Any], table: Any) -> dict[str, Any]:
    """Apply a spec's ``fused_alpha = {alpha = "fixed", alpha_fixed = X}`` table: it sets α̂ of fused
    variants whose α̂ is still learned; ``--alpha-fixed`` (already in ``structure``) wins over it and
    single-branch variants ignore it."""
    if table is None:
        return structure
    allowed = {"alpha", "alpha_fixed"}
    if not isinstance(table, dict) or not set(table) <= allowed:
        raise BenchError(f"fused_alpha: only {sorted(allowed)} may be set (got {table!r})")
    if not is_fused(structure) or structure["alpha"] == "fixed":
        return structure
    return {**structure, **table}


def all_structures() -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    return {name: variant_structure(name) for name in VARIANTS}
