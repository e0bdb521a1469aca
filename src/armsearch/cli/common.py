"""What every ``armsearch`` command shares: the app, consoles, error handling, JSON, live bounds."""

from __future__ import annotations

import functools
import json
import math
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from armsearch.pomdp.errors import ArmsearchError
from armsearch.solvers.base import Budget, Progress, SolverResult

if TYPE_CHECKING:
    from armsearch.planners.base import Planner
    from armsearch.search.offline import ScenarioPolicy
    from armsearch.search.structured import SearchModel


def command_group(name: str, help: str) -> typer.Typer:
    """A Typer app of armsearch's kind: help when called bare, no shell completion, no pretty tracebacks."""
    return typer.Typer(name=name, help=help, no_args_is_help=True, add_completion=False,
                       pretty_exceptions_enable=False)


app = command_group("armsearch", "Plan and run the search for a known object by an eye-in-hand robotic arm, with "
                                 "POMDPs.")
out = Console(highlight=False)
err = Console(stderr=True, highlight=False)

F = TypeVar("F", bound=Callable[..., Any])

JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object as the last stdout line.")]
ScenarioArgument = Annotated[str | None, typer.Argument(
    help="A scenario TOML file or a built-in scenario name (`armsearch scenarios` lists them); omitted: the "
         "built-in seed-box scenario.", show_default=False)]
FormulationOption = Annotated[str, typer.Option(
    help="auto (camera in the action when motion is free, else in the state), camera-in-action or "
         "camera-in-state.")]
#: The camera image side of the pybullet backend, in pixels.
DEFAULT_PIXELS = 96


def user_errors(command: F) -> F:
    """Print library errors and warnings as one readable line each, never as a traceback; a warning is
    printed when it is raised (e.g. viewpoints removed before a search starts), not at the end."""

    def show(message: Warning | str, *_: Any, **__: Any) -> None:
        err.print(f"[yellow]warning:[/] {escape(str(message))}")

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = show
            try:
                return command(*args, **kwargs)
            except ArmsearchError as exc:
                err.print(f"[bold red]error:[/] {escape(str(exc))}")
                raise typer.Exit(2) from None
            except KeyboardInterrupt:
                err.print("[yellow]interrupted[/]")
                raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def print_json(payload: dict[str, Any]) -> None:
    """The machine-readable result: one line, last on stdout; NaN becomes null."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in payload.items()}
    sys.stdout.flush()
    print(json.dumps(clean), flush=True)


def fmt_value(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.6g}"


class BoundsDisplay:
    """A live table of the bounds on V(b0) as an anytime solver moves them (on stderr, 10 Hz)."""

    def __init__(self, solver: str, enabled: bool = True) -> None:
        self.solver = solver
        self.last: Progress | None = None
        self.live = Live(self._table(), console=err, refresh_per_second=10) if enabled else None
        self._shown = 0.0

    def _table(self) -> Table:
        table = Table(title=f"{self.solver}: bounds on V(b0)", title_justify="left")
        for column in ("seconds", "iteration", "lower", "upper", "gap", "alphas"):
            table.add_column(column, justify="right")
        if self.last is not None:
            p = self.last
            table.add_row(f"{p.seconds:.1f}", str(p.iteration), fmt_value(p.lower), fmt_value(p.upper),
                          fmt_value(p.gap),
                          str(p.alphas))
        return table

    def __call__(self, progress: Progress) -> None:
        self.last = progress
        now = time.perf_counter()
        if self.live is not None and now - self._shown > 0.1:
            self._shown = now
            self.live.update(self._table())

    def __enter__(self) -> BoundsDisplay:
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.update(self._table())
            self.live.__exit__(*exc)


def run_solver(model: Any, solver_name: str, budget: Budget, *, horizon: int | None = None,
               show_progress: bool = True) -> SolverResult:
    """Solve ``model`` with the named solver, showing the moving bounds."""
    from armsearch.solvers import make_solver

    options: dict[str, Any] = {}
    if horizon is not None:
        if solver_name != "exact":
            raise ArmsearchError("--horizon applies to the exact solver only (use --solver exact)")
        options["horizon"] = horizon
    solver = make_solver(solver_name, **options)
    with BoundsDisplay(solver_name, enabled=show_progress) as display:
        result = solver.solve(model, budget, progress=display)
    return result


# ---------------------------------------------------------------------------- options shared by the commands


def check_formulation(value: str) -> str:
    from armsearch.api import check_formulation as check

    return str(check(value, "--formulation"))


def check_planner_name(planner_name: str) -> None:
    from armsearch.errors import ConfigurationError
    from armsearch.planners.registry import planner_entry

    try:
        planner_entry(planner_name)
    except ConfigurationError as exc:  # an unknown name: the registry's message, naming the option
        raise ConfigurationError(f"--planner: {exc}") from None


def check_pixels(pixels: int) -> int:
    if pixels < 16 or pixels > 1024:
        raise ArmsearchError(f"--pixels {pixels}: the camera image side must be 16..1024 pixels (e.g. 96)")
    return pixels


def solve_policy(search: SearchModel, solver: str, time_s: float, precision: float, formulation: str,
                 show_progress: bool = True) -> ScenarioPolicy:
    """:func:`armsearch.api.solve` with the ``--time`` budget, showing the moving bounds."""
    from armsearch import api

    if time_s <= 0:
        raise ArmsearchError("--time must be positive")
    with BoundsDisplay(solver, enabled=show_progress) as display:
        return api.solve(search, solver, Budget(time_s=time_s, precision=precision),
                         formulation=check_formulation(formulation), progress=display)


def build_planner(search: SearchModel, planner_name: str, policy_file: Path | None, time_s: float,
                  formulation: str) -> Planner:
    """The ``--planner`` for ``search`` (:func:`armsearch.api.planner`): its offline policy from ``--policy``, or
    solved first (saying so, showing the bounds) when it needs one."""
    from armsearch import api

    check_planner_name(planner_name)
    policy = None
    if policy_file is None and api.needs_policy(planner_name):
        err.print(f"[dim]no --policy given: solving the scenario first ({time_s:g} s budget)[/]")
        policy = solve_policy(search, "sarsop", time_s, 1e-3, formulation)
    return api.planner(planner_name, search, policy_file if policy is None else policy)


def planner_factory(planner_name: str, policy_file: Path | None, time_s: float, formulation: str
                    ) -> Callable[[SearchModel], Planner]:
    """A factory SearchModel -> Planner of :func:`build_planner` (the robot backend builds the planner on the
    model restricted to the reachable viewpoints)."""
    check_planner_name(planner_name)

    def build(search: SearchModel) -> Planner:
        return build_planner(search, planner_name, policy_file, time_s, formulation)

    return build
