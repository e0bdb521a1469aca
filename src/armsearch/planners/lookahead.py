"""Online belief-tree search on the structured search model: the ``lookahead`` planner.

The model is the fast path of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects" (:class:`armsearch.search.SearchModel`), its one-step maths in :mod:`armsearch.search.onestep`.
The search is the online lookahead of Ross, Pineau, Paquet and Chaib-draa, "Online Planning Algorithms
for POMDPs" (JAIR 32, 2008): an AND-OR tree over snapshots and observations rooted at the current
belief, its fringe valued by a leaf evaluator (:mod:`armsearch.planners.leaves`; with lower-bound
leaves the tree value is itself a lower bound on V*, the value of a policy), deepened one whole level
at a time until the budget ends (iterative deepening: the answer is always that of the deepest
complete tree). The Bellman recursion is the one of :mod:`armsearch.search.values`::

    V(b, p) = max( F(b), max_v Q(b, p, v) )           F = stop (mode) or best declaration
    Q(b, p, v) = R(b, p, v) + gamma sum_o P(o | b, v) V(b^{v,o}, v)
    V(b, p) = leaf(b, p) at the fringe

    plan(b0, p0):
        score(root)                      # Q1(v) = R + gamma sum_o P(o|b,v) leaf(b^{v,o}, v), for EVERY v
        while depth < max depth and the next level fits the budget (nodes, time):
            for every node of the last level, its ``width`` best viewpoints per zoom (by Q1), o in {O1, O2}:
                child = b^{v,o}; score(child)
        back up V level by level; return the argmax over {end, viewpoints} at the root

*Scoring* is the exact one-step layer for every viewpoint at once (:class:`EndValues`); children are
updated locally from their parent's layer. *Pruning by value and zoom*: only the ``width`` best
viewpoints of each zoom level (by the one-step score) get children, so that coarse views, whose worth
shows only one step later, are always searched next to the close-ups; the others keep their one-step
value (a lower bound).

With ``width=None``, no node or time budget and :class:`ZeroLeaf`, the tree is the full depth-d tree
and the root value is exactly :func:`armsearch.search.values.horizon_value` (tested).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from armsearch.planners.base import Decision
from armsearch.planners.leaves import (
    UPPER_BOUND_SOLVERS,
    EndLeaf,
    LeafEvaluator,
    MaxLeaf,
    ModeUpperBound,
    PolicyLeaf,
    ZeroLeaf,
)
from armsearch.planners.rollout import RolloutPlanner
from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError, PlannerOptionError
from armsearch.search.detection import SEEN
from armsearch.search.onestep import DriftingEndValues, EndValues, Layers, Successors
from armsearch.search.structured import HOME, SearchModel

#: Default tree depth (snapshots ahead), width (viewpoints expanded per node and zoom level) and
#: node budget per decision (a level is only started when all of it fits).
DEFAULT_DEPTH = 3
DEFAULT_WIDTH = 2
DEFAULT_EXPANSIONS = 400
#: Greedy rollouts that check an ending the tree chooses (0: none; see LookaheadPlanner).
DEFAULT_FLOOR_ROLLOUTS = 32
#: Nodes x viewpoints scored in one vectorized chunk.
SCORE_CHUNK = 1 << 19


# ---------------------------------------------------------------------------- the tree


@dataclass(frozen=True)
class SearchStats:
    """What the last :meth:`LookaheadPlanner.plan` found.

    ``value`` / ``upper``: the root value backed up from the leaf evaluator and from the upper bound
    (with a lower-bound leaf and a valid upper bound they bracket V*); ``end_value``: F(b) at the
    root; ``viewpoints`` / ``q_values``: the root's expanded viewpoints and their backed-up Q;
    ``other_value``: the best one-step Q of the others (-inf unless the leaf is a lower bound);
    ``depth``: the depth to which the tree is complete; ``expansions``: the nodes scored.
    """

    decision: Decision
    value: float
    upper: float
    end_value: float
    viewpoints: np.ndarray
    q_values: np.ndarray
    other_value: float
    expansions: int
    depth: int
    seconds: float
    #: the floor's Monte Carlo return of going on greedily, when the tree chose to end (else nan)
    floor: float = math.nan


@dataclass(eq=False)
class _Level:
    """The nodes at one depth, as arrays: k expanded actions per node, children in the next level."""

    layers: Layers | None  # kept while the next level is built
    poses: np.ndarray
    end_value: np.ndarray  # (n,)
    end_group: np.ndarray  # (n,)
    actions: np.ndarray  # (n, k)
    rewards: np.ndarray  # (n, k)
    probabilities: np.ndarray  # (n, k, 2)
    lower: np.ndarray  # (n, k, 2): P(o) leaf(child)
    upper: np.ndarray  # (n, k, 2): P(o) U(child)
    other_lower: np.ndarray  # (n,): the best one-step Q of the unexpanded actions (lower-bound leaves)
    other_upper: np.ndarray  # (n,): an upper bound on their Q
    other_action: np.ndarray  # (n,)
    terminal: np.ndarray  # (n, k, 2): the scenario's stop rule ends the search at that child
    children: np.ndarray | None = None  # (n, k, 2) index into the next level, -1 if none


class LookaheadPlanner:
    """Online belief-tree search on the structured model (see the module docstring).

    ``LookaheadPlanner(search, **options).plan(belief, pose)`` gives the next :class:`Decision`; ``last``
    holds the :class:`SearchStats` of the latest search. Options:

    * ``depth``: snapshots ahead, the fringe being valued by ``leaf``; default 3 (``DEFAULT_DEPTH``).
    * ``width``: viewpoints expanded per node and zoom level, the best by the one-step score; None:
      every viewpoint; default 2 (``DEFAULT_WIDTH``).
    * ``expansions``: budget of scored nodes per decision, a level being started only when all of it
      fits; None: no limit; default 400 (``DEFAULT_EXPANSIONS``).
    * ``time_budget_s``: wall-clock budget per decision, a level that cannot finish in time being
      dropped; default None (no limit, and the search is deterministic). The root is always scored, so
      there is always a decision.
    * ``leaf``: the :class:`~armsearch.planners.leaves.LeafEvaluator` of the fringe; default
      :class:`EndLeaf`.
    * ``upper``: an upper bound, which only bounds the root from above (``last.upper``); default
      :class:`ModeUpperBound`.
    * ``stop_rule``: plan with the scenario's ``zoom1-positive`` rule, so that a positive zoom-1 view
      ends the search and that child is worth its end value F and is never expanded (as in the episode
      loop); default False (plan as if the search could go on after it, the model of ``search.values``
      and of the offline policy).
    * ``floor_rollouts``: greedy simulations that check an ending the tree chooses; 0 turns the floor
      off; default 32 (``DEFAULT_FLOOR_ROLLOUTS``).
    * ``seed``: seed of the floor's rollouts (:meth:`reseed` replaces the generator); default 0.

    The floor: a tree of a few snapshots valued by ending at its fringe cannot see a search that pays
    off later, so on a large table it would end at once. When the tree chooses to end,
    ``floor_rollouts`` simulations of the greedy policy (:class:`~armsearch.planners.rollout.RolloutPlanner`,
    the scenario's own reward and stop rule) estimate the value of going on; if it beats ending with 95%
    confidence, the planner takes greedy's snapshot instead (the better of two policies at this belief).
    """

    name = "lookahead"

    def __init__(self, search: SearchModel, *, depth: int = DEFAULT_DEPTH, width: int | None = DEFAULT_WIDTH,
                 expansions: int | None = DEFAULT_EXPANSIONS, time_budget_s: float | None = None,
                 leaf: LeafEvaluator | None = None, upper: LeafEvaluator | None = None,
                 stop_rule: bool = False, floor_rollouts: int = DEFAULT_FLOOR_ROLLOUTS, seed: int = 0) -> None:
        if depth < 1:
            raise PlannerOptionError(f"lookahead: depth must be >= 1 snapshot, got {depth}; give depth >= 1")
        if width is not None and width < 1:
            raise PlannerOptionError(f"lookahead: width must be >= 1 viewpoint per zoom level, got {width}; give "
                                     "width >= 1 or None for all")
        if expansions is not None and expansions < 1:
            raise PlannerOptionError(f"lookahead: expansions must be >= 1 node, got {expansions}; give "
                                     "expansions >= 1 or None for no limit")
        if floor_rollouts < 0:
            raise PlannerOptionError(f"lookahead: floor_rollouts must be >= 0, got {floor_rollouts}; give "
                                     "floor_rollouts >= 0 (0: no floor)")
        if time_budget_s is not None and not time_budget_s > 0:
            raise PlannerOptionError(f"lookahead: time_budget_s must be > 0 seconds, got {time_budget_s}; give "
                                     "time_budget_s > 0 or None for no limit")
        self.search = search
        self.ends = EndValues(search) if search.is_static else DriftingEndValues(search)
        self.depth = depth
        self.width = width
        self.expansions = expansions
        self.time_budget_s = time_budget_s
        self.leaf: LeafEvaluator = leaf if leaf is not None else EndLeaf(self.ends)
        self.upper: LeafEvaluator = upper if upper is not None else ModeUpperBound(self.ends)
        levels = search.viewpoints.level
        self._zooms = [np.flatnonzero(levels == z) for z in np.unique(levels)]
        per_node = search.n_viewpoints * (1 if search.is_static else 4 * search.n_hypotheses)
        self._chunk = max(1, min(256, SCORE_CHUNK // max(1, per_node)))
        rule = search.scenario.stop.rule if search.scenario is not None else "zoom1-positive"
        self.stop_rule = bool(stop_rule) and rule == "zoom1-positive"
        #: viewpoints whose positive ends the search (the lowest zoom level under the zoom1-positive rule)
        self._stops = levels == levels.min() if self.stop_rule else np.zeros(search.n_viewpoints, dtype=bool)
        self.floor = (RolloutPlanner(search, estimator="sampled", rollouts=floor_rollouts, seed=seed)
                      if floor_rollouts else None)
        self.last: SearchStats | None = None

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the floor's rollouts from now on (kept by :meth:`reset`)."""
        if self.floor is not None:
            self.floor.reseed(rng)

    def reset(self) -> None:
        """Nothing carries over between episodes (``last`` only records the latest search)."""
        self.last = None

    # ------------------------------------------------------------------ planning
    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        started = time.perf_counter()
        search = self.search
        b = np.asarray(belief, dtype=float)
        if b.shape != (search.n_hypotheses,):
            raise ModelError(f"{search.name}: a belief over hypotheses needs {search.n_hypotheses} entries, "
                             f"got shape {b.shape}")
        if not (np.all(np.isfinite(b)) and np.all(b >= 0) and b.sum() > IMPOSSIBLE_BELOW):
            raise ModelError(f"{search.name}: the belief must be finite, non-negative and not all zero")
        if not HOME <= pose < search.n_viewpoints:
            raise ModelError(f"camera pose {pose} is neither HOME ({HOME}) nor a viewpoint "
                             f"0..{search.n_viewpoints - 1}")
        deadline = None if self.time_budget_s is None else started + self.time_budget_s
        for evaluator in (self.leaf, self.upper):
            begin = getattr(evaluator, "begin", None)
            if callable(begin):  # e.g. PolicyLeaf: focus on the vectors that matter near this belief
                begin(b / b.sum(), int(pose))
        root = self._score(self.ends.layer(b), np.array([int(pose)]), keep=self.depth > 1, full_upper=True)
        levels = [root]
        scored = 1
        seconds_per_node = None
        while len(levels) < self.depth:
            last = levels[-1]
            parents, slots, obs = np.nonzero((last.probabilities > IMPOSSIBLE_BELOW) & ~last.terminal)
            count = parents.size
            if count == 0 or (self.expansions is not None and scored + count > self.expansions):
                break
            level_started = time.perf_counter()
            if deadline is not None and seconds_per_node is not None \
                    and level_started + seconds_per_node * count > deadline:
                break  # this level cannot finish in time
            level = self._deepen(last, parents, slots, obs, keep=len(levels) + 1 < self.depth, deadline=deadline)
            if level is None:
                break  # out of time: the partial level is dropped, the complete tree stands
            seconds_per_node = (time.perf_counter() - level_started) / count
            children = np.full(last.probabilities.shape, -1, dtype=np.int64)
            children[parents, slots, obs] = np.arange(count)
            last.children, last.layers = children, None
            levels.append(level)
            scored += count
        decision, value, upper, q = self._back_up(levels)
        floor = math.nan
        if decision.is_final and self.floor is not None:
            decision, floor = self._check_end(b / b.sum(), int(pose), decision, float(root.end_value[0]))
        self.last = SearchStats(decision=decision, value=value, upper=upper, end_value=float(root.end_value[0]),
                                viewpoints=root.actions[0].copy(), q_values=q,
                                other_value=float(root.other_lower[0]), expansions=scored, depth=len(levels),
                                seconds=time.perf_counter() - started, floor=floor)
        return decision

    def _check_end(self, belief: np.ndarray, pose: int, decision: Decision, end: float) -> tuple[Decision, float]:
        """The floor: end only if the greedy policy's return from here does not beat ending (95%)."""
        assert self.floor is not None
        start = self.floor.base.plan(belief, pose)
        if start.is_final:
            return decision, end
        _, returns, _ = self.floor.simulate_rows(belief, pose, np.array([start.viewpoint]))
        mean = float(returns.mean())
        spread = 2.0 * float(returns.std(ddof=1)) / math.sqrt(returns.size) if returns.size > 1 else 0.0
        return (start if mean - spread > end else decision), mean

    def _deepen(self, last: _Level, parents: np.ndarray, slots: np.ndarray, obs: np.ndarray, *, keep: bool,
                deadline: float | None) -> _Level | None:
        """The next level: every (node, expanded action, observation) child, scored in chunks; None if
        the deadline passes first."""
        assert last.layers is not None
        viewpoints = last.actions[parents, slots]
        parts = []
        for lo in range(0, parents.size, self._chunk):
            if deadline is not None and time.perf_counter() > deadline:
                return None
            part = slice(lo, lo + self._chunk)
            _, layers = self.ends.children(last.layers, parents[part], viewpoints[part], obs[part], last.poses)
            parts.append(self._score(layers, viewpoints[part], keep=keep))
        return _concatenate(parts)

    def _score(self, layers: Layers, poses: np.ndarray, *, keep: bool, full_upper: bool = False) -> _Level:
        """Score nodes: end values, the one-step Q of every viewpoint, the expanded actions.

        The upper bound is evaluated on the expanded actions (on every viewpoint with ``full_upper``);
        the others' Q is then bounded by the node's own upper bound.
        """
        gamma = self.ends.gamma
        n = layers.size
        successors = self.ends.layers_successors(layers, poses)
        rewards = self.ends.snapshot_rewards(successors.beliefs, poses)
        lower = self.leaf.successor_values(successors)
        if self.stop_rule:  # a positive close-up ends the search: the child is worth its end value
            lower[:, self._stops, SEEN] = successors.ends[:, self._stops, SEEN]
        end_value, end_group = self.ends.values(successors.beliefs, layers.masses)
        q_lower = rewards + gamma * lower.sum(axis=2)
        actions = self._candidates(q_lower)
        rows = np.arange(n)[:, None]
        others = np.ones(q_lower.shape, dtype=bool)
        others[rows, actions] = False
        masked = np.where(others, q_lower, -np.inf)
        other_action = np.argmax(masked, axis=1)
        other_lower = masked[rows[:, 0], other_action] if self.leaf.is_lower_bound else np.full(n, -np.inf)
        terminal = np.zeros((n, actions.shape[1], 2), dtype=bool)
        terminal[:, :, SEEN] = self._stops[actions]
        if full_upper:
            upper_all = self.upper.successor_values(successors)
            if self.stop_rule:
                upper_all[:, self._stops, SEEN] = successors.ends[:, self._stops, SEEN]
            q_upper = rewards + gamma * upper_all.sum(axis=2)
            upper = upper_all[rows, actions]
            other_upper = np.max(np.where(others, q_upper, -np.inf), axis=1)
        else:
            selected = successors.select(actions)
            upper = np.where(terminal, selected.ends, self.upper.successor_values(selected))
            has_others = others.any(axis=1)
            other_upper = np.where(has_others, self.upper.values(successors.beliefs, poses), -np.inf)
        return _Level(layers=layers if keep else None, poses=np.asarray(poses), end_value=end_value,
                      end_group=end_group, actions=actions, rewards=rewards[rows, actions],
                      probabilities=successors.probabilities[rows, actions], lower=lower[rows, actions],
                      upper=upper, other_lower=other_lower, other_upper=other_upper, other_action=other_action,
                      terminal=terminal)

    def _candidates(self, q: np.ndarray) -> np.ndarray:
        """The viewpoints to expand, best first (ties: lowest index): the ``width`` best of every zoom
        level by one-step Q (all if ``width`` is None), shape (n, k)."""
        n, n_v = q.shape
        if self.width is None:
            chosen = np.broadcast_to(np.arange(n_v), (n, n_v))
        else:
            picked = []
            for ids in self._zooms:
                if ids.size <= self.width:
                    picked.append(np.broadcast_to(ids, (n, ids.size)))
                else:
                    best = np.argpartition(-q[:, ids], self.width - 1, axis=1)[:, : self.width]
                    picked.append(ids[best])
            chosen = np.sort(np.concatenate(picked, axis=1), axis=1)
        order = np.argsort(-np.take_along_axis(q, chosen, axis=1), axis=1, kind="stable")
        return np.take_along_axis(chosen, order, axis=1)

    def _back_up(self, levels: list[_Level]) -> tuple[Decision, float, float, np.ndarray]:
        """V from the fringe up; the root's decision, lower and upper values, and Q of its expanded actions."""
        gamma = self.ends.gamma
        below_lower = below_upper = np.zeros(0)
        for level in reversed(levels):
            low, high = level.lower, level.upper
            if level.children is not None:
                scored = level.children >= 0
                index = np.maximum(level.children, 0)
                low = np.where(scored, level.probabilities * below_lower[index], low)
                high = np.where(scored, level.probabilities * below_upper[index], high)
            q_lower = level.rewards + gamma * low.sum(axis=2)
            q_upper = level.rewards + gamma * high.sum(axis=2)
            below_lower = np.maximum(np.maximum(level.end_value, q_lower.max(axis=1)), level.other_lower)
            below_upper = np.maximum(np.maximum(level.end_value, q_upper.max(axis=1)), level.other_upper)
        root, q = levels[0], q_lower[0]
        end, best = float(root.end_value[0]), int(np.argmax(q))
        other = float(root.other_lower[0])
        if end >= max(float(q[best]), other):  # ending wins ties
            declaration = int(root.end_group[0]) if self.search.reward_kind == "declare" else None
            decision = Decision(declaration=declaration)
        elif float(q[best]) >= other:
            decision = Decision(viewpoint=int(root.actions[0, best]))
        else:
            decision = Decision(viewpoint=int(root.other_action[0]))
        return decision, float(below_lower[0]), float(below_upper[0]), q


def _concatenate(parts: list[_Level]) -> _Level:
    """One level from levels scored in chunks (their layers too, when kept)."""
    if len(parts) == 1:
        return parts[0]
    layers = None
    if parts[0].layers is not None:
        chunks = [p.layers for p in parts if p.layers is not None]
        groups_are_beliefs = chunks[0].masses is chunks[0].beliefs
        beliefs = np.concatenate([c.beliefs for c in chunks])
        layers = Layers(beliefs, np.concatenate([c.excess for c in chunks]),
                        beliefs if groups_are_beliefs else np.concatenate([c.masses for c in chunks]),
                        np.concatenate([c.inside for c in chunks]), np.concatenate([c.totals for c in chunks]))
    names = ("poses", "end_value", "end_group", "actions", "rewards", "probabilities", "lower", "upper",
             "other_lower", "other_upper", "other_action", "terminal")
    return _Level(layers=layers, **{name: np.concatenate([getattr(p, name) for p in parts]) for name in names})


#: The planner, and the leaves and one-step maths it is built from (also importable from here).
__all__ = ["DEFAULT_DEPTH", "DEFAULT_EXPANSIONS", "DEFAULT_FLOOR_ROLLOUTS", "DEFAULT_WIDTH", "SCORE_CHUNK",
           "UPPER_BOUND_SOLVERS", "DriftingEndValues", "EndLeaf", "EndValues", "Layers", "LeafEvaluator",
           "LookaheadPlanner", "MaxLeaf", "ModeUpperBound", "PolicyLeaf", "SearchStats", "Successors", "ZeroLeaf"]
