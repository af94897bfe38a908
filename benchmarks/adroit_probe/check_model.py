"""Check the planner's rollout+reward reproduces env.step's reward exactly."""
import numpy as np, gymnasium as gym, gymnasium_robotics
from mpc import PenMPC
gym.register_envs(gymnasium_robotics)
env = gym.make("AdroitHandPen-v1", max_episode_steps=100)
env.reset(seed=3)
mpc = PenMPC(env, n_samples=1, horizon=1)
rng = np.random.default_rng(0)
errs = []
import mujoco
for k in range(60):
    a = np.clip(rng.normal(0, 0.5, 24), -1, 1)
    u = env.unwrapped
    mujoco.mj_getState(u.model, u.data, mpc.state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    pred = mpc._evaluate(a[None, None], mpc._target_z(env), u.data.qacc_warmstart.copy()[None])[0]
    obs, r, *_ = env.step(a.astype(np.float32))
    errs.append(abs(pred - r))
print("max |pred - env reward| over 60 steps:", max(errs), "last r", r)
