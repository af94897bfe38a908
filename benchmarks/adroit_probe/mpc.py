"""Sampling-based MPC (MPPI / CEM) for gymnasium-robotics AdroitHandPen-v1.

Feasibility probe: the planner uses MuJoCo itself (the env's own MjModel, which
also holds the per-episode target orientation in ``body_quat['target']``) as
its model.  Candidate action sequences are rolled out with
``mujoco.rollout.rollout`` (single thread, C loop over ``mj_step``) from a
``mj_getState(mjSTATE_FULLPHYSICS)`` copy of the env state, and scored with a
vectorised re-implementation of ``AdroitHandPenEnv.step``'s dense reward.

Env facts (gymnasium_robotics/envs/adroit_hand/adroit_pen.py):
  * action a in [-1, 1]^24 is clipped, then ctrl = act_mean + a * act_rng
    (mean / half-width of actuator_ctrlrange); frame_skip = 5, timestep 2 ms.
  * reward = -|obj_pos - eps_ball| + <obj_z, target_z>
             + 10 [dist < .075 and sim > .9] + 50 [dist < .075 and sim > .95]
             - 5 [obj_pos.z < .075]
    obj_z / target_z are the (unit) z-axes of the Object / target bodies
    (object_top - object_bottom over pen_length == 0.13).
  * info["success"] = dist < .075 and sim > .95 (there is no "goal_achieved").
  * reset: target body_quat = euler2quat([U(-1,1), U(-1,1), 0]); qpos = qvel = 0.
  * the reward is computed from data.xpos after mj_step, i.e. the kinematics
    of the state *before* the last of the 5 substeps; we score the same state.
"""
from __future__ import annotations

import time

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _quat2mat(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


class PenMPC:
    """Receding-horizon MPPI (iters=1, or 'mppi') / CEM planner.

    Args:
        env: gymnasium env (wrapped or not) of AdroitHandPen-v1.
        n_samples: rollouts per iteration.
        horizon: planning horizon in env steps.
        noise_std: sampling std in normalised action units.
        temperature: MPPI temperature (relative to the std of sampled returns);
            ignored by CEM.
        iters: optimisation iterations per env step.
        seed: RNG seed.
        method: "mppi" or "cem".
        n_elites: CEM elite count.
        smooth: AR(1) coefficient of the sampled noise along time (0 = white).
    """

    def __init__(self, env, n_samples=128, horizon=20, noise_std=0.3,
                 temperature=0.1, iters=1, seed=0, method="mppi",
                 n_elites=16, smooth=0.0, discount=1.0, w_dist=0.0, w_vel=0.0):
        u = env.unwrapped
        self.model = u.model
        self.frame_skip = u.frame_skip
        self.nu = self.model.nu
        self.act_mean = u.act_mean.copy()
        self.act_rng = u.act_rng.copy()
        self.n_samples, self.horizon = int(n_samples), int(horizon)
        self.noise_std, self.temperature = float(noise_std), float(temperature)
        self.iters, self.method = int(iters), method
        self.n_elites, self.smooth, self.discount = int(n_elites), float(smooth), float(discount)
        # optional planner-only shaping (0 = plan on the exact env reward)
        self.w_dist, self.w_vel = float(w_dist), float(w_vel)
        self.rng = np.random.default_rng(seed)
        self.data = mujoco.MjData(self.model)  # scratch data for rollouts
        self.state0 = np.zeros(mujoco.mj_stateSize(self.model, _SPEC))
        # geometry used by the reward
        obj = u.obj_body_id
        self.obj_pos0 = self.model.body_pos[obj].copy()
        self.obj_R0 = _quat2mat(self.model.body_quat[obj])
        self.eps_ball = u.data.site_xpos[u.eps_ball_site_id].copy()
        self.reset()

    def reset(self):
        self.plan = np.zeros((self.horizon, self.nu))
        self.std = np.full((self.horizon, self.nu), self.noise_std)

    # ------------------------------------------------------------------ reward
    def _target_z(self, env):
        u = env.unwrapped
        R = _quat2mat(self.model.body_quat[u.target_obj_body_id])
        return R[:, 2]  # target body has no joints; parent is world

    def rewards_from_qpos(self, qpos, target_z):
        """Dense env reward for pen qpos [..., 30] (pen joints are qpos[-6:])."""
        t = qpos[..., -6:-3]
        rx, ry = qpos[..., -3], qpos[..., -2]
        # Object frame = R0 * Rx(rx) * Ry(ry) * Rz(rz); its z-axis:
        zl = np.stack([np.sin(ry), -np.sin(rx) * np.cos(ry), np.cos(rx) * np.cos(ry)], -1)
        obj_z = zl @ self.obj_R0.T
        obj_pos = self.obj_pos0 + t @ self.obj_R0.T
        dist = np.linalg.norm(obj_pos - self.eps_ball, axis=-1)
        sim = obj_z @ target_z
        close = dist < 0.075
        r = -dist + sim + 10.0 * (close & (sim > 0.9)) + 50.0 * (close & (sim > 0.95))
        r = r - 5.0 * (obj_pos[..., 2] < 0.075)
        return r, dist, sim

    # ---------------------------------------------------------------- planning
    def _sample(self, mean, std):
        eps = self.rng.standard_normal((self.n_samples, self.horizon, self.nu))
        if self.smooth > 0:
            a = self.smooth
            for k in range(1, self.horizon):
                eps[:, k] = a * eps[:, k - 1] + np.sqrt(1 - a * a) * eps[:, k]
        acts = mean[None] + eps * std[None]
        acts[0] = mean  # keep the nominal plan as a candidate
        return np.clip(acts, -1.0, 1.0)

    def _evaluate(self, acts, target_z, warm):
        ctrl = self.act_mean + acts * self.act_rng                  # (N,H,nu)
        ctrl = np.repeat(ctrl, self.frame_skip, axis=1)             # (N,H*fs,nu)
        st, _ = mj_rollout.rollout(self.model, self.data, self.state0, ctrl,
                                   initial_warmstart=warm)
        # state layout FULLPHYSICS: [time, qpos(nq), qvel(nv), act, ...]
        nq = self.model.nq
        qpos = st[:, self.frame_skip - 2::self.frame_skip, 1:1 + nq]  # (N,H,nq)
        r, dist, _ = self.rewards_from_qpos(qpos, target_z)
        if self.w_dist:
            r = r - self.w_dist * dist
        if self.w_vel:
            qvel = st[:, self.frame_skip - 2::self.frame_skip, 1 + nq:1 + nq + self.model.nv]
            r = r - self.w_vel * np.square(qvel[..., -6:]).sum(-1)
        disc = self.discount ** np.arange(self.horizon)
        return (r * disc).sum(1)

    def act(self, env):
        d = env.unwrapped.data
        mujoco.mj_getState(self.model, d, self.state0, _SPEC)
        warm = d.qacc_warmstart.copy()[None]
        target_z = self._target_z(env)
        mean, std = self.plan, self.std.copy()
        for _ in range(self.iters):
            acts = self._sample(mean, std)
            R = self._evaluate(acts, target_z, warm)
            if self.method == "cem":
                el = np.argsort(R)[-self.n_elites:]
                mean = acts[el].mean(0)
                std = np.maximum(acts[el].std(0), 0.05)
            else:
                adv = (R - R.max()) / (R.std() + 1e-8)
                w = np.exp(adv / self.temperature)
                w /= w.sum()
                mean = np.einsum("n,nhu->hu", w, acts)
        a0 = mean[0].copy()
        # warm start: shift the plan by one step
        self.plan = np.concatenate([mean[1:], mean[-1:]], 0)
        return a0


def run_episode(env, mpc, seed, action_noise=0.0, max_steps=100, verbose=False):
    """Returns (return, success_fraction, success_any, steps, wall_seconds)."""
    obs, _ = env.reset(seed=seed)
    if mpc is not None:
        mpc.reset()
    noise_rng = np.random.default_rng(10_000 + seed)
    ret, succ, steps = 0.0, [], 0
    t0 = time.time()
    for k in range(max_steps):
        a = mpc.act(env) if mpc is not None else env.action_space.sample()
        if action_noise > 0:
            a = a + noise_rng.normal(0.0, action_noise, size=a.shape)
        a = np.clip(a, -1.0, 1.0).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        ret += r
        succ.append(bool(info["success"]))
        steps += 1
        if verbose and k % 10 == 0:
            print(f"  t={k:3d} r={r:7.2f} sim={obs[33:36] @ obs[36:39]:.3f} "
                  f"dist={np.linalg.norm(obs[39:42]):.3f} z={obs[26]:.3f} "
                  f"R={ret:8.1f} {time.time() - t0:6.1f}s", flush=True)
        if term or trunc:
            break
    wall = time.time() - t0
    return ret, float(np.mean(succ)), bool(np.any(succ)), steps, wall


def d4rl_score(ret):
    return 100.0 * (ret - 96.262883) / (3076.8331 - 96.262883)
