"""The offline point-based policy of a scenario (from ``armsearch plan``) as a :class:`Planner`.

The policy solves the tabular form of the search POMDP of Silaghi and Zheng, "POMDPs for Robotic Arm
Search and Reach to Known Objects" (:mod:`armsearch.search.offline`); the planner acts on its alpha
vectors.
"""

from __future__ import annotations

import numpy as np

from armsearch.planners.base import Decision
from armsearch.search.offline import ScenarioPolicy


class PolicyPlanner:
    """Acts on the offline value function of a solved scenario. Options:

    * ``policy``: the :class:`ScenarioPolicy` (``armsearch plan``, :func:`armsearch.search.offline.solve_scenario`);
      required.
    * ``lookahead``: act greedily on a one-step lookahead over the value function (True) or take the
      action of the maximal alpha vector (False); default True.
    """

    name = "policy"

    def __init__(self, policy: ScenarioPolicy, lookahead: bool = True) -> None:
        self.policy = policy
        self.lookahead = lookahead
        tabular = policy.tabular
        self._viewpoint_of_action = tabular.viewpoint_of_action
        self._declaration_of_action = tabular.declaration_of_action
        self._declares = tabular.search.reward_kind == "declare"

    def reset(self) -> None:
        """The policy keeps no state between decisions."""

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        action = self.policy.greedy_action(belief, pose) if self.lookahead else self.policy.action(belief, pose)
        viewpoint = int(self._viewpoint_of_action[action])
        if viewpoint >= 0:
            return Decision(viewpoint=viewpoint)
        return Decision(declaration=int(self._declaration_of_action[action]) if self._declares else None)
