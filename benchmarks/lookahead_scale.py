"""How the ``lookahead`` planner scales with the lattice: time and memory per decision.

The scenario is the built-in seed box (a 2x1 object, zooms 1x1, 3x3 and 5x5, space reduction of
the zoom-1 views) on an n x n lattice. With the built-in discount 0.95 the tree alone would end the
search at once from 20 x 20 on (its few snapshots cannot see the search pay off; the planner's
greedy-rollout floor then searches on, which adds the rollouts' time to those decisions), so the
episodes here use ``--discount`` (default 0.999), under which the tree itself searches at every
size and the time measured is the tree's. Every decision of ``--episodes``
searches (at most ``--snapshots`` snapshots each) is timed with the planner's default settings;
memory is the peak of Python allocations (tracemalloc, numpy included) during a few decisions
timed separately, plus what the planner keeps between decisions (index arrays, view cache).

    python benchmarks/lookahead_scale.py [--sizes 5,10,20,50,100] [--episodes 3] [--snapshots 25]
                                         [--plot out/bench/lookahead_scale.png]

The plot is log-log: median and p95 time per decision and peak memory against the number of blocks,
with the issue's targets marked.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.lookahead import LookaheadPlanner
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.onestep import EndValues
from armsearch.search.structured import HOME

TARGETS_S = {20: 0.05, 100: 1.0}  # the per-decision targets


def lattice_search(size: int, discount: float) -> SearchModel:
    data = default_scenario().model_dump(exclude_none=True)
    data["name"] = f"seed-box-{size}x{size}"
    data["lattice"] = {**data["lattice"], "rows": size, "cols": size}
    data["discount"] = discount
    return SearchModel.from_scenario(scenario_from_dict(data))


def resident_bytes(planner: LookaheadPlanner) -> int:
    """Arrays the planner keeps between decisions: its sparse index structures and the view cache."""
    ends: EndValues = planner.ends
    total, seen = 0, set()
    for value in vars(ends).values():
        if id(value) in seen:
            continue  # the pattern is D itself when the groups are the hypotheses
        seen.add(id(value))
        if isinstance(value, np.ndarray):
            total += value.nbytes
        elif hasattr(value, "indptr"):
            total += value.data.nbytes + value.indices.nbytes + value.indptr.nbytes
    return total + sum(update.nbytes for update in ends._views.values())


def measure(size: int, args: argparse.Namespace) -> dict[str, float | str]:
    search = lattice_search(size, args.discount)
    planner = LookaheadPlanner(search)
    started = time.perf_counter()
    planner.plan(search.prior, HOME)
    first = time.perf_counter() - started
    times, snapshots, depths = [], [], []
    for seed in range(args.episodes):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth, max_snapshots=args.snapshots)
        times += [step.plan_seconds for step in episode.steps]
        snapshots.append(episode.snapshots)
        depths.append(planner.last.depth)
    # memory: a few decisions at beliefs met in the last episode, under tracemalloc
    beliefs = [search.prior] + [step.belief for step in episode.steps[:: max(1, len(episode.steps) // 3)]]
    poses = [HOME] + [step.viewpoint for step in episode.steps[:: max(1, len(episode.steps) // 3)]]
    peak = 0
    for belief, pose in zip(beliefs[:4], poses[:4], strict=True):
        tracemalloc.start()
        planner.plan(belief, pose)
        peak = max(peak, tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    seconds = np.array(times) if times else np.array([first])
    target = TARGETS_S.get(size)
    return {
        "lattice": f"{size}x{size}", "hypotheses": search.n_hypotheses, "viewpoints": search.n_viewpoints,
        "pairs": search.seen_excess.nnz, "decisions": seconds.size, "snapshots": float(np.mean(snapshots)),
        "depth": int(min(depths)) if depths else planner.last.depth, "nodes": planner.last.expansions,
        "first": first, "median": float(np.median(seconds)), "p95": float(np.percentile(seconds, 95)),
        "peak": peak / 1e6, "resident": resident_bytes(planner) / 1e6,
        "target": "" if target is None else f"{target * 1e3:g} ms",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="5,10,20,50,100", help="lattice sizes n (n x n), comma-separated")
    parser.add_argument("--episodes", type=int, default=3, help="searches per size")
    parser.add_argument("--snapshots", type=int, default=25, help="at most this many snapshots per search")
    parser.add_argument("--discount", type=float, default=0.999, help="scenario discount for the searches")
    parser.add_argument("--plot", default="out/bench/lookahead_scale.png", help="log-log plot ('' for none)")
    args = parser.parse_args()
    console = Console(width=170)
    probe = LookaheadPlanner(lattice_search(5, args.discount))
    table = Table(title=f"lookahead planner, defaults depth={probe.depth} width={probe.width} per zoom "
                        f"expansions={probe.expansions} (discount {args.discount:g})")
    columns = ("lattice", "hypotheses", "viewpoints", "in-view pairs", "decisions", "mean snapshots", "depth",
               "nodes", "first ms", "median ms", "p95 ms", "target", "peak MB", "resident MB")
    for column in columns:
        table.add_column(column, justify="right")
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        row = measure(size, args)
        rows.append((size, row))
        table.add_row(row["lattice"], f"{row['hypotheses']:,}", f"{row['viewpoints']:,}", f"{row['pairs']:,}",
                      str(row["decisions"]), f"{row['snapshots']:.1f}", str(row["depth"]), str(row["nodes"]),
                      f"{row['first'] * 1e3:.1f}", f"{row['median'] * 1e3:.1f}", f"{row['p95'] * 1e3:.1f}",
                      str(row["target"]), f"{row['peak']:.1f}", f"{row['resident']:.1f}")
        console.print(f"{row['lattice']} done", style="dim")
    console.print(table)
    if args.plot:
        console.print(f"plot: {plot(rows, args.plot)}")


def plot(rows: list[tuple[int, dict]], path: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blocks = np.array([size * size for size, _ in rows], dtype=float)
    figure, (time_axis, memory_axis) = plt.subplots(1, 2, figsize=(10, 4))
    time_axis.loglog(blocks, [r["median"] * 1e3 for _, r in rows], "o-", label="median")
    time_axis.loglog(blocks, [r["p95"] * 1e3 for _, r in rows], "s--", label="p95")
    for size, target in TARGETS_S.items():
        time_axis.scatter([size * size], [target * 1e3], marker="*", s=120, color="red", zorder=3)
    time_axis.set(xlabel="blocks (n x n)", ylabel="ms per decision", title="lookahead time (red: targets)")
    time_axis.legend()
    memory_axis.loglog(blocks, [r["peak"] for _, r in rows], "o-", label="peak during a decision")
    memory_axis.loglog(blocks, [r["resident"] for _, r in rows], "s--", label="kept between decisions")
    memory_axis.set(xlabel="blocks (n x n)", ylabel="MB", title="lookahead memory")
    memory_axis.legend()
    figure.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=120)
    plt.close(figure)
    return out


if __name__ == "__main__":
    main()
