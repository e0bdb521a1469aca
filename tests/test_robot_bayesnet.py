"""The detector's cue network: exact inference, counting with Dirichlet smoothing, EM for missing cues,
serialisation and validation."""

from __future__ import annotations

import itertools
import json
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.pomdp.errors import ArmsearchError
from armsearch.robot.bayesnet import NAIVE_STRUCTURE, PRESENT, STRUCTURE, CueNetwork, NetworkError, Variable
from armsearch.search.scenario import nested_toml_tables

CUES = [v for v in STRUCTURE if v.name != PRESENT]


def random_network(seed: int, structure=STRUCTURE, zeros: bool = False) -> CueNetwork:
    rng = np.random.default_rng(seed)
    sizes = {v.name: len(v.states) for v in structure}
    tables = {}
    for v in structure:
        t = rng.dirichlet(np.ones(sizes[v.name]), size=tuple(sizes[p] for p in v.parents))
        tables[v.name] = t.tolist()
    net = CueNetwork(structure, tables, description=f"random {seed}")
    return net


def brute_force_posterior(net: CueNetwork, cues: dict[str, int | None]) -> float:
    """P(present | cues) by summing the product of the CPTs over every full assignment."""
    names = net.names
    tables = {n: np.asarray(net.to_dict()["tables"][n]) for n in names}
    parents = net.to_dict()["parents"]
    mass = [0.0, 0.0]
    for states in itertools.product(*(range(len(net.states(n))) for n in names)):
        value = dict(zip(names, states, strict=True))
        if any(cues.get(n) is not None and value[n] != cues[n] for n in names):
            continue
        p = 1.0
        for n in names:
            p *= tables[n][(*(value[q] for q in parents[n]), value[n])]
        mass[value[PRESENT]] += p
    return mass[1] / (mass[0] + mass[1])


evidence = st.fixed_dictionaries({}, optional={v.name: st.one_of(st.none(), st.integers(0, len(v.states) - 1))
                                               for v in CUES})
records = st.lists(st.tuples(evidence, st.booleans()), min_size=1, max_size=60)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), cues=evidence)
def test_posterior_is_exact_enumeration_and_a_probability(seed: int, cues: dict[str, int | None]) -> None:
    net = random_network(seed)
    p = net.posterior(cues)
    assert 0.0 <= p <= 1.0
    assert p == pytest.approx(brute_force_posterior(net, cues), rel=1e-9, abs=1e-12)
    named = {k: (None if s is None else net.states(k)[s]) for k, s in cues.items()}
    assert net.posterior(named) == p  # names and indices are the same evidence


@settings(max_examples=40, deadline=None)
@given(data=records, prior=st.sampled_from([0.5, 1.0, 2.0]))
def test_fitted_tables_are_smoothed_distributions(data: list, prior: float) -> None:
    net = CueNetwork.fit(data, prior_count=prior)
    assert net.records == len(data)
    for v in net.variables:
        table = net.table(v.name)
        np.testing.assert_allclose(table.sum(axis=-1), 1.0, atol=1e-12)
        assert np.all(table > 0)  # Dirichlet smoothing: nothing is impossible
    assert 0.0 <= net.posterior(data[0][0]) <= 1.0


@settings(max_examples=40, deadline=None)
@given(data=records)
def test_to_dict_round_trips_exactly_through_json_and_toml(data: list) -> None:
    net = CueNetwork.fit(data)
    d = net.to_dict()
    again = CueNetwork.from_dict(json.loads(json.dumps(d)))
    assert again.to_dict() == d
    toml = "\n".join(nested_toml_tables("network", d))
    assert CueNetwork.from_dict(tomllib.loads(toml)["network"]).to_dict() == d
    for cues, _ in data[:5]:
        assert again.posterior(cues) == net.posterior(cues)


@settings(max_examples=30, deadline=None)
@given(counts=st.lists(st.tuples(st.integers(20, 40), st.integers(20, 40)), min_size=3, max_size=3),
       others=st.integers(0, 2**31))
def test_a_perfectly_informative_cue_drives_the_posterior_to_its_label(counts: list[tuple[int, int]],
                                                                        others: int) -> None:
    """colour = strong iff present; every other cue random or missing. With every lighting seen, the
    posterior given (strong, lighting) is exactly the smoothed-count formula, and close to 1."""
    rng = np.random.default_rng(others)
    sizes = {v.name: len(v.states) for v in STRUCTURE}
    data = []
    for light, (n_absent, n_present) in enumerate(counts):
        for present, n in ((False, n_absent), (True, n_present)):
            for _ in range(n):
                cues = {"lighting": light, "colour": "strong" if present else "none"}
                for v in ("shape_size", "texture", "orientation"):
                    if rng.random() < 0.7:
                        cues[v] = int(rng.integers(sizes[v]))
                data.append((cues, present))
    net = CueNetwork.fit(data, prior_count=1.0)
    n_p, n_a = sum(c[1] for c in counts), sum(c[0] for c in counts)
    prior_p = (n_p + 1) / (n_p + n_a + 2)
    for light, (n_absent, n_present) in enumerate(counts):
        like_p, like_a = (n_present + 1) / (n_present + 3), 1 / (n_absent + 3)
        expected = prior_p * like_p / (prior_p * like_p + (1 - prior_p) * like_a)
        assert net.posterior({"lighting": light, "colour": "strong"}) == pytest.approx(expected, abs=1e-9)
        assert net.posterior({"lighting": light, "colour": "strong"}) > 0.9
        assert net.posterior({"lighting": light, "colour": "none"}) < 0.1


def test_complete_records_are_plain_smoothed_counts() -> None:
    data = ([({"colour": "strong", "lighting": "dim"}, True)] * 6 + [({"colour": "weak", "lighting": "dim"}, True)] * 2
            + [({"colour": "none", "lighting": "dim"}, False)] * 5)
    net = CueNetwork.fit(data, prior_count=0.5, structure=STRUCTURE[:2] + STRUCTURE[3:4])
    np.testing.assert_allclose(net.table("colour")[1, 0], [0.5 / 9.5, 2.5 / 9.5, 6.5 / 9.5])
    np.testing.assert_allclose(net.table("colour")[0, 0], [5.5 / 6.5, 0.5 / 6.5, 0.5 / 6.5])
    np.testing.assert_allclose(net.table("colour")[1, 2], [1 / 3] * 3)  # never seen: the prior
    np.testing.assert_allclose(net.table(PRESENT), [5.5 / 14, 8.5 / 14])
    assert "13 records" in net.description


def test_records_without_cues_only_change_the_present_table() -> None:
    """EM's fixed point: a record whose cues are all unobserved adds expected counts in proportion to the
    current tables, which leaves every cue table where it was."""
    rng = np.random.default_rng(5)
    base = CueNetwork.default()
    data = []
    for _ in range(300):
        present = bool(rng.random() < 0.5)
        cues = {v.name: int(rng.integers(len(v.states))) for v in CUES}
        cues["colour"] = 2 if present else int(rng.integers(2))
        data.append((cues, present))
    plain = CueNetwork.fit(data)
    padded = CueNetwork.fit(data + [({}, True)] * 50 + [({"orientation": None}, False)] * 20)
    for name in base.names:
        if name != PRESENT:
            np.testing.assert_allclose(padded.table(name), plain.table(name), atol=1e-7)
    np.testing.assert_allclose(padded.table(PRESENT)[1], (plain.table(PRESENT)[1] * 302 + 50) / 372, atol=1e-12)
    assert "70 with unobserved cues" in padded.description


def test_em_infers_an_unobserved_orientation_from_the_shape_cue() -> None:
    """Aligned blobs match, oblique ones look partial. 400 records show the orientation (80 % aligned);
    400 partial-looking records do not: EM must attribute them to "oblique"."""
    shown = [({"orientation": "aligned", "shape_size": "match"}, True)] * 320
    shown += [({"orientation": "oblique", "shape_size": "partial"}, True)] * 80
    hidden = [({"shape_size": "partial"}, True)] * 400
    small = (STRUCTURE[0], STRUCTURE[2], Variable("shape_size", STRUCTURE[4].states, (PRESENT, "orientation")))
    net = CueNetwork.fit(shown + hidden, prior_count=0.1, structure=small)
    assert net.table("orientation")[1] == pytest.approx(480 / 800, abs=0.005)
    assert CueNetwork.fit(shown, prior_count=0.1, structure=small).table("orientation")[1] == pytest.approx(
        80.1 / 400.2)
    # with the full structure the unobserved lighting and colour spread the smoothing, but EM still moves
    # most hidden records to "oblique"
    assert CueNetwork.fit(shown + hidden).table("orientation")[1] > 0.5


def test_colour_arcs_stop_a_same_colour_distractor_from_counting_three_times() -> None:
    """Records from the typical mix: 20 % of empty pictures hold a same-colour blob of the wrong size. Without
    the colour -> shape/texture arcs the network accepts that blob; with them it does not."""
    mix = []
    mix += [({"colour": "none", "shape_size": "none", "texture": "none"}, False)] * 80
    mix += [({"colour": "strong", "shape_size": "mismatch", "texture": "uniform"}, False)] * 16
    mix += [({"colour": "strong", "shape_size": "partial", "texture": "uniform"}, False)] * 4
    mix += [({"colour": "strong", "shape_size": "match", "texture": "uniform"}, True)] * 46
    mix += [({"colour": "strong", "shape_size": "partial", "texture": "uniform"}, True)] * 46
    mix += [({"colour": "strong", "shape_size": "mismatch", "texture": "uniform"}, True)] * 4
    mix += [({"colour": "none", "shape_size": "none", "texture": "none"}, True)] * 4
    decoy = {"colour": "strong", "shape_size": "mismatch", "texture": "uniform"}
    assert CueNetwork.fit(mix, structure=NAIVE_STRUCTURE).posterior(decoy) > 0.5
    assert CueNetwork.fit(mix).posterior(decoy) < 0.5
    assert CueNetwork.fit(mix).posterior({"colour": "strong", "shape_size": "match", "texture": "uniform"}) > 0.9


def test_default_is_a_documented_prior_guess() -> None:
    net = CueNetwork.default()
    assert "prior guess" in net.description and "calibrate fit" in net.description
    assert net.records == 0
    assert net.posterior({}) == pytest.approx(0.5)
    assert net.posterior({"colour": "strong", "shape_size": "match", "texture": "uniform"}) > 0.9
    assert net.posterior({"colour": "strong", "shape_size": "partial", "texture": "uniform"}) > 0.9
    assert net.posterior({"colour": "strong", "shape_size": "mismatch", "texture": "uniform"}) < 0.5
    for light in ("dim", "normal", "bright"):
        assert net.posterior({"lighting": light, "colour": "none", "shape_size": "none", "texture": "none"}) < 0.1
    assert CueNetwork.from_dict(net.to_dict()).to_dict() == net.to_dict()


def _broken(**changes) -> dict:
    d = CueNetwork.default().to_dict()
    d = json.loads(json.dumps(d))
    for key, value in changes.items():
        d[key] = value
    return d


def test_from_dict_rejects_rows_not_summing_to_one() -> None:
    d = _broken()
    d["tables"]["colour"][1][2] = [0.1, 0.1, 0.1]
    with pytest.raises(NetworkError, match=r"table 'colour'.*present=present, lighting=bright.*sums to 0\.3.*fix"):
        CueNetwork.from_dict(d)
    d = _broken()
    d["tables"]["lighting"] = [0.5, 0.5, 0.5]
    with pytest.raises(NetworkError, match=r"table 'lighting'.*\(no parents\) sums to 1\.5"):
        CueNetwork.from_dict(d)


def test_from_dict_rejects_wrong_shapes_and_values() -> None:
    d = _broken()
    d["tables"]["shape_size"] = d["tables"]["shape_size"][0]
    with pytest.raises(NetworkError, match=r"table 'shape_size': shape \[3, 2, 3, 4\] should be \[2, 3, 2, 3, 4\]"):
        CueNetwork.from_dict(d)
    d = _broken()
    d["tables"]["texture"][0][0][0] = [0.5, 0.5]
    with pytest.raises(NetworkError, match="table 'texture'"):
        CueNetwork.from_dict(d)
    d = _broken()
    d["tables"][PRESENT] = [1.5, -0.5]
    with pytest.raises(NetworkError, match=f"table '{PRESENT}'.*>= 0"):
        CueNetwork.from_dict(d)
    d = _broken()
    d["tables"][PRESENT] = [float("nan"), 1.0]
    with pytest.raises(NetworkError, match="finite"):
        CueNetwork.from_dict(d)


def test_from_dict_rejects_bad_structure_and_keys() -> None:
    cases = [(_broken(format="other/2"), "format"), (_broken(extra=1), "unknown keys"),
             (_broken(records=-1), "records"),
             (_broken(order=["colour", PRESENT, "lighting", "orientation", "shape_size", "texture"]),
              "parent 'present' must be a variable listed before it")]
    d = _broken()
    del d["tables"]
    cases.append((d, "missing keys"))
    d = _broken()
    d["parents"]["colour"] = [PRESENT, "texture"]  # texture comes later
    cases.append((d, "parent 'texture' must be a variable listed before it"))
    d = _broken()
    d["states"][PRESENT] = ["absent", "present", "maybe"]
    cases.append((d, "two-state variable"))
    d = _broken()
    del d["states"]["texture"]
    cases.append((d, "'states' must have exactly one entry per variable"))
    for data, words in cases:
        with pytest.raises(NetworkError, match=words) as info:
            CueNetwork.from_dict(data)
        assert isinstance(info.value, ArmsearchError)
    # roots may come in any order: the same network
    swapped = CueNetwork.from_dict(_broken(order=["lighting", PRESENT, "orientation", "colour", "shape_size",
                                                  "texture"]))
    cues = {"colour": "strong", "shape_size": "partial", "lighting": "dim"}
    assert swapped.posterior(cues) == pytest.approx(CueNetwork.default().posterior(cues), abs=1e-12)


def test_evidence_errors_name_the_cue() -> None:
    net = CueNetwork.default()
    with pytest.raises(NetworkError, match="unknown cue 'hue'"):
        net.posterior({"hue": 1})
    with pytest.raises(NetworkError, match="cue 'colour': unknown state 'green'"):
        net.posterior({"colour": "green"})
    with pytest.raises(NetworkError, match="cue 'texture': state index 3 out of range"):
        net.posterior({"texture": 3})
    with pytest.raises(NetworkError, match="must not contain 'present'"):
        net.posterior({PRESENT: 1})
    with pytest.raises(NetworkError, match="state name or an index"):
        net.posterior({"colour": True})
    assert net.posterior({"colour": np.int64(2)}) == net.posterior({"colour": "strong"})


def test_fit_errors() -> None:
    with pytest.raises(NetworkError, match="prior_count"):
        CueNetwork.fit([({}, True)], prior_count=0.0)
    with pytest.raises(NetworkError, match="no calibration records"):
        CueNetwork.fit([])
    with pytest.raises(NetworkError, match="record 1: present must be a bool"):
        CueNetwork.fit([({}, True), ({}, "yes")])
    with pytest.raises(NetworkError, match="record 0: expected a"):
        CueNetwork.fit([{"colour": 1}])
    with pytest.raises(NetworkError, match="record 0: unknown cue 'hue'"):
        CueNetwork.fit([({"hue": 1}, True)])


def test_zero_probability_evidence_is_reported() -> None:
    d = _broken()
    d["tables"]["colour"] = [[[1.0, 0.0, 0.0]] * 3, [[1.0, 0.0, 0.0]] * 3]  # a hand-edited table
    net = CueNetwork.from_dict(d)
    with pytest.raises(NetworkError, match="probability 0"):
        net.posterior({"colour": "strong"})
