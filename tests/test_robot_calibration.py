"""Calibration of the detection model from measurements (armsearch.robot.calibration, issue 5).

A fake world and a fake detector that sees the object with a known probability per zoom and distance
(false alarms at a known rate) stand in for pybullet: the fit must recover those numbers within its
intervals. One slow optional test runs the real pybullet world and detector when they import.
"""

from __future__ import annotations

import math
import sqlite3
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from armsearch.pomdp.errors import ArmsearchError
from armsearch.robot.calibration import (
    CalibrationError,
    DetectionFit,
    Measurement,
    MeasurementStore,
    beta_interval,
    collect_measurements,
    fit_detection,
    in_view_distance,
    view_distances,
)
from armsearch.robot.geometry import view_square
from armsearch.robot.interfaces import CameraImage, CameraPose, Detection, Intrinsics, UnreachablePose
from armsearch.search.detection import SEEN
from armsearch.search.scenario import DetectionFileSpec, default_scenario, load_scenario
from armsearch.search.structured import SearchModel

FALSE_ALARM = 0.05
BASE = {1: 0.90, 2: 0.85, 3: 0.80}
SAMPLES = 400
LIGHTS = ("dim", "normal", "bright")
SEEN_CUES = {"lighting": 1, "colour": 2, "shape_size": 3, "texture": 1}
UNSEEN_CUES = {"lighting": 1, "colour": 0, "shape_size": 0, "texture": 0}


def true_rate(level: int, distance: float | None) -> float:
    """The fake detector's P(O1): falls by 0.08 per block of distance; FALSE_ALARM out of view."""
    return FALSE_ALARM if distance is None else BASE[level] - 0.08 * distance


# ---------------------------------------------------------------------------- fakes


class FakeArm:
    def __init__(self, world: FakeWorld) -> None:
        self.world = world

    def move_camera(self, pose: CameraPose) -> CameraPose:
        if self.world.viewpoint in self.world.unreachable:
            raise UnreachablePose(f"fake arm: viewpoint {self.world.viewpoint} is out of reach")
        self.world.pose = pose
        return pose


class FakeCamera:
    def __init__(self, world: FakeWorld) -> None:
        self.world = world

    def capture(self) -> CameraImage:
        return CameraImage(np.zeros((4, 4, 3), np.uint8), Intrinsics.from_fov(4, 4, 60.0), self.world.pose)


class FakeWorld:
    """Draws, on place(), the uniform the detector thresholds and a lighting label."""

    def __init__(self, search: SearchModel, unreachable: Iterable[int] = ()) -> None:
        self.search = search
        self.unreachable = set(unreachable)
        self.arm, self.camera = FakeArm(self), FakeCamera(self)
        self.truth, self.viewpoint, self.u, self.lighting = -1, -1, 0.0, "normal"
        self.pose = CameraPose((0.0, 0.0, 0.5))

    def place(self, hypothesis: int, rng: np.random.Generator) -> None:
        self.truth = hypothesis
        self.u = float(rng.random())
        self.lighting = str(rng.choice(LIGHTS))

    def set_zoom(self, viewpoint: int) -> None:
        self.viewpoint = viewpoint

    def viewpoint_pose(self, viewpoint: int) -> CameraPose:
        return CameraPose((0.01 * viewpoint, 0.0, float(self.search.viewpoints.height_m[viewpoint])))


class FakeDetector:
    """Sees the object iff the world's uniform falls below true_rate(zoom, distance)."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world

    def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
        w, search = self.world, self.world.search
        assert np.array_equal(view_blocks, view_square(search, w.viewpoint)) and image.pose == w.pose
        d = in_view_distance(search, w.truth, w.viewpoint)
        p = true_rate(int(search.viewpoints.level[w.viewpoint]), d)
        seen = w.u < p
        blocks = () if d is None or not seen else tuple(
            int(b) for b in np.intersect1d(search.placements.blocks_of(w.truth), view_blocks))
        # cues in the vocabulary of armsearch.robot.bayesnet (state indices): the object's colour, size and
        # texture when seen, no blob otherwise; the lighting label as the lighting cue
        cues = {"lighting": LIGHTS.index(w.lighting), "colour": 2 * seen, "shape_size": 3 * seen, "texture": seen}
        return Detection(seen, p, blocks, tuple(10 for _ in blocks), {k: int(v) for k, v in cues.items()})


class FakeNetwork:
    """P(present | the full cue tuple), Laplace-smoothed: a stand-in for the Bayesian network."""

    def __init__(self, table: dict[str, list[float]]) -> None:
        self.table = table

    @staticmethod
    def _key(cues: dict[str, int]) -> str:
        return ",".join(f"{k}={v}" for k, v in sorted(cues.items()))

    @classmethod
    def fit(cls, records: Iterable[tuple[dict[str, int], bool]], prior_count: float = 1.0) -> FakeNetwork:
        table: dict[str, list[float]] = {}
        for cues, present in records:
            counts = table.setdefault(cls._key(cues), [prior_count, 2 * prior_count])
            counts[0] += float(present)
            counts[1] += 1.0
        return cls(table)

    def posterior(self, cues: dict[str, int]) -> float:
        present, total = self.table.get(self._key(cues), [1.0, 2.0])
        return present / total

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "fake", "table": {k: list(v) for k, v in self.table.items()}}


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def seed_model() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


def collect(search: SearchModel, path: Path, samples: int, **kwargs: Any) -> Any:
    world = FakeWorld(search, kwargs.pop("unreachable", ()))
    with MeasurementStore(path) as store:
        return collect_measurements(search, world, FakeDetector(world), samples, store, backend="fake", **kwargs)


@pytest.fixture(scope="module")
def collected(seed_model: SearchModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("calibration") / "measurements.db"
    result = collect(seed_model, path, SAMPLES, seed=3)
    assert (result.stored, result.skipped_existing, result.faults) == (SAMPLES, 0, 0)
    return path


@pytest.fixture(scope="module")
def fit(collected: Path) -> DetectionFit:
    with MeasurementStore(collected, create=False) as store:
        return fit_detection(store, network_type=FakeNetwork)


# ---------------------------------------------------------------------------- distances


def test_in_view_distance_agrees_with_the_likelihood(seed_model: SearchModel) -> None:
    m = seed_model
    seen = m.likelihood_table()[:, SEEN, :]
    table = view_distances(m)
    for v in range(m.n_viewpoints):
        level = int(m.viewpoints.level[v])
        for h in range(m.n_hypotheses):
            d = in_view_distance(m, h, v)
            if d is None:
                assert math.isnan(table[v, h])
                assert seen[v, h] == pytest.approx(m.detection.false_alarm, abs=1e-12)
            else:
                assert table[v, h] == pytest.approx(d, abs=1e-12)
                assert seen[v, h] == pytest.approx(m.detection.p_seen(level, d), abs=1e-12)
    assert in_view_distance(m, m.absent_index, 0) is None
    assert np.isnan(table[:, m.absent_index]).all()


def test_in_view_distance_examples(seed_model: SearchModel) -> None:
    m = seed_model
    h = m.placements.index(2, 3, 0)                           # horizontal box on r2c3, r2c4
    assert in_view_distance(m, h, m.viewpoints.index((2, 4), 1)) == 0.0
    assert in_view_distance(m, h, m.viewpoints.index((4, 5), 3)) == pytest.approx(math.sqrt(5))
    assert in_view_distance(m, h, m.viewpoints.index((4, 4), 2)) is None
    with pytest.raises(CalibrationError, match="hypothesis 999"):
        in_view_distance(m, 999, 0)


# ---------------------------------------------------------------------------- collect + fit


def test_rows_record_truth_and_detection(collected: Path, seed_model: SearchModel) -> None:
    with MeasurementStore(collected, create=False) as store:
        (run,) = store.runs()
        rows = store.measurements(run.run_key)
    assert run.samples_requested == SAMPLES and run.stored == SAMPLES and run.backend == "fake" and run.seed == 3
    assert run.scenario_toml == seed_model.scenario.to_toml()
    assert [r.sample for r in rows] == list(range(SAMPLES))
    for r in rows:
        d = in_view_distance(seed_model, r.hypothesis, r.viewpoint)
        assert r.in_view == (d is not None) and r.distance == d
        assert r.zoom == seed_model.viewpoints.level[r.viewpoint]
        assert r.viewpoint_name == seed_model.viewpoint_names[r.viewpoint]
        assert r.cues == (SEEN_CUES if r.seen else UNSEEN_CUES) | {"lighting": LIGHTS.index(r.lighting)}
        assert r.confidence == pytest.approx(true_rate(r.zoom, d))
        assert set(r.detected_blocks or ()) <= set(view_square(seed_model, r.viewpoint).tolist())
    even = [r for r in rows if r.sample % 2 == 0]
    assert all(r.in_view for r in even)                       # viewpoint first, then a placement in its view
    assert not all(r.in_view for r in rows[1::2])             # prior draws give false-alarm data


def test_fit_recovers_the_true_rates(fit: DetectionFit) -> None:
    assert sorted(fit.curves) == [1, 2, 3]
    expected = {1: [0.0], 2: [0.0, 1.0, math.sqrt(2)], 3: [0.0, 1.0, math.sqrt(2), 2.0, math.sqrt(5), math.sqrt(8)]}
    truths, inside = [], []
    for level, steps in fit.curves.items():
        assert [s[0] for s in steps] == pytest.approx(expected[level])
        truths += [(true_rate(level, s[0]), s, fit.seen_counts[level][i]) for i, s in enumerate(steps)]
    mean, low, high, n = fit.false_alarm
    truths.append((FALSE_ALARM, (None, mean, low, high, n), fit.false_alarm_seen))
    a, b = fit.prior
    for truth, (_, mean, low, high, n), seen in truths:
        assert 0 < low <= mean <= high < 1 and n > 0
        assert mean == pytest.approx((a + seen) / (a + b + n))
        inside.append(low <= truth <= high)
        wide = stats.beta.ppf([0.0005, 0.9995], a + seen, b + n - seen)
        assert wide[0] <= truth <= wide[1], (truth, mean, n)  # every truth inside the 99.9 % interval
    assert sum(inside) >= len(inside) - 2                      # and (nearly) all inside the 95 % ones
    counted = sum(s[4] for c in fit.curves.values() for s in c) + fit.false_alarm[3]
    assert fit.samples == SAMPLES and fit.faults == 0 and counted == SAMPLES


def test_verdicts_come_from_the_network(collected: Path, fit: DetectionFit) -> None:
    net = FakeNetwork.fit([])
    net.table = {k: list(v) for k, v in fit.network["table"].items()}
    assert net.posterior(SEEN_CUES) > 0.9 and net.posterior(UNSEEN_CUES) < 0.5
    with MeasurementStore(collected, create=False) as store:
        strict = fit_detection(store, network_type=FakeNetwork, threshold=0.995)
    # no cue tuple reaches 0.995, so every verdict is O2: the rates collapse to the prior's 1 / (n + 2)
    for steps in strict.curves.values():
        for _, mean, _, _, n in steps:
            assert mean == pytest.approx(1.0 / (n + 2))
    assert strict.false_alarm[0] == pytest.approx(1.0 / (strict.false_alarm[3] + 2))


def test_fit_writes_a_detection_model_a_scenario_loads(fit: DetectionFit, tmp_path: Path) -> None:
    text = fit.to_toml()
    data = tomllib.loads(text)
    spec = DetectionFileSpec.model_validate(data)
    assert spec.false_alarm == fit.false_alarm[0] and spec.network == fit.network
    assert set(data) == {"description", "false_alarm", "curve", "network", "intervals"}
    iv = data["intervals"]
    assert iv["confidence"] == 0.95 and iv["beta_prior"] == [1.0, 1.0] and iv["run_key"] == fit.run_key
    assert iv["curve"]["3"]["n"] == [s[4] for s in fit.curves[3]]
    assert iv["false_alarm"]["low"] == fit.false_alarm[1]
    fit.write(tmp_path / "detection.toml")
    scenario_text = default_scenario().to_toml().split("[detection]")
    tail = scenario_text[1].split("[reward]")[1]
    (tmp_path / "scenario.toml").write_text(scenario_text[0] + '[detection]\nmodel = "detection.toml"\n\n[reward]'
                                            + tail, encoding="utf-8")
    scenario = load_scenario(tmp_path / "scenario.toml")
    model = SearchModel.from_scenario(scenario)
    assert model.detection == fit.detection_model()
    assert scenario.detection.network == fit.network
    assert model.detection.false_alarm == fit.false_alarm[0]
    assert not any(n.startswith("zoom 3: the curve ends") for n in model.notes)  # the fit covers every distance
    # every in-view pair gets the fitted step of its distance
    d = view_distances(model)
    v, h = np.argwhere(~np.isnan(d))[17]
    level = int(model.viewpoints.level[v])
    step = next(s for s in fit.curves[level] if abs(s[0] - d[v, h]) < 1e-9)
    assert model.likelihood(int(v), SEEN)[h] == pytest.approx(step[1])


def test_plot_writes_a_png(fit: DetectionFit, tmp_path: Path) -> None:
    path = fit.plot(tmp_path / "fit.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


# ---------------------------------------------------------------------------- resume, faults, runs


def test_resume_after_an_interrupt_equals_an_uninterrupted_run(seed_model: SearchModel, tmp_path: Path) -> None:
    whole = collect(seed_model, tmp_path / "whole.db", 60, seed=7)
    assert whole.stored == 60
    calls: list[int] = []

    def interrupt(row: Measurement) -> None:
        calls.append(row.sample)
        if len(calls) == 25:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(seed_model, tmp_path / "split.db", 60, seed=7, on_sample=interrupt)
    with MeasurementStore(tmp_path / "split.db") as store:
        assert store.stored_samples(whole.run_key) == set(range(25))
    resumed = collect(seed_model, tmp_path / "split.db", 60, seed=7)
    assert (resumed.run_key, resumed.stored, resumed.skipped_existing) == (whole.run_key, 35, 25)
    with MeasurementStore(tmp_path / "whole.db") as a, MeasurementStore(tmp_path / "split.db") as b:
        assert a.measurements(whole.run_key) == b.measurements(whole.run_key)
        assert b.run(whole.run_key).stored == 60
    again = collect(seed_model, tmp_path / "split.db", 60, seed=7)   # nothing left to do
    assert (again.stored, again.skipped_existing) == (0, 60)


def test_robot_faults_are_rows_and_do_not_stop_the_run(seed_model: SearchModel, tmp_path: Path) -> None:
    bad = set(range(0, seed_model.n_viewpoints, 3))
    result = collect(seed_model, tmp_path / "m.db", 80, unreachable=bad)
    with MeasurementStore(tmp_path / "m.db") as store:
        rows = store.measurements(result.run_key)
        assert store.run(result.run_key).faults == result.faults
    faulty = [r for r in rows if r.fault is not None]
    assert len(rows) == 80 and result.faults == len(faulty) > 0
    assert all(r.viewpoint in bad for r in faulty) and all(r.viewpoint not in bad for r in rows if r.fault is None)
    assert all(r.fault.startswith("UnreachablePose:") and r.seen is None and r.cues is None for r in faulty)


def test_several_runs_need_a_run_key(seed_model: SearchModel, collected: Path, tmp_path: Path) -> None:
    path = tmp_path / "two.db"
    first = collect(seed_model, path, SAMPLES, seed=3)
    second = collect(seed_model, path, 10, seed=4)
    assert first.run_key != second.run_key
    with MeasurementStore(path) as store:
        with pytest.raises(CalibrationError, match="2 runs are stored") as info:
            fit_detection(store, network_type=FakeNetwork)
        assert first.run_key in str(info.value) and second.run_key in str(info.value)
        chosen = fit_detection(store, run_key=first.run_key, network_type=FakeNetwork)
        with pytest.raises(CalibrationError, match="no run 'nope'"):
            fit_detection(store, run_key="nope", network_type=FakeNetwork)
    with MeasurementStore(collected, create=False) as store:
        assert chosen == fit_detection(store, network_type=FakeNetwork)  # same seed, same rows, same fit


def test_too_few_samples_say_what_to_add(seed_model: SearchModel, tmp_path: Path) -> None:
    collect(seed_model, tmp_path / "few.db", 12)
    with MeasurementStore(tmp_path / "few.db") as store, pytest.raises(CalibrationError) as info:
        fit_detection(store, network_type=FakeNetwork)
    message = str(info.value)
    assert "cannot be fitted" in message and "zoom 3, distance 2.83: no in-view snapshot" in message
    assert "more samples" in message


def test_no_cues_fall_back_to_the_stored_verdicts(seed_model: SearchModel, collected: Path, tmp_path: Path) -> None:
    path = tmp_path / "nocues.db"
    with MeasurementStore(collected, create=False) as src, MeasurementStore(path) as dst:
        run = src.runs()[0]
        dst.ensure_run(run.run_key, scenario_name=run.scenario_name, scenario_toml=run.scenario_toml,
                       backend=run.backend, seed=run.seed, samples_requested=run.samples_requested)
        for m in src.measurements(run.run_key):
            dst.add(Measurement(**{**m.__dict__, "cues": {}}))
        plain = fit_detection(dst)
        assert plain.network == {} and "as stored" in plain.description
        assert "[network]" not in plain.to_toml()
        with_net = fit_detection(src, network_type=FakeNetwork)
    assert plain.curves == with_net.curves  # the network's verdict is the stored one here


def test_the_store_is_append_only(collected: Path, seed_model: SearchModel) -> None:
    with MeasurementStore(collected, create=False) as store:
        run = store.runs()[0]
        row = store.measurements(run.run_key)[0]
        with pytest.raises(CalibrationError, match="already stored"):
            store.add(row)
        with pytest.raises(CalibrationError, match="another scenario"):
            store.ensure_run(run.run_key, scenario_name=run.scenario_name, scenario_toml="other", backend="fake",
                             seed=run.seed, samples_requested=1)
        assert store.run(run.run_key).stored == SAMPLES


@pytest.mark.parametrize("content", [b"this is not a database at all" * 40, b"\x00\x01garbage"])
def test_a_non_database_file_is_an_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "notes.db"
    path.write_bytes(content)
    with pytest.raises(ArmsearchError, match=r"notes\.db: not an SQLite measurements file"):
        MeasurementStore(path)


def test_a_foreign_sqlite_file_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE runs (run_id INTEGER)")
    db.close()
    with pytest.raises(ArmsearchError, match=r"other\.db: an SQLite file that is not an armsearch measurements file"):
        MeasurementStore(path)
    with pytest.raises(CalibrationError, match=r"missing\.db: no such measurements file"):
        MeasurementStore(tmp_path / "missing.db", create=False)
    assert not (tmp_path / "missing.db").exists()


def test_bad_arguments_are_errors(seed_model: SearchModel, collected: Path, tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="seed must be"):
        collect(seed_model, tmp_path / "a.db", 5, seed=-1)
    with MeasurementStore(collected, create=False) as store:
        with pytest.raises(CalibrationError, match="threshold"):
            fit_detection(store, threshold=0.0, network_type=FakeNetwork)
        with pytest.raises(CalibrationError, match="Beta prior"):
            fit_detection(store, prior=(0.0, 1.0), network_type=FakeNetwork)

    class FloatCues(FakeDetector):
        def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
            d = super().detect(image, view_blocks)
            return Detection(d.seen, d.confidence, d.blocks, d.pixels, {"colour": 0.5})  # type: ignore[dict-item]

    world = FakeWorld(seed_model)
    with MeasurementStore(tmp_path / "b.db") as store, pytest.raises(CalibrationError, match="cue 'colour'"):
        collect_measurements(seed_model, world, FloatCues(world), 3, store)


# ---------------------------------------------------------------------------- Beta intervals


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 500), st.integers(0, 500), st.floats(0.1, 10.0), st.floats(0.1, 10.0),
       st.sampled_from([0.95, 0.99]))
def test_beta_intervals_bracket_the_mean(s: int, extra: int, a: float, b: float, confidence: float) -> None:
    # not true of every Beta at every level (Beta(1, 0.125) has its mean above its 75 % quantile), but of
    # the fit's 95 % intervals for priors >= 0.1
    n = s + extra
    mean, low, high = (float(x) for x in beta_interval(s, n, (a, b), confidence))
    assert 0.0 <= low <= mean <= high <= 1.0
    assert mean == pytest.approx((a + s) / (a + b + n))
    tail = (1 - confidence) / 2
    cdf = stats.beta.cdf([low, high], a + s, b + extra)
    assert low == 0.0 or cdf[0] == pytest.approx(tail, abs=1e-6)        # ppf may round a quantile onto 0 or 1
    assert high == 1.0 or cdf[1] == pytest.approx(1 - tail, abs=1e-6)


def test_beta_intervals_narrow_with_data() -> None:
    _, low, high = beta_interval(np.array([5, 50, 500]), np.array([10, 100, 1000]))
    assert np.all(np.diff(high - low) < 0)


# ---------------------------------------------------------------------------- the real robot (optional)


def test_the_real_cue_network_fits_when_present(collected: Path, fit: DetectionFit) -> None:
    bayesnet = pytest.importorskip("armsearch.robot.bayesnet")
    with MeasurementStore(collected, create=False) as store:
        fitted = fit_detection(store)
    network = bayesnet.CueNetwork.from_dict(fitted.network)
    assert network.records == SAMPLES and network.posterior(UNSEEN_CUES) < 0.5 < network.posterior(SEEN_CUES)
    # the cues decide the verdict under either network: the same rates as with the stand-in
    assert fitted.curves == fit.curves and fitted.false_alarm == fit.false_alarm
    assert DetectionFileSpec.model_validate(tomllib.loads(fitted.to_toml())).network == fitted.network


@pytest.mark.slow
def test_collect_with_the_pybullet_world_and_detector(seed_model: SearchModel, tmp_path: Path) -> None:
    world_mod = pytest.importorskip("armsearch.robot.world")
    detector_mod = pytest.importorskip("armsearch.robot.detector")

    def run(path: Path, samples: int) -> tuple[Any, list[Measurement]]:
        world = world_mod.PybulletWorld(seed_model, world_mod.WorldConfig(pixels=64), seed=0)
        try:
            block = seed_model.lattice.block_m
            detector = detector_mod.ColourShapeDetector(world.frame, (2 * block, block),
                                                        object_rgb=world.config.object_rgb,
                                                        object_height_m=world.config.object_height_m)
            with MeasurementStore(path) as store:
                result = collect_measurements(seed_model, world, detector, samples, store, seed=1)
                return result, store.measurements(result.run_key)
        finally:
            world.close()

    result, rows = run(tmp_path / "real.db", 40)
    assert result.stored == 40 and len(rows) == 40
    ok = [r for r in rows if r.fault is None]
    assert len(ok) >= 30
    for r in ok:
        assert r.in_view == (in_view_distance(seed_model, r.hypothesis, r.viewpoint) is not None)
        assert r.lighting in LIGHTS and isinstance(r.seen, bool) and r.cues
        assert set(r.detected_blocks or ()) <= set(view_square(seed_model, r.viewpoint).tolist())
    # the detector must do better than chance: in view it says O1 more often than out of view
    assert np.mean([r.seen for r in ok if r.in_view]) > np.mean([r.seen for r in ok if not r.in_view])
    # a run resumed in a fresh world stores what the uninterrupted one did
    run(tmp_path / "split.db", 15)
    resumed, again = run(tmp_path / "split.db", 40)
    assert (resumed.stored, resumed.skipped_existing) == (25, 15) and again == rows
