"""The eye-in-hand arm in pybullet: is the calibrated model honest, and where does the time go?

1. Calibration: ``--samples`` snapshots of random placements and viewpoints in the pybullet world
   (the same code as ``armsearch calibrate collect``), fitted into a detection model with Beta
   intervals and the learned cue network (``armsearch calibrate fit``); written to ``--out``.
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

    python benchmarks/arm.py [--samples 2000] [--present 50] [--empty 10] [--planners greedy,policy]
                             [--pixels 96] [--out out/bench/arm]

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

from armsearch.evaluation.episode import ModelSensor, run_episode
from armsearch.planners import make_planner, needs_offline_policy
from armsearch.robot.calibration import MeasurementStore, collect_measurements, fit_detection
from armsearch.robot.executive import build_world_and_detector, run_robot_search
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.planning import solve_scenario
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


def calibrate(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    search = arm_scenario(args.absent)
    world, detector = build_world_and_detector(search, pixels=args.pixels, seed=args.seed)
    started = time.perf_counter()
    with world, MeasurementStore(out / "measurements.db") as store:
        result = collect_measurements(search, world, detector, args.samples, store, seed=args.seed,
                                      backend=f"pybullet-{args.pixels}px")
        seconds = time.perf_counter() - started
        fit = fit_detection(store, run_key=result.run_key)
    fit.write(out / "detection.toml")
    fit.plot(out / "detection.png")
    console.print(f"calibration: {result.stored} new + {result.skipped_existing} stored samples, {result.faults} "
                  f"faults, {seconds:.0f} s; false alarm {fit.false_alarm[0]:.4f} "
                  f"[{fit.false_alarm[1]:.4f}, {fit.false_alarm[2]:.4f}] (n={fit.false_alarm[3]})")
    table = Table("zoom", "distance", "n", "P(O1)", "95% interval", title="fitted detection model",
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--present", type=int, default=50)
    parser.add_argument("--empty", type=int, default=10)
    parser.add_argument("--absent", type=float, default=0.15, help="The scenario's absent probability.")
    parser.add_argument("--planners", default="greedy,policy")
    parser.add_argument("--pixels", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model-repeats", type=int, default=20)
    parser.add_argument("--solver-time", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=Path("out/bench/arm"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    detection = calibrate(args, args.out)
    search = arm_scenario(args.absent, detection)
    console.print(f"[dim]{search.summary()}[/]")
    for name in args.planners.split(","):
        validate(args, search, name, args.out)


if __name__ == "__main__":
    main()
