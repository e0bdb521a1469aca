"""Robot commands: ``calibrate collect``, ``calibrate fit``, ``calibrate timing`` and the pybullet backend of
``run``.

The calibration of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects"
(section "Observations": f(O, d, k) "trained from measurements as a function of zoom and distance"):
``collect`` takes snapshots of known placements in the simulated world and stores the detector's
output (resumable, every row committed); ``fit`` turns them into a ``detection.model`` file with 95 %
intervals; ``timing`` fits the scenario's ``[timing]`` to the simulated arm's joint-space moves.
``run --backend pybullet`` is the executive: move, capture, detect, update, log, reach; its ``--json``
summary has ``robot_seconds`` (the arm's clock at the end of the run), ``gone``, ``success`` and
``contact_s``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from armsearch.cli.common import JsonOption, err, out, print_json, user_errors
from armsearch.cli.search_commands import ScenarioArgument, load_search
from armsearch.pomdp.errors import ArmsearchError

if TYPE_CHECKING:
    from armsearch.evaluation.episode import Step
    from armsearch.planners.base import Planner
    from armsearch.robot.executive import SnapshotRecord
    from armsearch.search.structured import SearchModel

calibrate_app = typer.Typer(
    name="calibrate",
    help="Measure the detector in the simulated world and fit the scenario's detection model.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: Backends that render pictures and run the detector on them.
ROBOT_BACKENDS = ("pybullet",)
DEFAULT_PIXELS = 96


def check_pixels(pixels: int) -> int:
    if pixels < 16 or pixels > 1024:
        raise ArmsearchError(f"--pixels {pixels}: the camera image side must be 16..1024 pixels (e.g. 96)")
    return pixels


def _check_backend(backend: str) -> None:
    if backend not in ROBOT_BACKENDS:
        raise ArmsearchError(f"--backend {backend!r}: calibration needs a world that renders pictures; "
                             f"backends: {', '.join(ROBOT_BACKENDS)}")


# ---------------------------------------------------------------------------- calibrate collect


@calibrate_app.command("collect")
@user_errors
def collect(
    scenario: ScenarioArgument = None,
    backend: Annotated[str, typer.Option(help="pybullet: the simulated Panda with its hand camera.")] = "pybullet",
    samples: Annotated[int, typer.Option(help="Snapshots in the run (a resumed run takes the missing ones).")]
    = 2000,
    out_path: Annotated[Path, typer.Option("--out", help="The measurements file (SQLite; appended to).")]
    = Path("measurements.db"),
    seed: Annotated[int, typer.Option(help="Seed of the placements, viewpoints, colours and lighting.")] = 0,
    pixels: Annotated[int, typer.Option(help="Camera image side in pixels.")] = DEFAULT_PIXELS,
    as_json: JsonOption = False,
) -> None:
    """Snapshots of known placements: truth, viewpoint, zoom and the detector's output (resumable)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from armsearch.robot.calibration import MeasurementStore, collect_measurements, run_key_for
    from armsearch.robot.executive import build_world_and_detector

    _check_backend(backend)
    check_pixels(pixels)
    if samples < 1:
        raise ArmsearchError(f"--samples {samples}: give at least one snapshot (e.g. 2000)")
    search = load_search(scenario)
    toml = search.scenario.to_toml() if search.scenario is not None else ""
    label = f"{backend}-{pixels}px"  # a resumed run must render the same pictures
    run_key = run_key_for(search.name, toml, label, seed)
    store = MeasurementStore(out_path)
    world, detector = build_world_and_detector(search, pixels=pixels, seed=seed)
    try:
        before = store.run(run_key).stored if any(r.run_key == run_key for r in store.runs()) else 0
        done = min(before, samples)
        columns = (TextColumn("[bold]collect[/]"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("faults {task.fields[faults]}"), TimeRemainingColumn())
        with Progress(*columns, console=err, transient=False) as progress:
            task = progress.add_task("collect", total=samples, completed=done, faults=0)
            faults = 0

            def advance(row: Any) -> None:
                nonlocal faults
                faults += row.fault is not None
                progress.update(task, advance=1, faults=faults)

            try:
                result = collect_measurements(search, world, detector, samples, store, seed=seed, backend=label,
                                              scenario_toml=toml, on_sample=advance)
            except KeyboardInterrupt:
                progress.stop()
                kept = store.run(run_key).stored if any(r.run_key == run_key for r in store.runs()) else 0
                err.print(f"[yellow]interrupted:[/] kept {kept} measurements in {escape(str(out_path))} "
                          f"(run {escape(run_key)}); run the same command again to resume")
                raise typer.Exit(130) from None
        total = store.run(run_key)
    finally:
        world.close()
        store.close()
    out.print(escape(f"{out_path}: run {run_key}: {result.stored} new measurements ({result.faults} faults), "
                     f"{result.skipped_existing} already stored; {total.stored} in all"))
    if as_json:
        print_json({"out": str(out_path), "run_key": run_key, "stored": result.stored,
                    "skipped_existing": result.skipped_existing, "faults": result.faults, "total": total.stored})


# ---------------------------------------------------------------------------- calibrate fit


@calibrate_app.command("fit")
@user_errors
def fit(
    measurements: Annotated[Path, typer.Argument(help="A measurements file of `armsearch calibrate collect`.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The detection model file to write.")]
    = Path("detection.toml"),
    plot: Annotated[Path | None, typer.Option(help="Where to plot the fitted curves with their intervals (PNG) "
                                                   "[default: the output file with .png].")] = None,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Do not draw the curves.")] = False,
    run_key: Annotated[str | None, typer.Option("--run", help="The run to fit (needed when the file holds "
                                                              "several).")] = None,
    threshold: Annotated[float, typer.Option(help="O1 iff the cue network's P(present | cues) >= this.")] = 0.5,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing output file.")] = False,
    as_json: JsonOption = False,
) -> None:
    """Fit P(O1 | zoom, distance) with 95 % intervals and the false-alarm rate; write a detection model."""
    from armsearch.robot.calibration import MeasurementStore, fit_detection

    if output.exists() and not force:
        raise ArmsearchError(f"{output} exists; give another -o file or --force to replace it")
    plot = None if no_plot else (plot if plot is not None else output.with_suffix(".png"))
    if plot is not None and plot.exists() and not force:
        raise ArmsearchError(f"{plot} exists; give another --plot file or --force to replace it")
    with MeasurementStore(measurements, create=False) as store:
        result = fit_detection(store, run_key=run_key, threshold=threshold)
    output.parent.mkdir(parents=True, exist_ok=True)
    result.write(output)
    table = Table(title=f"P(O1 | zoom, distance) from run {escape(result.run_key)}: {result.samples} snapshots, "
                        f"{result.faults} fault rows skipped", title_justify="left")
    for column in ("zoom", "distance", "n", "mean", "95% interval"):
        table.add_column(column, justify="right")
    for level in sorted(result.curves):
        for distance, mean, low, high, n in result.curves[level]:
            table.add_row(str(level), f"{distance:.3g}", str(n), f"{mean:.3f}", f"[{low:.3f}, {high:.3f}]")
    out.print(table)
    fa, fa_low, fa_high, fa_n = result.false_alarm
    out.print(f"false alarm {fa:.4f} (95% interval \\[{fa_low:.4f}, {fa_high:.4f}], n={fa_n})")
    out.print(escape(f"detection model written to {output}; use it with [detection] model = \"{output.name}\""))
    if plot is not None:
        plot.parent.mkdir(parents=True, exist_ok=True)
        out.print(escape(f"curves: {result.plot(plot)}"))
    if as_json:
        print_json({"output": str(output), "plot": None if plot is None else str(plot), "run_key": result.run_key,
                    "samples": result.samples, "faults": result.faults, "threshold": result.threshold,
                    "false_alarm": {"mean": fa, "low": fa_low, "high": fa_high, "n": fa_n},
                    "curves": {str(level): [{"distance": d, "mean": m, "low": lo, "high": hi, "n": n}
                                            for d, m, lo, hi, n in steps]
                               for level, steps in sorted(result.curves.items())}})


# ---------------------------------------------------------------------------- calibrate timing


@calibrate_app.command("timing")
@user_errors
def timing(
    scenario: ScenarioArgument = None,
    planner_name: Annotated[str, typer.Option("--planner", help="The planner whose moves the fit weighs (its "
                                                                "model-backend episodes).")] = "greedy",
    episodes: Annotated[int, typer.Option(help="Model-backend episodes whose moves are fitted.")] = 50,
    seed: Annotated[int, typer.Option(help="Seed of those episodes.")] = 0,
    time_s: Annotated[float, typer.Option("--time", help="Solver budget of an offline policy.")] = 20.0,
    as_json: JsonOption = False,
) -> None:
    """Fit the scenario's [timing] to the simulated arm: its joint-space move seconds over the moves a search
    makes, as overhead + distance / speed; prints the [timing] table to put in the scenario."""
    from armsearch.robot.armtiming import calibrate_timing
    from armsearch.robot.world import PybulletWorld, WorldConfig

    if episodes < 1:
        raise ArmsearchError(f"--episodes {episodes}: give at least one episode (e.g. 50)")
    search = load_search(scenario)
    planner = _planner_factory(planner_name, None, time_s, "auto")(search)
    with PybulletWorld(search, WorldConfig(pixels=16), seed=seed) as world:
        result = calibrate_timing(world, planner, episodes, seed)
    out.print(escape(f"{search.name}: {result.moves} moves of {episodes} {planner_name} episodes: the arm takes "
                     f"{result.arm_mean_s:.3f} s a move, the scenario's timing {result.model_mean_s:.3f} s plus its "
                     f"settle; fit {result.overhead_s:+.3f} s + distance / {result.speed_m_s:.3f} m/s "
                     f"(residual sd {result.residual_sd_s:.3f} s)"))
    out.print(escape(result.toml()), soft_wrap=True)
    if as_json:
        print_json({"scenario": search.name, "planner": planner_name, "episodes": episodes} | result.as_json())


# ---------------------------------------------------------------------------- run --backend pybullet


def _planner_factory(planner_name: str, policy_file: Path | None, time_s: float, formulation: str) -> Any:
    """A factory SearchModel -> Planner: the planner is built on the model restricted to the reachable
    viewpoints."""
    from armsearch.cli.search_commands import build_planner, check_planner_name

    check_planner_name(planner_name)

    def build(search: SearchModel) -> Planner:
        return build_planner(search, planner_name, policy_file, time_s, formulation)

    return build


def run_pybullet(search: SearchModel, *, planner_name: str, policy_file: Path | None, seed: int, time_s: float,
                 formulation: str, max_snapshots: int | None, png: Path | None, gif: Path | None,
                 log_path: Path | None, images: Path | None, pixels: int, as_json: bool) -> dict[str, Any]:
    """The ``run --backend pybullet`` command: the executive in the simulated world, printed step by step;
    returns the summary (``--json`` prints it too)."""
    from armsearch.robot.executive import build_world_and_detector, run_robot_search, save_robot_gif
    from armsearch.robot.runlog import RunLog

    check_pixels(pixels)
    if images is not None and log_path is None:
        raise ArmsearchError("--images is where the run log keeps the camera images; give --log run.db too")
    factory = _planner_factory(planner_name, policy_file, time_s, formulation)
    log = RunLog(log_path, images) if log_path is not None else None
    runs_before = len(log.runs()) if log is not None else 0
    taken: list[str] = []
    world, detector = build_world_and_detector(search, pixels=pixels, seed=seed)

    def show_step(step: Step, record: SnapshotRecord) -> None:
        taken.append(f"{step.name} -> {step.observation}")
        out.print(f"{step.index:4d}  r{step.block[0]}c{step.block[1]:<3d} {step.zoom:4d}  {step.observation}  "
                  f"{step.max_belief:6.3f}  {step.entropy_bits:6.2f}  {step.travel_m:6.3f}  "
                  f"{record.detection.confidence:5.2f}", soft_wrap=True)

    def show_fault(attempt: int, viewpoint: int, kind: str, outcome: str, message: str) -> None:
        out.print(f"   !  attempt {attempt}: {kind} fault, {outcome}: {escape(message)}", soft_wrap=True)

    try:
        out.print(f"[bold]search[/] {escape(search.name)} in pybullet ({pixels}x{pixels} px), planner "
                  f"{planner_name}, seed {seed}")
        out.print("step  block  zoom  obs  max b  entropy  travel m  conf", soft_wrap=True)
        try:
            result = run_robot_search(search, factory, world, detector, seed=seed, log=log,
                                      max_snapshots=max_snapshots, on_step=show_step, on_fault=show_fault,
                                      planner_name=planner_name, scene_views=gif is not None)
        except KeyboardInterrupt:
            err.print(f"[yellow]interrupted[/] after {len(taken)} snapshots"
                      + (f"; last {escape(taken[-1])}" if taken else ""))
            if log is not None and len(log.runs()) > runs_before:
                err.print(escape(log.format_summary(log.runs()[-1]["run_id"])))
            raise typer.Exit(130) from None
    finally:
        world.close()
        if log is not None:
            log.close()
    episode = result.episode
    summary = result.summary()
    verdict = "[green]correct[/]" if episode.correct else "[red]wrong[/]"
    out.print(f"declared {escape(str(summary['declared']))} ({verdict}; truth {escape(str(summary['truth']))}) after "
              f"{episode.snapshots} snapshots ({len(episode.faults)} skipped attempts), {episode.travel_m:.3f} m "
              f"of camera travel, {episode.localize_seconds:.2f} s of robot time, stopped by the {episode.stopped_by}")
    if result.reach is None:
        out.print("reach: none (no block was localized)")
    else:
        x, y, z = result.reach_target_m or (0.0, 0.0, 0.0)
        out.print(f"reach at ({x:.3f}, {y:.3f}, {z:.3f}) m: "
                  + ("[green]contact[/]" if result.reached else "[red]no contact[/]")
                  + f" — {escape(result.reach.detail)}")
    if not search.is_static:
        outcome = ("[red]the object left the workspace first[/]" if episode.gone
                   else "[green]success[/]" if episode.success else "[red]failure[/]")
        out.print(f"outcome: {outcome}; robot clock {result.robot_seconds:.2f} s (object now "
                  f"{escape(str(summary['final_truth']))})")
    if log_path is not None:
        out.print(escape(f"log: {log_path} (run {result.run_id})"))
    if png is not None:
        from armsearch.evaluation.figures import save_search_png

        png.parent.mkdir(parents=True, exist_ok=True)
        out.print(escape(f"belief maps: {save_search_png(result.search, episode, png)}"))
    if gif is not None:
        if result.records:
            out.print(escape(f"animation: {save_robot_gif(result, gif)}"))
        else:
            err.print("[yellow]warning:[/] no snapshot was taken, so no GIF was written")
    if as_json:
        print_json(summary)
    return summary
