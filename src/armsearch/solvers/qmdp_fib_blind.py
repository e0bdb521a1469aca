"""Cheap bounds on the optimal value function, each a set of one alpha vector per action.

* QMDP (Littman, Cassandra and Kaelbling 1995): the MDP's Q-values; an upper bound.
* FIB, the fast informed bound (Hauskrecht 2000, "Value-function approximations for POMDPs"):
  Q(s,a) = R(s,a) + gamma sum_z max_a' sum_s' T(s'|s,a) O(z|s',a) Q(s',a'); a tighter upper bound.
* The blind policy (Hauskrecht 1997): always the same action, alpha_a = R_a + gamma T_a alpha_a;
  a lower bound.

Upper bounds over corner beliefs are what a sawtooth upper bound interpolates between.

For a rho-POMDP (belief-dependent reward max_v R_v . b), the upper bounds use the corner maxima
(``model.reward_upper``: a convex function is below its chord) and the blind policy keeps one alpha
vector per action and reward vector, each a valid lower bound.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.solvers.backup import prune_pointwise_dominated
from armsearch.solvers.base import AnytimeClock, Budget, ProgressCallback, SolverResult, require_discounted

#: Fixed-point iterations stop when the largest change is below this (relative to the value range).
FIXED_POINT_TOLERANCE = 1e-10
MAX_FIXED_POINT_ITERATIONS = 100_000


def _fixed_point(step, start: np.ndarray, discount: float) -> np.ndarray:
    """Iterate ``q <- step(q)`` from ``start`` until the sup-norm change certifies convergence."""
    q = start
    scale = max(1.0, float(np.max(np.abs(start))))
    for _ in range(MAX_FIXED_POINT_ITERATIONS):
        new_q = step(q)
        change = float(np.max(np.abs(new_q - q)))
        q = new_q
        # ||q - q*|| <= gamma/(1-gamma) * change
        if change * discount / (1.0 - discount) <= FIXED_POINT_TOLERANCE * scale:
            break
    return q


def _lower_rewards(model: TabularPOMDP) -> tuple[np.ndarray, np.ndarray]:
    """Linear reward vectors below the true reward, with their actions: (K, S) and (K,)."""
    if not model.has_belief_rewards:
        return model.rewards, np.arange(model.n_actions)
    vectors, actions = [], []
    for a, extra in enumerate(model.belief_rewards or ()):
        for v in extra if len(extra) else [np.zeros(model.n_states)]:
            vectors.append(model.rewards[a] + v)
            actions.append(a)
    return np.stack(vectors), np.array(actions)


def _reward_range(model: TabularPOMDP) -> tuple[float, float]:
    return float(_lower_rewards(model)[0].min()), float(model.reward_upper.max())


def qmdp_values(model: TabularPOMDP) -> np.ndarray:
    """Q_MDP as an (A, S) array: one upper-bound alpha vector per action."""
    require_discounted(model, "QMDP")
    gamma = model.discount
    start = np.tile(np.full(model.n_states, _reward_range(model)[1] / (1 - gamma)), (model.n_actions, 1))

    def step(q: np.ndarray) -> np.ndarray:
        v = q.max(axis=0)
        return np.stack([rewards[a] + gamma * (t @ v) for a, t in enumerate(model.transitions)])

    rewards = model.reward_upper
    return _fixed_point(step, start, gamma)


def fib_values(model: TabularPOMDP) -> np.ndarray:
    """The fast informed bound as an (A, S) array; never above QMDP."""
    require_discounted(model, "FIB")
    gamma = model.discount
    q0 = qmdp_values(model)
    rewards = model.reward_upper
    successors = model.successor_matrices

    def step(q: np.ndarray) -> np.ndarray:
        rows = []
        for a in range(model.n_actions):
            total = np.zeros(model.n_states)
            for m in successors[a]:
                total += (m @ q.T).max(axis=1)
            rows.append(rewards[a] + gamma * total)
        return np.stack(rows)

    return _fixed_point(step, q0, gamma)


def _blind_alphas(model: TabularPOMDP) -> tuple[np.ndarray, np.ndarray]:
    """alpha = R + gamma T_a alpha for every action and (rho-POMDP) reward vector, with the actions."""
    require_discounted(model, "the blind policy")
    rewards, actions = _lower_rewards(model)
    alphas = np.empty_like(rewards)
    identity = sp.identity(model.n_states, format="csc")
    for a in range(model.n_actions):  # (I - gamma T_a) alpha = r, solved exactly for all of a's vectors
        rows = np.flatnonzero(actions == a)
        system = splu(sp.csc_matrix(identity - model.discount * model.transitions[a]))
        alphas[rows] = system.solve(np.ascontiguousarray(rewards[rows].T)).T
    return alphas, actions


def blind_policy(model: TabularPOMDP) -> AlphaVectorPolicy:
    """Blind-policy alpha vectors, each a lower bound on V*: one per action (for a rho-POMDP one per
    action and reward vector, of which those best at some corner belief or at b0 are kept)."""
    alphas, actions = _blind_alphas(model)
    if model.has_belief_rewards:
        keep = np.union1d(np.argmax(alphas, axis=0), [np.argmax(alphas @ model.initial_belief)])
        alphas, actions = prune_pointwise_dominated(alphas[keep], actions[keep])
    return AlphaVectorPolicy(alphas, actions)


def blind_values(model: TabularPOMDP) -> np.ndarray:
    """Blind-policy alpha vectors as an (A, S) array (for a rho-POMDP, the best per action pointwise
    is not a single policy; use :func:`blind_policy` there)."""
    alphas, actions = _blind_alphas(model)
    if not model.has_belief_rewards:
        return alphas
    # Pointwise minimum over an action's reward vectors: still a lower bound, one vector per action.
    return np.stack([alphas[actions == a].min(axis=0) for a in range(model.n_actions)])


def _bound_result(name: str, model: TabularPOMDP, values: np.ndarray, *, upper: bool, clock: AnytimeClock,
                  progress: ProgressCallback | None) -> SolverResult:
    policy = AlphaVectorPolicy(values, np.arange(model.n_actions))
    v0 = policy.value(model.initial_belief)
    lower, upper_value = (float("nan"), v0) if upper else (v0, float("nan"))
    clock.report(lower, upper_value, len(policy), progress)
    return SolverResult(name, policy, lower, upper_value, clock.elapsed, 1, converged=True,
                        history=clock.history)


class QMDPSolver:
    """QMDP: an upper bound on V(b0), and the greedy policy of the MDP's Q-values."""

    name = "qmdp"

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        clock = AnytimeClock(budget)
        return _bound_result(self.name, model, qmdp_values(model), upper=True, clock=clock, progress=progress)


class FIBSolver:
    """The fast informed bound: an upper bound on V(b0) and its greedy policy."""

    name = "fib"

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        clock = AnytimeClock(budget)
        return _bound_result(self.name, model, fib_values(model), upper=True, clock=clock, progress=progress)


class BlindSolver:
    """The best blind policy: a lower bound on V(b0)."""

    name = "blind"

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        clock = AnytimeClock(budget)
        policy = blind_policy(model)
        value = policy.value(model.initial_belief)
        clock.report(value, float("nan"), len(policy), progress)
        return SolverResult(self.name, policy, value, float("nan"), clock.elapsed, 1, converged=True,
                            history=clock.history)
