"""The POMDPX writer: :func:`write_pomdpx` and :func:`format_pomdpx`, flat or with state factors.

See :mod:`armsearch.pomdp.pomdpx` for the layout written.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from armsearch.pomdp.cassandra import check_standard_model
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.pomdpx_compact import compact_entries, format_number
from armsearch.pomdp.pomdpx_factors import (
    StateFactors,
    check_observed_factor,
    check_token,
    factor_transitions,
    nonzeros,
)

#: Variable names used for the action, observation and reward, and for an unfactored state.
ACTION_VAR = "action"
OBS_VAR = "obs"
REWARD_VAR = "reward"
STATE_VAR = "state"


def write_pomdpx(model: TabularPOMDP, path: str | Path, *, factors: StateFactors | None = None) -> None:
    """Write ``model`` as a POMDPX file (see :func:`format_pomdpx`)."""
    Path(path).write_text(_format(model, factors, stacklevel=4), encoding="utf-8")


def format_pomdpx(model: TabularPOMDP, *, factors: StateFactors | None = None) -> str:
    """The POMDPX text of ``model``: one hidden state variable, or ``factors`` (X observed, Y hidden).

    With factors, raises :class:`ModelError` unless T factors as P(x'|x,y,a) P(y'|x,y,a), X starts
    known (the initial belief puts all its mass on one x) and stays known (x' is fixed by x, a and
    the observation), because a fully observed variable in POMDPX is seen by the agent: anything
    else would be another problem. Rewards that depend on the end state and the observation are
    written as their expectation R(s, a), which leaves every value and policy unchanged.
    Belief-dependent (rho-POMDP) rewards cannot be written; the terminal mask is not part of the
    format (APPL finds absorbing states itself) and is dropped with a :class:`FormatWarning`.
    """
    return _format(model, factors, stacklevel=4)


def _format(model: TabularPOMDP, factors: StateFactors | None, stacklevel: int) -> str:
    check_standard_model(model, "POMDPX", stacklevel=stacklevel)
    if not model.discount < 1.0:
        raise ModelError(f"model {model.name!r} has discount {model.discount:g}: POMDPX (APPL's schema) needs a "
                         "discount below 1; solve a finite horizon another way or lower the discount")
    for kind, names in (("state", model.states), ("action", model.actions), ("observation", model.observations)):
        if factors is None or kind != "state":
            for name in names:
                check_token(name, kind)
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<pomdpx version="0.1" id={quoteattr(model.name or "model")} '
        'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="pomdpx.xsd">',
        f"<Description>{escape(model.summary())}; written by armsearch</Description>",
        f"<Discount>{format_number(model.discount)}</Discount>",
    ]
    if factors is None:
        parts += _flat_body(model)
    else:
        parts += _factored_body(model, factors)
    parts.append("</pomdpx>")
    return "\n".join(parts) + "\n"



def _value_enum(values: Sequence[str]) -> str:
    return f"<ValueEnum>{escape(' '.join(values))}</ValueEnum>"


def _variables(state_vars: list[tuple[str, Sequence[str], bool]], model: TabularPOMDP) -> list[str]:
    lines = ["<Variable>"]
    for name, values, observed in state_vars:
        lines.append(f'<StateVar vnamePrev={quoteattr(name + "_0")} vnameCurr={quoteattr(name + "_1")} '
                     f'fullyObs="{str(observed).lower()}">{_value_enum(values)}</StateVar>')
    lines += [f'<ObsVar vname="{OBS_VAR}">{_value_enum(model.observations)}</ObsVar>',
              f'<ActionVar vname="{ACTION_VAR}">{_value_enum(model.actions)}</ActionVar>',
              f'<RewardVar vname="{REWARD_VAR}"/>', "</Variable>"]
    return lines


def _belief(var: str, probabilities: np.ndarray) -> str:
    table = " ".join(format_number(p) for p in probabilities)
    return (f"<CondProb><Var>{escape(var)}_0</Var><Parent>null</Parent><Parameter type=\"TBL\">"
            f"<Entry><Instance>-</Instance><ProbTable>{table}</ProbTable></Entry></Parameter></CondProb>")


def _entries(columns: Sequence[np.ndarray], values: np.ndarray, table: str) -> list[str]:
    """One ``<Entry>`` per row: the instance is the columns' escaped names joined by spaces."""
    instances = columns[0].astype(object)
    for column in columns[1:]:
        instances = instances + " " + column.astype(object)
    return [f"<Entry><Instance>{inst}</Instance><{table}>{format_number(v)}</{table}></Entry>"
            for inst, v in zip(instances, values.tolist(), strict=True)]


def _function(kind: str, var: str, parents: str, entries: list[str]) -> list[str]:
    return [f"<{kind}><Var>{escape(var)}</Var><Parent>{escape(parents)}</Parent><Parameter type=\"TBL\">", *entries,
            f"</Parameter></{kind}>"]



def _names(values: Sequence[str]) -> np.ndarray:
    return np.array([escape(v) for v in values], dtype=object)


def _reward_entries(model: TabularPOMDP, state_columns: list[np.ndarray]) -> list[str]:
    """Rewards R(a, s) as entries; ``state_columns`` give the instance names of each state."""
    a, s = np.nonzero(model.rewards)
    if a.size == 0:  # an empty table might not parse; one explicit zero says "no reward"
        a, s = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
    actions = _names(model.actions)
    return _entries([actions[a], *(column[s] for column in state_columns)], model.rewards[a, s], "ValueTable")


def _observation_function(model: TabularPOMDP, columns: list[np.ndarray], state_parents: str) -> list[str]:
    """The ObsFunction; without the action among its parents when every action observes alike."""
    obs = model.observation_probs
    actions, observations = _names(model.actions), _names(model.observations)
    shared = bool(np.all(obs == obs[0]))
    entries: list[str] = []
    for a in [0] if shared else range(model.n_actions):
        end, z = np.nonzero(obs[a])
        prefix = [] if shared else [np.full(end.size, actions[a], dtype=object)]
        entries += _entries([*prefix, *(column[end] for column in columns), observations[z]], obs[a][end, z],
                            "ProbTable")
    return _function("CondProb", OBS_VAR, state_parents if shared else f"{ACTION_VAR} {state_parents}", entries)


def _flat_body(model: TabularPOMDP) -> list[str]:
    states, actions = _names(model.states), _names(model.actions)
    lines = _variables([(STATE_VAR, model.states, False)], model)
    lines += ["<InitialStateBelief>", _belief(STATE_VAR, model.initial_belief), "</InitialStateBelief>"]
    transition: list[str] = []
    for a, t in enumerate(model.transitions):
        rows, cols, probs = nonzeros(t)
        transition += _entries([np.full(rows.size, actions[a], dtype=object), states[rows], states[cols]],
                               probs, "ProbTable")
    lines += ["<StateTransitionFunction>",
              *_function("CondProb", f"{STATE_VAR}_1", f"{ACTION_VAR} {STATE_VAR}_0", transition),
              "</StateTransitionFunction>", "<ObsFunction>",
              *_observation_function(model, [states], f"{STATE_VAR}_1"),
              "</ObsFunction>", "<RewardFunction>",
              *_function("Func", REWARD_VAR, f"{ACTION_VAR} {STATE_VAR}_0", _reward_entries(model, [states])),
              "</RewardFunction>"]
    return lines



def _factored_body(model: TabularPOMDP, factors: StateFactors) -> list[str]:
    p_x, p_y = factor_transitions(model, factors)
    check_observed_factor(model, factors)
    x_name, y_name = factors.observed_name, factors.hidden_name
    taken = {ACTION_VAR, OBS_VAR, REWARD_VAR}
    for name in (x_name, y_name):
        if {name, f"{name}_0", f"{name}_1"} & taken:
            raise ModelError(f"state factor name {name!r} collides with the POMDPX variables "
                             f"{sorted(taken)}; rename it")
    x_values, y_values = _names(factors.observed_values), _names(factors.hidden_values)
    actions, observations = _names(model.actions), _names(model.observations)
    x_of, y_of = factors.observed, factors.hidden
    b = model.initial_belief
    belief_x = (np.bincount(x_of, weights=b, minlength=len(x_values)) > 0).astype(float)  # X starts known
    belief_y = np.bincount(y_of, weights=b, minlength=len(y_values))  # so b = b_x b_y exactly

    lines = _variables([(x_name, factors.observed_values, True), (y_name, factors.hidden_values, False)], model)
    lines += ["<InitialStateBelief>", _belief(x_name, belief_x), _belief(y_name, belief_y), "</InitialStateBelief>"]
    trans_x: list[str] = []
    trans_y: list[str] = []
    for a in range(model.n_actions):
        for marginal, target, out, same in ((p_x[a], x_values, trans_x, 0), (p_y[a], y_values, trans_y, 1)):
            coo = marginal.tocoo()
            coords = np.column_stack([x_of[coo.row], y_of[coo.row], coo.col])
            out += compact_entries(coords, coo.data, [x_values, y_values, target], actions[a], "ProbTable",
                                   identity=same)

    obs = model.observation_probs
    shared = bool(np.all(obs == obs[0]))  # then the action is not a parent
    observation: list[str] = []
    for a in [0] if shared else range(model.n_actions):
        end, z = np.nonzero(obs[a])
        observation += compact_entries(np.column_stack([x_of[end], y_of[end], z]), obs[a][end, z],
                                       [x_values, y_values, observations], "" if shared else actions[a],
                                       "ProbTable")
    reward: list[str] = []
    for a in range(model.n_actions):
        (s,) = np.nonzero(model.rewards[a])
        reward += compact_entries(np.column_stack([x_of[s], y_of[s]]), model.rewards[a][s], [x_values, y_values],
                                  actions[a], "ValueTable", child=False)
    if not reward:  # an empty table might not parse; one explicit zero says "no reward"
        reward = [f"<Entry><Instance>{actions[0]} {x_values[0]} {y_values[0]}</Instance><ValueTable>0.0</ValueTable>"
                  "</Entry>"]
    previous = f"{ACTION_VAR} {x_name}_0 {y_name}_0"
    next_state = f"{x_name}_1 {y_name}_1"
    lines += ["<StateTransitionFunction>",
              *_function("CondProb", f"{x_name}_1", previous, trans_x),
              *_function("CondProb", f"{y_name}_1", previous, trans_y),
              "</StateTransitionFunction>", "<ObsFunction>",
              *_function("CondProb", OBS_VAR, next_state if shared else f"{ACTION_VAR} {next_state}", observation),
              "</ObsFunction>", "<RewardFunction>",
              *_function("Func", REWARD_VAR, previous, reward),
              "</RewardFunction>"]
    return lines
