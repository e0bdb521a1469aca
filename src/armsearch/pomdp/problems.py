"""Generators of classic POMDPs used by the tests, the docs, the benchmarks and the foundation demo.

Tiger, RockSample and the 4x3 grid live here; Tag is in :mod:`armsearch.pomdp.pursuit` and the large
maze with end-state rewards in :mod:`armsearch.pomdp.maze` (both re-exported).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.maze import Maze, maze_navigation
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.pursuit import TAG_CELLS, tag

__all__ = [
    "ROCK_SAMPLE_4_4_ROCKS",
    "ROCK_SAMPLE_7_8_ROCKS",
    "TAG_CELLS",
    "ZMDP_HALF_EFFICIENCY_DISTANCE",
    "Maze",
    "grid_navigation",
    "maze_navigation",
    "rock_sample",
    "tag",
    "tiger",
]


def tiger(discount: float = 0.95, listen_accuracy: float = 0.85, listen_cost: float = -1.0,
          treasure: float = 10.0, tiger_penalty: float = -100.0) -> TabularPOMDP:
    """Kaelbling, Littman and Cassandra's Tiger (1998): listen, or open a door."""
    states = ("tiger-left", "tiger-right")
    actions = ("listen", "open-left", "open-right")
    observations = ("tiger-left", "tiger-right")
    identity = np.eye(2)
    uniform = np.full((2, 2), 0.5)
    transitions = np.stack([identity, uniform, uniform])
    hear = np.array([[listen_accuracy, 1 - listen_accuracy], [1 - listen_accuracy, listen_accuracy]])
    observation_probs = np.stack([hear, uniform, uniform])
    rewards = np.array([
        [listen_cost, listen_cost],
        [tiger_penalty, treasure],
        [treasure, tiger_penalty],
    ])
    return TabularPOMDP.from_arrays(states, actions, observations, transitions, observation_probs,
                                    rewards, discount, np.array([0.5, 0.5]), name="tiger")


# ---------------------------------------------------------------------------------------------- RockSample

#: zmdp's RockSample generator uses a sensor efficiency exp(-d), i.e. 2^(-d/d0) with d0 = ln 2.
ZMDP_HALF_EFFICIENCY_DISTANCE = math.log(2.0)

#: Rock positions (x, y) of the standard RockSample[4,4] (zmdp's ``RockSample_4_4.pomdp``).
ROCK_SAMPLE_4_4_ROCKS = ((3, 1), (2, 1), (1, 3), (1, 0))

#: Rock positions (x, y) of RockSample[7,8] as POMCP lays it out (its source calls it APPL's RockSample_7_8.pomdpx).
ROCK_SAMPLE_7_8_ROCKS = ((2, 0), (0, 1), (3, 1), (6, 3), (2, 4), (3, 4), (5, 5), (1, 6))

#: The standard layouts used when neither ``rock_positions`` nor ``seed`` is given.
_STANDARD_ROCKS = {(4, 4): ROCK_SAMPLE_4_4_ROCKS, (7, 8): ROCK_SAMPLE_7_8_ROCKS}

#: Moves in zmdp's action order: north (+y), east (+x), south (-y), west (-x).
_MOVES = (("north", 0, 1), ("east", 1, 0), ("south", 0, -1), ("west", -1, 0))


def rock_sample(n: int = 4, k: int = 4, discount: float = 0.95, seed: int | None = None,
                rock_positions: Sequence[tuple[int, int]] | None = None,
                half_efficiency_distance: float = ZMDP_HALF_EFFICIENCY_DISTANCE,
                *, illegal_actions: Literal["terminate", "no-op"] = "terminate",
                none_observation: bool = False) -> TabularPOMDP:
    """Smith and Simmons' RockSample[n, k] (HSVI, UAI 2004), laid out as zmdp's generator does.

    A rover on an n x n grid (x east, y north) starts at (0, n // 2) and knows its position; each of
    the k rocks at ``rock_positions`` is good or bad, uniformly and independently at the start.
    Actions, in zmdp's order: ``north east south west check_0 .. check_{k-1} sample``. Moving east
    off the grid is the exit: +10 and the absorbing ``terminal`` state. Sampling a good rock gives
    +10 and makes it bad; sampling a bad rock gives -10. ``check_i`` returns ``good``/``bad`` with
    accuracy 0.5 (1 + 2^(-d / d0)), d the Euclidean distance to rock i and d0
    ``half_efficiency_distance``; the default d0 = ln 2 is zmdp's exp(-d), which the reference
    ``RockSample_4_4.pomdp`` (V(b0) = 17.9245) uses. (POMDPs.jl's d0 = 20 makes the sensor nearly
    exact on small grids: another problem.)

    ``illegal_actions`` chooses what moving off the north, south or west edge and sampling where no
    rock lies do: ``"terminate"`` (zmdp, the default) gives -100 and ends in ``terminal``;
    ``"no-op"`` leaves the state unchanged, with reward 0 for a move and -10 for the sample. Either
    way an optimal policy never takes them, so the optimal value is the same.

    Observations are zmdp's ``good bad`` (actions other than checks return ``good``), or with
    ``none_observation`` ``good bad none`` (the others return ``none``).

    States ``x{x}_y{y}_{rocks}`` (``rocks`` one ``G``/``B`` letter per rock, rock 0 first) in zmdp's
    order (x, then y, then the rock bits with rock 0 most significant), then ``terminal``.
    ``rock_positions`` defaults to the standard layout for (4, 4) and (7, 8) (:data:`ROCK_SAMPLE_7_8_ROCKS`,
    with this function's sensor, zmdp's by default); for other sizes the rocks are
    drawn at distinct cells with ``numpy.random.default_rng(seed)``, ``seed=None`` meaning seed 0
    so that the model is reproducible.
    """
    _check_rock_sample_options(n, k, half_efficiency_distance, illegal_actions)
    rocks = _rock_layout(n, k, seed, rock_positions)
    grid = _RockGrid.of(n, k)
    actions = [name for name, _, _ in _MOVES] + [f"check_{i}" for i in range(k)] + ["sample"]
    observations = ("good", "bad", "none") if none_observation else ("good", "bad")
    quiet = 2 if none_observation else 0
    n_actions, n_states = len(actions), grid.n_states
    successor = np.empty((n_actions, n_states), dtype=np.int64)
    rewards = np.zeros((n_actions, n_states))
    obs = np.zeros((n_actions, n_states, len(observations)))
    successor[:, grid.terminal] = grid.terminal

    _rock_moves(grid, illegal_actions, successor, rewards)
    _rock_checks(grid, rocks, half_efficiency_distance, quiet, successor, obs)
    _rock_sampling(grid, rocks, illegal_actions, successor, rewards)
    for a in range(n_actions):
        if not actions[a].startswith("check_"):
            obs[a, :, quiet] = 1.0
    transitions = [sp.csr_array((np.ones(n_states), (np.arange(n_states), successor[a])),
                                shape=(n_states, n_states)) for a in range(n_actions)]
    start = np.zeros(n_states)
    start_cell = n // 2  # (x, y) = (0, n // 2)
    start[start_cell * grid.n_config:(start_cell + 1) * grid.n_config] = 1.0 / grid.n_config
    is_terminal = np.zeros(n_states, dtype=bool)
    is_terminal[grid.terminal] = True
    return TabularPOMDP.from_arrays(grid.names(), actions, observations, transitions, obs, rewards, discount, start,
                                    terminal=is_terminal, name=_rock_sample_name(n, k, seed, rock_positions))


#: The reward of an illegal move or sample under ``illegal_actions="terminate"``.
_ROCK_PENALTY = -100.0


def _check_rock_sample_options(n: int, k: int, half_efficiency_distance: float, illegal_actions: str) -> None:
    if n < 1 or k < 0:
        raise ModelError(f"RockSample needs n >= 1 and k >= 0, got n={n}, k={k}")
    if half_efficiency_distance <= 0:
        raise ModelError(f"half_efficiency_distance must be positive, got {half_efficiency_distance}")
    if illegal_actions not in ("terminate", "no-op"):
        raise ModelError(f"illegal_actions must be 'terminate' or 'no-op', got {illegal_actions!r}")


@dataclass(frozen=True)
class _RockGrid:
    """RockSample's non-terminal states in zmdp's order: ``_RockGrid.of(n, k)``; arrays indexed by state."""

    n: int
    k: int
    grid: np.ndarray  # the non-terminal states 0 .. S - 2
    cell: np.ndarray  # x * n + y
    bits: np.ndarray  # rock configuration, rock 0 the most significant bit
    x: np.ndarray
    y: np.ndarray
    good: np.ndarray  # good[s, i]: rock i is good in state s

    @classmethod
    def of(cls, n: int, k: int) -> _RockGrid:
        grid = np.arange(n * n * 2**k)
        cell, bits = np.divmod(grid, 2**k)
        x, y = np.divmod(cell, n)
        good = ((bits[:, None] >> (k - 1 - np.arange(k))[None, :]) & 1).astype(bool)
        return cls(n, k, grid, cell, bits, x, y, good)

    @property
    def n_config(self) -> int:
        return 2**self.k

    @property
    def n_states(self) -> int:
        """All states, ``terminal`` included."""
        return self.grid.size + 1

    @property
    def terminal(self) -> int:
        return self.n_states - 1

    def names(self) -> list[str]:
        """``x{x}_y{y}_{rocks}`` per state, then ``terminal``."""
        letters = np.where(self.good, "G", "B")
        names = [f"x{xi}_y{yi}_{''.join(row)}" for xi, yi, row in zip(self.x, self.y, letters, strict=True)]
        names.append("terminal")
        return names


def _rock_moves(grid: _RockGrid, illegal_actions: str, successor: np.ndarray, rewards: np.ndarray) -> None:
    """Moves: east off the grid exits (+10); other moves off it are illegal."""
    n = grid.n
    for a, (_, dx, dy) in enumerate(_MOVES):
        nx, ny = grid.x + dx, grid.y + dy
        inside = (nx >= 0) & (nx < n) & (ny >= 0) & (ny < n)
        successor[a, :-1] = np.where(inside, (np.clip(nx, 0, n - 1) * n + np.clip(ny, 0, n - 1)) * grid.n_config
                                     + grid.bits, grid.terminal)
        exits = ~inside & (dx == 1)
        rewards[a, :-1][exits] = 10.0
        illegal = ~inside & ~exits
        if illegal_actions == "terminate":
            rewards[a, :-1][illegal] = _ROCK_PENALTY
        else:
            successor[a, :-1][illegal] = grid.grid[illegal]


def _rock_checks(grid: _RockGrid, rocks: Sequence[tuple[int, int]], half_efficiency_distance: float, quiet: int,
                 successor: np.ndarray, obs: np.ndarray) -> None:
    """``check_i``: stay, and read rock i right with accuracy 0.5 (1 + 2^(-d / d0))."""
    rock_x = np.array([p[0] for p in rocks], dtype=float)
    rock_y = np.array([p[1] for p in rocks], dtype=float)
    for i in range(grid.k):
        a = len(_MOVES) + i
        successor[a, :-1] = grid.grid
        distance = np.hypot(grid.x - rock_x[i], grid.y - rock_y[i])
        accuracy = 0.5 * (1.0 + 2.0 ** (-distance / half_efficiency_distance))
        obs[a, :-1, 0] = np.where(grid.good[:, i], accuracy, 1.0 - accuracy)
        obs[a, :-1, 1] = 1.0 - obs[a, :-1, 0]
        obs[a, -1, quiet] = 1.0


def _rock_sampling(grid: _RockGrid, rocks: Sequence[tuple[int, int]], illegal_actions: str, successor: np.ndarray,
                   rewards: np.ndarray) -> None:
    """``sample`` (the last action): +10 and the rock turns bad if good, -10 if bad; illegal off a rock."""
    sample = successor.shape[0] - 1
    rock_here = np.full(grid.grid.size, -1)
    for i, (rx, ry) in enumerate(rocks):
        rock_here[(grid.x == rx) & (grid.y == ry)] = i
    has_rock = rock_here >= 0
    here_good = np.zeros(grid.grid.size, dtype=bool)
    here_good[has_rock] = grid.good[has_rock, rock_here[has_rock]]
    cleared = grid.bits.copy()
    cleared[here_good] &= ~(1 << (grid.k - 1 - rock_here[here_good]))
    successor[sample, :-1] = np.where(has_rock, grid.cell * grid.n_config + cleared,
                                      grid.terminal if illegal_actions == "terminate" else grid.grid)
    rewards[sample, :-1] = np.where(has_rock, np.where(here_good, 10.0, -10.0),
                                    _ROCK_PENALTY if illegal_actions == "terminate" else -10.0)


def _rock_sample_name(n: int, k: int, seed: int | None, rock_positions: object) -> str:
    drawn = rock_positions is None and not ((n, k) in _STANDARD_ROCKS and seed is None)
    return f"RockSample_{n}_{k}" + (f"_seed{0 if seed is None else seed}" if drawn else "")


def _rock_layout(n: int, k: int, seed: int | None,
                 rock_positions: Sequence[tuple[int, int]] | None) -> tuple[tuple[int, int], ...]:
    if rock_positions is None:
        if (n, k) in _STANDARD_ROCKS and seed is None:
            return _STANDARD_ROCKS[(n, k)]
        if k > n * n:
            raise ModelError(f"RockSample: {k} rocks do not fit on distinct cells of a {n} x {n} grid")
        cells = np.random.default_rng(0 if seed is None else seed).choice(n * n, size=k, replace=False)
        return tuple((int(c // n), int(c % n)) for c in cells)
    rocks = tuple((int(px), int(py)) for px, py in rock_positions)
    if len(rocks) != k:
        raise ModelError(f"RockSample: {len(rocks)} rock positions given for k={k} rocks")
    for i, (px, py) in enumerate(rocks):
        if not (0 <= px < n and 0 <= py < n):
            raise ModelError(f"RockSample: rock {i} at {(px, py)} lies outside the {n} x {n} grid")
    if len(set(rocks)) != len(rocks):
        raise ModelError(f"RockSample: two rocks share a cell in {list(rocks)}; give distinct positions")
    return rocks


# ---------------------------------------------------------------------------------------------- grid navigation

_GRID_MOVES = (("north", -1, 0), ("south", 1, 0), ("east", 0, 1), ("west", 0, -1))
_WALL_READINGS = ("left", "right", "neither", "both")


def grid_navigation(rows: int = 3, cols: int = 4, discount: float = 0.95, *,
                    obstacles: Sequence[tuple[int, int]] = ((1, 1),),
                    exits: Mapping[tuple[int, int], float] | None = None,
                    step_reward: float = -0.04, move_accuracy: float = 0.8,
                    observation_noise: float = 0.0, cassandra_quirk: bool | None = None) -> TabularPOMDP:
    """Russell and Norvig's 4x3 maze as Cassandra's ``4x3.95.POMDP`` poses it (V(b0) = 1.88988 at 0.95).

    Cells (row, col), row 0 at the top; ``obstacles`` are blocked. A move goes the intended way with
    probability ``move_accuracy`` and to each perpendicular side with half the rest; a move into the
    grid edge or an obstacle leaves the agent where it is. ``exits`` (default: +1 at the top-right
    cell, -1 below it) are not absorbing: any action taken in an exit cell earns its reward and
    restarts the agent uniformly on the non-exit cells, which is also the initial belief. Every
    other state-action pair earns ``step_reward``.

    Observations ``left right neither both good bad``: in an exit cell ``good`` (reward > 0) or
    ``bad``; elsewhere which of the west and east neighbours are walls (edge or obstacle). With
    ``observation_noise`` e > 0 a wall reading is replaced, with probability e, by one of the other
    three readings drawn uniformly (Cassandra's file is noiseless, e = 0).

    States are the free cells in row-major order, named ``r{row}_c{col}``: with the defaults this is
    the state order of ``4x3.95.POMDP``; actions ``north south east west`` likewise.

    The file departs from these dynamics in one entry: moving east from ``r2_c2`` it slips (0.1)
    west to ``r2_c1`` where the bottom edge would keep the agent in place. ``cassandra_quirk``
    copies that entry so that the model equals the file, whose optimal value the reference 1.88988
    is (the clean dynamics are another problem: a point-based lower bound on their V(b0) is
    already 1.9038, above the file's upper bound 1.89085). ``None`` (default) applies it
    exactly when the layout is the default 3 x 4 one, ``True`` requires that layout, ``False``
    never applies it.
    """
    if rows < 1 or cols < 1:
        raise ModelError(f"grid_navigation needs a grid of at least 1 x 1 cells, got {rows} x {cols}")
    if not 0.0 <= move_accuracy <= 1.0:
        raise ModelError(f"move_accuracy must lie in [0, 1], got {move_accuracy}")
    if not 0.0 <= observation_noise <= 1.0:
        raise ModelError(f"observation_noise must lie in [0, 1], got {observation_noise}")
    blocked, exit_rewards, free = _grid_layout(rows, cols, obstacles, exits)
    index = {cell: i for i, cell in enumerate(free)}
    n_states = len(free)
    is_exit = np.array([cell in exit_rewards for cell in free])
    start = np.where(is_exit, 0.0, 1.0)
    start /= start.sum()
    transitions = _grid_transitions(free, index, is_exit, start, move_accuracy)
    default_layout = (rows, cols, blocked, exit_rewards) == (3, 4, {(1, 1)}, {(0, 3): 1.0, (1, 3): -1.0})
    if cassandra_quirk and not default_layout:
        raise ModelError("cassandra_quirk reproduces 4x3.95.POMDP: it needs the default 3 x 4 layout")
    if default_layout if cassandra_quirk is None else cassandra_quirk:
        side = (1.0 - move_accuracy) / 2.0
        east, here, west_of = 2, index[(2, 2)], index[(2, 1)]
        transitions[east, here, here] -= side
        transitions[east, here, west_of] += side
    observations = (*_WALL_READINGS, "good", "bad")
    obs = _grid_observations(free, index, exit_rewards, observation_noise, len(observations))
    rewards = np.array([exit_rewards.get(cell, step_reward) for cell in free])
    return TabularPOMDP.from_arrays(
        [f"r{r}_c{c}" for r, c in free], [name for name, _, _ in _GRID_MOVES], observations, transitions,
        np.broadcast_to(obs, (len(_GRID_MOVES), *obs.shape)).copy(),
        np.broadcast_to(rewards, (len(_GRID_MOVES), n_states)).copy(), discount, start,
        name=f"grid_navigation_{rows}x{cols}")


def _grid_layout(rows: int, cols: int, obstacles: Sequence[tuple[int, int]],
                 exits: Mapping[tuple[int, int], float] | None
                 ) -> tuple[set[tuple[int, int]], dict[tuple[int, int], float], list[tuple[int, int]]]:
    """The checked layout: blocked cells, exit rewards, and the free cells in row-major order."""
    blocked = {(int(r), int(c)) for r, c in obstacles}
    exit_rewards = {(0, cols - 1): 1.0, (1, cols - 1): -1.0} if exits is None else dict(exits)
    for what, cells in (("obstacle", blocked), ("exit", exit_rewards)):
        for r, c in cells:
            if not (0 <= r < rows and 0 <= c < cols):
                raise ModelError(f"grid_navigation: {what} {(r, c)} lies outside the {rows} x {cols} grid")
    if blocked & set(exit_rewards):
        raise ModelError(f"grid_navigation: cells {sorted(blocked & set(exit_rewards))} are both obstacle and exit")
    free = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in blocked]
    if len(free) == len(exit_rewards):
        raise ModelError("grid_navigation: every free cell is an exit; the restart distribution would be empty")
    return blocked, exit_rewards, free


def _moved(index: dict[tuple[int, int], int], cell: tuple[int, int], dr: int, dc: int) -> int:
    """The state after stepping (dr, dc) from ``cell``: the same one when the target is blocked or off the grid."""
    target = (cell[0] + dr, cell[1] + dc)
    return index.get(target, index[cell])


def _grid_transitions(free: list[tuple[int, int]], index: dict[tuple[int, int], int], is_exit: np.ndarray,
                      start: np.ndarray, move_accuracy: float) -> np.ndarray:
    """T (A, S, S): the intended move with ``move_accuracy``, each side with half the rest; exits restart."""
    n_states = len(free)
    side = (1.0 - move_accuracy) / 2.0
    transitions = np.zeros((len(_GRID_MOVES), n_states, n_states))
    for a, (_, dr, dc) in enumerate(_GRID_MOVES):
        for s, cell in enumerate(free):  # model construction, not a solver loop
            if is_exit[s]:
                transitions[a, s] = start
                continue
            transitions[a, s, _moved(index, cell, dr, dc)] += move_accuracy
            transitions[a, s, _moved(index, cell, dc, dr)] += side
            transitions[a, s, _moved(index, cell, -dc, -dr)] += side
    return transitions


def _grid_observations(free: list[tuple[int, int]], index: dict[tuple[int, int], int],
                       exit_rewards: Mapping[tuple[int, int], float], observation_noise: float,
                       n_observations: int) -> np.ndarray:
    """O (S, Z), the same for every action: ``good``/``bad`` in exits, else the (noisy) wall reading."""
    obs = np.zeros((len(free), n_observations))
    for s, cell in enumerate(free):
        if cell in exit_rewards:
            obs[s, 4 if exit_rewards[cell] > 0 else 5] = 1.0
            continue
        wall_west = _moved(index, cell, 0, -1) == s
        wall_east = _moved(index, cell, 0, 1) == s
        reading = {(True, False): 0, (False, True): 1, (False, False): 2, (True, True): 3}[(wall_west, wall_east)]
        obs[s, :4] = observation_noise / 3.0
        obs[s, reading] = 1.0 - observation_noise
    return obs
