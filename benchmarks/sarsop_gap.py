"""Time to a gap of 1e-3 at b0: our SARSOP-style solver and APPL SARSOP on the same file, back to back.

For each file it prints our seconds until U(b0) - L(b0) <= precision (the solve, model reading left
out), APPL ``pomdpsol``'s wall-clock seconds to the same precision (its model reading included), the
ratio ours / APPL, and the counts behind them: trials, backups, alpha vectors kept and (ours) sawtooth
points and tree beliefs, (APPL) beliefs. Files that do not converge within the budget show the gap
each reached instead.

    python benchmarks/sarsop_gap.py [--only tiger,4x3] [--budget 30] [--precision 1e-3] [--repeat 1]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from armsearch.pomdp.cassandra import read_pomdp
from armsearch.solvers.base import Budget
from armsearch.solvers.sarsop import SARSOPSolver

BENCHMARKS = Path(__file__).resolve().parents[1].parent / "shared" / "benchmarks" / "pomdp" / "valid"
DEFAULT_FILES = ("tiger.95.POMDP", "4x3.95.POMDP", "cheese.95.POMDP", "paint.95.POMDP", "stand-tiger.95.POMDP",
                 "web-ad.POMDP", "RockSample_4_4.pomdp")
_NUMBER = r"(-?[\d.eE+-]+)"
#: time, #Trial, #Backup, LBound, UBound, Precision, #Alphas, #Beliefs
APPL_ROW = re.compile(rf"^\s*([\d.]+)\s+(\d+)\s+(\d+)\s+{_NUMBER}\s+{_NUMBER}\s+{_NUMBER}\s+(\d+)\s+(\d+)")


@dataclass
class Run:
    """One solver's run on one file: seconds, final bounds, convergence and counts."""

    seconds: float
    lower: float
    upper: float
    converged: bool
    trials: int
    backups: int
    alphas: int
    beliefs: int
    points: int = 0


def run_ours(path: Path, budget_s: float, precision: float) -> Run:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = read_pomdp(path)
    result = SARSOPSolver().solve(model, Budget(time_s=budget_s, precision=precision))
    stats = result.stats
    return Run(result.seconds, result.lower, result.upper, result.converged, int(stats["trials"]),
               int(stats["backups"]), int(stats["alphas"]), int(stats["tree_beliefs"]), int(stats["upper_points"]))


def run_appl(binary: str, path: Path, budget_s: float, precision: float) -> Run | None:
    """APPL's wall-clock seconds and its last progress row."""
    with tempfile.TemporaryDirectory() as tmp:
        command = [binary, str(path), "--timeout", str(budget_s), "--precision", str(precision),
                   "--output", str(Path(tmp) / "out.policy")]
        started = time.perf_counter()
        try:
            completed = subprocess.run(command, capture_output=True, text=True, timeout=budget_s * 3 + 30)
        except (subprocess.TimeoutExpired, OSError):
            return None
        seconds = time.perf_counter() - started
    rows = [m for m in map(APPL_ROW.match, completed.stdout.splitlines()) if m]
    if not rows:
        return None
    last = rows[-1]
    lower, upper = float(last.group(4)), float(last.group(5))
    return Run(seconds, lower, upper, "target precision reached" in completed.stdout, int(last.group(2)),
               int(last.group(3)), int(last.group(7)), int(last.group(8)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", help="comma-separated file stems or names")
    parser.add_argument("--budget", type=float, default=30.0, help="seconds per solver and file")
    parser.add_argument("--precision", type=float, default=1e-3)
    parser.add_argument("--repeat", type=int, default=1, help="runs of each solver per file (the fastest counts)")
    args = parser.parse_args()
    if not BENCHMARKS.is_dir():
        print(f"{BENCHMARKS} is not present; nothing to measure")
        return 0
    appl = shutil.which("pomdpsol") or str(Path(__file__).resolve().parents[1].parent / "shared" / "tools"
                                           / "appl" / "pomdpsol")
    names = DEFAULT_FILES
    if args.only:
        wanted = args.only.split(",")
        names = tuple(p.name for p in sorted(BENCHMARKS.iterdir())
                      if p.name in wanted or p.name.split(".")[0] in wanted)
    header = (f"{'file':24} {'ours s':>8} {'APPL s':>8} {'ratio':>6} | {'gap':>9} {'APPL gap':>9} | "
              f"{'trials':>6} {'backups':>8} {'alphas':>6} {'points':>6} {'beliefs':>7} | "
              f"{'APPL tr':>7} {'APPL bk':>7} {'APPL al':>7} {'APPL bel':>8}")
    print(header)
    for name in names:
        path = BENCHMARKS / name
        ours = min((run_ours(path, args.budget, args.precision) for _ in range(args.repeat)),
                   key=lambda r: r.seconds)
        theirs = None
        if Path(appl).is_file():
            runs = [r for r in (run_appl(appl, path, args.budget, args.precision) for _ in range(args.repeat)) if r]
            theirs = min(runs, key=lambda r: r.seconds) if runs else None
        ratio = ours.seconds / theirs.seconds if theirs and ours.converged and theirs.converged else float("nan")
        print(f"{name:24} {ours.seconds:8.3f} {theirs.seconds if theirs else float('nan'):8.3f} {ratio:6.2f} | "
              f"{ours.upper - ours.lower:9.2e} {theirs.upper - theirs.lower if theirs else float('nan'):9.2e} | "
              f"{ours.trials:6d} {ours.backups:8d} {ours.alphas:6d} {ours.points:6d} {ours.beliefs:7d} | "
              f"{theirs.trials if theirs else 0:7d} {theirs.backups if theirs else 0:7d} "
              f"{theirs.alphas if theirs else 0:7d} {theirs.beliefs if theirs else 0:8d}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
