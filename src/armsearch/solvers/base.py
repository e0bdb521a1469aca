"""The one shape every offline solver shares: ``solve(model, budget) -> SolverResult``.

Solvers are small keyword-configured objects (as in POMDPs.jl). Iterative solvers are anytime:
they stop at the time budget, at the target gap, or at Ctrl-C, and always return their current
policy with bounds on V(b0).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

from armsearch.errors import ConfigurationError
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy


class SolverOptionError(ConfigurationError):
    """A bad solver option. It is an ArmsearchError and a ValueError, the types such options raised before, so
    both ``except`` clauses still catch it."""


class SolverModelOptionError(SolverOptionError, ModelError):
    """A bad solver option where a ModelError was raised before: ``except ModelError`` still catches it."""


@dataclass(frozen=True)
class Budget:
    """When an anytime solver stops: seconds, target gap ``upper - lower`` on V(b0), iterations."""

    time_s: float = 30.0
    precision: float = 1e-3
    max_iterations: int | None = None


@dataclass(frozen=True)
class Progress:
    """One progress report: elapsed seconds, iteration, bounds on V(b0) and the policy size."""

    seconds: float
    iteration: int
    lower: float
    upper: float
    alphas: int

    @property
    def gap(self) -> float:
        return self.upper - self.lower


ProgressCallback = Callable[[Progress], None]


@dataclass
class SolverResult:
    """A policy plus bounds on the value of the initial belief (``nan`` where a method gives none)."""

    solver: str
    policy: AlphaVectorPolicy
    lower: float
    upper: float
    seconds: float
    iterations: int
    converged: bool
    interrupted: bool = False
    history: list[Progress] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)

    @property
    def gap(self) -> float:
        return self.upper - self.lower


class Solver(Protocol):
    name: str

    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult: ...


def require_discounted(model: TabularPOMDP, solver: str) -> None:
    """Infinite-horizon solvers need gamma < 1; say what to do otherwise."""
    if model.discount >= 1.0:
        raise ModelError(
            f"{solver} solves discounted infinite-horizon problems, and {model.name or 'this model'} has "
            "discount 1: give it a discount below 1, or use the exact solver with a finite horizon "
            "(--horizon N)"
        )


def check_trial_options(solver: str, kappa: float, max_depth: int, prune_fraction: float,
                        policy_fraction: float) -> None:
    """The options the SARSOP-style solvers share: a SolverOptionError naming the option and the fix."""
    if not 0.0 < kappa < 1.0:
        raise SolverOptionError(f"{solver}: kappa must lie in (0, 1), got {kappa}; give 0 < kappa < 1")
    if max_depth < 1:
        raise SolverOptionError(f"{solver}: max_depth must be at least 1, got {max_depth}; give max_depth >= 1")
    if not 0.0 < prune_fraction < 1.0:
        raise SolverOptionError(f"{solver}: prune_fraction must lie in (0, 1), got {prune_fraction}; give "
                                "0 < prune_fraction < 1")
    if not 0.0 <= policy_fraction < 1.0:
        raise SolverOptionError(f"{solver}: policy_fraction must lie in [0, 1), got {policy_fraction}; give "
                                "0 <= policy_fraction < 1 (0: no policy trials)")


class AnytimeClock:
    """Tracks the budget of an anytime loop and turns Ctrl-C into a clean stop.

    Usage::

        clock = AnytimeClock(budget)
        for iteration in clock.iterations():
            ...  # one improvement step
            clock.report(lower, upper, n_alphas, progress)
            if clock.done(lower, upper):
                break
    """

    def __init__(self, budget: Budget) -> None:
        self.budget = budget
        self.start = time.perf_counter()
        self.history: list[Progress] = []
        self.interrupted = False
        self.iteration = 0

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def out_of_time(self) -> bool:
        return self.elapsed >= self.budget.time_s

    def iterations(self) -> Iterator[int]:
        """Yield iteration numbers until the time or iteration budget ends; Ctrl-C ends it cleanly."""
        try:
            while not self.out_of_time():
                if self.budget.max_iterations is not None and self.iteration >= self.budget.max_iterations:
                    return
                self.iteration += 1
                yield self.iteration
        except KeyboardInterrupt:
            self.interrupted = True

    def converged(self, lower: float, upper: float) -> bool:
        return math.isfinite(upper) and upper - lower <= self.budget.precision

    def report(self, lower: float, upper: float, alphas: int, progress: ProgressCallback | None) -> None:
        event = Progress(self.elapsed, self.iteration, lower, upper, alphas)
        self.history.append(event)
        if progress is not None:
            progress(event)
