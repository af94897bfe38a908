"""Recording a behaviour policy's episodes as trajectories (what suites' collectors share)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .trajectories import Trajectory


def record_episodes(env, act: Callable[[Any, int], Any], steps: int, seed: int, *, obs_dtype=None,
                    act_dtype=None, on_reset: Callable[[], None] | None = None, progress=None,
                    label: str = "collect") -> list[Trajectory]:
    """``steps`` environment steps of ``act(obs, n)`` (n = steps taken so far) in full episodes, the
    k-th reset with seed ``seed + k``; the last episode is cut at ``steps``. ``on_reset`` runs after
    every reset (e.g. to clear a scripted player's memory). Closes ``env``."""
    trajs: list[Trajectory] = []
    n = ep = 0
    task = progress.add_task(label, total=steps, info="") if progress else None
    while n < steps:
        obs, _ = env.reset(seed=seed + ep)
        if on_reset is not None:
            on_reset()
        ob, ac, rw, terminated = [obs], [], [], False
        while n < steps:
            a = act(obs, n)
            obs, r, term, trunc, _ = env.step(a)
            ob.append(obs)
            ac.append(a)
            rw.append(r)
            n += 1
            if term or trunc:
                terminated = bool(term)
                break
        trajs.append(Trajectory(np.asarray(np.stack(ob), dtype=obs_dtype), np.asarray(ac, dtype=act_dtype),
                                np.array(rw, np.float32), terminated))
        ep += 1
        if task is not None:
            progress.update(task, completed=n, info=f"{ep} episodes, last return {sum(rw):.0f}")
    env.close()
    if task is not None:
        progress.remove_task(task)
    return trajs
