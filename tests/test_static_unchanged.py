"""A static scenario behaves exactly as before moving targets and robot time came in.

``tests/data/static_outcomes.json`` holds the per-episode outcomes (truth, snapshots, declaration and its
probability, correctness, stop reason, camera travel, luck) of seven planners on 25 common-random-number
episodes of the built-in scenario (seed 5), recorded with the code of commit 3b8f742, before the drift
model, the robot clock and the pushes were added. The same seeds must give the same numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from armsearch.evaluation.montecarlo import run_crn_episode
from armsearch.planners import make_planner
from armsearch.search import SearchModel, default_scenario

RECORDED = json.loads((Path(__file__).parent / "data" / "static_outcomes.json").read_text())
SEARCH = SearchModel.from_scenario(default_scenario())


@pytest.mark.parametrize("name", sorted(RECORDED["planners"]))
def test_the_same_seeds_give_the_same_outcomes(name: str) -> None:
    planner = make_planner(name, SEARCH)
    for episode, expected in enumerate(RECORDED["planners"][name]):
        r = run_crn_episode(SEARCH, name, planner, RECORDED["seed"], episode)
        got = [r.truth, r.snapshots, r.declared, round(r.declared_probability, 12), r.correct, r.stopped_by,
               round(r.travel_m, 12), [round(x, 12) for x in r.luck]]
        assert got == expected, f"{name}, episode {episode}"
        assert r.success == r.correct and r.success_estimate == r.declared_probability
