"""The rollout planner: greedy base policy simulated with common random numbers across candidates."""

from __future__ import annotations

import numpy as np
import pytest

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.planners.rollout import RolloutPlanner
from armsearch.pomdp.errors import ModelError
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.structured import HOME

BUILT_IN = SearchModel.from_scenario(default_scenario())


def test_candidates_include_the_base_choice_and_each_zoom() -> None:
    planner = RolloutPlanner(BUILT_IN, candidates=2, rollouts=8)
    candidates = planner._candidates(BUILT_IN.prior, HOME)
    assert candidates[0] == GreedyPlanner(BUILT_IN).plan(BUILT_IN.prior, HOME).viewpoint
    levels = set(BUILT_IN.viewpoints.level[candidates].tolist())
    assert levels == set(np.unique(BUILT_IN.viewpoints.level).tolist())
    assert len(set(candidates.tolist())) == len(candidates)


def test_choice_minimizes_the_simulated_cost_and_is_reproducible() -> None:
    first = RolloutPlanner(BUILT_IN, rollouts=16, margin=None, seed=4)
    again = RolloutPlanner(BUILT_IN, rollouts=16, margin=None, seed=4)
    decision = first.plan(BUILT_IN.prior, HOME)
    assert again.plan(BUILT_IN.prior, HOME) == decision
    costs = first.last_costs
    assert decision.viewpoint == min(costs, key=costs.get)
    # every simulated search pays at least one snapshot and at most the horizon
    assert all(BUILT_IN.snapshot_cost <= c <= first.horizon * BUILT_IN.snapshot_cost for c in costs.values())
    # with the default margin it leaves greedy's choice only for a candidate that costs less
    cautious = RolloutPlanner(BUILT_IN, rollouts=16, seed=4)
    choice = cautious.plan(BUILT_IN.prior, HOME).viewpoint
    base = GreedyPlanner(BUILT_IN).plan(BUILT_IN.prior, HOME).viewpoint
    assert choice == base or cautious.last_costs[choice] < cautious.last_costs[base]


def test_simulated_cost_matches_greedy_episodes() -> None:
    """One candidate (greedy's first choice) simulated M times = greedy's mean snapshots, within noise."""
    planner = RolloutPlanner(BUILT_IN, rollouts=400, seed=1)
    greedy = GreedyPlanner(BUILT_IN)
    first = np.array([greedy.plan(BUILT_IN.prior, HOME).viewpoint])
    simulated = planner.simulate(BUILT_IN.prior, HOME, first)[0]
    rng = np.random.default_rng(2)
    snapshots = []
    for _ in range(400):
        truth = sample_truth(BUILT_IN, rng)
        episode = run_episode(BUILT_IN, greedy, ModelSensor(BUILT_IN, truth, rng), truth, max_snapshots=planner.horizon)
        snapshots.append(episode.snapshots)
    spread = 4.0 * np.std(snapshots) / np.sqrt(len(snapshots)) * np.sqrt(2.0)
    assert abs(simulated - np.mean(snapshots)) < spread


def test_confidence_rule_episodes_end_confident() -> None:
    data = default_scenario().model_dump(exclude_none=True)
    data["stop"] = {**data["stop"], "rule": "confidence", "confidence": 0.9}
    search = SearchModel.from_scenario(scenario_from_dict(data))
    planner = RolloutPlanner(search, rollouts=8, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        assert episode.stopped_by in ("rule", "budget")
        if episode.stopped_by == "rule":
            assert episode.declaration.probability >= 0.9


def test_bad_options_are_refused() -> None:
    with pytest.raises(ModelError, match="rollouts"):
        RolloutPlanner(BUILT_IN, rollouts=0)
    with pytest.raises(ModelError, match="horizon"):
        RolloutPlanner(BUILT_IN, horizon=0)
    with pytest.raises(ModelError, match="pose"):
        RolloutPlanner(BUILT_IN).plan(BUILT_IN.prior, BUILT_IN.n_viewpoints)


def test_an_unreachable_margin_is_the_greedy_policy() -> None:
    cautious = RolloutPlanner(BUILT_IN, rollouts=8, margin=1e9, seed=3)
    greedy = GreedyPlanner(BUILT_IN)
    rng = np.random.default_rng(5)
    truth = sample_truth(BUILT_IN, rng)
    episode = run_episode(BUILT_IN, cautious, ModelSensor(BUILT_IN, truth, rng), truth)
    for step, belief in zip(episode.steps, [BUILT_IN.prior] + [s.belief for s in episode.steps], strict=False):
        pose = HOME if step.index == 0 else episode.steps[step.index - 1].viewpoint
        assert step.viewpoint == greedy.plan(belief, pose).viewpoint


def test_declarations_are_judged_against_each_row_truth() -> None:
    planner = RolloutPlanner(BUILT_IN, rollouts=4)
    closeups = np.flatnonzero(BUILT_IN.viewpoints.level == BUILT_IN.viewpoints.level.min())
    view = int(closeups[0])
    block = int(BUILT_IN.viewpoints.centre[view])
    covering = np.flatnonzero(BUILT_IN.placements.membership.toarray()[:, block] > 0)
    elsewhere = np.flatnonzero(BUILT_IN.placements.membership.toarray()[:, block] == 0)
    truth = np.array([covering[0], elsewhere[0], BUILT_IN.absent_index])
    beliefs = np.tile(BUILT_IN.prior, (3, 1))
    wrong = planner._wrong(beliefs, truth, np.ones(3, dtype=bool), np.full(3, view))
    assert wrong.tolist() == [False, True, True]
