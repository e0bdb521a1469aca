"""Scenario files: one TOML file describes a search problem of Silaghi and Zheng, "POMDPs for Robotic Arm
Search and Reach to Known Objects" (lattice, object, zoom levels, detection curves, reward, costs).

Keys (``*`` = required; every table rejects unknown keys)::

    name* = "seed-box"            discount* = 0.95          # 0 < discount <= 1
    description = ""              (one line, shown by ``armsearch scenarios``)
    [lattice]   rows*, cols* (int >= 1), block_m* (> 0, metres)
    [object]    size_blocks* = [length, width], orientations = [0, 90] (multiples of 90, degrees),
                absent_probability = 0.0 (in [0, 1))
    [[zoom]]*   level (int >= 1, unique), view_blocks (odd), height_m (> 0)
    [viewpoints] reduction = "auto" | "none"; home_m = [x, y, z] (optional camera home pose in metres;
                default: above the table centre at the highest zoom height)
    [detection]* false_alarm, [detection.curve] "<level>" = [[max distance, P(O1)], ...] for every
                zoom level -- or model = "detection.toml", a file (relative to the scenario file)
                holding ``false_alarm`` and a ``[curve]`` table (and an optional ``description``);
                optional ``[detection.network]`` (file: ``[network]``): the detector's Bayesian-network
                tables that ``armsearch calibrate fit`` learns (file only: ``[intervals]``, its record)
    [reward]    kind = "mode" | "declare"; correct = 10.0 (mode: weight of max_h b(h); declare: right),
                wrong = -20.0 (declare only);
                target = "block" | "placement" (what a declaration names; declare only)
    [costs]     snapshot = 1.0, motion_per_m = 0.0, time_per_s = 0.0 (all >= 0, charged as negative
                rewards: per snapshot, per metre of camera travel, per second of robot time)
    [timing]    camera_speed_m_s = 0.25 (> 0), settle_s = 0.2, capture_s = 0.1, detect_s = 0.05 (>= 0),
                decision_s = "measured" (or seconds >= 0 per decision); see :mod:`armsearch.search.timing`.
                Without the table these defaults still give every search a robot clock, and the
                planners that weigh time (greedy's gain per second) keep their time-free behaviour
    [motion]    kind = "static" | "drift"; drift only: axis = "cols" | "rows" (the object advances towards
                higher indices), speeds_m_s* = [...] (>= 0), speed_probabilities = uniform (sum to 1),
                slip = 0.0 (per-action chance of one block more or less), resolution = 4 (positions
                tracked per block, 1..64); see :mod:`armsearch.search.motion`
    [stop]      rule = "zoom1-positive" | "confidence"; confidence = 0.95 (in (0, 1]); max_snapshots = 40
    [prior]     weights = [[...], ...] (rows x cols, >= 0; a placement weighs the mean of its blocks)

A loaded scenario is self-contained: a ``detection.model`` file is read and its values inlined, so
:meth:`Scenario.to_toml` writes ``false_alarm`` and ``curve`` directly.
"""

from __future__ import annotations

import copy
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, StrictStr, ValidationError, field_validator

from armsearch.pomdp.errors import ArmsearchError
from armsearch.search.footprints import footprint_shape

Probability = Annotated[StrictFloat, Field(ge=0.0, le=1.0)]
PositiveFloat = Annotated[StrictFloat, Field(gt=0.0)]
NonNegativeFloat = Annotated[StrictFloat, Field(ge=0.0)]
PositiveInt = Annotated[StrictInt, Field(ge=1)]
Curve = tuple[tuple[Annotated[StrictFloat, Field(ge=0.0)], Probability], ...]


class ScenarioError(ArmsearchError, ValueError):
    """A scenario file is invalid; every problem is given as ``key.path: message``."""

    def __init__(self, problems: list[str] | str, source: str | None = None) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        head = f"{source}: " if source else ""
        if len(self.problems) == 1:
            message = head + self.problems[0]
        else:
            message = f"{head}{len(self.problems)} problems in the scenario:\n" + "\n".join(
                f"  {p}" for p in self.problems)
        super().__init__(message)


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class LatticeSpec(_Table):
    rows: PositiveInt
    cols: PositiveInt
    block_m: PositiveFloat


class ObjectSpec(_Table):
    size_blocks: tuple[PositiveInt, PositiveInt]
    orientations: Annotated[tuple[StrictInt, ...], Field(min_length=1)] = (0, 90)
    absent_probability: Annotated[StrictFloat, Field(ge=0.0, lt=1.0)] = 0.0


class ZoomSpec(_Table):
    level: PositiveInt
    view_blocks: PositiveInt
    height_m: PositiveFloat

    @field_validator("view_blocks")
    @classmethod
    def _odd(cls, value: int) -> int:
        if value % 2 == 0:
            raise ValueError("view_blocks must be odd (1, 3, 5, ...) so the view is centred on a block")
        return value


class ViewpointsSpec(_Table):
    reduction: Literal["auto", "none"] = "auto"
    home_m: tuple[StrictFloat, StrictFloat, StrictFloat] | None = None


class DetectionSpec(_Table):
    false_alarm: Probability
    curve: dict[StrictStr, Curve]
    #: The detector's learned Bayesian-network tables (written by ``armsearch calibrate fit``), or None.
    network: dict[StrictStr, Any] | None = None


class DetectionFileSpec(_Table):
    """The format of a ``detection.model`` file."""

    description: StrictStr = ""
    false_alarm: Probability
    curve: dict[StrictStr, Curve]
    network: dict[StrictStr, Any] | None = None
    #: The calibration's record (sample counts, interval ends); kept in the file, not used by the model.
    intervals: dict[StrictStr, Any] | None = None


class RewardSpec(_Table):
    kind: Literal["mode", "declare"] = "mode"
    correct: StrictFloat = 10.0
    wrong: StrictFloat = -20.0
    target: Literal["block", "placement"] = "block"


class CostsSpec(_Table):
    snapshot: NonNegativeFloat = 1.0
    motion_per_m: NonNegativeFloat = 0.0
    time_per_s: NonNegativeFloat = 0.0


class TimingSpec(_Table):
    camera_speed_m_s: PositiveFloat = 0.25
    settle_s: NonNegativeFloat = 0.2
    capture_s: NonNegativeFloat = 0.1
    detect_s: NonNegativeFloat = 0.05
    decision_s: NonNegativeFloat | Literal["measured"] = "measured"


class MotionSpec(_Table):
    kind: Literal["static", "drift"] = "static"
    axis: Literal["cols", "rows"] = "cols"
    speeds_m_s: Annotated[tuple[NonNegativeFloat, ...], Field(min_length=1, max_length=64)] | None = None
    speed_probabilities: Annotated[tuple[Probability, ...], Field(min_length=1)] | None = None
    slip: Probability = 0.0
    resolution: Annotated[StrictInt, Field(ge=1, le=64)] = 4


class StopSpec(_Table):
    rule: Literal["zoom1-positive", "confidence"] = "zoom1-positive"
    confidence: Annotated[StrictFloat, Field(gt=0.0, le=1.0)] = 0.95
    max_snapshots: PositiveInt = 40


class PriorSpec(_Table):
    weights: tuple[tuple[StrictFloat, ...], ...] | None = None


class Scenario(_Table):
    """A validated, self-contained search scenario (see the module docstring for the keys)."""

    name: Annotated[StrictStr, Field(min_length=1)]
    description: StrictStr = ""
    discount: Annotated[StrictFloat, Field(gt=0.0, le=1.0)]
    lattice: LatticeSpec
    object: ObjectSpec
    zoom: Annotated[tuple[ZoomSpec, ...], Field(min_length=1)]
    viewpoints: ViewpointsSpec = ViewpointsSpec()
    detection: DetectionSpec
    reward: RewardSpec = RewardSpec()
    costs: CostsSpec = CostsSpec()
    timing: TimingSpec | None = None
    motion: MotionSpec = MotionSpec()
    stop: StopSpec = StopSpec()
    prior: PriorSpec = PriorSpec()

    @property
    def zoom_levels(self) -> tuple[int, ...]:
        return tuple(sorted(z.level for z in self.zoom))

    def curve(self, level: int) -> Curve:
        return self.detection.curve[str(level)]

    def to_toml(self) -> str:
        """The scenario as TOML text; ``parse_scenario(s.to_toml())`` gives an equal scenario."""
        return _to_toml(self)


# ---------------------------------------------------------------------------- loading


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; a ``detection.model`` path is relative to the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read the scenario file: {exc.strerror or exc}", str(p)) from None
    return parse_scenario(text, str(p), base_dir=p.parent)


#: The scenarios shipped with the package (``armsearch/data/NAME.toml``), the default first.
BUILTIN_SCENARIOS: tuple[str, ...] = ("seed-box", "production-line", "coupler")
DEFAULT_SCENARIO = "seed-box"


def builtin_scenario(name: str = DEFAULT_SCENARIO) -> Scenario:
    """A scenario shipped with the package, by name (see :data:`BUILTIN_SCENARIOS`)."""
    if name not in BUILTIN_SCENARIOS:
        raise ScenarioError(f"no built-in scenario {name!r}; built-in scenarios: {', '.join(BUILTIN_SCENARIOS)} "
                            "(or give the path of a scenario TOML file)")
    resource = resources.files("armsearch") / "data" / f"{name}.toml"
    return parse_scenario(resource.read_text(encoding="utf-8"), f"armsearch/data/{name}.toml")


def default_scenario() -> Scenario:
    """The paper's 2:1 box on a 6 x 8 lattice (``armsearch/data/seed-box.toml``)."""
    return builtin_scenario(DEFAULT_SCENARIO)


def scenario_by_name_or_path(value: str | Path | None) -> Scenario:
    """A built-in scenario by name, or a scenario file (a path that exists wins over a built-in name);
    None gives the default scenario."""
    if value is None:
        return default_scenario()
    if not Path(value).exists():
        if str(value) in BUILTIN_SCENARIOS:
            return builtin_scenario(str(value))
        raise ScenarioError(f"no such scenario file, and no built-in scenario of that name (built-in: "
                            f"{', '.join(BUILTIN_SCENARIOS)})", str(value))
    return load_scenario(value)


def parse_scenario(text: str, source: str = "<scenario>", base_dir: str | Path | None = None) -> Scenario:
    """Validate scenario TOML text; raises :class:`ScenarioError` listing every problem by key."""
    return scenario_from_dict(_read_toml(text, source), source, base_dir)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<scenario>",
                       base_dir: str | Path | None = None) -> Scenario:
    """Validate a scenario given as the dictionary a TOML file parses to (same checks as a file)."""
    data = copy.deepcopy(dict(data))
    detection = data.get("detection")
    detection_origin = "detection."
    if isinstance(detection, dict) and "model" in detection:
        data["detection"], detection_origin = _load_detection_file(detection, base_dir, source)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_errors(exc, Scenario), source) from None
    problems = _check_consistency(scenario, detection_origin)
    if problems:
        raise ScenarioError(problems, source)
    return scenario


def _read_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", source) from None


def _load_detection_file(table: dict[str, Any], base_dir: str | Path | None, source: str
                         ) -> tuple[dict[str, Any], str]:
    model = table["model"]
    others = sorted(set(table) - {"model"})
    if others:
        raise ScenarioError(f"detection: give either model = {model!r} or the inline keys, not both "
                            f"(found also: {', '.join(others)})", source)
    if not isinstance(model, str) or not model:
        raise ScenarioError(f"detection.model: expected a file name string, got {model!r}", source)
    path = Path(model)
    if not path.is_absolute():
        if base_dir is None:
            raise ScenarioError(f"detection.model: the relative path {model!r} needs the scenario's directory; "
                                "use load_scenario(path) or pass base_dir", source)
        path = Path(base_dir) / path
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"detection.model: cannot read {str(path)!r}: {exc.strerror or exc}", source) from None
    data = _read_toml(text, str(path))
    try:
        spec = DetectionFileSpec.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_errors(exc, DetectionFileSpec), str(path)) from None
    loaded: dict[str, Any] = {"false_alarm": spec.false_alarm, "curve": spec.curve}
    if spec.network is not None:
        loaded["network"] = spec.network
    return loaded, f"{path}: "


# ---------------------------------------------------------------------------- error messages


def _model_at(root: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The table class reached by following ``loc`` from ``root`` (list indices are skipped)."""
    cls: Any = root
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or part not in cls.model_fields:
            return None
        cls = _table_type(cls.model_fields[part].annotation)
    return cls if isinstance(cls, type) and issubclass(cls, BaseModel) else None


def _table_type(annotation: Any) -> Any:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _table_type(typing.get_args(annotation)[0])
    if origin in (tuple, list, typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _table_type(arg)
            if found is not None:
                return found
    return None


def _format_errors(exc: ValidationError, root: type[BaseModel]) -> list[str]:
    problems = []
    for error in exc.errors(include_url=False):
        loc = tuple(error["loc"])
        key = ".".join(str(p) for p in loc) or "(top level)"
        kind = error["type"]
        given = error.get("input")
        if kind == "extra_forbidden":
            parent = _model_at(root, loc[:-1])
            allowed = ", ".join(parent.model_fields) if parent else "?"
            problems.append(f"{key}: unknown key (allowed: {allowed})")
        elif kind == "missing":
            problems.append(f"{key}: required key is missing")
        elif kind == "literal_error":
            problems.append(f"{key}: got {given!r} (allowed: {error['ctx']['expected']})")
        else:
            message = str(error["msg"]).removeprefix("Value error, ")
            shown = "" if isinstance(given, dict) else f" (got {given!r})"
            problems.append(f"{key}: {message}{shown}")
    return problems


# ---------------------------------------------------------------------------- cross-field checks


def _check_consistency(s: Scenario, detection_origin: str) -> list[str]:
    problems: list[str] = []
    seen: dict[int, int] = {}
    for i, z in enumerate(s.zoom):
        if z.level in seen:
            problems.append(f"zoom.{i}.level: zoom level {z.level} is defined twice (also at zoom.{seen[z.level]})")
        seen.setdefault(z.level, i)
    levels = ", ".join(str(k) for k in sorted(seen))
    for key, curve in s.detection.curve.items():
        where = f"{detection_origin}curve.{key}"
        if not key.isdigit() or str(int(key)) != key:
            problems.append(f"{where}: curve keys are zoom levels (integers); defined levels: {levels}")
            continue
        if int(key) not in seen:
            problems.append(f"{where}: zoom level {key} is not defined; defined levels: {levels}")
        if not curve:
            problems.append(f"{where}: the curve is empty; give [[max distance, P(O1)], ...]")
        for j in range(1, len(curve)):
            if curve[j][0] <= curve[j - 1][0]:
                problems.append(f"{where}.{j}.0: distances must be strictly increasing, but {curve[j][0]:g} "
                                f"follows {curve[j - 1][0]:g}")
    for level in sorted(seen):
        if str(level) not in s.detection.curve:
            problems.append(f"{detection_origin}curve: no curve for zoom level {level}; add "
                            f"{level} = [[max distance, P(O1)], ...]")
    angles: dict[int, int] = {}
    for i, o in enumerate(s.object.orientations):
        if o % 90:
            problems.append(f"object.orientations.{i}: {o} degrees is not a multiple of 90; a footprint on the "
                            "lattice lies at 0, 90, 180 or 270 degrees")
        elif o in angles:
            problems.append(f"object.orientations.{i}: {o} degrees is listed twice (also at "
                            f"object.orientations.{angles[o]})")
        angles.setdefault(o, i)
    rows, cols = s.lattice.rows, s.lattice.cols
    fitting = [o for o in angles if o % 90 == 0
               and footprint_shape(s.object.size_blocks, o)[0] <= rows
               and footprint_shape(s.object.size_blocks, o)[1] <= cols]
    length, width = s.object.size_blocks
    if angles and all(o % 90 == 0 for o in angles) and not fitting:
        problems.append(f"object.size_blocks: a {length}x{width} object does not fit on the {rows}x{cols} lattice "
                        f"at any of the orientations {', '.join(map(str, angles))}")
    if s.viewpoints.home_m is not None and not all(math.isfinite(v) for v in s.viewpoints.home_m):
        problems.append("viewpoints.home_m: coordinates must be finite")
    problems += _check_prior(s, fitting)
    problems += _check_motion(s.motion)
    return problems


def _check_motion(m: MotionSpec) -> list[str]:
    if m.kind == "static":
        given = [key for key, value in (("axis", m.axis != "cols"), ("speeds_m_s", m.speeds_m_s is not None),
                                        ("speed_probabilities", m.speed_probabilities is not None),
                                        ("slip", m.slip != 0.0), ("resolution", m.resolution != 4)) if value]
        return [f"motion.{key}: applies to kind = \"drift\" only (this scenario's motion is static)"
                for key in given]
    if m.speeds_m_s is None:
        return ["motion.speeds_m_s: required for kind = \"drift\"; give the possible speeds, e.g. [0.02, 0.04]"]
    problems = []
    if len(set(m.speeds_m_s)) != len(m.speeds_m_s):
        problems.append(f"motion.speeds_m_s: a speed is listed twice in {list(m.speeds_m_s)}")
    if m.speed_probabilities is not None:
        if len(m.speed_probabilities) != len(m.speeds_m_s):
            problems.append(f"motion.speed_probabilities: {len(m.speed_probabilities)} values for "
                            f"{len(m.speeds_m_s)} speeds; give one probability per speed")
        elif abs(math.fsum(m.speed_probabilities) - 1.0) > 1e-9:
            problems.append(f"motion.speed_probabilities: they sum to {math.fsum(m.speed_probabilities):.12g}; "
                            "they must sum to 1")
    return problems


def _check_prior(s: Scenario, fitting: list[int]) -> list[str]:
    weights = s.prior.weights
    if weights is None:
        return []
    rows, cols = s.lattice.rows, s.lattice.cols
    problems = []
    if len(weights) != rows:
        problems.append(f"prior.weights: {len(weights)} rows given, the lattice has {rows}")
    for i, row in enumerate(weights):
        if len(row) != cols:
            problems.append(f"prior.weights.{i}: {len(row)} values given, the lattice has {cols} columns")
        for j, w in enumerate(row):
            if w < 0:
                problems.append(f"prior.weights.{i}.{j}: weight {w:g} is negative; weights must be >= 0")
    if problems or not fitting:
        return problems
    # every placement weight 0? A placement weighs the mean of its blocks' weights.
    grid = np.asarray(weights, dtype=float)
    positive = grid > 0
    for o in fitting:
        h, w = footprint_shape(s.object.size_blocks, o)
        window = np.lib.stride_tricks.sliding_window_view(positive, (h, w)).any(axis=(2, 3))
        if window.any():
            return []
    return ["prior.weights: every placement gets weight 0 (no placement covers a block with a positive weight)"]


# ---------------------------------------------------------------------------- writing


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F else ch
                         for ch in escaped) + '"'


def _table(name: str, model: BaseModel, skip: tuple[str, ...] = ()) -> list[str]:
    lines = [f"[{name}]"]
    for key, value in model.model_dump().items():
        if key not in skip and value is not None:
            lines.append(f"{key} = {_value(value)}")
    return [*lines, ""]


def nested_toml_tables(name: str, table: Mapping[str, Any]) -> list[str]:
    """``[name]`` with the scalar and list keys of ``table``, then one ``[name.key]`` table per nested dict."""
    lines = [f"[{name}]"]
    nested = {}
    for key, value in table.items():
        if isinstance(value, Mapping):
            nested[key] = value
        else:
            lines.append(f"{_toml_string(str(key))} = {_value(value)}")
    lines.append("")
    for key, value in nested.items():
        lines += nested_toml_tables(f"{name}.{_toml_string(str(key))}", value)
    return lines


def _to_toml(s: Scenario) -> str:
    lines = [f"name = {_value(s.name)}", *([f"description = {_value(s.description)}"] if s.description else []),
             f"discount = {_value(s.discount)}", ""]
    lines += _table("lattice", s.lattice)
    lines += _table("object", s.object)
    for z in s.zoom:
        lines += ["[[zoom]]", f"level = {z.level}", f"view_blocks = {z.view_blocks}",
                  f"height_m = {_value(z.height_m)}", ""]
    lines += _table("viewpoints", s.viewpoints)
    lines += ["[detection]", f"false_alarm = {_value(s.detection.false_alarm)}", "", "[detection.curve]"]
    lines += [*(f"{_toml_string(k)} = {_value(c)}" for k, c in s.detection.curve.items()), ""]
    if s.detection.network is not None:
        lines += nested_toml_tables("detection.network", s.detection.network)
    lines += _table("reward", s.reward)
    lines += _table("costs", s.costs)
    if s.timing is not None:
        lines += _table("timing", s.timing)
    if s.motion != MotionSpec():
        lines += _table("motion", s.motion)
    lines += _table("stop", s.stop)
    if s.prior.weights is not None:
        lines += ["[prior]", "weights = [", *(f"    {_value(row)}," for row in s.prior.weights), "]", ""]
    return "\n".join(lines)
