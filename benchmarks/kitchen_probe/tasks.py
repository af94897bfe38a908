"""Scripted waypoint demonstrators for FrankaKitchen subtasks (probe)."""

import os

import mujoco
import numpy as np
from kctl import TASKS, EEController, make_env


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def jpos(c, name):
    return c.d.qpos[c.m.jnt_qposadr[mujoco.mj_name2id(c.m, mujoco.mjtObj.mjOBJ_JOINT, name)]]


class Phase:
    def __init__(self, name, target, grip=1.0, R=None, done=None, tol=0.01, max_steps=60):
        self.name, self.target, self.grip, self.R, self.done, self.tol, self.max_steps = (
            name,
            target,
            grip,
            R,
            done,
            tol,
            max_steps,
        )


def yaw_align(c, R0, direction):
    """rotate R0 about world z so that its z (approach) axis points along horizontal `direction`"""
    z = R0[:, 2]
    a0 = np.arctan2(z[1], z[0])
    a1 = np.arctan2(direction[1], direction[0])
    return Rz(a1 - a0) @ R0


LEAD = float(os.environ.get("LEAD", 0.15))
ROTF = float(os.environ.get("ROTF", 0.0))


def microwave_plan(c):
    h0 = c.site("microhandle_site")
    hid = mujoco.mj_name2id(c.m, mujoco.mjtObj.mjOBJ_JOINT, "microwave")
    hinge = c.d.xanchor[hid].copy()
    yaw0 = 0.3  # microwave body yaw in the model
    normal_in = Rz(yaw0) @ np.array([0, 1.0, 0])  # into the door
    Rg = yaw_align(c, c.R_des, normal_in)
    st = {"th": 0.0}

    def handle_at(th, back=0.0):
        p = hinge + Rz(th) @ (h0 - hinge)
        return p - back * (Rz(th) @ normal_in)

    def pull_target():
        # reference leads the measured door angle by LEAD rad, never goes backwards
        st["th"] = max(min(st["th"], jpos(c, "microwave") - LEAD), -1.0)
        return handle_at(st["th"])

    return [
        Phase("pre", lambda: handle_at(0, 0.12), 1.0, Rg, tol=0.02),
        Phase("reach", lambda: handle_at(0, -0.005), 1.0, Rg, tol=0.01, max_steps=30),
        Phase("grasp", lambda: handle_at(0, -0.005), -1.0, Rg, done=lambda: c._k >= 5, max_steps=8),
        Phase(
            "pull",
            pull_target,
            -1.0,
            lambda: Rz(ROTF * st["th"]) @ Rg,
            done=lambda: jpos(c, "microwave") < -0.8,
            max_steps=60,
        ),
        Phase("release", lambda: c.ee, 1.0, None, done=lambda: c._k >= 4, max_steps=5),
        Phase("retreat", lambda: handle_at(st["th"], 0.12), 1.0, None, tol=0.03, max_steps=8),
    ]


def light_plan(c):
    s0 = c.site("light_site")
    return [
        Phase("pre", lambda: s0 + [0.07, -0.0, 0.0], -1.0, None, tol=0.015),
        Phase(
            "push",
            lambda: s0 + [-0.12, -0.0, 0.0],
            -1.0,
            None,
            done=lambda: jpos(c, "light_switch") < -0.6,
            max_steps=40,
        ),
        Phase("retreat", lambda: s0 + [-0.05, -0.12, 0.0], -1.0, None, tol=0.03, max_steps=20),
    ]


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


KLEAD = float(os.environ.get("KLEAD", 0.3))
KDEPTH = float(os.environ.get("KDEPTH", -0.01))


def burner_plan(c, knob="knob2_site", joint="knob_Joint_2"):
    k0 = c.site(knob)
    Rg = c.R_des.copy()  # reset orientation already points +y with fingers along x
    st = {"th": 0.0}

    def turn_R():
        # knob angle q<0 about world -y == +|q| about world +y; lead the measured angle
        st["th"] = min(max(st["th"], -jpos(c, joint) + KLEAD), 1.0)
        return Ry(st["th"]) @ Rg

    return [
        Phase("pre", lambda: k0 + [0, -0.10, 0], 1.0, Rg, tol=0.015),
        Phase("reach", lambda: k0 + [0, KDEPTH, 0], 1.0, Rg, tol=0.008, max_steps=15),
        Phase("grasp", lambda: k0 + [0, KDEPTH, 0], -1.0, Rg, done=lambda: c._k >= 5, max_steps=8),
        Phase("turn", lambda: k0 + [0, KDEPTH, 0], -1.0, turn_R, done=lambda: jpos(c, joint) < -0.85, max_steps=40),
        Phase(
            "release", lambda: k0 + [0, KDEPTH, 0], 1.0, lambda: Ry(st["th"]) @ Rg, done=lambda: c._k >= 4, max_steps=5
        ),
        Phase("retreat", lambda: k0 + [0, -0.12, 0], 1.0, lambda: Ry(st["th"]) @ Rg, tol=0.03, max_steps=20),
    ]


KGOAL = np.array([-0.23, 0.75, 1.62])


def kettle_plan(c):
    h0 = c.site("kettle_site")
    kid = mujoco.mj_name2id(c.m, mujoco.mjtObj.mjOBJ_BODY, "kettle")
    off = h0 - c.d.xpos[kid]  # handle site relative to kettle body origin
    Rg = Ry(-np.pi / 2) @ c.R_des  # fingers vertical (close across the horizontal handle bar)
    hg = KGOAL + off  # handle position when kettle sits at goal
    lift = 0.10
    return [
        Phase("pre", lambda: h0 + [0, -0.12, 0.0], 1.0, Rg, tol=0.015),
        Phase("reach", lambda: h0 + [0, 0.0, 0], 1.0, Rg, tol=0.008, max_steps=30),
        Phase("grasp", lambda: h0, -1.0, Rg, done=lambda: c._k >= 6, max_steps=8),
        Phase("lift", lambda: h0 + [0, 0, lift], -1.0, Rg, tol=0.02, max_steps=30),
        Phase("carry", lambda: hg + [0, 0, lift], -1.0, Rg, tol=0.02, max_steps=60),
        Phase("lower", lambda: hg + [0, 0, 0.01], -1.0, Rg, tol=0.015, max_steps=30),
        Phase("release", lambda: hg + [0, 0, 0.01], 1.0, Rg, done=lambda: c._k >= 5, max_steps=6),
        Phase("retreat", lambda: hg + [0, -0.15, 0.03], 1.0, Rg, tol=0.03, max_steps=25),
    ]


def top_burner_plan(c):
    # top burner = qpos[15:17] = knob_Joint_4 (knob4_site, 0.114 m above knob 2); same turn as the bottom burner
    return burner_plan(c, knob="knob4_site", joint="knob_Joint_4")


PRETOL = float(os.environ.get("PRETOL", 0.03))
SLEAD = float(os.environ.get("SLEAD", 0.08))
SDEPTH = float(os.environ.get("SDEPTH", 0.0))


def slide_plan(c):
    # slide cabinet = qpos[19] = slide_cabinet (+x slide, goal 0.37); vertical bar handle at slide_site
    h0 = c.site("slide_site")
    Rg = c.R_des.copy()  # approach +y, fingers along x: they close across the vertical bar
    st = {"x": 0.0}

    def slide_target():
        st["x"] = min(max(st["x"], jpos(c, "slide_cabinet") + SLEAD), 0.42)
        return h0 + [st["x"], SDEPTH, 0]

    return [
        Phase("pre", lambda: h0 + [0, -0.10, 0], 1.0, Rg, tol=PRETOL),
        Phase("reach", lambda: h0 + [0, SDEPTH, 0], 1.0, Rg, tol=0.008, max_steps=20),
        Phase("grasp", lambda: h0 + [0, SDEPTH, 0], -1.0, Rg, done=lambda: c._k >= 5, max_steps=8),
        Phase("slide", slide_target, -1.0, Rg, done=lambda: jpos(c, "slide_cabinet") > 0.36, max_steps=40),
        Phase("release", lambda: c.ee, 1.0, Rg, done=lambda: c._k >= 4, max_steps=5),
        Phase("retreat", lambda: h0 + [st["x"], -0.12, 0], 1.0, Rg, tol=0.03, max_steps=20),
    ]


HLEAD = float(os.environ.get("HLEAD", 0.8))
HROTF = float(os.environ.get("HROTF", 0.0))
HDEPTH = float(os.environ.get("HDEPTH", 0.03))
HPULL = float(os.environ.get("HPULL", 1.3))


def hinge_plan(c):
    # hinge cabinet = qpos[20:22]; the task is the right door, right_hinge_cabinet -> 1.45 (range 0..1.57)
    h0 = c.site("hinge_site2")
    jid = mujoco.mj_name2id(c.m, mujoco.mjtObj.mjOBJ_JOINT, "right_hinge_cabinet")
    hinge = c.d.xanchor[jid].copy()
    normal_in = np.array([0, 1.0, 0])
    Rg = yaw_align(c, c.R_des, normal_in)
    st = {"th": 0.0}

    def handle_at(th, back=0.0):
        p = hinge + Rz(th) @ (h0 - hinge)
        return p - back * (Rz(th) @ normal_in)

    def pull_target():
        st["th"] = min(max(st["th"], jpos(c, "right_hinge_cabinet") + HLEAD), 1.5)
        return handle_at(st["th"], -HDEPTH)

    return [
        Phase("pre", lambda: handle_at(0, 0.10), 1.0, Rg, tol=PRETOL),
        Phase("reach", lambda: handle_at(0, -HDEPTH), 1.0, Rg, tol=0.012, max_steps=12),
        Phase("grasp", lambda: handle_at(0, -HDEPTH), -1.0, Rg, done=lambda: c._k >= 5, max_steps=8),
        Phase(
            "swing",
            pull_target,
            -1.0,
            lambda: Rz(HROTF * st["th"]) @ Rg,
            done=lambda: jpos(c, "right_hinge_cabinet") > HPULL,
            max_steps=60,
        ),
        Phase("release", lambda: c.ee, 1.0, None, done=lambda: c._k >= 4, max_steps=5),
        Phase("retreat", lambda: handle_at(st["th"], 0.12), 1.0, None, tol=0.03, max_steps=10),
    ]


PLANS = {
    "kettle": kettle_plan,
    "bottom burner": burner_plan,
    "microwave": microwave_plan,
    "light switch": light_plan,
    "top burner": top_burner_plan,
    "slide cabinet": slide_plan,
    "hinge cabinet": hinge_plan,
}


def run_episode(env, task, seed, noise=0.0, ctrl_kw=None, verbose=False, T=280):
    if ctrl_kw is None:
        ctrl_kw = {}
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(1000 + seed)
    c = EEController(env, **ctrl_kw)
    c.reset()
    phases = PLANS[task](c)
    t = 0
    success_step = None
    pi = 0
    c._k = 0
    while t < T:
        if pi < len(phases):
            ph = phases[pi]
            tgt = ph.target()
            R = ph.R() if callable(ph.R) else ph.R
            a = c.action(tgt, ph.grip, R)
        else:
            a = c.action(c.ee, 1.0)  # hold
        if noise > 0:
            a = np.clip(a + rng.normal(0, noise, 9), -1, 1)
        obs, r, term, trunc, info = env.step(a)
        t += 1
        c._k += 1
        logged = ("pull", "turn", "lift", "carry", "lower", "slide", "swing")
        if verbose and pi < len(phases) and ph.name in logged and c._k % 5 == 0:
            print(
                f"    k={c._k} tgt-ee={np.linalg.norm(tgt - c.ee):.3f} knob={jpos(c, 'knob_Joint_2'):.3f} slide={jpos(c, 'slide_cabinet'):.3f} hinge={jpos(c, 'right_hinge_cabinet'):.3f} ee={c.ee.round(3)} kettle={c.d.qpos[23:30].round(2)} fingers={c.d.qpos[7:9].round(3)} q={c.d.qpos[:7].round(2)}"  # noqa: E501
            )
        if task in info["episode_task_completions"] and success_step is None:
            success_step = t
        if pi < len(phases):
            reached = ph.done() if ph.done else np.linalg.norm(tgt - c.ee) < ph.tol
            if reached or c._k >= ph.max_steps:
                if verbose:
                    print(
                        f"  phase {ph.name} end at t={t} k={c._k} reached={reached} err={np.linalg.norm(tgt - c.ee):.3f} obj={obs['achieved_goal'][task].round(3)}"  # noqa: E501
                    )
                pi += 1
                c._k = 0
        if success_step is not None and pi >= len(phases):
            break
        if term or trunc:
            break
    return success_step, t, obs["achieved_goal"][task]


if __name__ == "__main__":
    import sys

    task = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    noise = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
    # the four chained tasks (no early termination), plus the task under test if it is not one of them
    env = make_env(tasks=TASKS if task in TASKS else TASKS + [task])
    res = []
    for s in range(n):
        ss, t, ag = run_episode(env, task, s, noise, verbose=(n == 1))
        res.append(ss)
        print(f"seed {s}: success_step={ss} steps_run={t} final={np.round(ag, 3)}")
    ok = [r for r in res if r is not None]
    print(f"TASK {task} noise {noise}: {len(ok)}/{n} success, mean steps-to-success {np.mean(ok) if ok else None}")
