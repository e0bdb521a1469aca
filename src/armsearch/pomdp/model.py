"""The generic tabular POMDP (S, A, T, R, Omega, O, gamma) with explicit, named indices.

Conventions used by every solver (index order is explicit, never implied by list order elsewhere):

* ``transitions[a]`` is a sparse CSR matrix of shape (S, S): row ``s``, column ``s'`` holds T(s' | s, a).
* ``observation_probs[a]`` is dense, shape (S, Z): row ``s'`` holds O(z | s', a).
* ``rewards[a]`` is dense, shape (S,): the expected immediate reward R(s, a).
* ``outcome_rewards``, when a model has rewards that depend on the end state and observation, is
  dense with shape (A, S, S, Z) holding R(s, a, s', z); ``rewards`` is then its expectation. It is
  optional even then: R(s, a) alone fixes every expected return, so a large model (the ``.pomdp``
  reader above ``MAX_OUTCOME_REWARD_ENTRIES``) keeps only ``rewards`` and simulators pay R(s, a).
* ``belief_rewards``, for rho-POMDPs (Araya-Lopez, Buffet, Thomas and Charpillet 2010), holds per
  action a (V_a, S) array of vectors: the immediate reward of action a at belief b is then
  ``rewards[a] . b + max_v belief_rewards[a][v] . b``, a convex piecewise-linear function of b (the
  seed paper's mode reward max_s b(s) is the case of indicator vectors). Point-based solvers handle
  it exactly; an action with no belief-dependent part has a (0, S) array.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError

#: Tolerance of the row-sum check on T, O and the initial belief.
PROBABILITY_TOLERANCE = 1e-6


def default_names(count_or_names: int | Sequence[str], prefix: str) -> tuple[str, ...]:
    """Names from an explicit list, or ``prefix0 .. prefix{n-1}`` from a count."""
    if isinstance(count_or_names, int):
        if count_or_names <= 0:
            raise ModelError(f"the number of {prefix} names must be positive, got {count_or_names}")
        return tuple(f"{prefix}{i}" for i in range(count_or_names))
    names = tuple(str(n) for n in count_or_names)
    if not names:
        raise ModelError(f"an empty list of {prefix} names")
    duplicates = sorted(n for n, count in Counter(names).items() if count > 1)
    if duplicates:
        raise ModelError(f"duplicate {prefix} names: {', '.join(duplicates)}")
    return names


def expected_rewards(transitions: Sequence[sp.csr_array], observation_probs: np.ndarray,
                     outcome_rewards: np.ndarray) -> np.ndarray:
    """R(s, a) = sum over s', z of T(s'|s,a) O(z|s',a) R(s, a, s', z), shape (A, S)."""
    return np.stack([
        np.einsum("st,tz,stz->s", t.toarray(), observation_probs[a], outcome_rewards[a])
        for a, t in enumerate(transitions)
    ])


def _index_of(names: tuple[str, ...], lookup: dict[str, int], key: str | int, kind: str) -> int:
    if isinstance(key, (int, np.integer)):
        if not 0 <= int(key) < len(names):
            raise ModelError(f"{kind} index {key} is out of range 0..{len(names) - 1}")
        return int(key)
    try:
        return lookup[key]
    except KeyError:
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise ModelError(f"unknown {kind} {key!r}; known {kind}s: {shown}") from None


@dataclass(frozen=True, eq=False)
class TabularPOMDP:
    """A finite POMDP with sparse per-action transitions and dense per-action observations."""

    states: tuple[str, ...]
    actions: tuple[str, ...]
    observations: tuple[str, ...]
    transitions: tuple[sp.csr_array, ...]
    observation_probs: np.ndarray
    rewards: np.ndarray
    discount: float
    initial_belief: np.ndarray
    terminal: np.ndarray | None = None
    outcome_rewards: np.ndarray | None = None
    name: str = ""
    belief_rewards: tuple[np.ndarray, ...] | None = None
    _state_lookup: dict[str, int] = field(init=False, repr=False, compare=False)
    _action_lookup: dict[str, int] = field(init=False, repr=False, compare=False)
    _observation_lookup: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_state_lookup", {n: i for i, n in enumerate(self.states)})
        object.__setattr__(self, "_action_lookup", {n: i for i, n in enumerate(self.actions)})
        object.__setattr__(self, "_observation_lookup", {n: i for i, n in enumerate(self.observations)})
        self.validate()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(
        cls,
        states: int | Sequence[str],
        actions: int | Sequence[str],
        observations: int | Sequence[str],
        transitions: np.ndarray | Sequence[np.ndarray | sp.sparray | sp.spmatrix],
        observation_probs: np.ndarray | Sequence[np.ndarray],
        rewards: np.ndarray,
        discount: float,
        initial_belief: np.ndarray | None = None,
        *,
        terminal: np.ndarray | Sequence[bool] | None = None,
        outcome_rewards: np.ndarray | None = None,
        name: str = "",
        belief_rewards: Sequence[np.ndarray] | None = None,
    ) -> TabularPOMDP:
        """Build a model from dense or sparse arrays; ``initial_belief`` defaults to uniform.

        ``rewards`` has shape (A, S). ``transitions`` is (A, S, S) or a list of A (S, S) matrices.
        """
        state_names = default_names(states, "s")
        action_names = default_names(actions, "a")
        observation_names = default_names(observations, "o")
        n_states = len(state_names)
        if len(transitions) != len(action_names):
            raise ModelError(f"{len(transitions)} transition matrices for {len(action_names)} actions")
        sparse_t = tuple(sp.csr_array(np.asarray(t, dtype=float) if not sp.issparse(t) else t, dtype=float)
                         for t in transitions)
        for t in sparse_t:
            t.sum_duplicates()
            t.eliminate_zeros()
        obs = np.asarray(observation_probs, dtype=float)
        belief = (np.full(n_states, 1.0 / n_states) if initial_belief is None
                  else np.asarray(initial_belief, dtype=float))
        return cls(
            states=state_names,
            actions=action_names,
            observations=observation_names,
            transitions=sparse_t,
            observation_probs=obs,
            rewards=np.asarray(rewards, dtype=float),
            discount=float(discount),
            initial_belief=belief,
            terminal=None if terminal is None else np.asarray(terminal, dtype=bool),
            outcome_rewards=None if outcome_rewards is None else np.asarray(outcome_rewards, dtype=float),
            name=name,
            belief_rewards=None if belief_rewards is None else tuple(
                np.asarray(v, dtype=float).reshape(-1, n_states) for v in belief_rewards),
        )

    # ------------------------------------------------------------------ sizes and names
    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def n_observations(self) -> int:
        return len(self.observations)

    def state_index(self, state: str | int) -> int:
        return _index_of(self.states, self._state_lookup, state, "state")

    def action_index(self, action: str | int) -> int:
        return _index_of(self.actions, self._action_lookup, action, "action")

    def observation_index(self, observation: str | int) -> int:
        return _index_of(self.observations, self._observation_lookup, observation, "observation")

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check shapes and probabilities; raise :class:`ModelError` naming the offending entry."""
        n_s, n_a, n_z = self.n_states, self.n_actions, self.n_observations
        where = f"model {self.name!r}: " if self.name else ""
        if not 0.0 <= self.discount <= 1.0 or not np.isfinite(self.discount):
            raise ModelError(f"{where}discount must lie in [0, 1], got {self.discount}")
        if len(self.transitions) != n_a:
            raise ModelError(f"{where}{len(self.transitions)} transition matrices for {n_a} actions")
        for a, t in enumerate(self.transitions):
            if t.shape != (n_s, n_s):
                raise ModelError(f"{where}T for action {self.actions[a]!r} has shape {t.shape}, "
                                 f"expected ({n_s}, {n_s})")
            self._check_rows(t, f"T for action {self.actions[a]!r}", self.states, where)
        if self.observation_probs.shape != (n_a, n_s, n_z):
            raise ModelError(f"{where}O has shape {self.observation_probs.shape}, "
                             f"expected ({n_a}, {n_s}, {n_z})")
        for a in range(n_a):
            self._check_rows(self.observation_probs[a], f"O for action {self.actions[a]!r}",
                             self.states, where, end_state=True)
        if self.rewards.shape != (n_a, n_s):
            raise ModelError(f"{where}R has shape {self.rewards.shape}, expected ({n_a}, {n_s})")
        if not np.all(np.isfinite(self.rewards)):
            a, s = np.argwhere(~np.isfinite(self.rewards))[0]
            raise ModelError(f"{where}R({self.states[s]!r}, {self.actions[a]!r}) is not finite")
        if self.outcome_rewards is not None:
            if self.outcome_rewards.shape != (n_a, n_s, n_s, n_z):
                raise ModelError(f"{where}R(s,a,s',z) has shape {self.outcome_rewards.shape}, "
                                 f"expected ({n_a}, {n_s}, {n_s}, {n_z})")
            if not np.all(np.isfinite(self.outcome_rewards)):
                raise ModelError(f"{where}R(s,a,s',z) has non-finite entries")
        if self.belief_rewards is not None:
            if len(self.belief_rewards) != n_a:
                raise ModelError(f"{where}{len(self.belief_rewards)} belief-reward sets for {n_a} actions")
            for a, vectors in enumerate(self.belief_rewards):
                if vectors.ndim != 2 or vectors.shape[1] != n_s or not np.all(np.isfinite(vectors)):
                    raise ModelError(f"{where}belief-reward vectors of action {self.actions[a]!r} must be a "
                                     f"finite (V, {n_s}) array, got shape {vectors.shape}")
        b = self.initial_belief
        if b.shape != (n_s,):
            raise ModelError(f"{where}initial belief has shape {b.shape}, expected ({n_s},)")
        if np.any(~np.isfinite(b)) or np.any(b < 0):
            raise ModelError(f"{where}initial belief has negative or NaN entries")
        if abs(b.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise ModelError(f"{where}initial belief sums to {b.sum():.9g}, not 1 (tolerance "
                             f"{PROBABILITY_TOLERANCE:g})")
        if self.terminal is not None and self.terminal.shape != (n_s,):
            raise ModelError(f"{where}terminal mask has shape {self.terminal.shape}, expected ({n_s},)")

    @staticmethod
    def _check_rows(matrix: np.ndarray | sp.csr_array, what: str, states: tuple[str, ...], where: str,
                    *, end_state: bool = False) -> None:
        data = matrix.data if sp.issparse(matrix) else matrix
        if np.any(~np.isfinite(data)):
            raise ModelError(f"{where}{what} has NaN or infinite entries")
        if np.any(data < 0):
            if sp.issparse(matrix):
                rows = np.repeat(np.arange(matrix.shape[0]), np.diff(matrix.indptr))[matrix.data < 0]
            else:
                rows = np.argwhere(matrix < 0)[:, 0]
            raise ModelError(f"{where}{what}, {'end ' if end_state else ''}state {states[rows[0]]!r}: "
                             "negative probability")
        sums = np.asarray(matrix.sum(axis=1)).ravel()
        bad = np.flatnonzero(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE)
        if bad.size:
            s = bad[0]
            raise ModelError(f"{where}{what}, {'end ' if end_state else ''}state {states[s]!r}: the row sums "
                             f"to {sums[s]:.9g}, not 1 (tolerance {PROBABILITY_TOLERANCE:g}); "
                             f"{bad.size} such row(s)")

    # ------------------------------------------------------------------ derived, cached arrays
    @cached_property
    def transition_dense(self) -> np.ndarray:
        """T as a dense (A, S, S) array; only for small models."""
        return np.stack([t.toarray() for t in self.transitions])

    @cached_property
    def successor_matrices(self) -> tuple[tuple[sp.csr_array, ...], ...]:
        """M[a][z][s, s'] = T(s'|s,a) O(z|s',a): the kernel of both belief updates and backups."""
        return tuple(
            tuple(sp.csr_array(t @ sp.diags_array(self.observation_probs[a][:, z]))
                  for z in range(self.n_observations))
            for a, t in enumerate(self.transitions)
        )

    @cached_property
    def successor_dense(self) -> np.ndarray:
        """M as a dense (A, Z, S, S) array; only for small models."""
        t = self.transition_dense
        return np.einsum("ast,atz->azst", t, self.observation_probs)

    @property
    def is_small(self) -> bool:
        """Whether dense (A, Z, S, S) arrays fit comfortably (used by solvers to pick a kernel)."""
        return self.n_actions * self.n_observations * self.n_states**2 <= 2e7

    # ------------------------------------------------------------------ rewards at beliefs
    @property
    def has_belief_rewards(self) -> bool:
        return self.belief_rewards is not None and any(len(v) for v in self.belief_rewards)

    def reward_vectors(self, beliefs: np.ndarray) -> np.ndarray:
        """The linear reward vector in force at each belief, per action: shape (n, A, S).

        ``reward_vectors(B)[i, a] . B[i]`` is the immediate reward of action a at belief B[i].
        """
        beliefs = np.atleast_2d(beliefs)
        vectors = np.broadcast_to(self.rewards, (beliefs.shape[0], *self.rewards.shape)).copy()
        if self.has_belief_rewards:
            for a, extra in enumerate(self.belief_rewards or ()):
                if len(extra):
                    vectors[:, a] += extra[np.argmax(beliefs @ extra.T, axis=1)]
        return vectors

    def immediate_rewards(self, beliefs: np.ndarray) -> np.ndarray:
        """The expected immediate reward of every action at each belief: shape (n, A)."""
        beliefs = np.atleast_2d(beliefs)
        values = beliefs @ self.rewards.T
        if self.has_belief_rewards:
            for a, extra in enumerate(self.belief_rewards or ()):
                if len(extra):
                    values[:, a] += np.max(beliefs @ extra.T, axis=1)
        return values

    @property
    def reward_upper(self) -> np.ndarray:
        """Per state and action, an upper bound of the reward of any belief centred there: (A, S).

        A convex reward is at most its value at the corners: max_v R_v . b <= sum_s b(s) max_v R_v(s).
        """
        if not self.has_belief_rewards:
            return self.rewards
        extra = np.stack([v.max(axis=0) if len(v) else np.zeros(self.n_states)
                          for v in self.belief_rewards or ()])
        return self.rewards + extra

    def with_initial_belief(self, belief: np.ndarray) -> TabularPOMDP:
        """The same model with another initial belief."""
        return TabularPOMDP(self.states, self.actions, self.observations, self.transitions,
                            self.observation_probs, self.rewards, self.discount,
                            np.asarray(belief, dtype=float), self.terminal, self.outcome_rewards, self.name,
                            self.belief_rewards)

    def summary(self) -> str:
        return (f"{self.name or 'POMDP'}: {self.n_states} states, {self.n_actions} actions, "
                f"{self.n_observations} observations, discount {self.discount:g}")
