"""Two-step information lookahead: a depth-2 expectimax on the belief MDP whose reward is the information
gained (the rho-POMDP reward -H(b) of Araya-Lopez, Buffet, Thomas and Charpillet, "A POMDP extension
with belief-dependent rewards", NIPS 2010), applied to the search of Silaghi and Zheng, "POMDPs for
Robotic Arm Search and Reach to Known Objects". At belief b and camera pose p, for every candidate
snapshot v:

    score(v) = [ IG(v) + w * sum_o P(o | b, v) * next(b^{v,o}) ] / cost(p, v)
    next(b') = max_v' IG(v' | b')                               # greedy's best gain one step later
    next(b^{v,O1}) = r * H(b^{v,O1}) - (1 - r) * H(b)           # v's positive ends the search (stop rule):
                                                                 # r = P(the declaration is right | O1)

The stop rule is what greedy misses: a positive close-up ends the search, and with it all the
remaining uncertainty, but only a right declaration should earn that; a wrong one (a false alarm)
forfeits what was known. ``w`` discounts the second step; with ``w = 0`` it is greedy.

Per decision: two sparse products for IG, the 2C posteriors of C candidates (dense, C x H), and IG of
every viewpoint at each of them (two sparse products with C x H columns); ``candidates`` per zoom
level (by IG) bound C on large lattices. A drifting object is predicted to each candidate's picture
before its posteriors are formed, and greedy's gains fold the drift in (:mod:`armsearch.search.folding`);
the unit is seconds when the scenario gives ``[timing]``, as for greedy.
"""

from __future__ import annotations

import numpy as np

from armsearch.errors import require_at_least
from armsearch.planners.base import Decision, best_viewpoint, normalized_belief
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.pomdp.errors import PlannerOptionError
from armsearch.search.onestep import entropies, per_unit, snapshot_costs
from armsearch.search.structured import SearchModel
from armsearch.search.values import stop_rule_viewpoints

#: Weight of the second step and candidates per zoom level (None: every viewpoint).
DEFAULT_WEIGHT = 0.3
DEFAULT_CANDIDATES = 32


class InformationLookaheadPlanner:
    """The two-step information lookahead of the module docstring; ends when no snapshot gains
    ``min_gain_bits`` (as greedy does). ``InformationLookaheadPlanner(search, **options).plan(belief, pose)``
    gives the next :class:`Decision`; :meth:`scores` the score of every viewpoint. Options:

    * ``weight``: w, the weight of the second step (0: greedy); default 0.3 (``DEFAULT_WEIGHT``).
    * ``candidates``: viewpoints per zoom level (by IG) scored two steps ahead; None: every viewpoint;
      default 32 (``DEFAULT_CANDIDATES``).
    * ``min_gain_bits``: the least information gain (bits) worth a snapshot; default 1e-6.
    """

    name = "infogain"

    def __init__(self, search: SearchModel, *, weight: float = DEFAULT_WEIGHT,
                 candidates: int | None = DEFAULT_CANDIDATES, min_gain_bits: float = 1e-6) -> None:
        if not (np.isfinite(weight) and weight >= 0):
            raise PlannerOptionError(f"infogain: weight must be a finite number >= 0, got {weight}; give weight >= 0")
        require_at_least("infogain", "candidates", candidates, 1, error=PlannerOptionError, none_means="all")
        self.search = search
        self.weight = float(weight)
        self.candidates = candidates
        self.greedy = GreedyPlanner(search, min_gain_bits=min_gain_bits)
        self._excess = search.seen_excess.tocsr()
        self._ends = stop_rule_viewpoints(search)
        self._covers = search.hypothesis_blocks.T.tocsr()  # (N, H): the hypotheses covering a block
        levels = search.viewpoints.level
        self._zooms = [np.flatnonzero(levels == z) for z in np.unique(levels)]

    def reset(self) -> None:
        """The planner keeps no state between decisions."""

    def _candidates(self, gain: np.ndarray) -> np.ndarray:
        useful = gain >= self.greedy.min_gain_bits
        if self.candidates is None:
            return np.flatnonzero(useful)
        chosen = []
        for ids in self._zooms:
            ids = ids[useful[ids]]
            chosen.append(ids[np.argsort(-gain[ids], kind="stable")[: self.candidates]])
        return np.sort(np.concatenate(chosen))

    def scores(self, belief: np.ndarray, pose: int) -> np.ndarray:
        """score(v) for every viewpoint (-inf where not a candidate), shape (V,)."""
        search = self.search
        b = normalized_belief(search, belief)
        gain = self.greedy.information_gains(b[None, :], np.array([pose]))[0]
        candidates = self._candidates(gain)
        out = np.full(search.n_viewpoints, -np.inf)
        if candidates.size == 0:
            return out
        seen = search.detection.false_alarm + self._excess[candidates].toarray()  # P(O1 | v, h), (C, H)
        if search.is_static:
            at_picture, p_seen = b, seen @ b
        else:  # each candidate's picture comes after its own interval of drift
            at_picture = search.predicted_at(b, pose, candidates)
            p_seen = (at_picture * seen).sum(axis=1)
        after_seen = at_picture * seen
        after_seen /= np.maximum(after_seen.sum(axis=1, keepdims=True), 1e-300)
        after_not = at_picture * (1.0 - seen)
        after_not /= np.maximum(after_not.sum(axis=1, keepdims=True), 1e-300)
        next_seen = self.greedy.information_gains(after_seen, candidates).max(axis=1)
        next_not = self.greedy.information_gains(after_not, candidates).max(axis=1)
        ends = self._ends[candidates]
        if ends.any():  # a positive ends the search: the rest is known if the declaration is right
            blocks = search.viewpoints.centre[candidates[ends]]  # the block a positive there declares
            right = np.asarray(self._covers[blocks].multiply(after_seen[ends]).sum(axis=1)).ravel()
            next_seen[ends] = right * entropies(after_seen[ends]) - (1.0 - right) * entropies(b[None, :])[0]
        value = gain[candidates] + self.weight * (p_seen * next_seen + (1.0 - p_seen) * next_not)
        unit = (per_unit(search, np.array([pose]))[0][candidates] if search.timing.given
                else snapshot_costs(search, pose, candidates))
        out[candidates] = value / np.maximum(unit, self.greedy.min_cost)
        return out

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        scores = self.scores(belief, pose)
        if not np.isfinite(scores).any():
            return Decision()
        return Decision(viewpoint=best_viewpoint(scores, self.search, pose))
