"""The front door (:mod:`armsearch.api`): load, solve, planner, simulate and evaluate end to end on seed-box,
with the numbers of the matching commands, and the quickstart example as a new user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import armsearch
from armsearch.cli.main import app
from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.evaluation.metric_plots import PLOT_FILES
from armsearch.evaluation.montecarlo import EvaluationResult
from armsearch.evaluation.store import ResultStore
from armsearch.planners.policy import PolicyPlanner
from armsearch.pomdp.errors import ArmsearchError
from armsearch.search import SearchModel, default_scenario
from armsearch.search.offline import ScenarioPolicy
from armsearch.search.scenario import BUILTIN_SCENARIOS, ScenarioError
from armsearch.search.structured import HOME

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "examples" / "quickstart.py"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Fields of `run --json` on the robot clock, which charges measured decision times (they differ run to run).
RUN_CLOCK = {"seconds", "robot_seconds", "localize_seconds", "reach"}
#: Fields of a planner in `evaluate --json` that are wall-clock timings or the robot clock.
EVALUATE_TIMINGS = {"decision_ms_median", "decision_ms_p95", "robot_seconds_mean", "robot_seconds_ci",
                    "robot_seconds_controlled", "robot_seconds_vs_reference"}


def cli_json(*args: str) -> dict[str, Any]:
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout.strip().splitlines()[-1])


def without(summary: dict[str, Any], keys: set[str]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in keys}


def evaluation_numbers(summary: dict[str, Any]) -> dict[str, Any]:
    """An `evaluate --json` object without its timings (everything else is a function of the seed)."""
    planners = {name: without(values, EVALUATE_TIMINGS) for name, values in summary["planners"].items()}
    return without(summary, {"seconds"}) | {"planners": planners}


@pytest.fixture(scope="module")
def search() -> SearchModel:
    return armsearch.load("seed-box")


@pytest.fixture(scope="module")
def policy(search: SearchModel) -> ScenarioPolicy:
    return armsearch.solve(search, "sarsop", budget=2)


@pytest.fixture(scope="module")
def policy_file(policy: ScenarioPolicy, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The policy saved once, so that the command line and the library act on the same vectors."""
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    policy.save(path)
    return path


# ---------------------------------------------------------------------------- load


def test_load_takes_a_name_a_path_a_scenario_and_a_model(search: SearchModel, tmp_path: Path) -> None:
    assert search.name == "seed-box" and search.is_static and search.n_hypotheses == 83
    path = tmp_path / "box.toml"
    path.write_text(default_scenario().to_toml())
    for given in (path, str(path), default_scenario(), None):
        loaded = armsearch.load(given)
        assert loaded.n_hypotheses == search.n_hypotheses and np.array_equal(loaded.prior, search.prior)
    assert armsearch.load(search) is search
    for name in BUILTIN_SCENARIOS:
        assert armsearch.load(name).name == name


def test_load_names_the_built_ins_for_an_unknown_name() -> None:
    with pytest.raises(ScenarioError) as caught:
        armsearch.load("seed-bx")
    message = str(caught.value)
    assert "seed-bx" in message and ", ".join(BUILTIN_SCENARIOS) in message
    with pytest.raises(ArmsearchError, match="scenario name"):
        armsearch.load(42)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- solve and planner


def test_solve_gives_a_bracketing_policy_within_its_budget(policy: ScenarioPolicy) -> None:
    assert policy.solver == "sarsop" and policy.tabular.formulation == "camera-in-action"
    assert policy.lower <= policy.upper and len(policy.policy) > 0
    assert policy.seconds < 2.0 + 1.5  # the budget, plus one backup


def test_solve_refuses_a_bad_budget_or_formulation(search: SearchModel) -> None:
    with pytest.raises(ArmsearchError, match="positive"):
        armsearch.solve(search, budget=0)
    with pytest.raises(ArmsearchError, match="camera-in-action"):
        armsearch.solve(search, budget=1, formulation="camera-in-hand")


def test_planner_takes_the_policy_or_its_file_and_solves_when_it_needs_one(
        search: SearchModel, policy: ScenarioPolicy, policy_file: Path) -> None:
    greedy = armsearch.planner("greedy", search)
    assert greedy.plan(search.prior, HOME).viewpoint is not None
    given = armsearch.planner("policy", search, policy)
    assert isinstance(given, PolicyPlanner) and given.policy is policy
    read = armsearch.planner("policy", search, policy_file)
    assert isinstance(read, PolicyPlanner) and np.array_equal(read.policy.policy.alphas, policy.policy.alphas)
    solved = armsearch.planner("policy", search, budget=0.5)  # no policy given: solved first
    assert isinstance(solved, PolicyPlanner) and solved.policy.seconds < 2.0
    with pytest.raises(ArmsearchError, match="greedy"):  # the message lists the planners
        armsearch.planner("gredy", search)


# ---------------------------------------------------------------------------- simulate


@pytest.mark.parametrize("seed", [7, 11])
def test_simulate_gives_the_numbers_of_run_json(search: SearchModel, seed: int) -> None:
    run = armsearch.simulate(search, armsearch.planner("greedy", search), seed=seed)
    cli = cli_json("run", "seed-box", "--planner", "greedy", "--seed", str(seed))
    assert set(run.to_json()) == set(cli)
    assert without(run.to_json(), RUN_CLOCK) == without(cli, RUN_CLOCK)
    assert (run.localized, run.declared, run.truth, run.correct, run.snapshots, run.travel_m, run.success) == (
        cli["localized"], cli["declared"], cli["truth"], cli["correct"], cli["snapshots"], cli["travel_m"],
        cli["success"])
    assert run.episode.snapshots == run.snapshots == len(run.episode.steps) >= 1


def test_simulate_with_the_policy_file_matches_run_with_it(search: SearchModel, policy_file: Path) -> None:
    run = armsearch.simulate(search, armsearch.planner("policy", search, policy_file), seed=3)
    cli = cli_json("run", "--policy", str(policy_file), "--seed", "3")
    assert without(run.to_json(), RUN_CLOCK) == without(cli, RUN_CLOCK)


def test_simulate_takes_a_sensor_and_a_planner_name(search: SearchModel) -> None:
    default = armsearch.simulate(search, "greedy", seed=5)
    rng = np.random.default_rng(5)
    sensor = ModelSensor(search, sample_truth(search, rng), rng)
    explicit = armsearch.simulate(search, armsearch.planner("greedy", search), sensor=sensor)
    assert without(explicit.to_json(), RUN_CLOCK) == without(default.to_json(), RUN_CLOCK)


def test_run_episode_takes_the_truth_from_the_sensor(search: SearchModel) -> None:
    greedy = armsearch.planner("greedy", search)
    episodes = []
    for truth in (None, "given"):
        rng = np.random.default_rng(2)
        sensor = ModelSensor(search, sample_truth(search, rng), rng)
        episodes.append(run_episode(search, greedy, sensor) if truth is None
                        else run_episode(search, greedy, sensor, sensor.truth))
    assert episodes[0].truth == episodes[1].truth
    assert [s.viewpoint for s in episodes[0].steps] == [s.viewpoint for s in episodes[1].steps]

    class Blind:
        def observe(self, viewpoint: int, now_s: float) -> Any: ...

        def reach(self, plan: Any) -> bool: ...

    with pytest.raises(ArmsearchError, match="truth"):
        run_episode(search, greedy, Blind())


# ---------------------------------------------------------------------------- evaluate


def test_evaluate_gives_the_last_line_of_evaluate_json(search: SearchModel, policy_file: Path) -> None:
    result = armsearch.evaluate(search, ["policy", "greedy", "raster"], episodes=20, seed=4, policy=policy_file)
    cli = cli_json("evaluate", "seed-box", "--planners", "policy,greedy,raster", "--episodes", "20", "--seed", "4",
                   "--workers", "1", "--policy", str(policy_file))
    mine = result.to_json()
    assert set(mine) == set(cli) and set(mine["planners"]["policy"]) == set(cli["planners"]["policy"])
    assert evaluation_numbers(mine) == evaluation_numbers(cli)
    assert isinstance(result.result, EvaluationResult) and len(result.records) == 60
    assert result.reference == "greedy" and result.metrics_of("policy").episodes == 20
    assert result.lower_bound is not None and 1 < result.lower_bound < result.metrics_of("policy").snapshots.mean
    assert json.loads(json.dumps(mine)) == mine  # plain JSON already


def test_evaluate_stores_and_plots_like_the_command(search: SearchModel, tmp_path: Path) -> None:
    db, plots = tmp_path / "results.db", tmp_path / "plots"
    result = armsearch.evaluate(search, "greedy,index", episodes=20, seed=1, store=db, reference="index")
    paths = result.plot(plots)
    assert [p.name for p in paths] == list(PLOT_FILES) and all(p.read_bytes().startswith(PNG_SIGNATURE)
                                                               for p in paths)
    cli = cli_json("evaluate", "--planners", "greedy,index", "--episodes", "20", "--seed", "1", "--workers", "1",
                   "--reference", "index", "--out", str(tmp_path / "cli.db"), "--plots", str(tmp_path / "cli"))
    mine = result.to_json()
    assert (mine["database"], mine["plots"], mine["run_id"]) == (str(db), str(plots), 1)
    ignore = {"database", "plots"}
    assert without(evaluation_numbers(mine), ignore) == without(evaluation_numbers(cli), ignore)
    with ResultStore(db) as store:
        assert len(store.episodes(1)) == 40


def test_evaluate_refuses_a_reference_it_does_not_evaluate(search: SearchModel) -> None:
    with pytest.raises(ArmsearchError, match="raster"):
        armsearch.evaluate(search, ["greedy"], episodes=2, reference="raster")


# ---------------------------------------------------------------------------- the quickstart


@pytest.mark.slow
def test_quickstart_runs_as_a_new_user_would(tmp_path: Path) -> None:
    out = tmp_path / "quickstart"
    env = os.environ | {"OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(QUICKSTART), "--out", str(out)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "sarsop: V(b0) in" in done.stdout and "one search: declared" in done.stdout
    for name in ("search.png", "snapshots.png", *PLOT_FILES):
        assert (out / name).read_bytes().startswith(PNG_SIGNATURE), name
    summary = json.loads((out / "evaluation.json").read_text())
    assert list(summary["planners"]) == ["policy", "greedy", "raster"] and summary["episodes"] == 100
