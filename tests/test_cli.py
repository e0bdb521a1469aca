"""The command line: solve / simulate round trip, JSON last lines, readable errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from armsearch.cli.main import app
from armsearch.pomdp.cassandra import write_pomdp
from armsearch.pomdp.problems import tiger

runner = CliRunner()


def last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


@pytest.fixture
def tiger_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiger.pomdp"
    write_pomdp(tiger(), path)
    return path


def test_solve_then_simulate_round_trip(tiger_file: Path, tmp_path: Path) -> None:
    policy = tmp_path / "tiger-policy.xml"
    result = runner.invoke(app, ["solve", str(tiger_file), "--solver", "sarsop", "--time", "10",
                                 "--precision", "1e-3", "-o", str(policy), "--json"])
    assert result.exit_code == 0, result.output
    solved = last_json(result.stdout)
    assert set(solved) == {"solver", "lower", "upper", "seconds", "alphas"}
    assert solved["lower"] <= 19.3721 + 1e-6 and solved["upper"] >= 19.3711 - 1e-6
    assert solved["lower"] == pytest.approx(19.3711, abs=2e-3)
    assert policy.is_file()

    result = runner.invoke(app, ["simulate", str(tiger_file), "--policy", str(policy), "--episodes", "3000",
                                 "--seed", "0", "--json"])
    assert result.exit_code == 0, result.output
    simulated = last_json(result.stdout)
    low, high = simulated["ci"]
    assert low < simulated["mean"] < high
    assert low - 1.0 < 19.3711 < high + 1.0  # the Monte Carlo interval sits around the optimum
    again = last_json(runner.invoke(app, ["simulate", str(tiger_file), "--policy", str(policy),
                                          "--episodes", "3000", "--seed", "0", "--json"]).stdout)
    assert again == simulated  # same seed, same numbers


@pytest.mark.parametrize("solver", ["pbvi", "perseus", "exact", "qmdp", "fib", "blind"])
def test_every_solver_runs_from_the_cli(tiger_file: Path, solver: str) -> None:
    result = runner.invoke(app, ["solve", str(tiger_file), "--solver", solver, "--time", "5", "--json"])
    assert result.exit_code == 0, result.output
    solved = last_json(result.stdout)
    if solved["lower"] is not None:
        assert solved["lower"] <= 19.3721 + 1e-6
    if solved["upper"] is not None:
        assert solved["upper"] >= 19.3711 - 1e-6


def test_malformed_file_gives_one_line_error_with_line_number(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pomdp"
    bad.write_text("discount: 0.9\nvalues: reward\nstates: 2\nactions: 1\nobservations: 1\n"
                   "T: 0 : 0 : 1 1.7\n")
    result = runner.invoke(app, ["solve", str(bad), "--time", "1"])
    assert result.exit_code == 2
    assert "bad.pomdp:6" in result.output
    assert "Traceback" not in result.output


def test_missing_file_and_unknown_solver(tiger_file: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["solve", str(tmp_path / "nope.pomdp")])
    assert result.exit_code == 2 and "no such file" in " ".join(result.output.split())  # rich wraps at the path
    result = runner.invoke(app, ["solve", str(tiger_file), "--solver", "magic"])
    assert result.exit_code == 2 and "unknown solver 'magic'" in " ".join(result.output.split())


def test_policy_for_another_model_is_refused(tiger_file: Path, tmp_path: Path) -> None:
    import numpy as np

    from armsearch.pomdp.policy import AlphaVectorPolicy

    other = tmp_path / "other.npz"
    AlphaVectorPolicy(np.zeros((1, 5)), np.array([0])).save(other)
    result = runner.invoke(app, ["simulate", str(tiger_file), "--policy", str(other)])
    assert result.exit_code == 2
    assert "5 states but the model has 2" in " ".join(result.output.split())


def test_discount_one_file_is_refused_with_advice(tmp_path: Path) -> None:
    path = tmp_path / "undiscounted.pomdp"
    path.write_text("discount: 1.0\nvalues: reward\nstates: 1\nactions: 1\nobservations: 1\n"
                    "T: * identity\nO: * uniform\nR: * : * : * : * 1\n")
    result = runner.invoke(app, ["solve", str(path), "--time", "1"])
    assert result.exit_code == 2 and "--horizon" in result.output
    result = runner.invoke(app, ["solve", str(path), "--solver", "exact", "--horizon", "3", "--json"])
    assert result.exit_code == 0, result.output
    assert last_json(result.stdout)["lower"] == pytest.approx(3.0)


def test_pomdpx_files_are_solved_too(tmp_path: Path) -> None:
    from armsearch.pomdp.pomdpx import write_pomdpx

    path = tmp_path / "tiger.pomdpx"
    write_pomdpx(tiger(), path)
    result = runner.invoke(app, ["solve", str(path), "--time", "5", "--json"])
    assert result.exit_code == 0, result.output
    assert last_json(result.stdout)["lower"] == pytest.approx(19.3711, abs=2e-3)


def test_warnings_are_printed_when_raised_not_at_the_end() -> None:
    import warnings

    import typer

    from armsearch.cli.common import err, user_errors

    demo = typer.Typer()

    @demo.command()
    @user_errors
    def go() -> None:
        warnings.warn("3 viewpoint(s) removed", stacklevel=1)
        err.print("searching")

    result = CliRunner().invoke(demo, [])
    assert result.exit_code == 0
    text = " ".join(result.output.split())
    assert "warning: 3 viewpoint(s) removed" in text
    assert text.index("warning: 3 viewpoint(s) removed") < text.index("searching")
    assert "UserWarning" not in text and "Traceback" not in text
