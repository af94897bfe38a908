"""What a run will need in memory, estimated from its spec and its dataset before anything is allocated, so a
spec the machine cannot hold (``train.batch_size=65536`` with ``model.context_len=1024``, say) is refused in one
line with the estimate instead of growing until the kernel kills it.

The estimate is deliberately rough (±2×) and errs high: fp32 everywhere; parameters of the policy, the twin
critics and the V / alpha networks, each with a gradient, Adam's two moments and (policy, critics) a target
copy; a training batch's saved activations for the policy (every transformer layer keeps ~20·d floats per
token plus three T×T attention maps per head), the local MLP and the critics (and a CNN's feature maps for
every frame of the window); the V / alpha stage's batch; and what the sampler adds to the dataset's arrays
(which are loaded by then, so not counted). Only what is not yet allocated is compared with what the device
has free.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

from .errors import BenchError

if TYPE_CHECKING:
    from ..specs.schema import TaskSpec

FLOAT = 4  # bytes: estimates are for fp32, the default


def estimate(spec: TaskSpec, obs_shape: tuple[int, ...], action_dim: int, n_steps: int) -> dict[str, float]:
    """Bytes by part (``params``, ``activations``, ``value_stage``, ``sampler``)."""
    m, tr, vs, v = spec.model, spec.train, spec.value, spec.variant
    d, L, H, K = m.embed_dim, m.n_layers, m.n_heads, m.context_len
    obs_dim = math.prod(obs_shape)
    image = len(obs_shape) == 3
    enc = 1_700_000 + 3136 * d if image else obs_dim * d  # NatureCNN trunk + projection, or one linear layer
    feat = d if image else obs_dim  # what the MLPs see of an observation
    policy = (enc + L * 12 * d * d + m.max_timestep * d + 4 * d * (action_dim + 1)
              + (m.mlp_layers * m.mlp_hidden ** 2 + (feat + 1) * m.mlp_hidden if v.use_local else 0))
    critics = 2 * (m.critic_layers * m.critic_hidden ** 2 + (feat + action_dim) * m.critic_hidden) + \
        (2 * enc if image else 0)
    value = 3 * m.value_hidden ** 2 + 2 * m.alpha_hidden ** 2 + 2 * feat * max(m.value_hidden, m.alpha_hidden)
    q = v.q_learning
    # weights + gradient + Adam's two moments (+ a target copy of the policy and critics when Q-learning)
    params = FLOAT * (policy * (5 if q else 4) + (critics * 5 if q else 0) + value * 4)
    T = K * (3 if v.action_tokens else 2)  # tokens per window
    B = tr.batch_size
    per_window = (T * L * 20 * d + H * L * 3 * T * T if v.use_global else 0) + \
        K * (3 * m.mlp_layers * m.mlp_hidden if v.use_local else 0) + \
        (K + 1) * (2 * 3 * m.critic_layers * m.critic_hidden if q else 0) + \
        (K + 1) * (42_240 * (3 if q else 1) if image else 2 * obs_dim)
    activations = FLOAT * B * per_window
    value_stage = FLOAT * vs.batch_size * (2 * obs_dim + 6 * max(m.value_hidden, m.alpha_hidden))
    # the sampler normalises the dataset's arrays in place and adds RTGs, rewards at the critic's scale and indices
    sampler = FLOAT * n_steps * 4
    return {"params": params, "activations": activations, "value_stage": value_stage, "sampler": sampler}


def available(device: str) -> int | None:
    """Bytes the device has free now (CPU: MemAvailable, or less where this process's cgroup caps its memory —
    a container's /proc/meminfo shows the host's; CUDA: free device memory); None if unknown."""
    if device.startswith("cuda"):
        import torch

        return int(torch.cuda.mem_get_info()[0])
    free = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    free = int(line.split()[1]) * 1024
    except OSError:
        pass
    if free is None:
        try:
            free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            pass
    capped = _cgroup_headroom()
    return capped if free is None else free if capped is None else min(free, capped)


def _cgroup_headroom() -> int | None:
    """The cap of this process's memory cgroup less its use (v2: memory.max − memory.current; v1:
    memory.limit_in_bytes − memory.usage_in_bytes), read where the cgroup's files are mounted (its own path, or
    the namespace's root); None without a cap (v1 writes "no cap" as a number near 2⁶³)."""
    try:
        with open("/proc/self/cgroup") as f:
            lines = [line.strip().split(":", 2) for line in f if line.count(":") >= 2]
    except OSError:
        return None
    places = []
    for _, controllers, rel in lines:
        if controllers == "":
            places += [(os.path.join("/sys/fs/cgroup", rel.lstrip("/")), "memory.max", "memory.current")]
        elif "memory" in controllers.split(","):
            places += [(os.path.join("/sys/fs/cgroup/memory", rel.lstrip("/")), "memory.limit_in_bytes",
                        "memory.usage_in_bytes"), ("/sys/fs/cgroup/memory", "memory.limit_in_bytes",
                                                   "memory.usage_in_bytes")]
    for base, cap_file, use_file in places:
        try:
            with open(os.path.join(base, cap_file)) as f:
                cap = f.read().strip()
            with open(os.path.join(base, use_file)) as f:
                used = int(f.read().strip())
        except (OSError, ValueError):
            continue
        if cap == "max" or int(cap) >= 2**60:
            return None
        return max(int(cap) - used, 0)
    return None


def refuse_beyond_free(need: float, declared: str) -> None:
    """Raise the one-line refusal of sizes a file declares (``declared``: e.g. "x.hdf5: its arrays declare") when
    ``need`` bytes exceed what the machine has free now; a header can declare 10¹² rows in a few bytes."""
    from .errors import DatasetError

    free = available("cpu")
    if free is not None and need > free:
        raise DatasetError(f"{declared} {need / 2**30:.1f} GiB, more than the {free / 2**30:.1f} GiB this machine has "
                           "free; refused before reading")


def gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def check(spec: TaskSpec, obs_shape: tuple[int, ...], action_dim: int, n_steps: int, device: str, where: str) -> None:
    """Refuse, in one line naming the estimate, its largest part and what is free, a run that cannot fit."""
    parts = estimate(spec, obs_shape, action_dim, n_steps)
    need, free = sum(parts.values()), available(device)
    if free is None or need <= free:
        return
    big = max(parts, key=lambda k: parts[k])
    hint = {"activations": "train.batch_size, model.context_len or model.embed_dim",
            "params": "model.embed_dim, model.n_layers or the hidden widths",
            "value_stage": "value.batch_size", "sampler": "data.collect_steps (a smaller dataset)"}[big]
    raise BenchError(f"{where}: this spec needs about {gib(need)} on {device} (mostly {big}: {gib(parts[big])}), more "
                     f"than the {gib(free)} free; lower {hint}")
