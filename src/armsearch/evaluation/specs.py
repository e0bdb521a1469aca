"""Picklable planner specs for the planner registry (:data:`armsearch.planners.registry.REGISTRY`).

:func:`planner_spec` turns a registry name or a ``name@option=value[@option=value...]`` spec (options typed
and checked by the registry entry) and the offline policy, when there is one, into the spec
:func:`armsearch.evaluation.montecarlo.evaluate_planners` sends to its workers:

* ``"policy"``: a :class:`~armsearch.evaluation.montecarlo.PolicySpec` (alpha vectors, rebuilt there);
* a planner that uses the offline policy (``lookahead``: its leaves valued by the policy) when a
  policy is given: a :class:`RegistryPolicySpec`, which rebuilds the policy with the PolicySpec's own
  code and calls ``make_planner(name, search, policy)``;
* every other name: a :class:`~armsearch.evaluation.montecarlo.PlannerSpec` over
  :func:`registry_planner`, a module-level function, so the spec pickles by reference.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from armsearch.evaluation.montecarlo import EvaluationError, PlannerSpec, PlannerSpecLike, PolicySpec, _jsonable
from armsearch.planners import PLANNER_NAMES, REGISTRY, make_planner
from armsearch.planners.registry import parse_spec

if TYPE_CHECKING:
    from armsearch.planners.base import Planner
    from armsearch.search.planning import ScenarioPolicy
    from armsearch.search.structured import SearchModel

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
    if "@" in name:
        if name.split("@", 1)[0].strip() not in PLANNER_NAMES:
            raise EvaluationError(f"unknown planner {name!r}; choose among: {', '.join(PLANNER_NAMES)}")
        name, parsed = parse_spec(name)
        options = {**parsed, **options}
    if name not in PLANNER_NAMES:
        raise EvaluationError(f"unknown planner {name!r}; choose among: {', '.join(PLANNER_NAMES)}")
    entry = REGISTRY[name]
    options = entry.check_options(options)
    if entry.needs_policy and policy is None:
        raise EvaluationError(f"the {name} planner needs an offline policy: give --policy or a solver budget")
    if name == "policy":
        default = entry.option("lookahead").default
        return PolicySpec.from_policy(policy, name=label, lookahead=bool(options.get("lookahead", default)))
    if policy is not None and entry.uses_policy:
        return RegistryPolicySpec(label, name, PolicySpec.from_policy(policy, name=f"{label}:policy"), options)
    return PlannerSpec(label, registry_planner, {"planner": name, **options})


__all__ = ["POLICY_AWARE_PLANNERS", "RegistryPolicySpec", "planner_spec", "registry_planner", "uses_offline_policy"]
