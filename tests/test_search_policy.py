"""On the built-in scenario the solved policy looks at large areas first and closes up later."""

from __future__ import annotations

import numpy as np
import pytest

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.policy import PolicyPlanner
from armsearch.search import SearchModel, default_scenario
from armsearch.search.offline import solve_scenario
from armsearch.solvers.base import Budget


@pytest.mark.slow
def test_policy_inspects_large_views_first_and_closes_up_later() -> None:
    search = SearchModel.from_scenario(default_scenario())
    # the main solver in its deterministic mode: the same policy on every run and machine
    policy, _ = solve_scenario(search, "sarsop", Budget(time_s=600, max_iterations=40), deterministic=True)
    planner = PolicyPlanner(policy)
    first, last, early, late, localized = [], [], [], [], 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        zooms = [step.zoom for step in episode.steps]
        assert zooms, "the policy stopped before taking a single snapshot"
        first.append(zooms[0])
        last.append(zooms[-1])
        half = (len(zooms) + 1) // 2
        early.append(np.mean(zooms[:half]))
        late.append(np.mean(zooms[half:]) if len(zooms) > 1 else zooms[0])
        localized += episode.localized
    assert min(first) >= 2  # the first look is never a close-up
    assert np.mean(last) <= 1.5  # the search ends close up
    assert np.mean(first) - np.mean(last) >= 0.8
    assert np.mean(early) > np.mean(late)  # zoom levels trend downward within an episode
    assert localized >= 15
