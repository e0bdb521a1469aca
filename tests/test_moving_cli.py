"""The command line on the built-in moving scenarios: names, robot time, "gone", the push."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from armsearch.cli.main import app

runner = CliRunner()


def last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def test_scenarios_lists_the_built_in_ones() -> None:
    result = runner.invoke(app, ["scenarios", "--json"])
    assert result.exit_code == 0, result.output
    rows = last_json(result.stdout)["scenarios"]
    assert [r["name"] for r in rows] == ["seed-box", "production-line", "coupler"]
    assert [r["motion"] for r in rows] == ["static", "drift along cols", "drift along cols"]
    assert "coupler" in result.stdout and "conveyor" in result.stdout


def test_an_unknown_name_that_is_no_file_says_what_there_is() -> None:
    result = runner.invoke(app, ["describe", "no-such-scenario"])
    assert result.exit_code == 2
    message = " ".join(result.output.split())
    assert "no-such-scenario: no such scenario file" in message and "seed-box, production-line, coupler" in message


@pytest.mark.parametrize("name", ["production-line", "coupler"])
def test_run_on_a_moving_scenario_reports_the_robot_clock(name: str) -> None:
    result = runner.invoke(app, ["run", name, "--planner", "greedy", "--seed", "4", "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["robot_seconds"] >= summary["localize_seconds"] > 0
    assert isinstance(summary["gone"], bool) and isinstance(summary["success"], bool)
    if isinstance(summary["declared"], list):
        assert summary["reach"]["contact_s"] >= summary["reach"]["arrive_s"] >= summary["localize_seconds"]
    assert "robot s" in result.stdout and "outcome:" in result.stdout


def test_run_defaults_to_the_online_planner_for_a_moving_object() -> None:
    result = runner.invoke(app, ["run", "coupler", "--seed", "1", "--max-snapshots", "3", "--json"])
    assert result.exit_code == 0, result.output
    assert "planner rollout" in result.stdout


def test_evaluate_a_moving_scenario_reports_robot_seconds_and_gone() -> None:
    result = runner.invoke(app, ["evaluate", "production-line", "--planners", "greedy,flow-sweep", "--episodes",
                                 "25", "--workers", "1", "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["lower_bound_snapshots"] is None  # the information bound needs a static object
    greedy, sweep = summary["planners"]["greedy"], summary["planners"]["flow-sweep"]
    for planner in (greedy, sweep):
        assert planner["robot_seconds_mean"] > 0 and 0 <= planner["gone_rate"] <= 1
        low, high = planner["robot_seconds_ci"]
        assert low <= planner["robot_seconds_mean"] <= high
    assert greedy["robot_seconds_vs_reference"] is None
    versus = sweep["robot_seconds_vs_reference"]
    assert versus["mean"] == pytest.approx(sweep["robot_seconds_mean"] - greedy["robot_seconds_mean"])
    assert versus["controlled"] is not None and "robot time" in result.stdout


def test_plan_refuses_a_moving_scenario_too_large_to_tabulate() -> None:
    result = runner.invoke(app, ["plan", "production-line", "--time", "1"])
    assert result.exit_code == 2
    assert "entries" in result.output and "limit" in result.output
