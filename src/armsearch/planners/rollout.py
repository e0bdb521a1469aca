"""Rollout on the belief MDP: one-step lookahead whose continuations are simulated with a base policy.

The rollout algorithm of Bertsekas, Tsitsiklis and Wu, "Rollout algorithms for combinatorial
optimization" (J. Heuristics 3, 1997) and Bertsekas and Castanon, "Rollout algorithms for stochastic
scheduling problems" (J. Heuristics 5, 1999), applied to the search POMDP of Silaghi and Zheng,
"POMDPs for Robotic Arm Search and Reach to Known Objects": at belief b and camera pose p,

    rollout(b, p):
        C = the base policy's choice + the ``candidates`` best viewpoints of every zoom by the base score
        draw M scenarios (h_m ~ b, uniforms u_m,0 .. u_m,T)           # common to every candidate
        for v in C, m = 1..M:                                          # all K x M rows at once
            snapshot v, then follow the base policy, observing O1 at step t iff u_m,t < P(O1 | view, h_m),
            until the scenario's stop rule ends the search (or T snapshots)
            cost(v, m) = sum of the snapshot and motion costs paid
        return the base policy's choice, unless a candidate beats it by ``margin`` paired standard errors

The objective is the one the evaluation measures: the expected snapshot and motion cost until the
stop rule (``zoom1-positive`` or ``confidence``) ends the search, plus ``wrong_penalty`` per wrong
declaration (default 0). The margin guards against the winner's curse: the argmin over a dozen noisy
estimates is biased towards the luckiest, and measured on 100 paired 10 x 10 episodes, the plain
argmin took 2.2 more snapshots than greedy where a margin of 2 ties it (+0.07 [-0.49, +0.63]; -0.01
[-0.45, +0.43] once the truths came from systematic sampling). More scenarios with a smaller margin did
not help there: 128 with a margin of 1 measured +0.55 [-0.26, +1.36].
With exact Q values the rollout policy is never worse than its base (the cost improvement
property); the M scenarios are common random numbers across the candidates, so their differences
are estimated with far less noise than their values. The base policy is
:class:`~armsearch.planners.heuristics.GreedyPlanner` (expected information gain per unit cost),
evaluated for all rows at once with two sparse products per step.
"""

from __future__ import annotations

import numpy as np

from armsearch.planners.base import Decision
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.pomdp.errors import ModelError
from armsearch.search.structured import HOME, SearchModel
from armsearch.search.values import final_rewards

#: Default number of viewpoints per zoom level tried besides the base policy's choice, scenarios per
#: candidate and simulated snapshots per scenario.
DEFAULT_CANDIDATES = 3
DEFAULT_ROLLOUTS = 48
DEFAULT_HORIZON = 40
#: Standard errors by which a candidate must beat the base policy's choice (paired) to be taken.
DEFAULT_MARGIN = 2.0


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

    ``candidates``: viewpoints per zoom level (by the greedy score) tried besides greedy's own choice;
    ``rollouts``: scenarios per candidate; ``horizon``: simulated snapshots per scenario (default: the
    scenario's ``max_snapshots``); ``margin``: paired standard errors a candidate must win by (None:
    plain argmin); ``wrong_penalty``: cost of a wrong declaration, in snapshot-cost units.
    Deterministic given ``seed``; ``reseed`` sets the generator (the evaluation's common random
    numbers).
    """

    name = "rollout"

    def __init__(self, search: SearchModel, *, candidates: int = DEFAULT_CANDIDATES, rollouts: int = DEFAULT_ROLLOUTS,
                 horizon: int | None = None, margin: float | None = DEFAULT_MARGIN,
                 wrong_penalty: float = 0.0, seed: int = 0) -> None:
        if candidates < 0:
            raise ModelError(f"rollout planner: candidates must be >= 0 per zoom level, got {candidates}")
        if rollouts < 1:
            raise ModelError(f"rollout planner: rollouts must be >= 1, got {rollouts}")
        scenario = search.scenario
        if horizon is None:
            horizon = scenario.stop.max_snapshots if scenario is not None else DEFAULT_HORIZON
        if horizon < 1:
            raise ModelError(f"rollout planner: horizon must be >= 1 snapshot, got {horizon}")
        self.search = search
        self.candidates = int(candidates)
        self.rollouts = int(rollouts)
        self.horizon = int(horizon)
        self.margin = None if margin is None else float(margin)
        if wrong_penalty < 0:
            raise ModelError(f"rollout planner: wrong_penalty must be >= 0, got {wrong_penalty}")
        self.wrong_penalty = float(wrong_penalty)
        self.base = GreedyPlanner(search)
        self.rng = np.random.default_rng(seed)
        self._excess = search.seen_excess.tocsr()  # D (V, H)
        levels = search.viewpoints.level
        self._zooms = [np.flatnonzero(levels == z) for z in np.unique(levels)]
        self.rule = scenario.stop.rule if scenario is not None else "zoom1-positive"
        self.confidence = scenario.stop.confidence if scenario is not None else 0.95
        self._stops = levels == levels.min()
        self._membership = search.placements.membership.tocsr()  # (P, N)
        self._membership_t = self._membership.T.tocsr()  # (N, P)
        self.last_costs: dict[int, float] = {}

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the scenarios from now on (kept by :meth:`reset`)."""
        self.rng = rng

    def reset(self) -> None:
        """Nothing carries over between episodes but the generator."""
        self.last_costs = {}

    # ------------------------------------------------------------------ the base policy, batched
    def _costs(self, poses: np.ndarray) -> np.ndarray:
        """Snapshot + motion cost from each row's pose to every viewpoint, (R, V)."""
        search = self.search
        if search.motion_cost_per_m == 0:
            return np.full((poses.size, search.n_viewpoints), search.snapshot_cost)
        d = search.viewpoints.positions_m[None, :, :] - search.pose_positions_m[poses + 1][:, None, :]
        return search.snapshot_cost + search.motion_cost_per_m * np.sqrt(np.einsum("rvk,rvk->rv", d, d))

    def _base_scores(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Greedy's information gain per unit cost for every row and viewpoint, (R, V)."""
        gain = self.base.information_gains(beliefs)
        return np.where(gain >= self.base.min_gain_bits, gain / np.maximum(self._costs(poses), self.base.min_cost),
                        -np.inf)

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
        if candidates.size == 1:
            self.last_costs = {int(candidates[0]): float("nan")}
            return Decision(viewpoint=int(candidates[0]))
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
        n_p = search.placements.n_placements
        marginals = np.asarray(self._membership_t @ beliefs[:, :n_p].T).T  # (R, N)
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
        """The scenario's stop rule after each row's snapshot."""
        if self.rule == "zoom1-positive":  # a zoom-1 positive, or confidence that the object is absent
            return (seen & self._stops[views]) | (posteriors[:, self.search.absent_index] >= self.confidence)
        search = self.search
        marginals = np.asarray(self._membership_t @ posteriors[:, : search.placements.n_placements].T).T
        best = np.maximum(marginals.max(axis=1), posteriors[:, search.absent_index])
        return best >= self.confidence

