"""The seed's search model: our `plan` against the same model exported and solved from the file.

With ``reward.kind = "declare"`` the built-in scenario is a standard POMDP. This script solves it
three ways in one run, each with the same budget, and prints the brackets on V(b0) side by side:

* ``plan``: the scenario solved in memory (``armsearch.search.offline.solve_scenario``);
* ``file``: the scenario exported to ``.pomdp``, read back and solved by the same SARSOP-style solver;
* ``pomdpsol``: APPL SARSOP on the same ``.pomdp`` file, when a ``pomdpsol`` binary is on PATH.

It also prints, for the paper's mode reward (which no file format holds), SARSOP, PBVI and Perseus.

Then a moving target (the production line shrunk to a 2 x 6 belt, the box at one orientation, three
belt speeds): its camera-in-state declare form has a non-identity T (the drift over each interval).
It is exported to ``.pomdp`` and POMDPX; our SARSOP solves the ``.pomdp`` file and APPL's
``pomdpsol`` (on PATH, or at ``../shared/tools/appl/pomdpsol``) both files, with the same budget; the
brackets must overlap.

    python benchmarks/search_model.py [--time 30] [--iterations N] [--mode-time 10] [--moving-time 30]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

from rich.console import Console
from rich.table import Table

from armsearch.pomdp.cassandra import read_pomdp
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.export import export_scenario
from armsearch.search.offline import solve_scenario
from armsearch.search.scenario import builtin_scenario
from armsearch.solvers import make_solver
from armsearch.solvers.base import Budget

APPL_BOUNDS = re.compile(r"^\s*([\d.]+)\s+\d+\s+\d+\s+(-?[\d.eE+-]+)\s+(-?[\d.eE+-]+)")


def declare_search() -> SearchModel:
    scenario = default_scenario()
    scenario = scenario.model_copy(update={"reward": scenario.reward.model_copy(update={"kind": "declare"})})
    return SearchModel.from_scenario(scenario)


def find_pomdpsol() -> str | None:
    """APPL's solver on PATH, or the copy built for this machine beside the project."""
    found = shutil.which("pomdpsol")
    if found:
        return found
    beside = Path(__file__).resolve().parents[2] / "shared" / "tools" / "appl" / "pomdpsol"
    return str(beside) if beside.is_file() else None


def moving_search() -> SearchModel:
    """The production line shrunk to a 2 x 6 belt of 5 cm blocks, the box at 0 degrees only, two zooms."""
    scenario = builtin_scenario("production-line")
    data = scenario.model_dump(exclude_none=True)
    data["name"] = "conveyor-2x6"
    data["lattice"] = {**data["lattice"], "rows": 2, "cols": 6}
    data["object"] = {**data["object"], "orientations": [0]}
    data["zoom"] = [z for z in data["zoom"] if z["level"] in (1, 2)]
    data["detection"]["curve"] = {k: v for k, v in data["detection"]["curve"].items() if int(k) in (1, 2)}
    data["timing"] = {**data["timing"], "decision_s": 0.0}
    return SearchModel.from_scenario(scenario_from_dict(data))


def run_appl(binary: str, path: Path, seconds: float) -> tuple[float, float] | None:
    with tempfile.TemporaryDirectory() as tmp:
        try:
            completed = subprocess.run([binary, str(path), "--timeout", str(seconds), "-o", str(Path(tmp) / "p")],
                                       capture_output=True, text=True, timeout=seconds * 3 + 60)
        except (OSError, subprocess.TimeoutExpired):
            return None
    rows = [APPL_BOUNDS.match(line) for line in completed.stdout.splitlines()]
    rows = [m for m in rows if m]
    return (float(rows[-1].group(2)), float(rows[-1].group(3))) if rows else None


def relative_difference(a: float, b: float) -> float:
    return abs(a - b) / max(1.0, abs(a), abs(b))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--time", type=float, default=30.0, help="seconds per solve")
    parser.add_argument("--mode-time", type=float, default=10.0, help="seconds per solve of the mode reward")
    parser.add_argument("--iterations", type=int, default=None,
                        help="also stop each solve after this many iterations (makes plan and file identical)")
    parser.add_argument("--moving-time", type=float, default=30.0, help="seconds per solve of the moving target")
    args = parser.parse_args()
    console = Console(width=160)
    budget = Budget(time_s=args.time, precision=1e-3, max_iterations=args.iterations)

    search = declare_search()
    table = Table(title=f"seed-box with reward.kind = 'declare' ({args.time:g} s each)")
    for column in ("how", "states", "actions", "lower", "upper", "seconds"):
        table.add_column(column, justify="right")
    started = time.perf_counter()
    deterministic = args.iterations is not None  # an iteration budget: identical runs, comparable exactly
    planned, _ = solve_scenario(search, "sarsop", budget, deterministic=deterministic)
    table.add_row("plan (in memory)", str(planned.tabular.pomdp.n_states), str(planned.tabular.pomdp.n_actions),
                  f"{planned.lower:.5g}", f"{planned.upper:.5g}", f"{time.perf_counter() - started:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "seed-box-declare.pomdp"
        export_scenario(search, path, "pomdp")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = read_pomdp(path)
        started = time.perf_counter()
        from_file = make_solver("sarsop", deterministic=deterministic).solve(model, budget)
        table.add_row("exported .pomdp", str(model.n_states), str(model.n_actions), f"{from_file.lower:.5g}",
                      f"{from_file.upper:.5g}", f"{time.perf_counter() - started:.1f}")
        appl = find_pomdpsol()
        if appl:
            started = time.perf_counter()
            bounds = run_appl(appl, path, args.time)
            elapsed = time.perf_counter() - started
            table.add_row("APPL pomdpsol", str(model.n_states), str(model.n_actions),
                          *((f"{bounds[0]:.5g}", f"{bounds[1]:.5g}") if bounds else ("failed", "failed")),
                          f"{elapsed:.1f}")
    console.print(table)
    console.print(f"plan vs file: lower differs by {relative_difference(planned.lower, from_file.lower):.2%}, "
                  f"upper by {relative_difference(planned.upper, from_file.upper):.2%}"
                  + ("" if find_pomdpsol() else "; pomdpsol not on PATH (APPL not run)"))

    mode = SearchModel.from_scenario(default_scenario())
    table = Table(title=f"seed-box with the paper's mode reward ({args.mode_time:g} s each)")
    for column in ("solver", "lower", "upper", "alphas"):
        table.add_column(column, justify="right")
    for solver in ("sarsop", "pbvi", "perseus"):
        policy, result = solve_scenario(mode, solver, Budget(time_s=args.mode_time))
        table.add_row(solver, f"{policy.lower:.5g}", f"{policy.upper:.5g}", str(len(result.policy)))
    console.print(table)
    moving_target(console, args.moving_time)


def moving_target(console: Console, seconds: float) -> None:
    """The moving belt's declare form exported, solved from the files by us and by APPL."""
    search = moving_search()
    table = Table(title=f"{search.name}: a moving target, camera-in-state declare form ({seconds:g} s each)")
    for column in ("how", "states", "actions", "lower", "upper", "seconds"):
        table.add_column(column, justify="right")
    brackets = {}
    with tempfile.TemporaryDirectory() as tmp:
        files = {fmt: Path(tmp) / f"{search.name}.{fmt}" for fmt in ("pomdp", "pomdpx")}
        for fmt, path in files.items():
            export_scenario(search, path, fmt)  # type: ignore[arg-type]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = read_pomdp(files["pomdp"])
        started = time.perf_counter()
        ours = make_solver("sarsop").solve(model, Budget(time_s=seconds, precision=1e-3))
        brackets["ours (.pomdp)"] = (ours.lower, ours.upper)
        table.add_row("armsearch SARSOP, .pomdp file", str(model.n_states), str(model.n_actions),
                      f"{ours.lower:.5g}", f"{ours.upper:.5g}", f"{time.perf_counter() - started:.1f}")
        appl = find_pomdpsol()
        for fmt, path in files.items() if appl else ():
            started = time.perf_counter()
            bounds = run_appl(appl, path, seconds)
            elapsed = time.perf_counter() - started
            if bounds:
                brackets[f"APPL ({fmt})"] = bounds
            table.add_row(f"APPL pomdpsol, .{fmt} file", str(model.n_states), str(model.n_actions),
                          *((f"{bounds[0]:.5g}", f"{bounds[1]:.5g}") if bounds else ("failed", "failed")),
                          f"{elapsed:.1f}")
    console.print(table)
    if not appl:
        console.print("pomdpsol not found (PATH or ../shared/tools/appl): APPL not run")
        return
    low = max(lo for lo, _ in brackets.values())
    high = min(hi for _, hi in brackets.values())
    verdict = "agree" if low <= high + 1e-6 * max(1.0, abs(high)) else "DISAGREE"
    console.print(f"brackets {verdict}: the largest lower bound {low:.5g} vs the smallest upper bound {high:.5g}")


if __name__ == "__main__":
    main()
