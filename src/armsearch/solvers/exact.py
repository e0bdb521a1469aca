"""Exact value iteration for POMDPs by incremental pruning.

Cassandra, Littman and Zhang (1997), "Incremental Pruning: A Simple, Fast, Exact Method for Partially
Observable Markov Decision Processes", Proc. UAI-97, 54-61. Vector sets are purged with Lark's
linear-programming filter (White 1991, "A survey of solution techniques for the partially observed
Markov decision process", Annals of Operations Research 32; as used in Cassandra et al. 1997, sec. 4).

One dynamic-programming update of the set S of alpha vectors (the paper's DP-UPDATE):

    tau(alpha, a, z)(s) = R(s, a) / |Z| + gamma sum_s' T(s'|s,a) O(z|s',a) alpha(s')
    S^{a,z} = PURGE({tau(alpha, a, z) : alpha in S})
    S^a     = PURGE(... PURGE(PURGE(S^{a,z_1} (+) S^{a,z_2}) (+) S^{a,z_3}) ... (+) S^{a,z_|Z|})
    S'      = PURGE(U_a S^a)

with the cross sum A (+) B = {alpha + beta : alpha in A, beta in B}. PURGE first drops pointwise-dominated
vectors, then runs Lark's filter:

    FILTER(F):
        W = {BEST(x, F) : x a corner of the simplex (or a seed belief)}
        while F \\ W is not empty:
            phi = a vector of F \\ W
            x, delta = DOMINATE(phi, W)    # LP: max delta  s.t.  x.(phi - w) >= delta for all w in W,
                                           #     sum_s x(s) = 1, x >= 0
            if delta <= tolerance: F = F \\ {phi}
            else:                  W = W + {BEST(x, F \\ W)}   # lexicographic maximiser at the witness x
        return W

Here the LPs of all undecided vectors are solved at once (one block-diagonal HiGHS problem per batch),
and HiGHS is not trusted: a vector is dropped only when the LP's dual weights prove it rises at most
``tolerance`` above W, and a witness counts only when the rise at x, evaluated exactly, exceeds it.

Certified bounds. Write H for the exact Bellman operator and V_n for the value function of the n-th set.
Every PURGE reports a proven bound on the value it drops; summed along the update they give e_n with
H V_n - e_n <= V_{n+1} <= H V_n.

* Infinite horizon (gamma < 1). V_0 is the blind-policy values
  (:func:`~armsearch.solvers.qmdp_fib_blind.blind_policy`) and, with ``warm_start``, their point-based backups at
  the beliefs reachable from b0 (Pineau, Gordon and Thrun 2003). Every vector is then the value of a policy
  tree with blind leaves (or below it), so V_n <= V* everywhere and ``lower = V_n(b0)``; without the warm
  start V_0 <= H V_0 and the iterates also rise monotonically (up to the pruning loss e_n). With
  r = max(0, max_b [V_{n+1}(b) - V_n(b)]), found by one certified LP per vector, the monotonicity and the
  gamma-contraction of H give

      V* - V_{n+1} <= (gamma r + e_n) / (1 - gamma)      everywhere,

  so ``upper = min(FIB(b0), V_{n+1}(b0) + (gamma r + e_n) / (1 - gamma))``: the fast informed bound is an
  upper bound too, both are valid and the smaller is kept (the reported upper bound never rises). The
  run has converged when (gamma r + e_n) / (1 - gamma) <= epsilon / 2, i.e. the classical criterion
  r <= epsilon (1 - gamma) / (2 gamma) (Puterman 1994, thm. 6.3.1) with the pruning loss included, or when
  upper - lower <= the budget's precision, whichever comes first. Vectors rising less than
  epsilon (1 - gamma) / (8 (2 |Z| + 1)) above the others are pruned (epsilon-pruning): that keeps e_n below
  epsilon (1 - gamma) / 8, i.e. at most epsilon / 8 of the error, and stops near-duplicate vectors from
  multiplying through the cross sums.
* Finite horizon h (any gamma in [0, 1]), V_0 = 0 and only the tiny ``lp_tolerance`` prunes. After n <= h
  epochs V*_n - E_n <= V_n <= V*_n with E_n = e_n + gamma E_{n-1}, and because V*_{h-n} lies between the
  constants L = r_min sum_{k<h-n} gamma^k and U = r_max sum_{k<h-n} gamma^k,

      V_n(b0) + gamma^n L  <=  V*_h(b0)  <=  V_n(b0) + E_n + gamma^n U,

  which is exact (up to E_h, typically 0) once n = h and still a valid bracket when the budget ends early.
  The returned vectors are those of V_n; their actions are optimal for the first step of an n-step problem.

For a rho-POMDP (reward R_a . b + max_v B_{a,v} . b, Araya-Lopez, Buffet, Thomas and Charpillet 2010) the
reward stays piecewise linear and convex, and the update is still exact with one more cross sum per
action: S^a = PURGE(S^a (+) {B_{a,v}}_v).

The model's ``terminal`` mask is not used: the dynamics in T, O and R define the problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from armsearch.pomdp.belief import update_batch
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.solvers.backup import Backprojection, point_backup, prune_pointwise_dominated
from armsearch.solvers.base import (
    AnytimeClock,
    Budget,
    ProgressCallback,
    SolverOptionError,
    SolverResult,
    require_discounted,
)
from armsearch.solvers.qmdp_fib_blind import blind_policy, fib_values

#: A cross sum larger than this many numbers (vectors x states) is not built; the run stops instead.
MAX_CROSS_SUM_ENTRIES = 20_000_000
#: At most this many witness beliefs of the last epoch seed the filters of the next one.
MAX_SEEDS = 256
#: Work (vectors x vectors x states) of one vectorized chunk of the single-vector dominance bounds.
_CHUNK_ELEMENTS = 4_000_000
#: The point-based warm start: belief-tree depth and size, iteration cap, settling tolerance (relative),
#: and the share of the time budget it may use.
WARM_START_DEPTH = 8
WARM_START_BELIEFS = 300
WARM_START_ITERATIONS = 2000
WARM_START_TOLERANCE = 1e-10
WARM_START_TIME_SHARE = 0.1
#: Vectors handed to the pointwise pruning at once (the time budget is checked in between).
_POINTWISE_CHUNK = 1024
#: Constraint rows of one batched (block-diagonal) LP handed to HiGHS: HiGHS slows down on much larger
#: batches, and Python overhead dominates much smaller ones.
_LP_ROWS = 8192


class _Stop(Exception):  # noqa: N818 (internal control flow, never escapes this module)
    """Abandons the running epoch; the last completed one is returned."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Dominance:
    """Lark's LP for vectors ``phi`` (m, S) against a set ``W`` (K, S), one row per vector.

    ``witness`` is the LP's belief x (clipped onto the simplex), ``margin`` the exact value of
    x.phi - max_w x.w there (a proven lower bound on how far phi rises above W), and ``certified`` a
    proven upper bound on max_x [x.phi - max_w x.w] from the LP's dual. Neither proof depends on the LP
    being solved accurately: HiGHS only proposes x and the dual weights.
    """

    margin: np.ndarray
    witness: np.ndarray
    certified: np.ndarray


def _single_vector_bounds(vectors: np.ndarray, others: np.ndarray) -> np.ndarray:
    """min_w max_s (phi - w)(s) for each row phi of ``vectors``: the dual bound with lambda a unit vector."""
    out = np.empty(vectors.shape[0])
    rows = max(1, _CHUNK_ELEMENTS // max(1, others.shape[0] * others.shape[1]))
    for start in range(0, vectors.shape[0], rows):
        chunk = vectors[start:start + rows]
        out[start:start + rows] = (chunk[:, None, :] - others[None, :, :]).max(axis=2).min(axis=1)
    return out


def _lark_lps(phis: np.ndarray, others: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Solve the m independent LPs  max delta_i  s.t.  (w - phi_i).x_i + delta_i <= 0 (w in W),
    sum x_i = 1, x_i >= 0  as one block-diagonal HiGHS problem. Returns (x (m, S), dual weights (m, K))
    or (None, None) when HiGHS does not report an optimum."""
    m, n_states = phis.shape
    k = others.shape[0]
    width = n_states + 1
    blocks = np.concatenate([others[None, :, :] - phis[:, None, :], np.ones((m, k, 1))], axis=2)
    rows = np.broadcast_to(np.arange(m * k).reshape(m, k, 1), blocks.shape)
    first_column = np.arange(m)[:, None, None] * width
    cols = np.broadcast_to(first_column + np.arange(width)[None, None, :], blocks.shape)
    a_ub = sp.csr_array((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(m * k, m * width))
    eq_cols = (np.arange(m)[:, None] * width + np.arange(n_states)[None, :]).ravel()
    a_eq = sp.csr_array((np.ones(m * n_states), (np.repeat(np.arange(m), n_states), eq_cols)),
                        shape=(m, m * width))
    objective = np.zeros(m * width)
    objective[n_states::width] = -1.0
    lower = np.zeros(m * width)
    lower[n_states::width] = -np.inf
    bounds = np.column_stack([lower, np.full(m * width, np.inf)])
    result = linprog(objective, A_ub=a_ub, b_ub=np.zeros(m * k), A_eq=a_eq, b_eq=np.ones(m),
                     bounds=bounds, method="highs")
    if result.status != 0 or result.x is None:
        return None, None
    x = result.x.reshape(m, width)[:, :n_states]
    weights = -np.asarray(result.ineqlin.marginals, dtype=float).reshape(m, k)
    return x, weights


def dominate(phis: np.ndarray, others: np.ndarray, check: Callable[[], None] | None = None) -> Dominance:
    """Lark's LP (White 1991) for each row phi of ``phis`` (m, S) against ``others`` (K, S), K >= 1:

        max delta  s.t.  x.(phi - w) >= delta  for every w in others,  sum_s x(s) = 1,  x >= 0.

    Solved by HiGHS in batches (one block-diagonal problem). The proofs are then checked exactly: the
    witness margin is evaluated at x, and the dual weights lambda (a point of the simplex over ``others``)
    give x.phi - max_w x.w <= max_s (phi - lambda @ others)(s) for every belief x. ``check`` is called
    before every batch and may raise to abort.
    """
    phis = np.atleast_2d(np.asarray(phis, dtype=float))
    others = np.atleast_2d(np.asarray(others, dtype=float))
    m, n_states = phis.shape
    certified = _single_vector_bounds(phis, others)
    witness = np.full((m, n_states), 1.0 / n_states)
    rows = max(1, _LP_ROWS // others.shape[0])
    for start in range(0, m, rows):
        if check is not None:
            check()
        part = slice(start, min(m, start + rows))
        x, weights = _lark_lps(phis[part], others)
        if x is None:  # HiGHS gave no optimum for the batch: fall back to one LP per vector
            pieces = [_lark_lps(phis[i:i + 1], others) for i in range(part.start, part.stop)]
            if any(p[0] is None for p in pieces):
                continue  # keep the single-vector bounds and the uniform belief for this batch
            x = np.vstack([p[0] for p in pieces])
            weights = np.vstack([p[1] for p in pieces])
        x = np.clip(x, 0.0, None)
        totals = x.sum(axis=1, keepdims=True)
        witness[part] = np.where(totals > 0, x / np.where(totals > 0, totals, 1.0), 1.0 / n_states)
        weights = np.clip(weights, 0.0, None)
        sums = weights.sum(axis=1)
        usable = sums > 0
        if usable.any():
            combination = (weights[usable] / sums[usable, None]) @ others
            dual_bound = np.max(phis[part][usable] - combination, axis=1)
            idx = np.arange(part.start, part.stop)[usable]
            certified[idx] = np.minimum(certified[idx], dual_bound)
    margin = np.einsum("ms,ms->m", phis, witness) - (witness @ others.T).max(axis=1)
    return Dominance(margin, witness, certified)


def _best(vectors: np.ndarray, candidates: np.ndarray, beliefs: np.ndarray, tolerance: float) -> np.ndarray:
    """BEST(x, F) for each row x of ``beliefs``: the index (into ``vectors``) of the maximiser among
    ``candidates``, ties within ``tolerance`` broken by the lexicographically largest vector."""
    values = vectors[candidates] @ beliefs.T  # (C, B)
    top = values.max(axis=0)
    near = values >= top[None, :] - tolerance
    chosen = candidates[values.argmax(axis=0)]
    for column in np.flatnonzero(near.sum(axis=0) > 1):
        tied = candidates[near[:, column]]
        chosen[column] = tied[np.lexsort(vectors[tied].T[::-1])[-1]]
    return chosen


def _prune_pointwise(vectors: np.ndarray, tolerance: float, check: Callable[[], None] | None
                     ) -> tuple[np.ndarray, float]:
    """:func:`~armsearch.solvers.backup.prune_pointwise_dominated` in chunks (so ``check`` can stop a long
    run), taken in one global order of decreasing sums so that no kept vector is dropped later and the
    loss stays within ``tolerance``. Returns the kept rows and a proven bound on the value they lose."""
    n = vectors.shape[0]
    by_sum = np.argsort(-vectors.sum(axis=1), kind="stable")
    kept = np.empty(0, dtype=np.int64)
    for start in range(0, n, _POINTWISE_CHUNK):
        if check is not None and start:
            check()
        candidates = np.concatenate([kept, by_sum[start:start + _POINTWISE_CHUNK]])
        _, kept = prune_pointwise_dominated(vectors[candidates], candidates, tolerance=tolerance)
    kept = np.sort(kept)
    dropped = n - kept.size
    if dropped == 0:
        return kept, 0.0
    if dropped * kept.size * vectors.shape[1] > _CHUNK_ELEMENTS:
        return kept, tolerance  # each dropped vector lies within ``tolerance`` below a kept one
    missing = np.setdiff1d(np.arange(n), kept)
    return kept, max(0.0, float(_single_vector_bounds(vectors[missing], vectors[kept]).max()))


@dataclass
class PurgeResult:
    """The kept rows (indices into the input), the belief at which each was chosen, a proven bound on
    how much the kept set's value falls below the input's anywhere on the simplex, and LP work done."""

    indices: np.ndarray
    witnesses: np.ndarray
    loss: float
    lp_calls: int
    lp_rounds: int


def purge(vectors: np.ndarray, *, tolerance: float = 1e-9, seeds: np.ndarray | None = None,
          check: Callable[[], None] | None = None) -> PurgeResult:
    """PURGE(F): pointwise pruning, then Lark's filter; keeps the vectors maximal somewhere.

    The filter runs in rounds: every undecided vector gets its LP against the current W at once; those the
    dual proves at most ``tolerance`` (absolute) above W are dropped, and for every verified witness the
    lexicographic maximiser there joins W. A vector neither proven dominated nor given a verified witness
    (LP inaccuracy) is kept. ``seeds`` (B, S) are beliefs whose maximisers join W without an LP (the
    simplex corners always do). ``check`` is called before every batch of LPs and may raise to abort.
    """
    vectors = np.atleast_2d(np.asarray(vectors, dtype=float))
    n_states = vectors.shape[1]
    order, pointwise_loss = _prune_pointwise(vectors, tolerance, check)
    filter_loss = 0.0
    reduced = vectors[order]
    m = reduced.shape[0]
    beliefs = np.eye(n_states) if seeds is None else np.vstack([np.eye(n_states), seeds])
    in_w = np.zeros(m, dtype=bool)
    witness_of: dict[int, np.ndarray] = {}

    def join(indices: np.ndarray, at: np.ndarray) -> None:
        for index, belief in zip(indices.tolist(), at, strict=True):
            if not in_w[index]:
                in_w[index] = True
                witness_of[index] = belief

    join(_best(reduced, np.arange(m), beliefs, tolerance), beliefs)
    undecided = ~in_w
    lp_calls = rounds = 0
    while undecided.any():
        candidates = np.flatnonzero(undecided)
        result = dominate(reduced[candidates], reduced[in_w], check)
        lp_calls += candidates.size
        rounds += 1
        dropped = result.certified <= tolerance
        if dropped.any():
            filter_loss = max(filter_loss, float(result.certified[dropped].max()))
        undecided[candidates[dropped]] = False
        witnessed = ~dropped & (result.margin > tolerance)
        if witnessed.any():
            at = result.witness[witnessed]
            join(_best(reduced, np.flatnonzero(undecided), at, tolerance), at)
        unresolved = ~dropped & ~witnessed
        join(candidates[unresolved], result.witness[unresolved])
        undecided &= ~in_w
    kept = np.flatnonzero(in_w)
    witnesses = np.array([witness_of[int(k)] for k in kept])
    return PurgeResult(order[kept], witnesses, pointwise_loss + filter_loss, lp_calls, rounds)


def reachable_beliefs(model: TabularPOMDP, depth: int = WARM_START_DEPTH,
                      limit: int = WARM_START_BELIEFS) -> np.ndarray:
    """The corners, b0, and the distinct beliefs reachable from b0 in at most ``depth`` steps (at most
    ``limit`` of them, breadth first)."""
    found = [np.eye(model.n_states), model.initial_belief[None, :]]
    seen = {tuple(np.round(b, 9)) for b in np.vstack(found)}
    frontier = model.initial_belief[None, :]
    count = len(seen)
    for _ in range(depth):
        successors = []
        for a in range(model.n_actions):
            for z in range(model.n_observations):
                probabilities, posteriors = update_batch(model, frontier, a, z)
                successors.append(posteriors[probabilities > 1e-12])
        fresh = []
        for b in np.vstack(successors):
            key = tuple(np.round(b, 9))
            if key not in seen and count < limit:
                seen.add(key)
                fresh.append(b)
                count += 1
        if not fresh:
            break
        frontier = np.array(fresh)
        found.append(frontier)
    return np.vstack(found)


def _point_based_start(model: TabularPOMDP, alphas: np.ndarray, actions: np.ndarray, clock: AnytimeClock
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Point-based backups (Pineau, Gordon and Thrun 2003) of the blind vectors at the reachable beliefs,
    repeated until the values there settle. Every vector is still the value of a policy tree with blind
    leaves, so the set (kept together with the blind vectors) is a lower bound on V*; it only starts exact
    VI closer to the fixed point, which the exact epochs then reach and certify."""
    beliefs = reachable_beliefs(model)
    current, current_actions = alphas, actions
    previous = np.max(beliefs @ current.T, axis=1)
    scale = max(1.0, float(np.max(np.abs(alphas))))
    for _ in range(WARM_START_ITERATIONS):
        if clock.elapsed > WARM_START_TIME_SHARE * clock.budget.time_s:
            break
        backed_up, backed_actions, values = point_backup(model, beliefs, current)
        current, unique = np.unique(backed_up, axis=0, return_index=True)
        current_actions = backed_actions[unique]
        change = float(np.max(np.abs(values - previous)))
        previous = values
        if change <= WARM_START_TOLERANCE * scale:
            break
    return np.vstack([alphas, current]), np.concatenate([actions, current_actions])


def _reward_range(model: TabularPOMDP) -> tuple[float, float]:
    """Bounds on the immediate reward of any action at any belief (rho-POMDP rewards included)."""
    if not model.has_belief_rewards:
        return float(model.rewards.min()), float(model.rewards.max())
    lowest = min(float((model.rewards[a] + extra).min()) if len(extra) else float(model.rewards[a].min())
                 for a, extra in enumerate(model.belief_rewards or ()))
    return lowest, float(model.reward_upper.max())


def cross_sum(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """A (+) B = {alpha + beta}: a broadcast add, shape (|A| |B|, S)."""
    return (first[:, None, :] + second[None, :, :]).reshape(-1, first.shape[1])


@dataclass(frozen=True, kw_only=True)
class ExactValueIteration:
    """Exact value iteration with incremental pruning (Cassandra, Littman and Zhang 1997).

    ``horizon=None`` solves the discounted infinite-horizon problem (discount < 1) until the certified
    error is at most ``epsilon / 2`` at every belief (or the gap at b0 meets the budget's precision); an
    integer horizon runs that many exact backups from V = 0 (discount 1 allowed). ``lp_tolerance`` is
    relative to the vectors' scale max(1, max |alpha|). ``max_vectors`` caps every purged set: beyond it
    the run stops, marked interrupted, with the last completed epoch. ``warm_start`` starts the infinite
    horizon from point-based backups of the blind policies instead of the blind policies alone.
    Results carry the bracket of V*(b0) described in the module doc; ``stats["global_error"]`` is the
    certified sup-norm bound on V* - V (infinite horizon) or the accumulated pruning error E_n.
    """

    horizon: int | None = None
    epsilon: float = 1e-4
    lp_tolerance: float = 1e-9
    max_vectors: int | None = None
    warm_start: bool = True
    name: ClassVar[str] = "exact"

    def __post_init__(self) -> None:
        if self.horizon is not None and (isinstance(self.horizon, bool) or not isinstance(self.horizon, int)
                                         or self.horizon < 1):
            raise SolverOptionError(f"exact: horizon must be a positive integer, got {self.horizon!r}; give "
                                    "horizon >= 1 or None for the discounted infinite horizon")
        if not self.epsilon > 0:
            raise SolverOptionError(f"exact: epsilon must be positive, got {self.epsilon!r}; give epsilon > 0")
        if not self.lp_tolerance >= 0:
            raise SolverOptionError(f"exact: lp_tolerance must be >= 0, got {self.lp_tolerance!r}; give "
                                    "lp_tolerance >= 0")
        if self.max_vectors is not None and self.max_vectors < 1:
            raise SolverOptionError(f"exact: max_vectors must be positive, got {self.max_vectors!r}; give "
                                    "max_vectors >= 1 or None for no limit")

    # ------------------------------------------------------------------ one epoch
    def _tolerance(self, model: TabularPOMDP, vectors: np.ndarray) -> float:
        """The absolute pruning tolerance: ``lp_tolerance`` times the vectors' scale, and for the infinite
        horizon at least epsilon (1 - gamma) / (8 P), P = 2 |Z| + 1 the most purges an epoch's losses add
        up over, so that e_n <= epsilon (1 - gamma) / 8 (a share epsilon / 8 of the error, see the module
        doc)."""
        tolerance = self.lp_tolerance * max(1.0, float(np.max(np.abs(vectors))))
        if self.horizon is None:
            purges = 2 * model.n_observations + 1
            tolerance = max(tolerance, self.epsilon * (1.0 - model.discount) / (8 * purges))
        return tolerance

    def _purge(self, model: TabularPOMDP, vectors: np.ndarray, seeds: np.ndarray, check: Callable[[], None],
               counters: dict[str, float]) -> PurgeResult:
        result = purge(vectors, tolerance=self._tolerance(model, vectors), seeds=seeds, check=check)
        counters["lp_calls"] += result.lp_calls
        counters["lp_rounds"] += result.lp_rounds
        if self.max_vectors is not None and result.indices.size > self.max_vectors:
            raise _Stop("vectors")
        return result

    def _dp_update(self, model: TabularPOMDP, alphas: np.ndarray, seeds: np.ndarray,
                   check: Callable[[], None], counters: dict[str, float]
                   ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """DP-UPDATE(S): the new vectors, their actions, the proven pruning loss e_n, their witnesses."""
        gamma, n_z, n_s = model.discount, model.n_observations, model.n_states
        g = Backprojection.of(model, alphas).vectors  # (A, Z, S, K): g[a, z, s, k]
        per_action, losses = [], []
        for a in range(model.n_actions):
            loss_a = 0.0
            total: np.ndarray | None = None
            for z in range(n_z):
                tau = model.rewards[a][None, :] / n_z + gamma * g[a, z].T  # tau(alpha_k, a, z), (K, S)
                s_az = self._purge(model, tau, seeds, check, counters)  # S^{a,z}
                loss_a += s_az.loss
                if total is None:
                    total = tau[s_az.indices]
                    continue
                if total.shape[0] * s_az.indices.size * n_s > MAX_CROSS_SUM_ENTRIES:
                    raise _Stop("vectors")
                summed = cross_sum(total, tau[s_az.indices])
                pruned = self._purge(model, summed, seeds, check, counters)
                loss_a += pruned.loss
                total = summed[pruned.indices]
            assert total is not None
            extra = model.belief_rewards[a] if model.belief_rewards is not None else np.empty((0, n_s))
            if len(extra):  # rho-POMDP: S^a = PURGE(S^a (+) {the reward's max_v B_v part})
                summed = cross_sum(total, extra)
                pruned = self._purge(model, summed, seeds, check, counters)
                loss_a += pruned.loss
                total = summed[pruned.indices]
            per_action.append(total)
            losses.append(loss_a)
        union = np.vstack(per_action)
        actions = np.repeat(np.arange(model.n_actions), [v.shape[0] for v in per_action])
        final = self._purge(model, union, seeds, check, counters)  # S'
        return union[final.indices], actions[final.indices], max(losses) + final.loss, final.witnesses

    def _residual(self, new: np.ndarray, old: np.ndarray, check: Callable[[], None],
                  counters: dict[str, float]) -> float:
        """A proven bound r >= max(0, max_b [V_new(b) - V_old(b)]): the certified Lark LP of every new
        vector against the old set (those whose single-vector bound is already <= 0 need none)."""
        cheap = _single_vector_bounds(new, old)
        rising = np.flatnonzero(cheap > 0)
        if rising.size == 0:
            return 0.0
        counters["lp_calls"] += rising.size
        counters["lp_rounds"] += 1
        return max(0.0, float(dominate(new[rising], old, check).certified.max()))

    # ------------------------------------------------------------------ the anytime loop
    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        """Run DP updates until convergence (or the horizon), the budget, the vector cap, or Ctrl-C."""
        finite = self.horizon is not None
        if not finite:
            require_discounted(model, "exact value iteration without a horizon")
        clock = AnytimeClock(budget)
        r_min, r_max = _reward_range(model)
        base_seeds = np.vstack([model.initial_belief, np.full(model.n_states, 1.0 / model.n_states)])
        run = _Run(model, clock, progress, base_seeds, r_min, r_max)
        if finite:
            run.alphas, run.actions = np.zeros((1, model.n_states)), np.zeros(1, dtype=np.int64)
            run.global_error = 0.0  # E_n, the accumulated pruning error
        else:
            self._infinite_start(run)
        run.lower, run.upper = self._bracket(run, 0)
        try:
            clock.report(run.lower, run.upper, run.alphas.shape[0], progress)
            for n in ([] if clock.interrupted else clock.iterations()):
                if self._epoch(run, n):
                    break
        except KeyboardInterrupt:
            clock.interrupted = True
        return self._result(run)

    def _infinite_start(self, run: _Run) -> None:
        """The infinite-horizon start: the FIB bound on V*(b0), and the blind vectors (warm-started, purged)."""
        model = run.model
        run.fib_upper = float(np.max(fib_values(model) @ model.initial_belief))
        blind = blind_policy(model)
        run.alphas, run.actions = blind.alphas, blind.actions
        try:
            if self.warm_start:
                run.alphas, run.actions = _point_based_start(model, run.alphas, run.actions, run.clock)
            start = purge(run.alphas, tolerance=self._tolerance(model, run.alphas), check=run.check)
            run.alphas, run.actions = run.alphas[start.indices], run.actions[start.indices]
        except _Stop:
            pass  # out of time while pruning the start set: it is a valid lower bound unpruned
        except KeyboardInterrupt:
            run.clock.interrupted = True

    def _bracket(self, run: _Run, n: int) -> tuple[float, float]:
        """The certified bracket of V*(b0) (of V*_h(b0) with a horizon) after n epochs (module doc)."""
        gamma = run.model.discount
        value = float(np.max(run.alphas @ run.model.initial_belief))
        if self.horizon is not None:
            steps_left = self.horizon - n
            tail = steps_left if gamma == 1.0 else (1 - gamma**steps_left) / (1 - gamma)
            return value + gamma**n * run.r_min * tail, value + run.global_error + gamma**n * run.r_max * tail
        return value, min(run.upper, run.fib_upper, value + run.global_error)

    def _epoch(self, run: _Run, n: int) -> bool:
        """Epoch n: one DP update, its error bounds and bracket; whether the run stops here."""
        finite = self.horizon is not None
        model, gamma = run.model, run.model.discount
        try:
            new_alphas, new_actions, new_error, witnesses = self._dp_update(
                model, run.alphas, run.seeds, run.check, run.counters)
            new_residual = math.nan if finite else self._residual(new_alphas, run.alphas, run.check, run.counters)
        except _Stop as stop:
            run.stop_reason = stop.reason
            return True
        run.alphas, run.actions, run.error, run.residual, run.epochs = (new_alphas, new_actions, new_error,
                                                                        new_residual, n)
        run.seeds = np.vstack([run.base_seeds, witnesses[:MAX_SEEDS]])
        # finite: E_n = e_n + gamma E_{n-1}; infinite: |V* - V_n| <= (gamma r + e_n) / (1 - gamma)
        run.global_error = (run.error + gamma * run.global_error if finite
                            else (gamma * run.residual + run.error) / (1.0 - gamma))
        run.lower, run.upper = self._bracket(run, n)
        run.clock.report(run.lower, run.upper, run.alphas.shape[0], run.progress)
        if finite and n >= self.horizon:
            run.converged = True
            return True
        if not finite and (run.global_error <= self.epsilon / 2 or run.clock.converged(run.lower, run.upper)):
            run.converged = True
            return True
        return False

    def _result(self, run: _Run) -> SolverResult:
        stats = {
            "epochs": float(run.epochs),
            "vectors": float(run.alphas.shape[0]),
            "lp_calls": run.counters["lp_calls"],
            "lp_rounds": run.counters["lp_rounds"],
            "residual": run.residual,
            "prune_error": run.error,
            "global_error": run.global_error,
            "stopped_mid_epoch": float(bool(run.stop_reason)),
            "vector_limit_exceeded": float(run.stop_reason == "vectors"),
        }
        interrupted = run.clock.interrupted or run.stop_reason == "vectors"
        return SolverResult(self.name, AlphaVectorPolicy(run.alphas, run.actions), run.lower, run.upper,
                            run.clock.elapsed, run.epochs, converged=run.converged, interrupted=interrupted,
                            history=run.clock.history, stats=stats)


@dataclass(eq=False)
class _Run:
    """One run of :meth:`ExactValueIteration.solve`: its model, clock and counters, the current vectors, their
    certified errors and the bracket of V*(b0)."""

    model: TabularPOMDP
    clock: AnytimeClock
    progress: ProgressCallback | None
    base_seeds: np.ndarray  # b0 and the uniform belief, always among the purge seeds
    r_min: float
    r_max: float
    alphas: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    actions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    seeds: np.ndarray = field(init=False)  # the purge seeds: base_seeds and the last epoch's witnesses
    counters: dict[str, float] = field(default_factory=lambda: {"lp_calls": 0.0, "lp_rounds": 0.0})
    fib_upper: float = math.inf
    epochs: int = 0
    residual: float = math.nan
    error: float = 0.0
    global_error: float = math.inf
    stop_reason: str = ""
    converged: bool = False
    lower: float = math.nan
    upper: float = math.inf

    def __post_init__(self) -> None:
        self.seeds = self.base_seeds

    def check(self) -> None:
        """Raise :class:`_Stop` when the budget's time is up (the callback the purges poll)."""
        if self.clock.out_of_time():
            raise _Stop("time")
