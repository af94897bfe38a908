"""The model-predictive demonstrator behind pen-human: sampling MPC with MuJoCo as its model.

Each env step: copy the simulator state (``mj_getState``, full physics), roll N candidate action sequences
of H env steps out from it (``mujoco.rollout``, a C loop over ``mj_step`` on one thread), score each with
the env's own dense reward plus planner-only shaping, and execute the first action of the best one
(predictive sampling, ``method = "ps"``; MPPI's weighted average and CEM are options); the plan is
shifted by one step as the next warm start and stays a candidate. Candidates are the plan plus smooth
noise: N(0, σ²) at knots every ``knot`` steps, AR(1)-correlated from knot to knot, linearly interpolated.

The pen reward, re-implemented from qpos (``rewards_from_qpos``; a test checks it against the env's):

    r = −d + c + 10·[d < .075 ∧ c > .9] + 50·[d < .075 ∧ c > .95] − 5·[p_z < .075]

with d = ‖p − p_goal‖ and c = ⟨z_pen, z_goal⟩. Shaping (planner only, never in the data): the
orientation term weighted ``w_sim`` instead of 1; ``w_dist``·d and ``w_far``·max(0, d − d_far) (stay where
the pen should be); ``w_z``·max(0, z_ref − p_z) every step; at the horizon's end ``w_term``·(d +
max(0, z_ref − p_z)) + ``w_term_vel``·‖ṗ‖² (a tilted pen slides out of the palm well after the planner
tilts it: the terminal terms give the horizon that foresight); ``w_act``·‖a‖² (towards the mid-range
posture, which holds the pen: the zero action keeps it in the hand for 100 steps).

Tuned on seeds 0-4 and measured on 100-114 (benchmarks/adroit_probe on the adroit-wip branch): MPPI's
average stalled where the goal leans past vertical; predictive sampling and the terminal terms took
it to 10 of 15 held-out episodes (no noise; 6 of 10 with σ = 0.1), ≈ 0.5 s per step on one core.
The demonstrations are the planner's executed actions with N(0, σ²) added (``DEMO_NOISE``): imperfect
demonstrations, as a human's are, rather than an optimiser's output.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from qdffdt_bench.plugin import Trajectory

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
DEMO_NOISE = 0.1  # std of the N(0, σ²) noise on the demonstrations' executed actions
DEMO_HORIZON = 100  # D4RL's pen episodes (its human demonstrations run ≈ 200 steps; ours the eval horizon)


@dataclass(frozen=True)
class MPCSettings:
    """The planner's settings; the defaults are the tuned ones (benchmarks/adroit_probe/NOTES.md on the
    adroit-wip branch: 10 of 15 held-out episodes reoriented at ~0.5 s per step on one core)."""

    n_samples: int = 64
    horizon: int = 40
    noise_std: float = 0.25
    smooth: float = 0.5  # AR(1) coefficient of the sampled noise from knot to knot
    knot: int = 5  # noise sampled every `knot` env steps ...
    interp: str = "linear"  # ... and interpolated between knots ("linear") or held ("zoh")
    method: str = "ps"  # "ps": predictive sampling (keep the best sample); "mppi"; "cem"
    temperature: float = 0.3  # MPPI, in units of the sampled returns' std
    iters: int = 1
    n_elites: int = 16  # CEM
    min_std: float = 0.05  # CEM's floor on the elites' std
    wrist_scale: float = 1.0  # noise scale of the two wrist actuators
    w_sim: float = 10.0  # weight of the orientation term ⟨z_pen, z_goal⟩ (1 = the env's)
    w_dist: float = 1.0  # extra weight on the distance from the goal position
    w_far: float = 50.0  # hinge on that distance beyond d_far
    d_far: float = 0.05
    w_z: float = 100.0  # hinge on the pen's height below z_ref, every step
    z_ref: float = 0.18
    w_term: float = 50.0  # at the horizon's end: distance + height shortfall ...
    w_term_vel: float = 20.0  # ... and the pen's squared linear velocity
    w_act: float = 0.1  # ‖a‖²: towards the mid-range posture, which holds the pen


def _knot_matrix(horizon: int, knot: int, interp: str) -> np.ndarray:
    """W (H, n_knots) with per-step noise = W @ knot noise: knots every ``knot`` steps, held ("zoh") or
    linearly interpolated ("linear", knots at steps 0, knot, 2·knot, ...)."""
    if interp == "linear" and knot > 1:
        W = np.zeros((horizon, -(-(horizon - 1) // knot) + 1))
        for t in range(horizon):
            j, f = divmod(t, knot)
            W[t, j] += 1 - f / knot
            if f:
                W[t, j + 1] += f / knot
        return W
    W = np.zeros((horizon, -(-horizon // knot)))
    W[np.arange(horizon), np.arange(horizon) // knot] = 1.0
    return W


def _quat2mat(q) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


class PenMPC:
    """Receding-horizon sampling MPC for ``AdroitHandPen-v1`` (any wrapper around it)."""

    def __init__(self, env, settings: MPCSettings | None = None, seed: int = 0):
        self.s = s = settings or MPCSettings()
        u = env.unwrapped
        self.model, self.frame_skip, self.nu = u.model, u.frame_skip, u.model.nu
        self.act_mean, self.act_rng = u.act_mean.copy(), u.act_rng.copy()
        self.rng = np.random.default_rng(seed)
        self.data = mujoco.MjData(self.model)  # scratch data for the rollouts
        self.state0 = np.zeros(mujoco.mj_stateSize(self.model, _STATE))
        self.std_scale = np.ones(self.nu)
        self.std_scale[:2] = s.wrist_scale
        self.knots = _knot_matrix(s.horizon, s.knot, s.interp)  # (H, knots): knot noise → per-step noise
        obj = u.obj_body_id
        self.obj_pos0, self.obj_R0 = self.model.body_pos[obj].copy(), _quat2mat(self.model.body_quat[obj])
        self.target_id, self.ball_site = u.target_obj_body_id, u.eps_ball_site_id
        self.reset(env)

    def reset(self, env) -> None:
        """A new episode: no plan yet, and ``env``'s goal position (read after its reset)."""
        self.plan = np.zeros((self.s.horizon, self.nu))
        self.std = np.full((self.s.horizon, self.nu), self.s.noise_std) * self.std_scale
        self.goal_pos = env.unwrapped.data.site_xpos[self.ball_site].copy()

    def rewards_from_qpos(self, qpos: np.ndarray, target_z: np.ndarray):
        """The env's dense reward for qpos [..., 30] (the pen's free joints are the last 6): (r, d, c)."""
        t, rx, ry = qpos[..., -6:-3], qpos[..., -3], qpos[..., -2]
        # pen frame = R0 · Rx(rx) · Ry(ry) · Rz(rz); its z axis
        zl = np.stack([np.sin(ry), -np.sin(rx) * np.cos(ry), np.cos(rx) * np.cos(ry)], -1)
        obj_z, obj_pos = zl @ self.obj_R0.T, self.obj_pos0 + t @ self.obj_R0.T
        dist = np.linalg.norm(obj_pos - self.goal_pos, axis=-1)
        sim = obj_z @ target_z
        close = dist < 0.075
        r = -dist + sim + 10.0 * (close & (sim > 0.9)) + 50.0 * (close & (sim > 0.95))
        return r - 5.0 * (obj_pos[..., 2] < 0.075), dist, sim

    def _sample(self, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
        s = self.s
        eps = self.rng.standard_normal((s.n_samples, self.knots.shape[1], self.nu))
        for k in range(1, eps.shape[1]) if s.smooth > 0 else ():
            eps[:, k] = s.smooth * eps[:, k - 1] + np.sqrt(1 - s.smooth**2) * eps[:, k]
        acts = mean[None] + np.einsum("hk,nku->nhu", self.knots, eps) * std[None]
        acts[0] = mean  # the warm-started plan stays a candidate
        return np.clip(acts, -1.0, 1.0)

    def _returns(self, acts: np.ndarray, target_z: np.ndarray, warm: np.ndarray) -> np.ndarray:
        s, fs, nq, nv = self.s, self.frame_skip, self.model.nq, self.model.nv
        ctrl = np.repeat(self.act_mean + acts * self.act_rng, fs, axis=1)  # (N, H·fs, nu)
        st, _ = mj_rollout.rollout(self.model, self.data, self.state0, ctrl, initial_warmstart=warm)
        # the env scores the kinematics of the state before its last substep (xpos after mj_step)
        st = st[:, fs - 2 :: fs]  # full-physics state = [time, qpos, qvel, ...]
        qpos = st[..., 1 : 1 + nq]
        r, dist, sim = self.rewards_from_qpos(qpos, target_z)
        r = r + (s.w_sim - 1.0) * sim - s.w_dist * dist - s.w_far * np.maximum(dist - s.d_far, 0.0)
        r = r - s.w_act * np.square(acts).sum(-1)
        low = np.maximum(s.z_ref - (self.obj_pos0[2] + qpos[..., -6:-3] @ self.obj_R0[2]), 0.0)
        r = r - s.w_z * low
        v2 = np.square(st[:, -1, 1 + nq + nv - 6 : 1 + nq + nv - 3]).sum(-1)  # the pen's linear velocity
        r[:, -1] -= s.w_term * (dist[:, -1] + low[:, -1]) + s.w_term_vel * v2
        return r.sum(1)

    def act(self, env) -> np.ndarray:
        """The next action (normalised, in [-1, 1]^24) from ``env``'s current simulator state."""
        s, d = self.s, env.unwrapped.data
        mujoco.mj_getState(self.model, d, self.state0, _STATE)
        warm = d.qacc_warmstart.copy()[None]
        target_z = _quat2mat(self.model.body_quat[self.target_id])[:, 2]  # the goal body hangs off the world
        mean, std = self.plan, self.std.copy()
        for _ in range(s.iters):
            acts = self._sample(mean, std)
            R = self._returns(acts, target_z, warm)
            if s.method == "ps":
                mean = acts[int(np.argmax(R))]
            elif s.method == "cem":
                elites = acts[np.argsort(R)[-s.n_elites:]]
                mean, std = elites.mean(0), np.maximum(elites.std(0), s.min_std * self.std_scale)
            else:
                w = np.exp((R - R.max()) / ((R.std() + 1e-8) * s.temperature))
                mean = np.einsum("n,nhu->hu", w / w.sum(), acts)
        self.plan = np.concatenate([mean[1:], mean[-1:]], 0)
        return mean[0].copy()


def run_episode(env, planner: PenMPC, seed: int, noise: float, max_steps: int = DEMO_HORIZON
                ) -> tuple[Trajectory, dict]:
    """One episode of ``planner`` on ``env`` (the evaluation env: it ends when the pen drops) with
    N(0, noise²) on the executed actions, which are what the trajectory records. Leaves ``env`` open."""
    from qdffdt_bench.plugin import record_episodes

    rng = np.random.default_rng(10_000 + seed)

    def act(obs, n):
        a = planner.act(env)
        return np.clip(a + rng.normal(0.0, noise, a.shape) if noise > 0 else a, -1.0, 1.0).astype(np.float32)

    infos, t0 = [], time.time()
    (traj,) = record_episodes(env, act, max_steps, seed, episodes=1, obs_dtype=np.float32, act_dtype=np.float32,
                              on_reset=lambda: planner.reset(env), infos=infos, close=False)
    info = infos[0]
    return traj, {"seed": seed, "steps": len(traj), "return": float(traj.rewards.sum()),
                  "success": bool(info.get("success", False)), "dropped": bool(info.get("dropped", False)),
                  "seconds": round(time.time() - t0, 1)}


def demonstrate(path: Path, episodes: int, seed: int, noise: float, refs: tuple[float, float], progress=None,
                settings: MPCSettings | None = None) -> dict:
    """Record ``episodes`` demonstrations (episode i: env seed ``seed + i``) into ``path`` (``save_demos``'
    npz); saved after every episode, so a re-run with the same arguments resumes. ``refs``: the score's
    (ref_min, ref_max). Returns the record."""
    from qdffdt_bench.plugin import normalized_score

    from .env import make_pen
    from .suite import demo_info, load_demos, save_demos

    settings = settings or MPCSettings()
    path = Path(path)
    partial = path.with_name(path.stem + ".partial.npz")
    want = {"settings": asdict(settings), "noise": noise, "seed": seed, "horizon": DEMO_HORIZON}
    trajs, per = [], []
    done = demo_info(partial) if partial.exists() else {}
    if {k: done.get(k) for k in want} == want:
        trajs, per = load_demos(partial), done["per_episode"]
    env = make_pen(DEMO_HORIZON)
    task = progress.add_task("demonstrations", total=episodes, completed=len(trajs), info="") if progress else None
    try:
        for i in range(len(trajs), episodes):
            traj, rec = run_episode(env, PenMPC(env, settings, seed=seed + i), seed + i, noise)
            trajs.append(traj)
            per.append(rec)
            save_demos(partial, trajs, {**want, "per_episode": per})
            if task is not None:
                progress.update(task, completed=len(trajs), info=f"success {sum(p['success'] for p in per)}/{len(per)}")
    finally:
        env.close()
    scores = [normalized_score(p["return"], *refs) for p in per]
    info = {**want, "episodes": episodes, "per_episode": per,
            "success_rate": float(np.mean([p["success"] for p in per])),
            "dropped": int(sum(p["dropped"] for p in per)), "score_mean": float(np.mean(scores)),
            "score_std": float(np.std(scores)), "steps": int(sum(p["steps"] for p in per)),
            "seconds_per_episode": float(np.mean([p["seconds"] for p in per]))}
    save_demos(path, trajs, info)
    partial.unlink(missing_ok=True)
    return info
