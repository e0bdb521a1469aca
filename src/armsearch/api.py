"""The library front door: five calls from a scenario to a comparison of planners.

After POMDPs.jl's ``solve(solver, pomdp)`` and ``simulate(sim, pomdp, policy)``::

    import armsearch

    search = armsearch.load("seed-box")                          # the search model of a scenario
    policy = armsearch.solve(search, "sarsop", budget=10)        # its offline policy (10 s of SARSOP)
    greedy = armsearch.planner("greedy", search)                 # a registry planner
    run = armsearch.simulate(search, greedy, seed=7)             # one search: run.snapshots, run.correct, ...
    result = armsearch.evaluate(search, ["policy", "greedy"], episodes=200, seed=0, policy=policy)
    print(result.to_json()["planners"]["policy"]["snapshots_mean"])

Every call gives the numbers of the matching command for the same arguments: ``simulate`` those of
``armsearch run --json`` (:meth:`SearchRun.to_json`), ``evaluate`` those of ``armsearch evaluate --json``
(:meth:`Evaluation.to_json`); the command line (:mod:`armsearch.cli`) is a thin caller of this module.
The heavy modules are imported when a call needs them, so ``import armsearch`` stays quick.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from armsearch.pomdp.errors import ArmsearchError, ConfigurationError

if TYPE_CHECKING:
    from armsearch.evaluation.episode import Episode, Fault, Sensor, Step
    from armsearch.evaluation.metrics import EpisodeRecord, Interval, PlannerMetrics
    from armsearch.evaluation.montecarlo import EvaluationResult, PlannerSpecLike, ProgressCallback
    from armsearch.evaluation.sink import ResultSink
    from armsearch.planners.base import Planner
    from armsearch.search.offline import ScenarioPolicy
    from armsearch.search.scenario import Scenario
    from armsearch.search.structured import SearchModel
    from armsearch.solvers.base import Budget
    from armsearch.solvers.base import ProgressCallback as SolverProgress

#: Seconds of solver time when no budget is given (the command line's ``--time`` default).
DEFAULT_BUDGET_S = 20.0
#: The target gap upper - lower on V(b0) of a budget given in seconds.
DEFAULT_PRECISION = 1e-3
FORMULATIONS: tuple[str, ...] = ("auto", "camera-in-action", "camera-in-state")
#: The reference of the paired differences when it is evaluated: a baseline that needs no solver.
DEFAULT_REFERENCE = "greedy"
#: The default planner: the rollout over greedy (it needs no offline solve, and a moving object's offline
#: camera-in-state policy would be too large to solve).
ONLINE_PLANNER = "rollout"


# ---------------------------------------------------------------------------- load


def load(scenario: str | os.PathLike[str] | Scenario | SearchModel | None = None) -> SearchModel:
    """The :class:`~armsearch.search.structured.SearchModel` of a scenario.

    ``scenario`` is a built-in name (``"seed-box"``, ``"production-line"``, ``"coupler"``), the path of a
    scenario TOML file (an existing path wins over a built-in name), a parsed
    :class:`~armsearch.search.scenario.Scenario`, or a SearchModel (returned as it is); None gives the
    default scenario. An unknown name raises a ScenarioError that lists the built-in names.
    """
    from armsearch.search.scenario import Scenario, scenario_by_name_or_path
    from armsearch.search.structured import SearchModel

    if isinstance(scenario, SearchModel):
        return scenario
    if isinstance(scenario, Scenario):
        return SearchModel.from_scenario(scenario)
    if scenario is not None and not isinstance(scenario, str | os.PathLike):
        raise ArmsearchError(f"load() takes a scenario name, a TOML path, a Scenario or a SearchModel, not "
                             f"{type(scenario).__name__}")
    return SearchModel.from_scenario(scenario_by_name_or_path(scenario))


def default_planner(search: SearchModel) -> str:
    """The planner to use when none is named: :data:`ONLINE_PLANNER`, static or moving (``armsearch planners``
    lists each planner's standing against greedy)."""
    return ONLINE_PLANNER


def needs_policy(name: str) -> bool:
    """Whether the registry planner ``name`` cannot run without an offline policy."""
    from armsearch.planners import needs_offline_policy

    return needs_offline_policy(name)


# ---------------------------------------------------------------------------- solve


def as_budget(budget: Budget | float) -> Budget:
    """A solver :class:`~armsearch.solvers.base.Budget`; a number is seconds (at :data:`DEFAULT_PRECISION`)."""
    from armsearch.solvers.base import Budget

    result = budget if isinstance(budget, Budget) else Budget(time_s=float(budget), precision=DEFAULT_PRECISION)
    if not result.time_s > 0:
        raise ArmsearchError(f"the solver budget must be a positive number of seconds, got {result.time_s:g}")
    return result


def check_formulation(formulation: str, option: str = "formulation") -> Any:
    """``formulation`` if it is one of :data:`FORMULATIONS`, else a ConfigurationError naming ``option``."""
    if formulation not in FORMULATIONS:
        raise ConfigurationError(f"{option} {formulation!r} is not one of: {', '.join(FORMULATIONS)}")
    return formulation


def solve(search: SearchModel, solver: str = "sarsop", budget: Budget | float = DEFAULT_BUDGET_S, *,
          formulation: str = "auto", progress: SolverProgress | None = None, **solver_options: Any
          ) -> ScenarioPolicy:
    """Solve ``search`` offline; the :class:`~armsearch.search.offline.ScenarioPolicy` (alpha vectors, bounds).

    ``solver`` is a solver name (``sarsop``, ``pbvi``, ``perseus``, ``qmdp``, ``fib``, ``blind``),
    ``budget`` a Budget or seconds, ``formulation`` one of :data:`FORMULATIONS` (``auto``: the camera in
    the action when motion is free). ``progress`` sees the moving bounds; ``solver_options`` configure the
    solver. Save the policy with ``policy.save(path)``; ``planner("policy", search, path)`` reads it back.
    """
    from armsearch.search.offline import solve_scenario

    policy, _ = solve_scenario(search, solver, as_budget(budget), check_formulation(formulation),
                               progress=progress, **solver_options)
    return policy


def load_policy(policy: ScenarioPolicy | str | os.PathLike[str] | None, search: SearchModel
                ) -> ScenarioPolicy | None:
    """``policy`` itself, or the policy file (``.npz`` of ``armsearch plan``) read for ``search``'s scenario."""
    if policy is None or not isinstance(policy, str | os.PathLike):
        return policy
    from armsearch.search.offline import ScenarioPolicy

    return ScenarioPolicy.load(policy, search)


# ---------------------------------------------------------------------------- planner


def _make_planner(name: str, search: SearchModel, policy: ScenarioPolicy | str | os.PathLike[str] | None,
                  budget: Budget | float, formulation: str, progress: SolverProgress | None,
                  options: dict[str, Any]) -> Planner:
    from armsearch.planners import make_planner
    from armsearch.planners.registry import parse_spec, planner_entry

    planner_entry(name)  # an unknown name: a ConfigurationError listing the planners
    if "@" in name:  # rollout@wrong_penalty=10: options typed by the registry entry
        name, parsed = parse_spec(name)
        options = {**parsed, **options}
    offline = load_policy(policy, search)
    if offline is None and needs_policy(name):
        offline = solve(search, "sarsop", budget, formulation=formulation, progress=progress)
    return make_planner(name, search, offline, **options)


def planner(name: str, search: SearchModel, policy: ScenarioPolicy | str | os.PathLike[str] | None = None, *,
            budget: Budget | float = DEFAULT_BUDGET_S, formulation: str = "auto",
            progress: SolverProgress | None = None, **options: Any) -> Planner:
    """The registry planner ``name`` (:data:`armsearch.planners.PLANNER_NAMES`, or a spec such as
    ``"rollout@wrong_penalty=10"``) for ``search``; ``armsearch planners`` lists them with their options.

    ``policy`` is the offline policy (a ScenarioPolicy or its ``.npz`` file) of the planners that use it
    (``policy``; ``lookahead`` values its leaves with it). When the planner needs one and none is given,
    the scenario is solved first with SARSOP within ``budget`` (seconds or a Budget) in ``formulation``,
    ``progress`` seeing the bounds. ``options`` go to the planner's constructor.
    """
    return _make_planner(name, search, policy, budget, formulation, progress, options)


# ---------------------------------------------------------------------------- simulate


def _json_line(payload: dict[str, Any]) -> dict[str, Any]:
    """What the command line's ``--json`` prints: a non-finite top-level number as None."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in payload.items()}


@dataclass(frozen=True)
class SearchRun:
    """One simulated search. Its fields are those of ``armsearch run --json`` (:meth:`to_json`); ``episode``
    is the full :class:`~armsearch.evaluation.episode.Episode` (its steps and beliefs), ``search`` the model."""

    #: the search stopped on its own (not at the budget) with a block declared
    localized: bool
    #: the declared block ``[row, col]``, or ``"absent"`` / ``"gone"``
    declared: list[int] | str
    #: the true placement at the start: its blocks ``[[row, col], ...]``, or ``"absent"``
    truth: list[list[int]] | str
    correct: bool
    snapshots: int
    travel_m: float
    #: wall-clock seconds of the run
    seconds: float
    #: ``rule``, ``planner`` or ``budget``
    stopped_by: str
    faults: int
    #: the robot clock at the end of the run (the push included) and at the declaration
    robot_seconds: float
    localize_seconds: float
    gone: bool
    intercepted: bool | None
    success: bool
    final_truth: list[list[int]] | str
    reach: dict[str, Any] | None
    episode: Episode = field(repr=False, compare=False)
    search: SearchModel = field(repr=False, compare=False)

    @classmethod
    def of(cls, search: SearchModel, episode: Episode) -> SearchRun:
        """The run of ``episode`` (a result of :func:`armsearch.evaluation.episode.run_episode`)."""
        return cls(**episode.summary(search), episode=episode, search=search)

    def to_json(self) -> dict[str, Any]:
        """The object ``armsearch run --json`` prints for the same scenario, planner and seed."""
        return _json_line({f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("episode", "search")})

    def plot(self, path: str | os.PathLike[str]) -> Path:
        """Draw the belief maps, step by step, into the PNG ``path`` (folders created); returns the path."""
        from armsearch.evaluation.figures import save_search_png

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return save_search_png(self.search, self.episode, path)

    def animate(self, path: str | os.PathLike[str]) -> Path:
        """The belief maps as an animated GIF at ``path`` (folders created); returns the path."""
        from armsearch.evaluation.figures import save_search_gif

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return save_search_gif(self.search, self.episode, path)


def simulate(search: SearchModel, planner: Planner | str, seed: int = 0, sensor: Sensor | None = None, *,
             max_snapshots: int | None = None, on_step: Callable[[Step], None] | None = None,
             on_fault: Callable[[Fault], None] | None = None) -> SearchRun:
    """Run one search of ``search`` with ``planner`` (a Planner, or a registry name built by :func:`planner`).

    By default the observations come from the scenario's detection model (a ModelSensor) and the true
    placement is drawn from the prior with ``numpy.random.default_rng(seed)``, which then draws the
    detector noise, exactly as ``armsearch run --seed SEED`` does. ``sensor`` replaces that model (any
    :class:`~armsearch.evaluation.episode.Sensor` with a ``truth`` attribute; ``seed`` is then unused).
    ``max_snapshots`` overrides the scenario's budget; ``on_step`` and ``on_fault`` see each snapshot and
    skipped attempt as it happens.
    """
    import numpy as np

    from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth

    chosen = _make_planner(planner, search, None, DEFAULT_BUDGET_S, "auto", None, {}) if isinstance(planner, str) \
        else planner
    if sensor is None:
        rng = np.random.default_rng(seed)
        sensor = ModelSensor(search, sample_truth(search, rng), rng)
    episode = run_episode(search, chosen, sensor, max_snapshots=max_snapshots, on_step=on_step, on_fault=on_fault)
    return SearchRun.of(search, episode)


# ---------------------------------------------------------------------------- evaluate


def default_reference(names: Sequence[str]) -> str:
    """The planner the paired differences are taken against: :data:`DEFAULT_REFERENCE` if evaluated, else the
    first."""
    return DEFAULT_REFERENCE if DEFAULT_REFERENCE in names else names[0]


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _ci(interval: Interval) -> list[float | None]:
    return [_finite(interval.low), _finite(interval.high)]


def bound_ratio(mean: float, bound: float | None) -> float | None:
    """``mean / bound`` (mean snapshots over the information-theoretic lower bound); None without a positive
    bound."""
    if bound is None or not math.isfinite(bound) or bound <= 0:
        return None
    return mean / bound


def _controlled(intervals: dict[str, Interval], metric: str = "snapshots") -> dict[str, Any] | None:
    """A controlled (luck-removed) estimate as ``{"mean", "ci"}``, or None when none was made."""
    interval = intervals.get(metric)
    return None if interval is None else {"mean": _finite(interval.mean), "ci": _ci(interval)}


def _versus(m: PlannerMetrics, metric: str) -> dict[str, Any] | None:
    """A paired difference against the reference as ``{"mean", "ci", "controlled"}``, None for the reference."""
    versus = m.versus.get(metric)
    if versus is None or not math.isfinite(versus.mean):
        return None
    return {"mean": _finite(versus.mean), "ci": _ci(versus), "controlled": _controlled(m.versus_controlled, metric)}


def evaluation_summary(metrics: Sequence[PlannerMetrics], reference: str, lower_bound: float | None,
                       run_id: int | None, seed: int, episodes: int, **extra: Any) -> dict[str, Any]:
    """The JSON object of ``armsearch evaluate`` and ``armsearch report`` (NaN and infinities as None):
    per planner its estimates with 95 % intervals, then the run's fields and ``extra``."""
    planners: dict[str, Any] = {}
    for m in metrics:
        versus = m.versus.get("snapshots")
        planners[m.planner] = {
            "episodes": m.episodes,
            "snapshots_mean": _finite(m.snapshots.mean), "snapshots_ci": _ci(m.snapshots),
            "success_rate": _finite(m.success.mean), "success_ci": _ci(m.success),
            "wrong_rate": _finite(m.wrong.mean), "wrong_declarations": m.wrong_declarations,
            "budget_hits": m.budget_hits,
            "travel_m_mean": _finite(m.travel_m.mean), "travel_m_ci": _ci(m.travel_m),
            "decision_ms_median": _finite(m.decision_ms_median), "decision_ms_p95": _finite(m.decision_ms_p95),
            "decisions": m.decisions,
            "lower_bound_ratio": _finite(bound_ratio(m.snapshots.mean, lower_bound)),
            "snapshots_vs_reference": None if versus is None else
            {"mean": _finite(versus.mean), "ci": _ci(versus), "controlled": _controlled(m.versus_controlled)},
            "snapshots_controlled": _controlled(m.controlled),
            "success_controlled": _controlled(m.controlled, "success"),
            "robot_seconds_mean": _finite(m.robot_seconds.mean), "robot_seconds_ci": _ci(m.robot_seconds),
            "robot_seconds_controlled": _controlled(m.controlled, "robot_seconds"),
            "robot_seconds_vs_reference": _versus(m, "robot_seconds"),
            "gone_rate": _finite(m.gone.mean),
        }
    return _json_line({"planners": planners, "lower_bound_snapshots": _finite(lower_bound), "reference": reference,
                       "run_id": run_id, "seed": seed, "episodes": episodes, **extra})


@dataclass
class Evaluation:
    """The planners compared on the same simulated searches (common random numbers).

    ``result`` holds every episode record, ``metrics`` the per-planner estimates with paired differences
    against ``reference``; :meth:`to_json` is what ``armsearch evaluate --json`` prints, :meth:`plot` draws
    the figures. ``database`` is the results file the run was stored in, ``plots`` the folder last plotted to.
    """

    result: EvaluationResult
    reference: str
    metrics: list[PlannerMetrics]
    database: str | None = None
    plots: str | None = None

    @property
    def records(self) -> list[EpisodeRecord]:
        """Every episode record, by planner (in the order given) then episode."""
        return self.result.records

    @property
    def seconds(self) -> float:
        return self.result.seconds

    @property
    def run_id(self) -> int | None:
        """The run's id in the results store (None: not stored)."""
        return self.result.run_id

    @property
    def lower_bound(self) -> float | None:
        """The information-theoretic lower bound on the expected snapshots (None for a moving object)."""
        return self.result.lower_bound

    def metrics_of(self, planner: str) -> PlannerMetrics:
        """The metrics of one evaluated planner."""
        for m in self.metrics:
            if m.planner == planner:
                return m
        raise ArmsearchError(f"no planner {planner!r} in this evaluation; planners: "
                             f"{', '.join(m.planner for m in self.metrics)}")

    def to_json(self) -> dict[str, Any]:
        """The object ``armsearch evaluate --json`` prints as its last line for the same arguments."""
        r = self.result
        return evaluation_summary(self.metrics, self.reference, r.lower_bound, r.run_id, r.seed, r.episodes,
                                  scenario=r.scenario_name, seconds=r.seconds, bound_confidence=r.bound_confidence,
                                  max_snapshots=r.max_snapshots, database=self.database, plots=self.plots)

    def plot(self, folder: str | os.PathLike[str]) -> list[Path]:
        """Write the snapshot CDF, success-by-budget and travel figures (PNG) into ``folder``; their paths."""
        from armsearch.evaluation.metric_plots import save_evaluation_plots

        paths = save_evaluation_plots(self.records, folder)
        self.plots = str(folder)
        return paths


def _planner_names(planners: str | Sequence[str | PlannerSpecLike]) -> list[str | PlannerSpecLike]:
    items = [p.strip() for p in planners.split(",") if p.strip()] if isinstance(planners, str) else list(planners)
    if not items:
        raise ArmsearchError("no planners to evaluate")
    return items


def evaluate(search: SearchModel, planners: str | Sequence[str | PlannerSpecLike], episodes: int = 1000,
             seed: int = 0, *, policy: ScenarioPolicy | str | os.PathLike[str] | None = None,
             budget: Budget | float = DEFAULT_BUDGET_S, formulation: str = "auto", reference: str | None = None,
             workers: int = 1, scheduler: str | Any | None = None, max_snapshots: int | None = None,
             store: ResultSink | str | os.PathLike[str] | None = None, progress: ProgressCallback | None = None,
             solve_progress: SolverProgress | None = None) -> Evaluation:
    """Compare ``planners`` on episodes ``0 .. episodes - 1`` of ``search`` with common random numbers.

    ``planners`` are registry names (a list, or one comma-separated string) or planner specs
    (:class:`~armsearch.evaluation.montecarlo.PlannerSpec`). ``policy`` (a ScenarioPolicy or its file) is
    given to the planners that use it; without it, the scenario is solved first with SARSOP within
    ``budget`` when a listed planner needs one. ``reference``: the planner of the paired differences
    (default: :func:`default_reference`). ``workers > 1`` runs a local process pool, ``scheduler`` (an
    address or a ``distributed.Client``) a Dask cluster: the numbers are the same. ``store`` (a
    :class:`~armsearch.evaluation.sink.ResultSink`, or the path of an SQLite results file) receives the run
    chunk by chunk; ``progress(done, total)`` counts planner-episodes, ``solve_progress`` sees the solver.
    """
    from armsearch.evaluation.montecarlo import evaluate_planners
    from armsearch.evaluation.specs import planner_spec
    from armsearch.evaluation.store import ResultStore

    items = _planner_names(planners)
    names = [item if isinstance(item, str) else item.name for item in items]
    reference = default_reference(names) if reference is None else reference
    if reference not in names:
        raise ArmsearchError(f"reference {reference!r} is not among the evaluated planners: {', '.join(names)}")
    offline = load_policy(policy, search)
    if offline is None and any(isinstance(item, str) and needs_policy(item) for item in items):
        offline = solve(search, "sarsop", budget, formulation=formulation, progress=solve_progress)
    specs = [planner_spec(item, offline) if isinstance(item, str) else item for item in items]
    own = isinstance(store, str | os.PathLike)
    sink: Any = ResultStore(store) if own else store  # type: ignore[arg-type]
    try:
        result = evaluate_planners(search, specs, episodes, seed, workers=workers, scheduler=scheduler,
                                   progress=progress, max_snapshots=max_snapshots, store=sink)
    finally:
        if own:
            sink.close()
    path = getattr(sink, "path", None)
    return Evaluation(result, reference, result.metrics(reference), None if path is None else str(path))


__all__ = ["Evaluation", "SearchRun", "evaluate", "load", "planner", "simulate", "solve"]
