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
from armsearch.planners.registry import PLANNER_NAMES, REGISTRY, planner_entry
from armsearch.search.offline import ScenarioPolicy
from armsearch.search.structured import SearchModel


def needs_offline_policy(name: str) -> bool:
    """Whether the registry planner ``name`` (or a ``name@option=value`` spec) cannot run without the offline
    policy (False for unknown names)."""
    entry = REGISTRY.get(name.split("@", 1)[0].strip())
    return entry is not None and entry.needs_policy


def make_planner(name: str, search: SearchModel, policy: ScenarioPolicy | None = None, **options: Any) -> Planner:
    """The planner called ``name`` for ``search`` (``policy`` needs the solved ``policy``); ``options`` are
    checked against the registry entry's (a ConfigurationError names a bad one)."""
    return planner_entry(name).build(search, policy, **options)


__all__ = ["PLANNER_NAMES", "REGISTRY", "Decision", "Planner", "make_planner", "needs_offline_policy"]
