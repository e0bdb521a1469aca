"""Rollout on the belief MDP: one-step lookahead whose continuations follow a base policy.

The rollout algorithm of Bertsekas, Tsitsiklis and Wu, "Rollout algorithms for combinatorial
optimization" (J. Heuristics 3, 1997) and Bertsekas and Castanon, "Rollout algorithms for stochastic
scheduling problems" (J. Heuristics 5, 1999), applied to the search POMDP of Silaghi and Zheng,
"POMDPs for Robotic Arm Search and Reach to Known Objects": at belief b and camera pose p,

    rollout(b, p):
        C = the base policy's choice + the ``candidates`` best viewpoints of every zoom by the base score
        for v in C:
            Q(v) = cost(p, v) + sum_o P(o | b, v) * [ lambda * P(wrong | b^{v,o})  if o ends the search
                                                      J_base(b^{v,o}, v)           otherwise ]
        return argmin_v Q(v)                          (ties: the base policy's choice)

    J_base(b, p) = expected snapshot and motion cost, plus ``wrong_penalty`` (lambda) per wrong
                   declaration, of following the base policy from b until the scenario's stop rule
                   (``zoom1-positive`` or ``confidence``), the base policy's own end, or the budget.

The objective is the one the evaluation measures: snapshots (and motion) to the stop, with a price on
wrong declarations, the Lagrange multiplier of the success constraint. Two estimators of J_base:

* ``estimator="tree"`` (default): the base policy's observation tree is expanded breadth first, all
  nodes of a depth at once (two sparse products per depth for the greedy scores). The observations
  are binary and the base policy deterministic, so J_base is a finite sum over the tree's nodes;
  branches whose probability (relative to b) falls below ``min_weight``, or beyond the ``max_nodes``
  likeliest of a depth, are closed with ``leaf_per_bit`` snapshots per bit of their entropy. The
  estimate has no sampling noise, so the cost improvement property holds up to that pruned mass:
  the rollout is never worse than its base policy by more than the pruning error.
* ``estimator="sampled"``: M scenarios (h_m ~ b by systematic sampling, one uniform per step) common
  to every candidate, simulated for all rows at once; a candidate replaces the base policy's choice
  only when better by ``margin`` paired standard errors, a guard against the winner's curse of an
  argmin over noisy estimates.

The base policy is :class:`~armsearch.planners.heuristics.GreedyPlanner` (expected information gain per
unit cost).

The price trades snapshots for success (the benchmark numbers are in README.md).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from armsearch.errors import require_at_least
from armsearch.planners.base import TIE_TOLERANCE, Decision
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.pomdp.errors import ModelError, PlannerOptionError
from armsearch.search.onestep import entropies
from armsearch.search.structured import HOME, SearchModel
from armsearch.search.values import final_rewards

#: Default number of viewpoints per zoom level tried besides the base policy's choice, scenarios per
#: candidate and simulated snapshots per scenario.
DEFAULT_CANDIDATES = 3
DEFAULT_ROLLOUTS = 48
DEFAULT_HORIZON = 40
#: Standard errors by which a candidate must beat the base policy's choice (paired) to be taken.
DEFAULT_MARGIN = 2.0
#: The tree estimator: smallest branch probability expanded, most nodes per depth, and snapshots per
#: bit charged to a pruned branch.
DEFAULT_MIN_WEIGHT = 1e-3
DEFAULT_MAX_NODES = 4096
DEFAULT_LEAF_PER_BIT = 1.5
#: The defaults for a drifting object, whose predictions make every node dearer while its decision time
#: is charged to the robot clock: one candidate per zoom level and a smaller tree.
DRIFT_CANDIDATES = 1
DRIFT_MIN_WEIGHT = 3e-2
DRIFT_MAX_NODES = 128
Estimator = Literal["tree", "sampled"]


def scenario_wrong_penalty(search: SearchModel) -> float:
    """The scenario's price of a failed search, (correct - wrong) of its rewards: in snapshot costs when
    snapshots are the only price, else in the units of its costs (e.g. seconds with ``time_per_s = 1``)."""
    spread = max(search.declare_correct - search.declare_wrong, 0.0)
    if search.time_cost_per_s > 0:
        return spread
    return spread / search.snapshot_cost if search.snapshot_cost > 0 else spread


def unit_cost(search: SearchModel) -> float:
    """The cost of a typical snapshot (what a pruned branch is charged per snapshot it would still need):
    the snapshot cost, or the median action cost when robot time is priced."""
    if search.time_cost_per_s == 0:
        return search.snapshot_cost
    return float(np.median(search.action_costs(np.arange(-1, search.n_viewpoints))))


def stratified_truths(belief: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` hypotheses drawn from ``belief`` by systematic sampling: one uniform offset, then evenly
    spaced quantiles of the CDF, in random order. Each draw is still distributed as ``belief`` (the
    estimates stay unbiased), but the truths cover the belief evenly, which removes most of the variance
    that comes from where the object happens to be."""
    cdf = np.cumsum(belief)
    positions = (rng.random() + np.arange(m)) / m * cdf[-1]
    truths = np.minimum(np.searchsorted(cdf, positions, side="right"), belief.size - 1)
    return rng.permutation(truths)


class RolloutPlanner:
    """The rollout algorithm over the greedy base policy (see the module docstring).

    ``RolloutPlanner(search, **options).plan(belief, pose)`` gives the next :class:`Decision`;
    ``last_costs`` holds the estimated cost of each candidate of the latest decision. Options:

    * ``candidates``: viewpoints per zoom level (by the greedy score) tried besides greedy's own choice;
      default 3 (``DEFAULT_CANDIDATES``), 1 for a drifting object (``DRIFT_CANDIDATES``).
    * ``estimator``: ``"tree"`` (the base policy's observation tree) or ``"sampled"`` (Monte Carlo
      scenarios); default ``"tree"``.
    * ``rollouts``: scenarios per candidate (sampled estimator); default 48 (``DEFAULT_ROLLOUTS``).
    * ``horizon``: snapshots looked ahead (the tree also stops at the budget left in the episode);
      default the scenario's ``max_snapshots`` (``DEFAULT_HORIZON`` = 40 without a scenario).
    * ``margin``: paired standard errors by which a candidate must beat the base policy's choice
      (sampled estimator); None: plain argmin; default 2 (``DEFAULT_MARGIN``).
    * ``wrong_penalty``: cost of a wrong declaration, in snapshot-cost units; default what the
      scenario's rewards say a wrong declaration loses against a right one (``reward.correct -
      reward.wrong`` over the snapshot cost, :func:`scenario_wrong_penalty`) for the tree estimator, 0
      for the sampled one.
    * ``min_weight``: smallest branch probability the tree expands; default 1e-3 (``DEFAULT_MIN_WEIGHT``),
      3e-2 for a drifting object (``DRIFT_MIN_WEIGHT``).
    * ``max_nodes``: most tree nodes per depth; default 4096 (``DEFAULT_MAX_NODES``), 128 for a
      drifting object (``DRIFT_MAX_NODES``).
    * ``leaf_per_bit``: snapshots per bit of entropy charged to a pruned branch; default 1.5
      (``DEFAULT_LEAF_PER_BIT``).
    * ``seed``: seed of the generator (:meth:`reseed` replaces it: the evaluation's common random
      numbers); default 0. The planner is deterministic given the seed.
    """

    name = "rollout"

    def __init__(self, search: SearchModel, *, candidates: int | None = None,
                 estimator: Estimator = "tree", rollouts: int = DEFAULT_ROLLOUTS,
                 horizon: int | None = None, margin: float | None = DEFAULT_MARGIN,
                 wrong_penalty: float | None = None, min_weight: float | None = None,
                 max_nodes: int | None = None, leaf_per_bit: float = DEFAULT_LEAF_PER_BIT,
                 seed: int = 0) -> None:
        static = search.is_static
        candidates = (DEFAULT_CANDIDATES if static else DRIFT_CANDIDATES) if candidates is None else candidates
        min_weight = (DEFAULT_MIN_WEIGHT if static else DRIFT_MIN_WEIGHT) if min_weight is None else min_weight
        max_nodes = (DEFAULT_MAX_NODES if static else DRIFT_MAX_NODES) if max_nodes is None else max_nodes
        if estimator not in ("tree", "sampled"):
            raise PlannerOptionError(f"rollout: estimator must be 'tree' or 'sampled', got {estimator!r}; give "
                                     "estimator='tree' or estimator='sampled'")
        if not 0 < min_weight < 1:
            raise PlannerOptionError(f"rollout: min_weight must lie in (0, 1), got {min_weight}; give "
                                     "0 < min_weight < 1")
        require_at_least("rollout", "max_nodes", max_nodes, 1, error=PlannerOptionError)
        if not (np.isfinite(leaf_per_bit) and leaf_per_bit >= 0):
            raise PlannerOptionError(f"rollout: leaf_per_bit must be a finite number >= 0, got {leaf_per_bit}; give "
                                     "leaf_per_bit >= 0")
        self.estimator: Estimator = estimator
        self.min_weight = float(min_weight)
        self.max_nodes = int(max_nodes)
        self.leaf_per_bit = float(leaf_per_bit)
        if candidates < 0:
            raise PlannerOptionError(f"rollout: candidates must be >= 0 per zoom level, got {candidates}; give "
                                     "candidates >= 0 (0: the base policy's choice only)")
        require_at_least("rollout", "rollouts", rollouts, 1, error=PlannerOptionError)
        scenario = search.scenario
        if horizon is None:
            horizon = scenario.stop.max_snapshots if scenario is not None else DEFAULT_HORIZON
        if horizon < 1:
            raise PlannerOptionError(f"rollout: horizon must be >= 1 snapshot, got {horizon}; give "
                                     "horizon >= 1 or None for the scenario's limit")
        self.search = search
        self.candidates = int(candidates)
        self.rollouts = int(rollouts)
        self.horizon = int(horizon)
        self.margin = None if margin is None else float(margin)
        if wrong_penalty is None:
            wrong_penalty = (scenario_wrong_penalty(search) if estimator == "tree" else 0.0)
        if not (np.isfinite(wrong_penalty) and wrong_penalty >= 0):
            raise PlannerOptionError(f"rollout: wrong_penalty must be a finite number >= 0, got {wrong_penalty}; give "
                                     "wrong_penalty >= 0 or None for the scenario's")
        self.wrong_penalty = float(wrong_penalty)
        self.base = GreedyPlanner(search)
        self.rng = np.random.default_rng(seed)
        self._excess = search.seen_excess.tocsr()  # D (V, H)
        levels = search.viewpoints.level
        self._zooms = [np.flatnonzero(levels == z) for z in np.unique(levels)]
        self.rule = scenario.stop.rule if scenario is not None else "zoom1-positive"
        self.confidence = scenario.stop.confidence if scenario is not None else 0.95
        self._stops = levels == levels.min()
        self._membership = search.hypothesis_blocks.tocsr()  # (H, N)
        self._membership_t = self._membership.T.tocsr()  # (N, H)
        covers = self._membership_t[search.viewpoints.centre].toarray() > 0  # (V, H): the view's block is covered
        self._declares_wrong = ~covers  # (V, H): a positive that ends the search at v declares a wrong block
        self._unit_cost = unit_cost(search)
        self.last_costs: dict[int, float] = {}
        self._snapshots_taken = 0

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the scenarios from now on (kept by :meth:`reset`)."""
        self.rng = rng

    def reset(self) -> None:
        """Nothing carries over between episodes but the generator."""
        self.last_costs = {}
        self._snapshots_taken = 0

    # ------------------------------------------------------------------ the base policy, batched
    def _costs(self, poses: np.ndarray) -> np.ndarray:
        """Snapshot, motion and time cost from each row's pose to every viewpoint, (R, V)."""
        return self.search.action_costs(np.atleast_1d(poses))

    def _base_scores(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Greedy's scores (information gain per unit) for every row and viewpoint, (R, V)."""
        return self.base.scores(beliefs, poses)

    def _candidates(self, belief: np.ndarray, pose: int) -> np.ndarray:
        scores = self._base_scores(belief[None, :], np.array([pose]))[0]
        chosen = [int(self.base.plan(belief, pose).viewpoint or np.argmax(scores))]
        for ids in self._zooms:
            finite = ids[np.isfinite(scores[ids])]
            if finite.size:
                top = finite[np.argsort(-scores[finite], kind="stable")[: self.candidates]]
                chosen += top.tolist()
        return np.array(list(dict.fromkeys(chosen)), dtype=np.int64)

    # ------------------------------------------------------------------ planning
    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        search = self.search
        b = np.asarray(belief, dtype=float)
        if b.shape != (search.n_hypotheses,) or not (np.all(np.isfinite(b)) and np.all(b >= 0) and b.sum() > 0):
            raise ModelError(f"{search.name}: a belief over hypotheses needs {search.n_hypotheses} finite, "
                             "non-negative entries, not all zero")
        if not HOME <= pose < search.n_viewpoints:
            raise ModelError(f"camera pose {pose} is neither HOME ({HOME}) nor a viewpoint "
                             f"0..{search.n_viewpoints - 1}")
        b = b / b.sum()
        if self.base.plan(b, pose).is_final:
            return Decision()  # nothing worth looking at, for the base policy either
        candidates = self._candidates(b, pose)
        self._snapshots_taken += 1
        if candidates.size == 1:
            self.last_costs = {int(candidates[0]): float("nan")}
            return Decision(viewpoint=int(candidates[0]))
        if self.estimator == "tree":
            costs = self.tree_values(b, pose, candidates, steps_left=self.horizon - self._snapshots_taken)
            self.last_costs = dict(zip(candidates.tolist(), costs.tolist(), strict=True))
            # leave the base policy's choice (first) only for a strictly cheaper candidate
            best = int(np.argmin(costs))
            if costs[best] >= costs[0] - TIE_TOLERANCE * max(abs(costs[0]), 1.0):
                best = 0
            return Decision(viewpoint=int(candidates[best]))
        rows, _, wrong = self.simulate_rows(b, pose, candidates)
        per_scenario = (rows + self.wrong_penalty * wrong).reshape(candidates.size, self.rollouts)
        costs = per_scenario.mean(axis=1)
        self.last_costs = dict(zip(candidates.tolist(), costs.tolist(), strict=True))
        if self.margin is None:
            return Decision(viewpoint=int(candidates[int(np.argmin(costs))]))
        # leave the base policy's choice (row 0) only for a candidate that is better with confidence:
        # the paired (common random numbers) mean difference plus `margin` standard errors below 0
        differences = per_scenario[1:] - per_scenario[0]
        spread = differences.std(axis=1, ddof=1) / np.sqrt(self.rollouts) if self.rollouts > 1 else 0.0
        better = differences.mean(axis=1) + self.margin * spread < 0
        if not better.any():
            return Decision(viewpoint=int(candidates[0]))
        choice = 1 + int(np.argmin(np.where(better, costs[1:], np.inf)))
        return Decision(viewpoint=int(candidates[choice]))

    # ------------------------------------------------------------------ the tree estimator
    def tree_values(self, belief: np.ndarray, pose: int, first: np.ndarray, steps_left: int | None = None
                    ) -> np.ndarray:
        """Q(v) of the module docstring for each ``first[c]``: the snapshot at ``first[c]``, then the
        base policy, by expanding its observation tree; ``steps_left`` snapshots after the first
        (default: ``horizon - 1``)."""
        steps = self.horizon - 1 if steps_left is None else steps_left
        first = np.asarray(first, dtype=np.int64)
        n = first.size
        q = np.zeros(n)
        children = self._expand(np.broadcast_to(belief, (n, belief.size)), np.ones(n), np.full(n, pose),
                                np.arange(n), first, q)
        beliefs, weights, poses, roots, p = children
        keep = weights > 0
        beliefs = beliefs[keep] / p[keep, None]
        return q + self.base_costs(beliefs, weights[keep], poses[keep], roots[keep], n, steps)

    def base_costs(self, beliefs: np.ndarray, weights: np.ndarray, poses: np.ndarray, roots: np.ndarray,
                   n_roots: int, steps_left: int) -> np.ndarray:
        """sum over rows r of ``weights[r]`` * J_base(``beliefs[r]``, ``poses[r]``), per ``roots[r]``, shape
        (n_roots,): the base policy's tree, all nodes of a depth at once."""
        search = self.search
        total = np.zeros(n_roots)
        for depth in range(steps_left + 1):
            if beliefs.shape[0] == 0:
                break
            if depth == steps_left:  # the budget ends every search left (a moving object is not pushed then)
                failed = self._declared_wrong(beliefs)
                if not search.is_static:
                    failed = np.where(self._rule_ends(beliefs), failed, 1.0)
                np.add.at(total, roots, weights * self.wrong_penalty * failed)
                break
            scores = self._base_scores(beliefs, poses)
            # the stop rule, or the base policy's own end (no snapshot gains anything)
            ended = self._rule_ends(beliefs) | ~np.isfinite(scores.max(axis=1))
            if ended.any():
                declared = weights[ended] * self.wrong_penalty * self._declared_wrong(beliefs[ended])
                np.add.at(total, roots[ended], declared)
                live = ~ended
                beliefs, weights, poses, roots, scores = (beliefs[live], weights[live], poses[live], roots[live],
                                                          scores[live])
            views = self._argbest(scores, poses)
            child_beliefs, child_weights, child_poses, child_roots, child_p = self._expand(
                beliefs, weights, poses, roots, views, total)
            expand = child_weights >= self.min_weight
            if np.count_nonzero(expand) > self.max_nodes:
                expand[:] = False
                expand[np.argsort(-child_weights, kind="stable")[: self.max_nodes]] = True
            expand &= child_p > 0
            child_beliefs /= np.maximum(child_p, 1e-300)[:, None]
            pruned = ~expand & (child_weights > 0)
            if pruned.any():  # close a pruned branch at leaf_per_bit snapshots per bit of its entropy
                leaf = self.leaf_per_bit * self._unit_cost * entropies(child_beliefs[pruned])
                np.add.at(total, child_roots[pruned], child_weights[pruned] * leaf)
            beliefs, weights = child_beliefs[expand], child_weights[expand]
            poses, roots = child_poses[expand], child_roots[expand]
        return total

    def _expand(self, beliefs: np.ndarray, weights: np.ndarray, poses: np.ndarray, roots: np.ndarray,
                views: np.ndarray, total: np.ndarray) -> tuple[np.ndarray, ...]:
        """Take snapshot ``views[r]`` at each row: charge its cost, and the price of a wrong declaration
        when a positive ends the search, to ``total[roots[r]]``; return the children that go on as
        (joint beliefs, not normalized; weights; poses; roots; P(o | row))."""
        search = self.search
        np.add.at(total, roots, weights * self._costs(poses)[np.arange(views.size), views])
        if not search.is_static:  # the object drifts until the picture
            beliefs = search.predict(beliefs, search.pair_interval_s(poses, views))
        joint_seen = beliefs * (search.detection.false_alarm + self._excess[views].toarray())
        p_seen = joint_seen.sum(axis=1)
        ends = self._stops[views] if self.rule == "zoom1-positive" else np.zeros(views.size, dtype=bool)
        if ends.any():
            wrong = (joint_seen[ends] * self._declares_wrong[views[ends]]).sum(axis=1)
            np.add.at(total, roots[ends], weights[ends] * self.wrong_penalty * wrong)
        go = ~ends
        child_p = np.concatenate([p_seen[go], 1.0 - p_seen])
        child_weights = np.concatenate([weights[go], weights]) * child_p
        return (np.concatenate([joint_seen[go], beliefs - joint_seen]), child_weights,
                np.concatenate([views[go], views]), np.concatenate([roots[go], roots]), child_p)

    def _argbest(self, scores: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Each row's best viewpoint, near ties going to the shortest travel (as the greedy planner does)."""
        best = np.argmax(scores, axis=1)
        top = scores[np.arange(best.size), best][:, None]
        tied = scores >= top - TIE_TOLERANCE * np.maximum(np.abs(top), 1e-300)
        rows = np.flatnonzero(tied.sum(axis=1) > 1)
        if rows.size:
            search = self.search
            d = search.viewpoints.positions_m[None, :, :] - search.pose_positions_m[poses[rows] + 1][:, None, :]
            travel = np.einsum("rvk,rvk->rv", d, d)
            best[rows] = np.argmin(np.where(tied[rows], travel, np.inf), axis=1)
        return best

    def _marginals(self, beliefs: np.ndarray) -> np.ndarray:
        """P(block covered) for rows of beliefs, (R, N)."""
        return np.asarray(self._membership_t @ beliefs.T).T

    def _gone(self, beliefs: np.ndarray) -> np.ndarray:
        gone = self.search.gone_index
        return np.zeros(beliefs.shape[0]) if gone is None else beliefs[:, gone]

    def _rule_ends(self, beliefs: np.ndarray) -> np.ndarray:
        """The belief-only part of the stop rule (confidence; absent or gone, together, under zoom1-positive)."""
        absent = beliefs[:, self.search.absent_index]
        if self.rule == "zoom1-positive":
            return absent + self._gone(beliefs) >= self.confidence
        best = np.maximum(np.maximum(self._marginals(beliefs).max(axis=1), absent), self._gone(beliefs))
        return best >= self.confidence

    def _declared_wrong(self, beliefs: np.ndarray) -> np.ndarray:
        """P(failure) of the declaration made at each belief: the likeliest block, or absent when likelier;
        a declared "gone" (when that is likeliest) always fails."""
        right = np.maximum(self._marginals(beliefs).max(axis=1), beliefs[:, self.search.absent_index])
        return np.where(self._gone(beliefs) > right, 1.0, 1.0 - right)

    # ------------------------------------------------------------------ the sampled estimator
    def simulate(self, belief: np.ndarray, pose: int, first: np.ndarray) -> np.ndarray:
        """Mean cost until the stop rule of snapshot ``first[c]`` followed by the base policy, per candidate,
        over the same ``rollouts`` scenarios (truths from ``belief``, one uniform per simulated step)."""
        costs, _, _ = self.simulate_rows(belief, pose, first)
        return costs.reshape(first.size, self.rollouts).mean(axis=1)

    def simulate_rows(self, belief: np.ndarray, pose: int, first: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row (candidate-major, ``rollouts`` rows per candidate): the snapshot and motion cost paid
        until the search ends, and the scenario's discounted return (snapshot rewards, then the final
        reward of the last belief: stop for the mode reward, the best declaration for declare), and whether
        the search's declaration (as :mod:`armsearch.search.stopping` makes it) is wrong for that row's
        truth. The first snapshot is ``first[c]`` (None: the base policy's own choice, one candidate)."""
        search, m = self.search, self.rollouts
        truths = stratified_truths(belief, m, self.rng)
        uniforms = self.rng.random((m, self.horizon))
        drifts = None if search.is_static else np.tile(self.rng.random((m, self.horizon)), (first.size if first
                                                                                               is not None else 1, 1))
        k = 1 if first is None else first.size
        rows = k * m
        beliefs = np.broadcast_to(belief, (rows, belief.size)).copy()
        poses = np.full(rows, pose, dtype=np.int64)
        truth = np.tile(truths, k)
        noise = np.tile(uniforms, (k, 1))
        active = np.ones(rows, dtype=bool)
        if first is None:
            scores = self._base_scores(beliefs[:1], poses[:1])
            if not np.isfinite(scores.max()):
                return np.zeros(rows), final_rewards(search, beliefs).max(axis=1), self._wrong(
                    beliefs, truth, np.zeros(rows, dtype=bool), poses)
            actions = np.full(rows, int(np.argmax(scores[0])), dtype=np.int64)
        else:
            actions = np.repeat(first, m)
        cost = np.zeros(rows)
        by_rule = np.zeros(rows, dtype=bool)
        gain = np.zeros(rows)  # discounted return so far
        weight = np.ones(rows)  # gamma ** step
        gamma, mode = search.discount, search.reward_kind == "mode"
        fa = search.detection.false_alarm
        for step in range(self.horizon):
            live = np.flatnonzero(active)
            if live.size == 0:
                break
            views = actions[live]
            paid = self._costs(poses[live])[np.arange(live.size), views]
            if drifts is not None:  # the object (and the belief) drift until the picture
                seconds = search.pair_interval_s(poses[live], views)
                beliefs[live] = search.predict(beliefs[live], seconds)
                truth[live] = search.motion.sample(truth[live], seconds, drifts[live, step])
            cost[live] += paid
            reward = -paid + (search.declare_correct * beliefs[live].max(axis=1) if mode else 0.0)
            gain[live] += weight[live] * reward
            weight[live] *= gamma
            excess = self._excess[views].toarray()  # (L, H): P(O1 | v, h) - false_alarm
            seen = noise[live, step] < fa + excess[np.arange(live.size), truth[live]]
            likelihood = np.where(seen[:, None], fa + excess, 1.0 - fa - excess)
            posterior = beliefs[live] * likelihood
            posterior /= posterior.sum(axis=1, keepdims=True)
            beliefs[live] = posterior
            poses[live] = views
            ended = self._ended(posterior, views, seen)
            active[live[ended]] = False
            by_rule[live[ended]] = True
            going = live[~ended]
            if going.size:
                scores = self._base_scores(beliefs[going], poses[going])
                stuck = ~np.isfinite(scores.max(axis=1))
                active[going[stuck]] = False  # the base policy ends the search
                actions[going] = np.argmax(scores, axis=1)
        gain += weight * final_rewards(search, beliefs).max(axis=1)
        return cost, gain, self._wrong(beliefs, truth, by_rule, poses)

    def _wrong(self, beliefs: np.ndarray, truth: np.ndarray, by_rule: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Whether each row's declaration is wrong: the positive close-up's block when the zoom1-positive
        rule ended it, else the block most likely covered (or absent, when likelier)."""
        search = self.search
        marginals = self._marginals(beliefs)  # (R, N)
        block = np.argmax(marginals, axis=1)
        says_absent = beliefs[:, search.absent_index] > marginals[np.arange(block.size), block]
        if self.rule == "zoom1-positive":
            closeup = by_rule & (poses >= 0) & (beliefs[:, search.absent_index] < self.confidence)
            block = np.where(closeup, search.viewpoints.centre[np.maximum(poses, 0)], block)
            says_absent &= ~closeup
        is_absent = truth == search.absent_index
        covers = np.zeros(truth.size, dtype=bool)
        placed = ~is_absent
        covers[placed] = np.asarray(self._membership[truth[placed], block[placed]]).ravel() > 0
        return np.where(says_absent, ~is_absent, ~covers)

    def _ended(self, posteriors: np.ndarray, views: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """The scenario's stop rule after each row's snapshot: under zoom1-positive also a close-up positive."""
        ends = self._rule_ends(posteriors)
        return ends | (seen & self._stops[views]) if self.rule == "zoom1-positive" else ends

