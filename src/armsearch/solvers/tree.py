"""Exact finite-horizon values by expanding the belief tree, for small models and cross-checks.

V_0(b) = 0 and V_h(b) = max_a [ R(b, a) + gamma sum_z P(z | b, a) V_{h-1}(b^{a,z}) ], the
belief-dependent reward of a rho-POMDP included. The tree is expanded level by level, every level
vectorized over its beliefs, so the cost is (A Z)^h beliefs: keep h small.
"""

from __future__ import annotations

import numpy as np

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.solvers.base import SolverModelOptionError

MAX_TREE_BELIEFS = 5_000_000


def finite_horizon_value(model: TabularPOMDP, belief: np.ndarray, horizon: int) -> float:
    """V_horizon(belief), exactly."""
    if horizon < 0:
        raise SolverModelOptionError(f"finite_horizon_value: horizon must be >= 0, got {horizon}; give horizon >= 0")
    if (model.n_actions * model.n_observations) ** horizon > MAX_TREE_BELIEFS:
        raise ModelError(f"a belief tree of depth {horizon} with {model.n_actions} actions and "
                         f"{model.n_observations} observations is too large; use a solver")
    return float(_values(model, np.atleast_2d(np.asarray(belief, dtype=float)), horizon)[0])


def _values(model: TabularPOMDP, beliefs: np.ndarray, horizon: int) -> np.ndarray:
    """V_horizon at each row of ``beliefs`` (n, S)."""
    n = beliefs.shape[0]
    rewards = model.immediate_rewards(beliefs)  # (n, A)
    if horizon == 0:
        return np.zeros(n)
    if horizon == 1:
        return rewards.max(axis=1)
    n_a, n_z = model.n_actions, model.n_observations
    # joint[n, a, z, s'] = P(s', z | b_n, a)
    predicted = np.stack([(t.T @ beliefs.T).T for t in model.transitions], axis=1)  # (n, A, S)
    joint = predicted[:, :, None, :] * np.transpose(model.observation_probs, (0, 2, 1))[None]  # (n, A, Z, S)
    probabilities = joint.sum(axis=3)  # (n, A, Z)
    possible = probabilities > IMPOSSIBLE_BELOW
    children = joint[possible] / probabilities[possible][:, None]
    future = np.zeros((n, n_a, n_z))
    future[possible] = _values(model, children, horizon - 1)
    q = rewards + model.discount * (probabilities * future).sum(axis=2)
    return q.max(axis=1)
