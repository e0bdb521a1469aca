"""Point-based value iteration (PBVI) and Perseus.

* Pineau, Gordon and Thrun 2003, "Point-based value iteration: an anytime algorithm for POMDPs"
  (IJCAI). A belief set B starts at {b0}; the solver alternates H full point-based backups of B,
  Gamma <- {backup(b) : b in B}, with an expansion of B by stochastic simulation with explorative
  action (SSEA): for every b in B and every action a, sample s ~ b, s' ~ T(.|s,a), z ~ O(.|s',a),
  and add the successor b^{a,z} that lies farthest (L1) from B.
* Spaan and Vlassis 2005, "Perseus: randomized point-based value iteration for POMDPs" (JAIR 24).
  B is collected once by random exploration from b0. A backup stage builds V' from V:
      B~ <- B;  while B~ is not empty:
          pick b in B~ uniformly;  alpha <- backup(b)
          if alpha . b >= V(b): add alpha to V'  else: add argmax_{alpha' in V} alpha' . b to V'
          B~ <- {b in B : V'(b) < V(b)}
  so V'(b) >= V(b) on all of B, with typically far fewer backups than |B|.

Bounds on V*(b0). Both start from the blind-policy alpha vectors, each a lower bound on V*, and a
point backup of lower bounds is again one (alpha^b . b' <= (H V)(b') <= V*(b')), so ``lower`` =
max_alpha alpha . b0 is a valid lower bound; ``upper`` is the fast informed bound at b0 (Hauskrecht
2000), computed once. b0 is always in B, and a backup that would lower V at a point of B keeps that
point's old vector (Perseus' rule; for PBVI our safeguard), so ``lower`` never decreases.

The policy earns its bound. Replacing Gamma outright, as both papers do, can drop the vectors that
the new ones were built from; the greedy policy then acts on different vectors than those that
promised the value, and can loop far below V(b0) (RockSample[4,4]: V(b0) = 16.8, the policy earned
7.7). So each vector also records the vector it continues with after each observation (its links:
the backup's argmax), and an old vector stays while a kept vector links to it, directly or through
others. A link may move to a vector that dominates its target wherever the link matters, and vectors
dominated pointwise are merged into their dominator; neither breaks the invariant
    alpha_k <= R_a + gamma sum_z M_{a,z} alpha_{links[k, z]}   (pointwise, M_{a,z} = T_a diag(O_{a,z})),
which gives V <= T_pi V for the policy pi that acts as its best vector says, hence V <= V^pi <= V*:
the returned AlphaVectorPolicy earns at least ``lower``. The price is a vector set that can grow
beyond |B| (it is a policy graph, as in Hansen 1998's policy iteration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.distance import cdist

from armsearch.errors import require_at_least
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.solvers.backup import Backprojection, point_backup_links
from armsearch.solvers.base import (
    AnytimeClock,
    Budget,
    ProgressCallback,
    SolverOptionError,
    SolverResult,
    require_discounted,
)
from armsearch.solvers.policy_value import ModelSampler, update_rows
from armsearch.solvers.qmdp_fib_blind import blind_policy, fib_values

#: Beliefs are the same point when they agree after rounding to this many decimals.
BELIEF_DECIMALS = 9
#: An expansion adds a successor only if it is at least this far (L1) from every belief in B.
MIN_NEW_DISTANCE = 1e-6
#: Perseus' random walks run at least this many walkers per round.
MIN_WALKERS = 8
#: An expansion that finds nothing new is retried this many times before B counts as saturated.
EXPANSION_ATTEMPTS = 5
#: A full backup that raises no value on B by more than this (times max|R| / (1 - gamma), at least 1)
#: means the point-based value function has converged on B; with B saturated the solver stops.
STALL_TOLERANCE = 1e-9
#: Vectors within this (times max|alpha|, at least 1) of dominating another pointwise count as dominating.
DOMINANCE_TOLERANCE = 1e-12
#: At most this many floats in the (n, A, Z, K) score array of one batched backup.
_BACKUP_FLOATS = 4_000_000


# ---------------------------------------------------------------------------------------- shared pieces
def _belief_key(belief: np.ndarray) -> bytes:
    return (np.round(belief, BELIEF_DECIMALS) + 0.0).tobytes()


def _unique_rows(beliefs: np.ndarray) -> np.ndarray:
    """``beliefs`` without repeats (equal after rounding), first occurrences kept, in order."""
    _, first = np.unique(np.round(beliefs, BELIEF_DECIMALS) + 0.0, axis=0, return_index=True)
    return beliefs[np.sort(first)]


def _stall_tolerance(model: TabularPOMDP) -> float:
    scale = float(np.max(np.abs(model.rewards))) / (1.0 - model.discount)
    return STALL_TOLERANCE * max(1.0, scale)


def _start(model: TabularPOMDP, solver: str) -> tuple[PolicyGraph, float]:
    """The blind-policy lower bound to start from and the FIB upper bound at b0."""
    require_discounted(model, solver)
    upper = float(np.max(fib_values(model) @ model.initial_belief))
    return PolicyGraph.blind(model), upper


@dataclass(frozen=True, eq=False)
class PolicyGraph:
    """Alpha vectors (K, S) with their actions (K,) and links (K, Z): after action ``actions[k]`` and
    observation z, vector k continues with vector ``links[k, z]`` (one that was, or dominates, the
    argmax of its backup). The invariant alpha_k <= R_a + gamma sum_z M_{a,z} alpha_{links[k, z]} makes the
    greedy policy earn at least max_k alpha_k . b from every belief b."""

    alphas: np.ndarray
    actions: np.ndarray
    links: np.ndarray

    @classmethod
    def blind(cls, model: TabularPOMDP) -> PolicyGraph:
        """The blind policies: each vector is a fixed point alpha = R_a + gamma T_a alpha, linked
        to itself."""
        blind = blind_policy(model)
        k = len(blind)
        links = np.tile(np.arange(k)[:, None], (1, model.n_observations))
        return _merge_dominated(blind.alphas, blind.actions, links, np.ones(k, dtype=bool))

    @cached_property
    def policy(self) -> AlphaVectorPolicy:
        return AlphaVectorPolicy(self.alphas, self.actions)

    def __len__(self) -> int:
        return int(self.alphas.shape[0])

    def successor(self, model: TabularPOMDP, vectors: np.ndarray, actions: np.ndarray, links: np.ndarray,
                  kept: np.ndarray) -> PolicyGraph:
        """The next set: new ``vectors`` (with their ``actions`` and ``links`` into this set), the
        old vectors ``kept`` (indices), everything those link to, transitively, and nothing else.

        Before that, a link to an old vector moves to a new vector that dominates it wherever the
        link can matter (the states s' that action a can reach and in which z can be observed), and
        afterwards vectors dominated pointwise by another are merged into it: both keep the
        invariant and let old vectors go."""
        n_old, n_new = len(self), len(vectors)
        alphas = np.vstack([self.alphas, vectors])
        tags = np.concatenate([self.actions, actions])
        successors = np.vstack([self.links, links])
        if n_new:
            successors = _relink(model, alphas, tags, successors, n_old)
        reached = np.zeros(n_old + n_new, dtype=bool)
        reached[kept] = True
        reached[n_old:] = True
        frontier = reached.copy()
        while frontier.any():
            following = np.zeros_like(reached)
            following[successors[frontier].ravel()] = True
            frontier = following & ~reached
            reached |= following
        keep = np.flatnonzero(reached)
        renumber = np.full(n_old + n_new, -1, dtype=np.int64)
        renumber[keep] = np.arange(keep.size)
        return _merge_dominated(alphas[keep], tags[keep], renumber[successors[keep]], keep >= n_old)


def _link_supports(model: TabularPOMDP) -> np.ndarray:
    """(A, Z, S) mask of the states s' where a link after (a, z) can matter: T(s'|s,a) > 0 for some s
    and O(z|s',a) > 0."""
    reachable = np.stack([np.asarray(abs(t).sum(axis=0)).ravel() > 0 for t in model.transitions])  # (A, S)
    return reachable[:, None, :] & (np.transpose(model.observation_probs, (0, 2, 1)) > 0)


def _relink(model: TabularPOMDP, alphas: np.ndarray, actions: np.ndarray, links: np.ndarray,
            first_new: int) -> np.ndarray:
    """Move links to old vectors onto the new vector (index >= first_new) of largest sum that
    dominates the old one on the link's support, where there is one."""
    links = links.copy()
    supports = _link_supports(model)
    new = alphas[first_new:]
    tolerance = DOMINANCE_TOLERANCE * max(1.0, float(np.max(np.abs(alphas))))
    points_to_old = links < first_new
    for a in range(model.n_actions):
        rows = np.flatnonzero(actions == a)
        for z in range(model.n_observations):
            referring = rows[points_to_old[rows, z]]
            states = supports[a, z]
            if referring.size == 0 or not states.any():
                continue
            targets = np.unique(links[referring, z])
            candidates = new[:, states]
            dominated = _dominated_by(alphas[targets][:, states], candidates, tolerance)  # (targets, new)
            worth = np.where(dominated, candidates.sum(axis=1)[None, :], -np.inf)
            best = worth.argmax(axis=1)
            replacement = np.where(dominated.any(axis=1), first_new + best, targets)
            links[referring, z] = replacement[np.searchsorted(targets, links[referring, z])]
    return links


def _dominated_by(candidates: np.ndarray, pool: np.ndarray, tolerance: float) -> np.ndarray:
    """(m, K) mask: pool[k] >= candidates[j] - tolerance in every state."""
    result = np.empty((len(candidates), len(pool)), dtype=bool)
    chunk = max(1, _BACKUP_FLOATS // max(1, pool.size))
    for start in range(0, len(candidates), chunk):
        block = candidates[start:start + chunk]
        result[start:start + chunk] = np.all(pool[None, :, :] >= block[:, None, :] - tolerance, axis=2)
    return result


def _merge_dominated(alphas: np.ndarray, actions: np.ndarray, links: np.ndarray,
                     is_new: np.ndarray) -> PolicyGraph:
    """Drop each vector that another dominates pointwise (to within a rounding tolerance), pointing
    links at the dominating vector instead. The old vectors are already mutually undominated, so
    only pairs with a new vector are compared."""
    k = len(alphas)
    tolerance = DOMINANCE_TOLERANCE * max(1.0, float(np.max(np.abs(alphas))))
    # A strict order (sum, then index) decides which of two near-equal vectors dominates: no cycles.
    key = np.lexsort((-np.arange(k), alphas.sum(axis=1)))
    rank = np.empty(k, dtype=np.int64)
    rank[key] = np.arange(k)
    representative = np.arange(k)
    best_rank = rank.copy()
    new = np.flatnonzero(is_new)
    old = np.flatnonzero(~is_new)
    # dominators of new vectors, among all vectors
    mask = _dominated_by(alphas[new], alphas, tolerance) & (rank[None, :] > rank[new][:, None])
    candidate_rank = np.where(mask, rank[None, :], -1).max(axis=1)
    better = candidate_rank > best_rank[new]
    best_rank[new[better]] = candidate_rank[better]
    # dominators of old vectors, among the new ones
    if old.size and new.size:
        mask = _dominated_by(alphas[old], alphas[new], tolerance) & (rank[new][None, :] > rank[old][:, None])
        candidate_rank = np.where(mask, rank[new][None, :], -1).max(axis=1)
        better = candidate_rank > best_rank[old]
        best_rank[old[better]] = candidate_rank[better]
    representative = key[best_rank]
    while True:  # follow chains to an undominated vector (ranks strictly increase)
        following = representative[representative]
        if np.array_equal(following, representative):
            break
        representative = following
    keep = np.flatnonzero(representative == np.arange(k))
    renumber = np.full(k, -1, dtype=np.int64)
    renumber[keep] = np.arange(keep.size)
    return PolicyGraph(alphas[keep], actions[keep], renumber[representative[links[keep]]])


def backup_all(model: TabularPOMDP, beliefs: np.ndarray, graph: PolicyGraph,
               clock: AnytimeClock | None = None) -> tuple[PolicyGraph, float]:
    """One PBVI backup of every belief in ``beliefs``: Gamma' = {backup(b) : b in B} (plus the
    vectors these link to).

    Where a backed-up vector would be worse at its own belief than the current value, that belief
    keeps its current best vector. If ``clock`` runs out of time part-way, the finished part is
    added to the current set. Returns the new set and the largest gain in value over B.
    """
    alphas = graph.alphas
    scores = beliefs @ alphas.T
    old_best = scores.argmax(axis=1)
    old_values = scores[np.arange(len(beliefs)), old_best]
    projection = Backprojection.of(model, alphas)
    n = len(beliefs)
    per_belief = model.n_actions * model.n_observations * max(len(alphas), model.n_states)
    chunk = max(1, _BACKUP_FLOATS // per_belief)
    new_alphas = np.empty_like(beliefs)
    new_actions = np.empty(n, dtype=np.int64)
    new_values = np.empty(n)
    new_links = np.empty((n, model.n_observations), dtype=np.int64)
    done = 0
    while done < n:
        if done and clock is not None and clock.out_of_time():
            break
        rows = slice(done, min(n, done + chunk))
        new_alphas[rows], new_actions[rows], new_values[rows], new_links[rows] = point_backup_links(
            model, beliefs[rows], alphas, projection)
        done = rows.stop
    improved = new_values[:done] >= old_values[:done]
    kept = old_best[:done][~improved] if done == n else np.arange(len(graph))  # partial: keep all
    gain = float(np.max(np.maximum(new_values[:done], old_values[:done]) - old_values[:done]))
    return graph.successor(model, new_alphas[:done][improved], new_actions[:done][improved],
                           new_links[:done][improved], kept), gain


def _result(name: str, model: TabularPOMDP, graph: PolicyGraph, upper: float, clock: AnytimeClock,
            stats: dict[str, float]) -> SolverResult:
    policy = graph.policy
    lower = policy.value(model.initial_belief)
    return SolverResult(name, policy, lower, upper, clock.elapsed, clock.iteration,
                        converged=clock.converged(lower, upper), interrupted=clock.interrupted,
                        history=clock.history, stats=stats | {"alphas": float(len(policy))})


# ---------------------------------------------------------------------------------------- PBVI
class PBVISolver:
    """PBVI (Pineau, Gordon and Thrun 2003): full backups of a growing belief set.

    ``max_beliefs`` caps |B|; ``backups_per_expansion`` is H, the backups between expansions;
    ``seed`` seeds the expansion's sampling. One iteration (one Progress report) is one full backup.
    """

    name = "pbvi"

    def __init__(self, *, max_beliefs: int = 500, backups_per_expansion: int = 10, seed: int = 0) -> None:
        require_at_least("pbvi", "max_beliefs", max_beliefs, 1, error=SolverOptionError)
        require_at_least("pbvi", "backups_per_expansion", backups_per_expansion, 1, error=SolverOptionError)
        self.max_beliefs = max_beliefs
        self.backups_per_expansion = backups_per_expansion
        self.seed = seed

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        clock = AnytimeClock(budget)
        graph, upper = _start(model, "PBVI")
        rng = np.random.default_rng(self.seed)
        sampler = ModelSampler(model)
        beliefs = model.initial_belief[None, :].copy()
        b0 = model.initial_belief
        tolerance = _stall_tolerance(model)
        saturated = stalled = False
        clock.report(graph.policy.value(b0), upper, len(graph), progress)
        try:
            for iteration in clock.iterations():
                graph, gain = backup_all(model, beliefs, graph, clock)
                lower = graph.policy.value(b0)
                clock.report(lower, upper, len(graph), progress)
                if clock.converged(lower, upper):
                    break
                if saturated and gain <= tolerance:
                    stalled = True
                    break
                if iteration % self.backups_per_expansion == 0:
                    for _ in range(EXPANSION_ATTEMPTS):
                        added = expand_beliefs(model, sampler, beliefs, rng, self.max_beliefs - len(beliefs))
                        if len(added) or len(beliefs) >= self.max_beliefs:
                            break
                    saturated = len(added) == 0
                    beliefs = np.vstack([beliefs, added])
        except KeyboardInterrupt:
            clock.interrupted = True
        return _result(self.name, model, graph, upper, clock,
                       {"beliefs": float(len(beliefs)), "stalled": float(stalled)})


def expand_beliefs(model: TabularPOMDP, sampler: ModelSampler, beliefs: np.ndarray, rng: np.random.Generator,
                   room: int) -> np.ndarray:
    """PBVI's SSEA expansion: up to ``room`` new beliefs, one per b in B at most, farthest first.

    For every b and every action a one successor b^{a,z} is sampled (s ~ b, s' ~ T, z ~ O); the
    successor of b farthest in L1 from B is kept if it is at least MIN_NEW_DISTANCE away.
    """
    n, n_a, n_s = len(beliefs), model.n_actions, model.n_states
    if room <= 0:
        return np.zeros((0, n_s))
    repeated = np.repeat(beliefs, n_a, axis=0)  # row i * A + a: belief i, action a
    actions = np.tile(np.arange(n_a), n)
    states = sampler.states(repeated, rng)
    next_states = sampler.next_states(states, actions, rng)
    observations = sampler.observations(actions, next_states, rng)
    candidates = update_rows(model, repeated, actions, observations)
    distance = cdist(candidates, beliefs, "cityblock").min(axis=1).reshape(n, n_a)
    best = distance.argmax(axis=1)
    farthest = distance[np.arange(n), best]
    chosen = candidates.reshape(n, n_a, n_s)[np.arange(n), best]
    keep = farthest >= MIN_NEW_DISTANCE
    order = np.argsort(-farthest[keep], kind="stable")
    return _unique_rows(chosen[keep][order])[:room]


# ---------------------------------------------------------------------------------------- Perseus
def collect_beliefs(model: TabularPOMDP, sampler: ModelSampler, count: int, horizon: int,
                    rng: np.random.Generator, clock: AnytimeClock | None = None) -> np.ndarray:
    """Up to ``count`` distinct beliefs, b0 first, from random walks of ``horizon`` steps from b0.

    Walkers run in lockstep with uniformly random actions; rounds of walks repeat until ``count``
    distinct beliefs are found or three rounds in a row find nothing new (or time runs out).
    """
    b0 = model.initial_belief
    found = [b0]
    seen = {_belief_key(b0)}
    fruitless = 0
    while len(found) < count and fruitless < 3 and not (clock is not None and clock.out_of_time()):
        walkers = max(MIN_WALKERS, math.ceil((count - len(found)) / horizon))
        current = np.tile(b0, (walkers, 1))
        states = sampler.initial_states(b0, walkers, rng)
        before = len(found)
        for _ in range(horizon):
            actions = rng.integers(model.n_actions, size=walkers)
            next_states = sampler.next_states(states, actions, rng)
            observations = sampler.observations(actions, next_states, rng)
            current = update_rows(model, current, actions, observations)
            states = next_states
            for belief in current:
                key = _belief_key(belief)
                if key not in seen and len(found) < count:
                    seen.add(key)
                    found.append(belief)
        fruitless = fruitless + 1 if len(found) == before else 0
    return np.array(found)


def perseus_stage(model: TabularPOMDP, beliefs: np.ndarray, graph: PolicyGraph, rng: np.random.Generator,
                  clock: AnytimeClock | None = None) -> tuple[PolicyGraph, float, int]:
    """One randomized Perseus backup stage over ``beliefs``.

    Returns the new set, the largest gain in value over B and the number of backups done. If
    ``clock`` runs out of time mid-stage, the new vectors are added to the current set.
    """
    alphas = graph.alphas
    scores = beliefs @ alphas.T
    old_best = scores.argmax(axis=1)
    old_values = scores[np.arange(len(beliefs)), old_best]
    projection = Backprojection.of(model, alphas)
    new_values = np.full(len(beliefs), -np.inf)
    pending = np.ones(len(beliefs), dtype=bool)  # B~: not yet improved
    vectors: list[np.ndarray] = []
    actions: list[int] = []
    links: list[np.ndarray] = []
    kept: list[int] = []
    backups = 0
    while pending.any():
        if backups and clock is not None and clock.out_of_time():
            break
        i = int(rng.choice(np.flatnonzero(pending)))
        alpha, action, value, link = point_backup_links(model, beliefs[i:i + 1], alphas, projection)
        backups += 1
        if value[0] >= old_values[i]:
            vectors.append(alpha[0])
            actions.append(int(action[0]))
            links.append(link[0])
            new_values = np.maximum(new_values, beliefs @ alpha[0])
        else:
            kept.append(int(old_best[i]))
            new_values = np.maximum(new_values, scores[:, old_best[i]])
        pending[i] = False  # b_i is done even if rounding puts alpha . b_i a hair below V(b_i)
        pending &= new_values < old_values
    if pending.any():  # partial stage: keep every old vector
        kept = list(range(len(graph)))
    successor = graph.successor(model, np.array(vectors).reshape(-1, model.n_states),
                                np.array(actions, dtype=np.int64),
                                np.array(links, dtype=np.int64).reshape(-1, model.n_observations),
                                np.array(kept, dtype=np.int64))
    gain = float(np.max(new_values - old_values, initial=0.0))
    return successor, gain, backups


class PerseusSolver:
    """Perseus (Spaan and Vlassis 2005): randomized backup stages over a fixed explored belief set.

    ``n_beliefs`` beliefs are collected by random walks of ``horizon`` steps from b0 (``seed`` seeds
    both the walks and the order of backups). One iteration (one Progress report) is one stage.
    """

    name = "perseus"

    def __init__(self, *, n_beliefs: int = 1000, horizon: int = 50, seed: int = 0) -> None:
        require_at_least("perseus", "n_beliefs", n_beliefs, 1, error=SolverOptionError)
        require_at_least("perseus", "horizon", horizon, 1, error=SolverOptionError)
        self.n_beliefs = n_beliefs
        self.horizon = horizon
        self.seed = seed

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        clock = AnytimeClock(budget)
        graph, upper = _start(model, "Perseus")
        rng = np.random.default_rng(self.seed)
        b0 = model.initial_belief
        beliefs = b0[None, :].copy()
        tolerance = _stall_tolerance(model)
        backups = 0
        stalled = False
        clock.report(graph.policy.value(b0), upper, len(graph), progress)
        try:
            beliefs = collect_beliefs(model, ModelSampler(model), self.n_beliefs, self.horizon, rng, clock)
            for _ in clock.iterations():
                graph, gain, done = perseus_stage(model, beliefs, graph, rng, clock)
                backups += done
                if gain <= tolerance and not clock.out_of_time():
                    # A stage proves nothing about beliefs it did not back up: check with a full backup.
                    graph, gain = backup_all(model, beliefs, graph, clock)
                    backups += len(beliefs)
                    stalled = gain <= tolerance
                lower = graph.policy.value(b0)
                clock.report(lower, upper, len(graph), progress)
                if clock.converged(lower, upper) or stalled:
                    break
        except KeyboardInterrupt:
            clock.interrupted = True
        return _result(self.name, model, graph, upper, clock,
                       {"beliefs": float(len(beliefs)), "backups": float(backups), "stalled": float(stalled)})
