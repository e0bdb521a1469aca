"""Every bad planner or solver option raises a ConfigurationError that the old ``except`` still catches.

Issue 13: the message names the option, what was given and the fix; model and belief errors are not options
and keep their types.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from armsearch.errors import ArmsearchError, ConfigurationError
from armsearch.planners.heuristics import (
    CoarseToFinePlanner,
    FlowSweepPlanner,
    GreedyPlanner,
    IndexPlanner,
    RasterPlanner,
    make_heuristic_planner,
)
from armsearch.planners.infogain import InformationLookaheadPlanner
from armsearch.planners.lookahead import LookaheadPlanner
from armsearch.planners.rollout import RolloutPlanner
from armsearch.pomdp.errors import ModelError, PlannerOptionError
from armsearch.pomdp.problems import tiger
from armsearch.search import SearchModel, default_scenario
from armsearch.solvers.base import SolverModelOptionError, SolverOptionError
from armsearch.solvers.exact import ExactValueIteration
from armsearch.solvers.pbvi import PBVISolver, PerseusSolver
from armsearch.solvers.sarsop import SARSOPSolver
from armsearch.solvers.tree import finite_horizon_value

SEARCH = SearchModel.from_scenario(default_scenario())

#: (planner factory, option, bad value): the planner's constructor gets ``option=value``.
PLANNER_CASES: list[tuple[Callable[..., Any], str, Any]] = [
    (LookaheadPlanner, "depth", 0),
    (LookaheadPlanner, "width", 0),
    (LookaheadPlanner, "expansions", 0),
    (LookaheadPlanner, "floor_rollouts", -1),
    (LookaheadPlanner, "time_budget_s", 0.0),
    (LookaheadPlanner, "time_budget_s", float("nan")),
    (RolloutPlanner, "estimator", "exact"),
    (RolloutPlanner, "min_weight", 0.0),
    (RolloutPlanner, "min_weight", 1.5),
    (RolloutPlanner, "max_nodes", 0),
    (RolloutPlanner, "leaf_per_bit", -1.0),
    (RolloutPlanner, "leaf_per_bit", float("inf")),
    (RolloutPlanner, "candidates", -1),
    (RolloutPlanner, "rollouts", 0),
    (RolloutPlanner, "horizon", 0),
    (RolloutPlanner, "wrong_penalty", -1.0),
    (RolloutPlanner, "wrong_penalty", float("nan")),
    (InformationLookaheadPlanner, "weight", -0.5),
    (InformationLookaheadPlanner, "weight", float("nan")),
    (InformationLookaheadPlanner, "candidates", 0),
    (GreedyPlanner, "min_cost", 0.0),
    (IndexPlanner, "min_cost", -1.0),
    (RasterPlanner, "passes", 0),
    (CoarseToFinePlanner, "confident", 0.0),
    (CoarseToFinePlanner, "confident", 1.5),
    (FlowSweepPlanner, "confident", 0.0),
]


@pytest.mark.parametrize(("factory", "option", "value"), PLANNER_CASES,
                         ids=[f"{f.__name__}-{o}={v}" for f, o, v in PLANNER_CASES])
def test_a_bad_planner_option_raises_a_planner_option_error(factory: Callable[..., Any], option: str,
                                                            value: Any) -> None:
    for error in (PlannerOptionError, ConfigurationError, ModelError, ValueError, ArmsearchError):
        with pytest.raises(error, match=rf"\b{option} must\b.*got {value!r}; give .*{option}") as caught:
            factory(SEARCH, **{option: value})
        assert isinstance(caught.value, PlannerOptionError)


def test_an_unknown_heuristic_planner_option_raises_a_planner_option_error() -> None:
    for error in (PlannerOptionError, ConfigurationError, ArmsearchError):
        with pytest.raises(error, match=r"unknown option\(s\) min_gain .*options: min_gain_bits, min_cost"):
            make_heuristic_planner("greedy", SEARCH, min_gain=0.1)
    with pytest.raises(ConfigurationError, match="unknown planner 'nope'; heuristic planners: greedy"):
        make_heuristic_planner("nope", SEARCH)


def test_every_unknown_planner_or_solver_name_raises_a_configuration_error() -> None:
    from armsearch import api
    from armsearch.evaluation.specs import planner_spec
    from armsearch.planners.registry import planner_entry
    from armsearch.solvers import make_solver

    for call in (lambda: planner_entry("nope@x=1"), lambda: planner_spec("nope"), lambda: planner_spec("nope@x=1"),
                 lambda: api.planner("nope", SEARCH), lambda: api.planner("nope@x=1", SEARCH)):
        with pytest.raises(ConfigurationError, match=r"unknown planner 'nope(@x=1)?'; choose one of: policy"):
            call()
    with pytest.raises(ConfigurationError, match="unknown solver 'magic'; choose one of: sarsop"):
        make_solver("magic")


#: (solver factory, option, bad value, the type the option raised before).
SOLVER_CASES: list[tuple[Callable[..., Any], str, Any, type[Exception]]] = [
    (ExactValueIteration, "horizon", 0, ArmsearchError),
    (ExactValueIteration, "horizon", 2.5, ArmsearchError),
    (ExactValueIteration, "epsilon", 0.0, ArmsearchError),
    (ExactValueIteration, "lp_tolerance", -1e-9, ArmsearchError),
    (ExactValueIteration, "max_vectors", 0, ArmsearchError),
    (PBVISolver, "max_beliefs", 0, ValueError),
    (PBVISolver, "backups_per_expansion", 0, ValueError),
    (PerseusSolver, "n_beliefs", 0, ValueError),
    (PerseusSolver, "horizon", 0, ValueError),
    (SARSOPSolver, "kappa", 1.0, ValueError),
    (SARSOPSolver, "max_depth", 0, ValueError),
    (SARSOPSolver, "prune_fraction", 0.0, ValueError),
    (SARSOPSolver, "policy_fraction", 1.0, ValueError),
]


@pytest.mark.parametrize(("factory", "option", "value", "old"), SOLVER_CASES,
                         ids=[f"{f.__name__}-{o}={v}" for f, o, v, _ in SOLVER_CASES])
def test_a_bad_solver_option_raises_a_solver_option_error(factory: Callable[..., Any], option: str, value: Any,
                                                          old: type[Exception]) -> None:
    for error in (SolverOptionError, ConfigurationError, old, ValueError, ArmsearchError):
        with pytest.raises(error, match=rf"\b{option} must\b.*got {value!r}; give .*{option}") as caught:
            factory(**{option: value})
        assert isinstance(caught.value, SolverOptionError)


def test_a_negative_tree_horizon_raises_a_solver_option_error_that_is_a_model_error() -> None:
    model = tiger()
    for error in (SolverModelOptionError, SolverOptionError, ConfigurationError, ModelError, ValueError):
        with pytest.raises(error, match=r"horizon must be >= 0, got -1; give horizon >= 0"):
            finite_horizon_value(model, model.initial_belief, -1)


def test_model_and_belief_errors_are_not_configuration_errors() -> None:
    with pytest.raises(ModelError) as caught:  # a belief of the wrong length is not an option
        RolloutPlanner(SEARCH).plan(np.ones(SEARCH.n_hypotheses + 1), 0)
    assert not isinstance(caught.value, ConfigurationError)
    with pytest.raises(ModelError) as discounted:  # discount 1 is the model's, not the solver's
        SARSOPSolver().solve(tiger(discount=1.0))
    assert not isinstance(discounted.value, ConfigurationError)
