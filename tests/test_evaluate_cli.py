"""`armsearch evaluate` and `armsearch report`: the JSON summary, SQLite runs, plots, identical numbers
whatever runs the episodes (one process, a pool, Dask), Ctrl-C, the planner specs, and readable errors."""

from __future__ import annotations

import io
import json
import pickle
import socket
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rich.console import Console
from typer.testing import CliRunner

from armsearch.cli import evaluate_commands
from armsearch.cli.main import app
from armsearch.errors import ConfigurationError
from armsearch.evaluation.metric_plots import PLOT_FILES, empirical_cdf, success_by_budget
from armsearch.evaluation.metrics import EpisodeRecord
from armsearch.evaluation.montecarlo import EvaluationError, PlannerSpec, PolicySpec
from armsearch.evaluation.specs import RegistryPolicySpec, planner_spec
from armsearch.planners import PLANNER_NAMES
from armsearch.planners.leaves import MaxLeaf, PolicyLeaf
from armsearch.planners.lookahead import LookaheadPlanner
from armsearch.search import SearchModel, default_scenario
from armsearch.search.offline import ScenarioPolicy

runner = CliRunner()
CHEAP = "greedy,raster,index"
#: Keys of a planner's JSON summary that are wall-clock timings (they differ between runs).
# wall-clock timings, and the robot clock, which charges the measured decision times
TIMINGS = {"decision_ms_median", "decision_ms_p95", "robot_seconds_mean", "robot_seconds_ci",
           "robot_seconds_controlled", "robot_seconds_vs_reference"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def last_json(output: str) -> dict[str, Any]:
    return json.loads(output.strip().splitlines()[-1])


def evaluate(*args: str) -> dict[str, Any]:
    result = runner.invoke(app, ["evaluate", *args, "--json"])
    assert result.exit_code == 0, result.output
    return last_json(result.stdout)


def flat(text: str) -> str:
    """The output with rich's line wrapping undone (every whitespace run as one space)."""
    return " ".join(text.split())


def without_timings(summary: dict[str, Any]) -> dict[str, Any]:
    planners = {name: {k: v for k, v in values.items() if k not in TIMINGS}
                for name, values in summary["planners"].items()}
    return {"planners": planners, "lower_bound_snapshots": summary["lower_bound_snapshots"],
            "reference": summary["reference"], "seed": summary["seed"], "episodes": summary["episodes"]}


@pytest.fixture(scope="module")
def search() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A quick SARSOP policy of the built-in scenario, saved once: every run below loads the same vectors."""
    path = tmp_path_factory.mktemp("policy") / "policy.npz"
    result = runner.invoke(app, ["plan", "--solver", "sarsop", "--time", "1", "-o", str(path)])
    assert result.exit_code == 0, result.output
    return path


# ---------------------------------------------------------------------------- the JSON summary


def test_json_summary_has_the_documented_shape_and_sane_values() -> None:
    summary = evaluate("--planners", CHEAP, "--episodes", "12", "--workers", "1", "--seed", "4")
    assert list(summary["planners"]) == ["greedy", "raster", "index"]
    assert summary["reference"] == "greedy" and summary["run_id"] is None
    assert summary["seed"] == 4 and summary["episodes"] == 12
    bound = summary["lower_bound_snapshots"]
    assert isinstance(bound, float) and bound > 0
    for name, p in summary["planners"].items():
        assert set(p) >= {"snapshots_mean", "snapshots_ci", "success_rate", "wrong_rate", "travel_m_mean",
                          "decision_ms_median", "decision_ms_p95", "budget_hits", "episodes"}
        assert p["episodes"] == 12
        low, high = p["snapshots_ci"]
        assert low <= p["snapshots_mean"] <= high
        assert 0.0 <= p["success_rate"] <= 1.0 and 0.0 <= p["wrong_rate"] <= 1.0
        assert p["success_rate"] + p["wrong_rate"] + p["budget_hits"] / 12 >= 1.0 - 1e-9  # every episode ends
        assert p["snapshots_mean"] >= 1 and p["travel_m_mean"] > 0
        assert 0 < p["decision_ms_median"] <= p["decision_ms_p95"]
        assert p["lower_bound_ratio"] == pytest.approx(p["snapshots_mean"] / bound)
        versus = p["snapshots_vs_reference"]
        if name == "greedy":
            assert versus is None
        else:
            assert versus["ci"][0] <= versus["mean"] <= versus["ci"][1]
            assert versus["mean"] == pytest.approx(p["snapshots_mean"] - summary["planners"]["greedy"]
                                                   ["snapshots_mean"])


def test_table_and_bound_are_printed_with_the_chosen_reference() -> None:
    result = runner.invoke(app, ["evaluate", "--planners", "raster,index", "--episodes", "6", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "Δ snapshots vs" in result.stdout and "raster [95% CI]" in result.stdout  # no greedy: the first
    assert "reference" in result.stdout and "lower bound on expected snapshots" in result.stdout
    assert "mean snapshots / bound: raster" in result.stdout
    explicit = evaluate("--planners", CHEAP, "--episodes", "6", "--workers", "1", "--reference", "index")
    assert explicit["reference"] == "index" and explicit["planners"]["index"]["snapshots_vs_reference"] is None


def test_one_episode_gives_null_intervals_not_nan() -> None:
    result = runner.invoke(app, ["evaluate", "--planners", "greedy", "--episodes", "1", "--workers", "1", "--json"])
    assert result.exit_code == 0, result.output
    line = result.stdout.strip().splitlines()[-1]
    assert "NaN" not in line
    assert json.loads(line)["planners"]["greedy"]["snapshots_ci"] == [None, None]


# ---------------------------------------------------------------------------- SQLite and report


def test_out_twice_appends_a_run_and_report_reads_both(tmp_path: Path) -> None:
    db = tmp_path / "results.db"
    first = evaluate("--planners", CHEAP, "--episodes", "10", "--workers", "1", "--out", str(db))
    second = evaluate("--planners", "greedy,index", "--episodes", "8", "--workers", "1", "--seed", "3",
                      "--out", str(db))
    assert (first["run_id"], second["run_id"]) == (1, 2)
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT run_id, COUNT(*) FROM episodes GROUP BY run_id").fetchall() == [(1, 30), (2, 16)]
    latest = runner.invoke(app, ["report", str(db), "--json"])
    assert latest.exit_code == 0, latest.output
    assert last_json(latest.stdout)["run_id"] == 2 and last_json(latest.stdout)["runs"] == [1, 2]
    reread = runner.invoke(app, ["report", str(db), "--run", "1", "--json"])
    assert reread.exit_code == 0, reread.output
    stored = last_json(reread.stdout)
    assert "Δ snapshots vs" in reread.stdout and "run 1 of" in reread.stdout
    assert stored["complete"] is True and stored["stored"] == 30
    # SQLite REALs and JSON lists keep float64 exactly: the whole summary reads back, timings included
    assert stored["planners"] == first["planners"]
    assert last_json(runner.invoke(app, ["report", str(db), "--run", "2", "--json"]).stdout)["planners"] == \
        second["planners"]
    listing = runner.invoke(app, ["report", str(db), "--list", "--json"])
    assert [r["planners"] for r in last_json(listing.stdout)["runs"]] == [CHEAP.split(","), ["greedy", "index"]]


def test_interrupted_evaluation_keeps_the_stored_chunks_and_exits_130(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    class InterruptAfterFirstChunk(evaluate_commands.EvaluationProgress):
        def __call__(self, done: int, total: int) -> None:
            super().__call__(done, total)
            if done > 0:
                raise KeyboardInterrupt

    db = tmp_path / "results.db"
    evaluate("--planners", "greedy", "--episodes", "4", "--workers", "1", "--out", str(db))  # an earlier run
    monkeypatch.setattr(evaluate_commands, "EvaluationProgress", InterruptAfterFirstChunk)
    result = runner.invoke(app, ["evaluate", "--planners", "greedy,raster", "--episodes", "20", "--workers", "1",
                                 "--out", str(db)])
    assert result.exit_code == 130
    assert "Traceback" not in result.output
    # 20 episodes in one process: chunks of 5 episodes x 2 planners; the first arrived before Ctrl-C
    message = flat(result.output)
    assert "interrupted: 10 of 40 planner-episodes stored" in message and "as run 2" in message
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT run_id, COUNT(*) FROM episodes GROUP BY run_id").fetchall() == [(1, 4), (2, 10)]
    partial = runner.invoke(app, ["report", str(db), "--json"])
    assert partial.exit_code == 0, partial.output
    assert "interrupted: 10 of 40" in flat(partial.stdout) and last_json(partial.stdout)["complete"] is False


# ---------------------------------------------------------------------------- plots


def test_plots_are_written_as_png_files(tmp_path: Path) -> None:
    plots = tmp_path / "plots"
    summary = evaluate("--planners", CHEAP, "--episodes", "8", "--workers", "1", "--plots", str(plots),
                       "--out", str(tmp_path / "r.db"))
    assert summary["plots"] == str(plots)
    for name in PLOT_FILES:
        data = (plots / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 5_000
    again = tmp_path / "again"
    assert runner.invoke(app, ["report", str(tmp_path / "r.db"), "--plots", str(again)]).exit_code == 0
    assert sorted(p.name for p in again.iterdir()) == sorted(PLOT_FILES)


def record(planner: str, episode: int, snapshots: int, correct: bool) -> EpisodeRecord:
    return EpisodeRecord(planner, episode, 0, "r0c0", "r0c0" if correct else "absent", 0.9, correct, "rule",
                         snapshots, 0.1 * snapshots, (0.1,) * snapshots, 0.001)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 30), st.booleans()), min_size=1, max_size=40))
def test_success_by_budget_rises_to_the_success_rate(outcomes: list[tuple[int, bool]]) -> None:
    records = [record("p", i, n, ok) for i, (n, ok) in enumerate(outcomes)]
    budgets = np.arange(0, 32)
    curve = success_by_budget(records, budgets)
    assert np.all(np.diff(curve) >= 0)
    assert curve[-1] == pytest.approx(np.mean([ok for _, ok in outcomes]))
    assert curve[3] == pytest.approx(np.mean([ok and n <= 3 for n, ok in outcomes]))
    x, p = empirical_cdf([n for n, _ in outcomes])
    assert p[-1] == pytest.approx(1.0) and np.all(np.diff(x) > 0)
    assert p[0] == pytest.approx(np.mean([n == x[0] for n, _ in outcomes]))


def test_progress_bar_draws_on_a_terminal() -> None:
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=True, width=100)
    with evaluate_commands.EvaluationProgress(console) as bar:
        for done in (0, 5, 10):
            bar(done, 10)
    assert bar.done == 10 and "10/10" in buffer.getvalue()
    silent = io.StringIO()
    with evaluate_commands.EvaluationProgress(Console(file=silent)) as bar:  # not a terminal: no bar
        bar(3, 10)
    assert silent.getvalue() == ""


def test_a_narrow_terminal_gets_the_compact_table(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    evaluate("--planners", CHEAP, "--episodes", "6", "--workers", "1", "--out", str(db))
    with evaluate_commands.ResultStore(db) as store:
        metrics = store.summaries(1, "greedy")
    for width, marker in ((80, "±"), (160, "[95% CI]")):
        buffer = io.StringIO()
        console = Console(file=buffer, width=width)
        console.print(evaluate_commands._fitting_table(console, metrics, "greedy", "title"))
        text = buffer.getvalue()
        assert marker in text and "…" not in text and "raster" in text
        assert max(len(line) for line in text.splitlines()) <= width


# ---------------------------------------------------------------------------- workers and Dask


def test_two_workers_give_the_numbers_of_one(policy_file: Path) -> None:
    # the lookahead with policy leaves is the slow one (about 0.2 s a decision): few, short episodes
    args = ("--planners", "policy,lookahead,greedy,raster", "--episodes", "3", "--max-snapshots", "3",
            "--seed", "2", "--policy", str(policy_file))
    one = evaluate(*args, "--workers", "1")
    two = evaluate(*args, "--workers", "2")
    assert without_timings(one) == without_timings(two)
    assert all(p["episodes"] == 3 for p in two["planners"].values())


def test_dask_local_cluster_gives_the_numbers_of_a_local_run() -> None:
    distributed = pytest.importorskip("distributed")
    args = ("--planners", CHEAP, "--episodes", "10", "--seed", "5")
    local = evaluate(*args, "--workers", "1")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        remote = evaluate(*args, "--scheduler", cluster.scheduler_address)
    assert without_timings(remote) == without_timings(local)


# ---------------------------------------------------------------------------- planner specs


def test_planner_spec_picks_a_picklable_spec_per_registry_name(search: SearchModel, policy_file: Path) -> None:
    policy = ScenarioPolicy.load(policy_file, search)
    assert isinstance(planner_spec("policy", policy), PolicySpec)
    lookahead = planner_spec("lookahead", policy)
    assert isinstance(lookahead, RegistryPolicySpec) and lookahead.describe()["kind"] == "registry+policy"
    planner = pickle.loads(pickle.dumps(lookahead)).build(search)
    assert isinstance(planner, LookaheadPlanner)
    assert isinstance(planner.leaf, MaxLeaf) and any(isinstance(leaf, PolicyLeaf) for leaf in planner.leaf.leaves)
    plain = planner_spec("lookahead")
    assert isinstance(plain, PlannerSpec)
    assert isinstance(pickle.loads(pickle.dumps(plain)).build(search), LookaheadPlanner)
    from armsearch.planners.pouct import pomdp_py_available

    for name in PLANNER_NAMES:
        if name != "policy" and (name != "pouct" or pomdp_py_available()):
            spec = pickle.loads(pickle.dumps(planner_spec(name, label=f"my-{name}")))
            assert spec.name == f"my-{name}" and callable(spec.build(search).plan)
    with pytest.raises(EvaluationError, match="needs an offline policy"):
        planner_spec("policy")
    with pytest.raises(ConfigurationError, match="unknown planner"):
        planner_spec("nope")


def test_policy_planner_without_a_policy_file_is_solved_first() -> None:
    result = runner.invoke(app, ["evaluate", "--planners", "policy,greedy", "--episodes", "3", "--workers", "1",
                                 "--time", "0.5", "--json"])
    assert result.exit_code == 0, result.output
    assert "solving the scenario first for policy" in flat(result.output)
    assert last_json(result.stdout)["planners"]["policy"]["episodes"] == 3


# ---------------------------------------------------------------------------- bad input


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.parametrize(("args", "message"), [
    (["--planners", "greedy,nope"], "unknown planner(s) nope; known planners: policy, lookahead"),
    (["--planners", "greedy,raster,greedy"], "lists greedy more than once"),
    (["--planners", " , "], "--planners is empty"),
    (["--planners", CHEAP, "--reference", "policy"], "--reference 'policy' is not among"),
    (["--planners", CHEAP, "--episodes", "0"], "--episodes must be >= 1"),
    (["--planners", CHEAP, "--workers", "0"], "--workers must be >= 1"),
    (["--planners", CHEAP, "--seed", "-1"], "--seed must be >= 0"),
    (["--planners", CHEAP, "--max-snapshots", "0"], "--max-snapshots must be >= 1"),
    (["--planners", CHEAP, "--scheduler", "nonsense"], "is not a Dask scheduler address"),
])
def test_bad_evaluate_input_is_one_line_and_exit_2(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["evaluate", *args])
    assert result.exit_code == 2
    assert message in flat(result.output) and "Traceback" not in result.output


def test_unreachable_scheduler_names_the_address_and_dask_scheduler(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setattr(evaluate_commands, "DASK_CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{free_port()}"
    result = runner.invoke(app, ["evaluate", "--planners", CHEAP, "--episodes", "2", "--scheduler", address])
    assert result.exit_code == 2
    text = flat(result.output)
    assert address in text and "`dask scheduler`" in text and "Traceback" not in result.output


def test_bad_report_files_give_clear_errors(tmp_path: Path) -> None:
    missing = runner.invoke(app, ["report", str(tmp_path / "none.db")])
    assert missing.exit_code == 2 and "no such results file" in flat(missing.output)
    assert not (tmp_path / "none.db").exists()
    text = tmp_path / "notes.db"
    text.write_text("not a database, just text\n" * 20)
    assert "not an SQLite results file" in flat(runner.invoke(app, ["report", str(text)]).output)
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as con:
        con.execute("CREATE TABLE customers (id INTEGER)")
    foreign = runner.invoke(app, ["report", str(other)])
    assert foreign.exit_code == 2 and "not an armsearch results store" in flat(foreign.output)
    db = tmp_path / "r.db"
    evaluate("--planners", "greedy", "--episodes", "2", "--workers", "1", "--out", str(db))
    unknown = runner.invoke(app, ["report", str(db), "--run", "7"])
    assert unknown.exit_code == 2 and "no run 7 (runs: 1)" in flat(unknown.output)
    refused = runner.invoke(app, ["evaluate", "--planners", "greedy", "--episodes", "2", "--out", str(other)])
    assert refused.exit_code == 2 and "--out" in refused.output and "Traceback" not in refused.output


def _spawned_workers(parent: int) -> list[int]:
    """Process ids of the multiprocessing workers that ``parent`` spawned (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the pool's workers through Linux /proc")
def test_ctrl_c_on_a_process_pool_prints_no_traceback_and_keeps_the_chunks(tmp_path: Path) -> None:
    """A terminal's Ctrl-C goes to the whole process group: the workers must not print tracebacks."""
    import os
    import signal
    import subprocess
    import sys
    import time

    database = tmp_path / "results.db"
    command = [sys.executable, "-m", "armsearch.cli.main", "evaluate", "--planners", "greedy,rollout",
               "--episodes", "400", "--workers", "2", "--out", str(database)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:  # wait until the pool is being started
        seen.append(line)
        if "worker processes" in line:
            break
    for _ in range(600):  # ... and a worker is alive, then interrupt the group as a terminal would
        if _spawned_workers(proc.pid):
            break
        time.sleep(0.05)
    else:
        pytest.fail("no worker process was started")
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, rest_err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    errors = "".join(seen) + rest_err
    assert proc.returncode == 130, errors
    assert "Traceback" not in errors and "KeyboardInterrupt" not in errors, errors
    assert "interrupted:" in errors and "no --out given" not in errors
    if "planner-episodes stored" in errors:  # the run was recorded before Ctrl-C: it is in the file
        with sqlite3.connect(database) as db:
            assert db.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 1
    else:
        assert "before the run was recorded" in errors
