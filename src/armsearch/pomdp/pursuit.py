"""Tag, the pursuit problem of Pineau, Gordon and Thrun (IJCAI 2003): ``tag()`` builds the 870-state model.

Pineau, J., Gordon, G. and Thrun, S. (2003), "Point-based value iteration: An anytime algorithm for
POMDPs", IJCAI 2003, pp. 1025-1032.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP

#: The 29 free cells (x, y) of Tag's map, x east (0..9), y north: two full rows of ten, then a 3 x 3 block
#: above columns 5..7. Cell i is ``TAG_CELLS[i]``, bottom row first, west to east.
TAG_CELLS: tuple[tuple[int, int], ...] = (
    tuple((x, y) for y in (0, 1) for x in range(10)) + tuple((x, y) for y in (2, 3, 4) for x in (5, 6, 7)))

#: Tag's actions: four deterministic robot moves, then ``tag``.
TAG_ACTIONS = ("north", "south", "east", "west", "tag")
_STEPS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def _neighbours(cells: tuple[tuple[int, int], ...]) -> np.ndarray:
    """``nbr[c, d]``: the cell reached from c by step d of ``_STEPS`` (c itself where a wall blocks it)."""
    index = {cell: i for i, cell in enumerate(cells)}
    return np.array([[index.get((x + dx, y + dy), i) for dx, dy in _STEPS] for i, (x, y) in enumerate(cells)])


def _opponent_kernel(cells: tuple[tuple[int, int], ...], nbr: np.ndarray, move_away: float) -> np.ndarray:
    """K[r, o, o'] = P(opponent to o' | robot at r, opponent at o), shape (C, C, C).

    The opponent moves away along each axis with ``move_away / 2``: along x it steps east if the robot
    is not east of it and west if the robot is not west of it (both, half each, in the same column);
    along y likewise with north and south. A step into a wall leaves it in place; so does the rest.
    """
    xy = np.array(cells)
    n = len(cells)
    rx, ox = xy[:, None, 0], xy[None, :, 0]
    ry, oy = xy[:, None, 1], xy[None, :, 1]
    away = np.stack([ry <= oy, ry >= oy, rx <= ox, rx >= ox])  # (4 steps, r, o), the order of _STEPS
    per_axis = np.concatenate([np.broadcast_to(away[:2].sum(0), (2, n, n)),
                               np.broadcast_to(away[2:].sum(0), (2, n, n))])
    weight = np.where(away, (move_away / 2.0) / np.maximum(per_axis, 1), 0.0)
    kernel = np.zeros((n, n, n))
    r_index, o_index = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for d in range(4):
        np.add.at(kernel, (r_index, o_index, np.broadcast_to(nbr[:, d][None, :], (n, n))), weight[d])
    kernel[r_index, o_index, o_index] += 1.0 - weight.sum(axis=0)
    return kernel


def tag(discount: float = 0.95, move_away: float = 0.8, step_reward: float = -1.0, tag_reward: float = 10.0,
        tag_penalty: float = -10.0) -> TabularPOMDP:
    """Tag (Pineau, Gordon and Thrun 2003): a robot must find and tag an opponent that runs away.

    The robot and the opponent live on the 29 cells of :data:`TAG_CELLS`. States ``r{i}_o{j}`` (robot
    in cell i, opponent in cell j) and ``r{i}_tagged``, robot-major, 29 x 30 = 870 in all. Actions
    :data:`TAG_ACTIONS`: a move (``step_reward``) takes the robot one cell that way (a wall keeps
    it in place); ``tag`` leaves it in place and earns ``tag_reward`` and the absorbing, zero-reward
    ``tagged`` states when the opponent shares its cell, ``tag_penalty`` otherwise. Whenever it is not
    tagged the opponent moves as :func:`_opponent_kernel` says (away with probability ``move_away``,
    judged from the robot's cell before it moves). Observations: ``at{i}``, the robot's own cell, or
    ``seen`` when the opponent ends in the robot's cell (30 in all; a tagged state gives ``at{i}``);
    the robot and the opponent start uniformly and independently on the 29 cells. The opponent's rule
    is this module's reading of the paper's "moves away with probability 0.8", so values can differ
    a little from other Tag implementations.
    """
    if not 0.0 <= move_away <= 1.0:
        raise ModelError(f"move_away must lie in [0, 1], got {move_away}")
    cells = TAG_CELLS
    n = len(cells)
    width = n + 1  # opponent cells, then 'tagged'
    nbr = _neighbours(cells)
    kernel = _opponent_kernel(cells, nbr, move_away)
    robot = np.repeat(np.arange(n), width)
    opponent = np.tile(np.arange(width), n)
    chasing = opponent < n
    transitions, rewards = [], np.zeros((len(TAG_ACTIONS), n * width))
    for a in range(len(TAG_ACTIONS)):
        moved = nbr[:, a] if a < 4 else np.arange(n)
        t = np.zeros((n * width, n * width))
        s = np.flatnonzero(chasing)
        block = kernel[robot[s], opponent[s]]  # (chasing states, C)
        t[s[:, None], moved[robot[s]][:, None] * width + np.arange(n)[None, :]] = block
        t[~chasing, np.flatnonzero(~chasing)] = 1.0  # tagged states are absorbing
        if a == 4:
            caught = chasing & (robot == opponent)
            t[caught] = 0.0
            t[caught, robot[caught] * width + n] = 1.0
            rewards[a] = np.where(caught, tag_reward, np.where(chasing, tag_penalty, 0.0))
        else:
            rewards[a] = np.where(chasing, step_reward, 0.0)
        transitions.append(sp.csr_array(t))
    seen = chasing & (robot == opponent)
    obs = np.zeros((n * width, n + 1))
    obs[np.arange(n * width), np.where(seen, n, robot)] = 1.0
    start = np.where(chasing, 1.0 / (n * n), 0.0)
    names = [f"r{r}_o{o}" if o < n else f"r{r}_tagged" for r, o in zip(robot, opponent, strict=True)]
    return TabularPOMDP.from_arrays(names, TAG_ACTIONS, [f"at{i}" for i in range(n)] + ["seen"], transitions,
                                    np.broadcast_to(obs, (len(TAG_ACTIONS), *obs.shape)).copy(), rewards,
                                    discount, start, terminal=~chasing, name="tag")
