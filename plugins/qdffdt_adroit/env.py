"""The evaluation env: gymnasium-robotics ``AdroitHandPen-v1`` under D4RL's episode rules.

gymnasium-robotics' pen never ends an episode; D4RL's (``mj_envs`` pen-v0, whose runs set the reference
scores 96.26 / 3076.83) ended it once the pen fell below 0.075 m. Without that rule a random policy,
whose pen falls within ~50 steps, collects −5 per remaining step and scores ≈ −300 (measured here:
−301 over one 100-step episode), far below D4RL's random reference; with it, 127 over 20 episodes,
the reference's order. D4RL's success ("goal achieved rate", DAPG's ``evaluate_success``) counts an
episode whose pen was at the target orientation (within 0.075 m, cosine > 0.95) in more than 20 steps.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

ENV_ID = "AdroitHandPen-v1"
DROP_HEIGHT = 0.075  # D4RL's goal_failed: pen centre below this height
SUCCESS_STEPS = 20  # D4RL / DAPG: success = goal achieved in more than this many steps


def pen_height(env: gym.Env) -> float:
    u = env.unwrapped
    return float(u.data.xpos[u.obj_body_id][2])


class D4RLPen(gym.Wrapper):
    """Ends the episode when the pen drops (D4RL's rule); ``info["success"]`` = goal achieved in more than
    ``SUCCESS_STEPS`` steps so far (at the last step: the episode's verdict)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.achieved = 0
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)

    def reset(self, **kw):
        self.achieved = 0
        obs, info = self.env.reset(**kw)
        return np.asarray(obs, np.float32), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.achieved += bool(info["success"])
        dropped = pen_height(self.env) < DROP_HEIGHT
        info = dict(info, goal_achieved=bool(info["success"]), success=self.achieved > SUCCESS_STEPS,
                    dropped=dropped)
        return np.asarray(obs, np.float32), r, term or dropped, trunc, info


def make_pen(horizon: int, render_mode: str | None = None) -> gym.Env:
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    kw = {"render_mode": render_mode} if render_mode else {}
    return D4RLPen(gym.make(ENV_ID, max_episode_steps=horizon, **kw))
