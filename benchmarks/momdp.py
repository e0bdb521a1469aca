"""The camera-in-state form solved as a mixed observability model: momdp-sarsop against flat SARSOP
and APPL's ``pomdpsol`` on the same model.

Two scenarios with a motion cost and the declare reward: the seed box on a 7 x 9 lattice, and the built-in
seed box (6 x 8). For each, one anytime run per solver with the longest budget; the bounds on V(b0) and the
iterations (trials) at each checkpoint are read off its progress history (APPL's from its progress table),
so the numbers at 10 s are those of a 10 s run up to the last report before 10 s; times include each
solver's set-up. The last column is each run's last report (a solver whose set-up outlasts the budget
reports only after it).

* ``momdp``: :class:`armsearch.solvers.momdp_sarsop.MOMDPSARSOPSolver` on the factored export
  (:func:`armsearch.search.export.factored_camera_in_state`), set-up included in its time;
* ``flat``: :class:`armsearch.solvers.sarsop.SARSOPSolver` on the flat camera-in-state model
  (:func:`armsearch.search.tabular.camera_in_state`);
* ``appl``: ``pomdpsol`` (on PATH, or at ``../shared/tools/appl/pomdpsol``) on the POMDPX export, where
  the camera is a fully observed variable; its times count from its start (parsing included).

With ``--episodes N`` the momdp policy of the longest budget then runs against greedy on N paired episodes
(:func:`armsearch.api.evaluate`): snapshots, travel and success.

``--no-share-plans`` runs momdp-sarsop without plan sharing (``share_plans=False``), for comparison.

    python benchmarks/momdp.py [--checkpoints 10 60] [--motion 2.0] [--episodes 0] [--skip-flat] [--skip-appl]
                               [--no-share-plans]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.table import Table

from armsearch.api import evaluate
from armsearch.search import SearchModel, default_scenario
from armsearch.search.export import export_scenario
from armsearch.search.offline import solve_scenario
from armsearch.search.scenario import Scenario
from armsearch.search.tabular import camera_in_state
from armsearch.solvers.base import Budget, Progress
from armsearch.solvers.sarsop import SARSOPSolver

APPL_ROW = re.compile(r"^\s*([\d.]+)\s+(\d+)\s+\d+\s+(-?[\d.eE+-]+)\s+(-?[\d.eE+-]+)")
PRECISION = 1e-3


@dataclass
class Checkpoint:
    """A solver's state at a checkpoint: seconds, iterations and the bracket on V(b0)."""

    seconds: float
    iterations: int
    lower: float
    upper: float


def scenario(rows: int | None, cols: int | None, motion_per_m: float) -> Scenario:
    """The seed box with the declare reward and a motion cost, on ``rows`` x ``cols`` (None: the built-in)."""
    base = default_scenario()
    update = {"reward": base.reward.model_copy(update={"kind": "declare"}),
              "costs": base.costs.model_copy(update={"motion_per_m": motion_per_m})}
    if rows is not None:
        update["lattice"] = base.lattice.model_copy(update={"rows": rows, "cols": cols})
    return base.model_copy(update=update)


def at(history: list[tuple[float, int, float, float]], seconds: float) -> Checkpoint | None:
    """The last (seconds, iterations, lower, upper) reported by ``seconds``."""
    rows = [row for row in history if row[0] <= seconds]
    return Checkpoint(*rows[-1]) if rows else None


def ours_history(history: list[Progress], offset: float) -> list[tuple[float, int, float, float]]:
    return [(event.seconds + offset, event.iteration, event.lower, event.upper) for event in history]


def run_momdp(search: SearchModel, budget_s: float, share_plans: bool = True):
    """momdp-sarsop through the planner's path (factoring, solving, placing the policy): history and policy."""
    started = time.perf_counter()
    offset = [0.0]

    def first(event: Progress) -> None:  # the set-up before the solver's clock starts counts
        if not offset[0]:
            offset[0] = time.perf_counter() - started - event.seconds

    policy, result = solve_scenario(search, "momdp-sarsop", Budget(time_s=budget_s, precision=PRECISION),
                                    progress=first, share_plans=share_plans)
    return ours_history(result.history, offset[0]), policy, result


def run_flat(search: SearchModel, budget_s: float):
    started = time.perf_counter()
    model = camera_in_state(search).pomdp
    offset = time.perf_counter() - started
    result = SARSOPSolver().solve(model, Budget(time_s=budget_s, precision=PRECISION))
    return ours_history(result.history, offset), result


def run_appl(binary: str, search: SearchModel, budget_s: float) -> list[tuple[float, int, float, float]] | None:
    """APPL's progress rows (seconds, trials, lower, upper) on the POMDPX export."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.pomdpx"
        export_scenario(search, path, "pomdpx")
        command = [binary, str(path), "--timeout", str(budget_s), "--precision", str(PRECISION),
                   "-o", str(Path(tmp) / "out.policy")]
        started = time.perf_counter()
        try:
            completed = subprocess.run(command, capture_output=True, text=True, timeout=budget_s * 4 + 120)
            output = completed.stdout
        except subprocess.TimeoutExpired as exc:
            output = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        except OSError:
            return None
    elapsed = time.perf_counter() - started
    rows = []
    for line in output.splitlines():
        match = APPL_ROW.match(line)
        if match:
            rows.append((float(match.group(1)), int(match.group(2)), float(match.group(3)), float(match.group(4))))
    # APPL's table counts from the end of its loading (initialization included); add the loading
    setup = sum(float(value) for value in re.findall(r"loading time\s*:\s*([\d.]+)", output))
    rows = [(seconds + setup, *rest) for seconds, *rest in rows]
    return rows or [(elapsed, 0, float("nan"), float("nan"))]


def find_appl() -> str | None:
    binary = shutil.which("pomdpsol")
    local = Path(__file__).resolve().parents[1] / ".." / "shared" / "tools" / "appl" / "pomdpsol"
    return binary or (str(local) if local.exists() else None)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoints", type=float, nargs="+", default=[10.0, 60.0])
    parser.add_argument("--motion", type=float, default=2.0, help="costs.motion_per_m")
    parser.add_argument("--episodes", type=int, default=0)
    parser.add_argument("--skip-flat", action="store_true")
    parser.add_argument("--skip-appl", action="store_true")
    parser.add_argument("--no-share-plans", action="store_true")
    args = parser.parse_args()
    console = Console()
    budget = max(args.checkpoints)
    appl = None if args.skip_appl else find_appl()
    console.print(f"APPL pomdpsol: {appl or 'not run'}")
    for label, rows, cols in (("seed box 7x9", 7, 9), ("built-in seed box", None, None)):
        search = SearchModel.from_scenario(scenario(rows, cols, args.motion))
        flat_model = camera_in_state(search).pomdp
        console.print(f"\n[bold]{label}[/], motion_per_m = {args.motion:g}: {flat_model.summary()}")
        runs: dict[str, list[tuple[float, int, float, float]] | None] = {}
        runs["momdp"], policy, result = run_momdp(search, budget, not args.no_share_plans)
        console.print(f"momdp stats: {result.stats}")
        if not args.skip_flat:
            runs["flat"], _ = run_flat(search, budget)
        if appl:
            runs["appl"] = run_appl(appl, search, budget)
        table = Table("solver", *[f"{c:g} s: iterations, [lower, upper]" for c in args.checkpoints], "last report")
        for name, history in runs.items():
            cells = []
            for seconds in [*args.checkpoints, float("inf")]:
                point = at(history or [], seconds)
                cells.append("-" if point is None else
                             f"{point.iterations}, [{point.lower:.4g}, {point.upper:.4g}] at {point.seconds:.1f} s")
            table.add_row(name, *cells)
        console.print(table)
        if args.episodes:
            evaluation = evaluate(search, ["policy", "greedy"], args.episodes, policy=policy)
            for metrics in evaluation.metrics:
                console.print(f"{metrics.planner}: snapshots {metrics.snapshots.mean:.2f} +- "
                              f"{metrics.snapshots.half_width:.2f}, travel {metrics.travel_m.mean:.3f} m +- "
                              f"{metrics.travel_m.half_width:.3f}, success {metrics.success.mean:.3f} +- "
                              f"{metrics.success.half_width:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
