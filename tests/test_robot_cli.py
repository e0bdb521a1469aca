"""The robot commands: `run --backend pybullet`, `calibrate collect` and `calibrate fit` (CliRunner)."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from armsearch.cli.main import app
from armsearch.robot.runlog import RunLog
from armsearch.search import SearchModel, default_scenario
from armsearch.search.scenario import scenario_from_dict

runner = CliRunner()
SEARCH = SearchModel.from_scenario(default_scenario())
MODEL_KEYS = {"localized", "declared", "truth", "correct", "snapshots", "travel_m", "seconds", "stopped_by", "faults",
              "robot_seconds", "localize_seconds", "gone", "intercepted", "success", "final_truth", "reach"}


def last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def _interrupt_detector_after(monkeypatch: pytest.MonkeyPatch, calls: int) -> None:
    """Make the detector raise KeyboardInterrupt (a Ctrl-C) on call number ``calls + 1``."""
    from armsearch.robot import detector as detector_module

    original = detector_module.ColourShapeDetector.detect
    count = {"n": 0}

    def detect(self, image, view_blocks):  # type: ignore[no-untyped-def]
        count["n"] += 1
        if count["n"] > calls:
            raise KeyboardInterrupt
        return original(self, image, view_blocks)

    monkeypatch.setattr(detector_module.ColourShapeDetector, "detect", detect)


# ---------------------------------------------------------------------------- run --backend pybullet


@pytest.mark.slow
def test_run_pybullet_localizes_reaches_logs_and_animates(tmp_path: Path) -> None:
    gif, db = tmp_path / "search.gif", tmp_path / "run.db"
    result = runner.invoke(app, ["run", "--backend", "pybullet", "--planner", "greedy", "--seed", "7", "--pixels",
                                 "64", "--gif", str(gif), "--log", str(db), "--images", str(tmp_path / "img"),
                                 "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert set(summary) == MODEL_KEYS | {"reached", "removed_viewpoints", "contact_s"}
    assert summary["localized"] and summary["correct"] and summary["reached"] is True
    assert summary["faults"] == 0 and summary["removed_viewpoints"] == []
    assert summary["robot_seconds"] == pytest.approx(summary["contact_s"]) and summary["contact_s"] > 0
    assert "step  block  zoom" in result.stdout and "contact" in result.stdout
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == summary["snapshots"] + 2  # the start, one per snapshot, the push
    log = RunLog(db)
    (run,) = log.runs()
    assert run["status"] == "done" and run["reached"] is True and run["planner"] == "greedy" and run["seed"] == 7
    steps = log.steps(run["run_id"])
    assert len(steps) == summary["snapshots"]
    assert all((tmp_path / s["image_file"]).is_file() and s["image_file"].startswith("img") for s in steps)


@pytest.mark.slow
def test_run_pybullet_ctrl_c_exits_130_with_the_log_and_a_summary(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    _interrupt_detector_after(monkeypatch, 1)
    db = tmp_path / "run.db"
    result = runner.invoke(app, ["run", "--backend", "pybullet", "--planner", "greedy", "--seed", "7", "--pixels",
                                 "48", "--log", str(db)])
    assert result.exit_code == 130, result.output
    assert "interrupted after 1 snapshots" in result.stderr
    assert "run 1 (interrupted)" in result.stderr and str(db) in result.stderr
    log = RunLog(db)
    assert log.runs()[0]["status"] == "interrupted" and len(log.steps(1)) == 1


def test_run_rejects_robot_options_on_the_model_backend_and_unknown_backends(tmp_path: Path) -> None:
    result = runner.invoke(app, ["run", "--planner", "greedy", "--log", str(tmp_path / "r.db")])
    assert result.exit_code == 2 and "--log apply to --backend pybullet only" in result.stderr
    assert not (tmp_path / "r.db").exists()
    result = runner.invoke(app, ["run", "--backend", "gazebo"])
    assert result.exit_code == 2 and "model, pybullet" in result.stderr
    result = runner.invoke(app, ["run", "--backend", "pybullet", "--planner", "greedy", "--images", str(tmp_path)])
    assert result.exit_code == 2 and "give --log" in result.stderr
    result = runner.invoke(app, ["run", "--backend", "pybullet", "--planner", "greedy", "--pixels", "4"])
    assert result.exit_code == 2 and "--pixels 4" in result.stderr
    result = runner.invoke(app, ["run", "--backend", "pybullet", "--planner", "nope"])
    assert result.exit_code == 2 and "--planner: unknown planner 'nope'" in result.stderr


def test_model_backend_summary_gains_the_fault_count() -> None:
    result = runner.invoke(app, ["run", "--planner", "greedy", "--seed", "2", "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert set(summary) == MODEL_KEYS and summary["faults"] == 0


# ---------------------------------------------------------------------------- calibrate collect


@pytest.mark.slow
def test_collect_is_resumable_and_ctrl_c_keeps_what_it_wrote(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db = tmp_path / "m.db"
    args = ["calibrate", "collect", "--samples", "4", "--pixels", "32", "--out", str(db), "--seed", "3", "--json"]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    info = last_json(first.stdout)
    assert info["stored"] == 4 and info["skipped_existing"] == 0 and info["total"] == 4
    more = runner.invoke(app, [*args[:3], "6", *args[4:]])
    assert more.exit_code == 0, more.output
    assert last_json(more.stdout) | {"run_key": None} == {"out": str(db), "run_key": None, "stored": 2,
                                                          "skipped_existing": 4, "faults": 0, "total": 6}
    _interrupt_detector_after(monkeypatch, 2)
    cut = runner.invoke(app, [*args[:3], "10", *args[4:]])
    assert cut.exit_code == 130, cut.output
    assert "kept 8 measurements" in cut.stderr and "again to resume" in cut.stderr
    from armsearch.robot.calibration import MeasurementStore

    with MeasurementStore(db, create=False) as store:
        (run,) = store.runs()
        assert run.stored == 8 and sorted(store.stored_samples(run.run_key)) == list(range(8))


def test_collect_rejects_bad_arguments(tmp_path: Path) -> None:
    result = runner.invoke(app, ["calibrate", "collect", "--backend", "model", "--out", str(tmp_path / "m.db")])
    assert result.exit_code == 2 and "backends: pybullet" in result.stderr
    result = runner.invoke(app, ["calibrate", "collect", "--samples", "0", "--out", str(tmp_path / "m.db")])
    assert result.exit_code == 2 and "--samples 0" in result.stderr
    assert not (tmp_path / "m.db").exists()


# ---------------------------------------------------------------------------- calibrate fit


def _synthetic_measurements(path: Path, p_seen: float = 0.8, false_alarm: float = 0.1, per_cell: int = 12) -> dict:
    """A measurements file with ``per_cell`` rows in every (zoom, distance) cell of the built-in scenario,
    a fraction ``p_seen`` of them O1, and ``per_cell`` out-of-view rows with ``false_alarm`` O1."""
    from armsearch.robot.calibration import Measurement, MeasurementStore, run_key_for, view_distances

    toml = default_scenario().to_toml()
    key = run_key_for(SEARCH.name, toml, "synthetic", 0)
    distances = view_distances(SEARCH)
    cells: dict[tuple[int, float], tuple[int, int]] = {}
    out_of_view: tuple[int, int] | None = None
    for v in range(SEARCH.n_viewpoints):
        for h in range(SEARCH.placements.n_placements):
            d = distances[v, h]
            level = int(SEARCH.viewpoints.level[v])
            if np.isnan(d):
                out_of_view = out_of_view or (v, h)
            else:
                cells.setdefault((level, round(float(d), 9)), (v, h))
    assert out_of_view is not None
    seen_in, seen_out = round(p_seen * per_cell), round(false_alarm * per_cell)
    sample = 0
    with MeasurementStore(path) as store:
        store.ensure_run(key, scenario_name=SEARCH.name, scenario_toml=toml, backend="synthetic", seed=0,
                         samples_requested=per_cell * (len(cells) + 1))
        for (level, d), (v, h) in sorted(cells.items()):
            for k in range(per_cell):
                store.add(Measurement(key, sample, h, v, SEARCH.viewpoint_names[v], level, True, d, k < seen_in, 0.5,
                                      None, "normal", ()))
                sample += 1
        v, h = out_of_view
        for k in range(per_cell):
            store.add(Measurement(key, sample, h, v, SEARCH.viewpoint_names[v], int(SEARCH.viewpoints.level[v]),
                                  False, None, k < seen_out, 0.5, None, "normal", ()))
            sample += 1
    return {"cells": len(cells), "seen_in": seen_in, "seen_out": seen_out, "per_cell": per_cell, "key": key}


def test_fit_writes_a_loadable_detection_model_with_intervals_and_a_plot(tmp_path: Path) -> None:
    db = tmp_path / "m.db"
    made = _synthetic_measurements(db)
    output, plot = tmp_path / "detection.toml", tmp_path / "curves.png"
    result = runner.invoke(app, ["calibrate", "fit", str(db), "-o", str(output), "--plot", str(plot), "--json"])
    assert result.exit_code == 0, result.output
    info = last_json(result.stdout)
    assert info["run_key"] == made["key"] and info["samples"] == made["per_cell"] * (made["cells"] + 1)
    n, s = made["per_cell"], made["seen_in"]
    steps = [step for level in info["curves"].values() for step in level]
    assert len(steps) == made["cells"]
    for step in steps:  # Beta(1, 1) posterior of s O1 out of n
        assert step["n"] == n and step["mean"] == pytest.approx((1 + s) / (2 + n))
        assert step["low"] < step["mean"] < step["high"]
    assert info["false_alarm"]["mean"] == pytest.approx((1 + made["seen_out"]) / (2 + n))
    assert "95% interval" in result.stdout and "false alarm" in result.stdout
    assert plot.is_file() and iio.imread(plot).shape[0] > 100
    # the written file is a detection model a scenario can load
    data = default_scenario().model_dump(exclude_none=True)
    data["detection"] = {"model": output.name}
    loaded = scenario_from_dict(data, "test", base_dir=tmp_path)
    assert loaded.detection.false_alarm == pytest.approx(info["false_alarm"]["mean"])


def test_fit_refuses_to_overwrite_without_force_and_names_missing_files(tmp_path: Path) -> None:
    db = tmp_path / "m.db"
    _synthetic_measurements(db)
    output = tmp_path / "detection.toml"
    output.write_text("keep me")
    result = runner.invoke(app, ["calibrate", "fit", str(db), "-o", str(output)])
    assert result.exit_code == 2 and "--force" in result.stderr and output.read_text() == "keep me"
    result = runner.invoke(app, ["calibrate", "fit", str(db), "-o", str(output), "--force"])
    assert result.exit_code == 0, result.output
    assert output.read_text() != "keep me"
    assert output.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the curves, drawn by default
    elsewhere = tmp_path / "other.toml"
    result = runner.invoke(app, ["calibrate", "fit", str(db), "-o", str(elsewhere), "--no-plot"])
    assert result.exit_code == 0 and elsewhere.is_file() and not elsewhere.with_suffix(".png").exists()
    result = runner.invoke(app, ["calibrate", "fit", str(tmp_path / "none.db"), "-o", str(tmp_path / "d.toml")])
    assert result.exit_code == 2 and "no such measurements file" in " ".join(result.stderr.split())


def test_calibrate_help_lists_collect_and_fit() -> None:
    result = runner.invoke(app, ["calibrate", "--help"])
    assert result.exit_code == 0 and "collect" in result.stdout and "fit" in result.stdout


# ---------------------------------------------------------------------------- moving targets


@pytest.mark.slow
def test_calibrate_collect_and_fit_the_coupler_pin(tmp_path: Path) -> None:
    """The railway world's painted pin head is calibrated like the box: every (zoom, distance) cell of the
    coupler filled (the samples its collection scheme needs), and the fit loads into the scenario."""
    from armsearch.robot.calibration import samples_needed
    from armsearch.search.scenario import builtin_scenario

    coupler = builtin_scenario("coupler")
    db, output = tmp_path / "pin.db", tmp_path / "detection.toml"
    samples = samples_needed(SearchModel.from_scenario(coupler))
    collected = runner.invoke(app, ["calibrate", "collect", "coupler", "--samples", str(samples), "--pixels", "48",
                                    "--out", str(db), "--json"])
    assert collected.exit_code == 0, collected.output
    assert last_json(collected.stdout)["stored"] == samples and "coupler/pybullet-48px" in collected.stdout
    fitted = runner.invoke(app, ["calibrate", "fit", str(db), "-o", str(output), "--no-plot", "--json"])
    assert fitted.exit_code == 0, fitted.output
    info = last_json(fitted.stdout)
    assert sorted(info["curves"]) == ["1", "2", "3"] and info["false_alarm"]["mean"] < 0.1
    assert all(step["mean"] > 0.85 for level in info["curves"].values() for step in level)
    data = coupler.model_dump(exclude_none=True)
    data["detection"] = {"model": output.name}
    loaded = scenario_from_dict(data, "test", base_dir=tmp_path)
    assert loaded.detection.false_alarm == pytest.approx(info["false_alarm"]["mean"])


def test_calibrate_timing_fits_the_arm_and_prints_a_timing_table(tmp_path: Path) -> None:
    import tomllib

    from armsearch.search.scenario import builtin_scenario

    result = runner.invoke(app, ["calibrate", "timing", "coupler", "--episodes", "3", "--json"])
    assert result.exit_code == 0, result.output
    info = last_json(result.stdout)
    assert info["moves"] > 3 and info["camera_speed_m_s"] > 0 and info["settle_s"] > 0 and info["arm_mean_s"] > 0
    table = tomllib.loads(result.stdout[result.stdout.index("[timing]"): result.stdout.rindex("{")])
    data = builtin_scenario("coupler").model_dump(exclude_none=True) | table
    scenario = scenario_from_dict(data, "test")
    assert scenario.timing.camera_speed_m_s == pytest.approx(info["camera_speed_m_s"], rel=1e-3)
    bad = runner.invoke(app, ["calibrate", "timing", "coupler", "--episodes", "0"])
    assert bad.exit_code == 2 and "--episodes 0" in bad.stderr


@pytest.mark.slow
def test_run_a_moving_scenario_on_the_arm_reports_robot_seconds_and_gone() -> None:
    result = runner.invoke(app, ["run", "production-line", "--backend", "pybullet", "--planner", "greedy", "--seed",
                                 "1", "--json"])
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["gone"] is False and summary["success"] is True and summary["reached"] is True
    assert summary["robot_seconds"] > summary["localize_seconds"] > 0
    assert summary["reach"]["arrive_s"] > summary["localize_seconds"]
    assert "outcome: success; robot clock" in " ".join(result.stdout.split())
