"""ALE/*-v5 with the DQN/DT preprocessing, built from gymnasium's own wrappers.

``gym.make("ALE/<Game>-v5", frameskip=1)`` + ``AtariPreprocessing`` (up to 30 no-op starts, frame
skip 4 with a max over the last two frames, 84×84 grayscale, no life-loss terminals) gives one
84×84 uint8 frame per agent step: what the collector stores. Evaluation adds
``FrameStackObservation(4)``, which pads an episode's start by repeating its first frame; the
dataset sampler stacks stored frames the same way (``data.frame_stack = 4``).
Deviations from DT's own Env: INTER_AREA resize (gymnasium) rather than INTER_LINEAR, and
reset padding by repetition rather than zeros.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

GAMES = {"pong": "Pong", "breakout": "Breakout", "qbert": "Qbert", "seaquest": "Seaquest"}
MAX_FRAMES = 108_000  # 30 minutes of play; 27k agent steps at frame skip 4


def make_frames_env(game: str, sticky: float, render_mode: str | None = None) -> gym.Env:
    """Single 84×84 frames per agent step; ``sticky`` = ALE's repeat_action_probability."""
    import ale_py

    gym.register_envs(ale_py)
    env = gym.make(f"ALE/{GAMES[game]}-v5", frameskip=1, repeat_action_probability=sticky,
                   max_num_frames_per_episode=MAX_FRAMES, render_mode=render_mode)
    return AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True,
                              terminal_on_life_loss=False)


def make_eval_env(game: str, sticky: float = 0.0, stack: int = 4, render_mode: str | None = None) -> gym.Env:
    """The agent's env: ``stack`` frames (4, 84, 84) uint8; sticky actions off, as DT evaluated."""
    return FrameStackObservation(make_frames_env(game, sticky, render_mode), stack, padding_type="reset")


def ram(env: gym.Env):
    """The console's 128-byte RAM of the running game."""
    return env.unwrapped.ale.getRAM()
