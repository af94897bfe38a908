"""Scripted behaviour players that read the game's RAM (no learning: DQN/PPO take ~a day per game
on a 2-core CPU).

RAM addresses follow the AtariARI annotations (Anand et al. 2019). Each player maps RAM to one of
the game's minimal-set actions; ``EpsilonPlayer`` mixes in uniform-random actions, which is how
the dataset tiers differ. Measured scores: docs/suites/atari.md ("Atari behaviour tiers"), benchmarks/atari_tiers.py.
"""

from __future__ import annotations

import numpy as np


class PongIntercept:
    """Pong (actions NOOP FIRE RIGHT LEFT ...; RIGHT moves the paddle up). Extrapolates the ball
    linearly to the paddle's column, reflecting off the walls, and moves the paddle centre there."""

    PADDLE_X, TOP, BOTTOM, CENTRE = 188, 47, 205, 6

    def reset(self) -> None:
        self.prev = None

    def act(self, ram: np.ndarray) -> int:
        bx, by, py = int(ram[49]), int(ram[54]), int(ram[51])
        target = 125
        if by != 0 and self.prev is not None:
            vx, vy = bx - self.prev[0], by - self.prev[1]
            if vx > 0:  # coming towards us: fold the straight-line intercept into the court
                y = by + vy * (self.PADDLE_X - bx) / vx
                span = self.BOTTOM - self.TOP
                y = (y - self.TOP) % (2 * span)
                target = self.TOP + (y if y <= span else 2 * span - y)
            else:
                target = by
        self.prev = (bx, by) if by != 0 else None
        d = target - self.CENTRE - py
        return 3 if d > 3 else 2 if d < -3 else 0


class BreakoutTracker:
    """Breakout (NOOP FIRE RIGHT LEFT): FIRE to launch, then keep the paddle under the ball."""

    OFFSET = 16

    def reset(self) -> None:
        pass

    def act(self, ram: np.ndarray) -> int:
        bx, by, px = int(ram[99]), int(ram[101]), int(ram[72])
        if by == 0:
            return 1
        d = bx - self.OFFSET - px
        return 2 if d > 3 else 3 if d < -3 else 0


class QbertRoute:
    """Qbert, stated plainly: no RAM policy (the RAM-landing version we tried scored below random).
    A fixed, timed route: zigzag down the pyramid's centre (DOWN, RIGHT = down-left, down-right)
    and back up (UP, LEFT), one jump every 3 agent steps with NOOPs between. Barely above random."""

    ROUTE, EVERY = [5, 3] * 3 + [2, 4] * 3, 3

    def reset(self) -> None:
        self.t = 0

    def act(self, ram: np.ndarray) -> int:
        t, self.t = self.t, self.t + 1
        return self.ROUTE[(t // self.EVERY) % len(self.ROUTE)] if t % self.EVERY == 0 else 0


class SeaquestPatrol:
    """Seaquest (18 actions): fire while sweeping left and right at a fixed depth; surface when the
    oxygen gauge (ram[102], 0-64) runs low. Crude, stated as such: it never rescues divers."""

    LEFT_X, RIGHT_X, DEPTH, LOW_O2 = 30, 120, 60, 16

    def reset(self) -> None:
        self.dir, self.surfacing = 1, False

    def act(self, ram: np.ndarray) -> int:
        x, y, o2 = int(ram[70]), int(ram[97]), int(ram[102])
        if o2 < self.LOW_O2:
            self.surfacing = True
        elif o2 >= 63:
            self.surfacing = False
        if self.surfacing:
            return 2  # UP
        if x >= self.RIGHT_X:
            self.dir = -1
        elif x <= self.LEFT_X:
            self.dir = 1
        if y < self.DEPTH:
            return 8 if self.dir > 0 else 9  # DOWNRIGHT / DOWNLEFT (y grows downwards)
        return 11 if self.dir > 0 else 12  # RIGHTFIRE / LEFTFIRE


PLAYERS = {"pong": PongIntercept, "breakout": BreakoutTracker, "qbert": QbertRoute, "seaquest": SeaquestPatrol}


class EpsilonPlayer:
    """With probability ε a uniform-random action, else the scripted player's."""

    def __init__(self, game: str, n_actions: int, rng: np.random.Generator):
        self.player, self.n, self.rng = PLAYERS[game](), n_actions, rng

    def reset(self) -> None:
        self.player.reset()

    def act(self, ram: np.ndarray, epsilon: float) -> int:
        a = self.player.act(ram)  # always called, so players that track motion see every step
        return int(self.rng.integers(self.n)) if self.rng.random() < epsilon else a
