"""The one set-up of a run from its dataset, for the run itself (:mod:`.api`) and for the plan's probe
(:mod:`.plan`), so the plan times the model the run trains: the memory check before anything of the spec's size
is allocated, the normaliser fitted while the dataset is flattened, the learner, the window sampler."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..algo.learner import Learner, build_learner
from ..data.trajectories import FlatData, WindowSampler
from ..util import memory

if TYPE_CHECKING:
    import gymnasium as gym

    from ..contract.registry import Registry
    from ..contract.suite import Suite
    from ..data.normalizers import Normalizer
    from ..data.trajectories import Dataset
    from ..specs.schema import TaskSpec


@dataclass
class Built:
    normalizer: Normalizer
    flat: FlatData
    learner: Learner
    sampler: WindowSampler


def build_run(spec: TaskSpec, suite: Suite, ds: Dataset, registry: Registry, device: str,
              action_space: gym.Space, consume: bool = False) -> Built:
    """Normaliser → FlatData (fitting it; ``consume``: normalise the trajectories in place and drop them, so the
    dataset's memory is not held twice) → learner → sampler, after :func:`memory.check` has refused a spec that
    cannot fit."""
    shape = tuple(ds.trajectories[0].observations.shape[1:])
    memory.check(spec, (spec.data.frame_stack, *shape) if spec.data.frame_stack > 1 else shape, ds.action_dim,
                 ds.n_steps, device, f"{spec.suite}/{spec.task} {spec.variant.name}")
    normalizer = registry.normalizers.get(spec.data.obs_normalizer)()
    flat = FlatData(ds, normalizer, spec.data.rtg_scale, spec.data.reward_scale, spec.data.frame_stack,
                    fit_normalizer=True, consume=consume)
    learner = build_learner(spec, suite, ds, flat, registry, device, action_space)
    return Built(normalizer, flat, learner, WindowSampler(flat, spec.model.context_len, spec.train.window_start))
