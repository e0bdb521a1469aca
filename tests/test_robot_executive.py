"""The robot executive: the loop with faults (fakes first), the run log, the GIF, the reach, the real world."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import Fault, Reading, SnapshotSkipped, run_episode
from armsearch.planners import make_planner
from armsearch.planners.base import Decision
from armsearch.robot.executive import (
    RobotSensor,
    build_world_and_detector,
    image_problem,
    restrict_to_reachable,
    run_robot_search,
    save_robot_gif,
)
from armsearch.robot.geometry import TableFrame, viewpoint_pose
from armsearch.robot.interfaces import (
    CameraFault,
    CameraImage,
    CameraPose,
    Detection,
    DetectorFault,
    Intrinsics,
    ReachResult,
    RobotError,
    UnreachablePose,
)
from armsearch.robot.runlog import RunLog
from armsearch.search.detection import NOT_SEEN, SEEN
from armsearch.search.interception import ReachPlan, touches
from armsearch.search.scenario import default_scenario
from armsearch.search.structured import SearchModel

SEARCH = SearchModel.from_scenario(default_scenario())
PIXELS = 16


# ---------------------------------------------------------------------------- fakes


class FakeArm:
    """Reaches every pose exactly, except for the first ``fail_moves`` moves (IK failures)."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.fail_moves = 0
        self.pose: CameraPose | None = None
        self.moves = 0
        self.pushes: list[tuple[float, float, float]] = []

    def move_camera(self, pose: CameraPose) -> CameraPose:
        self.moves += 1
        if self.fail_moves > 0:
            self.fail_moves -= 1
            raise UnreachablePose(f"IK failed for {pose.position_m}")
        self.pose = pose
        return pose

    def can_reach(self, pose: CameraPose) -> bool:
        return True

    def reach(self, target_m: tuple[float, float, float]) -> ReachResult:
        self.pushes.append(target_m)
        touched = False  # contact: the push point within the object's footprint (1 mm of slack)
        if self.world.truth != SEARCH.absent_index:
            centres = np.array([self.world.frame.block_centre_world(int(b))
                                for b in SEARCH.placements.blocks_of(self.world.truth)])
            gap = np.abs(centres[:, :2] - np.asarray(target_m)[:2]).max(axis=1)
            touched = bool(gap.min() <= SEARCH.lattice.block_m / 2 + 1e-3)
        return ReachResult(touched, target_m, "pushed the box" if touched else "pushed the table")


class FakeCamera:
    """A grey picture (its first pixel the viewpoint index), black for the first ``black`` captures."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.black = 0
        self.fail = 0
        self.captures = 0

    def capture(self) -> CameraImage:
        self.captures += 1
        if self.fail > 0:
            self.fail -= 1
            raise CameraFault("no frame")
        rgb = np.full((PIXELS, PIXELS, 3), 128, dtype=np.uint8)
        rgb[0, 0] = self.world.zoom % 256
        if self.black > 0:
            self.black -= 1
            rgb[:] = 0
        pose = self.world.arm.pose or CameraPose((0.0, 0.0, 0.5))
        return CameraImage(rgb, Intrinsics.from_fov(PIXELS, PIXELS, 40.0), pose)


class FakeWorld:
    """The duck-typed world the executive drives."""

    def __init__(self, reachable: np.ndarray | None = None) -> None:
        self.frame = TableFrame.centred_at(SEARCH, (0.5, 0.0), 0.02)
        self.arm = FakeArm(self)
        self.camera = FakeCamera(self)
        self.truth = -1
        self.zoom = -1
        self._reachable = np.ones(SEARCH.n_viewpoints, dtype=bool) if reachable is None else reachable

    def place(self, hypothesis: int, rng: np.random.Generator) -> None:
        self.truth = int(hypothesis)

    def set_zoom(self, viewpoint: int) -> None:
        self.zoom = int(viewpoint)

    def viewpoint_pose(self, viewpoint: int) -> CameraPose:
        return viewpoint_pose(SEARCH, self.frame, viewpoint)

    def reachable_viewpoints(self) -> np.ndarray:
        return self._reachable.copy()


class FakeDetector:
    """Perfect: O1 iff the true placement has a block in the view square; raises for the first ``fail``."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.fail = 0
        self.calls = 0

    def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
        self.calls += 1
        if self.fail > 0:
            self.fail -= 1
            raise RuntimeError("cv2 exploded")
        if self.world.truth == SEARCH.absent_index:
            return Detection(False, 0.01)
        hit = sorted(set(SEARCH.placements.blocks_of(self.world.truth).tolist()) & set(view_blocks.tolist()))
        return Detection(bool(hit), 0.97 if hit else 0.02, tuple(hit), tuple(10 for _ in hit))


class CountingPlanner:
    """Greedy, counting its calls and remembering the beliefs it was asked about."""

    def __init__(self, search: SearchModel) -> None:
        self.inner = make_planner("greedy", search)
        self.name = "greedy"
        self.beliefs: list[np.ndarray] = []

    def reset(self) -> None:
        self.inner.reset()
        self.beliefs.clear()

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        self.beliefs.append(belief.copy())
        return self.inner.plan(belief, pose)


def present_seed() -> int:
    """A seed whose prior draw is a present box (the built-in scenario has no absent mass anyway)."""
    return 7


def run(world: FakeWorld, tmp_path: Path | None = None, **options: Any) -> Any:
    log = RunLog(tmp_path / "run.db") if tmp_path is not None else None
    result = run_robot_search(SEARCH, CountingPlanner, world, FakeDetector(world) if "detector" not in options
                              else options.pop("detector"), seed=present_seed(), log=log, **options)
    return result, log


# ---------------------------------------------------------------------------- the episode loop


class ScriptedSensor:
    """Skips the attempts whose flag is True, else answers from a fixed truth like a perfect detector."""

    def __init__(self, truth: int, skips: list[bool]) -> None:
        self.truth, self.skips, self.calls = truth, list(skips), 0
        self.answers: list[tuple[int, int]] = []

    def observe(self, viewpoint: int, now_s: float = 0.0) -> Reading:
        skip = self.skips[self.calls] if self.calls < len(self.skips) else False
        self.calls += 1
        if skip:
            raise SnapshotSkipped(f"scripted skip {self.calls}", kind="camera")
        seen = bool(SEARCH.seen_excess[[viewpoint], :].toarray()[0, self.truth] > 0.5)
        self.answers.append((viewpoint, SEEN if seen else NOT_SEEN))
        return Reading(self.answers[-1][1], now_s + 1.0, now_s + 1.5)

    def reach(self, plan: ReachPlan) -> bool:
        return touches(SEARCH, self.truth, plan.target_m)


@settings(max_examples=25, deadline=None)
@given(skips=st.lists(st.booleans(), max_size=30), budget=st.integers(1, 25), truth=st.integers(0, 81))
def test_skipped_attempts_count_toward_the_budget_and_leave_the_belief(skips: list[bool], budget: int,
                                                                       truth: int) -> None:
    sensor = ScriptedSensor(truth, skips)
    faults: list[Fault] = []
    episode = run_episode(SEARCH, make_planner("greedy", SEARCH), sensor, truth, max_snapshots=budget,
                          on_fault=faults.append)
    assert episode.attempts == sensor.calls <= budget
    assert episode.snapshots == len(sensor.answers) and episode.faults == faults
    assert [f.attempt for f in faults] == [k + 1 for k in range(sensor.calls) if k < len(skips) and skips[k]]
    assert [s.attempt for s in episode.steps] == [k + 1 for k in range(sensor.calls)
                                                  if not (k < len(skips) and skips[k])]
    belief = SEARCH.prior.copy()  # only the snapshots that were taken moved the belief
    for viewpoint, observation in sensor.answers:
        belief = SEARCH.update(belief, viewpoint, observation)
    final = episode.steps[-1].belief if episode.steps else SEARCH.prior
    np.testing.assert_allclose(final, belief)
    summary = episode.summary(SEARCH)
    assert summary["faults"] == len(faults) and summary["snapshots"] == episode.snapshots


def test_a_sensor_that_always_skips_ends_at_the_budget() -> None:
    episode = run_episode(SEARCH, make_planner("greedy", SEARCH), ScriptedSensor(0, [True] * 50), 0,
                          max_snapshots=6)
    assert episode.stopped_by == "budget" and episode.snapshots == 0 and len(episode.faults) == 6
    assert episode.faults[0] == Fault(1, episode.faults[0].viewpoint, "scripted skip 1", "camera")


# ---------------------------------------------------------------------------- the sensor and the executive


def test_clean_run_localizes_reaches_and_logs_every_step(tmp_path: Path) -> None:
    world = FakeWorld()
    result, log = run(world, tmp_path)
    episode = result.episode
    assert episode.localized and episode.correct and result.reached
    assert result.reach is not None and result.reach.contact and world.arm.pushes == [result.reach_target_m]
    assert episode.faults == [] and result.removed_viewpoints == ()
    run_row = log.run(result.run_id)
    assert run_row["status"] == "done" and run_row["reached"] is True and run_row["correct"] is True
    assert run_row["snapshots"] == episode.snapshots and run_row["declared"] == "r{}c{}".format(
        *episode.declaration.target)
    steps = log.steps(result.run_id)
    assert [s["step"] for s in steps] == list(range(1, episode.snapshots + 1))
    for row, step, record in zip(steps, episode.steps, result.records, strict=True):
        assert row["name"] == step.name and row["observation"] == step.observation
        assert (row["pose_x"], row["pose_y"], row["pose_z"]) == pytest.approx(record.pose.position_m)
        image = iio.imread(tmp_path / row["image_file"])
        assert image.shape == (PIXELS, PIXELS, 3) and image[0, 0, 0] == record.world_viewpoint % 256
    assert steps[-1]["observation"] == "O1" and steps[-1]["detected_blocks"]
    assert log.faults(result.run_id) == []
    assert result.summary()["reached"] is True and result.summary()["removed_viewpoints"] == []


def test_an_ik_failure_is_retried_once_then_succeeds(tmp_path: Path) -> None:
    world = FakeWorld()
    world.arm.fail_moves = 1
    result, log = run(world, tmp_path)
    assert result.episode.faults == [] and result.episode.localized and result.reached
    faults = log.faults(result.run_id)
    assert len(faults) == 1
    assert faults[0]["kind"] == "arm" and faults[0]["outcome"] == "retried" and faults[0]["attempt"] == 1
    assert "UnreachablePose" in faults[0]["message"]
    assert world.arm.moves == result.episode.snapshots + 1


def test_a_persistent_black_image_skips_the_step_and_the_planner_replans(tmp_path: Path) -> None:
    world = FakeWorld()
    world.camera.black = 2  # the capture and its retry: the first attempt is skipped
    planner_log: list[CountingPlanner] = []

    def factory(search: SearchModel) -> CountingPlanner:
        planner_log.append(CountingPlanner(search))
        return planner_log[-1]

    log = RunLog(tmp_path / "run.db")
    result = run_robot_search(SEARCH, factory, world, FakeDetector(world), seed=present_seed(), log=log)
    episode = result.episode
    assert len(episode.faults) == 1 and episode.faults[0].attempt == 1 and episode.faults[0].kind == "camera"
    assert "black image" in episode.faults[0].reason
    assert episode.steps[0].attempt == 2 and episode.localized and result.reached
    planner = planner_log[0]
    assert len(planner.beliefs) >= 2
    np.testing.assert_array_equal(planner.beliefs[0], SEARCH.prior)
    np.testing.assert_array_equal(planner.beliefs[1], SEARCH.prior)  # replanned on the untouched belief
    faults = log.faults(result.run_id)
    assert [(f["kind"], f["outcome"], f["attempt"]) for f in faults] == [("camera", "retried", 1),
                                                                         ("camera", "skipped", 1)]
    assert log.summary(result.run_id)["skipped"] == 1
    assert result.summary()["faults"] == 1


def test_a_camera_fault_then_a_good_frame_is_no_skip() -> None:
    world = FakeWorld()
    world.camera.fail = 1
    result, _ = run(world)
    assert result.episode.faults == [] and result.fault_events == 1 and result.reached


def test_a_detector_exception_is_retried_and_a_persistent_one_skips_every_step(tmp_path: Path) -> None:
    world = FakeWorld()
    detector = FakeDetector(world)
    detector.fail = 1
    result, log = run(world, tmp_path, detector=detector)
    assert result.episode.faults == [] and result.reached
    assert [(f["kind"], f["outcome"]) for f in log.faults(result.run_id)] == [("detector", "retried")]

    world = FakeWorld()
    detector = FakeDetector(world)
    detector.fail = 10**6
    result, log = run(world, tmp_path, detector=detector, max_snapshots=4)
    episode = result.episode
    assert episode.stopped_by == "budget" and episode.snapshots == 0 and len(episode.faults) == 4
    assert detector.calls == 8 and not result.reached and result.reach is None
    assert all("RuntimeError: cv2 exploded" in f.reason for f in episode.faults)
    row = log.run(result.run_id)
    assert row["status"] == "done" and row["reached"] is False and row["snapshots"] == 0


def test_a_detector_fault_class_is_a_fault_too() -> None:
    world = FakeWorld()

    class Broken(FakeDetector):
        def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
            raise DetectorFault("no contour")

    result, _ = run(world, detector=Broken(world), max_snapshots=2)
    assert len(result.episode.faults) == 2 and "DetectorFault: no contour" in result.episode.faults[0].reason


def test_keyboard_interrupt_leaves_a_consistent_log(tmp_path: Path) -> None:
    world = FakeWorld()
    log = RunLog(tmp_path / "run.db")
    seen: list[int] = []

    def stop_at_two(step: Any, record: Any) -> None:
        seen.append(step.index)
        if step.index == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_robot_search(SEARCH, CountingPlanner, world, FakeDetector(world), seed=present_seed(), log=log,
                         on_step=stop_at_two)
    log.close()
    reopened = RunLog(tmp_path / "run.db")  # a fresh connection sees every committed row
    (row,) = reopened.runs()
    assert row["status"] == "interrupted" and row["finished"] is not None and row["snapshots"] == 2
    steps = reopened.steps(row["run_id"])
    assert [s["step"] for s in steps] == [1, 2] and all((tmp_path / s["image_file"]).is_file() for s in steps)
    text = reopened.format_summary(row["run_id"])
    assert "interrupted" in text and "2 snapshots" in text
    with sqlite3.connect(tmp_path / "run.db") as db:  # no open transaction left behind
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_an_error_marks_the_run_failed(tmp_path: Path) -> None:
    world = FakeWorld()

    class Crashing(FakeCamera):
        def capture(self) -> CameraImage:
            raise ValueError("driver bug")  # not a RobotError: a bug, not a fault

    world.camera = Crashing(world)
    log = RunLog(tmp_path / "run.db")
    with pytest.raises(ValueError, match="driver bug"):
        run_robot_search(SEARCH, CountingPlanner, world, FakeDetector(world), seed=1, log=log)
    assert log.runs()[0]["status"] == "failed"


@pytest.mark.slow  # matplotlib: ~0.5 s a frame on a busy machine
def test_gif_has_one_frame_per_step_plus_the_prior(tmp_path: Path) -> None:
    world = FakeWorld()
    result, _ = run(world, max_snapshots=3)
    assert result.episode.snapshots == 3
    path = save_robot_gif(result, tmp_path / "search.gif")
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == result.episode.snapshots + 1
    assert frames.shape[-1] in (3, 4) and frames.shape[2] > frames.shape[1]  # camera beside the map: wide


def test_unreachable_viewpoints_are_removed_with_a_warning() -> None:
    keep = np.ones(SEARCH.n_viewpoints, dtype=bool)
    keep[SEARCH.viewpoints.level == 3] = False  # the arm cannot rise to the zoom-3 height
    world = FakeWorld(reachable=keep)
    with pytest.warns(UserWarning, match=r"removed 48 viewpoint\(s\)"):
        result, _ = run(world)
    assert len(result.removed_viewpoints) == 48 and all(n.endswith("z3") for n in result.removed_viewpoints)
    assert result.search.n_viewpoints == SEARCH.n_viewpoints - 48
    assert all(SEARCH.viewpoints.level[r.world_viewpoint] != 3 for r in result.records)
    assert result.episode.localized and result.reached


def test_no_reachable_viewpoint_is_a_clear_error() -> None:
    with pytest.raises(RobotError, match="reaches none of the 120 viewpoints"):
        restrict_to_reachable(SEARCH, np.zeros(SEARCH.n_viewpoints, dtype=bool))
    with pytest.raises(RobotError, match="shape"):
        restrict_to_reachable(SEARCH, np.ones(3, dtype=bool))
    search, mapping, removed = restrict_to_reachable(SEARCH, np.ones(SEARCH.n_viewpoints, dtype=bool))
    assert search is SEARCH and removed == () and (mapping == np.arange(SEARCH.n_viewpoints)).all()


def test_a_planner_instance_cannot_plan_on_removed_viewpoints() -> None:
    keep = np.ones(SEARCH.n_viewpoints, dtype=bool)
    keep[0] = False
    world = FakeWorld(reachable=keep)
    with pytest.warns(UserWarning), pytest.raises(RobotError, match="factory"):
        run_robot_search(SEARCH, CountingPlanner(SEARCH), world, FakeDetector(world), seed=0)


def test_image_problem_names_empty_black_and_misshapen_pictures() -> None:
    intr, pose = Intrinsics.from_fov(4, 4, 40.0), CameraPose((0.0, 0.0, 1.0))
    assert image_problem(CameraImage(np.zeros((0, 0, 3), np.uint8), intr, pose)).startswith("empty")
    assert image_problem(CameraImage(np.full((4, 4, 3), 3, np.uint8), intr, pose)).startswith("black")
    assert "shape" in image_problem(CameraImage(np.full((4, 4), 99, np.uint8), intr, pose))
    assert image_problem(CameraImage(np.full((4, 4, 3), 99, np.uint8), intr, pose)) is None
    assert image_problem(object()).startswith("empty")


def test_sensor_rejects_bad_arguments() -> None:
    world = FakeWorld()
    with pytest.raises(RobotError, match="retries"):
        RobotSensor(SEARCH, world, FakeDetector(world), retries=-1)
    with pytest.raises(RobotError, match="run_id"):
        RobotSensor(SEARCH, world, FakeDetector(world), log=object())  # type: ignore[arg-type]


def test_run_log_refuses_a_folder_and_garbage(tmp_path: Path) -> None:
    with pytest.raises(RobotError, match="folder"):
        RunLog(tmp_path)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(RobotError, match="SQLite"):
        RunLog(junk)
    log = RunLog(tmp_path / "ok.db")
    with pytest.raises(RobotError, match="no run 5"):
        log.run(5)
    run_id = log.start_run(scenario="s", planner="p", seed=1, backend="fake")
    with pytest.raises(RobotError, match="status"):
        log.finish(run_id, "exploded")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- the real pybullet world


def _real_world() -> tuple[Any, Any]:
    """The pybullet world and its detector (pybullet is a hard dependency: a broken world fails, never skips)."""
    return build_world_and_detector(SEARCH, pixels=64, seed=7)


@pytest.mark.slow
def test_real_world_episode_localizes_and_reaches(tmp_path: Path) -> None:
    world, detector = _real_world()
    try:
        log = RunLog(tmp_path / "run.db")
        world.faults.fail_next_ik(1)  # the first move is retried ...
        world.faults.black_next_image(2)  # ... then its picture is black twice: the attempt is skipped
        result = run_robot_search(SEARCH, lambda s: make_planner("greedy", s), world, detector, seed=7, log=log,
                                  max_snapshots=25)
        assert result.episode.localized, result.summary()
        assert result.episode.correct and result.reached, result.summary()
        assert world.truth == result.episode.truth != SEARCH.absent_index
        assert result.reach is not None and "contact" in result.reach.detail
        assert [(f.attempt, f.kind) for f in result.episode.faults] == [(1, "camera")]
        assert [(f["kind"], f["outcome"]) for f in log.faults(result.run_id)] == [
            ("arm", "retried"), ("camera", "retried"), ("camera", "skipped")]
        assert log.run(result.run_id)["status"] == "done" and log.run(result.run_id)["reached"] is True
        steps = log.steps(result.run_id)
        assert len(steps) == result.episode.snapshots and steps[0]["attempt"] == 2
        for row, record in zip(steps, result.records, strict=True):  # the pose reached is the viewpoint's
            assert np.allclose((row["pose_x"], row["pose_y"], row["pose_z"]),
                               world.viewpoint_pose(record.world_viewpoint).position_m, atol=0.01)
    finally:
        world.close()
