"""The POMDPX reader: :func:`read_pomdpx` and :func:`read_pomdpx_factored`.

Reads one state variable, or one observed and one hidden state variable, in the steps of
:func:`read_pomdpx_factored`: declarations, state layout, initial belief, transitions,
observations, rewards, then the model.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import FormatError, ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.pomdpx_factors import StateFactors
from armsearch.pomdp.pomdpx_tables import PomdpxDocument, Table, Var


def read_pomdpx(path: str | Path) -> TabularPOMDP:
    """Read a POMDPX file as a flat model (an observed factor becomes part of the joint state)."""
    return read_pomdpx_factored(path)[0]


def read_pomdpx_factored(path: str | Path) -> tuple[TabularPOMDP, StateFactors | None]:
    """Read a POMDPX file with one state variable, or one observed and one hidden state variable.

    With two, the joint states are ordered x-major and named ``{x}__{y}``; the factors are returned.
    Supports ``TBL`` parameters with value names, ``*`` and ``-`` in instances, numbers,
    ``identity`` and ``uniform`` tables; transitions depending on the previous state and the
    action, observations on the action and the next state, rewards on the action and the previous
    state (several reward variables are summed). Anything else raises :class:`FormatError`.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc.strerror})", source=str(path)) from exc
    doc = PomdpxDocument(data, str(path))
    discount = _discount(doc)
    declared = _declare_variables(doc)
    layout = _state_layout(doc, declared)
    belief = _initial_belief(doc, declared, layout)
    transitions = _transitions(doc, declared, layout)
    observations, obs = _observations(doc, declared, layout)
    rewards = _rewards(doc, declared, layout)
    state_names, factors = _state_names(layout)
    try:
        model = TabularPOMDP.from_arrays(state_names, declared.actions.values, observations, transitions, obs,
                                         rewards, discount, belief, name=doc.root.get("id") or path.stem)
    except ModelError as exc:
        raise FormatError(str(exc), source=str(path)) from exc
    return model, factors


@dataclass
class _StateVar:
    """A declared ``<StateVar>``: previous and current names, whether fully observed, value names."""

    prev: str
    curr: str
    observed: bool
    values: tuple[str, ...]


@dataclass
class _Declared:
    """The ``<Variable>`` block: every variable by name, the state, action, observation and reward variables."""

    element: ET.Element
    variables: dict[str, Var]
    states: list[_StateVar]
    actions: Var
    obs: Var | None
    rewards: list[str]


@dataclass
class _Layout:
    """Joint states: the state variables in order (observed first), and each one's value in each joint state."""

    order: list[_StateVar]
    joint: np.ndarray  # joint[i, s]: value of variable i in state s
    prev_index: dict[str, np.ndarray]
    curr_index: dict[str, np.ndarray]

    @property
    def n_states(self) -> int:
        return int(self.joint.shape[1])


def _discount(doc: PomdpxDocument) -> float:
    try:
        return float(doc.text(doc.child(doc.root, "Discount")))
    except ValueError:
        raise doc.error("<Discount> is not a number", doc.root.find("Discount")) from None


def _declare_variables(doc: PomdpxDocument) -> _Declared:
    """Read ``<Variable>``: state variables (previous and current names), one action, at most one observation."""
    declared = doc.child(doc.root, "Variable")
    variables: dict[str, Var] = {}
    states: list[_StateVar] = []
    actions_var = obs_var = None
    reward_vars: list[str] = []

    def declare(name: str, values: tuple[str, ...], element: ET.Element) -> Var:
        if name in variables:
            raise doc.error(f"variable {name!r} is declared twice", element)
        var = Var(name, values, {v: i for i, v in enumerate(values)})
        variables[name] = var
        return var

    for element in declared:
        if element.tag == "StateVar":
            prev, curr = element.get("vnamePrev"), element.get("vnameCurr")
            if not prev or not curr:
                raise doc.error("<StateVar> needs vnamePrev and vnameCurr", element)
            values = doc.values(element, "s")
            declare(prev, values, element)
            declare(curr, values, element)
            states.append(_StateVar(prev, curr, element.get("fullyObs", "false").strip().lower() == "true", values))
        elif element.tag in ("ActionVar", "ObsVar"):
            name = element.get("vname")
            if not name:
                raise doc.error(f"<{element.tag}> needs vname", element)
            if (actions_var if element.tag == "ActionVar" else obs_var) is not None:
                raise doc.error(f"only one <{element.tag}> is supported", element)
            var = declare(name, doc.values(element, "a" if element.tag == "ActionVar" else "o"), element)
            if element.tag == "ActionVar":
                actions_var = var
            else:
                obs_var = var
        elif element.tag == "RewardVar":
            name = element.get("vname")
            if not name:
                raise doc.error("<RewardVar> needs vname", element)
            reward_vars.append(name)
        else:
            raise doc.error(f"unknown variable element <{element.tag}>", element)
    if actions_var is None:
        raise doc.error("no <ActionVar> declared", declared)
    return _Declared(declared, variables, states, actions_var, obs_var, reward_vars)


def _state_layout(doc: PomdpxDocument, declared: _Declared) -> _Layout:
    """One state variable, or one observed and one hidden: joint states ordered x-major."""
    states = declared.states
    observed = [s for s in states if s.observed]
    hidden = [s for s in states if not s.observed]
    if not (len(states) == 1 or (len(observed) == 1 and len(hidden) == 1)):
        raise doc.error(f"{len(states)} state variables ({len(observed)} observed): this reader supports one, "
                        "or one observed and one hidden", declared.element)
    order = observed + hidden if len(states) == 2 else states
    sizes = [len(s.values) for s in order]
    joint = np.indices(sizes).reshape(len(sizes), -1)
    return _Layout(order, joint, {s.prev: joint[i] for i, s in enumerate(order)},
                   {s.curr: joint[i] for i, s in enumerate(order)})


def _functions(doc: PomdpxDocument, declared: _Declared, tag: str, inner: str) -> list[Table]:
    """The tables of every ``<inner>`` in every ``<tag>`` block."""
    blocks = doc.root.findall(tag)
    return [doc.table(e, declared.variables, reward=inner == "Func") for block in blocks for e in block.findall(inner)]


def _per_action(declared: _Declared, layout: _Layout, index: dict[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """One query per action: every joint state, with the action variable set to that action."""
    return [{declared.actions.name: np.full(layout.n_states, a), **index} for a in range(len(declared.actions.values))]


def _initial_belief(doc: PomdpxDocument, declared: _Declared, layout: _Layout) -> np.ndarray:
    """The product of one parentless table per state variable."""
    beliefs = {t.axes[-1].name: t for t in _functions(doc, declared, "InitialStateBelief", "CondProb")}
    belief = np.ones(layout.n_states)
    for i, var in enumerate(layout.order):
        table = beliefs.get(var.prev) or beliefs.get(var.curr)
        if table is None:
            raise doc.error(f"<InitialStateBelief> has no table for {var.prev!r}", doc.root)
        if len(table.axes) != 1:
            raise FormatError(f"the initial belief of {var.prev!r} has parents; only independent initial beliefs "
                              "are supported", source=doc.source, line=table.line)
        marginal = np.zeros(len(var.values))
        marginal[table.keys] = table.values
        belief = belief * marginal[layout.joint[i]]
    return belief


def _transitions(doc: PomdpxDocument, declared: _Declared, layout: _Layout) -> list[sp.csr_array]:
    """T per action: the product of one table per next-state variable."""
    trans = {t.axes[-1].name: t for t in _functions(doc, declared, "StateTransitionFunction", "CondProb")}
    factor_matrices: list[list[sp.csr_array]] = []
    for var in layout.order:
        table = trans.get(var.curr)
        if table is None:
            raise doc.error(f"<StateTransitionFunction> has no table for {var.curr!r}", doc.root)
        factor_matrices.append([doc.select(table, q, f"transition of {var.curr!r}")
                                for q in _per_action(declared, layout, layout.prev_index)])
    if len(layout.order) == 1:
        return factor_matrices[0]
    return [_joint_rows(px, py) for px, py in zip(*factor_matrices, strict=True)]


def _observations(doc: PomdpxDocument, declared: _Declared, layout: _Layout) -> tuple[tuple[str, ...], np.ndarray]:
    """Observation names and O (A, S, Z); without an ``<ObsVar>``, the one observation ``none``."""
    if declared.obs is None:
        return ("none",), np.ones((len(declared.actions.values), layout.n_states, 1))
    tables = _functions(doc, declared, "ObsFunction", "CondProb")
    if len(tables) != 1 or tables[0].axes[-1].name != declared.obs.name:
        raise doc.error(f"<ObsFunction> needs exactly one table, for {declared.obs.name!r}", doc.root)
    obs = np.stack([doc.select(tables[0], q, "observation function").toarray()
                    for q in _per_action(declared, layout, layout.curr_index)])
    return declared.obs.values, obs


def _rewards(doc: PomdpxDocument, declared: _Declared, layout: _Layout) -> np.ndarray:
    """R (A, S): the sum of the reward functions, one per declared ``<RewardVar>``."""
    rewards = np.zeros((len(declared.actions.values), layout.n_states))
    reward_tables = _functions(doc, declared, "RewardFunction", "Func")
    missing = sorted(set(declared.rewards) - {t.var for t in reward_tables})
    if missing:
        raise doc.error(f"<RewardVar> {', '.join(map(repr, missing))} has no <Func> in <RewardFunction>",
                        declared.element)
    for table in reward_tables:
        if table.var not in declared.rewards:
            raise FormatError(f"a reward function for {table.var!r}, which is not a declared <RewardVar>",
                              source=doc.source, line=table.line)
        dense = np.zeros(int(np.prod(table.sizes(), dtype=np.int64)))
        dense[table.keys] = table.values
        for a, q in enumerate(_per_action(declared, layout, layout.prev_index)):
            rewards[a] += dense[doc.rows(table.axes, q, "reward function", table.line)]
    return rewards


def _state_names(layout: _Layout) -> tuple[tuple[str, ...], StateFactors | None]:
    """Names of the joint states (``{x}__{y}`` with two variables) and the factors, if any."""
    if len(layout.order) == 1:
        return layout.order[0].values, None
    x, y = layout.order
    factors = StateFactors.product(x.prev.removesuffix("_0"), x.values, y.prev.removesuffix("_0"), y.values)
    return tuple(f"{x.values[i]}__{y.values[j]}" for i, j in factors.index), factors


def _joint_rows(p_x: sp.csr_array, p_y: sp.csr_array) -> sp.csr_array:
    """Row-wise outer products: out[s, x' * |Y| + y'] = p_x[s, x'] p_y[s, y'] (x-major joint columns)."""
    n_states, n_y = p_x.shape[0], p_y.shape[1]
    p_x, p_y = sp.csr_array(p_x), sp.csr_array(p_y)
    count_x, count_y = np.diff(p_x.indptr), np.diff(p_y.indptr)
    row_of_x = np.repeat(np.arange(n_states), count_x)
    repeats = count_y[row_of_x]  # each x entry pairs with every y entry of its row
    total = int(repeats.sum())
    x_entry = np.repeat(np.arange(p_x.nnz), repeats)
    starts = np.cumsum(repeats) - repeats
    offset = np.arange(total) - np.repeat(starts, repeats)
    y_entry = p_y.indptr[row_of_x[x_entry]] + offset
    return sp.csr_array((p_x.data[x_entry] * p_y.data[y_entry],
                         (row_of_x[x_entry], p_x.indices[x_entry] * n_y + p_y.indices[y_entry])),
                        shape=(n_states, p_x.shape[1] * n_y))
