"""Leaf evaluators of the lookahead tree (:class:`~armsearch.planners.lookahead.LookaheadPlanner`):
values of the fringe beliefs, lower bounds on V*, upper bounds or estimates.

The tree is the online lookahead of Ross, Pineau, Paquet and Chaib-draa, "Online Planning Algorithms
for POMDPs" (JAIR 32, 2008), on the structured search model of Silaghi and Zheng, "POMDPs for Robotic
Arm Search and Reach to Known Objects". Every evaluator gives ``values(beliefs, poses)`` (n,) and
``successor_values(successors)`` (n, V, 2) from the shared one-step quantities of
:mod:`armsearch.search.onestep`: :class:`ZeroLeaf` (no value: the exact finite-horizon tree),
:class:`EndLeaf` (end now or repeat one snapshot: a lower bound), :class:`ModeUpperBound` (an upper
bound), :class:`PolicyLeaf` (an offline policy's alpha vectors) and :class:`MaxLeaf` (their maximum).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from armsearch.pomdp.errors import ModelError
from armsearch.search.offline import ScenarioPolicy
from armsearch.search.onestep import EndValues, Successors
from armsearch.search.structured import HOME

#: Solvers whose alpha vectors bound V* from above (the others' vectors are values of policies).
UPPER_BOUND_SOLVERS = frozenset({"qmdp", "fib"})


class LeafEvaluator(Protocol):
    """Values the fringe of the tree: a lower bound on V* (``is_lower_bound``), an upper bound, or an
    estimate.

    ``successor_values`` gives ``P(o | b, v) value(b^{v,o}, v)`` for every row of beliefs, viewpoint
    and observation, shape (n, V, 2), from the shared one-step quantities; weighting by the
    probability per observation lets evaluators be combined by a maximum (:class:`MaxLeaf`). An
    evaluator may also have ``begin(belief, pose)``, which the planner calls at every root first.
    """

    is_lower_bound: bool

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Values of rows of beliefs with the camera at ``poses``, shape (n,)."""
        ...

    def successor_values(self, successors: Successors) -> np.ndarray:
        """``P(o | b, v) value(b^{v,o}, v)``, shape (n, V, 2)."""
        ...


class ZeroLeaf:
    """V_0 = 0: the tree is the exact finite-horizon value of :mod:`armsearch.search.values` (no bound)."""

    is_lower_bound = False

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        return np.zeros(np.atleast_2d(beliefs).shape[0])

    def successor_values(self, successors: Successors) -> np.ndarray:
        return np.zeros_like(successors.probabilities)


class EndLeaf:
    """The cheap lower bound max(F(b), blind(b, p)): end now, or repeat one snapshot forever.

    A blind policy (Hauskrecht 1997) repeating snapshot v from pose p earns, with the declare
    reward, -(snapshot + motion(p, v)) - gamma snapshot / (1 - gamma), which is the better of the two
    when every declaration is worse than searching forever. With the mode reward and the linear
    reward of the likeliest hypothesis it earns F(b) - snapshot / (1 - gamma) - motion(p, v), never
    above F(b) (costs are >= 0), so the bound is F(b). Both are values of policies.
    """

    is_lower_bound = True

    def __init__(self, ends: EndValues) -> None:
        self.ends = ends
        search = ends.search
        views = np.arange(search.n_viewpoints)
        # repeating a snapshot costs its snapshot and time costs, after the first move to it
        repeat = float(np.min(search.action_costs(views)[views, views])) if search.time_cost_per_s else \
            ends.snapshot_cost
        self.blind = -repeat / (1.0 - ends.gamma) if search.reward_kind == "declare" else None
        # from home the first snapshot also pays the shortest move (0 once at a viewpoint)
        self.home_move = (float(np.min(search.action_costs(HOME))) - repeat if search.time_cost_per_s else
                          ends.motion * float(np.min(search.travel_m(HOME, views))))

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        value, _ = self.ends.values(np.atleast_2d(beliefs))
        if self.blind is None:
            return value
        return np.maximum(value, self.blind - np.where(np.asarray(poses) == HOME, self.home_move, 0.0))

    def successor_values(self, successors: Successors) -> np.ndarray:
        if self.blind is None:
            return successors.ends
        return np.maximum(successors.ends, self.blind * successors.probabilities)


class ModeUpperBound:
    """A cheap upper bound on V*, never below F(b).

    Mode reward: a binary snapshot multiplies sum_histories max_h P(history | h) b(h) by at most
    rho = max_v sum_o max_h L[v][o](h) <= 2, so E[max_h b_t(h)] <= min(1, rho^t max_h b(h)) after t
    snapshots, stopped or not. Dropping every cost after the first snapshot,

        U(b) = max( F(b), -snapshot + correct sum_t gamma^t min(1, rho^t max_h b(h)) ).

    Declare reward: U(b) = max(F(b), -snapshot + gamma max(correct, wrong, 0)). A drift can merge
    hypotheses, so for a drifting object the mode bound uses max_h b(h) <= sum_h b(h) throughout.
    """

    is_lower_bound = False

    def __init__(self, ends: EndValues) -> None:
        self.ends = ends
        search = ends.search
        self.drifting = not search.is_static
        self.kind = search.reward_kind
        self.correct = float(search.declare_correct)
        self.cost = ends.snapshot_cost
        self.gamma = ends.gamma
        fa, d = ends.false_alarm, ends.d
        row_max = np.zeros(ends.n_viewpoints)
        row_min = np.zeros(ends.n_viewpoints)
        full = np.flatnonzero(np.diff(d.indptr))
        if full.size:
            row_max[full] = np.maximum.reduceat(d.data, d.indptr[full])
            row_min[full] = np.minimum.reduceat(d.data, d.indptr[full])
        spread = fa + np.maximum(row_max, 0.0) + 1.0 - fa - np.minimum(row_min, 0.0)
        self.rho = float(np.max(spread)) if spread.size else 1.0
        # tables over T: sum_{t<T} (gamma rho)^t and gamma^T / (1 - gamma), for every T that P / M allows
        self._log_rho = math.log(self.rho) if self.rho > 1.0 + 1e-12 else 0.0
        t = np.arange(min(100_000, int(709.0 / max(1e-9, self._log_rho)) + 2))
        growth = self.gamma * self.rho
        self._head = t.astype(float) if abs(growth - 1.0) < 1e-12 else (1.0 - growth ** t) / (1.0 - growth)
        self._tail = self.gamma ** t / (1.0 - self.gamma)
        self.best_end = max(float(search.declare_correct), float(search.declare_wrong), 0.0)

    def _discounted_modes(self, probability: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """sum_t gamma^t min(P, rho^t M) (homogeneous in (P, M)); T = the first t with rho^t M >= P."""
        p = np.asarray(probability, dtype=float)
        m = np.clip(np.asarray(mode, dtype=float), 0.0, p)
        if self._log_rho <= 0.0:
            return m / (1.0 - self.gamma)
        small = (m > 0) & (m < p)
        ratio = np.where(small, p, 1.0) / np.where(small, m, 1.0)
        # an off-by-one in T only raises the sum: min(P, rho^t M) is replaced by its larger argument
        steps = np.minimum(np.ceil(np.log(ratio) / self._log_rho), self._head.size - 1).astype(np.int64)
        summed = m * self._head[steps] + p * self._tail[steps]
        return np.where(small, summed, np.where(m > 0, p / (1.0 - self.gamma), 0.0))

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        value, _ = self.ends.values(b)
        if self.kind == "mode":
            mode = b.sum(axis=1) if self.drifting else b.max(axis=1)
            more = -self.cost + self.correct * self._discounted_modes(b.sum(axis=1), mode)
        else:
            more = np.full(b.shape[0], -self.cost + self.gamma * self.best_end)
        return np.maximum(value, more)

    def successor_values(self, successors: Successors) -> np.ndarray:
        p = successors.probabilities
        if self.kind == "mode":
            assert successors.modes is not None
            mode = p if self.drifting else successors.modes
            more = -self.cost * p + self.correct * self._discounted_modes(p, mode)
        else:
            more = (-self.cost + self.gamma * self.best_end) * p
        return np.maximum(successors.ends, more)


class PolicyLeaf:
    """The value function max_k alpha_k . b of an offline :class:`ScenarioPolicy` (``armsearch plan``,
    :func:`armsearch.search.offline.solve_scenario`) as a leaf value.

    Point-based vectors (sarsop, pbvi, perseus, exact, blind) are values of policies: a lower bound.
    QMDP and FIB vectors bound V* from above: pass such a leaf as the planner's ``upper``. The
    successor values use the dense likelihood table (V, 2, H): a scenario small enough to solve offline.

    Focus: a solver may return thousands of vectors, and scoring every viewpoint of every node against
    all of them dominates a decision. :meth:`begin` (called by the planner at each root) keeps only
    the vectors maximal at the root or at one of its one-step posteriors (at most 2V + 1, usually far
    fewer); the tree below uses those. Every vector is the value of a conditional plan, so the
    maximum over a subset is still a lower bound (an upper bound for QMDP and FIB, where the subset is
    not taken: dropping vectors would break the bound).
    """

    def __init__(self, policy: ScenarioPolicy) -> None:
        self.policy = policy
        search = policy.search
        self.is_lower_bound = policy.solver not in UPPER_BOUND_SOLVERS
        n_h, n_v = search.n_hypotheses, search.n_viewpoints
        alphas = policy.policy.alphas
        self.in_state = policy.tabular.formulation == "camera-in-state"
        if self.in_state:  # state (pose, h) has index (pose + 1) * H + h, pose -1 = home
            self._blocks = alphas[:, : n_h * (n_v + 1)].reshape(len(alphas), n_v + 1, n_h)
        else:
            self._alphas = alphas[:, :n_h]
        self._likelihood = search.likelihood_table()  # (V, 2, H)
        self._all = (self._blocks if self.in_state else self._alphas)
        self.focused = False

    def begin(self, belief: np.ndarray, pose: int) -> None:
        """Focus on the vectors maximal at ``belief`` or one of its one-step posteriors (lower bounds only)."""
        self._set(self._all)
        if not self.is_lower_bound:
            return
        joint = self._likelihood * np.asarray(belief, dtype=float)[None, None, :]  # (V, 2, H)
        if self.in_state:
            at_root = np.einsum("kh,h->k", self._all[:, int(pose) + 1, :], belief)
            after = np.einsum("voh,kvh->vok", joint, self._all[:, 1:, :])
        else:
            at_root = self._all @ belief
            after = joint @ self._all.T  # (V, 2, K)
        keep = np.union1d(np.unique(np.argmax(after, axis=2)), [int(np.argmax(at_root))])
        self._set(self._all[keep])
        self.focused = True

    def _set(self, vectors: np.ndarray) -> None:
        if self.in_state:
            self._blocks = vectors
        else:
            self._alphas = vectors

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        if not self.in_state:
            return np.max(b @ self._alphas.T, axis=1)
        blocks = self._blocks[:, np.asarray(poses) + 1, :]  # (K, n, H)
        return np.max(np.einsum("knh,nh->kn", blocks, b), axis=0)

    def successor_values(self, successors: Successors) -> np.ndarray:
        out = np.empty_like(successors.probabilities)
        every = np.arange(self._likelihood.shape[0])
        for i, b in enumerate(successors.beliefs):
            views = every if successors.viewpoints is None else successors.viewpoints[i]
            at_picture = b[None, None, :] if successors.at_pictures is None else successors.at_pictures[i][:, None, :]
            joint = self._likelihood[views] * at_picture  # P(o | h, v) b(h), (k, 2, H)
            if self.in_state:
                out[i] = np.max(np.einsum("voh,kvh->vok", joint, self._blocks[:, 1 + views, :]), axis=2)
            else:
                out[i] = np.max(joint @ self._alphas.T, axis=2)
        return out


class MaxLeaf:
    """The pointwise maximum of leaf evaluators (of lower bounds: again a lower bound)."""

    def __init__(self, *leaves: LeafEvaluator) -> None:
        if not leaves:
            raise ModelError("MaxLeaf needs at least one leaf evaluator")
        self.leaves = leaves
        self.is_lower_bound = all(leaf.is_lower_bound for leaf in leaves)

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        return np.max([leaf.values(beliefs, poses) for leaf in self.leaves], axis=0)

    def successor_values(self, successors: Successors) -> np.ndarray:
        return np.max([leaf.successor_values(successors) for leaf in self.leaves], axis=0)

    def begin(self, belief: np.ndarray, pose: int) -> None:
        for leaf in self.leaves:
            begin = getattr(leaf, "begin", None)
            if callable(begin):
                begin(belief, pose)
