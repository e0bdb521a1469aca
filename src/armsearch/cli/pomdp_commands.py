"""Commands on generic POMDP files: ``solve`` and ``simulate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from armsearch.cli.common import JsonOption, app, fmt_value, out, print_json, run_solver, user_errors
from armsearch.pomdp.errors import ArmsearchError
from armsearch.solvers.base import Budget


@app.command()
@user_errors
def solve(
    file: Annotated[Path, typer.Argument(help="A POMDP in Cassandra's .pomdp format.")],
    solver: Annotated[str, typer.Option(help="sarsop, pbvi, perseus, exact, qmdp, fib or blind.")] = "sarsop",
    time_s: Annotated[float, typer.Option("--time", help="Time budget in seconds.")] = 30.0,
    precision: Annotated[float, typer.Option(help="Stop when upper - lower <= this.")] = 1e-3,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Policy file: .xml (APPL SARSOP format) or .npz.")] = None,
    horizon: Annotated[int | None, typer.Option(help="Finite horizon (exact solver only).")] = None,
    as_json: JsonOption = False,
) -> None:
    """Solve a .pomdp file; show the bounds on V(b0) as they move; write the policy."""
    from armsearch.pomdp.files import read_model, save_policy

    if time_s <= 0:
        raise ArmsearchError("--time must be positive")
    model = read_model(file)
    result = run_solver(model, solver, Budget(time_s=time_s, precision=precision), horizon=horizon)
    if output is not None:
        save_policy(result.policy, output, model_name=model.name)
    state = "interrupted" if result.interrupted else ("converged" if result.converged else "budget spent")
    out.print(escape(model.summary()))
    out.print(f"{solver}: V(b0) in \\[{fmt_value(result.lower)}, {fmt_value(result.upper)}] ({state}) after "
              f"{result.seconds:.2f} s, {len(result.policy)} alpha vectors"
              + (f"; policy written to {output}" if output else ""))
    if as_json:
        print_json({"solver": solver, "lower": result.lower, "upper": result.upper,
                    "seconds": result.seconds, "alphas": len(result.policy)})


@app.command()
@user_errors
def simulate(
    file: Annotated[Path, typer.Argument(help="A POMDP in Cassandra's .pomdp format.")],
    policy: Annotated[Path, typer.Option(help="A policy from `armsearch solve` or APPL SARSOP.")],
    episodes: Annotated[int, typer.Option(min=1)] = 1000,
    seed: int = 0,
    horizon: Annotated[int | None, typer.Option(help="Steps per episode (default: until the "
                                                     "discounted tail is negligible).")] = None,
    as_json: JsonOption = False,
) -> None:
    """Simulate a policy; print the mean discounted return with a 95% interval."""
    from armsearch.pomdp.files import load_policy, read_model
    from armsearch.solvers.policy_value import monte_carlo

    model = read_model(file)
    alpha_policy = load_policy(policy, model)
    evaluation = monte_carlo(model, alpha_policy, episodes=episodes, horizon=horizon, seed=seed)
    out.print(escape(model.summary()))
    out.print(f"mean discounted return {evaluation.mean:.6g}, 95% interval \\[{evaluation.ci_low:.6g}, "
              f"{evaluation.ci_high:.6g}] over {evaluation.episodes} episodes of {evaluation.horizon} steps")
    if as_json:
        print_json({"mean": evaluation.mean, "ci": [evaluation.ci_low, evaluation.ci_high],
                    "episodes": evaluation.episodes, "horizon": evaluation.horizon, "seed": seed})
