"""The goal-reaching ant: a waypoint-following low-level policy (D4RL's antmaze behaviour, docs/design.md §3).

D4RL's antmaze data came from a goal-reaching ant policy commanded by a waypoint planner. Ours is
trained here (``behavior.py``) on open ground — gymnasium's ``Ant-v4``, the very ant model and
physics that gymnasium-robotics' ``AntMaze_*-v4`` embeds in its mazes — to walk towards a waypoint.

Its input is *heading-free* (``features``): torso height, gravity and velocities in the torso's
yaw frame, joint angles and velocities, and the waypoint in the same frame. A policy that cannot
see its heading generalises to every heading a maze asks for, so it learns from a few minutes of
walking instead of having to see every direction. The offline-RL state stays D4RL's 29-d one
(``xy ‖ qpos[2:] ‖ qvel``); these features are only the controller's own view.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

# We stay on AntMaze_*-v4 (and Ant-v4, its physics, which our goal-reaching ant trains on) on purpose: Minari's
# D4RL/antmaze/*-v1 datasets were generated with v4, so their states and our evaluation share its physics.
# gymnasium's "is out of date, consider v5" notice on every make is then nothing a user can act on: only that
# notice, only for these envs, is silenced. Here, after gymnasium's import (its logger puts a "once" filter for
# its own deprecations in front of the filters when imported), and in the module every AntMaze env comes through
# (the suite imports it).
for _env in (r"AntMaze_\w+-v4", r"Ant-v4"):
    warnings.filterwarnings("ignore", message=rf".*The environment {_env} is out of date", category=DeprecationWarning)

FEATURE_DIM = 28
WAYPOINT_CLIP = 2.0
"""The waypoint vector is clipped to this length (m): beyond it, only the direction matters."""


def quat_yaw(quat: np.ndarray) -> np.ndarray:
    """Yaw of MuJoCo (w, x, y, z) quaternions: atan2(2(wz + xy), 1 − 2(y² + z²))."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_rotate_inverse(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)ᵀ v: a world-frame vector in the body frame of unit quaternion q = (w, x, y, z)."""
    w, u = quat[..., :1], -quat[..., 1:]  # q⁻¹ = (w, −u)
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def is_flipped(qpos_rest: np.ndarray) -> bool:
    """The ant is down: its torso's up axis points below the horizon, R(q)₂₂ = 1 − 2(x² + y²) < 0. (Not
    Ant-v4's height range: in a maze the torso rises above 1 m where the ant scrambles against a wall.)"""
    _, x, y, _ = qpos_rest[1:5]
    return bool(1 - 2 * (x * x + y * y) < 0)


def features(xy: np.ndarray, qpos_rest: np.ndarray, qvel: np.ndarray, waypoint: np.ndarray) -> np.ndarray:
    """The controller's heading-free input (28-d) from D4RL's state pieces and a waypoint.

    ``qpos_rest`` = qpos[2:] (z, quaternion, 8 joint angles), ``qvel`` = the 14 velocities (world-frame
    linear, body-frame angular as MuJoCo's free joint gives them, 8 joint rates). Output:
    [z, gravity in body frame (3), joints (8), linear velocity in the yaw frame (3), angular velocity (3),
    joint rates (8), waypoint − xy in the yaw frame clipped to ``WAYPOINT_CLIP`` (2)]. Works batched.
    """
    z, quat, joints = qpos_rest[..., :1], qpos_rest[..., 1:5], qpos_rest[..., 5:13]
    yaw = quat_yaw(quat)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]

    def to_yaw_frame(v):  # rotate world-frame xy by −yaw
        return np.concatenate([c * v[..., :1] + s * v[..., 1:2], -s * v[..., :1] + c * v[..., 1:2]], axis=-1)

    gravity = quat_rotate_inverse(quat, np.broadcast_to(np.array([0.0, 0.0, -1.0]), quat.shape[:-1] + (3,)))
    lin = np.concatenate([to_yaw_frame(qvel[..., :2]), qvel[..., 2:3]], axis=-1)
    d = to_yaw_frame(np.asarray(waypoint) - xy)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    d = d * np.minimum(1.0, WAYPOINT_CLIP / np.maximum(n, 1e-8))
    return np.concatenate([z, gravity, joints, lin, qvel[..., 3:6], qvel[..., 6:14], d], axis=-1).astype(np.float32)


class WaypointAntEnv(gym.Env):
    """``Ant-v4`` on open ground, rewarded for walking towards a waypoint (the controller's training task).

    Each episode the ant starts at the origin facing a random direction; a waypoint is drawn
    ``U(2, 6)`` m away in a random direction and, once reached (within ``reach`` m), the next one is
    drawn from where the ant stands — so an episode is a chain of turns, as in a maze.

    r_t = (Δxy · unit(waypoint − xy)) / dt + 1[healthy] − 0.5 ‖a‖² (+ 5 on reaching a waypoint),
    i.e. Ant-v4's own reward with "forward" replaced by "towards the waypoint". Episodes end when
    the torso leaves Ant-v4's healthy height range (a flipped ant) or after ``max_steps``.
    ``action_noise`` adds N(0, σ²) to every action before it is applied (then clips to the bounds):
    training under the data collector's noise teaches a gait that does not flip under it.
    """

    metadata = {"render_modes": []}

    def __init__(self, max_steps: int = 1000, reach: float = 0.5, reach_bonus: float = 5.0,
                 action_noise: float = 0.0):
        self.ant = gym.make("Ant-v4", exclude_current_positions_from_observation=False,
                            reset_noise_scale=0.1).unwrapped
        self.max_steps, self.reach, self.reach_bonus, self.action_noise = max_steps, reach, reach_bonus, action_noise
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (FEATURE_DIM,), np.float32)
        self.action_space = self.ant.action_space
        self.waypoints_reached = 0

    def _draw_waypoint(self, xy: np.ndarray) -> None:
        angle, dist = self.np_random.uniform(-np.pi, np.pi), self.np_random.uniform(2.0, 6.0)
        self.waypoint = xy + dist * np.array([np.cos(angle), np.sin(angle)])

    def _obs(self) -> np.ndarray:
        q, v = self.ant.data.qpos, self.ant.data.qvel
        return features(q[:2].copy(), q[2:].copy(), v.copy(), self.waypoint)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.ant.reset(seed=int(self.np_random.integers(2**31)))
        # a random heading: rotate the torso's quaternion about z
        yaw = self.np_random.uniform(-np.pi, np.pi)
        qpos, qvel = self.ant.data.qpos.copy(), self.ant.data.qvel.copy()
        qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.ant.set_state(qpos, qvel)
        self.t, self.waypoints_reached = 0, 0
        self._draw_waypoint(qpos[:2].copy())
        return self._obs(), {}

    def step(self, action):
        before = self.ant.data.qpos[:2].copy()
        direction = self.waypoint - before
        direction /= max(np.linalg.norm(direction), 1e-8)
        if self.action_noise:
            action = np.clip(action + self.action_noise * self.np_random.normal(size=action.shape), -1.0, 1.0)
        _, _, terminated, _, _ = self.ant.step(action)
        after = self.ant.data.qpos[:2].copy()
        toward = float((after - before) @ direction / self.ant.dt)
        reward = toward + (0.0 if terminated else 1.0) - 0.5 * float(np.square(action).sum())
        self.t += 1
        if np.linalg.norm(self.waypoint - after) <= self.reach:
            reward += self.reach_bonus
            self.waypoints_reached += 1
            self._draw_waypoint(after)
        info = {"toward_velocity": toward, "waypoints_reached": self.waypoints_reached}
        return self._obs(), reward, bool(terminated), self.t >= self.max_steps, info

    def close(self):
        self.ant.close()


class AntActor(nn.Module):
    """The committed controller: a tanh-squashed MLP over normalised features, loaded without SB3.

    a = tanh(μ(ĥ)) with ĥ = clip((f − mean) / sqrt(var + 1e-8), ±10) when the training run normalised
    observations (``obs_mean``/``obs_var`` buffers; zeros/ones otherwise). Hidden layers ReLU or Tanh
    as trained; the state dict holds ``meta`` fields naming them.
    """

    def __init__(self, sizes: list[int], activation: str, squash: bool, clip_low: float = -1.0, clip_high: float = 1.0):
        super().__init__()
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        layers: list[nn.Module] = []
        for i in range(len(sizes) - 2):
            layers += [nn.Linear(sizes[i], sizes[i + 1]), act()]
        layers.append(nn.Linear(sizes[-2], sizes[-1]))
        self.net = nn.Sequential(*layers)
        self.register_buffer("obs_mean", torch.zeros(sizes[0]))
        self.register_buffer("obs_var", torch.ones(sizes[0]))
        self.register_buffer("log_std", torch.full((sizes[-1],), -20.0))
        self.sizes, self.activation, self.squash = sizes, activation, squash
        self.clip_low, self.clip_high = clip_low, clip_high

    def meta(self) -> dict:
        return {"sizes": self.sizes, "activation": self.activation, "squash": self.squash}

    def save(self, path: str | Path, **extra) -> None:
        torch.save({"meta": self.meta(), "state": self.state_dict(), **extra}, path)

    @classmethod
    def load(cls, path: str | Path) -> AntActor:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        actor = cls(**blob["meta"])
        actor.load_state_dict(blob["state"])
        return actor.eval()

    @torch.no_grad()
    def act(self, feats: np.ndarray, noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        """Deterministic action, plus N(0, noise²) exploration noise on the final action (D4RL's protocol)."""
        x = torch.as_tensor(feats, dtype=torch.float32)
        x = ((x - self.obs_mean) / torch.sqrt(self.obs_var + 1e-8)).clamp(-10, 10)
        mu = self.net(x)
        a = torch.tanh(mu) if self.squash else mu
        a = a.numpy().astype(np.float32)
        if noise:
            a = a + noise * rng.normal(size=a.shape).astype(np.float32)
        return np.clip(a, self.clip_low, self.clip_high)
