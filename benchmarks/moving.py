"""Moving targets: the seed's two applications, every planner, robot seconds and success, paired.

Silaghi and Zheng ("POMDPs for Robotic Arm Search and Reach to Known Objects") ask to optimize "the
number of movements, speed of localization, and certainty of result" for a box misplaced on a
production line and a coupler pin between rolling carriages. This script runs every planner on the
same episodes (common random numbers, model backend) of the built-in ``production-line`` and
``coupler`` scenarios and of a variant of each with every speed doubled (``-x2``), and prints one table:

* success: right declaration and the push met the object before it left (counted, and by probability);
* gone: the object left the workspace first;
* seconds to localize (the robot clock at the declaration) and robot seconds (to the end of the push);
* snapshots, decision time;
* the paired differences of robot seconds (luck removed) and of success (by probability) against
  ``greedy`` and against ``flow-sweep``.

The verdict names the best POMDP planner (``--pomdp-planners``): the fewest robot seconds among those
whose success is at least greedy's and flow-sweep's (paired point estimates), and says whether its
robot-seconds intervals against both exclude 0. Decision times are measured and charged to the
robot clock (the scenarios' ``decision_s = "measured"``), so a planner pays for its own thinking.

    python benchmarks/moving.py [--episodes 1000] [--seed 0] [--workers 2] [--json out/bench/moving.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from armsearch.evaluation.metrics import EpisodeRecord, controlled_difference, paired_difference, summarize
from armsearch.evaluation.montecarlo import evaluate_planners
from armsearch.evaluation.specs import planner_spec
from armsearch.search.scenario import Scenario, builtin_scenario
from armsearch.search.structured import SearchModel

SCENARIOS = ("production-line", "coupler")
PLANNERS = ("greedy", "flow-sweep", "coarse-to-fine", "raster", "index", "infogain", "rollout")
POMDP_PLANNERS = ("rollout", "infogain", "lookahead")
BASELINES = ("greedy", "flow-sweep")


def faster(scenario: Scenario, factor: float) -> Scenario:
    """The scenario with every speed multiplied by ``factor`` (named ``NAME-xFACTOR``)."""
    motion = scenario.motion.model_copy(update={"speeds_m_s": tuple(s * factor for s in scenario.motion.speeds_m_s)})
    return scenario.model_copy(update={"name": f"{scenario.name}-x{factor:g}", "motion": motion})


def versus(records: list[EpisodeRecord], planner: str, reference: str) -> dict[str, Any]:
    """Paired differences of robot seconds (luck removed when possible) and success (by probability)."""
    seconds = controlled_difference(records, planner, reference, "robot_seconds") or \
        paired_difference(records, planner, reference, "robot_seconds")
    success = controlled_difference(records, planner, reference, "success")
    assert success is not None
    return {"robot_seconds": seconds, "success": success}


def fmt(interval: Any, digits: int = 2) -> str:
    if interval is None or not math.isfinite(interval.mean):
        return "—"
    if not math.isfinite(interval.low):
        return f"{interval.mean:+.{digits}f}"
    return f"{interval.mean:+.{digits}f} [{interval.low:+.{digits}f}, {interval.high:+.{digits}f}]"


def run_scenario(scenario: Scenario, planners: list[str], episodes: int, seed: int, workers: int) -> dict[str, Any]:
    search = SearchModel.from_scenario(scenario)
    started = time.perf_counter()
    result = evaluate_planners(search, [planner_spec(name) for name in planners], episodes, seed, workers=workers)
    records = result.records
    metrics = {m.planner: m for m in summarize(records)}
    rows = {}
    for name in planners:
        m = metrics[name]
        localize = [r.localize_seconds for r in records if r.planner == name]
        rows[name] = {"metrics": m, "localize_s": sum(localize) / len(localize),
                      "versus": {ref: versus(records, name, ref) for ref in BASELINES
                                 if ref in planners and ref != name}}
    return {"scenario": scenario.name, "rows": rows, "seconds": time.perf_counter() - started}


def verdict(block: dict[str, Any], pomdp_planners: tuple[str, ...]) -> dict[str, Any]:
    """The best POMDP planner: fewest robot seconds among those at least as successful as both baselines
    (paired point estimates); when there is none, among those whose paired success intervals against both
    reach 0 (not shown to be less successful: ``success`` is then ``"tied"``)."""
    rows = block["rows"]
    candidates = [n for n in pomdp_planners if n in rows and all(ref in rows[n]["versus"] for ref in BASELINES)]
    success = "at least theirs"
    eligible = [n for n in candidates if all(rows[n]["versus"][ref]["success"].mean >= 0 for ref in BASELINES)]
    if not eligible:
        success = "tied"
        eligible = [n for n in candidates if all(rows[n]["versus"][ref]["success"].high >= 0 for ref in BASELINES)]
    if not eligible:
        return {"best": None, "beats_both": False, "success": "lower"}
    best = min(eligible, key=lambda n: rows[n]["metrics"].robot_seconds.mean)
    against = rows[best]["versus"]
    beats = all(against[ref]["robot_seconds"].high < 0 for ref in BASELINES)
    return {"best": best, "beats_both": beats, "success": success}


def print_table(console: Console, blocks: list[dict[str, Any]], episodes: int) -> None:
    table = Table(title=f"moving targets, model backend, {episodes} paired episodes per scenario "
                        "(Δ: planner minus baseline; robot s with the luck removed, success by probability)")
    for column in ("scenario", "planner", "success", "by prob.", "gone", "localize s", "robot s", "snapshots",
                   "ms/dec", "Δ robot s vs greedy", "Δ success vs greedy", "Δ robot s vs flow-sweep",
                   "Δ success vs flow-sweep"):
        table.add_column(column, justify="right")
    for block in blocks:
        for name, row in block["rows"].items():
            m = row["metrics"]
            against = row["versus"]
            cells = [block["scenario"], name, f"{m.success.mean:.3f}", f"{m.controlled['success'].mean:.3f}",
                     f"{m.gone.mean:.3f}", f"{row['localize_s']:.2f}",
                     f"{m.robot_seconds.mean:.2f} ± {m.robot_seconds.half_width:.2f}",
                     f"{m.snapshots.mean:.2f}", f"{m.decision_ms_median:.3g}"]
            for ref in BASELINES:
                pair = against.get(ref)
                cells += ["ref" if name == ref else fmt(pair and pair["robot_seconds"]),
                          "ref" if name == ref else fmt(pair and pair["success"], 3)]
            table.add_row(*cells)
        table.add_section()
    console.print(table)


def as_json(blocks: list[dict[str, Any]], verdicts: dict[str, Any]) -> dict[str, Any]:
    def interval(iv: Any) -> dict[str, float] | None:
        return None if iv is None else {"mean": iv.mean, "low": iv.low, "high": iv.high}

    out: dict[str, Any] = {"scenarios": {}, "verdicts": verdicts}
    for block in blocks:
        out["scenarios"][block["scenario"]] = {
            name: {"success": row["metrics"].success.mean, "success_by_probability":
                   row["metrics"].controlled["success"].mean, "gone": row["metrics"].gone.mean,
                   "localize_s": row["localize_s"], "robot_seconds": interval(row["metrics"].robot_seconds),
                   "snapshots": row["metrics"].snapshots.mean, "decision_ms_median": row["metrics"].decision_ms_median,
                   "versus": {ref: {k: interval(v) for k, v in pair.items()} for ref, pair in row["versus"].items()}}
            for name, row in block["rows"].items()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--planners", default=",".join(PLANNERS))
    parser.add_argument("--pomdp-planners", default=",".join(POMDP_PLANNERS))
    parser.add_argument("--speed-factor", type=float, default=2.0, help="the faster variant's speed multiplier")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args()
    console = Console(width=220)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    pomdp_planners = tuple(p.strip() for p in args.pomdp_planners.split(",") if p.strip())
    blocks = []
    for name in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        for scenario in (builtin_scenario(name), faster(builtin_scenario(name), args.speed_factor)):
            block = run_scenario(scenario, planners, args.episodes, args.seed, args.workers)
            console.print(f"[dim]{scenario.name}: {block['seconds']:.0f} s[/]")
            blocks.append(block)
    print_table(console, blocks, args.episodes)
    verdicts = {block["scenario"]: verdict(block, pomdp_planners) for block in blocks}
    for scenario, v in verdicts.items():
        if v["best"] is None:
            console.print(f"{scenario}: every POMDP planner is less successful than greedy or flow-sweep")
            continue
        rows = next(b for b in blocks if b["scenario"] == scenario)["rows"][v["best"]]["versus"]
        console.print(f"{scenario}: best POMDP planner {v['best']}: robot seconds "
                      f"{fmt(rows['greedy']['robot_seconds'])} vs greedy, {fmt(rows['flow-sweep']['robot_seconds'])} "
                      f"vs flow-sweep; {'beats both' if v['beats_both'] else 'does NOT beat both'} "
                      f"(intervals excluding 0), at success {v['success']} (success "
                      f"{fmt(rows['greedy']['success'], 3)} vs greedy, {fmt(rows['flow-sweep']['success'], 3)} vs "
                      "flow-sweep)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(as_json(blocks, verdicts), indent=1))


if __name__ == "__main__":
    main()
