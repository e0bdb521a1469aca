"""Offline POMDP solvers, each a keyword-configured object with ``solve(model, budget) -> SolverResult``."""

from __future__ import annotations

from importlib import import_module
from typing import Any

from armsearch.pomdp.errors import ConfigurationError
from armsearch.solvers.base import Budget, Progress, Solver, SolverResult

#: Solver name -> "module:Class"; imported on demand so a CLI call loads only what it runs.
SOLVERS: dict[str, str] = {
    "sarsop": "armsearch.solvers.sarsop:SARSOPSolver",
    "momdp-sarsop": "armsearch.solvers.momdp_sarsop:MOMDPSARSOPSolver",
    "pbvi": "armsearch.solvers.pbvi:PBVISolver",
    "perseus": "armsearch.solvers.pbvi:PerseusSolver",
    "exact": "armsearch.solvers.exact:ExactValueIteration",
    "qmdp": "armsearch.solvers.qmdp_fib_blind:QMDPSolver",
    "fib": "armsearch.solvers.qmdp_fib_blind:FIBSolver",
    "blind": "armsearch.solvers.qmdp_fib_blind:BlindSolver",
}


def make_solver(name: str, **options: Any) -> Solver:
    """The solver called ``name``, configured with ``options``."""
    try:
        target = SOLVERS[name]
    except KeyError:
        raise ConfigurationError(f"unknown solver {name!r}; choose one of: {', '.join(SOLVERS)}") from None
    module_name, class_name = target.split(":")
    return getattr(import_module(module_name), class_name)(**options)


__all__ = ["SOLVERS", "Budget", "Progress", "Solver", "SolverResult", "make_solver"]
