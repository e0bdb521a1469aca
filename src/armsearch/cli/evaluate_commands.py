"""Commands on batches of simulated searches: ``evaluate`` (Monte Carlo with common random numbers, locally
or on Dask, optionally into an SQLite file) and ``report`` (the table of a stored run)."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.measure import Measurement
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from armsearch import api
from armsearch.api import bound_ratio
from armsearch.cli.common import (
    FormulationOption,
    JsonOption,
    ScenarioArgument,
    app,
    err,
    fmt_value,
    out,
    print_json,
    solve_policy,
    user_errors,
)
from armsearch.evaluation.montecarlo import check_run_counts
from armsearch.evaluation.store import ResultStore, StoreError
from armsearch.pomdp.errors import ArmsearchError, ConfigurationError

if TYPE_CHECKING:
    from armsearch.evaluation.metrics import EpisodeRecord, Interval, PlannerMetrics
    from armsearch.search.offline import ScenarioPolicy
    from armsearch.search.structured import SearchModel

#: The planners `evaluate` compares when --planners is not given: those that beat greedy (`armsearch planners`), and
#: greedy, the reference.
DEFAULT_PLANNERS = "rollout,infogain,greedy"
#: Seconds to wait for a Dask scheduler to answer, and then for its first worker.
DASK_CONNECT_TIMEOUT_S = 5.0
DASK_WORKER_TIMEOUT_S = 10.0
#: What a Dask scheduler address looks like: [protocol://]host:port (IPv6 hosts in brackets).
SCHEDULER_ADDRESS = re.compile(r"([a-z][a-z0-9+.-]*://)?(\[[0-9a-fA-F:]+\]|[^\s:/\[\]]+):\d{1,5}")
#: The widest the table may get when stdout is not a terminal.
TABLE_WIDTH = 160


class EvaluationProgress:
    """A rich progress bar of planner-episodes on stderr, fed by ``evaluate_planners``' callback."""

    def __init__(self, console: Console, enabled: bool | None = None) -> None:
        enabled = console.is_terminal if enabled is None else enabled
        self.progress = Progress(TextColumn("evaluating"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("planner-episodes"), TimeElapsedColumn(), TextColumn("eta"),
                                 TimeRemainingColumn(), console=console, disable=not enabled, transient=False)
        self.task = self.progress.add_task("evaluate", total=None)
        self.done = 0

    def __call__(self, done: int, total: int) -> None:
        self.done = done
        self.progress.update(self.task, completed=done, total=total)

    def __enter__(self) -> EvaluationProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()


# ---------------------------------------------------------------------------- arguments


def parse_planner_names(text: str) -> list[str]:
    """Comma-separated registry names (each may carry options, ``rollout@wrong_penalty=10``), checked against
    PLANNER_NAMES, in the order given, no repeats."""
    from armsearch.planners import PLANNER_NAMES

    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise ArmsearchError(f"--planners is empty; give a comma-separated list of: {', '.join(PLANNER_NAMES)}")
    unknown = [n for n in names if n.split("@", 1)[0].strip() not in PLANNER_NAMES]
    if unknown:
        raise ConfigurationError(f"--planners: unknown planner(s) {', '.join(unknown)}; known planners: "
                                 f"{', '.join(PLANNER_NAMES)}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ArmsearchError(f"--planners lists {', '.join(repeated)} more than once; give each planner once")
    return names


def choose_reference(names: Sequence[str], requested: str | None) -> str:
    """``requested`` if it is one of ``names``; by default "greedy" when listed, else the first name
    (:func:`armsearch.api.default_reference`)."""
    if requested is not None:
        if requested not in names:
            raise ArmsearchError(f"--reference {requested!r} is not among the evaluated planners: "
                                 f"{', '.join(names)}")
        return requested
    return api.default_reference(names)


def _offline_policy(search: SearchModel, names: Sequence[str], policy_file: Path | None, time_s: float,
                    formulation: str, show_progress: bool) -> ScenarioPolicy | None:
    """The policy from ``--policy``; else, if a listed planner needs one, solved first (as ``run`` does)."""
    if policy_file is not None:
        return api.load_policy(policy_file, search)
    needing = [n for n in names if api.needs_policy(n)]
    if not needing:
        return None
    err.print(f"[dim]no --policy given: solving the scenario first for {', '.join(needing)} "
              f"({time_s:g} s sarsop budget)[/]")
    return solve_policy(search, "sarsop", time_s, 1e-3, formulation, show_progress=show_progress)


def _dask_client(address: str) -> Any:
    """A ``distributed.Client`` on ``address`` with at least one worker, or a one-line error."""
    try:
        import distributed
    except ImportError as exc:
        raise ArmsearchError("--scheduler needs the 'distributed' package: pip install 'armsearch[dask]'") \
            from exc
    if not SCHEDULER_ADDRESS.fullmatch(address):
        raise ArmsearchError(f"--scheduler {address!r} is not a Dask scheduler address; give the one `dask scheduler` "
                             "prints, such as tcp://HOST:8786")
    hint = (f"start one with `dask scheduler` (it prints its tcp:// address) and workers with "
            f"`dask worker {address}`, then pass that address")
    try:
        client = distributed.Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except Exception as exc:  # OSError (unreachable), ValueError (malformed), anything the comm layer raises
        raise ArmsearchError(f"--scheduler {address}: no Dask scheduler answered within "
                             f"{DASK_CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}: {exc}); {hint}") from None
    try:
        client.wait_for_workers(1, timeout=DASK_WORKER_TIMEOUT_S)
    except Exception:
        client.close()
        raise ArmsearchError(f"--scheduler {address}: the scheduler has no workers after "
                             f"{DASK_WORKER_TIMEOUT_S:g} s; start some with `dask worker {address}`") from None
    return client


class RecordingStore(ResultStore):
    """A ResultStore that remembers the id of the run it began (to count its rows after Ctrl-C)."""

    run_id: int | None = None

    def begin_run(self, **kwargs: Any) -> int:
        self.run_id = super().begin_run(**kwargs)
        return self.run_id


def _open_store(path: Path) -> RecordingStore:
    try:
        return RecordingStore(path)
    except StoreError as exc:
        raise StoreError(f"--out {exc}") from None
    except OSError as exc:
        raise ArmsearchError(f"--out {path}: cannot open it ({exc})") from None


# ---------------------------------------------------------------------------- output


def stdout() -> Console:
    """The stdout console: a terminal wraps the tables to its width; a pipe or file gets lines up to
    :data:`TABLE_WIDTH` characters (rich would otherwise assume 80 and wrap every table)."""
    return out if out.is_terminal else Console(highlight=False, width=TABLE_WIDTH)


def _fmt_interval(interval: Interval, digits: int = 2, compact: bool = False, signed: bool = False) -> str:
    """``mean [low, high]``, or ``mean ± half-width`` when ``compact`` (the t interval is symmetric)."""
    mean = f"{interval.mean:+.{digits}f}" if signed and interval.mean != 0 else f"{interval.mean:.{digits}f}"
    if not math.isfinite(interval.low):
        return mean
    if compact:
        return f"{mean} ± {interval.half_width:.{digits}f}"
    return f"{mean} [{interval.low:.{digits}f}, {interval.high:.{digits}f}]"


def _luck_removed(metrics: Sequence[PlannerMetrics]) -> bool:
    """Some planner has a luck-removed difference of snapshots (records stored before luck have none)."""
    return any("snapshots" in m.versus_controlled for m in metrics)


def metrics_table(metrics: Sequence[PlannerMetrics], reference: str, title: str, compact: bool = False) -> Table:
    """One row per planner: snapshots with their CI, rates, budget hits, travel, decision times, paired
    difference of snapshots against ``reference``, plain and with the luck removed.

    ``compact`` (for narrow terminals) writes the intervals as ``mean ± half-width`` with one decimal under
    short headings, leaves out the episodes column (every planner ran the episodes the title gives) and
    keeps one difference: with the luck removed where the records allow it, else the plain one."""
    ci = "± 95%" if compact else "[95% CI]"
    lucky = _luck_removed(metrics)  # compact: one Δ column, luck removed when it can be
    headings = ([f"snapshots\n{ci}", "right", "wrong", "budget", "travel\nm", "ms med\n/ p95",
                 f"Δ vs {reference}\n{'luck removed' if lucky else ci}"] if compact else
                ["episodes", f"snapshots\nmean {ci}", "success\nrate", "wrong\nrate", "budget\nhits",
                 "travel m\nmean", "decision ms\nmedian / p95", f"Δ snapshots vs\n{reference} {ci}",
                 f"Δ snapshots, luck\nremoved {ci}"])
    digits = 1 if compact else 2
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, collapse_padding=compact,
                  pad_edge=not compact)
    table.add_column("planner", no_wrap=True)
    for heading in headings:
        table.add_column(escape(heading), justify="right")
    for m in metrics:
        versus = m.versus.get("snapshots")
        controlled = m.versus_controlled.get("snapshots")
        if m.planner == reference:
            diff = controlled_diff = "reference"
        else:
            diff = "—" if versus is None else _fmt_interval(versus, digits, compact=compact, signed=True)
            controlled_diff = ("—" if controlled is None else
                               _fmt_interval(controlled, digits, compact=compact, signed=True))
        times = (f"{m.decision_ms_median:.2g}/{m.decision_ms_p95:.2g}" if compact else
                 f"{m.decision_ms_median:.3g} / {m.decision_ms_p95:.3g}")
        cells = [escape(m.planner), str(m.episodes), escape(_fmt_interval(m.snapshots, digits, compact=compact)),
                 f"{m.success.mean:.3f}", f"{m.wrong.mean:.3f}", str(m.budget_hits), f"{m.travel_m.mean:.3f}",
                 times, escape(diff), escape(controlled_diff)]
        if compact:
            cells = cells[:1] + cells[2:-2] + [escape(controlled_diff if lucky else diff)]
        table.add_row(*cells)
    return table


def _fitting_table(console: Console, metrics: Sequence[PlannerMetrics], reference: str, title: str) -> Table:
    """The bracketed table if it fits the console's width, else the compact one."""
    table = metrics_table(metrics, reference, title)
    if Measurement.get(console, console.options.update_width(10 * TABLE_WIDTH), table).maximum <= console.width:
        return table
    return metrics_table(metrics, reference, title, compact=True)


def _has_clock(metrics: Sequence[PlannerMetrics]) -> bool:
    """Every planner's records carry the robot clock (runs stored before it have none)."""
    return all(math.isfinite(m.robot_seconds.mean) for m in metrics)


def time_table(metrics: Sequence[PlannerMetrics], reference: str) -> Table:
    """Robot time per planner: mean seconds to the end of the run (the push included), the object gone
    first, success by its probabilities, and the paired differences against ``reference`` with the luck
    removed where the records allow it."""
    table = Table(title="robot time (simulated clock: decisions, travel, settle, capture, detect, push)",
                  title_justify="left", box=box.SIMPLE_HEAD)
    table.add_column("planner", no_wrap=True)
    for heading in ("robot s\nmean [95% CI]", "gone\nrate", "success\nby probability",
                    f"Δ robot s vs {reference}\nluck removed [95% CI]", f"Δ success vs {reference}\nby probability"):
        table.add_column(escape(heading), justify="right")
    for m in metrics:
        if m.planner == reference:
            seconds = success = "reference"
        else:
            plain = m.versus.get("robot_seconds")
            controlled = m.versus_controlled.get("robot_seconds", plain)
            seconds = "—" if controlled is None else _fmt_interval(controlled, 2, signed=True)
            by_probability = m.versus_controlled.get("success")
            success = "—" if by_probability is None else _fmt_interval(by_probability, 3, signed=True)
        table.add_row(escape(m.planner), escape(_fmt_interval(m.robot_seconds, 2)), f"{m.gone.mean:.3f}",
                      f"{m.controlled['success'].mean:.3f}", escape(seconds), escape(success))
    return table


def print_report(metrics: Sequence[PlannerMetrics], reference: str, lower_bound: float | None,
                 confidence: float | None, title: str) -> None:
    """The table, the robot-time table, then the information-theoretic lower bound and each planner's
    ratio to it."""
    console = stdout()
    console.print(_fitting_table(console, metrics, reference, title))
    if _has_clock(metrics):
        console.print(time_table(metrics, reference))
    if _luck_removed(metrics):
        console.print("luck removed: the same paired difference with each episode's luck (how its observations "
                      "compared with what the belief expected) regressed out; unbiased, and narrower")
    at = "" if confidence is None else f" (right with probability >= {confidence:g})"
    if lower_bound is None:
        stdout().print("lower bound on expected snapshots: not recorded")
        return
    stdout().print(f"information-theoretic lower bound on expected snapshots{at}: {fmt_value(lower_bound)}")
    ratios = [(m.planner, bound_ratio(m.snapshots.mean, lower_bound)) for m in metrics]
    if all(r is not None for _, r in ratios):
        stdout().print("mean snapshots / bound: " + ", ".join(f"{escape(n)} {r:.2f}x" for n, r in ratios))


def summary_payload(metrics: Sequence[PlannerMetrics], reference: str, lower_bound: float | None,
                    run_id: int | None, seed: int, episodes: int, **extra: Any) -> dict[str, Any]:
    """The ``--json`` object of ``evaluate`` and ``report``: :func:`armsearch.api.evaluation_summary`."""
    return api.evaluation_summary(metrics, reference, lower_bound, run_id, seed, episodes, **extra)


def _print_plots(paths: Sequence[Path]) -> None:
    stdout().print(escape(f"plots: {', '.join(str(p) for p in paths)}"))


def _write_plots(records: Sequence[EpisodeRecord], directory: Path) -> list[Path]:
    from armsearch.evaluation.metric_plots import save_evaluation_plots

    paths = save_evaluation_plots(records, directory)
    _print_plots(paths)
    return paths


# ---------------------------------------------------------------------------- commands


@app.command()
@user_errors
def evaluate(
    scenario: ScenarioArgument = None,
    planners: Annotated[str, typer.Option(
        help="Comma-separated planner names from the planner registry (armsearch.planners.PLANNER_NAMES; an "
             "unknown name lists them), e.g. policy,lookahead,greedy,raster.")]
    = DEFAULT_PLANNERS,
    episodes: Annotated[int, typer.Option(help="Episodes per planner (the same episodes for all).")] = 1000,
    seed: Annotated[int, typer.Option(help="Seed of the common random numbers (truths and detector noise).")]
    = 0,
    workers: Annotated[int, typer.Option(help="Local worker processes (1: in this process).")] = 2,
    scheduler: Annotated[str | None, typer.Option(
        help="Run on a Dask cluster instead: the address of a running `dask scheduler`, e.g. "
             "tcp://HOST:8786 (--workers is then ignored).")] = None,
    out_db: Annotated[Path | None, typer.Option(
        "--out", help="Append the run to this SQLite results file (created if new; earlier runs are kept; "
                      "episodes are written chunk by chunk, so an interrupted run keeps what finished).")]
    = None,
    plots: Annotated[Path | None, typer.Option(
        help="Write snapshots_cdf.png, success_by_budget.png and travel.png into this folder. Without it no "
             "plots are drawn, with or without --out (`armsearch report DB --plots DIR` draws them later).")]
    = None,
    reference: Annotated[str | None, typer.Option(
        help="The planner the paired differences are taken against; default: greedy if evaluated (a baseline "
             "that needs no solver), else the first planner listed.")] = None,
    max_snapshots: Annotated[int | None, typer.Option(help="Override the scenario's stop.max_snapshots.")]
    = None,
    policy: Annotated[Path | None, typer.Option(
        help="An offline policy from `armsearch plan` for the policy planner (and the lookahead's leaves); "
             "without it the scenario is solved first if the policy planner is listed.")] = None,
    time_s: Annotated[float, typer.Option("--time", help="SARSOP budget in seconds when a policy is needed "
                                                         "and no --policy is given.")] = 20.0,
    formulation: FormulationOption = "auto",
    as_json: JsonOption = False,
) -> None:
    """Compare planners on the same simulated searches: table, lower bound, optional SQLite and plots."""
    names = parse_planner_names(planners)
    reference_name = choose_reference(names, reference)
    check_run_counts(episodes, workers, seed, flag="--", min_episodes=1)
    if max_snapshots is not None and max_snapshots < 1:
        raise ArmsearchError(f"--max-snapshots must be >= 1, got {max_snapshots}")
    if out_db is not None and out_db.is_dir():
        raise ArmsearchError(f"--out {out_db} is a folder; give a file path such as {out_db / 'results.db'}")
    search = api.load(scenario)
    client = _dask_client(scheduler) if scheduler is not None else None
    store = None
    try:
        offline = _offline_policy(search, names, policy, time_s, formulation, show_progress=err.is_terminal)
        store = _open_store(out_db) if out_db is not None else None
        where = f"Dask scheduler {scheduler}" if scheduler else (
            f"{workers} worker processes" if workers > 1 else "this process")
        err.print(f"[dim]{episodes} episodes x {len(names)} planners on {escape(where)}, seed {seed}[/]")
        try:
            with EvaluationProgress(err) as bar:
                evaluation = api.evaluate(search, names, episodes, seed, policy=offline, reference=reference_name,
                                          workers=workers, scheduler=client, progress=bar,
                                          max_snapshots=max_snapshots, store=store)
        except KeyboardInterrupt:
            _interrupted(store, out_db)
    finally:
        if client is not None:
            client.close()
        if store is not None:
            store.close()
    title = (f"{search.name}: {episodes} episodes per planner, seed {seed}, common random numbers "
             f"({evaluation.seconds:.1f} s)")
    print_report(evaluation.metrics, reference_name, evaluation.lower_bound, evaluation.result.bound_confidence,
                 title)
    if evaluation.run_id is not None:
        stdout().print(escape(f"stored in {out_db} as run {evaluation.run_id}"))
    if plots is not None:
        _print_plots(evaluation.plot(plots))
    if as_json:
        print_json(evaluation.to_json())


def _interrupted(store: RecordingStore | None, path: Path | None) -> NoReturn:
    """Ctrl-C: say what was kept, exit 130, no traceback."""
    run_id = None if store is None else store.run_id
    if store is None:
        err.print("[yellow]interrupted:[/] nothing stored (no --out given)")
    elif run_id is None:
        err.print(f"[yellow]interrupted:[/] before the run was recorded; {escape(str(path))} is unchanged")
    else:
        info = store.run(run_id)
        err.print(f"[yellow]interrupted:[/] {info.stored} of {info.episodes * len(info.planners)} planner-episodes "
                  f"stored in {escape(str(path))} as run {run_id}")
    raise typer.Exit(130)


@app.command()
@user_errors
def report(
    results: Annotated[Path, typer.Argument(help="An SQLite results file written by `armsearch evaluate --out`.",
                                            show_default=False)],
    run: Annotated[int | None, typer.Option(help="The run id; default: the latest run in the file.")] = None,
    reference: Annotated[str | None, typer.Option(
        help="The planner of the paired differences; default: greedy if evaluated, else the first.")] = None,
    plots: Annotated[Path | None, typer.Option(help="Also write the run's plots into this folder.")] = None,
    list_runs: Annotated[bool, typer.Option("--list", help="List the file's runs instead.")] = False,
    as_json: JsonOption = False,
) -> None:
    """Print the table of a stored evaluation run (and optionally its plots)."""
    if not results.is_file():
        raise ArmsearchError(f"{results}: no such results file; write one with `armsearch evaluate --out "
                             f"{results}`")
    if results.stat().st_size == 0:
        raise ArmsearchError(f"{results}: an empty file, not an armsearch results file")
    with ResultStore(results) as store:
        runs = store.runs()
        if not runs:
            raise ArmsearchError(f"{results}: the file holds no evaluation runs")
        if list_runs:
            _print_runs(runs)
            if as_json:
                print_json({"runs": [{"run_id": r.run_id, "created": r.created, "scenario": r.scenario_name,
                                      "seed": r.seed, "episodes": r.episodes, "planners": r.planner_names,
                                      "stored": r.stored} for r in runs]})
            return
        info = store.run(run) if run is not None else runs[-1]
        records = store.episodes(info.run_id)
        if not records:
            raise ArmsearchError(f"{results}: run {info.run_id} has no episodes stored")
        names = list(dict.fromkeys(r.planner for r in records))
        reference_name = choose_reference(names, reference)
        metrics = store.summaries(info.run_id, reference_name)
    complete = "" if info.complete else (f"; interrupted: {info.stored} of "
                                         f"{info.episodes * len(info.planners)} planner-episodes stored")
    title = (f"run {info.run_id} of {results} ({info.created}): {info.scenario_name}, {info.episodes} episodes "
             f"per planner, seed {info.seed}{complete}")
    print_report(metrics, reference_name, info.lower_bound, info.bound_confidence, escape(title))
    if plots is not None:
        _write_plots(records, plots)
    if as_json:
        print_json(summary_payload(metrics, reference_name, info.lower_bound, info.run_id, info.seed,
                                   info.episodes, scenario=info.scenario_name, created=info.created,
                                   bound_confidence=info.bound_confidence, max_snapshots=info.max_snapshots,
                                   stored=info.stored, complete=info.complete, database=str(results),
                                   runs=[r.run_id for r in runs]))


def _print_runs(runs: Sequence[Any]) -> None:
    table = Table(title="runs", title_justify="left")
    for column in ("run", "created", "scenario", "seed", "episodes", "planners", "stored"):
        table.add_column(column, justify="right" if column in ("run", "seed", "episodes", "stored") else "left")
    for r in runs:
        table.add_row(str(r.run_id), r.created, escape(r.scenario_name), str(r.seed), str(r.episodes),
                      escape(",".join(r.planner_names)), f"{r.stored}/{r.episodes * len(r.planners)}")
    stdout().print(table)
