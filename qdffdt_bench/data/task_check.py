"""What a dataset says it is, checked against the task that will train on it and score it.

A Minari dataset carries its own description: the env it was collected in (``env_spec``: id, kwargs such as
``maze_map`` or ``tasks_to_complete``, ``max_episode_steps``), the env it should be evaluated in
(``eval_env_spec``), reference scores, author and algorithm. ``minari_io.metadata_claims`` reads that block from the
metadata; each suite names the fields its tasks depend on (``Suite.declared_fields``: a maze's walls and
goal cell, a kitchen's target subtasks, a locomotion env's name) as (field, what the dataset declares, what
the task evaluates), and :func:`check_task` refuses any pair that differs in one line naming both values,
unless the spec says ``data.check_task = false``. A D4RL HDF5 file declares no env, so nothing can be checked
there: the provenance says so. The outcome goes to the run's provenance either way (``dataset.task_check``).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

from ..util.errors import DatasetError
from .minari_io import env_name, metadata_claims, read_metadata_claims  # noqa: F401 - the plugins' imports

if TYPE_CHECKING:
    from ..contract.suite import Suite
    from ..specs.schema import TaskSpec
    from .trajectories import DatasetInfo


def check_task(spec: TaskSpec, suite: Suite, info: DatasetInfo, where: str) -> dict:
    """Compare what the dataset declares with what ``spec``'s task evaluates (``Suite.declared_fields``);
    raise :class:`DatasetError` on a mismatch unless ``spec.data.check_task`` is false. Returns the record for
    the provenance: ``{"checked", "passed", "fields": {name: {"dataset", "task"}}, "mismatches": [names]}``."""
    def unchecked(why: str) -> dict:
        return {"checked": False, "passed": None, "fields": {}, "mismatches": [], "why": why}

    decl = info.metadata.get("declared")
    if spec.eval.protocol == "dataset":  # the task was made the dataset's own (dataset_protocol)
        return unchecked("eval.protocol = dataset: scored on the dataset's own eval env")
    if not decl or not decl.get("env_spec"):
        return unchecked(f"the {info.source} source declares no env (D4RL HDF5 files and DQN-Replay logs carry none)")
    fields = suite.declared_fields(spec, decl)
    if not fields:
        return unchecked(f"suite '{spec.suite}' compares no declared field (Suite.declared_fields)")
    mismatches = [name for name, got, want in fields if got != want]
    record = {"checked": bool(spec.data.check_task), "passed": not mismatches,
              "fields": {name: {"dataset": got, "task": want} for name, got, want in fields},
              "mismatches": mismatches}
    if mismatches and spec.data.check_task:
        name, got, want = next(f for f in fields if f[0] == mismatches[0])
        more = f" (and {len(mismatches) - 1} more: {', '.join(mismatches[1:])})" if len(mismatches) > 1 else ""
        hint = suite.declared_hint(spec, decl, name) or ""
        raise DatasetError(
            f"{where}: the dataset declares {name} = {_short(got)}, but task {spec.suite}/{spec.task} evaluates "
            f"{_short(want)}{more}; give the dataset made for this task{hint}, or `--set data.check_task=false` to "
            "train on it anyway (scored on the task's env, recorded in provenance.json)")
    return record


def _short(v: Any) -> str:
    s = json.dumps(v) if not isinstance(v, str) else repr(v)
    return s if len(s) <= 120 else s[:117] + "..."


def dataset_protocol(spec: TaskSpec, suite: Suite) -> dict:
    """Spec overrides that make ``spec``'s task the one its dataset declares for evaluation: the suite's part
    (``Suite.dataset_protocol``: a maze's start and goal cells, a kitchen's targets) and the core's: the eval
    env's ``max_episode_steps`` as ``eval.horizon`` and, for normalised scores, the dataset's reference scores."""
    if spec.data.hdf5_path:
        raise DatasetError(f"eval.protocol = dataset: {spec.data.hdf5_path} is a D4RL HDF5 file, which declares no "
                           "eval env; use eval.protocol = task")
    decl = read_metadata_claims(spec.data.dataset_id)
    env = decl.get("eval_env_spec") or decl.get("env_spec")
    if env is None:
        raise DatasetError(f"eval.protocol = dataset: '{spec.data.dataset_id}' declares no env spec")
    out: dict = dict(suite.dataset_protocol(spec, {**decl, "eval_env_spec": env}))
    ev = dict(out.get("eval", {}))
    if env.get("max_episode_steps"):
        ev["horizon"] = int(env["max_episode_steps"])
    if spec.eval.score == "normalized" and decl.get("ref_min_score") is not None \
            and decl.get("ref_max_score") is not None:
        ev["ref_min"], ev["ref_max"] = float(decl["ref_min_score"]), float(decl["ref_max_score"])
    if ev:
        out["eval"] = ev
    return out
