"""Task specs (docs/design.md §4): the schema (:mod:`.schema`), loading and merging a suite's spec file
(:mod:`.loader`), one-line error rendering (:mod:`.render`) and ``--set`` parsing (:mod:`.overrides`)."""

from .loader import deep_merge, load_suite_file, resolve_spec, validate_file
from .overrides import flatten, nest, parse_set
from .schema import DataSpec, EvalSpec, ModelSpec, SuiteFile, TaskSpec, TrainSpec, ValueSpec, VariantSpec, spec_hash

__all__ = [
    "DataSpec", "EvalSpec", "ModelSpec", "SuiteFile", "TaskSpec", "TrainSpec", "ValueSpec", "VariantSpec",
    "deep_merge", "flatten", "load_suite_file", "nest", "parse_set", "resolve_spec", "spec_hash", "validate_file",
]
