"""Recording a behaviour policy's episodes as trajectories (what suites' collectors share)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .trajectories import Trajectory

if TYPE_CHECKING:
    import gymnasium as gym
    from numpy.typing import DTypeLike

    from ..util.progress import ProgressDisplay


def record_episodes(env: gym.Env, act: Callable[[Any, int], Any], steps: int | None, seed: int, *,
                    episodes: int | None = None, obs_dtype: DTypeLike | None = None, act_dtype: DTypeLike | None = None,
                    on_reset: Callable[[], None] | None = None, infos: list | None = None, close: bool = True,
                    progress: ProgressDisplay | None = None, label: str = "collect") -> list[Trajectory]:
    """Episodes of ``act(obs, n)`` (n = steps taken so far), the k-th reset with seed ``seed + k``: until
    ``steps`` environment steps are taken (the last episode cut there) and/or ``episodes`` episodes are
    done. ``on_reset`` runs after every reset (e.g. to clear a scripted player's memory); each episode's
    last ``info`` is appended to ``infos``. Closes ``env`` unless ``close`` is False."""
    if steps is None and episodes is None:
        raise ValueError("record_episodes needs steps or episodes")
    trajs: list[Trajectory] = []
    n = ep = 0
    task = progress.add_task(label, total=steps or episodes, info="") if progress else None

    def more() -> bool:
        return (steps is None or n < steps) and (episodes is None or ep < episodes)

    try:  # a failed collection removes its bar too (a sweep goes on past it)
        while more():
            obs, _ = env.reset(seed=seed + ep)
            if on_reset is not None:
                on_reset()
            ob, ac, rw, terminated, info = [obs], [], [], False, {}
            while steps is None or n < steps:
                a = act(obs, n)
                obs, r, term, trunc, info = env.step(a)
                ob.append(obs)
                ac.append(a)
                rw.append(r)
                n += 1
                if term or trunc:
                    terminated = bool(term)
                    break
            trajs.append(Trajectory(np.asarray(np.stack(ob), dtype=obs_dtype), np.asarray(ac, dtype=act_dtype),
                                    np.array(rw, np.float32), terminated))
            if infos is not None:
                infos.append(info)
            ep += 1
            if progress is not None and task is not None:
                progress.update(task, completed=n if steps else ep, info=f"{ep} episodes, last return {sum(rw):.0f}")
    finally:
        if progress is not None and task is not None:
            progress.remove_task(task)
    if close:
        env.close()
    return trajs
