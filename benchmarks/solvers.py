"""Solver benchmark: our SARSOP-style solver against APPL SARSOP's ``pomdpsol``, in the same run.

Two sets of problems, each solver run once per problem, one after the other on the same file:

* closing: the ``REFERENCE.tsv`` rows that APPL closes within 60 s (``converged=yes``). The target
  gap is 1e-3 x max(1, |LB|), LB the reference lower bound on V(b0) (so absolute 1e-3 where
  |V(b0)| <= 1, relative 1e-3 above). It prints each solver's seconds until its gap at b0 first reached
  the target, the ratio ours / APPL's (both floored at 0.01 s, APPL's table resolution) and the
  worst ratio. Ours runs with ``Budget(time_s=BUDGET, precision=target)``, APPL with
  ``--timeout BUDGET --precision 1e-3``.
* hard: the rows APPL does not close (hallway, network, aloha.10) and the generated RockSample(5,5),
  RockSample(7,8), Tag and the 2,048-state maze (written to temporary ``.pomdp`` files for APPL):
  both solvers' bounds at 10 s and at BUDGET s, read from the progress histories of one run each
  ("no report yet" where a solver had not reported by then). A hard problem that APPL closes in the
  run also gets a row, marked *, in the closing table.

APPL's times are the Time column of its progress table (after its loading and initialisation,
which are reported apart); ours are from the start of ``solve`` (bound initialisation included).
Where our reader renormalises a corpus file (1d.noisy, 4x4.95: start vectors off by rounding, on
which APPL's upper bound fails), APPL gets that renormalised model written to a temporary file, as
REFERENCE.tsv's values were taken.
A gap-against-time plot per problem goes to ``out/bench/solvers/<problem>.png``. Nothing asserts.

    python benchmarks/solvers.py [--only tiger,tag] [--set closing|hard|all] [--budget 60] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from rich.console import Console
from rich.table import Table

from armsearch.pomdp.cassandra import read_pomdp, write_pomdp
from armsearch.pomdp.maze import Maze
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import rock_sample, tag
from armsearch.solvers.base import Budget
from armsearch.solvers.sarsop import SARSOPSolver

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT.parent / "shared" / "benchmarks" / "pomdp"
APPL_FALLBACK = ROOT.parent / "shared" / "tools" / "appl" / "pomdpsol"
OUT = ROOT / "out" / "bench" / "solvers"
PRECISION = 1e-3
#: The resolution of APPL's Time column; both solvers' times are floored at it for the ratio.
TIME_FLOOR = 0.01
#: The REFERENCE.tsv rows APPL does not close in 60 s that the hard set takes.
HARD_FILES = ("hallway.POMDP", "network.POMDP", "aloha.10.POMDP")


@dataclass
class Trace:
    """One solver's run on one problem: (seconds, lower, upper) points as its progress reported them."""

    solver: str
    points: list[tuple[float, float, float]] = field(default_factory=list)
    wall_s: float = math.nan
    note: str = ""
    gaps: list[float] | None = None  # the solver's own gap per point where it prints one (APPL's Precision)
    counts: dict[str, int] = field(default_factory=dict)  # trials, backups, alphas at the end of the run

    def time_to(self, gap: float) -> float | None:
        """The first reported time with a gap <= ``gap`` (upper - lower unless ``gaps`` is given), or None."""
        gaps = self.gaps if self.gaps is not None else [up - lo for _, lo, up in self.points]
        return next((p[0] for p, g in zip(self.points, gaps, strict=True) if g <= gap * (1 + 1e-9)), None)

    def at(self, seconds: float) -> tuple[float, float] | None:
        """The bounds last reported at or before ``seconds`` (the last ones when the run ended earlier)."""
        before = [(lo, up) for t, lo, up in self.points if t <= seconds]
        return before[-1] if before else None


@dataclass
class Problem:
    """A benchmark problem: its set, our model's loader, the file APPL reads (or a writer of one)."""

    name: str
    kind: str  # "closing" or "hard"
    load: Callable[[], TabularPOMDP]
    path: Path | None = None
    write: Callable[[Path], None] | None = None
    reference: float | None = None  # APPL's reference lower bound on V(b0)

    @property
    def target(self) -> float:
        return PRECISION * max(1.0, abs(self.reference)) if self.reference is not None else PRECISION


@dataclass
class Outcome:
    problem: Problem
    n_states: int
    ours: Trace
    appl: Trace | None

    def row(self) -> dict[str, object]:
        ours_t = self.ours.time_to(self.problem.target)
        appl_t = self.appl.time_to(self.problem.target) if self.appl else None
        ratio = (max(ours_t, TIME_FLOOR) / max(appl_t, TIME_FLOOR)
                 if ours_t is not None and appl_t is not None else None)
        return {"problem": self.problem.name, "set": self.problem.kind, "states": self.n_states,
                "reference_lb": self.problem.reference, "target_gap": self.problem.target,
                "ours_s_to_target": ours_t, "appl_s_to_target": appl_t, "ratio": ratio,
                "ours": _trace_json(self.ours), "appl": _trace_json(self.appl) if self.appl else None}


def _trace_json(trace: Trace, keep: int = 400) -> dict[str, object]:
    step = max(1, len(trace.points) // keep)
    points = trace.points[::step]
    if trace.points and points[-1] != trace.points[-1]:
        points.append(trace.points[-1])
    return {"solver": trace.solver, "wall_s": trace.wall_s, "note": trace.note, "counts": trace.counts,
            "points": points}


# ---------------------------------------------------------------------------------------------- problems
def read_reference(path: Path) -> list[dict[str, str]]:
    lines = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    header = lines[0].split("\t")
    return [dict(zip(header, line.split("\t"), strict=True)) for line in lines[1:]]


def _load(problem: Problem) -> tuple[TabularPOMDP, bool]:
    """The model, and whether reading it renormalised a row or the start vector (FormatWarning)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = problem.load()
    return model, any("renormalis" in str(w.message) for w in caught)


def _writer(build: Callable[[], TabularPOMDP]) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the terminal mask is not part of the format: absorbing states stay
            write_pomdp(build(), path)
    return write


def problems(console: Console) -> list[Problem]:
    """The closing set and the hard set; the corpus rows only when the corpus folder is present."""
    found: list[Problem] = []
    if BENCHMARKS.is_dir():
        for row in read_reference(BENCHMARKS / "REFERENCE.tsv"):
            path = BENCHMARKS / "valid" / row["file"]
            kind = "closing" if row["converged"] == "yes" else "hard" if row["file"] in HARD_FILES else ""
            if kind:
                found.append(Problem(row["file"], kind, lambda p=path: read_pomdp(p), path=path,
                                     reference=float(row["LB"])))
    else:
        console.print(f"[yellow]{BENCHMARKS} is absent: the closing set and the corpus' hard problems are "
                      "skipped; running the generated problems only[/]")
    generated: list[tuple[str, Callable[[], TabularPOMDP]]] = [
        ("RockSample_5_5", lambda: rock_sample(5, 5)), ("RockSample_7_8", lambda: rock_sample(7, 8)),
        ("Tag", tag)]
    found += [Problem(name, "hard", build, write=_writer(build)) for name, build in generated]
    found.append(Problem("maze_48x48", "hard", lambda: Maze().model(), write=lambda p: Maze().write(p)))
    return found


def _wanted(problem: Problem, only: set[str] | None, which: str) -> bool:
    if which != "all" and problem.kind != which:
        return False
    return only is None or problem.name.lower() in only or problem.name.split(".")[0].lower() in only


# ---------------------------------------------------------------------------------------------- runs
def run_ours(model: TabularPOMDP, budget_s: float, target: float) -> Trace:
    """Our solver with ``Budget(time_s=budget_s, precision=target)``, its progress reported every 0.01 s."""
    started = time.perf_counter()
    result = SARSOPSolver(report_interval=TIME_FLOOR).solve(model, Budget(time_s=budget_s, precision=target))
    trace = Trace("ours", [(p.seconds, p.lower, p.upper) for p in result.history], time.perf_counter() - started)
    trace.counts = {key: int(result.stats.get(key, 0)) for key in ("trials", "backups", "alphas")}
    trace.note = f"{trace.counts['trials']} trials, {trace.counts['backups']} backups, {trace.counts['alphas']} alphas"
    return trace


#: time, #Trial, #Backup, LBound, UBound, Precision, #Alphas, #Beliefs
_NUMBER = r"(-?[\d.eE+-]+)"
APPL_ROW = re.compile(rf"^\s*([\d.]+)\s+(\d+)\s+(\d+)\s+{_NUMBER}\s+{_NUMBER}\s+{_NUMBER}\s+(\d+)\s+\d+\s*$")
APPL_SETUP = re.compile(r"(loading|initialization) time\s*:\s*([\d.]+)s")


def parse_appl(stdout: str) -> tuple[list[tuple[float, float, float]], list[float], str, dict[str, int]]:
    """APPL's progress table as (time, LBound, UBound) rows, its Precision column (the gap, printed with
    more digits than U - L of the rounded bounds), its loading/initialisation times and its last row's
    trials, backups and alpha vectors."""
    rows = [m for m in map(APPL_ROW.match, stdout.splitlines()) if m]
    points = [(float(m.group(1)), float(m.group(4)), float(m.group(5))) for m in rows]
    setup = ", ".join(f"{what} {seconds} s" for what, seconds in APPL_SETUP.findall(stdout))
    counts = ({"trials": int(rows[-1].group(2)), "backups": int(rows[-1].group(3)), "alphas": int(rows[-1].group(7))}
              if rows else {})
    return points, [float(m.group(6)) for m in rows], setup, counts


def run_appl(binary: str, path: Path, budget_s: float) -> Trace:
    """``pomdpsol --timeout budget_s --precision 1e-3`` on ``path``; its table parsed into a Trace."""
    with tempfile.TemporaryDirectory() as tmp:
        command = [binary, "--timeout", f"{budget_s:g}", "--precision", f"{PRECISION:g}",
                   "--output", str(Path(tmp) / "out.policy"), str(path)]
        started = time.perf_counter()
        try:
            completed = subprocess.run(command, capture_output=True, text=True, cwd=tmp,
                                       timeout=2 * budget_s + 300)
        except subprocess.TimeoutExpired:
            return Trace("APPL", [], time.perf_counter() - started, "killed: no end within 2 x budget + 300 s")
        points, gaps, setup, counts = parse_appl(completed.stdout)
        note = setup if completed.returncode == 0 else f"exit {completed.returncode}; {setup}"
        if not points:
            note += "; no progress rows: " + (completed.stderr or completed.stdout)[-200:].replace("\n", " ")
        return Trace("APPL", points, time.perf_counter() - started, note, gaps, counts)


def find_appl() -> str | None:
    """pomdpsol on PATH, else at ../shared/tools/appl/pomdpsol, else None."""
    on_path = shutil.which("pomdpsol")
    if on_path:
        return on_path
    return str(APPL_FALLBACK) if APPL_FALLBACK.is_file() else None


def run_problem(problem: Problem, appl: str | None, budget_s: float, console: Console) -> Outcome:
    started = time.perf_counter()
    model, renormalised = _load(problem)
    console.print(f"[bold]{problem.name}[/] ({model.n_states} states, {model.n_actions} actions, "
                  f"{model.n_observations} observations) built in {time.perf_counter() - started:.2f} s; "
                  f"target gap {problem.target:.3g}")
    ours = run_ours(model, budget_s, problem.target)
    last = ours.points[-1] if ours.points else (math.nan,) * 3
    console.print(f"  ours: [{last[1]:.6g}, {last[2]:.6g}] at {last[0]:.2f} s ({ours.note})")
    trace = None
    if appl:
        with tempfile.TemporaryDirectory() as tmp:
            path = problem.path
            if renormalised or path is None:  # APPL reads the model as we solve it (README: 1d.noisy, 4x4.95)
                path = Path(tmp) / f"{problem.name}.pomdp"
                (problem.write or _writer(lambda: model))(path)
            trace = run_appl(appl, path, budget_s)
            if renormalised:
                trace.note += "; on our renormalised copy of the file"
        end = trace.points[-1] if trace.points else (math.nan,) * 3
        console.print(f"  APPL: [{end[1]:.6g}, {end[2]:.6g}] at {end[0]:.2f} s ({trace.note})")
    return Outcome(problem, model.n_states, ours, trace)


# ---------------------------------------------------------------------------------------------- report
def _f(value: float | None, digits: str = ".4g") -> str:
    return "—" if value is None or not math.isfinite(value) else format(value, digits)


def closing_table(outcomes: list[Outcome], budget_s: float) -> Table:
    table = Table(title=f"Time to the target gap on V(b0) (1e-3 x max(1, |LB|)), budget {budget_s:g} s each")
    for column in ("problem", "states", "target gap", "ours s", "APPL s", "ours / APPL", "our [L, U]",
                   "APPL [L, U]", "trials ours / APPL", "backups ours / APPL", "vectors ours / APPL"):
        table.add_column(column, justify="right")
    for o in outcomes:
        row = o.row()
        ours_end = o.ours.points[-1] if o.ours.points else None
        appl_end = o.appl.points[-1] if o.appl and o.appl.points else None
        ours_t = row["ours_s_to_target"]
        name = o.problem.name + ("" if o.problem.kind == "closing" else " *")
        table.add_row(name, str(o.n_states), _f(o.problem.target, ".3g"),
                      _f(ours_t, ".3f") if ours_t is not None else "[red]not reached[/]",
                      _f(row["appl_s_to_target"], ".3f"), _f(row["ratio"], ".2f"),
                      f"[{ours_end[1]:.6g}, {ours_end[2]:.6g}]" if ours_end else "—",
                      f"[{appl_end[1]:.6g}, {appl_end[2]:.6g}]" if appl_end else "—",
                      *(_pair(o, key) for key in ("trials", "backups", "alphas")))
    return table


def _pair(outcome: Outcome, key: str) -> str:
    appl = outcome.appl.counts.get(key) if outcome.appl else None
    return f"{outcome.ours.counts.get(key, '—')} / {'—' if appl is None else appl}"


def hard_table(outcomes: list[Outcome], checkpoints: tuple[float, ...]) -> Table:
    table = Table(title="Bounds on V(b0) at " + " and ".join(f"{c:g} s" for c in checkpoints))
    table.add_column("problem")
    table.add_column("states", justify="right")
    for c in checkpoints:
        for who in ("ours", "APPL"):
            table.add_column(f"{who} {c:g} s [L, U]", justify="right")
    for o in outcomes:
        cells = [o.problem.name, str(o.n_states)]
        for c in checkpoints:
            for trace in (o.ours, o.appl):
                bounds = trace.at(c) if trace else None
                cells.append(f"[{bounds[0]:.5g}, {bounds[1]:.5g}] gap {bounds[1] - bounds[0]:.3g}" if bounds
                             else "no report yet" if trace else "—")
        table.add_row(*cells)
    return table


def plot(outcome: Outcome, out_dir: Path) -> Path:
    """Gap against time, log-log, ours and APPL's, with the target gap dashed."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for trace, style in ((outcome.ours, "-"), (outcome.appl, "--")):
        if trace and trace.points:
            t = [max(p[0], TIME_FLOOR) for p in trace.points]
            gaps = trace.gaps if trace.gaps is not None else [up - lo for _, lo, up in trace.points]
            gap = [max(g, 1e-9) for g in gaps]
            ax.step(t, gap, style, where="post", label=trace.solver)
    ax.axhline(outcome.problem.target, color="grey", linestyle=":", label="target gap")
    ax.set(xscale="log", yscale="log", xlabel="seconds", ylabel="upper - lower at b0", title=outcome.problem.name)
    ax.legend()
    fig.tight_layout()
    path = out_dir / f"{outcome.problem.name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def print_summary(console: Console, closing: list[Outcome]) -> None:
    ratios = [(o.row()["ratio"], o.problem.name) for o in closing if o.row()["ratio"] is not None]
    missing = [o.problem.name for o in closing if o.row()["ratio"] is None]
    if any(o.problem.kind == "hard" for o in closing):
        console.print("* a hard-set problem that APPL closed in this run")
    if ratios:
        worst = max(ratios)
        console.print(f"worst ratio ours / APPL: {worst[0]:.2f} ({worst[1]}); over {len(ratios)} problems")
    if missing:
        console.print(f"no ratio (one side did not reach the target gap): {', '.join(missing)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", help="comma-separated problem names or file stems, any case "
                        "(tiger, rocksample_7_8, tag, maze_48x48)")
    parser.add_argument("--set", choices=("closing", "hard", "all"), default="all", help="which set to run")
    parser.add_argument("--budget", type=float, default=60.0, help="seconds per solver and problem (default 60)")
    parser.add_argument("--json", type=Path, help="also write the rows and progress traces as JSON")
    args = parser.parse_args()
    console = Console(width=200)
    appl = find_appl()
    console.print(f"APPL pomdpsol: {appl}" if appl else
                  f"[yellow]APPL pomdpsol is not on PATH nor at {APPL_FALLBACK}: running ours only[/]")
    only = {name.strip().lower() for name in args.only.split(",")} if args.only else None
    chosen = [p for p in problems(console) if _wanted(p, only, args.set)]
    if not chosen:
        console.print(f"[yellow]no problem of the {args.set} set matches --only {args.only}[/]")
    OUT.mkdir(parents=True, exist_ok=True)
    outcomes = []
    for problem in chosen:
        outcome = run_problem(problem, appl, args.budget, console)
        plot(outcome, OUT)
        outcomes.append(outcome)
    closing = [o for o in outcomes if o.problem.kind == "closing" or o.row()["appl_s_to_target"] is not None]
    hard = [o for o in outcomes if o.problem.kind == "hard"]
    if closing:
        console.print(closing_table(closing, args.budget))
        print_summary(console, closing)
    if hard:
        console.print(hard_table(hard, tuple(sorted({min(10.0, args.budget), args.budget}))))
    console.print(f"plots in {OUT}")
    if args.json:
        args.json.write_text(json.dumps([o.row() for o in outcomes], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
