"""The planner registry: one table of every planner, its factory, options, offline-policy use and standing.

:data:`REGISTRY` is the only place that says which planners exist, which need or use the offline policy and
what their options are; :func:`armsearch.planners.make_planner`, :mod:`armsearch.evaluation.specs`,
:mod:`armsearch.evaluation.montecarlo` and ``armsearch planners`` read it. ``standing`` is the measured result
against ``greedy`` from README.md's benchmark tables (snapshots, paired, luck removed where measured).
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from armsearch.errors import ArmsearchError, ConfigurationError

if TYPE_CHECKING:
    from armsearch.planners.base import Planner
    from armsearch.search.offline import ScenarioPolicy
    from armsearch.search.structured import SearchModel

OptionType = Literal["int", "float", "bool", "str", "object"]
OfflinePolicy = Literal["needs", "uses", "no"]
Verdict = Literal["beats greedy", "reference", "loses to greedy", "not compared on snapshots"]
Factory = Callable[["SearchModel", "ScenarioPolicy | None", dict[str, Any]], "Planner"]

_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


@dataclass(frozen=True)
class PlannerOption:
    """One keyword option of a planner: its type (``optional``: None allowed), default and meaning."""

    name: str
    type: OptionType
    default: Any
    meaning: str
    optional: bool = False
    choices: tuple[str, ...] = ()

    @property
    def type_name(self) -> str:
        base = " | ".join(repr(c) for c in self.choices) if self.choices else self.type
        return f"{base} | None" if self.optional else base

    def check(self, planner: str, value: Any) -> Any:
        """``value`` if it has this option's type, else a ConfigurationError naming the option and the fix."""
        if value is None and self.optional:
            return value
        kind = self.type
        ok = (kind == "object" or (kind == "bool" and isinstance(value, bool | np.bool_))
              or (kind == "int" and isinstance(value, numbers.Integral) and not isinstance(value, bool))
              or (kind == "float" and isinstance(value, numbers.Real) and not isinstance(value, bool))
              or (kind == "str" and isinstance(value, str) and (not self.choices or value in self.choices)))
        if not ok:
            raise ConfigurationError(f"planner {planner!r}: option {self.name} must be {self.type_name}, got "
                                     f"{value!r}; give {self.name}={self._example()} (default {self.default!r})")
        return value

    def parse(self, planner: str, text: str) -> Any:
        """The value of ``text`` (from a ``name@option=value`` spec), checked; ``none`` gives None if optional."""
        word = text.strip()
        try:
            if self.optional and word.lower() == "none":
                return None
            if self.type == "int":
                return self.check(planner, int(word))
            if self.type == "float":
                return self.check(planner, float(word))
            if self.type == "bool":
                if word.lower() not in (*_TRUE, *_FALSE):
                    raise ValueError(word)
                return word.lower() in _TRUE
            if self.type == "str":
                return self.check(planner, word)
        except ValueError as exc:
            if isinstance(exc, ConfigurationError):
                raise
            raise ConfigurationError(f"planner {planner!r}: option {self.name} must be {self.type_name}, got "
                                     f"{word!r}; give {self.name}={self._example()}") from None
        raise ConfigurationError(f"planner {planner!r}: option {self.name} takes a Python object and cannot be "
                                 f"written in a spec; pass it to armsearch.planner({planner!r}, search, "
                                 f"{self.name}=...)")

    def _example(self) -> str:
        if self.choices:
            return self.choices[0]
        return {"int": "3", "float": "0.5", "bool": "true", "str": "TEXT"}.get(self.type, "...")

    def to_json(self) -> dict[str, Any]:
        default = self.default if self.default is None or isinstance(self.default, bool | int | float | str) \
            else repr(self.default)
        return {"name": self.name, "type": self.type_name, "default": default, "meaning": self.meaning}


@dataclass(frozen=True)
class PlannerEntry:
    """A registry planner: ``factory(search, policy, options)`` builds it (see :meth:`build`)."""

    name: str
    factory: Factory
    summary: str
    verdict: Verdict
    standing: str
    offline_policy: OfflinePolicy = "no"
    options: tuple[PlannerOption, ...] = ()
    requires: str | None = None  #: the extra to install, when the planner needs an optional package

    @property
    def needs_policy(self) -> bool:
        """It cannot run without the offline policy."""
        return self.offline_policy == "needs"

    @property
    def uses_policy(self) -> bool:
        """It needs the offline policy or uses it when one is given."""
        return self.offline_policy != "no"

    @property
    def loses_to_greedy(self) -> bool:
        return self.verdict == "loses to greedy"

    def option(self, name: str) -> PlannerOption:
        for option in self.options:
            if option.name == name:
                return option
        raise ConfigurationError(f"planner {self.name!r}: unknown option(s) {name} (options: {self._names()}); "
                                 f"`armsearch planners` lists each planner's options")

    def _names(self) -> str:
        return ", ".join(o.name for o in self.options) or "none"

    def check_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` as a dict, each checked against its type; unknown names raise a ConfigurationError."""
        known = {o.name for o in self.options}
        unknown = [k for k in options if k not in known]
        if unknown:
            raise ConfigurationError(f"planner {self.name!r}: unknown option(s) {', '.join(unknown)} "
                                     f"(options: {self._names()}); `armsearch planners` lists each planner's "
                                     f"options")
        return {k: self.option(k).check(self.name, v) for k, v in options.items()}

    def parse_options(self, texts: Mapping[str, str]) -> dict[str, Any]:
        """Typed options from the ``option=value`` texts of a spec."""
        return {k: self.option(k).parse(self.name, v) for k, v in texts.items()}

    def build(self, search: SearchModel, policy: ScenarioPolicy | None = None, **options: Any) -> Planner:
        """The planner for ``search`` (the offline ``policy`` is required when :attr:`needs_policy`)."""
        checked = self.check_options(options)
        if self.needs_policy and policy is None:
            raise ArmsearchError(f"the {self.name} planner needs an offline policy: run `armsearch plan` first")
        return self.factory(search, policy if self.uses_policy else None, checked)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "summary": self.summary, "verdict": self.verdict, "standing": self.standing,
                "offline_policy": self.offline_policy, "requires": self.requires,
                "options": [o.to_json() for o in self.options]}


# ---------------------------------------------------------------------------- factories (imports deferred)


def _policy(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.policy import PolicyPlanner

    assert policy is not None
    return PolicyPlanner(policy, **options)


def _lookahead(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.lookahead import EndLeaf, EndValues, LookaheadPlanner, MaxLeaf, PolicyLeaf

    if policy is not None and "leaf" not in options:  # leaves: the better of stopping and the policy
        options = {**options, "leaf": MaxLeaf(EndLeaf(EndValues(search)), PolicyLeaf(policy))}
    return LookaheadPlanner(search, **options)


def _rollout(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.rollout import RolloutPlanner

    return RolloutPlanner(search, **options)


def _infogain(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.infogain import InformationLookaheadPlanner

    return InformationLookaheadPlanner(search, **options)


def _pomcp(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.pomcp import PomcpPlanner

    return PomcpPlanner(search, **options)


def _pouct(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
    from armsearch.planners.pouct import PouctPlanner  # an ArmsearchError naming the install command without pomdp_py

    return PouctPlanner(search, **options)


def _heuristic(name: str) -> Factory:
    def factory(search: SearchModel, policy: ScenarioPolicy | None, options: dict[str, Any]) -> Planner:
        from armsearch.planners.heuristics import make_heuristic_planner

        return make_heuristic_planner(name, search, **options)

    factory.__name__ = factory.__qualname__ = f"_heuristic_{name.replace('-', '_')}"
    return factory


# ---------------------------------------------------------------------------- the table


def _o(name: str, type_: OptionType, default: Any, meaning: str, optional: bool = False,
       choices: tuple[str, ...] = ()) -> PlannerOption:
    return PlannerOption(name, type_, default, meaning, optional, choices)


_SEED = _o("seed", "int", 0, "seed of the planner's own random numbers")
_FORMULATION = _o("formulation", "str", "auto", "tabular form searched (auto: camera in the action when motion is "
                  "free)", choices=("auto", "camera-in-action", "camera-in-state"))
_MIN_MASS = _o("min_mass", "float", 1e-9, "ends when no view holds this much probability")


def _tree_search(simulations: int, max_depth: int, depth_meaning: str) -> tuple[PlannerOption, ...]:
    """The options every Monte Carlo tree search on the tabular form takes, with its own defaults."""
    return (_FORMULATION,
            _o("simulations", "int", simulations, "simulations per decision (None: time_s only)", optional=True),
            _o("time_s", "float", None, "seconds per decision (None: simulations only)", optional=True),
            _o("max_depth", "int", max_depth, depth_meaning, optional=True),
            _o("exploration", "float", None, "UCB constant (None: the one-step reward range)", optional=True))

_ENTRIES: tuple[PlannerEntry, ...] = (
    PlannerEntry(
        "policy", _policy, "acts on the offline point-based solution (one-step lookahead on its alpha vectors)",
        "loses to greedy", "mode reward: +1.22 [+0.43, +2.01] snapshots against greedy on the built-in 6x8, "
        "+1.80 [+0.63, +2.97] at 10x10", "needs",
        (_o("lookahead", "bool", True, "one-step lookahead on the value function (false: the best vector's action)"),)),
    PlannerEntry(
        "lookahead", _lookahead, "online belief-tree search, leaves valued by the offline policy when given",
        "loses to greedy", "mode reward: +0.65 [-0.01, +1.31] snapshots against greedy on the built-in 6x8, "
        "+1.76 [+0.58, +2.94] at 10x10", "uses",
        (_o("depth", "int", 3, "snapshots looked ahead"),
         _o("width", "int", 2, "viewpoints per zoom level expanded (None: all)", optional=True),
         _o("expansions", "int", 400, "tree nodes expanded per decision (None: no limit)", optional=True),
         _o("time_budget_s", "float", None, "seconds per decision (None: no limit)", optional=True),
         _o("leaf", "object", None, "leaf evaluator (default: end values, or the policy's when given)", optional=True),
         _o("upper", "object", None, "upper-bound evaluator (default: the mode upper bound)", optional=True),
         _o("stop_rule", "bool", False, "search only until the scenario's stop rule"),
         _o("floor_rollouts", "int", 32, "greedy rollouts of the floor (0: no floor)"),
         _SEED)),
    PlannerEntry(
        "rollout", _rollout, "rollout over greedy: expands greedy's observation tree after each candidate snapshot",
        "beats greedy", "-0.28 [-0.31, -0.24] snapshots against greedy (luck removed) on the built-in 6x8, -0.23 "
        "[-0.40, -0.07] at 20x20, +0.10 at 10x10; at wrong_penalty=10 -0.45, -0.11 and -0.48; on moving objects "
        "(1000 paired episodes) -1.23 robot s on production-line at greedy's success, -2.19 at twice the speed, "
        "-0.34 on coupler; at twice the coupler's speed a tie in seconds, success 0.68 against 0.53", "no",
        (_o("candidates", "int", None, "viewpoints per zoom level tried besides greedy's (None: 3 static, 1 "
            "drifting)", optional=True),
         _o("estimator", "str", "tree", "cost-to-go: greedy's observation tree or sampled rollouts",
            choices=("tree", "sampled")),
         _o("rollouts", "int", 48, "scenarios per candidate (estimator=sampled)"),
         _o("horizon", "int", None, "snapshots looked ahead (None: the scenario's max_snapshots)", optional=True),
         _o("margin", "float", 2.0, "paired standard errors to leave greedy's choice (sampled; None: argmin)",
            optional=True),
         _o("wrong_penalty", "float", None, "price of a wrong declaration in snapshots (None: the scenario's)",
            optional=True),
         _o("min_weight", "float", None, "tree branches lighter than this are pruned (None: 1e-3 static, 3e-2 "
            "drifting)", optional=True),
         _o("max_nodes", "int", None, "tree nodes per depth (None: 4096 static, 128 drifting)", optional=True),
         _o("leaf_per_bit", "float", 1.5, "snapshots charged per bit left at a pruned branch"),
         _SEED)),
    PlannerEntry(
        "infogain", _infogain, "two-step lookahead on the information gained; a positive close-up ends the search",
        "beats greedy", "-0.38 [-0.42, -0.35] snapshots against greedy (luck removed) on the built-in 6x8; ties at "
        "10x10 (-0.01 [-0.05, +0.02]) and 20x20 (-0.08 [-0.25, +0.09])", "no",
        (_o("weight", "float", 0.3, "weight of the second step"),
         _o("candidates", "int", 32, "viewpoints per zoom level (None: all)", optional=True),
         _o("min_gain_bits", "float", 1e-6, "ends when no snapshot gains this many bits"))),
    PlannerEntry(
        "pomcp", _pomcp, "POMCP (Monte Carlo tree search) on the scenario's tabular POMDP",
        "loses to greedy", "+4.59 [+3.79, +5.40] snapshots against greedy on the built-in 6x8, +11.57 [+9.71, "
        "+13.43] at 10x10 (500 simulations)", "no",
        (*_tree_search(500, 25, "steps from the root (None: where gamma^d < 0.01)"),
         _o("rollout_policy", "object", None, "rollout_policy(state, rng) -> action (None: uniform)", optional=True),
         _o("exact_depth", "int", 1, "nodes this deep carry exact beliefs (None: all)", optional=True),
         _o("rollout_belief", "str", "propagate", "rollouts carry particles or pay rho at the leaf",
            choices=("propagate", "frozen")),
         _o("particles", "int", 128, "particles per bag and rollout"),
         _SEED)),
    PlannerEntry(
        "pouct", _pouct, "pomdp_py's POUCT on the scenario's tabular POMDP",
        "loses to greedy", "not in the benchmark tables; the same tree search as pomcp, which loses to greedy on "
        "every benchmark", "no",
        (*_tree_search(300, 20, "steps from the root"), _SEED), requires="pomdp-py"),
    PlannerEntry(
        "greedy", _heuristic("greedy"), "one-step information gain per cost (per second with [timing])",
        "reference", "the reference of every paired difference", "no",
        (_o("min_gain_bits", "float", 1e-6, "ends when no snapshot gains this many bits"),
         _o("min_cost", "float", 1e-9, "floor of a snapshot's cost"))),
    PlannerEntry(
        "index", _heuristic("index"), "Blackwell's index rule over the close-up viewpoints",
        "loses to greedy", "+2.96 [+2.91, +3.00] snapshots against greedy (luck removed) on the built-in 6x8, "
        "+9.06 at 10x10; ties greedy where it is optimal (1x1 views, no false alarms)", "no",
        (_o("min_detection", "float", 1e-12, "ends when no view detects with this probability"),
         _o("min_cost", "float", 1e-9, "floor of a snapshot's cost"))),
    PlannerEntry(
        "raster", _heuristic("raster"), "close-up views row by row",
        "loses to greedy", "+3.97 [+3.93, +4.02] snapshots against greedy (luck removed) on the built-in 6x8, "
        "+10.26 at 10x10, +17.82 at 20x20", "no",
        (_MIN_MASS, _o("passes", "int", None, "passes over the table (None: no limit)", optional=True))),
    PlannerEntry(
        "coarse-to-fine", _heuristic("coarse-to-fine"), "the coarsest zoom first, then finer where it saw",
        "loses to greedy", "+0.35 [+0.30, +0.41] snapshots against greedy (luck removed) on the built-in 6x8, "
        "+0.85 at 10x10, +1.54 at 20x20", "no",
        (_o("confident", "float", 0.8, "mass in a view that moves the search to the next zoom"), _MIN_MASS)),
    PlannerEntry(
        "flow-sweep", _heuristic("flow-sweep"), "coarse tiles from the downstream end against the flow, then "
        "coarse-to-fine", "not compared on snapshots", "a moving-object baseline: +2.3 to +3.6 robot s against "
        "greedy on production-line and coupler and at twice their speeds (1000 paired episodes), at a lower or equal "
        "success", "no",
        (_o("confident", "float", 0.8, "mass in a view that moves the search to the next zoom"), _MIN_MASS)),
)

#: Every registry planner by name, in the order listed (the offline policy first).
REGISTRY: Mapping[str, PlannerEntry] = MappingProxyType({entry.name: entry for entry in _ENTRIES})
PLANNER_NAMES: tuple[str, ...] = tuple(REGISTRY)


def planner_entry(name: str) -> PlannerEntry:
    """The registry entry of ``name`` (options after an ``@`` are ignored here); an unknown name raises a
    ConfigurationError listing the planners."""
    try:
        return REGISTRY[name.split("@", 1)[0].strip()]
    except KeyError:
        raise ConfigurationError(f"unknown planner {name!r}; choose one of: {', '.join(PLANNER_NAMES)}") from None


def parse_spec(text: str) -> tuple[str, dict[str, Any]]:
    """``name@option=value[@option=value...]`` as the registry name and its typed options (checked)."""
    name, *parts = (p.strip() for p in text.split("@"))
    entry = planner_entry(name)
    texts: dict[str, str] = {}
    for part in parts:
        key, equals, value = part.partition("=")
        if not equals or not key.strip():
            raise ConfigurationError(f"planner spec {text!r}: {part!r} is not option=value; write "
                                     f"{name}@option=value (options: {entry._names()})")
        texts[key.strip()] = value
    return name, entry.parse_options(texts)


__all__ = ["PLANNER_NAMES", "REGISTRY", "PlannerEntry", "PlannerOption", "parse_spec", "planner_entry"]
