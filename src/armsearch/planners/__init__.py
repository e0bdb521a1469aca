"""Planners: one :class:`Planner` protocol (belief + camera pose -> next viewpoint or the end).

``policy`` acts on an offline point-based solution; ``lookahead`` searches the belief tree online
(its leaves valued by the offline solution when one is given); ``rollout`` improves on the greedy
policy by expanding its observation tree after each candidate snapshot (the expected snapshots to the
stop rule plus a price per wrong declaration); ``infogain`` looks two snapshots ahead on
the information gained, knowing that a positive close-up ends the search; ``pomcp`` runs Monte Carlo tree search
(POMCP) on the scenario's tabular POMDP and ``pouct`` pomdp_py's POUCT on it (needs pomdp_py); the
baselines (``greedy``, ``index``, ``raster``, ``coarse-to-fine``, ``flow-sweep``) need only the search
model. Every planner plans on the belief at the last picture and, for a drifting object, predicts it
to each candidate's picture (:meth:`armsearch.search.SearchModel.interval_s`).
"""

from __future__ import annotations

from typing import Any

from armsearch.planners.base import Decision, Planner
from armsearch.planners.heuristics import PLANNERS as HEURISTICS
from armsearch.planners.heuristics import make_heuristic_planner
from armsearch.pomdp.errors import ArmsearchError
from armsearch.search.planning import ScenarioPolicy
from armsearch.search.structured import SearchModel

#: Every planner name, the offline policy first.
PLANNER_NAMES: tuple[str, ...] = ("policy", "lookahead", "rollout", "infogain", "pomcp", "pouct", *HEURISTICS)


def needs_offline_policy(name: str) -> bool:
    return name == "policy"


def make_planner(name: str, search: SearchModel, policy: ScenarioPolicy | None = None, **options: Any) -> Planner:
    """The planner called ``name`` for ``search`` (``policy`` needs the solved ``policy``)."""
    if name == "policy":
        if policy is None:
            raise ArmsearchError("the policy planner needs an offline policy: run `armsearch plan` first")
        from armsearch.planners.policy import PolicyPlanner

        return PolicyPlanner(policy, **options)
    if name == "lookahead":
        from armsearch.planners.lookahead import EndLeaf, EndValues, LookaheadPlanner, MaxLeaf, PolicyLeaf

        if policy is not None and "leaf" not in options:  # leaves: the better of stopping and the policy
            options["leaf"] = MaxLeaf(EndLeaf(EndValues(search)), PolicyLeaf(policy))
        return LookaheadPlanner(search, **options)
    if name == "rollout":
        from armsearch.planners.rollout import RolloutPlanner

        return RolloutPlanner(search, **options)
    if name == "infogain":
        from armsearch.planners.infogain import InformationLookaheadPlanner

        return InformationLookaheadPlanner(search, **options)
    if name == "pomcp":
        from armsearch.planners.pomcp import PomcpPlanner

        return PomcpPlanner(search, **options)
    if name == "pouct":  # raises an ArmsearchError naming the install command when pomdp_py is missing
        from armsearch.planners.pouct import PouctPlanner

        return PouctPlanner(search, **options)
    if name in HEURISTICS:
        return make_heuristic_planner(name, search, **options)
    raise ArmsearchError(f"unknown planner {name!r}; choose one of: {', '.join(PLANNER_NAMES)}")


__all__ = ["PLANNER_NAMES", "Decision", "Planner", "make_planner", "needs_offline_policy"]
