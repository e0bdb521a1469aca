"""pomdp_py's POUCT on the generic tabular POMDP (an adapter, for cross-checking :mod:`.pomcp`).

PO-UCT is the tree search of Silver and Veness, "Monte-Carlo Planning in Large POMDPs", NIPS 2010,
as implemented by ``pomdp_py.POUCT`` (Zheng and Tellex, h2r/pomdp-py; tested with 1.3.5.1). The
:class:`TabularPOMDP` is wrapped as pomdp_py's TransitionModel, ObservationModel, RewardModel and
rollout PolicyModel, with states, actions and observations small hashable objects keyed by index;
every draw uses one ``numpy.random.Generator`` (POUCT itself breaks UCB ties by action order), so a
plan is reproducible given the seed when the budget is simulations. The root belief is a
``pomdp_py.Histogram`` of the exact state belief, rebuilt at every decision (no tree reuse).

Rewards. pomdp_py's R(s, a, s') is the expected reward given the end state,
sum_o O(o | s', a) R(s, a, s', o), when the model has ``outcome_rewards``, else R(s, a). A
``terminal`` state is made absorbing with reward 0 (POUCT has no notion of an episode ending).
POUCT pays state rewards only, so a rho-POMDP's belief reward rho_a(b) = max_v W_av . b is turned
into state rewards, as faithfully as stays cheap:

* an action that ends the episode from every state (``stop``) is split into one action per vector,
  "a, claiming v", paying R(s, a) + W_av(s). This is exact: the best claim at belief b earns
  max_v W_av . b, and the tree search picks the best claim (POMDP-IR's declare actions, Spaan,
  Gupta and Vaswani 2015; for the seed's mode reward, "stop and declare h" pays
  correct / (1 - gamma) when h is true). Any split action maps back to the tabular action.
* any other action (a snapshot) pays the tangent of rho_a at the current root belief b0:
  W_av*(s) with v* = argmax_v W_av . b0 (for the mode reward: ``correct`` when the state is the
  current mode). It is exact at the root and, rho being convex, a lower bound everywhere else.
  Splitting these too would be exact, but would multiply the actions by the number of vectors.

Rollouts pick a tabular action uniformly at random (as :class:`~armsearch.planners.pomcp.POMCP`'s
default does); a split action then claims the vector that is best at the root belief.

pomdp_py is imported lazily: this module imports without it, and :class:`PouctPlanner` raises an
:class:`~armsearch.pomdp.errors.ArmsearchError` naming the install command when it is missing.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from armsearch.planners.base import Decision
from armsearch.planners.pomcp import (
    check_budget,
    decision_of_action,
    default_max_depth,
    reward_range,
    transition_row,
)
from armsearch.pomdp.errors import ArmsearchError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.search.offline import FormulationChoice, build_tabular
from armsearch.search.structured import SearchModel

INSTALL_HINT = "pip install armsearch[pomdp-py] (or pip install pomdp-py)"


class PomdpPyMissing(ArmsearchError, ImportError):  # noqa: N818 (reads as the situation)
    """pomdp_py is not installed."""


def import_pomdp_py() -> Any:
    """The ``pomdp_py`` module, or :class:`PomdpPyMissing` naming the install command."""
    try:
        import pomdp_py
    except ImportError as exc:
        raise PomdpPyMissing(f"the pouct planner runs pomdp_py's POUCT, which is not installed: {INSTALL_HINT}") \
            from exc
    return pomdp_py


def pomdp_py_available() -> bool:
    try:
        import_pomdp_py()
    except PomdpPyMissing:
        return False
    return True


@cache
def _classes() -> dict[str, type]:
    """pomdp_py subclasses, built once pomdp_py is imported."""
    pomdp_py = import_pomdp_py()
    return {"State": _indexed(pomdp_py.State, "State"), "Action": _indexed(pomdp_py.Action, "Action"),
            "Observation": _indexed(pomdp_py.Observation, "Observation"), **_model_classes(pomdp_py),
            **_agent_classes(pomdp_py)}


def _indexed(base: type, kind: str) -> type:
    """A pomdp_py State/Action/Observation known by its index into our tabular model."""

    class Indexed(base):  # type: ignore[misc, valid-type]
        def __init__(self, index: int, name: str, base: int | None = None) -> None:
            self.index = index
            self.name = name
            self.base = base  # actions: the tabular action

        def __hash__(self) -> int:
            return self.index

        def __eq__(self, other: object) -> bool:
            return type(other) is type(self) and other.index == self.index  # type: ignore[attr-defined]

        def __repr__(self) -> str:
            return f"{kind}({self.name})"

    Indexed.__name__ = Indexed.__qualname__ = f"Indexed{kind}"
    return Indexed


def _model_classes(pomdp_py: Any) -> dict[str, type]:
    """pomdp_py's transition, observation and reward models, each asking a :class:`PouctModel`."""

    class Transitions(pomdp_py.TransitionModel):
        def __init__(self, adapter: PouctModel) -> None:
            self.adapter = adapter

        def probability(self, next_state: Any, state: Any, action: Any) -> float:
            return self.adapter.transition_probability(state.index, action.base, next_state.index)

        def sample(self, state: Any, action: Any) -> Any:
            return self.adapter.states[self.adapter.sample_next_state(state.index, action.base)]

        def get_all_states(self) -> list[Any]:
            return list(self.adapter.states)

    class Observations(pomdp_py.ObservationModel):
        def __init__(self, adapter: PouctModel) -> None:
            self.adapter = adapter

        def probability(self, observation: Any, next_state: Any, action: Any) -> float:
            return float(self.adapter.model.observation_probs[action.base, next_state.index, observation.index])

        def sample(self, next_state: Any, action: Any) -> Any:
            return self.adapter.observations[self.adapter.sample_observation(next_state.index, action.base)]

        def get_all_observations(self) -> list[Any]:
            return list(self.adapter.observations)

    class Rewards(pomdp_py.RewardModel):
        def __init__(self, adapter: PouctModel) -> None:
            self.adapter = adapter

        def sample(self, state: Any, action: Any, next_state: Any) -> float:
            return self.adapter.reward(state.index, action.index, next_state.index)

    return {"Transitions": Transitions, "Observations": Observations, "Rewards": Rewards}


def _agent_classes(pomdp_py: Any) -> dict[str, type]:
    """pomdp_py's rollout policy (uniform) and root belief (a Histogram), both drawing from a :class:`PouctModel`."""

    class UniformRollout(pomdp_py.RolloutPolicy):
        def __init__(self, adapter: PouctModel) -> None:
            self.adapter = adapter

        def get_all_actions(self, state: Any = None, history: Any = None) -> list[Any]:
            return self.adapter.actions

        def sample(self, state: Any) -> Any:
            return self.rollout(state, ())

        def rollout(self, state: Any, history: Any = None) -> Any:
            actions = self.adapter.rollout_actions
            return actions[int(self.adapter.uniform() * len(actions))]

    class ExactBelief(pomdp_py.Histogram):
        """A Histogram whose samples come from the adapter's generator."""

        def __init__(self, histogram: dict[Any, float], adapter: PouctModel) -> None:
            super().__init__(histogram)
            self.adapter = adapter
            self.support = list(histogram)
            self.cumulative = np.cumsum([histogram[s] for s in self.support]).tolist()

        def random(self) -> Any:
            u = self.adapter.uniform() * self.cumulative[-1]
            return self.support[min(bisect.bisect_right(self.cumulative, u), len(self.support) - 1)]

    return {"Rollout": UniformRollout, "Belief": ExactBelief}


@dataclass(frozen=True)
class PouctAction:
    """One action of the POUCT model: a tabular action, and for a split action the claimed vector."""

    base: int
    claim: int | None
    name: str


class PouctModel:
    """A :class:`TabularPOMDP` as pomdp_py models (see the module docstring for the belief rewards)."""

    def __init__(self, model: TabularPOMDP, rng: np.random.Generator) -> None:
        classes = _classes()
        self.model = model
        self.rng = rng
        self._uniforms: list[float] = []
        self._next_uniform = 0
        n_s = model.n_states
        self.terminal = (np.zeros(n_s, dtype=bool) if model.terminal is None
                         else np.asarray(model.terminal, dtype=bool))
        self.states = [classes["State"](s, name) for s, name in enumerate(model.states)]
        self.observations = [classes["Observation"](o, name) for o, name in enumerate(model.observations)]
        vectors = model.belief_rewards if model.has_belief_rewards else None
        final = self._final_actions()
        plan: list[PouctAction] = []
        for a, name in enumerate(model.actions):
            claims = 0 if vectors is None else len(vectors[a])
            if claims and final[a]:
                plan.extend(PouctAction(a, v, f"{name}|{v}") for v in range(claims))
            else:
                plan.append(PouctAction(a, None, name))
        self.plan = tuple(plan)
        self.actions = [classes["Action"](i, p.name, p.base) for i, p in enumerate(plan)]
        self._vectors = vectors
        # R(s, a, s') = sum_o O(o | s', a) R(s, a, s', o) when the model has outcome rewards
        self._expected_end = (None if model.outcome_rewards is None else
                              np.einsum("astz,atz->ast", model.outcome_rewards, model.observation_probs))
        self._state_rewards = model.rewards.tolist()
        self._terminal_list: list[bool] = self.terminal.tolist()
        self._belief_table: list[list[float]] = []
        self._rows: dict[int, tuple[list[int], list[float]]] = {}
        self._observation_rows: dict[int, list[float]] = {}
        self.set_root_belief(model.initial_belief)
        self.transition_model = classes["Transitions"](self)
        self.observation_model = classes["Observations"](self)
        self.reward_model = classes["Rewards"](self)
        self.rollout_policy = classes["Rollout"](self)

    def _final_actions(self) -> np.ndarray:
        """Actions that move every non-terminal state to a terminal state with probability 1."""
        live = ~self.terminal
        out = np.zeros(self.model.n_actions, dtype=bool)
        if not self.terminal.any():
            return out
        for a, t in enumerate(self.model.transitions):
            into_terminal = np.asarray(t[:, self.terminal].sum(axis=1)).ravel()
            out[a] = bool(np.all(into_terminal[live] >= 1.0 - 1e-9))
        return out

    # ------------------------------------------------------------------ the reward table at a root belief
    def set_root_belief(self, belief: np.ndarray) -> None:
        """Rebuild the belief part of every POUCT action's state reward: claims exactly, tangents at ``belief``."""
        table = np.zeros((len(self.plan), self.model.n_states))
        if self._vectors is not None:
            for i, p in enumerate(self.plan):
                vectors = self._vectors[p.base]
                if len(vectors):
                    table[i] = vectors[p.claim if p.claim is not None else int(np.argmax(vectors @ belief))]
        self._belief_table = table.tolist()
        # rollouts: a uniform tabular action; a split one claims the vector that is best at the root belief
        best_claim: dict[int, tuple[float, int]] = {}
        for i, p in enumerate(self.plan):
            if p.claim is not None:
                value = float(self._vectors[p.base][p.claim] @ belief)  # type: ignore[index]
                if p.base not in best_claim or value > best_claim[p.base][0]:
                    best_claim[p.base] = (value, i)
        self.rollout_actions = [self.actions[i] for i, p in enumerate(self.plan)
                                if p.claim is None or best_claim[p.base][1] == i]

    def reward(self, s: int, action: int, s_next: int) -> float:
        """R(s, a, s') of POUCT action ``action``, belief part included; 0 from a terminal state."""
        if self._terminal_list[s]:
            return 0.0
        base = self.plan[action].base
        state_part = (self._state_rewards[base][s] if self._expected_end is None
                      else float(self._expected_end[base, s, s_next]))
        return state_part + self._belief_table[action][s]

    # ------------------------------------------------------------------ sampling
    def uniform(self) -> float:
        i = self._next_uniform
        if i >= len(self._uniforms):
            self._uniforms = self.rng.random(4096).tolist()
            i = 0
        self._next_uniform = i + 1
        return self._uniforms[i]

    def reseed(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._uniforms = []
        self._next_uniform = 0

    def transition_probability(self, s: int, a: int, s_next: int) -> float:
        if self._terminal_list[s]:
            return float(s_next == s)
        return float(self.model.transitions[a][s, s_next])

    def sample_next_state(self, s: int, a: int) -> int:
        if self._terminal_list[s]:
            return s
        states, cumulative = transition_row(self.model, self._rows, s, a)
        if len(states) == 1:
            return states[0]
        return states[min(bisect.bisect_right(cumulative, self.uniform() * cumulative[-1]), len(states) - 1)]

    def sample_observation(self, s_next: int, a: int) -> int:
        key = a * self.model.n_states + s_next
        cumulative = self._observation_rows.get(key)
        if cumulative is None:
            cumulative = self._observation_rows[key] = np.cumsum(self.model.observation_probs[a, s_next]).tolist()
        return min(bisect.bisect_right(cumulative, self.uniform() * cumulative[-1]), len(cumulative) - 1)

    def root_histogram(self, belief: np.ndarray) -> Any:
        """The exact belief as a pomdp_py Histogram sampled with this model's generator."""
        support = np.flatnonzero(belief > 0)
        histogram = {self.states[s]: float(belief[s]) for s in support.tolist()}
        return _classes()["Belief"](histogram, self)


class POUCTAdapter:
    """Runs ``pomdp_py.POUCT`` on a :class:`TabularPOMDP` from a given state belief.

    ``max_depth`` counts steps from the root, as :class:`~armsearch.planners.pomcp.POMCP` does
    (pomdp_py's own ``max_depth`` is one less). ``exploration`` defaults to the one-step reward range.
    """

    def __init__(self, model: TabularPOMDP, *, simulations: int | None = 300, time_s: float | None = None,
                 max_depth: int | None = None, exploration: float | None = None,
                 seed: int | np.random.Generator | None = 0) -> None:
        check_budget("pouct", simulations, time_s, max_depth)
        self.pomdp_py = import_pomdp_py()
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.model = model
        self.adapter = PouctModel(model, rng)
        self.simulations = simulations
        self.time_s = time_s
        self.max_depth = int(max_depth) if max_depth is not None else default_max_depth(model.discount)
        self.exploration = float(exploration) if exploration is not None else reward_range(model)
        self.last_simulations = 0
        self.last_values: dict[str, float] = {}

    def reseed(self, rng: np.random.Generator) -> None:
        self.adapter.reseed(rng)

    def search(self, belief: np.ndarray) -> int:
        """The tabular action POUCT picks at the state belief ``belief`` (S,)."""
        b = np.asarray(belief, dtype=float)
        if b.shape != (self.model.n_states,) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise ArmsearchError(f"pouct: a belief must be a finite, non-negative vector of {self.model.n_states} "
                                 f"entries, got shape {b.shape}")
        b = np.where(self.adapter.terminal, 0.0, b)
        if not b.sum() > 0:
            raise ArmsearchError("pouct: the belief has no mass on a non-terminal state: the episode has ended")
        b = b / b.sum()
        adapter = self.adapter
        adapter.set_root_belief(b)
        pomdp_py = self.pomdp_py
        agent = pomdp_py.Agent(adapter.root_histogram(b), adapter.rollout_policy, adapter.transition_model,
                               adapter.observation_model, adapter.reward_model)
        planner = pomdp_py.POUCT(max_depth=self.max_depth - 1,
                                 planning_time=-1.0 if self.time_s is None else float(self.time_s),
                                 num_sims=-1 if self.simulations is None else int(self.simulations),
                                 discount_factor=float(self.model.discount), exploration_const=self.exploration,
                                 rollout_policy=adapter.rollout_policy)
        action = planner.plan(agent)
        self.last_simulations = int(planner.last_num_sims)
        self.last_values = {a.name: float(node.value) for a, node in agent.tree.children.items()
                            if node.num_visits > 0}
        return int(action.base)


class PouctPlanner:
    """pomdp_py's POUCT from the exact belief at every decision, on the scenario's tabular form.

    Needs pomdp_py (``pip install armsearch[pomdp-py]``). ``seed`` seeds the generator; :meth:`reseed`
    replaces it (the Monte Carlo evaluation calls it before each episode; :meth:`reset` keeps it).
    """

    name = "pouct"

    def __init__(self, search: SearchModel, *, formulation: FormulationChoice = "auto", simulations: int | None = 300,
                 time_s: float | None = None, max_depth: int | None = 20, exploration: float | None = None,
                 seed: int = 0) -> None:
        self.search = search
        self.tabular = build_tabular(search, formulation)
        self.pouct = POUCTAdapter(self.tabular.pomdp, simulations=simulations, time_s=time_s, max_depth=max_depth,
                                  exploration=exploration, seed=seed)
        self._declares = search.reward_kind == "declare"

    def reseed(self, rng: np.random.Generator) -> None:
        self.pouct.reseed(rng)

    def reset(self) -> None:
        """Nothing to forget: the tree is rebuilt at every decision (the generator is kept)."""

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        action = self.pouct.search(self.tabular.lift(belief, pose))
        return decision_of_action(self.tabular.viewpoint_of_action, self.tabular.declaration_of_action,
                                  action, self._declares)


__all__ = ["INSTALL_HINT", "POUCTAdapter", "PomdpPyMissing", "PouctModel", "PouctPlanner", "import_pomdp_py",
           "pomdp_py_available"]
