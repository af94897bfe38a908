"""Jacobian DLS end-effector controller for FrankaKitchen-v1 (probe)."""

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

gym.register_envs(gymnasium_robotics)

TASKS = ["microwave", "kettle", "bottom burner", "light switch"]


def make_env(tasks=TASKS, T=280, **kw):
    return gym.make("FrankaKitchen-v1", tasks_to_complete=tasks, max_episode_steps=T, **kw)


class EEController:
    def __init__(self, env, kp=8.0, ko=4.0, vmax=0.6, wmax=2.0, damping=0.05, knull=1.0, use_rot=True, gravff=True):
        self.gravff = gravff
        u = env.unwrapped
        self.m, self.d, self.r = u.model, u.data, u.robot_env
        self.sid = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self.kp, self.ko, self.vmax, self.wmax, self.lam, self.knull, self.use_rot = (
            kp,
            ko,
            vmax,
            wmax,
            damping,
            knull,
            use_rot,
        )
        self.jacp = np.zeros((3, self.m.nv))
        self.jacr = np.zeros((3, self.m.nv))
        self.q_home = None
        self.R_des = None

    def reset(self):
        self.q_home = self.d.qpos[:7].copy()
        self.R_des = self.d.site_xmat[self.sid].reshape(3, 3).copy()

    def site(self, name):
        return self.d.site_xpos[mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, name)].copy()

    @property
    def ee(self):
        return self.d.site_xpos[self.sid].copy()

    @property
    def R(self):
        return self.d.site_xmat[self.sid].reshape(3, 3).copy()

    def joint_vel(self, target, R_des=None, w_extra=None):
        R_des = self.R_des if R_des is None else R_des
        mujoco.mj_jacSite(self.m, self.d, self.jacp, self.jacr, self.sid)
        Jp, Jr = self.jacp[:, :7], self.jacr[:, :7]
        v = self.kp * (target - self.ee)
        n = np.linalg.norm(v)
        if n > self.vmax:
            v *= self.vmax / n
        if self.use_rot:
            R = self.R
            erot = 0.5 * sum(np.cross(R[:, i], R_des[:, i]) for i in range(3))
            w = self.ko * erot
            if w_extra is not None:
                w = w + w_extra
            nw = np.linalg.norm(w)
            if nw > self.wmax:
                w *= self.wmax / nw
            J = np.vstack([Jp, Jr])
            x = np.concatenate([v, w])
        else:
            J, x = Jp, v
        q = self.d.qpos[:7]
        # effective limits: model joint range AND the env's ctrl clip (franka_config pos_bound; q5 is [0, 3.8]!)
        lo = np.maximum(self.m.jnt_range[:7, 0], self.r.robot_pos_bound[:7, 0])
        hi = np.minimum(self.m.jnt_range[:7, 1], self.r.robot_pos_bound[:7, 1])
        active = np.ones(7, bool)
        for _it in range(3):
            Ja = J * active
            JJt = Ja @ Ja.T + self.lam**2 * np.eye(J.shape[0])
            Jpinv = Ja.T @ np.linalg.inv(JJt)
            dq = Jpinv @ x
            dq += (np.eye(7) - Jpinv @ Ja) @ (self.knull * (self.q_home - q)) * active
            # block joints that are at a limit and would be pushed further
            bad = active & (((q < lo + 0.03) & (dq < 0)) | ((q > hi - 0.03) & (dq > 0)))
            if not bad.any():
                break
            active &= ~bad
        dq = dq * active
        return dq

    def action(self, target, grip=1.0, R_des=None, w_extra=None):
        dq = self.joint_vel(target, R_des, w_extra)
        a = np.zeros(9)
        # gravity/bias feed-forward: the position servo (kp*(ctrl-q)) needs an offset tau/kp,
        # realised over one control period dt as an extra velocity offset/dt
        if self.gravff:
            kp_act = self.m.actuator_gainprm[:7, 0]
            dq = dq + self.d.qfrc_bias[:7] / kp_act / self.r.dt
        a[:7] = (dq - self.r.act_mid[:7]) / self.r.act_rng[:7]
        a[7:] = grip
        return np.clip(a, -1, 1)
