"""A mixed observability POMDP (MOMDP): states s = (x, y), the agent sees x and not y.

Ong, Png, Hsu and Lee (2009), "POMDPs for robotic tasks with mixed observability" (RSS), section III:
a belief is (x, b_Y) with b_Y a distribution over Y alone, and the value function is one set of alpha
vectors over Y per value of x. The model holds, per action a (index order explicit):

* ``next_observed[a]``: CSR (X * Y, X), row ``x * Y + y`` holds P(x' | x, y, a);
* ``next_hidden[a]``: CSR (nnz(next_observed[a]), Y), row k holds P(y' | x, y, a, x') for the k-th
  nonzero (x, y, x') of ``next_observed[a]`` in CSR order;
* ``observation_probs``: (A, X, Y, Z), O(z | x', y', a) (a read-only broadcast view where the
  flat model's was one);
* ``rewards``: (A, X, Y), R(x, y, a);

with ``discount``, the known initial ``initial_observed`` x0 and ``initial_hidden`` b0 over Y.

Build one from a flat model and its :class:`~armsearch.pomdp.pomdpx_factors.StateFactors` with
:meth:`MixedObservabilityPOMDP.from_tabular` (which checks that x is always known); :meth:`branches`
gives, per observed value, the kernels a solver needs, without the flat product.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import PROBABILITY_TOLERANCE, TabularPOMDP
from armsearch.pomdp.pomdpx_factors import StateFactors, check_observed_factor, nonzeros

#: Most entries (floats) a conversion allocates for one dense table (rewards, a reordered O).
MAX_DENSE_ENTRIES = 100_000_000
#: Most nonzeros of the transition factors together.
MAX_TRANSITION_ENTRIES = 50_000_000


@dataclass(frozen=True, eq=False)
class Branches:
    """What a solver needs at beliefs with observed value x: the branches r = (a, x') reachable from x.

    ``actions[r]`` and ``next_observed[r]`` name branch r (sorted by action, then x'); the branches of
    action a are ``starts[a]:starts[a + 1]``. ``kernel`` is CSR (R * Y, Y): row ``r * Y + y'``, column y
    holds P(x'_r, y' | x, y, a_r). ``observations[r, y', z]`` = O(z | x'_r, y', a_r); ``rewards`` (A, Y).
    """

    observed: int
    actions: np.ndarray
    next_observed: np.ndarray
    starts: np.ndarray
    kernel: sp.csr_array
    observations: np.ndarray
    rewards: np.ndarray

    @property
    def n_branches(self) -> int:
        return int(self.actions.size)

    def joint(self, belief: np.ndarray) -> np.ndarray:
        """P(x'_r, y', z | x, b, a_r) for every branch r and observation z: shape (R, Z, Y)."""
        predicted = (self.kernel @ belief).reshape(self.n_branches, -1)  # (R, Y)
        return np.einsum("ry,ryz->rzy", predicted, self.observations)

    def backproject(self, action: int, alphas: np.ndarray) -> np.ndarray:
        """sum_{x', z, y'} P(x', y' | x, y, a) O(z | x', y', a) alpha_{x', z}(y') for every y, with
        ``alphas`` (R_a, Z, Y): one vector per branch of ``action`` and observation."""
        first, last = int(self.starts[action]), int(self.starts[action + 1])
        n_y = alphas.shape[2]
        weighted = np.einsum("ryz,rzy->ry", self.observations[first:last], alphas)
        return self.kernel[first * n_y:last * n_y].T @ weighted.ravel()


@dataclass(frozen=True, eq=False)
class MixedObservabilityPOMDP:
    """A finite MOMDP with x observed and y hidden (see the module docstring for the arrays)."""

    observed_values: tuple[str, ...]
    hidden_values: tuple[str, ...]
    actions: tuple[str, ...]
    observations: tuple[str, ...]
    next_observed: tuple[sp.csr_array, ...]
    next_hidden: tuple[sp.csr_array, ...]
    observation_probs: np.ndarray
    rewards: np.ndarray
    discount: float
    initial_observed: int
    initial_hidden: np.ndarray
    name: str = ""
    _branches: dict[int, Branches] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ sizes
    @property
    def n_observed(self) -> int:
        return len(self.observed_values)

    @property
    def n_hidden(self) -> int:
        return len(self.hidden_values)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def n_observations(self) -> int:
        return len(self.observations)

    def summary(self) -> str:
        return (f"{self.name or 'MOMDP'}: {self.n_observed} observed x {self.n_hidden} hidden values, "
                f"{self.n_actions} actions, {self.n_observations} observations, discount {self.discount:g}")

    def validate(self) -> None:
        """Check shapes and probabilities; raise :class:`ModelError` naming what is wrong."""
        n_x, n_y, n_a, n_z = self.n_observed, self.n_hidden, self.n_actions, self.n_observations
        where = f"MOMDP {self.name!r}: " if self.name else "MOMDP: "
        if not 0.0 <= self.discount <= 1.0:
            raise ModelError(f"{where}discount must lie in [0, 1], got {self.discount}")
        if len(self.next_observed) != n_a or len(self.next_hidden) != n_a:
            raise ModelError(f"{where}need one P(x'|x,y,a) and one P(y'|x,y,a,x') per action")
        for a, (p_x, p_y) in enumerate(zip(self.next_observed, self.next_hidden, strict=True)):
            if p_x.shape != (n_x * n_y, n_x) or p_y.shape != (p_x.nnz, n_y):
                raise ModelError(f"{where}action {self.actions[a]!r}: P(x'|x,y,a) has shape {p_x.shape} and "
                                 f"P(y'|x,y,a,x') {p_y.shape}, expected ({n_x * n_y}, {n_x}) and ({p_x.nnz}, {n_y})")
            for matrix, what in ((p_x, "P(x'|x,y,a)"), (p_y, "P(y'|x,y,a,x')")):
                sums = np.asarray(matrix.sum(axis=1)).ravel()
                if np.any(matrix.data < 0) or np.any(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE):
                    raise ModelError(f"{where}{what} of action {self.actions[a]!r} has a row that is not a "
                                     "probability distribution")
        if self.observation_probs.shape != (n_a, n_x, n_y, n_z):
            raise ModelError(f"{where}O has shape {self.observation_probs.shape}, "
                             f"expected ({n_a}, {n_x}, {n_y}, {n_z})")
        if np.any(np.abs(self.observation_probs.sum(axis=3) - 1.0) > PROBABILITY_TOLERANCE):
            raise ModelError(f"{where}some O(. | x', y', a) does not sum to 1")
        if self.rewards.shape != (n_a, n_x, n_y) or not np.all(np.isfinite(self.rewards)):
            raise ModelError(f"{where}R must be a finite ({n_a}, {n_x}, {n_y}) array, got {self.rewards.shape}")
        b = self.initial_hidden
        if not 0 <= self.initial_observed < n_x:
            raise ModelError(f"{where}initial observed value {self.initial_observed} is out of range")
        if b.shape != (n_y,) or np.any(b < 0) or abs(b.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise ModelError(f"{where}the initial belief over Y must be a distribution over {n_y} values")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_tabular(cls, model: TabularPOMDP, factors: StateFactors) -> MixedObservabilityPOMDP:
        """The MOMDP of a flat model whose states split as ``factors`` (x observed); raises
        :class:`ModelError` unless the agent always knows x, or for belief-dependent rewards."""
        if model.has_belief_rewards:
            raise ModelError(f"model {model.name!r} has belief-dependent rewards, which this MOMDP cannot hold; "
                             "use a linear (declare) reward")
        if factors.n_states != model.n_states:
            raise ModelError(f"state factors cover {factors.n_states} states but model {model.name!r} has "
                             f"{model.n_states}")
        check_observed_factor(model, factors)
        n_x, n_y, n_a = len(factors.observed_values), len(factors.hidden_values), model.n_actions
        order = factors.joint().ravel()  # flat state of x-major position x * Y + y
        nnz = sum(t.nnz for t in model.transitions)
        if nnz > MAX_TRANSITION_ENTRIES or n_a * model.n_states * model.n_observations > MAX_DENSE_ENTRIES:
            raise ModelError(f"model {model.name!r} is too large to factor here ({nnz:,} transition entries, "
                             f"{n_a * model.n_states * model.n_observations:,} observation entries)")
        identity = bool(np.all(order == np.arange(order.size)))
        obs = model.observation_probs if identity else model.observation_probs[:, order]
        obs = obs.reshape(n_a, n_x, n_y, model.n_observations)
        rewards = model.rewards[:, order].reshape(n_a, n_x, n_y)
        position = np.empty_like(order)
        position[order] = np.arange(order.size)  # x-major position of each flat state
        next_observed, next_hidden = zip(*(_split(t, position, n_x, n_y) for t in model.transitions), strict=True)
        b0 = model.initial_belief[order].reshape(n_x, n_y)
        x0 = int(np.argmax(b0.sum(axis=1)))
        return cls(factors.observed_values, factors.hidden_values, model.actions, model.observations,
                   tuple(next_observed), tuple(next_hidden), obs, rewards, model.discount, x0,
                   b0[x0] / b0[x0].sum(), name=model.name)

    # ------------------------------------------------------------------ kernels
    @cached_property
    def _stacked(self) -> tuple[sp.csr_array, sp.csr_array]:
        """P(x'|x,y,a) stacked over actions (rows a * X * Y + x * Y + y) and P(y'|...) likewise."""
        return (sp.csr_array(sp.vstack(self.next_observed, format="csr")),
                sp.csr_array(sp.vstack(self.next_hidden, format="csr")))

    def branches(self, x: int) -> Branches:
        """The branches of observed value ``x`` (built on first use, then cached)."""
        if x in self._branches:
            return self._branches[x]
        n_x, n_y, n_a = self.n_observed, self.n_hidden, self.n_actions
        rows = (np.arange(n_a)[:, None] * (n_x * n_y) + x * n_y + np.arange(n_y)[None, :]).ravel()
        entries = sp.coo_array(self.expectation[rows])  # row a * Y + y, column x' * Y + y'
        action, y, prob = entries.row // n_y, entries.row % n_y, entries.data
        next_x, next_y = entries.col // n_y, entries.col % n_y
        keys, branch = np.unique(action * n_x + next_x, return_inverse=True)
        actions, next_observed = keys // n_x, keys % n_x
        kernel = sp.csr_array((prob, (branch * n_y + next_y, y)), shape=(keys.size * n_y, n_y))
        kernel.sum_duplicates()
        out = Branches(x, actions, next_observed, np.searchsorted(actions, np.arange(n_a + 1)), kernel,
                       np.ascontiguousarray(self.observation_probs[actions, next_observed]),
                       np.ascontiguousarray(self.rewards[:, x, :]))
        self._branches[x] = out
        return out

    @cached_property
    def branch_keys(self) -> np.ndarray:
        """``(a * X + x) * X + x'`` of every branch (a, x') of every x, increasing: the order of
        :meth:`branches` within each x."""
        p_x = self._stacked[0]
        rows = np.repeat(np.arange(p_x.shape[0]), np.diff(p_x.indptr))
        return np.unique((rows // self.n_hidden) * self.n_observed + p_x.indices)

    @cached_property
    def max_branches(self) -> int:
        """The most next observed values one action can reach from one x."""
        return int(np.bincount(self.branch_keys // self.n_observed).max())

    @cached_property
    def same_dynamics(self) -> np.ndarray:
        """(A, X) class ids: x and x2 share a class under a iff P(x', y' | x, y, a) = P(x', y' | x2, y, a)
        for every (y, x', y') (in the camera-in-state form, a snapshot's next pose and target do not depend
        on the pose it leaves). Such poses reach the same successors with the same probabilities."""
        n_x, n_y, n_a = self.n_observed, self.n_hidden, self.n_actions
        expectation = self.expectation
        indptr, indices, data = expectation.indptr, expectation.indices, expectation.data
        classes = np.empty((n_a, n_x), dtype=np.int64)
        for a in range(n_a):
            seen: dict[bytes, int] = {}
            for x in range(n_x):
                first = (a * n_x + x) * n_y
                lo, hi = indptr[first], indptr[first + n_y]
                key = (np.diff(indptr[first:first + n_y + 1]).tobytes() + indices[lo:hi].tobytes()
                       + data[lo:hi].tobytes())
                classes[a, x] = seen.setdefault(key, len(seen))
        return classes

    @cached_property
    def expectation(self) -> sp.csr_array:
        """E[V(x', y') | x, y, a] as one sparse operator on value tables: rows a * X * Y + x * Y + y,
        columns x' * Y + y' (vectors over the product, for the MDP bounds; never beliefs)."""
        n_x, n_y, n_a = self.n_observed, self.n_hidden, self.n_actions
        p_x, p_y = self._stacked  # row r of E joins the rows k of p_y that follow from r's nonzeros in p_x
        counts = np.diff(p_y.indptr)
        indices = p_y.indices + np.repeat(p_x.indices * n_y, counts)
        data = p_y.data * np.repeat(p_x.data, counts)
        return sp.csr_array((data, indices, p_y.indptr[p_x.indptr]), shape=(n_a * n_x * n_y, n_x * n_y))

    # ------------------------------------------------------------------ beliefs
    def update(self, x: int, belief: np.ndarray, action: int, next_x: int, z: int) -> tuple[float, np.ndarray]:
        """``(P(x', z | x, b, a), b')``: the probability of seeing (x', z) and the belief over Y after it
        (``b'`` is zero where the probability is)."""
        branch = self.branches(x)
        rows = np.flatnonzero((branch.actions == action) & (branch.next_observed == next_x))
        if rows.size == 0:
            return 0.0, np.zeros(self.n_hidden)
        joint = branch.joint(np.asarray(belief, dtype=float))[rows[0], z]
        total = float(joint.sum())
        if total <= IMPOSSIBLE_BELOW:
            return 0.0, np.zeros(self.n_hidden)
        return total, joint / total

    def flat_states(self) -> np.ndarray:
        """(x, y) of each state of the x-major product order ``s = x * Y + y``: shape (X * Y, 2)."""
        return np.indices((self.n_observed, self.n_hidden)).reshape(2, -1).T

    def to_tabular(self) -> TabularPOMDP:
        """The flat model over the x-major product (for checks on small models: it builds the product)."""
        n_x, n_y, n_a = self.n_observed, self.n_hidden, self.n_actions
        n_s = n_x * n_y
        expectation = self.expectation
        transitions = [expectation[a * n_s:(a + 1) * n_s] for a in range(n_a)]
        b0 = np.zeros((n_x, n_y))
        b0[self.initial_observed] = self.initial_hidden
        names = [f"{self.observed_values[x]}.{self.hidden_values[y]}" for x, y in self.flat_states()]
        return TabularPOMDP.from_arrays(names, self.actions, self.observations, transitions,
                                        self.observation_probs.reshape(n_a, n_s, -1), self.rewards.reshape(n_a, n_s),
                                        self.discount, b0.ravel(), name=self.name)


def _split(transition: sp.csr_array, position: np.ndarray, n_x: int,
           n_y: int) -> tuple[sp.csr_array, sp.csr_array]:
    """P(x' | x, y, a) and P(y' | x, y, a, x') of one flat T, states renumbered to x-major ``position``."""
    rows, cols, probs = nonzeros(transition)
    rows, cols = position[rows], position[cols]
    keys, inverse = np.unique(rows * n_x + cols // n_y, return_inverse=True)  # (row, x'), CSR order
    marginal = np.bincount(inverse, weights=probs)
    p_x = sp.csr_array((marginal, (keys // n_x, keys % n_x)), shape=(n_x * n_y, n_x))
    p_x.sort_indices()
    p_y = sp.csr_array((probs / marginal[inverse], (inverse, cols % n_y)), shape=(keys.size, n_y))
    p_y.sum_duplicates()
    return p_x, p_y
