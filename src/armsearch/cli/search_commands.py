"""Commands on search scenarios: ``describe``, ``plan``, ``export``, ``run`` (on the model, or ``--backend
pybullet``: the executive in the simulated world, its ``--json`` summary with ``robot_seconds``, ``gone``,
``success`` and ``contact_s``) and ``demo``. They parse, call :mod:`armsearch.api` and print."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from armsearch import api
from armsearch.cli.common import (
    DEFAULT_PIXELS,
    FormulationOption,
    JsonOption,
    ScenarioArgument,
    app,
    build_planner,
    check_pixels,
    check_planner_name,
    err,
    fmt_value,
    out,
    planner_factory,
    print_json,
    solve_policy,
    user_errors,
)
from armsearch.pomdp.errors import ArmsearchError

if TYPE_CHECKING:
    from armsearch.evaluation.episode import Step
    from armsearch.robot.executive import SnapshotRecord
    from armsearch.search.structured import SearchModel

BACKENDS = ("model", "pybullet")


@app.command()
@user_errors
def scenarios(as_json: JsonOption = False) -> None:
    """The built-in scenarios, one line each (give the name to any command that takes a scenario)."""
    from armsearch.search.scenario import BUILTIN_SCENARIOS, builtin_scenario

    rows = []
    for name in BUILTIN_SCENARIOS:
        scenario = builtin_scenario(name)
        moving = "static" if scenario.motion.kind == "static" else f"drift along {scenario.motion.axis}"
        size = f"{scenario.lattice.rows}x{scenario.lattice.cols}"
        description = scenario.description or "the seed paper's 2:1 box on a table (section 3-4)"
        rows.append({"name": name, "lattice": size, "motion": moving, "description": description})
        out.print(f"[bold]{name:<16}[/] {size:>5}  {moving:<15} {escape(description)}", soft_wrap=True)
    if as_json:
        print_json({"scenarios": rows})


@app.command()
@user_errors
def describe(scenario: ScenarioArgument = None, as_json: JsonOption = False) -> None:
    """Sizes per formulation, distance classes, Num(i, d) and the detection table of a scenario."""
    from armsearch.search.describe import describe as describe_search

    search = api.load(scenario)
    info = describe_search(search)
    out.print(f"[bold]{escape(search.summary())}[/]")
    sizes = Table(title="sizes per formulation", title_justify="left")
    for column in ("formulation", "states", "actions", "observations"):
        sizes.add_column(column, justify="right")
    for name, size in info["formulations"].items():
        sizes.add_row(name, f"{size['states']:,}", f"{size['actions']:,}", str(size["observations"]))
    out.print(sizes)
    block = tuple(info["num_at_distance"]["block"])
    classes = Table(title=f"distance classes (block units) and Num(i, d) at block {block}", title_justify="left")
    for column in ("class", "all blocks", "Num", "checkerboard (paper)", "Num "):
        classes.add_column(column, justify="right")
    for k in range(1, 5):
        key = f"d{k}"
        full, paper = info["distance_classes"].get(key), info["distance_classes_checkerboard"].get(key)
        classes.add_row(key, "—" if full is None else f"{full:.4g}",
                        str(info["num_at_distance"]["all_blocks"].get(key, "—")),
                        "—" if paper is None else f"{paper:.4g}",
                        str(info["num_at_distance"]["checkerboard"].get(key, "—")))
    classes.add_row("d5", "far", "", "far", "")
    out.print(classes)
    detection = Table(title=f"detection P(O1 | zoom, distance to the nearest object block in view); "
                            f"false alarm {info['false_alarm']:g}", title_justify="left")
    detection.add_column("zoom", justify="right")
    detection.add_column("view", justify="right")
    detection.add_column("height m", justify="right")
    detection.add_column("viewpoints", justify="right")
    first = next(iter(info["detection"].values()))
    for distance in first["p_seen_by_distance"]:
        detection.add_column(f"d={distance}", justify="right")
    for level, row in info["detection"].items():
        detection.add_row(str(level), f"{row['view_blocks']}x{row['view_blocks']}", f"{row['height_m']:g}",
                          str(row["viewpoints"]), *(f"{p:.3g}" for p in row["p_seen_by_distance"].values()))
    out.print(detection)
    timing = info["timing"]
    out.print(f"motion: {escape(info['motion'])}; timing{'' if timing['given'] else ' (defaults)'}: camera "
              f"{timing['camera_speed_m_s']:g} m/s, settle {timing['settle_s']:g} s, capture {timing['capture_s']:g} "
              f"s, detect {timing['detect_s']:g} s, decision {timing['decision_s']}; between pictures "
              f"{timing['interval_s_min']:.2f}-{timing['interval_s_max']:.2f} s", soft_wrap=True)
    for note in info["notes"]:
        out.print(f"[dim]note: {escape(note)}[/]")
    if as_json:
        print_json(info)


@app.command()
@user_errors
def plan(
    scenario: ScenarioArgument = None,
    solver: Annotated[str, typer.Option(help="sarsop, momdp-sarsop (the camera-in-state form as a mixed-observability "
                                            "model: declare reward), pbvi, perseus, qmdp, fib or blind.")] = "sarsop",
    time_s: Annotated[float, typer.Option("--time", help="Time budget in seconds.")] = 30.0,
    precision: Annotated[float, typer.Option(help="Stop when upper - lower <= this.")] = 1e-3,
    formulation: FormulationOption = "auto",
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write the policy (.npz).")] = None,
    as_json: JsonOption = False,
) -> None:
    """Solve a scenario offline; write its policy for `armsearch run --policy`."""
    search = api.load(scenario)
    policy = solve_policy(search, solver, time_s, precision, formulation)
    if output is not None:
        policy.save(output)
    model = policy.tabular.pomdp
    out.print(escape(model.summary()))
    out.print(f"{solver}: V(b0) in \\[{fmt_value(policy.lower)}, {fmt_value(policy.upper)}] after "
              f"{policy.seconds:.2f} s, {len(policy.policy)} alpha vectors"
              + (f"; policy written to {output}" if output else ""))
    if as_json:
        print_json({"formulation": policy.tabular.formulation, "states": model.n_states,
                    "actions": model.n_actions, "lower": policy.lower, "upper": policy.upper,
                    "seconds": policy.seconds})


@app.command()
@user_errors
def export(
    scenario: ScenarioArgument = None,
    file_format: Annotated[str, typer.Option("--format", help="pomdp (Cassandra) or pomdpx (APPL SARSOP).")]
    = "pomdp",
    output: Annotated[Path, typer.Option("-o", "--output", help="The file to write.")] = Path("scenario.pomdp"),
    as_json: JsonOption = False,
) -> None:
    """Write the scenario's standard-POMDP form (declare reward) for external solvers."""
    from armsearch.search.export import export_scenario

    if file_format not in ("pomdp", "pomdpx"):
        raise ArmsearchError(f"--format {file_format!r} is not one of: pomdp, pomdpx")
    search = api.load(scenario)
    model = export_scenario(search, output, file_format)  # type: ignore[arg-type]
    out.print(escape(f"wrote {output} ({file_format}): {model.summary()}"))
    if as_json:
        print_json({"format": file_format, "path": str(output), "states": model.n_states,
                    "actions": model.n_actions, "observations": model.n_observations})


STEP_HEADER = "step  block  zoom  obs  max b  entropy  travel m  robot s"


def _print_step(step: Step) -> None:
    out.print(f"{step.index:4d}  r{step.block[0]}c{step.block[1]:<3d} {step.zoom:4d}  {step.observation}  "
              f"{step.max_belief:6.3f}  {step.entropy_bits:6.2f}  {step.travel_m:6.3f}  {step.picture_s:7.2f}",
              soft_wrap=True)


def _run_search(search: SearchModel, planner_name: str, policy_file: Path | None, seed: int, time_s: float,
                formulation: str, max_snapshots: int | None) -> api.SearchRun:
    planner = build_planner(search, planner_name, policy_file, time_s, formulation)
    out.print(f"[bold]search[/] {escape(search.name)}, planner {planner_name}, seed {seed}")
    out.print(STEP_HEADER, soft_wrap=True)
    return api.simulate(search, planner, seed, max_snapshots=max_snapshots, on_step=_print_step)


def _report(search: SearchModel, run: api.SearchRun) -> dict[str, Any]:
    episode, summary = run.episode, run.to_json()
    verdict = "[green]correct[/]" if episode.correct else "[red]wrong[/]"
    out.print(f"declared {escape(str(summary['declared']))} ({verdict}; truth {escape(str(summary['truth']))}) after "
              f"{episode.snapshots} "
              f"snapshots, {episode.travel_m:.3f} m of camera travel, {episode.localize_seconds:.2f} s of robot time, "
              f"stopped by the {episode.stopped_by}", soft_wrap=True)
    if not search.is_static:
        if episode.gone:
            outcome = "[red]the object left the workspace first[/]"
        elif episode.intercepted:
            outcome = f"[green]pushed[/] at {episode.robot_seconds:.2f} s"
        elif episode.reach is not None:
            outcome = f"[red]the push missed[/] at {episode.robot_seconds:.2f} s"
        else:
            outcome = "no push"
        out.print(f"outcome: {outcome} (object now {escape(str(summary['final_truth']))})", soft_wrap=True)
    return summary


@app.command()
@user_errors
def run(
    scenario: ScenarioArgument = None,
    planner: Annotated[str | None, typer.Option(
        help="policy (the offline point-based policy), lookahead, rollout, infogain, pomcp, pouct (needs pomdp_py), "
             "greedy, index, raster, coarse-to-fine or flow-sweep (`armsearch planners` lists them). Default: "
             "policy when --policy is given, else rollout.", show_default=False)] = None,
    backend: Annotated[str, typer.Option(help="model: observations sampled from the scenario's detection "
                                              "model; pybullet: a simulated Panda with a hand camera and "
                                              "the colour/shape detector, then the reach.")] = "model",
    seed: int = 0,
    policy: Annotated[Path | None, typer.Option(help="A policy from `armsearch plan` (else solve first).")] = None,
    time_s: Annotated[float, typer.Option("--time", help="Solver budget when no --policy is given.")] = 20.0,
    formulation: FormulationOption = "auto",
    max_snapshots: Annotated[int | None, typer.Option(help="Override the scenario's stop.max_snapshots.")] = None,
    png: Annotated[Path | None, typer.Option(help="Write the belief maps, step by step, as a PNG.")] = None,
    gif: Annotated[Path | None, typer.Option(help="Write the belief maps as an animated GIF (pybullet: the "
                                                  "camera image beside them).")] = None,
    log: Annotated[Path | None, typer.Option(help="pybullet: log the run, every step and fault to this SQLite "
                                                  "file.")] = None,
    images: Annotated[Path | None, typer.Option(help="pybullet: folder of the logged camera images (default: "
                                                     "next to the --log file).")] = None,
    pixels: Annotated[int | None, typer.Option(help="pybullet: camera image side in pixels [default: 96].")]
    = None,
    as_json: JsonOption = False,
) -> None:
    """Run one search with the true placement from the prior (pybullet: rendered pictures, then the reach)."""
    if backend not in BACKENDS:
        raise ArmsearchError(f"--backend {backend!r} is not available; backends: {', '.join(BACKENDS)}")
    search = api.load(scenario)
    if planner is None:
        planner = "policy" if policy is not None else api.default_planner(search)
    if backend == "pybullet":
        run_pybullet(search, planner_name=planner, policy_file=policy, seed=seed, time_s=time_s,
                     formulation=formulation, max_snapshots=max_snapshots, png=png, gif=gif, log_path=log,
                     images=images, pixels=DEFAULT_PIXELS if pixels is None else pixels, as_json=as_json)
        return
    robot_only = [name for name, value in (("--log", log), ("--images", images), ("--pixels", pixels))
                  if value is not None]
    if robot_only:
        raise ArmsearchError(f"{', '.join(robot_only)} apply to --backend pybullet only (the model backend takes "
                             "no pictures)")
    result = _run_search(search, planner, policy, seed, time_s, formulation, max_snapshots)
    summary = _report(search, result)
    _figures(result, png, gif)
    if as_json:
        print_json(summary)


def _figures(run: api.SearchRun, png: Path | None, gif: Path | None) -> None:
    if png is not None:
        out.print(escape(f"belief maps: {run.plot(png)}"))
    if gif is not None:
        out.print(escape(f"animation: {run.animate(gif)}"))


@app.command()
@user_errors
def demo(
    scenario_name: Annotated[str, typer.Option("--scenario", help="A built-in scenario (`armsearch scenarios`) "
                                                                  "or a scenario file.")] = "seed-box",
    seed: int = 3,
    planner: Annotated[str | None, typer.Option(help="The planner (`armsearch planners`); default rollout. "
                                                     "`policy` solves the scenario offline first.",
                                                show_default=False)] = None,
    time_s: Annotated[float, typer.Option("--time", help="Solver time budget in seconds (for a planner that needs "
                                                         "an offline policy).")] = 15.0,
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the PNG and GIFs.")] = Path("out/demo"),
    arm: Annotated[bool, typer.Option(help="Also run the search with the simulated arm (pybullet) and reach.")]
    = True,
    as_json: JsonOption = False,
) -> None:
    """A scenario end to end (default: the built-in seed-box): describe, search on the model, draw the
    beliefs; then the same planner drives the simulated arm, which reaches for the object. The default planner
    is the rollout; ``--planner policy`` solves the scenario offline and searches with its policy."""
    search = api.load(scenario_name)
    out.print(f"[bold]armsearch demo[/] — {escape(search.summary())}")
    for note in search.notes:
        out.print(f"[dim]note: {escape(note)}[/]")
    out_dir.mkdir(parents=True, exist_ok=True)
    policy_file: Path | None = None
    planner_name = api.default_planner(search) if planner is None else planner
    check_planner_name(planner_name)
    if api.needs_policy(planner_name):
        policy_file = out_dir / "policy.npz"
        solve_policy(search, "sarsop", time_s, 1e-3, "auto").save(policy_file)
    else:
        motion = "" if search.is_static else ", on the drift model"
        out.print(f"[dim]searching with the {planner_name} planner (online{motion})[/]")
    searched = _run_search(search, planner_name, policy_file, seed, time_s, "auto", None)
    summary = _report(search, searched)
    _figures(searched, out_dir / "search.png", out_dir / "search.gif")
    (out_dir / "episode.json").write_text(json.dumps(summary, indent=2))
    result = summary | {"png": str(out_dir / "search.png"), "gif": str(out_dir / "search.gif")}
    if arm:
        out.print("")
        arm_summary = run_pybullet(search, planner_name=planner_name, policy_file=policy_file, seed=seed,
                                   time_s=time_s, formulation="auto", max_snapshots=None, png=None,
                                   gif=out_dir / "arm.gif", log_path=None, images=None, pixels=DEFAULT_PIXELS,
                                   as_json=False)
        (out_dir / "arm.json").write_text(json.dumps(arm_summary, indent=2))
        result["arm"] = arm_summary | {"gif": str(out_dir / "arm.gif")}
    if as_json:
        print_json(result)


# ---------------------------------------------------------------------------- run --backend pybullet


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
    factory = planner_factory(planner_name, policy_file, time_s, formulation)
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
