"""POMDPX state factors: a fully observed variable X and a hidden Y, and the checks that a model splits so.

A mixed observability MDP (Ong, Png, Hsu and Lee, RSS 2009) has states s = (x, y), x seen by the
agent; :func:`factor_transitions` splits T into P(x'|s,a) P(y'|s,a) and
:func:`check_observed_factor` checks that the agent always knows x.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import PROBABILITY_TOLERANCE, TabularPOMDP

_WHITESPACE = re.compile(r"\s")
_RESERVED = {"*", "-", "null"}


@dataclass(frozen=True, eq=False)
class StateFactors:
    """A split of the joint states into a fully observed variable X and a hidden variable Y.

    ``index[s] = (x, y)`` gives the value indices of joint state ``s``; the map must be a
    bijection onto X x Y (POMDPX describes the full product space).
    """

    observed_name: str
    observed_values: tuple[str, ...]
    hidden_name: str
    hidden_values: tuple[str, ...]
    index: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "observed_values", tuple(str(v) for v in self.observed_values))
        object.__setattr__(self, "hidden_values", tuple(str(v) for v in self.hidden_values))
        index = np.asarray(self.index, dtype=np.int64)
        object.__setattr__(self, "index", index)
        n_x, n_y = len(self.observed_values), len(self.hidden_values)
        if n_x == 0 or n_y == 0:
            raise ModelError("state factors need at least one observed and one hidden value")
        for name, values in ((self.observed_name, self.observed_values), (self.hidden_name, self.hidden_values)):
            check_token(name, "state factor name")
            for value in values:
                check_token(value, f"value of state factor {name!r}")
            if len(set(values)) != len(values):
                raise ModelError(f"state factor {name!r} has duplicate values")
        if self.observed_name == self.hidden_name:
            raise ModelError(f"the observed and hidden state factors are both named {self.observed_name!r}")
        if index.ndim != 2 or index.shape[1] != 2:
            raise ModelError(f"state factor index has shape {index.shape}, expected (S, 2): s -> (x, y)")
        if index.size and (index.min() < 0 or index[:, 0].max() >= n_x or index[:, 1].max() >= n_y):
            raise ModelError(f"state factor index has values outside 0..{n_x - 1} (x) or 0..{n_y - 1} (y)")
        keys = index[:, 0] * n_y + index[:, 1]
        if index.shape[0] != n_x * n_y or np.unique(keys).size != keys.size:
            raise ModelError(f"state factor index maps {index.shape[0]} states onto {np.unique(keys).size} of the "
                             f"{n_x} x {n_y} pairs (x, y): it must be a bijection onto the product, because "
                             "POMDPX describes every pair")

    @classmethod
    def product(cls, observed_name: str, observed_values: Sequence[str], hidden_name: str,
                hidden_values: Sequence[str]) -> StateFactors:
        """Factors of states ordered x-major: joint state ``s = x * |Y| + y``."""
        n_x, n_y = len(observed_values), len(hidden_values)
        grid = np.indices((n_x, n_y)).reshape(2, -1).T
        return cls(observed_name, tuple(observed_values), hidden_name, tuple(hidden_values), grid)

    @property
    def n_states(self) -> int:
        return int(self.index.shape[0])

    @property
    def observed(self) -> np.ndarray:
        """x index of each joint state, shape (S,)."""
        return self.index[:, 0]

    @property
    def hidden(self) -> np.ndarray:
        """y index of each joint state, shape (S,)."""
        return self.index[:, 1]

    def joint(self) -> np.ndarray:
        """The joint state of each pair: array (|X|, |Y|)."""
        table = np.empty((len(self.observed_values), len(self.hidden_values)), dtype=np.int64)
        table[self.observed, self.hidden] = np.arange(self.n_states)
        return table



def check_token(name: str, what: str) -> None:
    """Raise :class:`ModelError` unless ``name`` (described as ``what``) can be a POMDPX name token."""
    if not name or _WHITESPACE.search(name) or name in _RESERVED:
        raise ModelError(f"{what} {name!r} cannot be written to POMDPX: names there are whitespace-free tokens "
                         "other than '*', '-' and 'null'; rename it")



def nonzeros(matrix: sp.csr_array) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, columns, values) of the nonzero entries, duplicates summed."""
    coo = sp.coo_array(matrix)
    coo.sum_duplicates()
    keep = coo.data != 0
    return coo.row[keep].astype(np.int64), coo.col[keep].astype(np.int64), coo.data[keep]


def factor_transitions(model: TabularPOMDP, factors: StateFactors) -> tuple[list[sp.csr_array], list[sp.csr_array]]:
    """Split T into P(x'|s,a) (S, |X|) and P(y'|s,a) (S, |Y|) per action; raise if T does not factor.

    T(x', y' | s, a) factors when every entry equals the product of its two marginals and the
    entries cover the whole product of the marginals' supports (checked to
    ``PROBABILITY_TOLERANCE``). Rounding is kept out of deterministic factors: a row with one x'
    gets P(x'|s,a) = 1.0 and P(y'|s,a) = T(x', y'|s,a) exactly (likewise with one y'); other rows
    get P(x'|s,a) = marginal / row sum, so each factor sums to 1 as far as floats allow.
    """
    if factors.n_states != model.n_states:
        raise ModelError(f"state factors cover {factors.n_states} states but model {model.name!r} has "
                         f"{model.n_states}")
    n_x, n_y = len(factors.observed_values), len(factors.hidden_values)
    x_of, y_of = factors.observed, factors.hidden
    p_x: list[sp.csr_array] = []
    p_y: list[sp.csr_array] = []
    for a, t in enumerate(model.transitions):
        rows, cols, probs = nonzeros(t)
        keys_x, inv_x = np.unique(rows * n_x + x_of[cols], return_inverse=True)
        keys_y, inv_y = np.unique(rows * n_y + y_of[cols], return_inverse=True)
        marg_x = np.bincount(inv_x, weights=probs)
        marg_y = np.bincount(inv_y, weights=probs)
        total = np.bincount(rows, weights=probs, minlength=model.n_states)
        product_of_marginals = marg_x[inv_x] * marg_y[inv_y] / total[rows]
        error = np.abs(probs - product_of_marginals)
        count = np.bincount(rows, minlength=model.n_states)
        product = (np.bincount(keys_x // n_x, minlength=model.n_states)
                   * np.bincount(keys_y // n_y, minlength=model.n_states))
        bad_entries = np.flatnonzero(error > PROBABILITY_TOLERANCE)
        bad_rows = np.flatnonzero(count != product)
        if bad_entries.size:
            e = bad_entries[0]
            s = int(rows[e])
            detail = (f"T({model.states[cols[e]]!r} | s, a) = {probs[e]:.6g} but the product of its marginals "
                      f"is {product_of_marginals[e]:.6g}")
        elif bad_rows.size:
            s = int(bad_rows[0])
            detail = f"{count[s]} successors where the supports of the marginals make {product[s]} pairs"
        if bad_entries.size or bad_rows.size:
            raise ModelError(
                f"model {model.name!r}: T for action {model.actions[a]!r} from state {model.states[s]!r} "
                f"({factors.observed_name}={factors.observed_values[x_of[s]]!r}, "
                f"{factors.hidden_name}={factors.hidden_values[y_of[s]]!r}) does not factor as "
                f"P({factors.observed_name}'|s,a) P({factors.hidden_name}'|s,a): {detail}; choose factors whose "
                "next values are independent given the state and action")
        rows_x, rows_y = keys_x // n_x, keys_y // n_y
        lone_x = np.bincount(rows_x, minlength=model.n_states) == 1  # rows with a single x'
        lone_y = np.bincount(rows_y, minlength=model.n_states) == 1  # (then the other marginal is T itself)
        values_x = np.where(lone_y[rows_x], marg_x, np.where(lone_x[rows_x], 1.0, marg_x / total[rows_x]))
        values_y = np.where(lone_y[rows_y], 1.0, marg_y)
        p_x.append(sp.csr_array((values_x, (rows_x, keys_x % n_x)), shape=(model.n_states, n_x)))
        p_y.append(sp.csr_array((values_y, (rows_y, keys_y % n_y)), shape=(model.n_states, n_y)))
    return p_x, p_y


def check_observed_factor(model: TabularPOMDP, factors: StateFactors) -> None:
    """Raise :class:`ModelError` unless the agent of ``model`` always knows the value of X.

    X is known at the start when the initial belief sits on one x, and stays known when, for every
    action a, observation z and current x, all successors s' with T(s'|s,a) O(z|s',a) > 0 from
    states s with that x share one x'.
    """
    n_x = len(factors.observed_values)
    x_of = factors.observed
    start_x = np.unique(x_of[model.initial_belief > 0])
    if start_x.size > 1:
        raise ModelError(f"model {model.name!r}: the initial belief spreads over {start_x.size} values of the "
                         f"observed factor {factors.observed_name!r} "
                         f"({', '.join(factors.observed_values[i] for i in start_x[:4])}, ...); a fully observed "
                         "variable must start known: put all the initial mass on one value")
    for a, t in enumerate(model.transitions):
        rows, cols, _ = nonzeros(t)
        entry, z = np.nonzero(model.observation_probs[a][cols] > 0)
        keys = np.unique((z * n_x + x_of[rows[entry]]) * n_x + x_of[cols[entry]])
        groups = keys // n_x
        clash = np.flatnonzero(groups[1:] == groups[:-1])
        if clash.size:
            z_bad, x_bad = divmod(int(groups[clash[0]]), n_x)
            next_a, next_b = int(keys[clash[0]] % n_x), int(keys[clash[0] + 1] % n_x)
            raise ModelError(
                f"model {model.name!r}: the observed factor {factors.observed_name!r} is not known to the agent: "
                f"after action {model.actions[a]!r} from {factors.observed_name}="
                f"{factors.observed_values[x_bad]!r} and observation {model.observations[z_bad]!r} it can be "
                f"{factors.observed_values[next_a]!r} or {factors.observed_values[next_b]!r}; make the observation "
                "reveal it, or write the model without factors")

