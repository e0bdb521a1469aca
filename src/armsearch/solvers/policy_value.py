"""Policy evaluation: Monte Carlo simulation, and exact evaluation over the reachable belief graph.

* :func:`monte_carlo` runs all episodes in lockstep: states, observations and Bayes belief updates
  are numpy operations over the whole batch of episodes, with states and observations drawn by the
  inverse-CDF method from one seeded ``numpy.random.Generator``.
* :func:`exact_policy_value` expands the beliefs a policy reaches from b0 and solves
  V(b) = r(b, a(b)) + gamma sum_z P(z | b, a(b)) V(b^{a(b), z}) as a sparse linear system.

Conventions shared by both, so that their numbers agree:

* Rewards: ``outcome_rewards`` R(s,a,s',z) when the model has them (the simulator samples s' and z
  and pays that), else R(s,a); plus, for a rho-POMDP, the belief-dependent part
  ``max_v belief_rewards[a][v] . b`` at the agent's current belief.
* Terminal states (when the model has a ``terminal`` mask): an episode ends as soon as it enters a
  terminal state (the reward of the step that entered it counts; an episode that starts in one
  earns 0). While an episode runs, the agent knows it has not ended, so its belief is the Bayes
  posterior conditioned on a non-terminal state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ArmsearchError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy

#: The default Monte Carlo horizon makes the discounted tail below this fraction of the reward range.
HORIZON_TAIL_FRACTION = 1e-3
#: Beliefs are merged in the exact evaluation when they agree after rounding to this many decimals.
MERGE_DECIMALS = 9
#: 95% two-sided quantile of the standard normal distribution.
Z_95 = 1.959963984540054
#: At most this many floats of beliefs per batch of simulated episodes (bounds the memory use).
_BATCH_FLOATS = 4_000_000


class PolicyEvaluationError(ArmsearchError, ValueError):
    """A policy cannot be evaluated as asked (bad arguments, too many beliefs, discount 1)."""


@runtime_checkable
class Policy(Protocol):
    """Anything that picks an action index for a belief."""

    def action(self, belief: np.ndarray) -> int: ...


@runtime_checkable
class BatchPolicy(Policy, Protocol):
    """A policy that can also pick actions for many beliefs (rows) at once."""

    def action_batch(self, beliefs: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Evaluation:
    """Mean discounted return of simulated episodes with a 95% confidence interval.

    The interval is the normal approximation ``mean +- 1.96 std / sqrt(episodes)`` (std with ddof=1);
    it covers sampling error only. ``truncation_bound`` bounds the further error of stopping
    episodes after ``horizon`` steps, gamma^H max|r| / (1 - gamma), relative to the infinite-horizon
    value (``nan`` for discount 1, where the H-step return is the quantity evaluated).
    """

    mean: float
    ci_low: float
    ci_high: float
    std: float
    episodes: int
    horizon: int
    truncation_bound: float = float("nan")

    @property
    def standard_error(self) -> float:
        return self.std / math.sqrt(self.episodes)


@dataclass(frozen=True)
class ExactValue:
    """V^pi(b0), exact when ``error_bound`` is 0 (the belief graph closed), else within ``error_bound``.

    ``beliefs`` is the number of distinct beliefs in the graph and ``depth`` the deepest level expanded.
    """

    value: float
    error_bound: float
    beliefs: int = 0
    depth: int = 0


# ---------------------------------------------------------------------------------------- sampling
def _inverse_cdf(cumulative: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-wise inverse CDF: for rows of non-decreasing ``cumulative`` (n, K), the index k with
    cumulative[k-1] <= u * total < cumulative[k]; zero-probability entries are never chosen."""
    target = u * cumulative[:, -1]
    index = np.count_nonzero(cumulative <= target[:, None], axis=1)
    return np.minimum(index, cumulative.shape[1] - 1)


def sort_by_action(actions: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """A stable order grouping equal actions, and the group boundaries: action a is rows
    ``order[bounds[a]:bounds[a + 1]]``."""
    small = actions.astype(np.int16) if n_actions < 2**15 else actions  # radix sort for small ints
    order = np.argsort(small, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(actions, minlength=n_actions))])
    return order, bounds


class ModelSampler:
    """Inverse-CDF sampling of states, successors and observations of a model, vectorized over draws."""

    def __init__(self, model: TabularPOMDP) -> None:
        self.model = model
        self._transition_cdf = [np.cumsum(t.data) for t in model.transitions]
        self._observation_cdf = np.cumsum(model.observation_probs, axis=2)  # (A, S, Z)

    def states(self, beliefs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One state per row of ``beliefs`` (n, S)."""
        return _inverse_cdf(np.cumsum(beliefs, axis=1), rng.random(beliefs.shape[0]))

    def initial_states(self, belief: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` states drawn from one belief."""
        cdf = np.cumsum(belief)
        index = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
        return np.minimum(index, belief.shape[0] - 1)

    def next_states(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """s' ~ T(. | s, a) for each pair."""
        order, bounds = sort_by_action(actions, self.model.n_actions)
        result = np.empty_like(states)
        result[order] = self.next_states_sorted(states[order], bounds, rng)
        return result

    def next_states_sorted(self, states: np.ndarray, bounds: np.ndarray,
                           rng: np.random.Generator) -> np.ndarray:
        """s' ~ T(. | s, a) for states grouped by action (action a is ``states[bounds[a]:bounds[a+1]]``),
        straight from the CSR rows: no dense (S, S) matrix."""
        u = rng.random(states.shape[0])
        result = np.empty_like(states)
        for a in np.flatnonzero(np.diff(bounds)):
            rows = slice(bounds[a], bounds[a + 1])
            t, cdf = self.model.transitions[a], self._transition_cdf[a]
            s = states[rows]
            start, end = t.indptr[s], t.indptr[s + 1]
            before = np.where(start > 0, cdf[np.maximum(start - 1, 0)], 0.0)
            target = before + u[rows] * (cdf[end - 1] - before)
            # cdf is non-decreasing over the whole data array, so one global search finds the entry.
            entry = np.clip(np.searchsorted(cdf, target, side="right"), start, end - 1)
            result[rows] = t.indices[entry]
        return result

    def observations(self, actions: np.ndarray, next_states: np.ndarray,
                     rng: np.random.Generator) -> np.ndarray:
        """z ~ O(. | s', a) for each pair."""
        return _inverse_cdf(self._observation_cdf[actions, next_states], rng.random(actions.shape[0]))


def update_rows(model: TabularPOMDP, beliefs: np.ndarray, actions: np.ndarray, observations: np.ndarray,
                allowed: np.ndarray | None = None) -> np.ndarray:
    """Bayes-update each row of ``beliefs`` with its own action and observation.

    With ``allowed`` (a boolean state mask) the posterior is conditioned on the next state being
    allowed. Raises :class:`PolicyEvaluationError` if a row's observation has probability 0 (it was drawn
    from the model, so that means the numbers are inconsistent, e.g. underflow).
    """
    order, bounds = sort_by_action(actions, model.n_actions)
    posteriors = np.empty_like(beliefs)
    posteriors[order] = update_rows_sorted(model, beliefs[order], bounds, observations[order], allowed)
    return posteriors


def update_rows_sorted(model: TabularPOMDP, beliefs: np.ndarray, bounds: np.ndarray, observations: np.ndarray,
                       allowed: np.ndarray | None = None) -> np.ndarray:
    """:func:`update_rows` for rows grouped by action (action a is ``beliefs[bounds[a]:bounds[a+1]]``)."""
    dense = model.transition_dense if model.is_small else None
    joint = np.empty_like(beliefs)
    for a in np.flatnonzero(np.diff(bounds)):
        rows = slice(bounds[a], bounds[a + 1])
        if dense is not None:
            np.matmul(beliefs[rows], dense[a], out=joint[rows])
        else:
            joint[rows] = (model.transitions[a].T @ beliefs[rows].T).T
        joint[rows] *= model.observation_probs[a].T[observations[rows]]
    if allowed is not None:
        joint *= allowed
    totals = joint.sum(axis=1)
    impossible = totals <= IMPOSSIBLE_BELOW
    if np.any(impossible):
        a = int(np.searchsorted(bounds, np.flatnonzero(impossible)[0], side="right") - 1)
        raise PolicyEvaluationError(
            f"a simulated observation after action {model.actions[a]!r} has probability 0 under the "
            "agent's belief (numerical underflow or an inconsistent model); the belief cannot be updated")
    joint /= totals[:, None]
    return joint


def policy_actions(model: TabularPOMDP, policy: Policy, beliefs: np.ndarray) -> np.ndarray:
    """The policy's action for each row of ``beliefs``, batched for alpha-vector and batch policies."""
    if isinstance(policy, AlphaVectorPolicy):
        if policy.n_states != model.n_states:
            raise PolicyEvaluationError(f"the policy has alpha vectors over {policy.n_states} states, the model "
                                  f"{model.n_states}: it was solved for another model")
        actions = policy.actions[np.argmax(beliefs @ np.ascontiguousarray(policy.alphas.T), axis=1)]
    elif isinstance(policy, BatchPolicy):
        actions = np.asarray(policy.action_batch(beliefs), dtype=np.int64).reshape(beliefs.shape[0])
    else:
        actions = np.fromiter((policy.action(b) for b in beliefs), dtype=np.int64, count=beliefs.shape[0])
    bad = (actions < 0) | (actions >= model.n_actions)
    if np.any(bad):
        raise PolicyEvaluationError(f"the policy chose action index {int(actions[bad][0])}; the model has actions "
                              f"0..{model.n_actions - 1}")
    return actions


# ---------------------------------------------------------------------------------------- rewards
def reward_bounds(model: TabularPOMDP) -> tuple[float, float]:
    """Bounds (low, high) on any single step's reward, including outcome and belief-dependent parts."""
    base = model.outcome_rewards if model.outcome_rewards is not None else model.rewards
    per_action = base.reshape(model.n_actions, -1)
    low, high = per_action.min(axis=1), per_action.max(axis=1)
    if model.belief_rewards is not None:
        for a, extra in enumerate(model.belief_rewards):
            if len(extra):
                low[a] += extra.min(axis=1).max()  # max_v v.b >= max_v min_s v(s)
                high[a] += extra.max()
    return float(low.min()), float(high.max())


def _belief_reward(model: TabularPOMDP, beliefs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The belief-dependent part max_v R_v . b of each row's reward (zeros for a standard POMDP)."""
    extra = np.zeros(beliefs.shape[0])
    if model.has_belief_rewards:
        for a, vectors in enumerate(model.belief_rewards or ()):
            chosen = actions == a
            if len(vectors) and np.any(chosen):
                extra[chosen] = np.max(beliefs[chosen] @ vectors.T, axis=1)
    return extra


def default_horizon(model: TabularPOMDP) -> int:
    """The smallest H with gamma^H max|r| / (1 - gamma) < 1e-3 (reward high - low).

    (1e-3 of max|r| when every reward is equal; 1 when every reward is 0.)
    """
    gamma = model.discount
    if gamma >= 1.0:
        raise PolicyEvaluationError(f"{model.name or 'the model'} has discount 1, so no horizon makes the tail of "
                              "the return negligible: pass horizon=N (--horizon N)")
    low, high = reward_bounds(model)
    largest = max(abs(low), abs(high))
    if largest == 0.0 or gamma == 0.0:
        return 1
    target = HORIZON_TAIL_FRACTION * (high - low if high > low else largest)
    ratio = target * (1.0 - gamma) / largest
    if ratio >= 1.0:
        return 1
    return max(1, math.floor(math.log(ratio) / math.log(gamma)) + 1)


# ---------------------------------------------------------------------------------------- Monte Carlo
def _condition(belief: np.ndarray, allowed: np.ndarray | None) -> tuple[np.ndarray, float]:
    """The belief conditioned on an allowed state, and the allowed mass."""
    if allowed is None:
        return belief, 1.0
    mass = float(belief[allowed].sum())
    return (belief * allowed / mass if mass > 0 else belief), mass


def _simulate(model: TabularPOMDP, policy: Policy, sampler: ModelSampler, episodes: int, horizon: int,
              rng: np.random.Generator) -> np.ndarray:
    """Discounted returns of ``episodes`` episodes stepped in lockstep."""
    allowed = None if model.terminal is None else ~model.terminal
    states = sampler.initial_states(model.initial_belief, episodes, rng)
    start, _ = _condition(model.initial_belief, allowed)
    beliefs = np.tile(start, (episodes, 1))
    running = np.ones(episodes, dtype=bool) if allowed is None else allowed[states]
    returns = np.zeros(episodes)
    weight = 1.0
    for _ in range(horizon):
        live = np.flatnonzero(running)
        if live.size == 0:
            break
        a = policy_actions(model, policy, beliefs[live])
        order, bounds = sort_by_action(a, model.n_actions)  # group the episodes by action
        live, a = live[order], a[order]
        b, s = beliefs[live], states[live]
        s_next = sampler.next_states_sorted(s, bounds, rng)
        z = sampler.observations(a, s_next, rng)
        outcome = model.outcome_rewards
        r = model.rewards[a, s] if outcome is None else outcome[a, s, s_next, z]
        returns[live] += weight * (r + _belief_reward(model, b, a))
        weight *= model.discount
        states[live] = s_next
        if allowed is not None:
            still = allowed[s_next]
            running[live] = still
            live, a, b, z = live[still], a[still], b[still], z[still]  # still grouped by action
            bounds = np.concatenate([[0], np.cumsum(np.bincount(a, minlength=model.n_actions))])
        if live.size:
            beliefs[live] = update_rows_sorted(model, b, bounds, z, allowed)
    return returns


def monte_carlo(model: TabularPOMDP, policy: Policy, episodes: int = 1000, horizon: int | None = None,
                seed: int = 0) -> Evaluation:
    """Simulate ``episodes`` episodes of ``policy`` from b0 and summarise the discounted returns.

    ``horizon`` defaults to :func:`default_horizon` (tail below 1e-3 of the reward range); it is
    required for discount 1. The same ``seed`` gives identical results.
    """
    if episodes < 2:
        raise PolicyEvaluationError(f"monte_carlo needs at least 2 episodes for an interval, got {episodes}")
    if horizon is None:
        horizon = default_horizon(model)
    elif horizon < 1:
        raise PolicyEvaluationError(f"the horizon must be at least 1 step, got {horizon}")
    rng = np.random.default_rng(seed)
    sampler = ModelSampler(model)
    batch = max(1, min(episodes, _BATCH_FLOATS // model.n_states))
    returns = np.concatenate([_simulate(model, policy, sampler, min(batch, episodes - first), horizon, rng)
                              for first in range(0, episodes, batch)])
    mean = float(returns.mean())
    std = float(returns.std(ddof=1))
    half_width = Z_95 * std / math.sqrt(episodes)
    if model.discount < 1.0:
        low, high = reward_bounds(model)
        truncation = model.discount**horizon * max(abs(low), abs(high)) / (1.0 - model.discount)
    else:
        truncation = float("nan")
    return Evaluation(mean, mean - half_width, mean + half_width, std, episodes, horizon, truncation)


# ---------------------------------------------------------------------------------------- exact value
def truncation_depth(discount: float, largest_reward: float, tolerance: float) -> int:
    """The smallest depth d with gamma^d max|r| / (1 - gamma) < tolerance."""
    if largest_reward == 0.0 or discount == 0.0:
        return 1
    ratio = tolerance * (1.0 - discount) / largest_reward
    if ratio >= 1.0:
        return 1
    return max(1, math.floor(math.log(ratio) / math.log(discount)) + 1)


def _belief_key(belief: np.ndarray) -> bytes:
    return (np.round(belief, MERGE_DECIMALS) + 0.0).tobytes()


def exact_policy_value(model: TabularPOMDP, policy: Policy, tolerance: float = 1e-6,
                       max_beliefs: int = 100_000) -> ExactValue:
    """V^pi(b0) from the policy's reachable belief graph (for small problems).

    Beliefs equal after rounding to 1e-9 are merged into one node. If the graph closes, the linear
    system V = r + gamma P V is solved exactly (``error_bound`` 0, up to rounding and that merging).
    Otherwise the expansion stops at the depth D where gamma^D max|r| / (1 - gamma) < ``tolerance``,
    the unexpanded nodes get value 0, and ``error_bound`` is that gamma^D max|r| / (1 - gamma).
    Raises :class:`PolicyEvaluationError` for discount 1 or when more than ``max_beliefs`` beliefs appear.
    """
    gamma = model.discount
    if gamma >= 1.0:
        raise PolicyEvaluationError(f"exact_policy_value needs a discount below 1 ({model.name or 'the model'} has "
                              "discount 1); use monte_carlo with a horizon")
    if tolerance <= 0:
        raise PolicyEvaluationError(f"the tolerance must be positive, got {tolerance}")
    low, high = reward_bounds(model)
    largest = max(abs(low), abs(high))
    depth_limit = truncation_depth(gamma, largest, tolerance)
    allowed = None if model.terminal is None else ~model.terminal
    start, alive = _condition(model.initial_belief, allowed)
    if alive <= 0.0:
        return ExactValue(0.0, 0.0, 0, 0)

    graph = _BeliefGraph([start], {_belief_key(start): 0})
    observation_t = np.transpose(model.observation_probs, (0, 2, 1))  # (A, Z, S)
    frontier = np.array([0])
    depth = 0
    while frontier.size and depth < depth_limit:
        overflow = (f"the policy reaches more than {max_beliefs} distinct beliefs by depth "
                    f"{depth + 1} (truncation depth {depth_limit} for tolerance {tolerance:g}): "
                    "raise max_beliefs, "
                    "loosen the tolerance, or use monte_carlo")
        frontier = _expand_layer(model, policy, graph, frontier, allowed, observation_t, max_beliefs, overflow)
        depth += 1
    values = graph.values(gamma)
    closed = frontier.size == 0
    error = 0.0 if closed else alive * gamma**depth * largest / (1.0 - gamma)
    return ExactValue(alive * float(values[0]), error, len(graph.nodes), depth)


@dataclass
class _BeliefGraph:
    """A policy's reachable beliefs, merged by :func:`_belief_key`, with each expanded node's reward and edges."""

    nodes: list[np.ndarray]
    index: dict[bytes, int]
    expanded: list[np.ndarray] = field(default_factory=list)  # node indices, one array per depth
    expanded_rewards: list[np.ndarray] = field(default_factory=list)
    rows: list[np.ndarray] = field(default_factory=list)
    cols: list[np.ndarray] = field(default_factory=list)
    probs: list[np.ndarray] = field(default_factory=list)

    def node(self, belief: np.ndarray, max_beliefs: int, overflow: str) -> tuple[int, bool]:
        """The node of ``belief`` and whether it is new; past ``max_beliefs``, raise
        ``PolicyEvaluationError(overflow)``."""
        key = _belief_key(belief)
        found = self.index.get(key)
        if found is not None:
            return found, False
        found = len(self.nodes)
        if found >= max_beliefs:
            raise PolicyEvaluationError(overflow)
        self.index[key] = found
        self.nodes.append(belief)
        return found, True

    def values(self, gamma: float) -> np.ndarray:
        """Solve V = r + gamma P V over the graph; unexpanded (leaf) nodes have r = 0 and no edges."""
        n = len(self.nodes)
        r = np.zeros(n)
        r[np.concatenate(self.expanded)] = np.concatenate(self.expanded_rewards)
        transition = sp.coo_array((np.concatenate(self.probs), (np.concatenate(self.rows), np.concatenate(self.cols))),
                                  shape=(n, n)).tocsc()  # duplicates (merged successors) are summed
        system = (sp.identity(n, format="csc") - gamma * transition).tocsc()
        return np.atleast_1d(spla.spsolve(system, r))


def _expand_layer(model: TabularPOMDP, policy: Policy, graph: _BeliefGraph, frontier: np.ndarray,
                  allowed: np.ndarray | None, observation_t: np.ndarray, max_beliefs: int,
                  overflow: str) -> np.ndarray:
    """Expand the ``frontier`` nodes by the policy's actions; return the new nodes, the next frontier."""
    layer = np.stack([graph.nodes[i] for i in frontier])
    actions = policy_actions(model, policy, layer)
    graph.expanded.append(frontier)
    graph.expanded_rewards.append(model.immediate_rewards(layer)[np.arange(frontier.size), actions])
    following: list[int] = []
    for a in np.unique(actions):
        chosen = actions == a
        predicted = (model.transitions[a].T @ layer[chosen].T).T  # (n, S)
        joint = predicted[:, None, :] * observation_t[a][None, :, :]  # (n, Z, S): P(s', z | b, a)
        if allowed is not None:
            joint *= allowed
        p = joint.sum(axis=2)
        possible = p > IMPOSSIBLE_BELOW
        parent_row, _ = np.nonzero(possible)  # row-major, like joint[possible]
        successors = joint[possible] / p[possible][:, None]
        targets = np.empty(successors.shape[0], dtype=np.int64)
        for k, successor in enumerate(successors):
            targets[k], new = graph.node(successor, max_beliefs, overflow)
            if new:
                following.append(int(targets[k]))
        graph.rows.append(frontier[chosen][parent_row])
        graph.cols.append(targets)
        graph.probs.append(p[possible])
    return np.array(following, dtype=np.int64)
