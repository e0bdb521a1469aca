"""Scenario files: the shipped seed scenario, validation errors by key, detection files, TOML round trip."""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from armsearch.pomdp.errors import ArmsearchError
from armsearch.search.scenario import (
    Scenario,
    ScenarioError,
    default_scenario,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)

SEED_TEXT = (resources.files("armsearch") / "data" / "seed-box.toml").read_text(encoding="utf-8")


def seed_dict() -> dict[str, Any]:
    return tomllib.loads(SEED_TEXT)


def test_default_scenario_is_the_papers_box() -> None:
    s = default_scenario()
    assert s.name == "seed-box" and s.discount == 0.95
    assert (s.lattice.rows, s.lattice.cols, s.lattice.block_m) == (6, 8, 0.05)
    assert s.object.size_blocks == (2, 1) and s.object.orientations == (0, 90)
    assert [(z.level, z.view_blocks, z.height_m) for z in s.zoom] == [(1, 1, 0.10), (2, 3, 0.25), (3, 5, 0.40)]
    assert s.curve(3) == ((0.0, 0.90), (1.5, 0.85), (2.9, 0.60))
    assert s.reward.kind == "mode" and s.stop.rule == "zoom1-positive" and s.costs.snapshot == 1.0


def test_optional_tables_have_defaults() -> None:
    data = seed_dict()
    for key in ("viewpoints", "reward", "costs", "stop"):
        del data[key]
    s = scenario_from_dict(data)
    assert s.viewpoints.reduction == "auto" and s.reward.kind == "mode" and s.costs.motion_per_m == 0.0


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def apply(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        for p in parents:
            d = d[int(p)] if p.isdigit() and isinstance(d, list) else d[p]
        d[last] = value
    return apply


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    def apply(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        for p in parents:
            d = d[p]
        del d[last]
    return apply


BAD = {
    "undefined curve level": (_set("detection.curve.4", [[0.0, 0.5]]),
                              "detection.curve.4: zoom level 4 is not defined; defined levels: 1, 2, 3"),
    "missing curve": (_delete("detection.curve.2"), "detection.curve: no curve for zoom level 2"),
    "false alarm above 1": (_set("detection.false_alarm", 1.5),
                            "detection.false_alarm: Input should be less than or equal to 1 (got 1.5)"),
    "curve probability below 0": (_set("detection.curve.1", [[0.0, -0.1]]),
                                  "detection.curve.1.0.1: Input should be greater than or equal to 0"),
    "absent probability 1": (_set("object.absent_probability", 1.0), "object.absent_probability: Input should be"),
    "curve not increasing": (_set("detection.curve.3", [[0.0, 0.9], [1.5, 0.8], [1.5, 0.6]]),
                             "detection.curve.3.2.0: distances must be strictly increasing, but 1.5 follows 1.5"),
    "object larger than lattice": (_set("object.size_blocks", [9, 7]),
                                   "object.size_blocks: a 9x7 object does not fit on the 6x8 lattice"),
    "duplicate zoom levels": (_set("zoom.2.level", 1),
                              "zoom.2.level: zoom level 1 is defined twice (also at zoom.0)"),
    "even view_blocks": (_set("zoom.1.view_blocks", 4), "zoom.1.view_blocks: view_blocks must be odd"),
    "unknown key": (_set("lattice.colums", 8), "lattice.colums: unknown key (allowed: rows, cols, block_m)"),
    "unknown top-level table": (_set("camera", {}),
                                "camera: unknown key (allowed: name, description, discount, lattice"),
    "missing required key": (_delete("lattice.rows"), "lattice.rows: required key is missing"),
    "bad literal": (_set("viewpoints.reduction", "some"),
                    "viewpoints.reduction: got 'some' (allowed: 'auto' or 'none')"),
    "bad reward kind": (_set("reward.kind", "entropy"), "reward.kind: got 'entropy' (allowed: 'mode' or 'declare')"),
    "float rows": (_set("lattice.rows", 6.5), "lattice.rows: Input should be a valid integer (got 6.5)"),
    "negative cost": (_set("costs.snapshot", -1.0), "costs.snapshot: Input should be greater than or equal to 0"),
    "orientation 45": (_set("object.orientations", [0, 45]), "object.orientations.1: 45 degrees is not a multiple"),
    "repeated orientation": (_set("object.orientations", [90, 90]), "object.orientations.1: 90 degrees is listed"),
    "zero discount": (_set("discount", 0.0), "discount: Input should be greater than 0"),
    "confidence above 1": (_set("stop.confidence", 1.2), "stop.confidence: Input should be less than or equal to 1"),
    "prior rows": (_set("prior", {"weights": [[1.0] * 8] * 5}), "prior.weights: 5 rows given, the lattice has 6"),
    "prior cols": (_set("prior", {"weights": [[1.0] * 8] * 5 + [[1.0] * 7]}),
                   "prior.weights.5: 7 values given, the lattice has 8 columns"),
    "prior negative": (_set("prior", {"weights": [[1.0] * 8] * 5 + [[1.0] * 7 + [-2.0]]}),
                       "prior.weights.5.7: weight -2 is negative"),
    "prior all zero": (_set("prior", {"weights": [[0.0] * 8] * 6}), "prior.weights: every placement gets weight 0"),
    "curve key not a level": (_set("detection.curve.x", [[0.0, 0.5]]),
                              "detection.curve.x: curve keys are zoom levels (integers)"),
    "short home pose": (_set("viewpoints.home_m", [0.1, 0.2]), "viewpoints.home_m.2: required key is missing"),
}


@pytest.mark.parametrize("mutate, expected", BAD.values(), ids=BAD.keys())
def test_invalid_scenarios_name_the_key(mutate: Callable[[dict[str, Any]], None], expected: str) -> None:
    data = seed_dict()
    mutate(data)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "bad.toml")
    message = str(info.value)
    assert expected in message, message
    assert message.startswith("bad.toml: ")
    assert "pydantic" not in message and "Traceback" not in message and "type=" not in message
    assert isinstance(info.value, ArmsearchError)


def test_every_problem_is_reported_at_once() -> None:
    data = seed_dict()
    data["lattice"]["rows"] = 0
    data["detection"]["false_alarm"] = 2.0
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "bad.toml")
    assert len(info.value.problems) == 2
    assert "2 problems" in str(info.value)


def test_toml_syntax_errors_are_scenario_errors() -> None:
    with pytest.raises(ScenarioError, match=r"bad.toml: not valid TOML: .*line 1"):
        parse_scenario("name = = 1", "bad.toml")


def test_missing_file_is_a_scenario_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read the scenario file"):
        load_scenario(tmp_path / "nope.toml")


DETECTION_FILE = """description = "measured on the bench"
false_alarm = 0.05

[curve]
1 = [[0.0, 0.99]]
2 = [[0.0, 0.9], [1.5, 0.7]]
3 = [[0.0, 0.8], [2.9, 0.5]]
"""


def _with_detection_model(text: str, model: str) -> str:
    start = text.index("[detection]")
    end = text.index("[reward]")
    return text[:start] + f'[detection]\nmodel = "{model}"\n\n' + text[end:]


def test_detection_model_file_is_loaded_relative_to_the_scenario(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "detection.toml").write_text(DETECTION_FILE)
    path = tmp_path / "scenario.toml"
    path.write_text(_with_detection_model(SEED_TEXT, "sub/detection.toml"))
    s = load_scenario(path)
    assert s.detection.false_alarm == 0.05
    assert s.curve(3) == ((0.0, 0.8), (2.9, 0.5))
    again = parse_scenario(s.to_toml())  # the loaded scenario is self-contained
    assert again.model_dump() == s.model_dump()


def test_detection_model_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    (tmp_path / "detection.toml").write_text(DETECTION_FILE.replace("3 = ", "4 = "))
    path = tmp_path / "scenario.toml"
    path.write_text(_with_detection_model(SEED_TEXT, "detection.toml"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "detection.toml: curve.4: zoom level 4 is not defined; defined levels: 1, 2, 3" in message
    assert "curve: no curve for zoom level 3" in message
    (tmp_path / "detection.toml").write_text("bias = 1.0\n" + DETECTION_FILE)
    with pytest.raises(ScenarioError, match=r"detection.toml: bias: unknown key \(allowed: description, false_alarm"):
        load_scenario(path)


def test_detection_model_and_inline_values_conflict(tmp_path: Path) -> None:
    data = seed_dict()
    data["detection"]["model"] = "detection.toml"
    with pytest.raises(ScenarioError, match=r"detection: give either model = 'detection\.toml' or the inline keys"):
        scenario_from_dict(data, "s.toml", tmp_path)
    del data["detection"]["false_alarm"], data["detection"]["curve"]
    with pytest.raises(ScenarioError, match=r"detection\.model: cannot read"):
        scenario_from_dict(data, "s.toml", tmp_path)
    with pytest.raises(ScenarioError, match="needs the scenario's directory"):
        scenario_from_dict(data, "s.toml")


def test_round_trip_of_the_seed_scenario() -> None:
    s = default_scenario()
    text = s.to_toml()
    again = parse_scenario(text)
    assert again == s
    assert again.to_toml() == text


@settings(max_examples=30, deadline=None)
@given(
    rows=st.integers(2, 9), cols=st.integers(2, 9), block=st.floats(0.001, 1.0),
    absent=st.floats(0.0, 0.99), fa=st.floats(0.0, 1.0), discount=st.floats(0.01, 1.0),
    kind=st.sampled_from(["mode", "declare"]), target=st.sampled_from(["block", "placement"]),
    name=st.text(min_size=1, max_size=12), home=st.none() | st.tuples(*[st.floats(-1, 1)] * 3),
    weighted=st.booleans(),
)
def test_round_trip_of_varied_scenarios(rows: int, cols: int, block: float, absent: float, fa: float,
                                        discount: float, kind: str, target: str, name: str,
                                        home: tuple[float, float, float] | None, weighted: bool) -> None:
    data = seed_dict()
    data.update(name=name, discount=discount)
    data["lattice"] = {"rows": rows, "cols": cols, "block_m": block}
    data["object"]["absent_probability"] = absent
    data["detection"]["false_alarm"] = fa
    data["reward"].update(kind=kind, target=target)
    if home is not None:
        data["viewpoints"]["home_m"] = list(home)
    if weighted:
        data["prior"] = {"weights": [[float(r + c + 1) for c in range(cols)] for r in range(rows)]}
    s = scenario_from_dict(copy.deepcopy(data))
    assert parse_scenario(s.to_toml()) == s


def test_scenario_is_immutable() -> None:
    s = default_scenario()
    with pytest.raises(ValidationError, match="frozen"):
        s.lattice.rows = 3  # type: ignore[misc]
    assert isinstance(s, Scenario)


NETWORK_TABLES = """
[network]
prior = 0.25
[network.states]
colour = ["none", "weak", "strong"]
[network.tables.colour]
present = [[0.1, 0.2, 0.7]]

[intervals]
n = [[3, 4]]
"""


def test_detection_model_file_carries_the_learned_network(tmp_path: Path) -> None:
    (tmp_path / "detection.toml").write_text(DETECTION_FILE + NETWORK_TABLES)
    path = tmp_path / "scenario.toml"
    path.write_text(_with_detection_model(SEED_TEXT, "detection.toml"))
    s = load_scenario(path)
    assert s.detection.network == {"prior": 0.25, "states": {"colour": ["none", "weak", "strong"]},
                                   "tables": {"colour": {"present": [[0.1, 0.2, 0.7]]}}}
    again = parse_scenario(s.to_toml())  # written as nested [detection.network.*] tables
    assert again.detection.network == s.detection.network
    assert again.model_dump() == s.model_dump()
    assert default_scenario().detection.network is None
