"""A deterministic MDP where sequence models must stitch (paper §2, docs/design.md §7).

States A, B, C, D, E, I, J, K (one-hot observations); actions 0 = up, 1 = down.
A: up→B, down→I;  B→C, C→D, I→J, J→D (either action);  D: up→E, down→K;  E and K end the episode.
Rewards (spec options): C→D = reward_cd, D→E = reward_de, D→K = reward_dk, all others 0.
``info["success"]`` is True when the episode ends at E via B (the stitched path A-B-C-D-E).

``observation="image"`` renders each state as a 4×84×84 uint8 stack (a 12-px square at a
state-dependent place), so the same MDP exercises the ``nature_cnn`` encoder. ``render_mode=
"rgb_array"`` draws that frame as a 336×336 RGB picture (for ``qdffdt-bench evaluate --video``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

STATES = "ABCDEIJK"
S = {c: i for i, c in enumerate(STATES)}
UP, DOWN = 0, 1
NEXT = {("A", UP): "B", ("A", DOWN): "I", ("D", UP): "E", ("D", DOWN): "K"}
for s, n in (("B", "C"), ("C", "D"), ("I", "J"), ("J", "D")):
    NEXT[(s, UP)] = NEXT[(s, DOWN)] = n
TERMINAL = {"E", "K"}


def q_star(reward_cd: float, reward_de: float, reward_dk: float, gamma: float = 1.0) -> np.ndarray:
    """Q*(s, a) by dynamic programming, (len(STATES), 2) indexed [S[s], a]: Q*(s, a) = r(s, a) +
    γ·max_a' Q*(s', a'), 0 past E and K. With the default rewards and γ = 1 these are the paper's §2
    values: Q(D, up) = 10, Q(D, down) = 1, Q(C, ·) = 10 + max_a Q(D, a) = 20."""
    rewards = {("C", "D"): reward_cd, ("D", "E"): reward_de, ("D", "K"): reward_dk}
    q = np.zeros((len(STATES), 2))
    for _ in range(len(STATES)):  # the longest path has 4 steps: this many sweeps is exact
        for (s, a), nxt in NEXT.items():
            future = 0.0 if nxt in TERMINAL else q[S[nxt]].max()
            q[S[s], a] = rewards.get((s, nxt), 0.0) + gamma * future
    return q


def one_hot(state: str) -> np.ndarray:
    v = np.zeros(len(STATES), dtype=np.float32)
    v[S[state]] = 1.0
    return v


def frame(state: str) -> np.ndarray:
    i = S[state]
    img = np.zeros((4, 84, 84), dtype=np.uint8)
    r, c = 8 + 24 * (i // 3), 8 + 24 * (i % 3)
    img[:, r:r + 12, c:c + 12] = 255
    return img


class StitchToyEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, reward_cd: float = 10.0, reward_de: float = 10.0, reward_dk: float = 1.0,
                 observation: str = "onehot", render_mode: str | None = None):
        if observation not in ("onehot", "image"):
            raise ValueError(f"observation must be 'onehot' or 'image' (got {observation!r})")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' (got {render_mode!r})")
        self.render_mode = render_mode
        self.render_obs = frame if observation == "image" else one_hot
        self.observation_space = (
            spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8) if observation == "image"
            else spaces.Box(0.0, 1.0, shape=(len(STATES),), dtype=np.float32)
        )
        self.action_space = spaces.Discrete(2)
        self.rewards = {("C", "D"): reward_cd, ("D", "E"): reward_de, ("D", "K"): reward_dk}
        self.path = "A"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.path = "A"
        return self.render_obs("A"), {}

    def step(self, action):
        s = self.path[-1]
        if s in TERMINAL:
            raise RuntimeError("step() after the episode ended; call reset()")
        nxt = NEXT[(s, int(action))]
        self.path += nxt
        reward = float(self.rewards.get((s, nxt), 0.0))
        done = nxt in TERMINAL
        info = {"success": self.path == "ABCDE"} if done else {}
        return self.render_obs(nxt), reward, done, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        gray = frame(self.path[-1])[0].repeat(4, 0).repeat(4, 1)  # 336×336
        return np.stack([gray, gray // 2, gray // 4], axis=-1)
