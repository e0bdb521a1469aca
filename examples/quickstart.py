"""Quickstart: a scenario, its offline policy, one simulated search, a comparison of planners, figures.

Run it from the checkout (about 20 s on one core)::

    python examples/quickstart.py --out out/quickstart

It writes ``search.png`` (the belief, snapshot by snapshot, of one search), ``snapshots.png`` (mean
snapshots per planner with 95 % intervals against the information-theoretic lower bound), the
evaluation's own figures and ``evaluation.json`` (what ``armsearch evaluate --json`` prints) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from matplotlib.figure import Figure  # a figure for a file: no window, no backend to choose

import armsearch


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/quickstart"), help="folder of the figures")
    parser.add_argument("--scenario", default="seed-box", help="a built-in scenario name or a scenario TOML file")
    parser.add_argument("--budget", type=float, default=3.0, help="seconds of SARSOP for the offline policy")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per planner in the comparison")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # 1. the scenario: a SearchModel (lattice, placements, viewpoints, detection model, prior)
    search = armsearch.load(args.scenario)
    print(search.summary())

    # 2. plan: solve the scenario's POMDP offline (like POMDPs.jl's solve(solver, pomdp))
    policy = armsearch.solve(search, "sarsop", budget=args.budget)
    print(f"sarsop: V(b0) in [{policy.lower:.3f}, {policy.upper:.3f}] after {policy.seconds:.1f} s, "
          f"{len(policy.policy)} alpha vectors")

    # 3. simulate one search with that policy (the same numbers as `armsearch run --policy ... --seed`)
    run = armsearch.simulate(search, armsearch.planner("policy", search, policy), seed=args.seed)
    verdict = "correct" if run.correct else "wrong"
    print(f"one search: declared {run.declared} ({verdict}; truth {run.truth}) after {run.snapshots} snapshots, "
          f"{run.travel_m:.2f} m of camera travel, stopped by the {run.stopped_by}")
    print(f"belief maps: {run.plot(args.out / 'search.png')}")

    # 4. evaluate: the policy against two baselines on the same episodes (common random numbers)
    planners = ["policy", "greedy", "raster"]
    result = armsearch.evaluate(search, planners, episodes=args.episodes, seed=args.seed, policy=policy)
    summary = result.to_json()
    for name, p in summary["planners"].items():
        print(f"{name:>8}: {p['snapshots_mean']:5.2f} snapshots, success {p['success_rate']:.2f}, "
              f"{p['travel_m_mean']:.2f} m")

    # 5. plot: the evaluation's figures, and one of our own from its numbers
    for path in result.plot(args.out):
        print(f"figure: {path}")
    snapshots = [result.metrics_of(name).snapshots for name in planners]  # mean and 95 % interval per planner
    fig = Figure(figsize=(5, 3.5), layout="constrained")
    ax = fig.subplots()
    ax.bar(planners, [m.mean for m in snapshots], yerr=[m.half_width for m in snapshots], capsize=4)
    if result.lower_bound is not None:
        ax.axhline(result.lower_bound, color="tab:red", linestyle="--", label="lower bound")
        ax.legend()
    ax.set_ylabel("mean snapshots (95 % interval)")
    ax.set_title(f"{search.name}: {args.episodes} episodes per planner")
    fig.savefig(args.out / "snapshots.png", dpi=120)
    print(f"figure: {args.out / 'snapshots.png'}")
    (args.out / "evaluation.json").write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
