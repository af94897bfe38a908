"""Variants of DESIGN §2.8, all presets of the one core (never copies of it).

| variant         | branches                   | α̂            | Q-learning |
|-----------------|----------------------------|---------------|------------|
| qdffdt          | global + local             | learned       | yes        |
| dffdt           | global + local             | learned       | no         |
| qrc-transformer | global                     | ≡ 1           | yes        |
| qrc-mlp         | local                      | ≡ 0           | yes        |
| rc-mlp          | local                      | ≡ 0           | no         |
| dt              | global, with action tokens | —             | no         |
| ssdt            | dt with K = 1              | —             | no         |

Hyperparameters that a variant changes (e.g. DFFDT's Table 6) live in the suite's spec file
under ``[variants.<name>]`` so they stay visible; only structure lives here.
"""

from __future__ import annotations

from typing import Any

from ..errors import BenchError, UnknownNameError

VARIANTS: dict[str, dict[str, Any]] = {
    "qdffdt": dict(use_global=True, use_local=True, action_tokens=False, q_learning=True, alpha="learned",
                   alpha_fixed=1.0),
    "dffdt": dict(use_global=True, use_local=True, action_tokens=False, q_learning=False, alpha="learned",
                  alpha_fixed=1.0),
    "qrc-transformer": dict(use_global=True, use_local=False, action_tokens=False, q_learning=True,
                            alpha="fixed", alpha_fixed=1.0),
    "qrc-mlp": dict(use_global=False, use_local=True, action_tokens=False, q_learning=True, alpha="fixed",
                    alpha_fixed=0.0),
    "rc-mlp": dict(use_global=False, use_local=True, action_tokens=False, q_learning=False, alpha="fixed",
                   alpha_fixed=0.0),
    "dt": dict(use_global=True, use_local=False, action_tokens=True, q_learning=False, alpha="fixed",
               alpha_fixed=1.0),
    "ssdt": dict(use_global=True, use_local=False, action_tokens=True, q_learning=False, alpha="fixed",
                 alpha_fixed=1.0),
}

# Spec values a variant forces, applied after [variants.<name>] and before the preset.
FORCED: dict[str, dict[str, Any]] = {"ssdt": {"model": {"context_len": 1}}}


def variant_structure(name: str, alpha_fixed: float | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(VariantSpec fields, forced spec overrides) for ``name`` and the ``--alpha-fixed`` option."""
    if name not in VARIANTS:
        raise UnknownNameError("variant", name, VARIANTS)
    structure = dict(VARIANTS[name], name=name)
    if alpha_fixed is not None:
        if not (structure["use_global"] and structure["use_local"]):
            raise BenchError(f"--alpha-fixed needs a variant with both branches (qdffdt, dffdt), not '{name}'")
        structure.update(alpha="fixed", alpha_fixed=float(alpha_fixed))
    return structure, FORCED.get(name, {})


def all_structures() -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    return {name: variant_structure(name) for name in VARIANTS}
