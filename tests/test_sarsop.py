"""The SARSOP-style solver and the sawtooth upper bound: valid bounds, anytime behaviour, reference values."""

from __future__ import annotations

import itertools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.pomdp.cassandra import read_pomdp
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import tiger
from armsearch.search import SearchModel, camera_in_action, default_scenario
from armsearch.solvers import sarsop
from armsearch.solvers import sawtooth as upper_bound
from armsearch.solvers.base import Budget, Progress
from armsearch.solvers.exact import ExactValueIteration
from armsearch.solvers.pbvi import PerseusSolver
from armsearch.solvers.policy_value import exact_policy_value, monte_carlo
from armsearch.solvers.qmdp_fib_blind import blind_policy, blind_values, fib_values
from armsearch.solvers.sarsop import SARSOPSolver
from armsearch.solvers.sawtooth import SawtoothUpperBound, fib_corners
from strategies import random_models

BENCHMARKS = Path(__file__).resolve().parents[1].parent / "shared" / "benchmarks" / "pomdp"


def _brute_sawtooth(bound: SawtoothUpperBound, beliefs: np.ndarray) -> np.ndarray:
    points, values = bound.points
    out = []
    for b in beliefs:
        best = bound.corners @ b
        for point, value in zip(points, values, strict=True):
            support = point > 0
            ratio = np.min(b[support] / point[support])
            best = min(best, bound.corners @ b + ratio * (value - bound.corners @ point))
        out.append(best)
    return np.array(out)


def _random_beliefs(rng: np.random.Generator, count: int, n_states: int) -> np.ndarray:
    beliefs = rng.random((count, n_states)) * (rng.random((count, n_states)) < 0.7)
    beliefs[beliefs.sum(axis=1) == 0, 0] = 1.0
    return beliefs / beliefs.sum(axis=1, keepdims=True)


def _finite_horizon_value(model: TabularPOMDP, horizon: int) -> float:
    """Exact V_h(b0) by enumerating the belief tree; |V* - V_h| <= gamma^h max|R| / (1 - gamma)."""
    def value(belief: np.ndarray, steps: int) -> float:
        if steps == 0:
            return 0.0
        best = -math.inf
        immediate = model.immediate_rewards(belief)[0]  # R(b, a), belief-dependent for a rho-POMDP
        for a, t in enumerate(model.transitions):
            joint = (t.T @ belief)[:, None] * model.observation_probs[a]
            total = float(immediate[a])
            for z in range(model.n_observations):
                p = joint[:, z].sum()
                if p > 1e-300:
                    total += model.discount * p * value(joint[:, z] / p, steps - 1)
            best = max(best, total)
        return best

    return value(model.initial_belief, horizon)


# ---------------------------------------------------------------------- the sawtooth upper bound
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.booleans())
def test_sawtooth_values_match_the_definition(seed: int, n_states: int, dense: bool) -> None:
    rng = np.random.default_rng(seed)
    with pytest.MonkeyPatch.context() as patch:
        if dense:  # every pair at once instead of the branch and bound
            patch.setattr(upper_bound, "DENSE_SURVIVAL", -1.0)
            patch.setattr(upper_bound, "DENSE_RECHECK", 10**9)
        bound = SawtoothUpperBound(rng.normal(10.0, 2.0, n_states))
        for belief in _random_beliefs(rng, int(rng.integers(0, 25)), n_states):
            bound.update(belief, bound.value(belief) - 3.0 * rng.random())
        queries = _random_beliefs(rng, 12, n_states)
        np.testing.assert_allclose(bound.values(queries), _brute_sawtooth(bound, queries), atol=1e-9)
        np.testing.assert_allclose([bound.value(q) for q in queries], bound.values(queries), atol=1e-12)


def test_sawtooth_update_only_lowers_and_corners_take_corner_beliefs() -> None:
    bound = SawtoothUpperBound(np.array([10.0, 20.0]))
    middle = np.array([0.5, 0.5])
    assert bound.value(middle) == pytest.approx(15.0)
    assert not bound.update(middle, 16.0)  # would raise the bound: refused
    assert bound.n_points == 0
    assert bound.update(middle, 12.0)
    assert bound.value(middle) == pytest.approx(12.0)
    assert bound.value(np.array([0.75, 0.25])) == pytest.approx(12.5 - 1.5)  # 12.5 + 0.5 * (12 - 15)
    assert bound.update(np.array([0.0, 1.0]), 16.0)
    assert bound.corners[1] == 16.0 and bound.n_points == 1
    assert bound.value(middle) == pytest.approx(12.0)
    assert bound.update(np.array([0.0, 1.0]), 14.0)  # now the corners alone give 12 at the middle
    assert bound.n_points == 0 and bound.value(middle) == pytest.approx(12.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sawtooth_prune_keeps_the_bound_at_stored_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    bound = SawtoothUpperBound(rng.normal(10.0, 2.0, 4))
    for belief in _random_beliefs(rng, 30, 4):
        bound.update(belief, bound.value(belief) - rng.random())
    points, values = bound.points
    before = bound.values(points)
    bound.prune()
    assert bound.n_points <= len(points)
    after = bound.values(points)
    np.testing.assert_array_less(after, values + 1e-9)  # every stored fact still holds
    np.testing.assert_allclose(after, before, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6), st.booleans())
def test_sawtooth_values_since_a_stamp_bring_old_values_up_to_date(seed: int, n_states: int, prune: bool) -> None:
    rng = np.random.default_rng(seed)
    bound = SawtoothUpperBound(rng.normal(10.0, 2.0, n_states))
    for belief in _random_beliefs(rng, 10, n_states):  # corner beliefs among them lower the corners
        bound.update(belief, bound.value(belief) - rng.random())
    queries = _random_beliefs(rng, 15, n_states)
    stamp, version, old = bound.stamp, bound.version, bound.values(queries)
    for belief in _random_beliefs(rng, int(rng.integers(0, 12)), n_states):
        belief = belief if belief.max() < 1.0 else np.full(n_states, 1.0 / n_states)  # keep the corners
        bound.update(belief, bound.value(belief) - rng.random())
    assert bound.version == version  # only corner updates change it
    if prune:
        bound.prune()
    fresh = bound.values(queries)
    since = bound.values_since(queries, stamp, old)
    assert np.all(since <= old + 1e-12)  # never above what was known
    np.testing.assert_array_less(since, fresh + 1e-9)  # at least as tight as a fresh evaluation
    if not prune:
        np.testing.assert_allclose(since, fresh, atol=1e-9)
    np.testing.assert_allclose(bound.values_since(queries, bound.stamp, old), old, atol=1e-12)  # nothing new


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=5, max_actions=3, max_observations=3))
def test_fib_corners_are_the_fast_informed_bound(model: TabularPOMDP) -> None:
    np.testing.assert_allclose(fib_corners(model), fib_values(model).max(axis=0), rtol=1e-7, atol=1e-7)


def test_belief_keys_are_relative_and_keep_supports_apart() -> None:
    key = sarsop._belief_key
    near_face = np.array([1e-14, 0.75, 0.25 - 1e-14])
    nearer = np.array([1e-15, 0.75, 0.25 - 1e-15])
    assert key(near_face) != key(nearer)  # a trial towards the face must not loop on one node
    assert key(np.array([0.0, 0.5, 0.5])) != key(np.array([1e-300, 0.5, 0.5]))
    assert key(np.array([0.2, 0.8])) == key(np.array([0.2, 0.8]) * (1 + 1e-13))


def test_sawtooth_backup_value_is_an_upper_bound_on_tiger() -> None:
    model = tiger()
    bound = SawtoothUpperBound.from_fib(model)
    np.testing.assert_allclose(bound.corners, fib_values(model).max(axis=0))
    value, q = bound.backup_value(model, model.initial_belief)
    assert q.shape == (3,) and value == q.max()
    assert 19.3711 - 1e-6 <= value <= bound.value(model.initial_belief) + 1e-9


# ---------------------------------------------------------------------- the solver
def test_tiger_converges_to_the_reference_bracket() -> None:
    result = SARSOPSolver().solve(tiger(), Budget(time_s=10.0, precision=1e-3))
    assert result.converged and not result.interrupted
    assert result.lower <= 19.3721 + 1e-6 and result.upper >= 19.3711 - 1e-6
    assert abs(result.lower - 19.3711) <= 1e-3
    assert result.upper - result.lower <= 1e-3
    assert result.lower == pytest.approx(result.policy.value(tiger().initial_belief), abs=1e-12)
    assert result.policy.action(np.array([0.5, 0.5])) == 0  # listen


def test_refuses_undiscounted_models() -> None:
    model = tiger(discount=1.0)
    with pytest.raises(Exception, match="discount"):
        SARSOPSolver().solve(model, Budget(time_s=1.0))


def test_rejects_bad_configuration() -> None:
    with pytest.raises(ValueError, match="kappa"):
        SARSOPSolver(kappa=1.5)
    with pytest.raises(ValueError, match="max_depth"):
        SARSOPSolver(max_depth=0)
    with pytest.raises(ValueError, match="policy_fraction"):
        SARSOPSolver(policy_fraction=1.0)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=3, discount=0.5))
def test_bounds_are_valid_and_bracket_the_exact_value(model: TabularPOMDP) -> None:
    events: list[Progress] = []
    result = SARSOPSolver(report_interval=0.0).solve(model, Budget(time_s=0.5, precision=1e-4), events.append)
    assert events
    for event in events:
        assert event.lower <= event.upper + 1e-9
    assert result.lower == pytest.approx(result.policy.value(model.initial_belief), abs=1e-12)
    assert result.lower <= result.upper + 1e-9
    # the exact value to within gamma^h R / (1 - gamma), from the enumerated belief tree
    horizon = max(4, int(math.log(3e4) / math.log(max(2, model.n_actions * model.n_observations))))
    reward_scale = float(np.max(np.abs(model.rewards)))
    tail = model.discount**horizon * reward_scale / (1 - model.discount)
    exact = _finite_horizon_value(model, horizon)
    assert result.lower <= exact + tail + 1e-9
    assert result.upper >= exact - tail - 1e-9
    # and never worse than where it started
    assert result.lower >= np.max(blind_values(model) @ model.initial_belief) - 1e-9
    # the initial sawtooth: its own FIB corners (fib_values stops its iteration elsewhere, within 1e-7)
    assert result.upper <= fib_corners(model) @ model.initial_belief + 1e-9


@st.composite
def _rho_models(draw: st.DrawFn) -> TabularPOMDP:
    """Random models where some actions also earn max_v v . b (a rho-POMDP reward)."""
    model = draw(random_models(max_states=3, max_actions=2, max_observations=2, discount=0.5))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vectors = [rng.normal(0.0, 3.0, (int(rng.integers(0, 3)), model.n_states)).round(2)
               for _ in range(model.n_actions)]
    return TabularPOMDP.from_arrays(model.states, model.actions, model.observations, list(model.transitions),
                                    model.observation_probs, model.rewards, model.discount, model.initial_belief,
                                    name="random rho", belief_rewards=vectors)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_rho_models())
def test_rho_pomdp_bounds_bracket_the_exact_value(model: TabularPOMDP) -> None:
    result = SARSOPSolver().solve(model, Budget(time_s=0.5, precision=1e-4))
    horizon = 8
    reward_scale = float(np.max(np.abs(model.rewards))) + max(
        (float(np.max(np.abs(v))) for v in model.belief_rewards or () if len(v)), default=0.0)
    tail = model.discount**horizon * reward_scale / (1 - model.discount)
    exact = _finite_horizon_value(model, horizon)
    assert result.lower <= exact + tail + 1e-9
    assert result.upper >= exact - tail - 1e-9
    assert result.lower >= float(np.max(blind_policy(model).alphas @ model.initial_belief)) - 1e-9


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=3, discount=0.8), st.integers(0, 2**32 - 1))
def test_the_policy_earns_its_lower_bound(model: TabularPOMDP, seed: int) -> None:
    """V_Gamma <= T_pi V_Gamma at every belief for the greedy policy pi of Gamma, hence V^pi >= V_Gamma:
    pruning keeps the vectors that the kept ones continue with (pruning by winners alone breaks it)."""
    result = SARSOPSolver(prune_fraction=0.5).solve(model, Budget(time_s=0.5, precision=1e-6))
    policy = result.policy
    rng = np.random.default_rng(seed)
    beliefs = np.vstack([model.initial_belief, _random_beliefs(rng, 200, model.n_states)])
    values = beliefs @ policy.alphas.T
    best = values.argmax(axis=1)
    for belief, k in zip(beliefs, best, strict=True):
        a = int(policy.actions[k])
        joint = (model.transitions[a].T @ belief)[:, None] * model.observation_probs[a]  # (S', Z)
        p = joint.sum(axis=0)
        future = sum(p[z] * policy.value(joint[:, z] / p[z]) for z in range(model.n_observations) if p[z] > 1e-300)
        backed_up = float(model.immediate_rewards(belief)[0, a]) + model.discount * future
        assert policy.alphas[k] @ belief <= backed_up + 1e-9 * max(1.0, abs(backed_up))


def test_a_tree_at_its_size_limit_still_converges(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sarsop, "MAX_TREE_BYTES", 0)  # only b0 is kept; every other belief is transient
    result = SARSOPSolver().solve(tiger(), Budget(time_s=10.0, precision=1e-3))
    assert result.stats["tree_beliefs"] == 1
    assert result.converged and abs(result.lower - 19.3711) <= 1e-3


def test_pure_sarsop_without_policy_trials_still_converges() -> None:
    result = SARSOPSolver(policy_fraction=0.0).solve(tiger(), Budget(time_s=10.0, precision=1e-3))
    assert result.converged and result.stats["policy_trials"] == 0
    assert abs(result.lower - 19.3711) <= 1e-3


def test_exact_solver_agrees() -> None:
    model = tiger()
    result = SARSOPSolver().solve(model, Budget(time_s=10.0, precision=1e-3))
    exact_result = ExactValueIteration().solve(model, Budget(time_s=30.0, precision=1e-4))
    assert result.lower <= exact_result.upper + 1e-3 and result.upper >= exact_result.lower - 1e-3


def test_ctrl_c_returns_the_current_policy() -> None:
    model = tiger()
    seen: list[Progress] = []

    def interrupt_on_third(event: Progress) -> None:
        seen.append(event)
        if len(seen) == 3:
            raise KeyboardInterrupt

    result = SARSOPSolver(report_interval=0.0).solve(model, Budget(time_s=10.0, precision=1e-9),
                                                     interrupt_on_third)
    assert result.interrupted
    assert not result.converged
    assert result.seconds < 5.0
    assert len(result.policy) >= 1
    assert result.lower == pytest.approx(result.policy.value(model.initial_belief), abs=1e-12)
    assert result.lower <= 19.3721 + 1e-6 and result.upper >= 19.3711 - 1e-6


def test_time_budget_is_respected_and_bounds_move() -> None:
    model = tiger(discount=0.99)
    events: list[Progress] = []
    result = SARSOPSolver(report_interval=0.0).solve(model, Budget(time_s=0.5, precision=1e-12), events.append)
    assert result.seconds < 1.5
    assert len(events) >= 2
    assert events[-1].gap < events[0].gap
    lowers = [e.lower for e in events]
    uppers = [e.upper for e in events]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(lowers))
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(uppers))


def test_sawtooth_retired_point_leaves_the_bound_to_its_successor() -> None:
    bound = SawtoothUpperBound(np.array([10.0, 20.0]))
    middle, near = np.array([0.5, 0.5]), np.array([0.6, 0.4])
    assert bound.update(middle, 13.0)
    first = bound.stamp - 1
    before = bound.values(np.array([middle, near]))
    assert bound.update(middle, 12.0, replaces=first)  # the same belief, backed up again
    after = bound.values(np.array([middle, near]))
    assert np.all(after <= before + 1e-12)  # U only falls
    assert after[0] == pytest.approx(12.0)
    np.testing.assert_allclose(after, _brute_sawtooth(bound, np.array([middle, near])), atol=1e-12)
    assert bound.prune() == 1 and bound.n_points == 1  # the retired point goes at the next prune
    np.testing.assert_allclose(bound.values(np.array([middle, near])), after, atol=1e-12)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=2, discount=0.5))
def test_every_report_brackets_the_exact_value_and_the_policy_earns_the_lower_bound(model: TabularPOMDP) -> None:
    """At every reported iteration L(b0) <= V*(b0) <= U(b0) (V* from the enumerated belief tree, to
    within its tail), U never rises, and the returned policy's exact value is at least L(b0)."""
    events: list[Progress] = []
    result = SARSOPSolver(report_interval=0.0).solve(model, Budget(time_s=0.5, precision=1e-4), events.append)
    horizon = max(4, int(math.log(3e4) / math.log(max(2, model.n_actions * model.n_observations))))
    tail = model.discount**horizon * float(np.max(np.abs(model.rewards))) / (1 - model.discount)
    exact = _finite_horizon_value(model, horizon)
    for event in events:
        assert event.lower <= event.upper + 1e-9
        assert event.lower <= exact + tail + 1e-9 and event.upper >= exact - tail - 1e-9
    assert all(b.upper <= a.upper + 1e-9 for a, b in itertools.pairwise(events))
    value = exact_policy_value(model, result.policy, tolerance=1e-2)
    assert value.value + value.error_bound >= result.lower - 1e-9


def test_sawtooth_lower_corners_only_lowers() -> None:
    bound = SawtoothUpperBound(np.array([10.0, 20.0]))
    assert bound.update(np.array([0.5, 0.5]), 13.0)
    version = bound.version
    assert not bound.lower_corners(np.array([11.0, 20.0]))  # would raise a corner: nothing changes
    assert bound.version == version and list(bound.corners) == [10.0, 20.0]
    assert bound.lower_corners(np.array([11.0, 14.0]))
    assert list(bound.corners) == [10.0, 14.0] and bound.version == version + 1
    assert bound.n_points == 0 and bound.value(np.array([0.5, 0.5])) == pytest.approx(12.0)  # corners imply it


def test_corner_updates_tighten_the_corners_and_stay_above_v_star() -> None:
    """HSVI2's corner backups: on tiger the FIB corners (about 98) fall towards V*(e_s) (about 28.4,
    a door opened when the tiger's side is known, then b0 again) and never below it."""
    model = tiger()
    exact = ExactValueIteration().solve(model, Budget(time_s=30.0, precision=1e-4))
    at_corners = exact.policy.alphas.max(axis=0)  # <= V*(e_s), within the exact solver's epsilon of it
    seen: list[np.ndarray] = []
    original = sarsop._Run.backup_corners

    def recording(self: sarsop._Run) -> None:
        original(self)
        seen.append(self.upper.corners.copy())

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sarsop._Run, "backup_corners", recording)
        result = SARSOPSolver().solve(model, Budget(time_s=10.0, precision=1e-3))
    assert result.converged and seen
    for corners in seen:
        assert np.all(corners >= at_corners - 1e-9)
    assert np.all(seen[-1] < fib_corners(model) - 10.0)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=5, max_actions=3, max_observations=3, discount=0.9), st.integers(0, 2**32 - 1))
def test_the_sparse_corner_backup_equals_the_dense_lookahead(model: TabularPOMDP, seed: int) -> None:
    """backup_corners (sparse in T, one-state successors valued by their corner) gives, at every corner,
    max_a [R(s, a) + gamma sum_z P(z | s, a) U(tau(e_s, a, z))] with U the sawtooth, points included."""
    run = sarsop._Run(SARSOPSolver(), model, sarsop.AnytimeClock(Budget(time_s=10.0)))
    rng = np.random.default_rng(seed)
    for belief in _random_beliefs(rng, 6, model.n_states):  # points below the corners' plane
        run.upper.update(belief, float(belief @ run.upper.corners) - rng.uniform(0.0, 1.0))
    expected = np.empty(model.n_states)
    for s in range(model.n_states):
        corner = np.zeros(model.n_states)
        corner[s] = 1.0
        q = []
        for a, t in enumerate(model.transitions):
            joint = t.toarray()[s][:, None] * model.observation_probs[a]  # (S', Z)
            probs = joint.sum(axis=0)
            future = [run.upper.value(joint[:, z] / probs[z]) if probs[z] > 0 else 0.0 for z in range(probs.size)]
            q.append(model.reward_upper[a, s] + model.discount * float(probs @ np.array(future)))
        expected[s] = max(q)
    before = run.upper.corners.copy()
    run.backup_corners()
    assert np.allclose(run.upper.corners, np.minimum(before, expected), atol=1e-9)


def _tiger_history(**options: float) -> tuple[list[Progress], object]:
    events: list[Progress] = []
    result = SARSOPSolver(report_interval=0.0, **options).solve(tiger(), Budget(time_s=10.0, precision=1e-3),
                                                                events.append)
    return events, result


def test_tiger_bounds_bracket_the_exact_value_at_every_report() -> None:
    """U(b0) >= V*(b0) >= L(b0) at every reported iteration (V* from exact value iteration), the upper
    bound never rises, and the returned policy earns its lower bound (exact policy evaluation)."""
    exact = ExactValueIteration().solve(tiger(), Budget(time_s=30.0, precision=1e-4))
    events, result = _tiger_history()
    assert len(events) > 5
    for event in events:
        assert event.lower <= exact.upper + 1e-9 and event.upper >= exact.lower - 1e-9
        assert event.lower <= event.upper
    assert all(b.upper <= a.upper + 1e-9 for a, b in itertools.pairwise(events))
    value = exact_policy_value(tiger(), result.policy, tolerance=1e-7)
    assert value.value + value.error_bound >= result.lower - 1e-9


def test_tiger_policy_stays_small() -> None:
    """Relinking on prune: a vector whose continuation is pruned continues with a kept one where that
    plan is worth as much at every state, so superseded vectors do not pile up (APPL keeps 5 on tiger;
    keeping every continuation kept more than a thousand)."""
    _events, result = _tiger_history()
    assert result.converged
    assert len(result.policy) <= 20


def test_trials_close_when_only_small_rises_of_the_lower_bound_are_left(monkeypatch: pytest.MonkeyPatch) -> None:
    """With LOWER_STEP so large that only closing rises earn a vector, trials still close the gap (a
    rise that closes a belief for its trial is always kept)."""
    monkeypatch.setattr(sarsop, "LOWER_STEP", 1e4)
    _events, result = _tiger_history()
    assert result.converged and abs(result.lower - 19.3711) <= 1e-3


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=3, discount=0.9))
def test_kept_vectors_are_backed_by_their_links(model: TabularPOMDP) -> None:
    """After every prune each kept backed-up vector satisfies alpha_k <= r_k + gamma sum_z M_{a,z}
    alpha_{links[k, z]} at every state, with its links kept: the greedy policy then earns V_Gamma."""
    checked = []
    original = sarsop._LowerBound.keep_closure

    def checking(self: sarsop._LowerBound, winners: np.ndarray, relink: sarsop.Relink | None = None) -> None:
        original(self, winners, relink)
        for k in np.flatnonzero(np.isfinite(self.witness[:, 0])):
            a = int(self.actions[k])
            reward = model.reward_vectors(self.witness[k][None, :])[0, a]
            future = sum(model.successor_matrices[a][z] @ self.alphas[self.links[k, z]]
                         for z in range(model.n_observations))
            plan = reward + model.discount * future
            assert np.all(self.alphas[k] <= plan + 1e-9 * max(1.0, float(np.abs(plan).max())))
        checked.append(self.size)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sarsop._LowerBound, "keep_closure", checking)
        result = SARSOPSolver(prune_fraction=0.5).solve(model, Budget(time_s=0.5, precision=1e-6))
    assert checked  # the final prune at least
    assert result.lower == pytest.approx(result.policy.value(model.initial_belief), abs=1e-12)


# ---------------------------------------------------------------------- the seed's search model
def _seed_model() -> TabularPOMDP:
    return camera_in_action(SearchModel.from_scenario(default_scenario())).pomdp


def test_seed_search_model_lower_bound_rises_fast_and_the_policy_earns_it() -> None:
    """84 states, 121 actions, rho rewards. Measured on 2 cores: blind 24, lower ~95 after 3 s (the
    earlier upper-bound-led trials alone: 24 after 10 s), and the policy's simulated value ~108."""
    model = _seed_model()
    result = SARSOPSolver().solve(model, Budget(time_s=3.0))
    blind = float(np.max(blind_policy(model).alphas @ model.initial_belief))
    assert result.lower >= 2.0 * blind
    assert result.lower <= result.upper
    simulated = monte_carlo(model, result.policy, episodes=1000, seed=0)
    assert simulated.ci_high >= result.lower


@pytest.mark.slow
def test_seed_search_model_lower_bound_beats_perseus_in_the_same_time() -> None:
    """Measured on 2 cores after 8 s: SARSOP ~100, Perseus ~59 (30 s: ~106-110 against ~55-60)."""
    model = _seed_model()
    ours = SARSOPSolver().solve(model, Budget(time_s=8.0))
    theirs = PerseusSolver().solve(model, Budget(time_s=8.0))
    assert ours.lower >= theirs.lower, f"SARSOP {ours.lower:.2f} < Perseus {theirs.lower:.2f} after 8 s"
    assert ours.upper <= theirs.upper + 1e-9  # the sawtooth only improves on the FIB Perseus reports


# ---------------------------------------------------------------------- reference values (APPL SARSOP)
def _reference_rows() -> list[tuple[str, float, float, bool, float]]:
    table = BENCHMARKS / "REFERENCE.tsv"
    if not table.is_file():
        return []
    rows = []
    for line in table.read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("file\t"):
            continue
        name, lb, ub, _seconds, converged, budget = line.split("\t")[:6]
        rows.append((name, float(lb), float(ub), converged.strip() == "yes", float(budget)))
    return rows


_ROWS = _reference_rows()
_QUICK = [r for r in _ROWS if r[3] and r[4] <= 10]
_HEAVY = {"RockSample_4_4.pomdp", "4x3.95.POMDP", "web-ad.POMDP", "paint.95.POMDP", "stand-tiger.95.POMDP"}


def _load(name: str) -> TabularPOMDP:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"../shared/benchmarks not present: {BENCHMARKS} holds the classic .pomdp files")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 1d.noisy and 4x4.95 are renormalized with a warning
        return read_pomdp(BENCHMARKS / "valid" / name)


def _check_against_reference(name: str, lb: float, ub: float, time_s: float, iterations: int | None = None) -> None:
    """With ``iterations``, the solver runs in its deterministic mode (work, not seconds, schedules it), so
    the result does not depend on how loaded the machine is."""
    model = _load(name)
    solver = SARSOPSolver(deterministic=iterations is not None)
    result = solver.solve(model, Budget(time_s=time_s, precision=1e-3, max_iterations=iterations))
    slack = 1e-3 * max(1.0, abs(lb))
    assert result.lower <= ub + slack and result.upper >= lb - slack, (
        f"{name}: our bracket [{result.lower}, {result.upper}] misses the reference [{lb}, {ub}]")
    assert result.lower >= lb - 0.01 * abs(lb), f"{name}: lower bound {result.lower} not within 1% of {lb}"
    assert result.lower == pytest.approx(result.policy.value(model.initial_belief), abs=1e-9)


def _reference_params(rows: list[tuple[str, float, float, str, float]]) -> list[object]:
    """One pytest param per reference row, or one skipped param that says why there are none."""
    if rows:
        return [pytest.param(n, lb, ub, id=n) for n, lb, ub, _c, _b in rows]
    reason = f"../shared/benchmarks not present: {BENCHMARKS} holds the classic .pomdp files and REFERENCE.tsv"
    return [pytest.param("", 0.0, 0.0, id="no-reference-files", marks=pytest.mark.skip(reason=reason))]


@pytest.mark.benchmark_files
@pytest.mark.parametrize(("name", "lb", "ub"), _reference_params([r for r in _QUICK if r[0] not in _HEAVY]))
def test_quick_references(name: str, lb: float, ub: float) -> None:
    _check_against_reference(name, lb, ub, time_s=3.0)


@pytest.mark.slow
@pytest.mark.benchmark_files
@pytest.mark.parametrize(("name", "lb", "ub"), _reference_params([r for r in _QUICK if r[0] in _HEAVY]))
def test_heavier_references(name: str, lb: float, ub: float) -> None:
    _check_against_reference(name, lb, ub, time_s=5.0)


_HARD = [r for r in _ROWS if r[0] in {"hallway.POMDP", "aloha.10.POMDP"}]
#: Deterministic iterations that reach 1% of the reference lower bound (measured: hallway 0.9918 at 100,
#: aloha.10 535.23 at 5), with a margin.
_HARD_ITERATIONS = {"hallway.POMDP": 120, "aloha.10.POMDP": 8}


@pytest.mark.slow
@pytest.mark.benchmark_files
@pytest.mark.parametrize(("name", "lb", "ub"), _reference_params(_HARD))
def test_unconverged_references_reach_one_percent(name: str, lb: float, ub: float) -> None:
    """hallway (60 s budget in the benchmark) and aloha.10 (discount 0.999), by work, not seconds."""
    _check_against_reference(name, lb, ub, time_s=600.0, iterations=_HARD_ITERATIONS[name])


def test_reference_table_is_found_or_skipped() -> None:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"../shared/benchmarks not present: {BENCHMARKS} holds the classic .pomdp files")
    assert _QUICK, f"no converged quick rows in {BENCHMARKS / 'REFERENCE.tsv'}"
