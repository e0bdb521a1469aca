"""Moving targets: the drift model, its tabular forms, the robot clock, "gone" and the push."""

from __future__ import annotations

import itertools
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.evaluation.montecarlo import run_crn_episode
from armsearch.planners import make_planner
from armsearch.pomdp.cassandra import read_pomdp
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.pomdpx import read_pomdpx
from armsearch.search import SearchModel, camera_in_action, camera_in_state, default_scenario, scenario_from_dict
from armsearch.search.export import export_scenario
from armsearch.search.footprints import build_placements
from armsearch.search.interception import contact_delays, plan_reach, success_probability
from armsearch.search.lattice import Lattice
from armsearch.search.motion import Motion
from armsearch.search.scenario import ScenarioError, builtin_scenario, parse_scenario
from armsearch.search.structured import HOME
from armsearch.search.values import horizon_value
from armsearch.solvers.tree import finite_horizon_value


def moving(**changes: Any) -> SearchModel:
    """A small drifting scenario: a 1x1 object on 2 x 4 blocks, two zooms, two hidden speeds."""
    data = default_scenario().model_dump(exclude_none=True)
    data["lattice"] = {"rows": 2, "cols": 4, "block_m": 0.05}
    data["object"] = {"size_blocks": [1, 1], "orientations": [0], "absent_probability": 0.1}
    data["zoom"] = [z for z in data["zoom"] if z["level"] in (1, 2)]
    data["detection"]["curve"] = {k: v for k, v in data["detection"]["curve"].items() if int(k) in (1, 2)}
    data["reward"] = {"kind": "declare", "correct": 0.0, "wrong": -20.0}
    data["costs"] = {"snapshot": 0.5, "time_per_s": 1.0}
    data["timing"] = {"camera_speed_m_s": 0.5, "decision_s": 0.05}
    data["motion"] = {"kind": "drift", "axis": "cols", "speeds_m_s": [0.02, 0.06], "slip": 0.1, "resolution": 2}
    for key, value in changes.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return SearchModel.from_scenario(scenario_from_dict(data))


def motions() -> list[Motion]:
    placements = build_placements(Lattice(3, 5, 0.05), (2, 1), (0, 90))
    return [Motion.drift(placements, axis=axis, speeds_m_s=[0.02, 0.05], speed_probabilities=[0.3, 0.7],
                         slip=slip, resolution=resolution)
            for axis in ("cols", "rows") for slip in (0.0, 0.1) for resolution in (1, 3)]


MOTIONS = motions()


# ---------------------------------------------------------------------------- the drift


@settings(max_examples=60, deadline=None)
@given(index=st.integers(0, len(MOTIONS) - 1), seed=st.integers(0, 2**31),
       seconds=st.lists(st.floats(0.0, 12.0), min_size=1, max_size=4))
def test_prediction_is_the_transition_matrix_and_keeps_the_mass(index: int, seed: int, seconds: list[float]) -> None:
    motion = MOTIONS[index]
    rng = np.random.default_rng(seed)
    beliefs = rng.dirichlet(np.full(motion.n_hypotheses, 0.3), size=len(seconds))
    predicted = motion.predict(beliefs, np.array(seconds))
    for b, p, s in zip(beliefs, predicted, seconds, strict=True):
        assert np.allclose(p, b @ motion.transition_matrix(s), atol=1e-12)
    assert np.all(predicted >= 0) and np.allclose(predicted.sum(axis=1), 1.0, atol=1e-12)
    gone, absent = motion.gone_index, motion.absent_index
    assert np.all(predicted[:, gone] >= beliefs[:, gone] - 1e-15)  # gone is absorbing
    assert np.array_equal(predicted[:, absent], beliefs[:, absent])  # absent stays absent
    # mass past the downstream edge is exactly what "gone" gained
    assert np.allclose(predicted[:, gone] - beliefs[:, gone],
                       beliefs[:, : motion.n_live].sum(axis=1) - predicted[:, : motion.n_live].sum(axis=1), atol=1e-12)
    table = rng.random((len(seconds), motion.n_hypotheses))
    pulled = motion.pull_back(table, np.array(seconds))  # the adjoint: predict(b) . t == b . pull_back(t)
    assert np.allclose((predicted * table).sum(axis=1), (beliefs * pulled).sum(axis=1), atol=1e-12)


def test_the_object_advances_by_speed_times_time() -> None:
    placements = build_placements(Lattice(2, 12, 0.05), (1, 1), (0,))
    motion = Motion.drift(placements, axis="cols", speeds_m_s=[0.05], resolution=4)
    start = int(np.flatnonzero(motion.placement == placements.index(0, 1, 0))[0])  # column 1, first phase
    belief = np.zeros(motion.n_hypotheses)
    belief[start] = 1.0
    for seconds in (0.0, 0.4, 1.0, 2.5):
        moved = motion.predict(belief, seconds)
        live = np.flatnonzero(moved[: motion.n_live] > 0)
        mean = float(moved[live] @ motion.along_blocks(live))
        assert mean == pytest.approx(float(motion.along_blocks(np.array([start]))[0]) + 0.05 * seconds / 0.05,
                                     abs=1e-9)
    assert motion.predict(belief, 60.0)[motion.gone_index] == pytest.approx(1.0)  # long gone


def test_sampling_follows_the_transition_matrix() -> None:
    motion = MOTIONS[-1]
    rng = np.random.default_rng(4)
    n = 40_000
    for h in (3, 17, motion.n_live - 1):
        row = motion.transition_matrix(1.3).toarray()[h]
        draws = motion.sample(np.full(n, h), 1.3, rng.random(n))
        frequencies = np.bincount(draws, minlength=motion.n_hypotheses) / n
        assert np.all(np.abs(frequencies - row) <= 4.5 * np.sqrt(row * (1 - row) / n) + 1e-12)
    assert motion.sample(motion.absent_index, 5.0, 0.3) == motion.absent_index


def test_a_static_motion_changes_nothing() -> None:
    search = SearchModel.from_scenario(default_scenario())
    b = search.prior
    assert search.predict(b, 5.0) is b
    assert search.gone_index is None and search.n_hypotheses == search.placements.n_placements + 1
    assert search.hypothesis_names[:-1] == search.placements.names[:-1]


# ---------------------------------------------------------------------------- scenario files


def drift_toml(**motion: Any) -> str:
    text = default_scenario().to_toml()
    lines = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in motion.items())
    return text + f"\n[motion]\n{lines}\n"


def test_motion_tables_are_validated_with_the_key_and_the_fix() -> None:
    with pytest.raises(ScenarioError, match=r"motion.speeds_m_s: required"):
        parse_scenario(drift_toml(kind="drift"))
    with pytest.raises(ScenarioError, match=r"motion.speed_probabilities: they sum to 0.9"):
        parse_scenario(drift_toml(kind="drift", speeds_m_s=[0.01, 0.02], speed_probabilities=[0.5, 0.4]))
    with pytest.raises(ScenarioError, match=r"motion.speed_probabilities: 1 values for 2 speeds"):
        parse_scenario(drift_toml(kind="drift", speeds_m_s=[0.01, 0.02], speed_probabilities=[1.0]))
    with pytest.raises(ScenarioError, match=r'motion.slip: applies to kind = "drift" only'):
        parse_scenario(drift_toml(kind="static", slip=0.1))
    with pytest.raises(ScenarioError, match=r"motion.axis"):
        parse_scenario(drift_toml(kind="drift", axis="diagonal", speeds_m_s=[0.01]))
    with pytest.raises(ScenarioError, match=r"timing.camera_speed_m_s"):
        parse_scenario(default_scenario().to_toml() + "\n[timing]\ncamera_speed_m_s = 0.0\n")


@pytest.mark.parametrize("name", ["production-line", "coupler"])
def test_built_in_moving_scenarios_round_trip_and_build(name: str) -> None:
    scenario = builtin_scenario(name)
    assert parse_scenario(scenario.to_toml()) == scenario
    search = SearchModel.from_scenario(scenario)
    assert not search.is_static and search.timing.given and search.time_cost_per_s > 0
    assert search.prior.sum() == pytest.approx(1.0) and search.prior[search.gone_index] == 0.0
    assert np.all(search.interval_s(HOME) > search.timing.settle_s)


# ---------------------------------------------------------------------------- the tabular forms


@pytest.mark.parametrize("kind", ["declare", "mode"])
@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_structured_and_camera_in_state_agree_with_motion(kind: str, horizon: int) -> None:
    search = moving(reward={"kind": kind})
    tab = camera_in_state(search)
    assert finite_horizon_value(tab.pomdp, tab.pomdp.initial_belief, horizon) == pytest.approx(
        horizon_value(search, search.prior, horizon), abs=1e-9)
    rng = np.random.default_rng(horizon)
    belief = rng.dirichlet(np.ones(search.n_hypotheses))
    pose = int(rng.integers(0, search.n_viewpoints))
    assert finite_horizon_value(tab.pomdp, tab.lift(belief, pose), 2) == pytest.approx(
        horizon_value(search, belief, 2, pose), abs=1e-9)


def test_camera_in_action_times_every_snapshot_alike_when_told_to() -> None:
    search = moving()
    with pytest.raises(ModelError, match="camera_in_state"):
        camera_in_action(search)
    tab = camera_in_action(search, interval_s=0.8)
    for horizon in (1, 2, 3):
        assert finite_horizon_value(tab.pomdp, tab.pomdp.initial_belief, horizon) == pytest.approx(
            horizon_value(search, search.prior, horizon, interval_s=0.8), abs=1e-9)


def test_the_tabular_transitions_are_the_drift_over_each_interval() -> None:
    search = moving()
    tab = camera_in_state(search)
    n_h = search.n_hypotheses
    v, pose = 3, 5
    block = tab.pomdp.transitions[v][(pose + 1) * n_h:(pose + 2) * n_h, (v + 1) * n_h:(v + 2) * n_h].toarray()
    interval = float(search.interval_s(pose)[v])
    assert np.allclose(block, search.motion.transition_matrix(interval).toarray(), atol=1e-12)
    assert interval == pytest.approx(search.timing.lag_s + 0.05 + search.travel_m(pose, v) / 0.5 + 0.2)


@pytest.mark.parametrize("file_format", ["pomdp", "pomdpx"])
def test_exported_files_of_a_moving_target_keep_the_values(tmp_path: Path, file_format: str) -> None:
    search = moving(motion={"speeds_m_s": [0.01, 0.03]})
    tab = camera_in_state(search)
    path = tmp_path / f"moving.{file_format}"
    export_scenario(search, path, file_format)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the writer's rounding is renormalised on reading
        model = read_pomdp(path) if file_format == "pomdp" else read_pomdpx(path)
    assert any((t != sp.identity(t.shape[0])).nnz for t in model.transitions)  # the drift is in the file
    for horizon in (1, 3):
        assert finite_horizon_value(model, model.initial_belief, horizon) == pytest.approx(
            finite_horizon_value(tab.pomdp, tab.pomdp.initial_belief, horizon), abs=1e-6)


def test_a_model_too_large_for_its_tables_is_refused_before_building() -> None:
    search = SearchModel.from_scenario(builtin_scenario("production-line"))
    with pytest.raises(ModelError, match=r"entries .limit"):
        camera_in_state(search)
    narrow = moving(lattice={"rows": 2, "cols": 40})  # small dense tables, many drift entries
    with pytest.raises(ModelError, match="transition entries"):
        camera_in_state(narrow)


# ---------------------------------------------------------------------------- episodes


def test_the_robot_clock_runs_through_the_episode() -> None:
    search = moving()
    rng = np.random.default_rng(3)
    truth = sample_truth(search, rng)
    episode = run_episode(search, make_planner("greedy", search), ModelSensor(search, truth, rng), truth)
    times = [s.picture_s for s in episode.steps]
    assert all(b > a for a, b in itertools.pairwise(times))
    for previous, step in zip([None, *episode.steps[:-1]], episode.steps, strict=True):
        pose = HOME if previous is None else previous.viewpoint
        assert step.interval_s == pytest.approx(float(search.interval_s(pose)[step.viewpoint]))
    assert episode.localize_seconds >= times[-1] and episode.robot_seconds >= episode.localize_seconds


def test_an_object_that_leaves_ends_the_search_as_gone_never_as_a_wrong_localization() -> None:
    # fast belt, no false alarms: the object leaves, and the search says so
    search = moving(motion={"speeds_m_s": [0.2], "slip": 0.0}, detection={"false_alarm": 0.0},
                    object={"absent_probability": 0.0})
    planner = make_planner("flow-sweep", search)
    gone = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        if episode.gone:
            gone += 1
            assert not episode.success
            if not (episode.intercepted is False and episode.reach is not None):  # not a push that came too late
                assert episode.declaration.target == "gone" and not episode.localized
        if isinstance(episode.declaration.target, tuple) and episode.success:
            assert episode.intercepted
    assert gone >= 5


def test_the_push_meets_a_static_object_at_the_declared_block() -> None:
    search = SearchModel.from_scenario(default_scenario())
    belief = search.prior.copy()
    plan = plan_reach(search, belief, 9, np.array([0.1, 0.1, 0.1]), 2.0, 2.5)
    assert plan.target_m == pytest.approx(search.lattice.centre_m(9))
    assert plan.contact_s == plan.arrive_s > 2.5 and plan.speed_m_s == 0.0
    covers = search.hypothesis_blocks[:, [9]].toarray().ravel() > 0
    assert np.array_equal(contact_delays(search, plan.target_m) == 0.0, covers)  # touched iff the block is right


def test_the_push_on_a_moving_object_waits_on_its_path() -> None:
    search = moving(motion={"speeds_m_s": [0.05], "slip": 0.0})
    block = search.lattice.index(0, 1)
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    belief = np.where(covers, 1.0, 0.0)
    belief /= belief.sum()
    plan = plan_reach(search, belief, block, np.array([0.075, 0.025, 0.1]), 0.0, 0.5)
    centre = np.array(search.lattice.centre_m(block))
    assert plan.target_m[1] == pytest.approx(centre[1])  # on the object's line of travel
    assert plan.target_m[0] > centre[0]  # ahead of where it was seen
    assert plan.contact_s >= plan.arrive_s > 0.5
    assert success_probability(search, belief, block, plan, 0.0) == pytest.approx(plan.probability)
    assert plan.probability == pytest.approx(1.0)  # one known speed, no slip: it cannot be missed
    delays = contact_delays(search, plan.target_m)
    live = np.flatnonzero(search.motion.placement >= 0)
    rear = search.motion.along_blocks(live) - 0.5
    assert np.all(np.isinf(delays[live][rear > plan.target_m[0] / 0.05 - 0.5]))  # what has passed is missed
    assert np.isinf(delays[search.absent_index]) and np.isinf(delays[search.gone_index])


def test_the_model_world_touches_the_object_when_the_plan_says_it_will() -> None:
    search = moving(motion={"speeds_m_s": [0.02, 0.04]})
    block = search.lattice.index(1, 1)
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    belief = np.where(covers, search.prior, 0.0)
    belief /= belief.sum()
    plan = plan_reach(search, belief, block, np.array([0.1, 0.05, 0.1]), 1.0, 1.2)
    rng = np.random.default_rng(0)
    touched = []
    for _ in range(2000):
        truth = int(rng.choice(search.n_hypotheses, p=belief))
        sensor = ModelSensor(search, truth, rng)
        sensor.picture_s = 1.0
        contact = sensor.reach(plan)
        touched.append(contact.touched)
        assert contact.at_s >= plan.arrive_s
    p = plan.probability
    assert abs(np.mean(touched) - p) <= 4.5 * math.sqrt(p * (1 - p) / 2000) + 1e-9


@pytest.mark.slow
def test_rao_blackwellized_success_and_luck_are_unbiased_with_motion() -> None:
    """The model world moves with the planner's own model: the success probability estimates the success
    rate, and the luck has mean zero (both checked within 4.5 standard errors)."""
    search = moving(motion={"speeds_m_s": [0.01, 0.03]})
    planner = make_planner("greedy", search)
    records = [run_crn_episode(search, "greedy", planner, 7, e) for e in range(1500)]
    counted = np.array([r.success for r in records], dtype=float)
    estimated = np.array([r.success_estimate for r in records])
    difference = counted - estimated
    assert abs(difference.mean()) <= 4.5 * difference.std(ddof=1) / math.sqrt(len(records))
    luck = np.array([r.luck for r in records])
    assert np.all(np.abs(luck.mean(axis=0)) <= 4.5 * luck.std(axis=0, ddof=1) / math.sqrt(len(records)) + 1e-12)
    assert 0.3 < counted.mean() < 0.95  # both outcomes are common: the check has something to check
