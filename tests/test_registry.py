"""The planner registry: one table of the planners, their options, offline-policy use and standing."""

from __future__ import annotations

import inspect
import json
import pickle
from pathlib import Path

import pytest
from typer.testing import CliRunner

import armsearch
from armsearch import api
from armsearch.cli import evaluate_commands
from armsearch.cli.main import app
from armsearch.errors import ArmsearchError, ConfigurationError
from armsearch.evaluation.montecarlo import PlannerSpec, PolicySpec
from armsearch.evaluation.specs import POLICY_AWARE_PLANNERS, RegistryPolicySpec, planner_spec, uses_offline_policy
from armsearch.planners import PLANNER_NAMES, make_planner, needs_offline_policy
from armsearch.planners.heuristics import PLANNERS as HEURISTICS
from armsearch.planners.pomcp import PomcpError
from armsearch.planners.pouct import pomdp_py_available
from armsearch.planners.registry import REGISTRY, parse_spec, planner_entry
from armsearch.planners.rollout import RolloutPlanner
from armsearch.search.offline import ScenarioPolicy
from armsearch.search.structured import SearchModel

runner = CliRunner()
LOSERS = ("policy", "lookahead", "pomcp", "pouct")


@pytest.fixture(scope="module")
def search() -> SearchModel:
    return armsearch.load("seed-box")


@pytest.fixture(scope="module")
def policy(search: SearchModel) -> ScenarioPolicy:
    return armsearch.solve(search, "blind", budget=1)


def available(name: str) -> bool:
    return name != "pouct" or pomdp_py_available()


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_every_entry_builds_on_seed_box_with_its_defaults(name: str, search: SearchModel,
                                                          policy: ScenarioPolicy) -> None:
    if not available(name):
        pytest.skip("pouct needs pomdp_py: pip install armsearch[pomdp-py]")
    entry = REGISTRY[name]
    planner = make_planner(name, search, policy if entry.uses_policy else None)
    assert callable(planner.plan) and planner.name == name
    assert entry.summary and entry.standing and entry.verdict


def test_entries_list_their_constructors_options_and_defaults(search: SearchModel) -> None:
    from armsearch.planners.infogain import InformationLookaheadPlanner
    from armsearch.planners.lookahead import LookaheadPlanner
    from armsearch.planners.policy import PolicyPlanner
    from armsearch.planners.pomcp import PomcpPlanner
    from armsearch.planners.pouct import PouctPlanner

    classes = {"policy": PolicyPlanner, "lookahead": LookaheadPlanner, "rollout": RolloutPlanner,
               "infogain": InformationLookaheadPlanner, "pomcp": PomcpPlanner, "pouct": PouctPlanner, **HEURISTICS}
    assert set(classes) == set(REGISTRY)
    for name, cls in classes.items():
        parameters = {p.name: p.default for p in inspect.signature(cls).parameters.values()
                      if p.name not in ("self", "search", "policy")}
        assert {o.name: o.default for o in REGISTRY[name].options} == parameters, name


def test_names_and_offline_policy_agree_with_the_table(search: SearchModel, policy: ScenarioPolicy) -> None:
    assert tuple(REGISTRY) == PLANNER_NAMES
    assert PLANNER_NAMES[:6] == ("policy", "lookahead", "rollout", "infogain", "pomcp", "pouct")
    assert PLANNER_NAMES[6:] == tuple(HEURISTICS)
    assert [n for n in PLANNER_NAMES if needs_offline_policy(n)] == ["policy"]
    assert {"lookahead"} == POLICY_AWARE_PLANNERS
    assert not needs_offline_policy("nope") and needs_offline_policy("policy@lookahead=false")
    for name, entry in REGISTRY.items():
        assert needs_offline_policy(name) == entry.needs_policy == api.needs_policy(name)
        assert uses_offline_policy(name) == entry.uses_policy
        if not available(name):
            continue
        spec = planner_spec(name, policy)
        kind = PolicySpec if name == "policy" else RegistryPolicySpec if entry.uses_policy else PlannerSpec
        assert type(spec) is kind, name
        if not entry.needs_policy:
            assert isinstance(planner_spec(name), PlannerSpec)
    with pytest.raises(ArmsearchError, match="needs an offline policy"):
        make_planner("policy", search)


def test_a_bad_option_raises_a_configuration_error_naming_it(search: SearchModel) -> None:
    assert issubclass(ConfigurationError, ValueError) and issubclass(ConfigurationError, ArmsearchError)
    with pytest.raises(ConfigurationError, match=r"unknown option\(s\) depthh .*options: depth, width"):
        make_planner("lookahead", search, depthh=2)
    with pytest.raises(ConfigurationError, match=r"option depth must be int.*depth=3"):
        make_planner("lookahead", search, depth="2")
    with pytest.raises(ConfigurationError, match=r"option estimator must be 'tree' \| 'sampled'"):
        make_planner("rollout", search, estimator="exact")
    with pytest.raises(ConfigurationError, match="unknown option"):
        planner_spec("greedy", min_gain=0.1)
    with pytest.raises(ConfigurationError, match="wrong_penalty must be float"):
        planner_spec("rollout@wrong_penalty=ten")
    with pytest.raises(ConfigurationError, match="is not option=value"):
        parse_spec("rollout@10")
    with pytest.raises(ConfigurationError, match="option leaf takes a Python object"):
        parse_spec("lookahead@leaf=x")
    with pytest.raises(ConfigurationError, match="unknown planner 'nope'; choose one of"):
        planner_entry("nope")
    for error in (PomcpError, ConfigurationError, ValueError):  # the old type still catches it
        with pytest.raises(error, match=r"simulations must be at least 1.*give simulations"):
            make_planner("pomcp", search, simulations=0)


def test_specs_carry_typed_options(search: SearchModel) -> None:
    assert parse_spec("rollout@wrong_penalty=10@candidates=none") == ("rollout", {"wrong_penalty": 10.0,
                                                                                 "candidates": None})
    assert parse_spec("policy@lookahead=false") == ("policy", {"lookahead": False})
    spec = pickle.loads(pickle.dumps(planner_spec("rollout@wrong_penalty=10")))
    assert spec.name == "rollout@wrong_penalty=10"
    planner = spec.build(search)
    assert isinstance(planner, RolloutPlanner) and planner.wrong_penalty == 10.0
    assert armsearch.planner("rollout@wrong_penalty=10", search).wrong_penalty == 10.0


def test_planners_command_lists_every_entry_with_its_standing() -> None:
    result = runner.invoke(app, ["planners", "--json"])
    assert result.exit_code == 0, result.output
    listed = json.loads(result.stdout.strip().splitlines()[-1])["planners"]
    assert [p["name"] for p in listed] == list(PLANNER_NAMES)
    for row in listed:
        assert row["standing"] and row["summary"]
        assert (row["verdict"] == "loses to greedy") == (row["name"] in (*LOSERS, "index", "raster", "coarse-to-fine"))
        assert [o["name"] for o in row["options"]] == [o.name for o in REGISTRY[row["name"]].options]
    by_name = {p["name"]: p for p in listed}
    assert by_name["rollout"]["verdict"] == "beats greedy" and by_name["policy"]["offline_policy"] == "needs"
    assert all(by_name[n]["verdict"] == "loses to greedy" for n in LOSERS)
    text = " ".join(runner.invoke(app, ["planners"]).stdout.split())
    assert "rollout" in text and "loses to greedy" in text and "wrong_penalty: float | None = None" in text


def test_the_defaults_are_planners_that_do_not_lose_to_greedy() -> None:
    assert evaluate_commands.DEFAULT_PLANNERS == "rollout,infogain,greedy"  # pinned: changed from policy,lookahead,...
    for name in evaluate_commands.DEFAULT_PLANNERS.split(","):
        assert not REGISTRY[name].loses_to_greedy
    moving = armsearch.load("production-line")
    assert api.default_planner(moving) == "rollout" and not REGISTRY["rollout"].loses_to_greedy
    assert api.default_planner(armsearch.load("seed-box")) == "rollout"  # pinned: was policy, which loses


def test_run_uses_the_policy_it_is_given_and_rollout_otherwise(tmp_path: Path) -> None:
    plain = runner.invoke(app, ["run", "--seed", "3", "--json"])
    assert plain.exit_code == 0, plain.output
    assert "rollout" in plain.output
    policy = tmp_path / "policy.npz"
    assert runner.invoke(app, ["plan", "--solver", "blind", "--time", "1", "-o", str(policy)]).exit_code == 0
    given = runner.invoke(app, ["run", "--seed", "3", "--policy", str(policy), "--json"])
    assert given.exit_code == 0, given.output
    assert "policy" in given.output and "rollout" not in given.output


def test_pomdp_errors_re_exports_the_base_errors() -> None:
    from armsearch import errors
    from armsearch.pomdp import errors as pomdp_errors

    assert pomdp_errors.ArmsearchError is errors.ArmsearchError
    assert pomdp_errors.ConfigurationError is errors.ConfigurationError
    assert issubclass(pomdp_errors.ModelError, errors.ArmsearchError)
    for old in (pomdp_errors.ModelError, errors.ConfigurationError, ValueError):
        with pytest.raises(old):
            raise pomdp_errors.PlannerOptionError("x")


def test_evaluate_takes_a_planners_options_and_refuses_a_bad_one() -> None:
    args = ["evaluate", "--episodes", "6", "--seed", "0", "--json"]
    result = runner.invoke(app, [*args, "--planners", "greedy,rollout@wrong_penalty=10,rollout"])
    assert result.exit_code == 0, result.output
    planners = json.loads(result.stdout.strip().splitlines()[-1])["planners"]
    assert set(planners) == {"greedy", "rollout@wrong_penalty=10", "rollout"}
    bad = runner.invoke(app, [*args, "--planners", "rollout@bogus=1"])
    assert bad.exit_code == 2 and "bogus" in bad.output and "Traceback" not in bad.output
