"""Search quality of every planner, paired by common random numbers, against the information bound.

Part 1 (noisy detector, three zooms): the built-in scenario and the same box on 10 x 10 and 20 x 20
lattices. Every planner runs the same episodes (same true placements, same detector noise draws);
the POMDP planners' snapshots are compared with greedy, raster and coarse-to-fine by paired 95%
t intervals of the per-episode differences, and divided by the information-theoretic lower bound.
The offline ``policy`` (SARSOP for ``--solver-time`` seconds) runs where the tabular model is small
enough to solve (the built-in scenario and 10 x 10); ``lookahead`` then values its leaves by it.

The rollout runs at each of ``--rollout-prices`` for a wrong declaration: the scenario's own (30
snapshots for the built-in rewards) and 10, a price at which its success comes out near greedy's
and above the 0.95 confidence (the price is the Lagrange multiplier of the success constraint:
minimize snapshots subject to success >= confidence; chosen by a sweep of prices 0 to 30 at 10 x 10).
The verdict's best POMDP planner is the one with the fewest snapshots among those whose success is
at least the confidence.

Every difference is printed twice: plain, and with each episode's luck removed (martingale control
variates, :mod:`armsearch.evaluation.controlvariates`: the same expectation, cross-fitted so that it
stays unbiased, with an interval several times narrower); the verdicts use the latter.

Part 2 (1x1 views only, no false alarms): the index rule is optimal there; the POMDP planners
should match its expected snapshots within the paired interval.

    python benchmarks/planners.py [--episodes 200] [--workers 2] [--sizes 0,10,20] [--solver-time 20]
        [--planners rollout,infogain,greedy,...] [--rollout-min-weight 1e-3] [--rollout-prices scenario,10]
        [--skip-index-check]

Size 0 is the built-in scenario. Nothing here asserts: the verdict lines say what was found.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

from rich.console import Console
from rich.table import Table

from armsearch.evaluation.metrics import Interval, PlannerMetrics
from armsearch.evaluation.montecarlo import EvaluationResult, PlannerSpec, evaluate_planners
from armsearch.evaluation.specs import planner_spec
from armsearch.planners.rollout import DEFAULT_MIN_WEIGHT, RolloutPlanner
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.offline import ScenarioPolicy, solve_scenario
from armsearch.solvers.base import Budget

console = Console(width=200)
POMDP_PLANNERS = ("policy", "lookahead", "rollout", "infogain", "pomcp")
BASELINES = ("greedy", "raster", "coarse-to-fine")
MAX_SOLVED_ENTRIES = 200_000  # states x actions of the tabular model we solve offline here


@dataclass
class Case:
    label: str
    search: SearchModel
    planners: tuple[str, ...]


def scenario(size: int, *, one_by_one: bool = False) -> SearchModel:
    """The built-in box on an n x n lattice (0: the built-in 6 x 8), with a budget of one snapshot per
    block (at least the built-in 40) so that no planner is cut short; ``one_by_one``: 1x1 views only, no
    false alarms, every block a viewpoint."""
    data = default_scenario().model_dump(exclude_none=True)
    if size:
        data["lattice"] = {**data["lattice"], "rows": size, "cols": size}
        data["name"] = f"seed-box-{size}x{size}"
        data["stop"] = {**data["stop"], "max_snapshots": max(data["stop"]["max_snapshots"], size * size)}
    if one_by_one:
        data["name"] = data["name"] + "-1x1"
        data["zoom"] = [z for z in data["zoom"] if z["view_blocks"] == 1]
        data["detection"] = {**data["detection"], "false_alarm": 0.0, "curve": {"1": [[0.0, 0.9]]}}
        data["viewpoints"] = {**data.get("viewpoints", {}), "reduction": "none"}
        data["stop"] = {**data["stop"], "max_snapshots": 200}  # no budget hits: compare expected snapshots
    return SearchModel.from_scenario(scenario_from_dict(data))


def solve(search: SearchModel, seconds: float) -> ScenarioPolicy | None:
    size = (search.n_hypotheses + 1) * (search.n_viewpoints + 1)
    if size > MAX_SOLVED_ENTRIES:
        console.print(f"[dim]{search.name}: {size:,} state-action pairs, no offline policy[/]")
        return None
    started = time.perf_counter()
    policy, _ = solve_scenario(search, "sarsop", Budget(time_s=seconds))
    console.print(f"[dim]{search.name}: SARSOP V(b0) in [{policy.lower:.2f}, {policy.upper:.2f}], "
                  f"{len(policy.policy)} vectors, {time.perf_counter() - started:.1f} s[/]")
    return policy


def specs_for(case: Case, policy: ScenarioPolicy | None, rollout_min_weight: float = DEFAULT_MIN_WEIGHT,
              rollout_prices: tuple[float | None, ...] = (None,)) -> list:
    """The planners' specs; ``rollout`` once per price of a wrong declaration (None: the scenario's own,
    labelled ``rollout``; else ``rollout@PRICE``)."""
    specs = []
    for name in case.planners:
        if name == "policy" and policy is None:
            continue
        if name == "rollout":
            for price in rollout_prices:
                label = "rollout" if price is None else f"rollout@{price:g}"
                specs.append(PlannerSpec(label, RolloutPlanner, {"min_weight": rollout_min_weight,
                                                                 "wrong_penalty": price}))
        else:
            specs.append(planner_spec(name, policy if name in ("policy", "lookahead") else None))
    return specs


def difference(metrics: PlannerMetrics, controlled: bool = True) -> Interval | None:
    """The paired difference of snapshots against the reference: with the luck removed (the default,
    when the records allow it) or plain."""
    plain = metrics.versus.get("snapshots")
    return metrics.versus_controlled.get("snapshots", plain) if controlled else plain


def interval(metrics: PlannerMetrics, controlled: bool = True) -> str:
    versus = difference(metrics, controlled)
    if versus is None:
        return ""
    mark = "[green]" if versus.high < 0 else "[red]" if versus.low > 0 else ""
    return f"{mark}{versus.mean:+.2f} [{versus.low:+.2f}, {versus.high:+.2f}]" + ("[/]" if mark else "")


def report(case: Case, result: EvaluationResult, references: tuple[str, ...]) -> dict[str, dict[str, PlannerMetrics]]:
    by_reference = {ref: {m.planner: m for m in result.metrics(reference=ref)} for ref in references
                    if ref in result.planners}
    plain = {m.planner: m for m in result.metrics()}
    bound = result.lower_bound
    table = Table(title=f"{case.search.name}: {result.episodes} paired episodes, information bound "
                        f"{bound:.2f} snapshots", title_justify="left")
    first = next(iter(by_reference), None)
    for column in ("planner", "snapshots", "success counted / by probability", "wrong", "budget", "travel m",
                   "ms/decision", "/ bound",
                   *([f"Δ vs {first}, plain"] if first else []),
                   *(f"Δ vs {ref}, luck removed" for ref in by_reference)):
        table.add_column(column, justify="right")
    for name in result.planners:
        m = plain[name]
        table.add_row(name, f"{m.snapshots.mean:.2f} ± {m.snapshots.half_width:.2f}",
                      f"{m.success.mean:.3f} / {success_of(m).mean:.3f} ± {success_of(m).half_width:.3f}",
                      f"{m.wrong.mean:.3f}", str(m.budget_hits), f"{m.travel_m.mean:.2f}",
                      f"{m.decision_ms_median:.1f}", f"{m.snapshots.mean / bound:.2f}" if bound else "—",
                      *([interval(by_reference[first][name], controlled=False) if name != first else "ref"]
                        if first else []),
                      *(interval(by_reference[ref][name]) if name != ref else "ref" for ref in by_reference))
    console.print(table)
    return by_reference


def success_of(metrics: PlannerMetrics) -> Interval:
    """The success rate by the declarations' probabilities (same expectation, narrower), else plain."""
    return metrics.controlled.get("success", metrics.success)


def verdict_noisy(case: Case, result: EvaluationResult, by_reference: dict) -> None:
    plain = {m.planner: m for m in result.metrics()}
    pomdp = [n for n in result.planners if n.split("@")[0] in POMDP_PLANNERS]
    confidence = case.search.scenario.stop.confidence
    # the best POMDP planner: fewest snapshots among those right at least as often as the confidence
    qualified = [n for n in pomdp if success_of(plain[n]).mean >= confidence] or pomdp
    best = min(qualified, key=lambda n: plain[n].snapshots.mean)
    wins = {ref: difference(by_reference[ref][best]).high < 0 for ref in by_reference if ref != best}
    plain_wins = {ref: difference(by_reference[ref][best], controlled=False).high < 0
                  for ref in by_reference if ref != best}
    success = success_of(plain[best])
    console.print(f"verdict {case.search.name}: best POMDP planner {best} "
                  f"({plain[best].snapshots.mean:.2f} snapshots, {plain[best].snapshots.mean / result.lower_bound:.2f}"
                  f" x the bound); fewer snapshots than "
                  + ", ".join(f"{ref} {'yes' if won else 'no'}" for ref, won in wins.items())
                  + " (luck removed; plain: " + ", ".join(f"{ref} {'yes' if won else 'no'}"
                                                          for ref, won in plain_wins.items())
                  + f"); success {success.mean:.3f} [{success.low:.3f}, {success.high:.3f}] (by the declarations' "
                  f"probabilities; counted: {plain[best].success.mean:.3f}) against confidence {confidence:g}")


def verdict_index(case: Case, result: EvaluationResult) -> None:
    metrics = {m.planner: m for m in result.metrics(reference="index")}
    parts = []
    for name in result.planners:
        if name == "index":
            continue
        texts = []
        for controlled in (False, True):
            versus = difference(metrics[name], controlled)
            same = versus.low <= 0 <= versus.high
            texts.append(f"{versus.mean:+.2f} [{versus.low:+.2f}, {versus.high:+.2f}] "
                         f"({'matches' if same else 'differs'})")
        parts.append(f"{name} {texts[0]}, luck removed {texts[1]}")
    console.print(f"verdict {case.search.name} (index rule optimal): " + "; ".join(parts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sizes", default="0,10,20")
    parser.add_argument("--solver-time", type=float, default=20.0)
    parser.add_argument("--planners",
                        default="policy,lookahead,rollout,infogain,pomcp,greedy,index,raster,coarse-to-fine")
    parser.add_argument("--skip-index-check", action="store_true")
    parser.add_argument("--rollout-min-weight", type=float, default=DEFAULT_MIN_WEIGHT,
                        help="smallest branch probability the rollout's tree expands (larger: faster, coarser)")
    parser.add_argument("--rollout-prices", default="scenario,10",
                        help="prices of a wrong declaration the rollout runs at, in snapshots ('scenario': "
                             "the scenario's own, (correct - wrong) / snapshot cost)")
    args = parser.parse_args()
    names = tuple(args.planners.split(","))
    prices = tuple(None if p == "scenario" else float(p) for p in args.rollout_prices.split(","))
    for size in (int(s) for s in args.sizes.split(",")):
        case = Case(str(size), scenario(size), names)
        policy = solve(case.search, args.solver_time) if "policy" in names or "lookahead" in names else None
        started = time.perf_counter()
        result = evaluate_planners(case.search, specs_for(case, policy, args.rollout_min_weight, prices), args.episodes,
                                   args.seed, workers=args.workers)
        console.print(f"[dim]{case.search.name}: evaluated in {time.perf_counter() - started:.0f} s[/]")
        verdict_noisy(case, result, report(case, result, (*BASELINES, "index")))
    if not args.skip_index_check:
        case = Case("1x1", scenario(0, one_by_one=True), ("index", "policy", "lookahead", "rollout"))
        policy = solve(case.search, args.solver_time)
        result = evaluate_planners(case.search, specs_for(case, policy, args.rollout_min_weight, prices), args.episodes,
                                   args.seed, workers=args.workers)
        report(case, result, ("index",))
        verdict_index(case, result)


if __name__ == "__main__":
    main()
