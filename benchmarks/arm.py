"""The eye-in-hand arm in pybullet: is the calibrated model honest, and where does the time go?

1. Calibration: ``--samples`` snapshots of random placements and viewpoints in the pybullet world
   (the same code as ``armsearch calibrate collect``; at least the samples every (zoom, distance) cell
   needs), fitted into a detection model with Beta intervals and the learned cue network
   (``armsearch calibrate fit``); written to ``--out``.
2. Validation: the arm scenario (the built-in box, an absent chance of ``--absent``) with that
   detection model. The planner searches ``--present`` seeded episodes with the box placed and
   ``--empty`` with the table empty, in the pybullet world (render, detect, update, reach), and the
   same truths ``--model-repeats`` times over on the model backend (observations drawn from the
   calibrated model). What the model predicts for a run of this many episodes is the interval
   model mean +- 1.96 sd / sqrt(n) (a prediction interval for an n-episode mean; the model's own
   mean is known to within its much smaller standard error); the verdict says whether the arm's
   mean lies in it, and whether the arm's success is >= 0.95.
3. Costs per snapshot: IK, rendering and detection (ms), planning (ms per decision), and the share
   of the episode's wall time spent planning.
4. Moving targets (``--moving coupler,production-line``): each scenario is calibrated in its own world
   (the railway gap, the conveyor): detection as in 1, and the robot time (``armsearch calibrate
   timing``: the ``[timing]`` fitted to the arm's joint-space move seconds over the moves of
   ``--timing-episodes`` model-backend episodes of the planner, ``--timing-passes`` times, each pass
   planning with the last fit; the arm keeps the scenario's own settle, capture and detection
   seconds). Then ``--moving-episodes`` seeded episodes with ``--planner`` in pybullet (truths from
   the prior), and the same truths
   ``--model-repeats`` times over on the model backend: success (the declaration right and the push
   in contact in simulation before the object left; or nothing there and absent or gone declared),
   contact, "gone", the mean robot seconds with its 95% interval, and whether it lies in the model's
   prediction for a run of this many episodes (mean +- 1.96 sd / sqrt(n)).

    python benchmarks/arm.py [--samples 2000] [--present 50] [--empty 10] [--planners greedy,policy]
                             [--moving coupler,production-line] [--planner greedy] [--moving-episodes 50]
                             [--skip-seed-box] [--pixels 96] [--out out/bench/arm]

Nothing here asserts; the verdict lines say what was found.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners import make_planner, needs_offline_policy
from armsearch.robot.armtiming import calibrate_timing
from armsearch.robot.calibration import MeasurementStore, collect_measurements, fit_detection, samples_needed
from armsearch.robot.executive import build_world_and_detector, run_robot_search
from armsearch.robot.world import WorldConfig
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.offline import solve_scenario
from armsearch.search.scenario import builtin_scenario
from armsearch.solvers.base import Budget

console = Console(width=160)


def arm_scenario(absent: float, detection: dict[str, Any] | None = None) -> SearchModel:
    """The built-in box with a chance ``absent`` of an empty table (and a calibrated detection table)."""
    data = default_scenario().model_dump(exclude_none=True)
    data["name"] = "seed-box-arm"
    data["object"] = {**data["object"], "absent_probability": absent}
    if detection is not None:
        data["detection"] = detection
    return SearchModel.from_scenario(scenario_from_dict(data, source="<arm benchmark scenario>"))


class Timed:
    """Wraps a callable and accumulates its wall time (ms) under ``key``."""

    def __init__(self, function: Any, totals: dict[str, list[float]], key: str) -> None:
        self.function, self.totals, self.key = function, totals, key

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return self.function(*args, **kwargs)
        finally:
            self.totals[self.key].append(1e3 * (time.perf_counter() - started))


def calibrate(args: argparse.Namespace, out: Path, search: SearchModel | None = None) -> dict[str, Any]:
    """Collect and fit the detection model of ``search`` (default: the arm scenario) in its pybullet world;
    the scenario's ``[detection]`` table of the fit."""
    search = arm_scenario(args.absent) if search is None else search
    world, detector = build_world_and_detector(search, pixels=args.pixels, seed=args.seed)
    samples = max(args.samples, samples_needed(search))
    started = time.perf_counter()
    with world, MeasurementStore(out / "measurements.db") as store:
        result = collect_measurements(search, world, detector, samples, store, seed=args.seed,
                                      backend=f"pybullet-{args.pixels}px")
        seconds = time.perf_counter() - started
        fit = fit_detection(store, run_key=result.run_key)
    fit.write(out / "detection.toml")
    fit.plot(out / "detection.png")
    console.print(f"{search.name} calibration: {result.stored} new + {result.skipped_existing} stored samples, "
                  f"{result.faults} faults, {seconds:.0f} s; false alarm {fit.false_alarm[0]:.4f} "
                  f"[{fit.false_alarm[1]:.4f}, {fit.false_alarm[2]:.4f}] (n={fit.false_alarm[3]})")
    table = Table("zoom", "distance", "n", "P(O1)", "95% interval", title=f"{search.name}: fitted detection model",
                  title_justify="left")
    for zoom, rows in sorted(fit.curves.items()):
        for distance, mean, low, high, n in rows:
            table.add_row(str(zoom), f"{distance:.3f}", str(n), f"{mean:.3f}", f"[{low:.3f}, {high:.3f}]")
    console.print(table)
    model = fit.detection_model()
    detection: dict[str, Any] = {"false_alarm": model.false_alarm,
                                 "curve": {str(k): [list(s) for s in c] for k, c in model.curves.items()}}
    if fit.network:
        detection["network"] = fit.network
    return detection


def truths(search: SearchModel, present: int, empty: int, seed: int) -> list[int]:
    """``present`` placements drawn from the prior given presence (seeded per episode), then ``empty``
    absent episodes."""
    placed = search.prior[: search.placements.n_placements]
    placed = placed / placed.sum()
    drawn = [int(np.random.default_rng([seed, i]).choice(placed.size, p=placed)) for i in range(present)]
    return drawn + [search.absent_index] * empty


def planner_for(name: str, search: SearchModel, solver_time: float) -> Any:
    policy = None
    if needs_offline_policy(name):
        policy, _ = solve_scenario(search, "sarsop", Budget(time_s=solver_time))
    return make_planner(name, search, policy)


def validate(args: argparse.Namespace, search: SearchModel, name: str, out: Path) -> None:
    planner = planner_for(name, search, args.solver_time)
    world, detector = build_world_and_detector(search, pixels=args.pixels, seed=args.seed)
    costs: dict[str, list[float]] = defaultdict(list)
    world.arm.move_camera = Timed(world.arm.move_camera, costs, "IK move")
    world.camera.capture = Timed(world.camera.capture, costs, "render")
    detector.detect = Timed(detector.detect, costs, "detect")
    planner.plan = Timed(planner.plan, costs, "plan")  # the model runs below use it unwrapped
    truth_list = truths(search, args.present, args.empty, args.seed)
    arm_snapshots, arm_success, reached, episode_ms = [], [], [], []
    with world:
        for i, truth in enumerate(truth_list):
            started = time.perf_counter()
            result = run_robot_search(search, planner, world, detector, seed=args.seed * 1000 + i, truth=truth,
                                      planner_name=name)
            episode_ms.append(1e3 * (time.perf_counter() - started))
            arm_snapshots.append(result.episode.snapshots)
            arm_success.append(result.episode.correct)
            if not result.episode.correct:
                summary = result.summary()
                console.print(f"[yellow]episode {i}: declared {summary['declared']}, truth {summary['truth']}, "
                              f"{summary['snapshots']} snapshots, stopped by the {summary['stopped_by']}: "
                              + " ".join(f"{s.name}:{s.observation}" for s in result.episode.steps) + "[/]")
            if truth != search.absent_index:
                reached.append(result.reached)
    del planner.plan
    model_snapshots = []
    for repeat in range(args.model_repeats):
        rng = np.random.default_rng([args.seed, 7, repeat])
        for truth in truth_list:
            episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
            model_snapshots.append(episode.snapshots)
    n = len(truth_list)
    arm = np.array(arm_snapshots, dtype=float)
    model = np.array(model_snapshots, dtype=float)
    predicted = model.mean()
    half = 1.96 * model.std(ddof=1) / np.sqrt(n)
    success = float(np.mean(arm_success))
    present_success = float(np.mean(arm_success[: args.present])) if args.present else float("nan")
    empty_success = float(np.mean(arm_success[args.present:])) if args.empty else float("nan")
    inside = abs(arm.mean() - predicted) <= half
    model_half = 1.96 * model.std(ddof=1) / np.sqrt(model.size)
    console.print(f"[bold]{name}[/]: {n} pybullet episodes ({args.present} present, {args.empty} empty): "
                  f"snapshots {arm.mean():.2f} ± {1.96 * arm.std(ddof=1) / np.sqrt(n):.2f}; model backend, "
                  f"{model.size} episodes on the same truths: {predicted:.2f} (± {model_half:.2f}), "
                  f"predicted {n}-episode mean in [{predicted - half:.2f}, {predicted + half:.2f}]")
    reach_rate = float(np.mean(reached)) if reached else 0.0
    console.print(f"verdict {name}: success {success:.3f} (present {present_success:.3f}, empty {empty_success:.3f}; "
                  f"{'>= 0.95 yes' if success >= 0.95 else 'below 0.95'}); reached {reach_rate:.3f} of the present; "
                  f"arm mean snapshots {'inside' if inside else 'OUTSIDE'} the model's prediction")
    table = Table("stage", "calls", "ms median", "ms p95", "ms per snapshot", title=f"{name}: costs",
                  title_justify="left")
    snapshots = max(1, int(arm.sum()))
    for stage in ("IK move", "render", "detect", "plan"):
        values = np.array(costs[stage])
        table.add_row(stage, str(values.size), f"{np.median(values):.1f}", f"{np.percentile(values, 95):.1f}",
                      f"{values.sum() / snapshots:.1f}")
    console.print(table)
    total = float(np.sum(episode_ms))
    console.print(f"{name}: planning is {100 * np.sum(costs['plan']) / total:.1f}% of the episodes' wall time "
                  f"({total / n:.0f} ms per episode, reach and logging included)")


def moving_scenario(name: str, detection: dict[str, Any] | None = None, timing: dict[str, Any] | None = None
                    ) -> SearchModel:
    """A built-in scenario with a calibrated ``[detection]`` and ``[timing]`` (when given)."""
    data = builtin_scenario(name).model_dump(exclude_none=True)
    if detection is not None:
        data["detection"] = detection
    if timing is not None:
        data["timing"] = timing
    return SearchModel.from_scenario(scenario_from_dict(data, source=f"<{name}, calibrated in pybullet>"))


def arm_config(args: argparse.Namespace, name: str, pixels: int | None = None) -> WorldConfig:
    """The world of a moving scenario: its own settle, capture and detection seconds are the scenario's
    ``[timing]`` as written, whatever timing the planning model is given."""
    timing = moving_scenario(name).timing
    return WorldConfig(pixels=args.pixels if pixels is None else pixels, settle_s=timing.settle_s,
                       capture_s=timing.capture_s, detect_s=timing.detect_s)


def fitted_timing(args: argparse.Namespace, name: str, detection: dict[str, Any]) -> dict[str, Any]:
    """The ``[timing]`` fitted to the arm's move seconds over the moves of model-backend episodes of the
    planner (the moves a search makes), ``--timing-passes`` times (each pass plans with the last fit)."""
    timing: dict[str, Any] | None = None
    for _ in range(args.timing_passes):
        search = moving_scenario(name, detection, timing)
        planner = planner_for(args.planner, search, args.solver_time)
        world, _ = build_world_and_detector(search, seed=args.seed, config=arm_config(args, name, pixels=16))
        with world:
            fit = calibrate_timing(world, planner, args.timing_episodes, seed=args.seed + 11, search=search)
        console.print(f"{name} timing: {fit.moves} moves of {args.timing_episodes} model episodes: the arm takes "
                      f"{fit.arm_mean_s:.3f} s a move, the planning model's timing {fit.model_mean_s:.3f} s + settle; "
                      f"fit: {fit.overhead_s:+.3f} s + distance / {fit.speed_m_s:.3f} m/s (residual sd "
                      f"{fit.residual_sd_s:.3f} s)")
        t = fit.timing
        timing = {"camera_speed_m_s": t.camera_speed_m_s, "settle_s": t.settle_s, "capture_s": t.capture_s,
                  "detect_s": t.detect_s, "decision_s": "measured" if t.decision_s is None else t.decision_s}
    assert timing is not None
    return timing


def mean_band(values: list[float], n: int) -> tuple[float, float]:
    """The mean and the half-width of the 95% prediction interval for an ``n``-episode mean."""
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(1.96 * a.std(ddof=1) / np.sqrt(n))


def run_moving(args: argparse.Namespace, search: SearchModel, config: WorldConfig) -> dict[str, Any]:
    """``--moving-episodes`` pybullet episodes with ``--planner`` and the model backend on the same truths."""
    planner = planner_for(args.planner, search, args.solver_time)
    world, detector = build_world_and_detector(search, seed=args.seed, config=config)
    truth_list = [sample_truth(search, np.random.default_rng([args.seed, 5, i])) for i in range(args.moving_episodes)]
    arm: dict[str, list[float]] = defaultdict(list)
    with world:
        for i, truth in enumerate(truth_list):
            result = run_robot_search(search, planner, world, detector, seed=args.seed * 1000 + i, truth=truth,
                                      planner_name=args.planner)
            episode = result.episode
            for key, value in (("success", episode.success), ("seconds", result.robot_seconds),
                               ("gone", episode.gone), ("snapshots", episode.snapshots)):
                arm[key].append(float(value))
            if episode.reach is not None:
                arm["contact"].append(float(result.reached))
            if not episode.success:
                summary = result.summary()
                console.print(f"[yellow]{search.name} episode {i}: declared {summary['declared']}, truth "
                              f"{summary['truth']} -> {summary['final_truth']}, {episode.snapshots} snapshots, "
                              f"{result.robot_seconds:.1f} s, stopped by the {episode.stopped_by}; "
                              f"{'no push' if result.reach is None else result.reach.detail}[/]")
    model: dict[str, list[float]] = defaultdict(list)
    for repeat in range(args.model_repeats):
        rng = np.random.default_rng([args.seed, 7, repeat])
        for truth in truth_list:
            episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
            model["success"].append(float(episode.success))
            model["seconds"].append(episode.robot_seconds)
    n = len(truth_list)
    success = float(np.mean(arm["success"]))
    arm_mean, arm_half = mean_band(arm["seconds"], n)
    model_mean, half = mean_band(model["seconds"], n)
    inside = abs(arm_mean - model_mean) <= half
    contact = f"{int(sum(arm['contact']))}/{len(arm['contact'])}"
    verdict = ">= 0.9 yes" if success >= 0.9 else "below 0.9"
    console.print(f"verdict {search.name} ({args.planner}): success {success:.3f} over {n} pybullet episodes "
                  f"({verdict}; model backend {np.mean(model['success']):.3f}), contact {contact} pushes, gone "
                  f"{int(sum(arm['gone']))}; robot seconds {arm_mean:.2f} ± {arm_half:.2f}, model {model_mean:.2f}, "
                  f"predicted {n}-episode mean [{model_mean - half:.2f}, {model_mean + half:.2f}] "
                  f"{'inside' if inside else 'OUTSIDE'}; snapshots {np.mean(arm['snapshots']):.2f}")
    return {"scenario": search.name, "success": success, "contact": contact, "gone": int(sum(arm["gone"])),
            "seconds": (arm_mean, arm_half), "model_seconds": (model_mean, half), "inside": inside,
            "model_success": float(np.mean(model["success"])), "snapshots": float(np.mean(arm["snapshots"]))}


def moving(args: argparse.Namespace) -> None:
    """Part 4 of the module docstring, per scenario of ``--moving``; a summary table at the end."""
    rows = []
    for name in args.moving.split(","):
        out = args.out / name
        out.mkdir(parents=True, exist_ok=True)
        detection = calibrate(args, out, moving_scenario(name))
        timing = fitted_timing(args, name, detection)
        search = moving_scenario(name, detection, timing)
        console.print(f"[dim]{search.summary()}[/]")
        rows.append(run_moving(args, search, arm_config(args, name)))
    table = Table("scenario", "planner", "success", "contact", "gone", "robot s (arm)", "model s",
                  f"model's {args.moving_episodes}-episode prediction", "model success", "snapshots",
                  title="moving targets in pybullet", title_justify="left")
    for row in rows:
        (mean, half), (model, band) = row["seconds"], row["model_seconds"]
        table.add_row(row["scenario"], args.planner, f"{row['success']:.3f}", row["contact"], str(row["gone"]),
                      f"{mean:.2f} ± {half:.2f}", f"{model:.2f}",
                      f"[{model - band:.2f}, {model + band:.2f}] {'inside' if row['inside'] else 'OUTSIDE'}",
                      f"{row['model_success']:.3f}", f"{row['snapshots']:.2f}")
    console.print(table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--present", type=int, default=50)
    parser.add_argument("--empty", type=int, default=10)
    parser.add_argument("--absent", type=float, default=0.15, help="The scenario's absent probability.")
    parser.add_argument("--planners", default="greedy,policy", help="Planners of the seed-box run.")
    parser.add_argument("--moving", default="coupler,production-line", help="Moving-target scenarios ('' none).")
    parser.add_argument("--planner", default="greedy", help="The planner of the moving-target runs.")
    parser.add_argument("--moving-episodes", type=int, default=50)
    parser.add_argument("--timing-episodes", type=int, default=50)
    parser.add_argument("--timing-passes", type=int, default=2)
    parser.add_argument("--skip-seed-box", action="store_true", help="Only the moving-target runs.")
    parser.add_argument("--pixels", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model-repeats", type=int, default=20)
    parser.add_argument("--solver-time", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=Path("out/bench/arm"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.skip_seed_box:
        detection = calibrate(args, args.out)
        search = arm_scenario(args.absent, detection)
        console.print(f"[dim]{search.summary()}[/]")
        for name in args.planners.split(","):
            validate(args, search, name, args.out)
    if args.moving:
        moving(args)


if __name__ == "__main__":
    main()
