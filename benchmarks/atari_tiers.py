"""Scores of the Atari behaviour tiers: each RAM player at ε ∈ {0, 0.1, 0.3, 0.5, 1} (1 = uniform
random), sticky actions on (as collected), plus the annealed "replay-like" mix (ε 1 → 0 over
--mix-steps agent steps; mean of its finished episodes). Prints a Markdown table; never a test.

    python benchmarks/atari_tiers.py [--episodes 3] [--mix-steps 50000] [--games pong breakout qbert seaquest]
"""

from __future__ import annotations

import argparse

import numpy as np

from qdffdt_atari.env import make_frames_env, ram
from qdffdt_atari.players import PLAYERS, EpsilonPlayer

RANDOM_GAMER = {"pong": (-20.7, 14.6), "breakout": (1.7, 30.5), "qbert": (163.9, 13455.0),
                "seaquest": (68.4, 42054.7)}
TIERS = (0.0, 0.1, 0.3, 0.5, 1.0)


def play(game: str, epsilon, episodes: int | None, steps: int | None, seed: int) -> list[float]:
    """Finished-episode returns; ``epsilon`` is a number or a (start, end) pair annealed over ``steps``."""
    env = make_frames_env(game, 0.25)
    player = EpsilonPlayer(game, int(env.action_space.n), np.random.default_rng(seed))
    rets, n, ep = [], 0, 0
    while (episodes is None or ep < episodes) and (steps is None or n < steps):
        env.reset(seed=seed + ep)
        player.reset()
        done, total = False, 0.0
        while not done and (steps is None or n < steps):
            eps = epsilon if np.isscalar(epsilon) else epsilon[0] + (epsilon[1] - epsilon[0]) * n / steps
            _, r, term, trunc, _ = env.step(player.act(ram(env), eps))
            total, done, n = total + r, term or trunc, n + 1
        if done:
            rets.append(total)
        ep += 1
    return rets


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--mix-steps", type=int, default=50_000)
    ap.add_argument("--games", nargs="+", default=list(PLAYERS))
    a = ap.parse_args()
    head = " | ".join(f"ε={e:g}" for e in TIERS)
    print(f"| game | player | {head} | mix ε 1→0 ({a.mix_steps} steps) |")
    print("|---" * (len(TIERS) + 3) + "|")
    for game in a.games:
        lo, hi = RANDOM_GAMER[game]
        cells = []
        for i, e in enumerate(TIERS):
            r = play(game, e, a.episodes, None, seed=100 * i)
            cells.append(f"{np.mean(r):.1f} ± {np.std(r):.1f} ({100 * (np.mean(r) - lo) / (hi - lo):.1f})")
        mix = play(game, (1.0, 0.0), None, a.mix_steps, seed=7)
        cells.append(f"{np.mean(mix):.1f} over {len(mix)} episodes ({100 * (np.mean(mix) - lo) / (hi - lo):.1f})")
        print(f"| {game} | {PLAYERS[game].__name__} | " + " | ".join(cells) + " |", flush=True)
    print(f"\nraw game score, mean ± std over {a.episodes} episodes (gamer-normalised in brackets); sticky 0.25")


if __name__ == "__main__":
    main()
