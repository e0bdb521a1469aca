"""Robot commands: ``calibrate collect``, ``calibrate fit`` and ``calibrate timing`` (the pybullet backend
of ``run`` is in :mod:`armsearch.cli.search_commands`).

The calibration of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects"
(section "Observations": f(O, d, k) "trained from measurements as a function of zoom and distance"):
``collect`` takes snapshots of known placements in the simulated world and stores the detector's
output (resumable, every row committed); ``fit`` turns them into a ``detection.model`` file with 95 %
intervals; ``timing`` fits the scenario's ``[timing]`` to the simulated arm's joint-space moves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from armsearch import api
from armsearch.cli.common import (
    DEFAULT_PIXELS,
    JsonOption,
    ScenarioArgument,
    check_pixels,
    command_group,
    err,
    out,
    planner_factory,
    print_json,
    user_errors,
)
from armsearch.pomdp.errors import ArmsearchError

calibrate_app = command_group("calibrate", "Measure the detector in the simulated world and fit the scenario's "
                                           "detection model.")

#: Backends that render pictures and run the detector on them.
ROBOT_BACKENDS = ("pybullet",)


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
    search = api.load(scenario)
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
    search = api.load(scenario)
    planner = planner_factory(planner_name, None, time_s, "auto")(search)
    with PybulletWorld(search, WorldConfig(pixels=16), seed=seed) as world:
        result = calibrate_timing(world, planner, episodes, seed)
    out.print(escape(f"{search.name}: {result.moves} moves of {episodes} {planner_name} episodes: the arm takes "
                     f"{result.arm_mean_s:.3f} s a move, the scenario's timing {result.model_mean_s:.3f} s plus its "
                     f"settle; fit {result.overhead_s:+.3f} s + distance / {result.speed_m_s:.3f} m/s "
                     f"(residual sd {result.residual_sd_s:.3f} s)"))
    out.print(escape(result.toml()), soft_wrap=True)
    if as_json:
        print_json({"scenario": search.name, "planner": planner_name, "episodes": episodes} | result.as_json())
