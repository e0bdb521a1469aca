"""Planners on a drifting object: greedy per second at the picture's time, flow-sweep, every planner runs."""

from __future__ import annotations

import numpy as np
import pytest

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners import PLANNER_NAMES, make_planner
from armsearch.planners.heuristics import FlowSweepPlanner, GreedyPlanner, sweep_order
from armsearch.pomdp.model import TabularPOMDP
from armsearch.search import SearchModel
from armsearch.search.detection import SEEN
from armsearch.search.onestep import binary_entropy
from armsearch.search.scenario import builtin_scenario
from armsearch.search.structured import HOME
from test_search_motion import moving

PRODUCTION = SearchModel.from_scenario(builtin_scenario("production-line"))


def test_greedy_scores_information_per_second_at_each_pictures_time() -> None:
    search = moving()
    greedy = GreedyPlanner(search)
    rng = np.random.default_rng(1)
    belief = rng.dirichlet(np.ones(search.n_hypotheses))
    pose = 2
    expected = np.empty(search.n_viewpoints)
    for v in range(search.n_viewpoints):  # brute force: predict to v's picture, then the mutual information
        at_picture = search.transition(belief, pose, v)
        seen = search.likelihood(v, SEEN)
        gain = binary_entropy(at_picture @ seen) - at_picture @ binary_entropy(seen)
        expected[v] = gain / search.interval_s(pose)[v]
    assert np.allclose(greedy.scores(belief[None, :], np.array([pose]))[0], expected, atol=1e-12)
    assert greedy.plan(belief, pose).viewpoint == int(np.argmax(expected))


def test_flow_sweep_starts_downstream_and_moves_against_the_flow() -> None:
    planner = FlowSweepPlanner(PRODUCTION)
    cols = PRODUCTION.viewpoints.centre[planner.sweep] % PRODUCTION.lattice.cols
    assert np.all(np.diff(cols) <= 0) and cols[0] == cols.max()
    assert set(planner.sweep.tolist()) == set(planner.tiles.tolist())
    first = planner.plan(PRODUCTION.prior, HOME).viewpoint
    assert first == planner.sweep[0]  # the prior has drifted into the downstream tile by its picture
    down_the_rows = moving(lattice={"rows": 6, "cols": 3}, motion={"axis": "rows"})
    order = sweep_order(down_the_rows, np.arange(down_the_rows.n_viewpoints))
    rows = down_the_rows.viewpoints.centre[order] // down_the_rows.lattice.cols
    assert np.all(np.diff(rows) <= 0) and rows[0] == 5


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in PLANNER_NAMES if n not in ("policy", "pouct", "pomcp", "lookahead")])
def test_every_online_planner_searches_a_moving_object(name: str) -> None:
    search = moving(motion={"speeds_m_s": [0.01, 0.03]})
    planner = make_planner(name, search)
    outcomes = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        assert episode.robot_seconds >= episode.localize_seconds > 0
        outcomes.append(episode.success)
    assert any(outcomes)


def _moves_the_object(pomdp: TabularPOMDP) -> bool:
    """Whether some action's transition matrix is not the identity (the drift is in the model)."""
    identity = np.eye(pomdp.n_states)
    return any(not np.allclose(matrix.toarray(), identity) for matrix in pomdp.transitions)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["policy", "pomcp", "lookahead"])
def test_the_pomdp_planners_plan_with_the_drift_and_the_clock(name: str) -> None:
    """The offline policy (camera in the state) and POMCP plan on the tabular form whose transitions are
    the drift; the lookahead predicts with it. Each searches a moving object on the robot clock, and an
    object that left is never declared on a block."""
    search = moving(motion={"speeds_m_s": [0.01, 0.03]})
    policy = None
    if name == "policy":
        from armsearch.search.offline import solve_scenario
        from armsearch.solvers.base import Budget

        policy, _ = solve_scenario(search, "sarsop", Budget(time_s=2.0))
        assert _moves_the_object(policy.tabular.pomdp)
    planner = make_planner(name, search, policy)
    if name == "pomcp":
        assert _moves_the_object(planner.tabular.pomdp)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        assert episode.robot_seconds >= episode.localize_seconds > 0
        if episode.gone:
            assert not episode.success and not (episode.localized and episode.intercepted)
