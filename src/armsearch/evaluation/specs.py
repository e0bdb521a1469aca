"""Picklable planner specs: what :func:`armsearch.evaluation.montecarlo.evaluate_planners` sends to its workers.

A spec has a ``name`` (the label of its results), ``build(search)`` (the planner, made inside the worker) and
``describe()`` (its JSON summary); :class:`PlannerSpecLike` is that protocol. :class:`PlannerSpec` wraps a
factory; :class:`PolicySpec` carries an offline policy's alpha vectors.

For the planner registry (:data:`armsearch.planners.registry.REGISTRY`), :func:`planner_spec` turns a registry
name or a ``name@option=value[@option=value...]`` spec (options typed and checked by the registry entry) and the
offline policy, when there is one, into a spec:

* ``"policy"``: a :class:`PolicySpec` (alpha vectors, rebuilt there);
* a planner that uses the offline policy (``lookahead``: its leaves valued by the policy) when a
  policy is given: a :class:`RegistryPolicySpec`, which rebuilds the policy with the PolicySpec's own
  code and calls ``make_planner(name, search, policy)``;
* every other name: a :class:`PlannerSpec` over
  :func:`registry_planner`, a module-level function, so the spec pickles by reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import import_module
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from armsearch.evaluation.errors import EvaluationError
from armsearch.planners import REGISTRY, make_planner
from armsearch.planners.registry import parse_spec, planner_entry

if TYPE_CHECKING:
    from armsearch.planners.base import Planner
    from armsearch.search.offline import ScenarioPolicy
    from armsearch.search.structured import SearchModel


# ---------------------------------------------------------------------------- specs


class PlannerSpecLike(Protocol):
    """A picklable description of a planner, built into a :class:`Planner` inside the worker."""

    @property
    def name(self) -> str:
        """The label of the planner's results (unique within an evaluation)."""
        ...

    def build(self, search: SearchModel) -> Planner: ...

    def describe(self) -> dict[str, Any]: ...


def _resolve(factory: str | Callable[..., Planner]) -> Callable[..., Planner]:
    if callable(factory):
        return factory
    module_name, _, attribute = factory.partition(":")
    if not module_name or not attribute:
        raise EvaluationError(f"planner factory {factory!r} must be 'package.module:callable'")
    try:
        return getattr(import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise EvaluationError(f"cannot import planner factory {factory!r}: {exc}") from exc


def _factory_name(factory: str | Callable[..., Planner]) -> str:
    if isinstance(factory, str):
        return factory
    return f"{getattr(factory, '__module__', '?')}:{getattr(factory, '__qualname__', repr(factory))}"


@dataclass(frozen=True)
class PlannerSpec:
    """``factory(search, **options)`` makes the planner; ``factory`` is a ``"module:callable"`` path or a
    callable picklable by reference (a module-level function or class, e.g. a planner class whose
    constructor takes the SearchModel first). ``name`` labels its results."""

    name: str
    factory: str | Callable[..., Planner]
    options: Mapping[str, Any] = field(default_factory=dict)

    def build(self, search: SearchModel) -> Planner:
        return _resolve(self.factory)(search, **dict(self.options))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "factory", "factory": _factory_name(self.factory),
                "options": {k: _jsonable(v) for k, v in self.options.items()}}


@dataclass(frozen=True, eq=False)
class PolicySpec:
    """An offline policy (alpha vectors and actions, already solved) for the registry's ``policy`` planner: the
    worker rebuilds the tabular form of the scenario and wraps the vectors, without solving again."""

    name: str
    alphas: np.ndarray
    actions: np.ndarray
    formulation: str
    solver: str = ""
    lower: float = math.nan
    upper: float = math.nan
    seconds: float = math.nan
    lookahead: bool = True

    @classmethod
    def from_policy(cls, policy: Any, name: str = "policy", lookahead: bool = True) -> PolicySpec:
        """From a :class:`armsearch.search.offline.ScenarioPolicy`."""
        return cls(name, np.asarray(policy.policy.alphas), np.asarray(policy.policy.actions),
                   policy.tabular.formulation, policy.solver, float(policy.lower), float(policy.upper),
                   float(policy.seconds), lookahead)

    def scenario_policy(self, search: SearchModel) -> ScenarioPolicy:
        """The :class:`~armsearch.search.offline.ScenarioPolicy` of these vectors over ``search``'s tabular form."""
        from armsearch.pomdp.policy import AlphaVectorPolicy
        from armsearch.search.offline import ScenarioPolicy, build_tabular

        tabular = build_tabular(search, self.formulation)  # type: ignore[arg-type]
        vectors = AlphaVectorPolicy(self.alphas, self.actions)
        if vectors.n_states != tabular.pomdp.n_states:
            raise EvaluationError(f"policy spec {self.name!r}: its vectors cover {vectors.n_states} states "
                                  f"but the scenario's {self.formulation} model has "
                                  f"{tabular.pomdp.n_states}; solve it again for this scenario")
        return ScenarioPolicy(tabular, vectors, self.solver, self.lower, self.upper, self.seconds)

    def build(self, search: SearchModel) -> Planner:
        return make_planner("policy", search, self.scenario_policy(search), lookahead=self.lookahead)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "policy", "solver": self.solver, "formulation": self.formulation,
                "alpha_vectors": len(self.alphas), "lower": _jsonable(self.lower),
                "upper": _jsonable(self.upper), "lookahead": self.lookahead}


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


# ---------------------------------------------------------------------------- registry planners


#: Registry planners that use the offline policy when one is given (without needing it).
POLICY_AWARE_PLANNERS: frozenset[str] = frozenset(n for n, e in REGISTRY.items() if e.offline_policy == "uses")


def uses_offline_policy(name: str) -> bool:
    """Whether the registry planner ``name`` needs or uses the offline policy when there is one."""
    entry = REGISTRY.get(name)
    return entry is not None and entry.uses_policy


def registry_planner(search: SearchModel, *, planner: str, **options: Any) -> Planner:
    """``make_planner(planner, search, **options)``: the factory of registry :class:`PlannerSpec` objects."""
    return make_planner(planner, search, **options)


@dataclass(frozen=True, eq=False)
class RegistryPolicySpec:
    """A registry planner built with the offline policy (e.g. ``lookahead`` with policy leaves): the worker
    rebuilds the policy from ``policy`` (a :class:`PolicySpec`) and calls ``make_planner``."""

    name: str
    planner: str
    policy: PolicySpec
    options: Mapping[str, Any] = field(default_factory=dict)

    def build(self, search: SearchModel) -> Planner:
        return make_planner(self.planner, search, self.policy.scenario_policy(search), **dict(self.options))

    def describe(self) -> dict[str, Any]:
        policy = self.policy.describe()
        return {"name": self.name, "kind": "registry+policy", "planner": self.planner,
                "options": {k: _jsonable(v) for k, v in self.options.items()},
                "policy": {k: v for k, v in policy.items() if k not in ("name", "kind", "lookahead")}}


def planner_spec(name: str, policy: ScenarioPolicy | None = None, *, label: str | None = None,
                 **options: Any) -> PlannerSpecLike:
    """The picklable spec of registry planner ``name`` (results labelled ``label``, default ``name``).

    ``name`` may carry options, ``rollout@wrong_penalty=10``; ``options`` are added to them. Both are checked
    against the registry entry's option types (a ConfigurationError names a bad one). ``policy`` is required by
    the planners that need it, used by those that can use it and ignored by the others.
    """
    label = name if label is None else label
    entry = planner_entry(name)
    if "@" in name:
        name, parsed = parse_spec(name)
        options = {**parsed, **options}
    options = entry.check_options(options)
    if entry.needs_policy and policy is None:
        raise EvaluationError(f"the {name} planner needs an offline policy: give --policy or a solver budget")
    if name == "policy":
        default = entry.option("lookahead").default
        return PolicySpec.from_policy(policy, name=label, lookahead=bool(options.get("lookahead", default)))
    if policy is not None and entry.uses_policy:
        return RegistryPolicySpec(label, name, PolicySpec.from_policy(policy, name=f"{label}:policy"), options)
    return PlannerSpec(label, registry_planner, {"planner": name, **options})


__all__ = ["POLICY_AWARE_PLANNERS", "PlannerSpec", "PlannerSpecLike", "PolicySpec", "RegistryPolicySpec",
           "planner_spec", "registry_planner", "uses_offline_policy"]
