"""A large noisy maze whose rewards are paid on entering the goal or the trap: ``Maze(...).model()``.

The reward depends on the end state, R(s, a, s'): :meth:`Maze.model` holds its expectation R(s, a)
and :meth:`Maze.pomdp_text` writes the problem as ``.pomdp`` text with ``R: a : s : s' : *`` entries.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.cassandra import _number, format_pomdp
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP

#: Moves as (name, drow, dcol), row 0 at the top; also the order of the wall bits of an observation.
MAZE_MOVES = (("north", -1, 0), ("east", 0, 1), ("south", 1, 0), ("west", 0, -1))


@dataclass(frozen=True)
class Maze:
    """A ``rows`` x ``cols`` grid with a pillar every ``pillar_spacing`` cells, a goal and a trap.

    Pillars block the cells (r, c) with r % spacing == c % spacing == spacing // 2 (none with
    ``pillar_spacing=0``); the defaults give 48 x 48 - 16 x 16 = 2,048 free cells, the states, named
    ``r{row}_c{col}`` in row-major order. A move goes the intended way with ``move_accuracy`` and to
    each perpendicular side with half the rest; into a pillar or the edge it stays. Entering the goal
    (default: the bottom-right cell) pays ``goal_reward``, entering the trap (default: the top-right
    cell) ``trap_reward``; both are absorbing and pay nothing afterwards; every move from another cell
    also pays ``step_reward``. Observations ``w{N}{E}{S}{W}`` (16) are the four wall bits of the end
    cell (1: pillar or edge that way), each flipped independently with ``wall_noise``. The start is
    uniform over the cells that are neither goal nor trap.

    Call ``Maze().model()`` for the :class:`TabularPOMDP` (R(s, a) = sum over s' of T R(s, a, s')),
    ``Maze().pomdp_text()`` or ``Maze().write(path)`` for the ``.pomdp`` file with end-state rewards.
    """

    rows: int = 48
    cols: int = 48
    pillar_spacing: int = 3
    goal: tuple[int, int] | None = None
    trap: tuple[int, int] | None = None
    goal_reward: float = 1.0
    trap_reward: float = -1.0
    step_reward: float = 0.0
    move_accuracy: float = 0.8
    wall_noise: float = 0.1
    discount: float = 0.95

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2:
            raise ModelError(f"Maze needs at least 2 x 2 cells, got {self.rows} x {self.cols}")
        if self.pillar_spacing < 0:
            raise ModelError(f"pillar_spacing must be 0 (no pillars) or positive, got {self.pillar_spacing}")
        for what, p in (("move_accuracy", self.move_accuracy), ("wall_noise", self.wall_noise)):
            if not 0.0 <= p <= 1.0:
                raise ModelError(f"{what} must lie in [0, 1], got {p}")
        goal, trap = self.exits
        for what, cell in (("goal", goal), ("trap", trap)):
            if not (0 <= cell[0] < self.rows and 0 <= cell[1] < self.cols) or self._pillar(*cell):
                raise ModelError(f"Maze: the {what} {cell} is not a free cell of the {self.rows} x {self.cols} grid")
        if goal == trap:
            raise ModelError(f"Maze: the goal and the trap share the cell {goal}")

    @property
    def exits(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """The goal and trap cells (row, col), defaults filled in."""
        return (self.goal or (self.rows - 1, self.cols - 1)), (self.trap or (0, self.cols - 1))

    def _pillar(self, r: int | np.ndarray, c: int | np.ndarray) -> bool | np.ndarray:
        k = self.pillar_spacing
        if k == 0:
            return np.zeros(np.shape(r), dtype=bool) if np.ndim(r) else False
        return (np.asarray(r) % k == k // 2) & (np.asarray(c) % k == k // 2)

    @cached_property
    def _layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Free cells' rows and columns (row-major) and ``index[r, c]`` (-1 on a pillar)."""
        rr, cc = np.divmod(np.arange(self.rows * self.cols), self.cols)
        free = ~self._pillar(rr, cc)
        index = np.full(self.rows * self.cols, -1)
        index[free] = np.arange(int(free.sum()))
        return rr[free], cc[free], index.reshape(self.rows, self.cols)

    def _step(self, d: int) -> np.ndarray:
        """The state reached from every state by move ``d`` of :data:`MAZE_MOVES` (itself if blocked)."""
        r, c, index = self._layout
        _, dr, dc = MAZE_MOVES[d]
        nr, nc = r + dr, c + dc
        inside = (nr >= 0) & (nr < self.rows) & (nc >= 0) & (nc < self.cols)
        target = np.where(inside, index[np.clip(nr, 0, self.rows - 1), np.clip(nc, 0, self.cols - 1)], -1)
        return np.where(target >= 0, target, np.arange(r.size))

    @cached_property
    def _exit_states(self) -> tuple[int, int]:
        _, _, index = self._layout
        goal, trap = self.exits
        return int(index[goal]), int(index[trap])

    @cached_property
    def transitions(self) -> tuple[sp.csr_array, ...]:
        """T per action, sparse (S, S): intended move, the two sides, exits absorbing."""
        n = self._layout[0].size
        side = (1.0 - self.move_accuracy) / 2.0
        steps = [self._step(d) for d in range(4)]
        exits = list(self._exit_states)
        matrices = []
        for d in range(4):
            rows = np.tile(np.arange(n), 3)
            cols = np.concatenate([steps[d], steps[(d + 1) % 4], steps[(d + 3) % 4]])
            probs = np.repeat([self.move_accuracy, side, side], n)
            keep = ~np.isin(rows, exits)
            rows, cols, probs = (np.concatenate([x[keep], e]) for x, e in
                                 ((rows, exits), (cols, exits), (probs, [1.0, 1.0])))
            t = sp.csr_array((probs, (rows, cols)), shape=(n, n))
            t.sum_duplicates()
            t.eliminate_zeros()
            matrices.append(t)
        return tuple(matrices)

    def end_state_rewards(self) -> np.ndarray:
        """R(s, a, s') as the reward of entering s' from a non-exit s, shape (S,): the step reward is apart."""
        n = self._layout[0].size
        reward = np.zeros(n)
        goal, trap = self._exit_states
        reward[goal], reward[trap] = self.goal_reward, self.trap_reward
        return reward

    def _moving(self) -> np.ndarray:
        """True for the states that are neither goal nor trap."""
        moving = np.ones(self._layout[0].size, dtype=bool)
        moving[list(self._exit_states)] = False
        return moving

    def observations(self) -> np.ndarray:
        """O(z | s'), shape (S, 16): the end cell's wall bits N E S W (z = 8N + 4E + 2S + W), each flipped."""
        n = self._layout[0].size
        walls = np.stack([self._step(d) == np.arange(n) for d in range(4)], axis=1)  # (S, 4)
        bits = (np.arange(16)[:, None] >> np.array([3, 2, 1, 0])[None, :]) & 1  # (16, 4)
        flips = walls[:, None, :] != bits[None, :, :].astype(bool)
        return np.prod(np.where(flips, self.wall_noise, 1.0 - self.wall_noise), axis=2)

    def model(self) -> TabularPOMDP:
        """The maze as a TabularPOMDP with the expected rewards R(s, a)."""
        r, c, _ = self._layout
        moving = self._moving()
        entering = self.end_state_rewards()
        rewards = np.stack([np.where(moving, t @ entering + self.step_reward, 0.0) for t in self.transitions])
        start = moving / moving.sum()
        obs = self.observations()
        return TabularPOMDP.from_arrays(
            [f"r{ri}_c{ci}" for ri, ci in zip(r, c, strict=True)], [m for m, _, _ in MAZE_MOVES],
            [f"w{z:04b}" for z in range(16)], [t.copy() for t in self.transitions],
            np.broadcast_to(obs, (4, *obs.shape)).copy(), rewards, self.discount, start, terminal=~moving,
            name=f"maze_{self.rows}x{self.cols}")

    def pomdp_text(self) -> str:
        """The maze as ``.pomdp`` text whose rewards are ``R: a : s : s' : *`` entries (one per nonzero R(s, a, s'))."""
        model = self.model()
        bare = replace(model, rewards=np.zeros_like(model.rewards), terminal=None)
        moving, entering = self._moving(), self.end_state_rewards()
        lines = [format_pomdp(bare).rstrip("\n"), ""]
        for a, t in enumerate(self.transitions):
            coo = t.tocoo()
            value = np.where(moving[coo.row], entering[coo.col] + self.step_reward, 0.0)
            lines += [f"R: {model.actions[a]} : {model.states[s]} : {model.states[e]} : * {_number(v)}"
                      for s, e, v in zip(coo.row, coo.col, value, strict=True) if v != 0.0]
        return "\n".join(lines) + "\n"

    def write(self, path: str | Path) -> None:
        """Write :meth:`pomdp_text` to ``path``."""
        Path(path).write_text(self.pomdp_text(), encoding="utf-8")


def maze_navigation(rows: int = 48, cols: int = 48, **options: object) -> TabularPOMDP:
    """``Maze(rows, cols, **options).model()``: the 2,048-state maze with the defaults."""
    return Maze(rows, cols, **options).model()  # type: ignore[arg-type]
