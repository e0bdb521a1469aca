"""POMCP on the generic tabular POMDP, with rho-POMCP's particle bags for belief-dependent rewards.

Silver and Veness, "Monte-Carlo Planning in Large POMDPs", NIPS 2010 (POMCP): UCT over histories,
with root sampling. The tree is rebuilt from the exact belief at every decision (the planner is
given the exact belief, so no particle filter runs between decisions). In the paper's notation:

    Search(b):                                   # root sampling: one state per simulation
        repeat until the budget ends: s ~ b; Simulate(s, root, 0)
        return argmax_a V(root, a)
    Simulate(s, h, depth):
        if depth >= max_depth: return 0
        if h not in T: create h; return Rollout(s, h, depth)
        a = argmax_a V(ha) + c sqrt(log N(h) / N(ha))              # untried actions first
        (s', o, r) ~ G(s, a)
        R = r + gamma Simulate(s', hao, depth + 1)                 # R = r if s' is terminal
        B(h) += s; N(h) += 1; N(ha) += 1; V(ha) += (R - V(ha)) / N(ha)
        return R
    Rollout(s, h, depth):
        if depth >= max_depth: return 0
        a ~ pi_rollout(h, .); (s', o, r) ~ G(s, a)
        return r + gamma Rollout(s', hao, depth + 1)               # 0 after a terminal s'

G samples s' and o with the model's T and O (inverse CDF on cumulative tables, built lazily per
(a, s)) and pays ``outcome_rewards[a, s, s', o]`` when the model has them, else ``rewards[a, s]``.
An episode ends when it enters a ``terminal`` state (as in :mod:`armsearch.solvers.policy_value`): the
step that enters it is paid, nothing after.

Belief-dependent rewards (rho-POMDP; ``TabularPOMDP.belief_rewards``, rho_a(b) = max_v W_av . b):
Thomas, Hutin and Buffet, "Monte Carlo Information-Oriented Planning", ECAI 2020 (rho-POMCP). Paying
rho at a history node needs the node's belief, of which POMCP has only samples. The estimator here:

* the root, and every node at depth <= ``exact_depth`` (default 1; ``None``: all), carries its exact
  Bayes belief, pushed from its parent's through T and O(o | s', a) and conditioned on the episode
  not having ended, and pays rho exactly;
* a deeper node keeps a weighted bag of particles. When it is created, its bag is its parent's
  estimate (at most ``particles`` particles, systematically resampled) pushed through (a, o) the same
  way and normalised to the weight of one particle (rho-POMCP's propagation of more than one state at
  a time); each later visit adds the simulation's state with weight 1 (POMCP's B(h)). rho_a is
  evaluated at the bag's normalised distribution, which converges to the node's belief as the node is
  visited. A small bag over-estimates a convex rho (the max of an empirical mean), and the estimate
  moves as the bag grows, so values use rho-POMCP's last-value update: V(ha) = rho_a(B(h)) +
  [sum of sampled state rewards + gamma sum_o N(hao) V(hao)] / N(ha) and N(h) V(h) = (its rollout
  return) + sum_a N(ha) V(ha), recomputed along every simulated path so that each value uses the
  latest bags below it. With no belief reward this is exactly POMCP's running mean of returns;
* a rollout pays rho at a weighted particle set that starts as the new node's estimate (at most
  ``particles``) and is pushed through each rollout action and sampled observation
  (``rollout_belief="propagate"``, rho-POMCP's rollouts), or at the new node's estimate throughout
  (``"frozen"``, cheaper; for a static hidden state the belief is a martingale, so for a convex rho
  this under-estimates the rollout's belief rewards).

Actions whose belief-reward vectors are positive multiples of another action's (the seed
scenario's snapshots and ``stop``) share one group: a bag keeps sum_i w_i W_g[:, s_i] per group g,
so rho of every action costs O(V_g) per added particle.
"""

from __future__ import annotations

import bisect
import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from armsearch.errors import ConfigurationError, require_at_least, require_positive
from armsearch.planners.base import Decision
from armsearch.pomdp.errors import ArmsearchError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.search.offline import FormulationChoice, build_tabular
from armsearch.search.structured import SearchModel

#: Rollout policy: (state index, random generator) -> action index.
RolloutPolicy = Callable[[int, np.random.Generator], int]
#: How a rollout estimates the belief it pays rho at: pushed along the rollout, or frozen at the leaf.
RolloutBelief = Literal["propagate", "frozen"]

#: Default horizon: the depth at which gamma^depth falls below this (the paper's epsilon), capped.
HORIZON_EPSILON = 0.01
MAX_DEFAULT_DEPTH = 100
#: Uniform random numbers are drawn from the generator in blocks of this size.
_UNIFORM_BLOCK = 4096
#: A pushed particle set longer than this is merged (duplicate states summed).
_MERGE_ABOVE = 512
#: Cumulative observation tables up to this many entries are built up front, larger ones row by row.
_EAGER_TABLE_ENTRIES = 250_000
#: ``exact_depth=None``: deeper than any tree.
_EVERY_DEPTH = 1 << 30


def transition_row(model: TabularPOMDP, cache: dict[int, tuple[list[int], list[float]]], s: int, a: int
                   ) -> tuple[list[int], list[float]]:
    """The successors of ``s`` under ``a`` and their cumulative probabilities, as lists (cached by (a, s)):
    sampling is then one ``bisect`` on a uniform times the last cumulative value."""
    key = a * model.n_states + s
    row = cache.get(key)
    if row is None:
        t = model.transitions[a]
        lo, hi = t.indptr[s], t.indptr[s + 1]
        row = cache[key] = (t.indices[lo:hi].tolist(), np.cumsum(t.data[lo:hi]).tolist())
    return row


class PomcpError(ArmsearchError, ValueError):
    """POMCP cannot run as asked (bad budget or options, or a belief it cannot plan from)."""


class PomcpOptionError(PomcpError, ConfigurationError):
    """A bad POMCP / POUCT option (a :class:`PomcpError` and a :class:`~armsearch.errors.ConfigurationError`)."""


def check_budget(planner: str, simulations: int | None, time_s: float | None, max_depth: int | None) -> None:
    """A Monte Carlo tree search needs simulations >= 1 or time_s > 0 (or both), and max_depth >= 1."""
    if simulations is None and time_s is None:
        raise PomcpOptionError(f"{planner} needs a budget: give simulations=N, time_s=seconds, or both")
    require_at_least(planner, "simulations", simulations, 1, error=PomcpOptionError, none_means="time_s only")
    require_positive(planner, "time_s", time_s, error=PomcpOptionError, none_means="simulations only")
    require_at_least(planner, "max_depth", max_depth, 1, error=PomcpOptionError, none_means="from the discount")


# ---------------------------------------------------------------------------- belief-dependent rewards


class BeliefRewards:
    """rho_a(b) = max_v W_av . b of a rho-POMDP, with actions grouped by proportional vector sets.

    Group g has normalised vectors W_g (V_g, S); action a pays ``scale[a] * max_v W_g[v] . b`` with
    g = ``group_of_action[a]`` (-1: no belief reward).
    """

    def __init__(self, model: TabularPOMDP) -> None:
        n_a = model.n_actions
        self.group_of_action = np.full(n_a, -1, dtype=np.int64)
        self.scale_of_action = np.zeros(n_a)
        transposed: list[np.ndarray] = []  # W_g.T, (S, V_g), C-contiguous: a particle's row is contiguous
        by_key: dict[tuple[Any, ...], int] = {}
        for a, vectors in enumerate(model.belief_rewards or ()):
            if not len(vectors):
                continue
            scale = float(np.max(np.abs(vectors)))
            if scale == 0.0:
                continue
            fast_key = ("view", vectors.__array_interface__["data"][0], vectors.shape, vectors.strides)
            group = by_key.get(fast_key)
            if group is None:
                normalised = np.ascontiguousarray(vectors / scale)
                key = ("content", normalised.shape, hashlib.blake2b(normalised.tobytes(), digest_size=16).digest())
                group = by_key.get(key)
                if group is None:
                    group = len(transposed)
                    transposed.append(np.ascontiguousarray(normalised.T))
                    by_key[key] = group
                by_key[fast_key] = group
            self.group_of_action[a] = group
            self.scale_of_action[a] = scale
        self.transposed: tuple[np.ndarray, ...] = tuple(transposed)
        self._gather = np.where(self.group_of_action >= 0, self.group_of_action, len(transposed))

    @property
    def n_groups(self) -> int:
        return len(self.transposed)

    def action_values(self, group_values: np.ndarray) -> np.ndarray:
        """rho_a for every action (A,) from the per-group maxima (G,)."""
        return self.scale_of_action * np.append(group_values, 0.0)[self._gather]

    def group_values_of(self, states: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """max_v W_g[v] . b per group for the distribution of weighted particles (normalised here)."""
        total = float(np.sum(weights))
        if not total > 0:
            raise PomcpError("a particle set with no positive weight has no belief reward")
        return np.array([float(np.max(weights @ wt[states])) / total for wt in self.transposed])

    def group_values_at(self, belief: np.ndarray) -> np.ndarray:
        """max_v W_g[v] . b per group at a dense belief (S,)."""
        support = np.flatnonzero(belief)
        return self.group_values_of(support, belief[support])

    def rewards_of(self, states: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """rho_a of every action at the particles' distribution (unit weights by default), shape (A,)."""
        states = np.asarray(states, dtype=np.int64)
        w = np.ones(states.size) if weights is None else np.asarray(weights, dtype=float)
        return self.action_values(self.group_values_of(states, w))

    def rewards_at(self, belief: np.ndarray) -> np.ndarray:
        """rho_a of every action at a dense belief, shape (A,)."""
        return self.action_values(self.group_values_at(np.asarray(belief, dtype=float)))

    def bag(self) -> ParticleBag:
        return ParticleBag(self)


class ParticleBag:
    """A weighted multiset of states with running sums sum_i w_i W_g[:, s_i] for every group."""

    __slots__ = ("_rewards", "counts", "sums", "weight")

    def __init__(self, rewards: BeliefRewards) -> None:
        self._rewards = rewards
        self.counts: dict[int, float] = {}
        self.sums = [np.zeros(wt.shape[1]) for wt in rewards.transposed]
        self.weight = 0.0

    def add(self, state: int, weight: float = 1.0) -> None:
        self.counts[state] = self.counts.get(state, 0.0) + weight
        self.weight += weight
        for g, wt in enumerate(self._rewards.transposed):
            self.sums[g] += weight * wt[state]

    def add_many(self, states: np.ndarray, weights: np.ndarray) -> None:
        states, weights = _merged(states, weights)
        counts = self.counts
        for s, w in zip(states.tolist(), weights.tolist(), strict=True):
            counts[s] = counts.get(s, 0.0) + w
        self.weight += float(weights.sum())
        for g, wt in enumerate(self._rewards.transposed):
            self.sums[g] += weights @ wt[states]

    def particles(self) -> tuple[np.ndarray, np.ndarray]:
        """(states, weights) of the bag."""
        return (np.fromiter(self.counts.keys(), dtype=np.int64, count=len(self.counts)),
                np.fromiter(self.counts.values(), dtype=float, count=len(self.counts)))

    def group_values(self) -> np.ndarray:
        return np.array([float(s.max()) / self.weight for s in self.sums])

    def rewards(self) -> np.ndarray:
        """rho_a of every action at the bag's normalised distribution, shape (A,)."""
        return self._rewards.action_values(self.group_values())


def _merged(states: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same weighted particle set with duplicate states summed."""
    unique, inverse = np.unique(states, return_inverse=True)
    if unique.size == states.size:
        return states, weights
    return unique, np.bincount(inverse, weights=weights, minlength=unique.size)


# ---------------------------------------------------------------------------- the search tree


class _Node:
    """A history node h with its action statistics (float arrays over actions)."""

    __slots__ = (
        "action_visits",
        "bag",
        "belief",
        "child_total",
        "children",
        "depth",
        "explore",
        "q",
        "reward_sum",
        "rho",
        "rollout_value",
        "sum_child",
        "sum_reward",
        "total",
        "untried",
        "visits",
    )

    def __init__(self, n_actions: int, depth: int) -> None:
        self.depth = depth
        self.children: dict[tuple[int, int], _Node] = {}
        self.visits = 0                                  # N(h): returns through h (its rollout included)
        self.action_visits = np.zeros(n_actions)         # N(ha)
        self.reward_sum = np.zeros(n_actions)            # sum of sampled state rewards r after (h, a)
        self.child_total = np.zeros(n_actions)           # sum_o N(hao) V(hao)
        self.q = np.zeros(n_actions)                     # V(ha) without the belief reward
        self.explore = np.zeros(n_actions)               # 1 / sqrt(N(ha))
        self.sum_reward = 0.0
        self.sum_child = 0.0
        self.rollout_value = 0.0
        self.total = 0.0                                 # N(h) V(h)
        self.untried = n_actions
        self.rho: np.ndarray | None = None               # rho_a at this node's belief estimate, (A,)
        self.belief: tuple[np.ndarray, np.ndarray] | None = None  # exact (states, probabilities)
        self.bag: ParticleBag | None = None


@dataclass(frozen=True)
class PomcpStats:
    """What one :meth:`POMCP.search` did."""

    simulations: int
    tree_nodes: int
    max_depth_reached: int
    seconds: float
    action: int
    #: N(root, a) per action
    root_visits: np.ndarray
    #: V(root, a) per action (nan where unvisited)
    root_values: np.ndarray


class POMCP:
    """POMCP (with rho-POMCP bags for belief rewards) over a :class:`TabularPOMDP`.

    ``simulations`` and ``time_s`` bound each search (whichever ends first; ``simulations=None``
    means time only). ``max_depth`` counts steps from the root (default: the depth where gamma^d <
    0.01, at most 100). ``exploration`` is UCB's c (default: the range of one-step rewards,
    belief rewards included). ``rollout_policy(state, rng) -> action`` defaults to uniform random.
    For a rho model: nodes at depth <= ``exact_depth`` (``None``: every node) carry exact beliefs,
    deeper ones bags seeded with at most ``particles`` particles; rollouts carry at most ``particles``
    particles (``rollout_belief="propagate"``) or pay rho at the leaf's estimate (``"frozen"``).
    Deterministic given ``seed`` when the budget is simulations.
    """

    def __init__(self, model: TabularPOMDP, *, simulations: int | None = 1000, time_s: float | None = None,
                 max_depth: int | None = None, exploration: float | None = None,
                 rollout_policy: RolloutPolicy | None = None, exact_depth: int | None = 1,
                 rollout_belief: RolloutBelief = "propagate", particles: int = 128,
                 seed: int | np.random.Generator | None = 0) -> None:
        check_budget("POMCP", simulations, time_s, max_depth)
        if exploration is not None and not exploration >= 0:
            raise PomcpOptionError(f"POMCP: exploration must be >= 0, got {exploration}; give exploration >= 0 or "
                                   "None (the reward range)")
        if exact_depth is not None and exact_depth < 0:
            raise PomcpOptionError(f"POMCP: exact_depth must be >= 0, got {exact_depth}; give exact_depth >= 0 or "
                                   "None (every node)")
        if rollout_belief not in ("propagate", "frozen"):
            raise PomcpOptionError(f"POMCP: rollout_belief must be 'propagate' or 'frozen', got {rollout_belief!r}")
        require_at_least("POMCP", "particles", particles, 1, error=PomcpOptionError)
        self.model = model
        self.simulations = simulations
        self.time_s = time_s
        self.discount = float(model.discount)
        self.max_depth = int(max_depth) if max_depth is not None else default_max_depth(model.discount)
        self.exploration = float(exploration) if exploration is not None else reward_range(model)
        self.rollout_policy = rollout_policy
        self.exact_depth = _EVERY_DEPTH if exact_depth is None else int(exact_depth)
        self.rollout_belief = rollout_belief
        self.particles = int(particles)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self._uniforms: list[float] = []
        self._next_uniform = 0
        n_s, n_a = model.n_states, model.n_actions
        self._n_actions = n_a
        self._terminal = (np.zeros(n_s, dtype=bool) if model.terminal is None
                          else np.asarray(model.terminal, dtype=bool))
        self._terminal_list: list[bool] = self._terminal.tolist()
        self._rewards_list: list[list[float]] = model.rewards.tolist()
        self._outcome = model.outcome_rewards
        self.belief_rewards = BeliefRewards(model) if model.has_belief_rewards else None
        # successor tables: a deterministic action maps s -> successor[a][s]
        self._deterministic: list[np.ndarray | None] = []
        self._identity: list[bool] = []
        self._may_end: list[bool] = []  # some successor of the action is terminal
        for t in model.transitions:
            single = bool(np.all(np.diff(t.indptr) == 1)) and bool(np.allclose(t.data, 1.0))
            successors = t.indices[t.indptr[:-1]].astype(np.int64) if single else None
            self._deterministic.append(successors)
            self._identity.append(successors is not None and bool(np.array_equal(successors, np.arange(n_s))))
            self._may_end.append(bool(self._terminal[t.indices].any()))
        # O(o | s', a) per (a, o) as contiguous columns (the belief pushes gather them)
        self._observation_columns = np.ascontiguousarray(np.transpose(model.observation_probs, (0, 2, 1)))
        self._successor_lists: dict[int, list[int]] = {}
        self._transition_rows: dict[int, tuple[list[int], list[float]]] = {}
        eager = model.observation_probs.size <= _EAGER_TABLE_ENTRIES
        self._observation_table: list[list[list[float]]] | None = (
            np.cumsum(model.observation_probs, axis=2).tolist() if eager else None)
        self._observation_rows: dict[int, list[float]] = {}
        self._n_states = n_s
        self.root: _Node | None = None
        self.stats: PomcpStats | None = None
        self._nodes = 0
        self._deepest = 0

    # ------------------------------------------------------------------ random numbers
    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` from now on (drops the buffered uniforms drawn from the previous generator)."""
        self.rng = rng
        self._uniforms = []
        self._next_uniform = 0

    def _uniform(self) -> float:
        i = self._next_uniform
        if i >= len(self._uniforms):
            self._uniforms = self.rng.random(_UNIFORM_BLOCK).tolist()
            i = 0
        self._next_uniform = i + 1
        return self._uniforms[i]

    # ------------------------------------------------------------------ the generative model G
    def _next_state(self, s: int, a: int) -> int:
        successors = self._successor_lists.get(a)
        if successors is not None:
            return successors[s]
        if self._deterministic[a] is not None:
            successors = self._successor_lists[a] = self._deterministic[a].tolist()  # type: ignore[union-attr]
            return successors[s]
        states, cumulative = transition_row(self.model, self._transition_rows, s, a)
        return states[min(bisect.bisect_right(cumulative, self._uniform() * cumulative[-1]), len(states) - 1)]

    def _observation(self, s_next: int, a: int) -> int:
        if self._observation_table is not None:
            cumulative = self._observation_table[a][s_next]
        else:
            key = a * self._n_states + s_next
            cumulative = self._observation_rows.get(key)
            if cumulative is None:
                cumulative = np.cumsum(self.model.observation_probs[a, s_next]).tolist()
                self._observation_rows[key] = cumulative
        return min(bisect.bisect_right(cumulative, self._uniform() * cumulative[-1]), len(cumulative) - 1)

    def _step(self, s: int, a: int) -> tuple[int, int, float]:
        """(s', o, r) ~ G(s, a), r the state part of the reward."""
        s_next = self._next_state(s, a)
        o = self._observation(s_next, a)
        r = (float(self._outcome[a, s, s_next, o]) if self._outcome is not None else self._rewards_list[a][s])
        return s_next, o, r

    def push(self, states: np.ndarray, weights: np.ndarray, a: int, o: int) -> tuple[np.ndarray, np.ndarray]:
        """Weighted particles after action ``a`` and observation ``o``: pushed through T, weighted by
        O(o | s', a), terminal states dropped (unnormalised; duplicates may remain)."""
        successors = self._deterministic[a]
        if successors is not None:
            nxt, w = (states if self._identity[a] else successors[states]), weights
        else:
            block = self.model.transitions[a][states]
            nxt = block.indices.astype(np.int64)
            w = np.repeat(weights, np.diff(block.indptr)) * block.data
        w = w * self._observation_columns[a, o][nxt]
        if self._may_end[a]:
            keep = ~self._terminal[nxt]
            nxt, w = nxt[keep], w[keep]
        if nxt.size > _MERGE_ABOVE:
            nxt, w = _merged(nxt, w)
        return nxt, w

    # ------------------------------------------------------------------ Search
    def search(self, belief: np.ndarray) -> int:
        """The action to take at ``belief``: a state belief (S,) or an integer array of particles."""
        started = time.perf_counter()
        root_belief = self._root_belief(belief)
        support = np.flatnonzero(root_belief)
        cumulative = np.cumsum(root_belief[support])
        cumulative /= cumulative[-1]
        self._nodes, self._deepest = 1, 0
        root = self.root = _Node(self._n_actions, 0)
        if self.belief_rewards is not None:
            root.belief = (support, root_belief[support])
            root.rho = self.belief_rewards.action_values(self.belief_rewards.group_values_of(*root.belief))
        done = 0
        deadline = math.inf if self.time_s is None else started + self.time_s
        clock = time.perf_counter
        while (self.simulations is None or done < self.simulations) and (done == 0 or clock() < deadline):
            block = 256 if self.simulations is None else min(256, self.simulations - done)
            draws = support[np.minimum(np.searchsorted(cumulative, self.rng.random(block), side="right"),
                                       support.size - 1)].tolist()
            for s in draws:  # s ~ b (root sampling)
                self._simulate(s, root)
                done += 1
                if clock() >= deadline:
                    break
        values = self.root_values()
        visited = root.action_visits > 0
        action = int(np.flatnonzero(visited)[np.argmax(values[visited])])
        self.stats = PomcpStats(done, self._nodes, self._deepest, time.perf_counter() - started, action,
                                root.action_visits.astype(np.int64), values)
        return action

    def root_values(self) -> np.ndarray:
        """V(root, a) of the last search for every action (nan where unvisited)."""
        if self.root is None:
            raise PomcpError("no search has run yet")
        return self._q_values(self.root, nan_unvisited=True)

    def _root_belief(self, belief: np.ndarray) -> np.ndarray:
        b = np.asarray(belief)
        n_s = self._n_states
        if np.issubdtype(b.dtype, np.integer):
            if b.ndim != 1 or b.size == 0 or b.min() < 0 or b.max() >= n_s:
                raise PomcpError(f"POMCP: particles must be state indices in 0..{n_s - 1}")
            b = np.bincount(b, minlength=n_s).astype(float)
        else:
            b = b.astype(float)
        if b.shape != (n_s,) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise PomcpError(f"POMCP: a belief must be a finite, non-negative vector of {n_s} entries, "
                             f"got shape {b.shape}")
        b = np.where(self._terminal, 0.0, b)
        total = b.sum()
        if not total > 0:
            raise PomcpError("POMCP: the belief has no mass on a non-terminal state: the episode has ended")
        return b / total

    def _q_values(self, node: _Node, nan_unvisited: bool = False) -> np.ndarray:
        n = node.action_visits
        with np.errstate(invalid="ignore", divide="ignore"):
            q = (node.reward_sum + self.discount * node.child_total) / n
        if node.rho is not None:
            q = q + node.rho
        return np.where(n > 0, q, np.nan if nan_unvisited else 0.0)

    def _select(self, node: _Node) -> int:
        """UCB1 over the node's actions; untried actions first; ties broken uniformly at random."""
        if node.untried:
            untried = np.flatnonzero(node.action_visits == 0)
            return int(untried[int(self._uniform() * untried.size)])
        q = node.q if node.rho is None else node.q + node.rho
        if self.exploration > 0:
            q = q + (self.exploration * math.sqrt(math.log(node.visits))) * node.explore
        best = int(q.argmax())
        ties = np.flatnonzero(q == q[best])
        return best if ties.size == 1 else int(ties[int(self._uniform() * ties.size)])

    def _simulate(self, s: int, root: _Node) -> None:
        """Simulate(s, root, 0), unrolled: descend by UCB, roll out from the new leaf, back up."""
        path: list[tuple[_Node, int, float]] = []
        node = root
        leaf_delta = 0.0
        rho_model = self.belief_rewards is not None
        while True:
            a = self._select(node)
            s_next, o, r = self._step(s, a)
            path.append((node, a, r))
            depth = node.depth + 1
            if self._terminal_list[s_next] or depth >= self.max_depth:
                break
            child = node.children.get((a, o))
            if child is None:
                child = self._expand(node, a, o, s_next)
                node.children[(a, o)] = child
                leaf_delta = child.total = child.rollout_value = self._rollout(s_next, depth, child)
                child.visits = 1
                break
            if rho_model and child.bag is not None:
                child.bag.add(s_next)
                child.rho = child.bag.rewards()
            node, s = child, s_next
        self._deepest = max(self._deepest, len(path))
        delta = leaf_delta
        gamma = self.discount
        for node, a, r in reversed(path):
            n = node.action_visits[a] + 1.0
            if n == 1.0:
                node.untried -= 1
            node.action_visits[a] = n
            node.visits += 1
            reward_sum = node.reward_sum[a] + r
            node.reward_sum[a] = reward_sum
            child_total = node.child_total[a] + delta
            node.child_total[a] = child_total
            node.q[a] = (reward_sum + gamma * child_total) / n
            node.explore[a] = n ** -0.5
            node.sum_reward += r
            node.sum_child += delta
            old = node.total
            node.total = node.rollout_value + node.sum_reward + gamma * node.sum_child
            if node.rho is not None:
                node.total += float(node.rho @ node.action_visits)
            delta = node.total - old

    def _expand(self, parent: _Node, a: int, o: int, s_next: int) -> _Node:
        """A new node for history hao; for a rho model, its exact belief or its first bag."""
        self._nodes += 1
        child = _Node(self._n_actions, parent.depth + 1)
        rewards = self.belief_rewards
        if rewards is None:
            return child
        exact = parent.belief is not None and child.depth <= self.exact_depth
        states, weights = parent.belief if exact else self._particles_of(parent)  # type: ignore[misc]
        states, weights = self.push(states, weights, a, o)
        total = float(weights.sum())
        if exact and total > 0:
            states, weights = _merged(states, weights / total)
            child.belief = (states, weights)
            child.rho = rewards.action_values(rewards.group_values_of(states, weights))
            return child
        child.bag = rewards.bag()
        if total > 0:
            child.bag.add_many(states, weights / total)
        else:  # no particle of the parent explains o: start from the simulation's own state
            child.bag.add(s_next)
        child.rho = child.bag.rewards()
        return child

    def _rollout(self, s: int, depth: int, leaf: _Node) -> float:
        """Rollout(s, h, depth) with the rollout policy, from the new node ``leaf``.

        With belief rewards, rho is paid at a weighted particle set that starts as the leaf's belief
        estimate (at most ``particles`` particles, resampled) and is pushed through every
        rollout step (``rollout_belief="propagate"``), or at the leaf's estimate throughout ("frozen").
        """
        value, discount = 0.0, 1.0
        gamma, n_a = self.discount, self._n_actions
        policy = self.rollout_policy
        outcome = self._outcome
        rewards = self.belief_rewards
        propagate = rewards is not None and self.rollout_belief == "propagate"
        frozen = None if rewards is None or propagate else leaf.rho.tolist()  # type: ignore[union-attr]
        if propagate:
            states, weights = self._particles_of(leaf)
            groups, scales, tables = rewards.group_of_action, rewards.scale_of_action, rewards.transposed  # type: ignore[union-attr]
        while depth < self.max_depth:
            a = int(self._uniform() * n_a) if policy is None else int(policy(s, self.rng))
            s_next = self._next_state(s, a)
            o = self._observation(s_next, a) if (propagate or outcome is not None) else 0
            r = float(outcome[a, s, s_next, o]) if outcome is not None else self._rewards_list[a][s]
            if frozen is not None:
                r += frozen[a]
            elif propagate:
                g = groups[a]
                if g >= 0:  # weights are normalised
                    r += scales[a] * float((weights @ tables[g][states]).max())
            value += discount * r
            discount *= gamma
            depth += 1
            if self._terminal_list[s_next]:
                break
            if propagate:
                states, weights = self.push(states, weights, a, o)
                total = float(weights.sum())
                if total > 0:
                    weights = weights / total
                else:  # no particle explains o: continue from the simulation's own state
                    states, weights = np.array([s_next]), np.ones(1)
            s = s_next
        return value

    def _particles_of(self, node: _Node) -> tuple[np.ndarray, np.ndarray]:
        """The node's belief estimate as at most ``particles`` weighted particles (systematic resampling
        beyond that), normalised."""
        states, weights = node.belief if node.belief is not None else node.bag.particles()  # type: ignore[union-attr]
        if states.size <= self.particles:
            return states, weights / weights.sum()
        cumulative = np.cumsum(weights)
        picks = (self._uniform() + np.arange(self.particles)) * (cumulative[-1] / self.particles)
        chosen = np.minimum(np.searchsorted(cumulative, picks, side="right"), states.size - 1)
        states, weights = _merged(states[chosen], np.ones(chosen.size))
        return states, weights / weights.sum()


def default_max_depth(discount: float) -> int:
    """The depth where gamma^d < :data:`HORIZON_EPSILON`, at most :data:`MAX_DEFAULT_DEPTH`."""
    if discount >= 1.0:
        return MAX_DEFAULT_DEPTH
    if discount <= 0.0:
        return 1
    return max(1, min(MAX_DEFAULT_DEPTH, math.ceil(math.log(HORIZON_EPSILON) / math.log(discount))))


def reward_range(model: TabularPOMDP) -> float:
    """An upper bound of max - min of the one-step reward over states, actions and beliefs (at least 1e-6).

    A belief reward max_v W_av . b lies between max_v min_s W_av(s) and max W_av.
    """
    n_a = model.n_actions
    rewards = model.rewards if model.outcome_rewards is None else model.outcome_rewards.reshape(n_a, -1)
    low, high = rewards.min(axis=1), rewards.max(axis=1)
    for a, vectors in enumerate(model.belief_rewards or ()):
        if len(vectors):
            low[a] += float(vectors.min(axis=1).max())
            high[a] += float(vectors.max())
    return max(float(high.max() - low.min()), 1e-6)


# ---------------------------------------------------------------------------- the planner


class PomcpPlanner:
    """POMCP from the exact belief at every decision, on the scenario's tabular form (:func:`build_tabular`).

    ``PomcpPlanner(search, **options).plan(belief, pose)`` gives the next :class:`Decision`; ``stats``
    describes the last search. Options (all but ``formulation`` are :class:`POMCP`'s):

    * ``formulation``: the tabular form (``build_tabular``: camera in state or in action); default ``"auto"``.
    * ``simulations``: simulations per decision (None: time only); default 500.
    * ``time_s``: seconds per decision (None: simulations only); default None.
    * ``max_depth``: steps from the root (None: where gamma^d < 0.01, at most 100); default 25.
    * ``exploration``: UCB's c (None: the range of one-step rewards); default None.
    * ``rollout_policy``: ``(state, rng) -> action`` (None: uniform random); default None.
    * ``exact_depth``: nodes at this depth or less carry exact beliefs (None: every node); default 1.
    * ``rollout_belief``: ``"propagate"`` (push the rollout's particles) or ``"frozen"``; default
      ``"propagate"``.
    * ``particles``: most particles of a bag or a rollout; default 128.
    * ``seed``: seed of the generator (:meth:`reseed` replaces it: the Monte Carlo evaluation calls it
      before each episode; :meth:`reset` keeps it); default 0.
    """

    name = "pomcp"

    def __init__(self, search: SearchModel, *, formulation: FormulationChoice = "auto", simulations: int | None = 500,
                 time_s: float | None = None, max_depth: int | None = 25, exploration: float | None = None,
                 rollout_policy: RolloutPolicy | None = None, exact_depth: int | None = 1,
                 rollout_belief: RolloutBelief = "propagate", particles: int = 128, seed: int = 0) -> None:
        self.search = search
        self.tabular = build_tabular(search, formulation)
        self.pomcp = POMCP(self.tabular.pomdp, simulations=simulations, time_s=time_s, max_depth=max_depth,
                           exploration=exploration, rollout_policy=rollout_policy, exact_depth=exact_depth,
                           rollout_belief=rollout_belief, particles=particles, seed=seed)
        self._declares = search.reward_kind == "declare"

    def reseed(self, rng: np.random.Generator) -> None:
        self.pomcp.reseed(rng)

    def reset(self) -> None:
        """Nothing to forget: the tree is rebuilt at every decision (the generator is kept)."""

    @property
    def stats(self) -> PomcpStats | None:
        """Statistics of the last decision's search."""
        return self.pomcp.stats

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        action = self.pomcp.search(self.tabular.lift(belief, pose))
        return decision_of_action(self.tabular.viewpoint_of_action, self.tabular.declaration_of_action,
                                  action, self._declares)


def decision_of_action(viewpoint_of_action: np.ndarray, declaration_of_action: np.ndarray, action: int,
                       declares: bool) -> Decision:
    """The :class:`Decision` of a tabular action (as :class:`~armsearch.planners.policy.PolicyPlanner` maps it)."""
    viewpoint = int(viewpoint_of_action[action])
    if viewpoint >= 0:
        return Decision(viewpoint=viewpoint)
    return Decision(declaration=int(declaration_of_action[action]) if declares else None)


__all__ = ["POMCP", "BeliefRewards", "ParticleBag", "PomcpError", "PomcpOptionError", "PomcpPlanner", "PomcpStats",
           "decision_of_action", "default_max_depth", "reward_range"]
