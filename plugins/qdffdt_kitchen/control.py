"""The scripted Kitchen demonstrator: an end-effector controller and one waypoint plan per subtask.

No human demonstrations can be downloaded here, so D4RL's teleoperated kitchen data are replaced by
scripted ones. A demonstrator may read the simulator's state (``env.unwrapped.data``); the learner
only ever sees the 59-d observation.

- :class:`Arm` turns a desired end-effector position (and orientation) into FrankaKitchen's 9-d
  joint-velocity action: a twist v = k_p (x* − x) (k_p = 10/s, ≤ 1 m/s), ω = k_o · e_R (≤ 2 rad/s), solved for
  the 7 arm joints by damped least squares, q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ [v; ω] with J the 6×7 Jacobian
  of the ``end_effector`` site (``mujoco.mj_jacSite``) and λ = 0.05, plus a null-space pull to the
  reset posture; joints at a limit that the solve would push further are dropped from it. The
  env's arm actuators are position servos (ctrl = q + q̇·dt), which sag under gravity, so the
  bias force is fed forward: q̇ += τ_bias / (k_p,actuator · dt). The limits are the intersection of
  the model's joint ranges and ``franka_config.xml``'s, which the env clips to.
- A *plan* is a list of :class:`Phase` (approach, grasp or contact, pull / push / turn, retreat), each
  with a target that may move with the object (a door's handle follows its hinge angle), a gripper
  command and a done test (reached within ``tol``, a joint past a value, or a step budget).
- :class:`Demonstrator` runs a sequence of subtasks in one episode, with N(0, σ²) action noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

# The seven subtasks, in the order our sequences visit them (a canonical order keeps later subtasks'
# approach paths clear of earlier ones: the kettle is moved before the burners are turned, the
# cabinets come last). D4RL's demonstrations mostly follow it too.
SUBTASKS = ["microwave", "kettle", "bottom burner", "top burner", "light switch", "slide cabinet", "hinge cabinet"]


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class Arm:
    """Damped-least-squares end-effector control of FrankaKitchen's arm (module docstring)."""

    def __init__(self, env, kp: float = 10.0, ko: float = 4.0, vmax: float = 1.0, wmax: float = 2.0,
                 damping: float = 0.05, knull: float = 1.0):
        u = env.unwrapped
        self.m, self.d, self.robot = u.model, u.data, u.robot_env
        self.site_id = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self.kp, self.ko, self.vmax, self.wmax, self.lam, self.knull = kp, ko, vmax, wmax, damping, knull
        self.jacp = np.zeros((3, self.m.nv))
        self.jacr = np.zeros((3, self.m.nv))
        # the env clips controls to franka_config's bounds, tighter than the model's for some joints
        self.lo = np.maximum(self.m.jnt_range[:7, 0], self.robot.robot_pos_bound[:7, 0])
        self.hi = np.minimum(self.m.jnt_range[:7, 1], self.robot.robot_pos_bound[:7, 1])
        self.q_home = self.d.qpos[:7].copy()
        self.R_home = self.R
        self.k = 0  # steps spent in the current phase

    def reset(self) -> None:
        """Call after ``env.reset``: the reset posture is the null-space target and the default orientation."""
        self.q_home = self.d.qpos[:7].copy()
        self.R_home = self.R
        self.k = 0

    def site(self, name: str) -> np.ndarray:
        return self.d.site_xpos[mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, name)].copy()

    def joint(self, name: str) -> float:
        return float(self.d.qpos[self.m.jnt_qposadr[mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, name)]])

    @property
    def ee(self) -> np.ndarray:
        return self.d.site_xpos[self.site_id].copy()

    @property
    def R(self) -> np.ndarray:
        return self.d.site_xmat[self.site_id].reshape(3, 3).copy()

    def joint_velocity(self, target: np.ndarray, R_des: np.ndarray | None, vmax: float | None = None) -> np.ndarray:
        """q̇ (7) towards ``target`` / ``R_des`` by damped least squares with the null-space pull."""
        mujoco.mj_jacSite(self.m, self.d, self.jacp, self.jacr, self.site_id)
        v = self.kp * (target - self.ee)
        vmax = self.vmax if vmax is None else vmax
        if (n := np.linalg.norm(v)) > vmax:
            v *= vmax / n
        R, R_des = self.R, (self.R_home if R_des is None else R_des)
        w = self.ko * 0.5 * sum(np.cross(R[:, i], R_des[:, i]) for i in range(3))  # orientation error e_R
        if (n := np.linalg.norm(w)) > self.wmax:
            w *= self.wmax / n
        J, x = np.vstack([self.jacp[:, :7], self.jacr[:, :7]]), np.concatenate([v, w])
        q = self.d.qpos[:7]
        active = np.ones(7, bool)
        for _ in range(3):
            Ja = J * active
            pinv = Ja.T @ np.linalg.inv(Ja @ Ja.T + self.lam ** 2 * np.eye(6))
            dq = pinv @ x + (np.eye(7) - pinv @ Ja) @ (self.knull * (self.q_home - q)) * active
            at_limit = active & (((q < self.lo + 0.03) & (dq < 0)) | ((q > self.hi - 0.03) & (dq > 0)))
            if not at_limit.any():
                break
            active &= ~at_limit
        return dq * active

    def action(self, target: np.ndarray, grip: float = 1.0, R_des: np.ndarray | None = None,
               vmax: float | None = None) -> np.ndarray:
        """FrankaKitchen's action: arm joint velocities with gravity feed-forward, normalised to [−1, 1];
        ``grip`` 1 = open, −1 = closed; ``vmax`` overrides the speed limit."""
        dq = self.joint_velocity(target, R_des, vmax)
        dq = dq + self.d.qfrc_bias[:7] / self.m.actuator_gainprm[:7, 0] / self.robot.dt
        a = np.empty(9)
        a[:7] = (dq - self.robot.act_mid[:7]) / self.robot.act_rng[:7]
        a[7:] = grip
        return np.clip(a, -1.0, 1.0)


@dataclass
class Phase:
    """One segment of a plan: track ``target()`` with gripper ``grip`` (and orientation ``R``) until ``done()``
    (default: within ``tol`` of the target) or ``max_steps``; ``vmax``: a slower speed limit than the arm's."""

    name: str
    target: Callable[[], np.ndarray]
    grip: float = 1.0
    R: np.ndarray | Callable[[], np.ndarray] | None = None
    done: Callable[[], bool] | None = None
    tol: float = 0.01
    max_steps: int = 60
    vmax: float | None = None

    def orientation(self) -> np.ndarray | None:
        return self.R() if callable(self.R) else self.R


def yaw_align(R0: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """R0 turned about world z so that its approach (z) axis points along the horizontal ``direction``."""
    z = R0[:, 2]
    return rot_z(np.arctan2(direction[1], direction[0]) - np.arctan2(z[1], z[0])) @ R0


def microwave_plan(arm: Arm) -> list[Phase]:
    """Grasp the handle, pull the door round its hinge (the target leads the door's angle by 0.15 rad and
    never goes back), let go. The gripper's orientation is held: it keeps joint 6 off its limit."""
    h0 = arm.site("microhandle_site")
    hinge = arm.d.xanchor[mujoco.mj_name2id(arm.m, mujoco.mjtObj.mjOBJ_JOINT, "microwave")].copy()
    normal_in = rot_z(0.3) @ np.array([0.0, 1.0, 0.0])  # into the door (the microwave's body yaw is 0.3)
    Rg = yaw_align(arm.R_home, normal_in)
    st = {"th": 0.0}

    def handle_at(th: float, back: float = 0.0) -> np.ndarray:
        return hinge + rot_z(th) @ (h0 - hinge) - back * (rot_z(th) @ normal_in)

    def pull() -> np.ndarray:
        st["th"] = max(min(st["th"], arm.joint("microwave") - 0.15), -1.0)
        return handle_at(st["th"])

    return [
        Phase("approach", lambda: handle_at(0, 0.12), 1.0, Rg, tol=0.02),
        Phase("reach", lambda: handle_at(0, -0.005), 1.0, Rg, max_steps=30),
        Phase("grasp", lambda: handle_at(0, -0.005), -1.0, Rg, done=lambda: arm.k >= 5, max_steps=8),
        Phase("pull", pull, -1.0, Rg, done=lambda: arm.joint("microwave") < -0.8),
        Phase("release", lambda: arm.ee, 1.0, done=lambda: arm.k >= 4, max_steps=5),
        Phase("retreat", lambda: handle_at(st["th"], 0.12), 1.0, tol=0.03, max_steps=8),
    ]


def light_plan(arm: Arm) -> list[Phase]:
    """Push the switch's lever sideways with the closed fingers, coming in from the front of it (a straight
    line from the reset posture runs into the lever)."""
    s0 = arm.site("light_site")
    return [
        Phase("approach", lambda: s0 + [0.07, -0.12, 0.0], -1.0, tol=0.03),
        Phase("reach", lambda: s0 + [0.07, 0.0, 0.0], -1.0, tol=0.015, max_steps=30),
        Phase("push", lambda: s0 + [-0.12, 0.0, 0.0], -1.0, done=lambda: arm.joint("light_switch") < -0.6,
              max_steps=40),
        Phase("retreat", lambda: s0 + [-0.05, -0.12, 0.0], -1.0, tol=0.03, max_steps=20),
    ]


def knob_plan(arm: Arm, site: str, joint: str) -> list[Phase]:
    """Grip a burner knob and turn it: the knob turns about world −y, so the gripper rolls about +y, its
    commanded angle leading the knob's by 0.3 rad."""
    k0 = arm.site(site)
    Rg = arm.R_home  # the reset orientation already faces +y with the fingers along x
    st = {"th": 0.0}
    depth = -0.01

    def turn() -> np.ndarray:
        st["th"] = min(max(st["th"], -arm.joint(joint) + 0.3), 1.0)
        return rot_y(st["th"]) @ Rg

    return [
        Phase("approach", lambda: k0 + [0, -0.10, 0], 1.0, Rg, tol=0.015),
        Phase("reach", lambda: k0 + [0, depth, 0], 1.0, Rg, tol=0.008, max_steps=15),
        Phase("grasp", lambda: k0 + [0, depth, 0], -1.0, Rg, done=lambda: arm.k >= 5, max_steps=8),
        Phase("turn", lambda: k0 + [0, depth, 0], -1.0, turn, done=lambda: arm.joint(joint) < -0.85, max_steps=40),
        Phase("release", lambda: k0 + [0, depth, 0], 1.0, lambda: rot_y(st["th"]) @ Rg, done=lambda: arm.k >= 4,
              max_steps=5),
        Phase("retreat", lambda: k0 + [0, -0.12, 0], 1.0, lambda: rot_y(st["th"]) @ Rg, tol=0.03, max_steps=10),
    ]


KETTLE_GOAL = np.array([-0.23, 0.75, 1.62])  # OBS_ELEMENT_GOALS["kettle"][:3]


def kettle_plan(arm: Arm) -> list[Phase]:
    """Grasp the handle with the fingers vertical, lift 10 cm, carry to the goal burner, lower, let go."""
    h0 = arm.site("kettle_site")
    off = h0 - arm.d.xpos[mujoco.mj_name2id(arm.m, mujoco.mjtObj.mjOBJ_BODY, "kettle")]
    Rg = rot_y(-np.pi / 2) @ arm.R_home
    hg, lift = KETTLE_GOAL + off, 0.10
    return [
        Phase("approach", lambda: h0 + [0, -0.12, 0.0], 1.0, Rg, tol=0.015),  # 0.03: 2 of 4 grasps missed
        Phase("reach", lambda: h0, 1.0, Rg, tol=0.008, max_steps=20),
        Phase("grasp", lambda: h0, -1.0, Rg, done=lambda: arm.k >= 6, max_steps=8),
        Phase("lift", lambda: h0 + [0, 0, lift], -1.0, Rg, tol=0.02, max_steps=30),
        Phase("carry", lambda: hg + [0, 0, lift], -1.0, Rg, tol=0.02),
        Phase("lower", lambda: hg + [0, 0, 0.01], -1.0, Rg, tol=0.015, max_steps=30),
        Phase("release", lambda: hg + [0, 0, 0.01], 1.0, Rg, done=lambda: arm.k >= 5, max_steps=6),
        Phase("retreat", lambda: hg + [0, -0.15, 0.03], 1.0, Rg, tol=0.03, max_steps=25),
    ]


def slide_plan(arm: Arm) -> list[Phase]:
    """Grasp the sliding door's vertical bar (reset orientation: the fingers close across it) and slide it
    along +x, the target 8 cm ahead of the door, never going back."""
    h0 = arm.site("slide_site")
    Rg = arm.R_home
    st = {"x": 0.0}

    def slide() -> np.ndarray:
        st["x"] = min(max(st["x"], arm.joint("slide_cabinet") + 0.08), 0.42)
        return h0 + [st["x"], 0.0, 0.0]

    return [
        Phase("approach", lambda: h0 + [0, -0.10, 0], 1.0, Rg, tol=0.03),
        Phase("reach", lambda: h0, 1.0, Rg, tol=0.008, max_steps=20),
        Phase("grasp", lambda: h0, -1.0, Rg, done=lambda: arm.k >= 5, max_steps=8),
        Phase("slide", slide, -1.0, Rg, done=lambda: arm.joint("slide_cabinet") > 0.36, max_steps=40),
        Phase("release", lambda: arm.ee, 1.0, Rg, done=lambda: arm.k >= 4, max_steps=5),
        Phase("retreat", lambda: h0 + [st["x"], -0.12, 0], 1.0, Rg, tol=0.03, max_steps=20),
    ]


def hinge_plan(arm: Arm) -> list[Phase]:
    """The right door of the hinged cabinet (the task's joint; the left door stays shut): grasp its bar 3 cm
    deep (the palm against it: a shallower grasp lets the bar slip out at ≈ 0.45 rad in a few per cent of
    episodes), swing it round the hinge with the target leading the door by 0.8 rad and the gripper's
    orientation held (turning it with the door lost the grip), let go past 1.3 rad."""
    h0 = arm.site("hinge_site2")
    hinge = arm.d.xanchor[mujoco.mj_name2id(arm.m, mujoco.mjtObj.mjOBJ_JOINT, "right_hinge_cabinet")].copy()
    normal_in = np.array([0.0, 1.0, 0.0])
    Rg = yaw_align(arm.R_home, normal_in)
    st = {"th": 0.0}
    depth = 0.03

    def handle_at(th: float, back: float = 0.0) -> np.ndarray:
        return hinge + rot_z(th) @ (h0 - hinge) - back * (rot_z(th) @ normal_in)

    def swing() -> np.ndarray:
        st["th"] = min(max(st["th"], arm.joint("right_hinge_cabinet") + 0.8), 1.5)
        return handle_at(st["th"], -depth)

    return [
        Phase("approach", lambda: handle_at(0, 0.10), 1.0, Rg, tol=0.03),
        # the palm meets the bar ≈ 1.5 cm short of the target: a looser tolerance than the other reaches; met
        # at the arm's full 1 m/s, the bar later slips out of the fingers (3 of 10 swings succeeded)
        Phase("reach", lambda: handle_at(0, -depth), 1.0, Rg, tol=0.012, max_steps=12, vmax=0.6),
        Phase("grasp", lambda: handle_at(0, -depth), -1.0, Rg, done=lambda: arm.k >= 5, max_steps=8, vmax=0.6),
        Phase("swing", swing, -1.0, Rg, done=lambda: arm.joint("right_hinge_cabinet") > 1.3, vmax=0.6),
        Phase("release", lambda: arm.ee, 1.0, done=lambda: arm.k >= 4, max_steps=5),
        Phase("retreat", lambda: handle_at(st["th"], 0.12), 1.0, tol=0.03, max_steps=10),
    ]


PLANS: dict[str, Callable[[Arm], list[Phase]]] = {
    "microwave": microwave_plan,
    "kettle": kettle_plan,
    "bottom burner": lambda arm: knob_plan(arm, "knob2_site", "knob_Joint_2"),
    "top burner": lambda arm: knob_plan(arm, "knob4_site", "knob_Joint_4"),  # 11 cm above the bottom one
    "light switch": light_plan,
    "slide cabinet": slide_plan,
    "hinge cabinet": hinge_plan,
}


class Demonstrator:
    """Runs ``sequence`` (subtask names) one plan after another in one episode; N(0, ``noise``²) on every
    action. A plan is made when its subtask starts (targets are read from the state then), and the arm's
    orientation target returns to the reset one between subtasks."""

    def __init__(self, env, sequence: list[str], noise: float, rng: np.random.Generator):
        unknown = [s for s in sequence if s not in PLANS]
        if unknown:
            raise ValueError(f"no scripted plan for subtask(s) {unknown}; have {sorted(PLANS)}")
        self.arm, self.sequence, self.noise, self.rng = Arm(env), list(sequence), noise, rng
        self.arm.reset()
        self.R0 = self.arm.R_home
        self.index, self.phases, self.p = -1, [], 0
        self._next_subtask()

    @property
    def finished(self) -> bool:
        return self.index >= len(self.sequence)

    @property
    def subtask(self) -> str | None:
        return None if self.finished else self.sequence[self.index]

    def _next_subtask(self) -> None:
        self.index += 1
        self.p, self.arm.k, self.arm.R_home = 0, 0, self.R0.copy()
        self.phases = PLANS[self.sequence[self.index]](self.arm) if not self.finished else []

    def act(self) -> np.ndarray:
        """The next action (call once per env step, then :meth:`advance` after stepping)."""
        if self.finished:
            a = self.arm.action(self.arm.ee, 1.0)  # hold still
        else:
            ph = self.phases[self.p]
            self._target = ph.target()
            a = self.arm.action(self._target, ph.grip, ph.orientation(), ph.vmax)
        if self.noise > 0:
            a = np.clip(a + self.rng.normal(0.0, self.noise, a.shape), -1.0, 1.0)
        return a

    def advance(self) -> None:
        """After an env step: count it and move to the next phase (or subtask) when this one is done."""
        if self.finished:
            return
        self.arm.k += 1
        ph = self.phases[self.p]
        reached = ph.done() if ph.done else np.linalg.norm(self._target - self.arm.ee) < ph.tol
        if reached or self.arm.k >= ph.max_steps:
            self.p, self.arm.k = self.p + 1, 0
            if self.p >= len(self.phases):
                self._next_subtask()
