"""Solving a scenario offline: pick a formulation, build its tabular POMDP, run a solver, keep the policy.

The formulation follows the costs (Silaghi and Zheng, section 4.1): with no motion cost the camera
pose can live in the action (states = placements + absent + done); once arm motion costs something
(metres or seconds of travel) or the object drifts (by how long the camera travels) the pose must be
in the state ([B_i, C_j, Z_k]).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from armsearch.errors import ConfigurationError
from armsearch.pomdp.errors import FormatError, ModelError
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.search.scenario import Scenario, parse_scenario
from armsearch.search.structured import HOME, SearchModel
from armsearch.search.tabular import Formulation, TabularSearch, camera_in_action, camera_in_state
from armsearch.solvers import make_solver
from armsearch.solvers.base import Budget, ProgressCallback, SolverResult

FormulationChoice = Literal["auto", "camera-in-action", "camera-in-state"]


def needs_camera_in_state(search: SearchModel) -> str | None:
    """Why the camera pose must be in the state (a travel cost, a time cost, a drifting object), or None."""
    if search.motion_cost_per_m > 0:
        return (f"costs.motion_per_m = {search.motion_cost_per_m:g}: the camera-in-action formulation cannot charge "
                "motion")
    if search.time_cost_per_s > 0:
        return (f"costs.time_per_s = {search.time_cost_per_s:g}: the camera-in-action formulation cannot time the "
                "camera's travel")
    if not search.is_static:
        return "the object drifts by how long the camera travels, which the camera-in-action formulation cannot see"
    return None


def choose_formulation(search: SearchModel, requested: FormulationChoice = "auto") -> Formulation:
    """``auto``: camera in the action when motion is free, in the state when travel costs or moves the object."""
    reason = needs_camera_in_state(search)
    if requested == "auto":
        return "camera-in-state" if reason else "camera-in-action"
    if requested == "camera-in-action" and reason:
        raise ModelError(f"{reason}; use --formulation camera-in-state (or auto)")
    return requested


def build_tabular(search: SearchModel, formulation: FormulationChoice = "auto") -> TabularSearch:
    chosen = choose_formulation(search, formulation)
    return camera_in_action(search) if chosen == "camera-in-action" else camera_in_state(search)


@dataclass
class ScenarioPolicy:
    """An offline policy over a scenario's tabular form, with the bounds it was solved to."""

    tabular: TabularSearch
    policy: AlphaVectorPolicy
    solver: str
    lower: float
    upper: float
    seconds: float

    @property
    def search(self) -> SearchModel:
        return self.tabular.search

    def state_belief(self, belief: np.ndarray, pose: int = HOME) -> np.ndarray:
        """The tabular belief for a belief over hypotheses with the camera at ``pose``."""
        return self.tabular.lift(belief, pose)

    def action(self, belief: np.ndarray, pose: int = HOME) -> int:
        """The alpha vector's action at this belief and camera pose (tabular action index)."""
        return self.policy.action(self.state_belief(belief, pose))

    def lookahead_values(self, belief: np.ndarray, pose: int = HOME) -> np.ndarray:
        """Q(b, a) = R(b, a) + gamma sum_o P(o | b_a, a) V(b_a^{a,o}) for every tabular action, shape (A,)
        (b_a: the belief at the picture of snapshot a, after the drift from ``pose``).

        V is the policy's own value function max_k alpha_k . b; a final action (stop, declare) leads
        to ``done``, worth 0. Acting greedily on Q is the alpha-vector policy wherever its vectors
        are converged and much more robust where they are not (beliefs the solver never sampled).
        """
        tab, search = self.tabular, self.search
        rewards = tab.pomdp.immediate_rewards(self.state_belief(belief, pose))[0]
        likelihood_seen = self._seen_likelihood  # (V, H)
        if search.is_static:
            seen = search.seen_probabilities(belief)  # P(O1 | b, v), (V,)
            joint = np.stack([belief * likelihood_seen, belief * (1.0 - likelihood_seen)], axis=1)  # (V, 2, H)
            probabilities = np.stack([seen, 1.0 - seen], axis=1)  # (V, 2)
        else:  # the object drifts until each viewpoint's picture
            at_picture = search.predicted_at(belief, pose)  # (V, H)
            joint = np.stack([at_picture * likelihood_seen, at_picture * (1.0 - likelihood_seen)], axis=1)
            probabilities = joint.sum(axis=2)
        posteriors = np.divide(joint, probabilities[..., None], out=np.zeros_like(joint),
                               where=probabilities[..., None] > 0)
        future = self._posterior_values(posteriors)  # (V, 2)
        q = rewards.copy()
        snapshots = tab.viewpoint_of_action >= 0
        q[snapshots] += tab.pomdp.discount * (probabilities * future).sum(axis=1)[tab.viewpoint_of_action[snapshots]]
        return q

    @cached_property
    def _seen_likelihood(self) -> np.ndarray:
        """P(O1 | h, v) as a dense (V, H) table (the lookahead visits every viewpoint)."""
        return self.search.seen_excess.toarray() + self.search.detection.false_alarm

    def _posterior_values(self, posteriors: np.ndarray) -> np.ndarray:
        """V(b^{v,o}) for posteriors (V, 2, H) over hypotheses, the camera then being at v."""
        tab = self.tabular
        alphas = self.policy.alphas
        n_h, n_v = self.search.n_hypotheses, self.search.n_viewpoints
        if tab.formulation == "camera-in-action":
            return np.max(np.einsum("voh,kh->vok", posteriors, alphas[:, :n_h]), axis=2)
        # camera in state: state (pose 1 + v, h) has index (v + 1) * H + h
        blocks = alphas[:, n_h:n_h * (n_v + 1)].reshape(len(alphas), n_v, n_h)
        return np.max(np.einsum("voh,kvh->vok", posteriors, blocks), axis=2)

    def greedy_action(self, belief: np.ndarray, pose: int = HOME) -> int:
        """The action maximizing :meth:`lookahead_values`."""
        return int(np.argmax(self.lookahead_values(belief, pose)))

    def value(self, belief: np.ndarray, pose: int = HOME) -> float:
        return self.policy.value(self.state_belief(belief, pose))

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write ``.npz``: alpha vectors, actions, and the scenario and formulation they belong to."""
        scenario = self.search.scenario
        meta = {"solver": self.solver, "lower": self.lower, "upper": self.upper, "seconds": self.seconds,
                "formulation": self.tabular.formulation}
        np.savez_compressed(Path(path), alphas=self.policy.alphas, actions=self.policy.actions,
                            meta=json.dumps(meta), scenario=scenario.to_toml() if scenario else "")

    @classmethod
    def load(cls, path: str | Path, search: SearchModel) -> ScenarioPolicy:
        """Read a policy written by :meth:`save` and check it was solved for ``search``'s scenario."""
        path = Path(path)
        try:
            with np.load(path) as data:
                alphas, actions = data["alphas"], data["actions"]
                meta = json.loads(str(data["meta"]))
                saved_scenario = str(data["scenario"])
        except (OSError, KeyError, ValueError) as exc:
            raise FormatError(f"not a scenario policy written by `armsearch plan` ({exc})", source=str(path)) \
                from exc
        if search.scenario is not None and saved_scenario and not _same_scenario(saved_scenario, search.scenario):
            raise FormatError("this policy was solved for another scenario (its lattice, object, zooms, detection "
                              "or rewards differ); run `armsearch plan` again", source=str(path))
        tabular = build_tabular(search, meta["formulation"])
        policy = AlphaVectorPolicy(alphas, actions)
        if policy.n_states != tabular.pomdp.n_states:
            raise FormatError(f"the policy has vectors over {policy.n_states} states but the scenario's "
                              f"{meta['formulation']} model has {tabular.pomdp.n_states}", source=str(path))
        return cls(tabular, policy, meta["solver"], meta["lower"], meta["upper"], meta["seconds"])


def _same_scenario(saved_toml: str, scenario: Scenario) -> bool:
    saved = parse_scenario(saved_toml, source="<saved policy>")
    ignore = {"stop"}  # stop rules act at run time; the policy does not depend on them
    return saved.model_dump(exclude=ignore) == scenario.model_dump(exclude=ignore)


#: The solver that takes the camera-in-state form as a mixed observability model (camera pose observed).
MIXED_SOLVER = "momdp-sarsop"


def solve_scenario(search: SearchModel, solver: str = "sarsop", budget: Budget = Budget(),
                   formulation: FormulationChoice = "auto", progress: ProgressCallback | None = None,
                   **solver_options: Any) -> tuple[ScenarioPolicy, SolverResult]:
    """Build the scenario's tabular POMDP and solve it offline (``solver_options`` configure the solver).

    ``momdp-sarsop`` solves the camera-in-state form as a mixed observability model (the camera pose
    observed, :func:`armsearch.search.factored.factored_camera_in_state`) and places its per-pose vectors on
    the camera-in-state states (:meth:`armsearch.solvers.momdp_sarsop.MixedPolicy.flat`)."""
    tabular = build_tabular(search, formulation)
    if solver == MIXED_SOLVER:
        result = _solve_mixed(tabular, budget, progress, solver_options)
    else:
        result = make_solver(solver, **solver_options).solve(tabular.pomdp, budget, progress=progress)
    return ScenarioPolicy(tabular, result.policy, solver, result.lower, result.upper, result.seconds), result


def _solve_mixed(tabular: TabularSearch, budget: Budget, progress: ProgressCallback | None,
                 solver_options: dict[str, Any]) -> SolverResult:
    """momdp-sarsop on the camera-in-state form; ``result.policy`` over ``tabular``'s states."""
    from armsearch.pomdp.momdp import MixedObservabilityPOMDP
    from armsearch.search.factored import factored_camera_in_state
    from armsearch.solvers.momdp_sarsop import MixedSolverResult

    search = tabular.search
    if tabular.formulation != "camera-in-state":
        raise ConfigurationError(f"{MIXED_SOLVER} solves the camera-in-state form (the camera pose as an observed "
                                 f"variable); {search.name} is solved camera-in-action here: use "
                                 "--formulation camera-in-state, or another solver")
    if search.reward_kind != "declare":
        raise ConfigurationError(f"{MIXED_SOLVER} needs a linear reward, and {search.name} pays the mode of the "
                                 "belief: set [reward] kind = \"declare\", or use another solver")
    model, factors = factored_camera_in_state(search)
    result = make_solver(MIXED_SOLVER, **solver_options).solve(MixedObservabilityPOMDP.from_tabular(model, factors),
                                                              budget, progress=progress)
    assert isinstance(result, MixedSolverResult) and result.mixed is not None
    live = tabular.hypothesis_of_state >= 0  # pose p is x = p + 1; the one done is y = H at every x
    result.policy = result.mixed.flat(np.where(live, tabular.pose_of_state + 1, -1),
                                      np.where(live, tabular.hypothesis_of_state, search.n_hypotheses))
    return result
