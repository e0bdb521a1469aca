"""The sawtooth upper bound on V*: corner values plus a growing set of (belief, value) points.

Hauskrecht (2000), "Value-function approximations for partially observable Markov decision
processes" (JAIR 13), and Smith and Simmons (2005), "Point-based POMDP algorithms: improved
analysis and implementation" (HSVI2), section 4: with corner values c (an upper bound at each
deterministic belief) and points (b_i, v_i) with v_i >= V*(b_i),

    U(b) = c . b + min(0, min_i (v_i - c . b_i) * min_{s: b_i(s) > 0} b(s) / b_i(s))

is an upper bound on the convex V*: each term is the value at b of the largest convex function through
the corners and one point. Points are only added where they lower the bound, and points that the
others already imply are pruned, so the set grows with the information it carries.

Evaluation is a branch and bound over the points (a cheap bound from each point's largest entries
decides which ratios to compute exactly), or, where nearly every pair would be computed anyway, one
dense pass. Every point carries a stamp, so a caller that remembers earlier values brings them up to
date at the cost of the points added since (:meth:`SawtoothUpperBound.values_since`). The corners come
from :func:`fib_corners`.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.model import TabularPOMDP
from armsearch.solvers.base import require_discounted
from armsearch.solvers.qmdp_fib_blind import FIXED_POINT_TOLERANCE, MAX_FIXED_POINT_ITERATIONS

#: A belief whose largest entry is this close to 1 counts as a corner.
CORNER_TOLERANCE = 1e-9
#: A new value must lower the bound by more than this (relative to the value scale) to be stored.
IMPROVEMENT_TOLERANCE = 1e-10
#: How many of a point's largest entries give the cheap bound on its sawtooth term.
_TOP_ENTRIES = 3
#: Work (query x point x state) handled in one vectorized chunk of :meth:`SawtoothUpperBound.values`.
_CHUNK_ELEMENTS = 250_000
#: Above this fraction of pairs surviving the cheap bound, every pair is computed densely (no gathers);
#: the branch and bound still runs one call in DENSE_RECHECK to measure the fraction.
DENSE_SURVIVAL = 0.6
#: fib_corners iterates with dense arrays when A * Z * S^2 is at most this.
DENSE_FIB = 1_000_000
DENSE_RECHECK = 16
#: Queries of at most this many (query x point x state) elements are always computed densely.
SMALL_DENSE = 4096


def fib_corners(model: TabularPOMDP) -> np.ndarray:
    """max_a Q_FIB(s, a) for every state: the values of :func:`armsearch.solvers.qmdp_fib_blind.fib_values`, by
    the same iteration from QMDP and the same stopping rule, with every action and observation in one
    sparse product per step (much faster when gamma is near 1 and the fixed point takes many steps).

    Both iterations start above their fixed point and their operators are monotone, so they decrease,
    and the bound is valid wherever they stop.
    """
    require_discounted(model, "FIB")
    n_a, n_z, n_s = model.n_actions, model.n_observations, model.n_states
    gamma = model.discount
    rewards = model.reward_upper  # (A, S)
    stacked_t = sp.csr_array(sp.vstack(model.transitions, format="csr"))  # rows a * S + s
    stacked_m = sp.csr_array(sp.vstack([m for per_action in model.successor_matrices for m in per_action],
                                       format="csr"))  # rows (a * Z + z) * S + s
    if n_a * n_z * n_s * n_s <= DENSE_FIB:  # small: dense products cost less than sparse ones
        stacked_t, stacked_m = stacked_t.toarray(), stacked_m.toarray()
    scale = max(1.0, float(np.max(np.abs(rewards))) / (1.0 - gamma))

    def fixed_point(step, q: np.ndarray) -> np.ndarray:
        for _ in range(MAX_FIXED_POINT_ITERATIONS):
            new_q = step(q)
            change = float(np.max(np.abs(new_q - q)))
            q = new_q
            if change * gamma / (1.0 - gamma) <= FIXED_POINT_TOLERANCE * max(1.0, scale):
                break
        return q

    start = np.full((n_a, n_s), float(rewards.max()) / (1.0 - gamma))
    qmdp = fixed_point(lambda q: rewards + gamma * (stacked_t @ q.max(axis=0)).reshape(n_a, n_s), start)

    def fib_step(q: np.ndarray) -> np.ndarray:
        best = (stacked_m @ np.ascontiguousarray(q.T)).max(axis=1)  # max_a' sum_s' M[a,z][s, s'] q(s', a')
        return rewards + gamma * best.reshape(n_a, n_z, n_s).sum(axis=1)

    return fixed_point(fib_step, qmdp).max(axis=0)


class SawtoothUpperBound:
    """U(b) from corner values (S,) and interior points; ``values`` is vectorized over beliefs and points."""

    def __init__(self, corners: np.ndarray) -> None:
        corners = np.asarray(corners, dtype=float)
        if corners.ndim != 1 or not np.all(np.isfinite(corners)):
            raise ValueError("sawtooth corner values must be a finite vector with one entry per state")
        self.corners = corners.copy()
        n_s = corners.shape[0]
        self._capacity = 64
        self._n = 0
        self._points = np.zeros((self._capacity, n_s))
        # 1 / b_i(s) on the support and +inf off it, stored by columns (S, capacity): the ratio
        # min_s b(s) / b_i(s) is then a NaN-ignoring minimum over rows (0 * inf = NaN marks an s where
        # both b and b_i vanish, which bounds nothing)
        self._inverse_t = np.zeros((n_s, self._capacity))
        self._support = np.zeros((self._capacity, n_s))  # 1.0 on the support
        self._values = np.zeros(self._capacity)
        self._excess = np.zeros(self._capacity)  # v_i - c . b_i  (<= 0)
        self._k = min(_TOP_ENTRIES, n_s)
        self._top = np.zeros((self._capacity, self._k), dtype=np.int64)  # b_i's largest entries
        self._top_inverse = np.zeros((self._capacity, self._k))  # 1 / b_i there
        self._seq = np.zeros(self._capacity, dtype=np.int64)  # when each point was added (increasing)
        self._scale = max(1.0, float(np.max(np.abs(corners))))
        self._added_since_prune = 0
        self._added = 0
        self._survival = 0.0  # the recent fraction of (query, point) pairs examined exactly
        self._calls = 0
        #: Changes whenever the corner values change (then every value may drop and the stored points
        #: move); adding or pruning points leaves it unchanged.
        self.version = 0

    @classmethod
    def from_fib(cls, model: TabularPOMDP) -> SawtoothUpperBound:
        """Corners from the fast informed bound, max_a Q_FIB(s, a); no interior points yet."""
        return cls(fib_corners(model))

    # ------------------------------------------------------------------ queries
    @property
    def n_points(self) -> int:
        return self._n

    @property
    def stamp(self) -> int:
        """How many points were ever added: :meth:`values_since` with this stamp sees only later ones."""
        return self._added

    @property
    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the interior points (n, S) and their values (n,)."""
        return self._points[: self._n].copy(), self._values[: self._n].copy()

    def value(self, belief: np.ndarray) -> float:
        """U(b) for one belief."""
        return float(self.values(np.asarray(belief, dtype=float)[None, :])[0])

    def values(self, beliefs: np.ndarray) -> np.ndarray:
        """U at each row of ``beliefs`` (m, S), vectorized over beliefs and points.

        The ratio of a point is at most b(s) / b_i(s) at each of b_i's largest entries (0 when b
        vanishes there), so a cheap bound on every (belief, point) pair decides which ratios to compute
        exactly: each belief's most promising point first, then every point whose bound could beat it.
        """
        return self.values_from_points(beliefs, 0)

    def values_since(self, beliefs: np.ndarray, stamp: int, known: np.ndarray | None = None) -> np.ndarray:
        """U at each row of ``beliefs`` from the corners and only the points added since :attr:`stamp`
        was ``stamp``, and no more than ``known`` (upper bounds found before, e.g. earlier values of U).

        Every value U ever took is an upper bound on V*, so ``values_since(B, old_stamp, old_values)`` is
        one too; with :attr:`version` unchanged it is at least as tight as ``values(B)`` (pruning only
        drops points that others imply), at the cost of the new points alone (fewer still: only a point
        that could go below ``known`` is examined exactly).
        """
        first = int(np.searchsorted(self._seq[: self._n], stamp, side="left"))
        return self.values_from_points(beliefs, first, known)

    def values_from_points(self, beliefs: np.ndarray, first: int, known: np.ndarray | None = None) -> np.ndarray:
        """U at each row of ``beliefs`` (m, S) from the corners and the stored points ``first, first + 1,
        ...`` only (indices into the current points; :meth:`values_since` takes stamps, which survive
        pruning), capped at ``known`` (m,) when given."""
        beliefs = np.atleast_2d(np.asarray(beliefs, dtype=float))
        base = beliefs @ self.corners
        # best: the largest correction c . b - U(b) found so far, per belief
        best = np.zeros(beliefs.shape[0]) if known is None else np.maximum(base - known, 0.0)
        n = self._n
        if n <= first:
            return base - best
        m = beliefs.shape[0]
        if m * (n - first) * beliefs.shape[1] <= SMALL_DENSE:
            # a small query: one dense pass costs less than the branch and bound's bookkeeping
            return base - np.maximum(best, self._dense_corrections(beliefs, first))
        self._calls += 1
        if self._survival > DENSE_SURVIVAL and self._calls % DENSE_RECHECK:
            # nearly every pair would be examined exactly: all at once, without gathering rows
            return base - np.maximum(best, self._dense_corrections(beliefs, first))
        # Branch and bound over the points. The term of point i is -ratio_i(b) * |excess_i|, and
        # ratio_i(b) <= b(s) / b_i(s) for each of b_i's largest entries s: a cheap bound on each term.
        top, top_inverse = self._top[first:n], self._top_inverse[first:n]  # (n', k)
        cheap = (beliefs[:, top] * top_inverse[None, :, :]).min(axis=2) * -self._excess[first:n]  # (m, n')
        beliefs_t = np.ascontiguousarray(beliefs.T)
        # 1. the exact term of each belief's most promising point, where it could beat the best
        leader = cheap.argmax(axis=1)
        rows = np.flatnonzero(cheap.max(axis=1) > best)
        if rows.size:
            best[rows] = np.maximum(best[rows], -self._corrections_terms(beliefs_t, rows, leader[rows] + first))
        # 2. the exact terms of every other point whose cheap bound could beat it
        queries, points = np.nonzero(cheap > best[:, None])
        self._survival = 0.8 * self._survival + 0.2 * (queries.size + rows.size) / (m * (n - first))
        if queries.size:
            terms = -self._corrections_terms(beliefs_t, queries, points + first)
            starts = np.flatnonzero(np.concatenate(([True], queries[1:] != queries[:-1])))
            where = queries[starts]  # distinct
            best[where] = np.maximum(best[where], np.maximum.reduceat(terms, starts))
        return base - best

    # ------------------------------------------------------------------ updates
    def update(self, belief: np.ndarray, value: float, current: float | None = None,
               replaces: int = -1) -> bool:
        """Record that V*(belief) <= value; returns whether the bound changed.

        A (near-)corner belief lowers that corner's value; any other belief is stored as a point,
        but only when it lowers the bound there (below ``current`` when given: a known upper bound at
        the belief that is at most U(belief), saving its evaluation). ``replaces``: the stamp of an
        earlier point at the same belief (``stamp - 1`` after its update), which the new one implies
        and which is retired at once (a belief then holds one point however often it is backed up).
        """
        belief = np.asarray(belief, dtype=float)
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"an upper-bound value must be finite, got {value}")
        if current is None:
            current = self.value(belief)
        if value >= current - IMPROVEMENT_TOLERANCE * self._scale:
            return False
        top = int(belief.argmax())
        if belief[top] >= 1.0 - CORNER_TOLERANCE:
            self.corners[top] = value
            self.version += 1
            self._refresh_excess()
            return True
        if replaces >= 0:
            self._retire(replaces)
        if self._n == self._capacity:
            self._grow()
        k = self._n
        support = belief > 0.0
        self._points[k] = belief
        inverse = self._inverse_t[:, k]  # a view
        inverse.fill(np.inf)
        np.divide(1.0, belief, out=inverse, where=support)
        self._support[k] = support
        self._values[k] = value
        self._excess[k] = value - belief @ self.corners
        largest = np.argsort(-belief, kind="stable")[: self._k]
        entries = belief[largest]  # decreasing
        if entries[-1] <= 0.0:  # off-support entries bound nothing
            largest = np.where(entries > 0, largest, largest[0])
            entries = belief[largest]
        self._top[k] = largest
        self._top_inverse[k] = 1.0 / entries
        self._seq[k] = self._added
        self._added += 1
        self._n += 1
        self._added_since_prune += 1
        return True

    def lower_corners(self, values: np.ndarray) -> bool:
        """Record that V*(e_s) <= values[s] at every corner; returns whether any corner fell."""
        fall = np.asarray(values, dtype=float) < self.corners - IMPROVEMENT_TOLERANCE * self._scale
        if not fall.any():
            return False
        self.corners[fall] = values[fall]
        self.version += 1
        self._refresh_excess()
        return True

    def backup_value(self, model: TabularPOMDP, belief: np.ndarray) -> tuple[float, np.ndarray]:
        """One-step lookahead on U: ``(max_a Q_U(b, a), Q_U(b, .) of shape (A,))``.

        Q_U(b, a) = b . R_a + gamma sum_z P(z | b, a) U(tau(b, a, z)); by monotonicity of the Bellman
        operator the maximum is again an upper bound on V*(b) (often a tighter one than U(b)).
        """
        belief = np.asarray(belief, dtype=float)
        q = np.empty(model.n_actions)
        immediate = model.immediate_rewards(belief)[0]
        for a, t in enumerate(model.transitions):
            joint = (t.T @ belief)[:, None] * model.observation_probs[a]  # (S', Z)
            probabilities = joint.sum(axis=0)
            possible = probabilities > 0.0
            children = (joint[:, possible] / probabilities[possible]).T
            future = probabilities[possible] @ self.values(children) if children.size else 0.0
            q[a] = immediate[a] + model.discount * future
        return float(q.max()), q

    def prune(self) -> int:
        """Drop points the other points and the corners already imply; returns how many were dropped.

        Point i is redundant when U without i, at b_i, is already <= v_i. Points are examined from the
        highest stored value down, so two mutually implying points never both go.
        """
        n = self._n
        if n < 2:
            return 0
        beliefs = self._points[:n]
        tolerance = IMPROVEMENT_TOLERANCE * self._scale
        # Necessary condition, vectorized: implied by all the other points together.
        without, witness = self._values_without_self(beliefs)
        implied = without <= self._values[:n] + tolerance
        keep = np.ones(n, dtype=bool)
        # Implied by one point that stays: all of these go at once.
        keep[implied & ~implied[np.maximum(witness, 0)] & (witness >= 0)] = False
        # The rest one by one, rechecked against what is left.
        candidates = np.flatnonzero(implied & keep)
        for i in candidates[np.argsort(-self._excess[candidates])]:
            keep[i] = False
            others = np.flatnonzero(keep)
            if others.size and self._value_with(beliefs[i], others) <= self._values[i] + tolerance:
                continue
            keep[i] = True
        dropped = int(n - keep.sum())
        if dropped:
            self._compact(np.flatnonzero(keep))
        self._added_since_prune = 0
        return dropped

    @property
    def added_since_prune(self) -> int:
        return self._added_since_prune

    # ------------------------------------------------------------------ internals
    def _values_without_self(self, beliefs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """U at each stored point b_i from the corners and all points but i (in blocks of rows), and the
        point that gives it (-1: the corners alone)."""
        n = self._n
        values = beliefs @ self.corners
        witness = np.full(n, -1, dtype=np.int64)
        step = max(1, _CHUNK_ELEMENTS // max(1, n))
        for start in range(0, n, step):
            rows = np.arange(start, min(n, start + step))
            outside = (beliefs[rows] <= 0.0).astype(float) @ self._support[:n].T  # 0: support inside b's
            outside[np.arange(rows.size), rows] = 1.0
            queries, points = np.nonzero(outside == 0.0)
            if queries.size == 0:
                continue
            terms = self._corrections_terms(np.ascontiguousarray(beliefs[rows].T), queries, points)
            order = np.lexsort((terms, queries))  # by query, the smallest term first
            first = order[np.flatnonzero(np.concatenate(([True], queries[order][1:] != queries[order][:-1])))]
            useful = terms[first] < 0.0
            values[rows[queries[first[useful]]]] += terms[first[useful]]
            witness[rows[queries[first[useful]]]] = points[first[useful]]
        return values, witness

    def _dense_corrections(self, beliefs: np.ndarray, first: int) -> np.ndarray:
        """max(0, max over the points first.. of -ratio_i(b) * excess_i) for every row of ``beliefs``."""
        n, m = self._n, beliefs.shape[0]
        inverse_t = self._inverse_t[:, None, first:n]  # (S, 1, n')
        gain = -self._excess[first:n]
        step = max(1, _CHUNK_ELEMENTS // max(1, beliefs.shape[1] * (n - first)))
        with np.errstate(invalid="ignore"):  # 0 * inf: s is outside both supports
            beliefs_t = np.ascontiguousarray(beliefs.T)[:, :, None]  # (S, m, 1)
            if m <= step:  # one chunk (the usual case), without the loop's bookkeeping
                ratios = np.fmin.reduce(beliefs_t * inverse_t, axis=0)  # (m, n')
                return np.maximum((ratios * gain).max(axis=1), 0.0)
            best = np.zeros(m)
            for start in range(0, m, step):
                ratios = np.fmin.reduce(beliefs_t[:, start:start + step] * inverse_t, axis=0)  # (m', n')
                best[start:start + step] = (ratios * gain).max(axis=1)
        return np.maximum(best, 0.0)

    def _corrections_terms(self, beliefs_t: np.ndarray, queries: np.ndarray, points: np.ndarray) -> np.ndarray:
        """ratio_i(b_q) * excess_i for each listed pair (q, i), in chunks; ``beliefs_t`` is (S, m)."""
        step = max(1, _CHUNK_ELEMENTS // beliefs_t.shape[0])
        terms = np.empty(queries.size)
        with np.errstate(invalid="ignore"):  # 0 * inf: s is outside both supports
            for start in range(0, queries.size, step):
                i = points[start:start + step]
                products = np.take(beliefs_t, queries[start:start + step], axis=1)
                products *= np.take(self._inverse_t, i, axis=1)
                terms[start:start + step] = np.fmin.reduce(products, axis=0) * self._excess[i]
        return terms

    def _value_with(self, belief: np.ndarray, indices: np.ndarray) -> float:
        with np.errstate(invalid="ignore"):
            ratio = np.fmin.reduce(belief[:, None] * self._inverse_t[:, indices], axis=0)
        return float(belief @ self.corners + min(0.0, float(np.min(ratio * self._excess[indices]))))

    def _retire(self, stamp: int) -> None:
        """Make the point added at ``stamp`` (if still stored) contribute nothing: its value becomes
        c . b_i, so its term is zero now, and it is dropped at the next corner change or prune."""
        i = int(np.searchsorted(self._seq[: self._n], stamp))
        if i < self._n and self._seq[i] == stamp:
            self._values[i] = self._points[i] @ self.corners
            self._excess[i] = 0.0

    def _refresh_excess(self) -> None:
        n = self._n
        self._excess[:n] = self._values[:n] - self._points[:n] @ self.corners
        useless = self._excess[:n] >= 0.0  # the corners alone now imply these points
        if np.any(useless):
            self._compact(np.flatnonzero(~useless))

    def _compact(self, keep: np.ndarray) -> None:
        m = keep.size
        for array in (self._points, self._support, self._top, self._top_inverse):
            array[:m] = array[keep]
        self._inverse_t[:, :m] = self._inverse_t[:, keep]
        for array in (self._values, self._excess, self._seq):
            array[:m] = array[keep]
        self._n = m

    def _grow(self) -> None:
        self._capacity *= 2
        old = self._inverse_t
        self._inverse_t = np.zeros((old.shape[0], self._capacity))
        self._inverse_t[:, : old.shape[1]] = old
        for name in ("_points", "_support", "_top", "_top_inverse"):
            old = getattr(self, name)
            new = np.zeros((self._capacity, old.shape[1]), dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)
        for name in ("_values", "_excess", "_seq"):
            old = getattr(self, name)
            new = np.zeros(self._capacity, dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)
