"""The search commands: describe, plan, export, run, demo — JSON last lines, files, readable errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from armsearch.cli.main import app
from armsearch.pomdp.cassandra import read_pomdp
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.offline import build_tabular

runner = CliRunner()
SEED_TOML = default_scenario().to_toml()


def last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def scenario_file(tmp_path: Path, **changes: dict) -> Path:
    data = default_scenario().model_dump(exclude_none=True)
    for table, values in changes.items():
        data[table] = {**data[table], **values}
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_from_dict(data).to_toml())
    return path


def test_describe_reports_sizes_classes_and_detection() -> None:
    result = runner.invoke(app, ["describe", "--json"])
    assert result.exit_code == 0, result.output
    info = last_json(result.stdout)
    assert info["placements"] == 82 and info["hypotheses"] == 83 and info["viewpoints"] == 24 + 48 + 48
    assert info["formulations"]["camera-in-action"] == {"states": 84, "actions": 121, "observations": 2}
    assert info["formulations"]["camera-in-state"]["states"] == 83 * 121 + 1
    assert info["distance_classes_checkerboard"]["d1"] == pytest.approx(2**0.5)
    assert info["distance_classes_checkerboard"]["d4"] == pytest.approx(10**0.5)
    assert info["detection"]["3"]["p_seen_by_distance"]["2.828"] == pytest.approx(0.60)
    assert info["detection"]["2"]["p_seen_by_distance"]["2"] == pytest.approx(0.02)  # out of a 3x3 view
    assert "distance classes" in result.stdout and "checkerboard" in result.stdout


def test_plan_writes_a_policy_that_run_uses(tmp_path: Path) -> None:
    policy = tmp_path / "policy.npz"
    result = runner.invoke(app, ["plan", "--solver", "sarsop", "--time", "3", "-o", str(policy), "--json"])
    assert result.exit_code == 0, result.output
    planned = last_json(result.stdout)
    assert set(planned) == {"formulation", "states", "actions", "lower", "upper", "seconds"}
    assert planned["formulation"] == "camera-in-action" and planned["states"] == 84
    assert planned["lower"] <= planned["upper"]
    runs = [last_json(runner.invoke(app, ["run", "--policy", str(policy), "--seed", "3", "--json"]).stdout)
            for _ in range(2)]
    first = runs[0]
    assert set(first) >= {"localized", "declared", "truth", "correct", "snapshots", "travel_m", "seconds"}
    clock = {"seconds", "robot_seconds", "localize_seconds", "reach"}  # they charge measured decision times
    assert {k: v for k, v in first.items() if k not in clock} == {k: v for k, v in runs[1].items()
                                                                  if k not in clock}
    assert 1 <= first["snapshots"] <= 40
    assert first["declared"] == "absent" or len(first["declared"]) == 2


def test_policy_for_another_scenario_is_refused(tmp_path: Path) -> None:
    policy = tmp_path / "policy.npz"
    assert runner.invoke(app, ["plan", "--time", "1", "-o", str(policy)]).exit_code == 0
    other = scenario_file(tmp_path, lattice={"rows": 5})
    result = runner.invoke(app, ["run", str(other), "--policy", str(policy)])
    assert result.exit_code == 2
    assert "solved for another scenario" in " ".join(result.output.split()) and "Traceback" not in result.output


def test_export_refuses_the_belief_reward_and_says_what_to_use(tmp_path: Path) -> None:
    result = runner.invoke(app, ["export", "--format", "pomdp", "-o", str(tmp_path / "x.pomdp")])
    assert result.exit_code == 2
    text = " ".join(result.output.split())  # rich wraps long lines
    assert "belief-dependent" in text and 'kind = "declare"' in text
    assert not (tmp_path / "x.pomdp").exists()


def test_exported_declare_pomdp_reads_back_as_the_same_model(tmp_path: Path) -> None:
    scenario = scenario_file(tmp_path, reward={"kind": "declare"})
    out = tmp_path / "seed.pomdp"
    result = runner.invoke(app, ["export", str(scenario), "--format", "pomdp", "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert last_json(result.stdout)["states"] == 84
    model = build_tabular(SearchModel.from_scenario(default_scenario().model_copy(
        update={"reward": default_scenario().reward.model_copy(update={"kind": "declare"})}))).pomdp
    loaded = read_pomdp(out)
    assert loaded.states == model.states and loaded.actions == model.actions
    np.testing.assert_allclose(loaded.transition_dense, model.transition_dense)
    np.testing.assert_allclose(loaded.observation_probs, model.observation_probs)
    np.testing.assert_allclose(loaded.rewards, model.rewards)
    np.testing.assert_allclose(loaded.initial_belief, model.initial_belief)


@pytest.mark.slow
def test_exported_pomdpx_has_the_camera_as_an_observed_variable(tmp_path: Path) -> None:
    from armsearch.pomdp.pomdpx import read_pomdpx_factored

    scenario = scenario_file(tmp_path, reward={"kind": "declare"}, lattice={"rows": 3, "cols": 4})
    out = tmp_path / "seed.pomdpx"
    result = runner.invoke(app, ["export", str(scenario), "--format", "pomdpx", "-o", str(out)])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert 'fullyObs="true"' in text and "<StateVar" in text
    _, factors = read_pomdpx_factored(out)
    assert factors is not None and factors.observed_name == "camera" and factors.hidden_name == "target"


def test_bad_scenario_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(SEED_TOML.replace("false_alarm = 0.02", "false_alarm = 1.5"))
    result = runner.invoke(app, ["describe", str(path)])
    assert result.exit_code == 2
    assert "detection.false_alarm" in result.output and "Traceback" not in result.output


def test_demo_writes_belief_maps_and_animation(tmp_path: Path) -> None:
    result = runner.invoke(app, ["demo", "--time", "3", "--out", str(tmp_path / "demo"), "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert Path(summary["png"]).stat().st_size > 10_000
    assert Path(summary["gif"]).stat().st_size > 10_000
    assert json.loads((tmp_path / "demo" / "episode.json").read_text())["snapshots"] == summary["snapshots"]
    arm = summary["arm"]  # the same policy and seed on the simulated arm: same truth, then the reach
    assert arm["truth"] == summary["truth"] and isinstance(arm["reached"], bool)
    # the push presses the declared block's centre and counts only a press from above on the box, so it
    # touches exactly when that block is the box's (a wrong block beside it is not a touch: checked on every
    # placement and its neighbours, see tests/test_robot_world.py)
    assert arm["reached"] == (arm["correct"] and arm["localized"])
    assert Path(arm["gif"]).stat().st_size > 10_000
    assert json.loads((tmp_path / "demo" / "arm.json").read_text()) == {k: v for k, v in arm.items() if k != "gif"}
    assert "reach at" in " ".join(result.stdout.split())
    no_arm = runner.invoke(app, ["demo", "--time", "2", "--no-arm", "--out", str(tmp_path / "quick"), "--json"])
    assert no_arm.exit_code == 0 and "arm" not in last_json(no_arm.stdout)


@pytest.mark.parametrize("planner", ["lookahead", "infogain", "greedy", "index", "raster", "coarse-to-fine"])
def test_run_takes_every_baseline_planner(planner: str) -> None:
    result = runner.invoke(app, ["run", "--planner", planner, "--seed", "2", "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert 1 <= summary["snapshots"] <= 40 and isinstance(summary["correct"], bool)


def test_unknown_planner_lists_the_known_ones() -> None:
    result = runner.invoke(app, ["run", "--planner", "magic"])
    assert result.exit_code == 2 and "magic" in result.output
    from armsearch.planners import PLANNER_NAMES

    assert ", ".join(PLANNER_NAMES) in " ".join(result.output.split())  # rich wraps long lines


def test_plan_and_the_exported_file_give_the_same_bounds(tmp_path: Path) -> None:
    """The declare scenario solved in memory and from its .pomdp export: the same model, the same bounds."""
    import warnings

    from armsearch.search.export import export_scenario
    from armsearch.search.offline import solve_scenario
    from armsearch.solvers.base import Budget
    from armsearch.solvers.sarsop import SARSOPSolver

    scenario = default_scenario()
    search = SearchModel.from_scenario(scenario.model_copy(
        update={"reward": scenario.reward.model_copy(update={"kind": "declare"})}))
    budget = Budget(time_s=600, max_iterations=25)
    planned, _ = solve_scenario(search, "sarsop", budget, deterministic=True)
    path = tmp_path / "declare.pomdp"
    export_scenario(search, path, "pomdp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from_file = SARSOPSolver(deterministic=True).solve(read_pomdp(path), budget)
    assert planned.lower == pytest.approx(from_file.lower, rel=1e-6, abs=1e-9)
    assert planned.upper == pytest.approx(from_file.upper, rel=1e-6, abs=1e-9)
    assert planned.lower < planned.upper
