"""Where the harness's data files live: the spec files (``specs/``) and committed behaviour policies
(``behavior/``), which stay at the repository's top level.

Search order (the first root that holds the requested path wins):

1. ``$QDFFDT_BENCH_HOME`` — a directory with ``specs/`` (and ``behavior/``), e.g. a clone of the repository;
2. the source checkout this package runs from (an editable install or ``python -m`` in a clone);
3. the data files of an installed wheel: ``<sys.prefix>/share/qdffdt-bench`` (a venv or system install)
   or ``<user base>/share/qdffdt-bench`` (``pip install --user``).
"""

from __future__ import annotations

import os
import site
import sys
from pathlib import Path

from .errors import BenchError

HOME_ENV = "QDFFDT_BENCH_HOME"
SHARE = Path("share") / "qdffdt-bench"


def roots() -> list[Path]:
    """The candidate roots, in search order."""
    out = []
    if os.environ.get(HOME_ENV):
        out.append(Path(os.environ[HOME_ENV]).expanduser())
    checkout = Path(__file__).resolve().parents[1]
    if (checkout / "pyproject.toml").exists() and (checkout / "specs").is_dir():
        out.append(checkout)
    out += [Path(sys.prefix) / SHARE, Path(site.getuserbase()) / SHARE]
    return out


def resource(relpath: str | Path, missing_ok: bool = False) -> Path:
    """The first ``root/relpath`` that exists; otherwise a one-line error naming every place tried, or with
    ``missing_ok`` the first candidate (where a writer would create it, e.g. a new behaviour policy)."""
    tried = [r / relpath for r in roots()]
    for p in tried:
        if p.exists():
            return p
    if missing_ok:
        return tried[0]
    raise BenchError(f"{relpath}: not found in any data root ({', '.join(map(str, tried))}); set ${HOME_ENV} "
                     "to a directory holding specs/ and behavior/ (e.g. a clone of the repository)")


def spec_path(suite: str) -> Path:
    """``specs/<suite>.toml`` of an in-tree suite."""
    return resource(Path("specs") / f"{suite}.toml")
