"""Moving targets in the pybullet world: the clock, the truth, the arm's time, the scenes, the push, the GIF."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.planners import make_planner
from armsearch.robot.arm import JOINT_VELOCITY_LIMITS, joint_move_seconds
from armsearch.robot.armtiming import episode_moves, fit_timing, move_seconds_table
from armsearch.robot.executive import RobotSensor, build_world_and_detector, run_robot_search, save_robot_gif
from armsearch.robot.geometry import table_to_pixel, view_square
from armsearch.robot.interfaces import CameraPose
from armsearch.robot.scene import scene_name
from armsearch.robot.world import PybulletWorld, WorldConfig
from armsearch.search.scenario import builtin_scenario
from armsearch.search.structured import HOME, SearchModel

CONVEYOR = SearchModel.from_scenario(builtin_scenario("production-line"))
RAILWAY = SearchModel.from_scenario(builtin_scenario("coupler"))


@pytest.fixture(scope="module")
def conveyor():
    world, detector = build_world_and_detector(CONVEYOR, pixels=96, seed=0)
    with world:
        yield world, detector


@pytest.fixture(scope="module")
def railway():
    world, detector = build_world_and_detector(RAILWAY, pixels=96, seed=0)
    with world:
        yield world, detector


def live(search: SearchModel) -> st.SearchStrategy[int]:
    return st.integers(0, search.motion.n_live - 1)


def test_the_scene_follows_the_scenario(conveyor, railway) -> None:
    seed_box = SearchModel.from_scenario(builtin_scenario("seed-box"))
    assert (scene_name(seed_box), scene_name(CONVEYOR), scene_name(RAILWAY)) == ("table", "conveyor", "railway")
    assert scene_name(CONVEYOR, "railway") == "railway"
    (belt, belt_detector), (track, pin_detector) = conveyor, railway
    assert belt.frame.yaw_deg == 90.0 and track.frame.yaw_deg == 90.0  # the line runs past the arm
    assert belt.reachable_viewpoints().all() and track.reachable_viewpoints().all()
    assert belt.known_object.shape == "box" and track.known_object.shape == "disc"
    assert pin_detector.object_shape == "disc" and pin_detector.object_rgb == WorldConfig().pin_rgb
    assert belt_detector.block_centres and pin_detector.block_centres


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_truth_round_trips_with_the_placement(conveyor, railway, data: st.DataObject) -> None:
    for world, _ in (conveyor, railway):
        search = world.search
        h = data.draw(live(search))
        world.place(h, np.random.default_rng(data.draw(st.integers(0, 2**31))),
                    within_cell=data.draw(st.booleans()))
        assert world.truth == h and world.now_s == 0.0
        centre = world.frame.to_table(np.array(world.object_centre_m))
        p = int(search.motion.placement[h])
        pl, b = search.placements, search.lattice.block_m
        expected = np.array([(search.motion.along_blocks(np.array([h]))[0] + pl.width[p] / 2) * b,
                             (pl.top[p] + pl.height[p] / 2) * b])
        assert abs(centre[1] - expected[1]) < 1e-9  # across the axis: on its row
        assert abs(centre[0] - expected[0]) <= b / (2 * search.motion.resolution) + 1e-9  # along: within its cell
    for world, _ in (conveyor, railway):
        world.place(world.search.absent_index)
        world.advance_to(30.0)
        assert world.truth == world.search.absent_index and world.object_body is None


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_truth_follows_the_drift_and_is_gone_past_the_edge(conveyor, data: st.DataObject) -> None:
    world, _ = conveyor
    search, motion = world.search, world.search.motion
    h = data.draw(live(search))
    t = data.draw(st.floats(0.0, 60.0))
    world.place(h, np.random.default_rng(0))
    world.advance_to(t)
    speed = float(motion.speeds_of(np.array([h]))[0])
    along = float(motion.along_blocks(np.array([h]))[0]) + speed * t / search.lattice.block_m
    p = int(motion.placement[h])
    n_along = search.lattice.cols - int(search.placements.width[p]) + 1
    truth = world.truth
    if along >= n_along - 0.5:  # past the downstream edge by more than half a block
        assert truth == search.gone_index and world.object_gone
        return
    q = int(motion.placement[truth])
    assert motion.speed[truth] == motion.speed[h]
    assert (search.placements.top[q], search.placements.height[q]) == (search.placements.top[p],
                                                                       search.placements.height[p])
    assert abs(float(motion.along_blocks(np.array([truth]))[0]) - along) <= 0.5 / motion.resolution + 1e-9


def test_the_picture_shows_the_object_where_the_drift_model_puts_it(conveyor) -> None:
    world, detector = conveyor
    search = world.search
    h = int(np.flatnonzero((search.motion.placement == search.placements.index(1, 3, 0))
                           & (search.motion.speed == 2))[0])  # 1.8 cm/s, cols 3-4 of row 1
    world.place(h, np.random.default_rng(1))
    start = np.array(world.object_centre_m)
    sensor = RobotSensor(search, world, detector)
    v = search.viewpoints.index((1, 5), 3)
    reading = sensor.observe(v, now_s=2.0)
    timing = search.timing
    assert reading.picture_s == pytest.approx(2.0 + world.arm.last_move_s + timing.settle_s)
    assert reading.done_s == pytest.approx(reading.picture_s + timing.capture_s + timing.detect_s)
    assert world.arm.last_move_s > 0 and world.now_s == pytest.approx(reading.picture_s)
    moved = np.array(world.object_centre_m) - start
    np.testing.assert_allclose(moved, world.frame.axis_world("cols") * 0.018 * reading.picture_s, atol=1e-9)
    # the rendered object spans the pixels of its box's projection from the camera, where it is now
    record = sensor.last
    assert record is not None and record.detection.seen and sensor.truth == world.truth
    rows, cols = np.nonzero(world.camera.last_segmentation == world.object_body)
    centre = world.frame.to_table(np.array(world.object_centre_m))
    b, height = search.lattice.block_m, world.config.object_height_m
    corners = [(centre[0] + dx * b, centre[1] + dy * b / 2) for dx in (-1, 1) for dy in (-1, 1)]
    box = np.array([[*world.frame.to_world(np.array(c))[:2], z] for c in corners for z in (0.0, height)])
    uv = table_to_pixel(record.image.intrinsics, record.image.pose, world.frame, box)
    centres = np.arange(world.config.pixels) + 0.5
    inside_u = np.flatnonzero((centres >= uv[:, 0].min()) & (centres <= uv[:, 0].max()))
    inside_v = np.flatnonzero((centres >= uv[:, 1].min()) & (centres <= uv[:, 1].max()))
    assert cols.min() > 0 and cols.max() < world.config.pixels - 1  # wholly in the picture
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (inside_u.min(), inside_u.max(), inside_v.min(),
                                                                inside_v.max())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=7, max_size=7), st.floats(1.05, 4.0))
def test_joint_move_time_is_positive_and_grows_with_the_displacement(move: list[float], k: float) -> None:
    q0, d = np.zeros(9), np.array([*move, 0.0, 0.0])
    t = float(joint_move_seconds(q0, d))
    assert float(joint_move_seconds(q0, q0)) == 0.0
    assert t == pytest.approx(float(joint_move_seconds(d, q0)))  # the same move back
    if np.abs(d).max() > 1e-9:
        assert t > 0 and float(joint_move_seconds(q0, k * d)) > t
        assert t >= float(np.max(np.abs(d[:7]) / JOINT_VELOCITY_LIMITS))  # never faster than full speed


def test_the_arm_takes_longer_to_go_further(railway) -> None:
    world, _ = railway
    arm = world.arm
    assert arm.put_camera(world.home_pose())
    start = arm.camera_pose.array
    direction = world.frame.axis_world("cols")
    seconds = [arm.seconds_to(CameraPose(tuple(start + direction * d)))[0] for d in (0.01, 0.05, 0.1, 0.2, 0.3)]
    assert all(s > 0 for s in seconds) and seconds == sorted(seconds)
    table = move_seconds_table(world)
    assert table.shape == (RAILWAY.n_viewpoints + 1, RAILWAY.n_viewpoints) and np.all(table >= 0)
    fit = fit_timing(RAILWAY, table, pairs=episode_moves([[3, 3, 10, 40], [7, 8]]))
    assert fit.moves == 6 and fit.timing.camera_speed_m_s > 0 and "[timing]" in fit.toml()
    assert fit.arm_mean_s == pytest.approx(np.mean([table[r, c] for r, c in ((0, 3), (4, 3), (4, 10), (11, 40),
                                                                             (0, 7), (8, 8))]))
    assert episode_moves([[3, 3]]).tolist() == [[HOME, 3], [3, 3]]


@pytest.mark.slow
@pytest.mark.parametrize(("scene", "seed"), [("conveyor", 1001), ("railway", 1001)])
def test_a_moving_object_is_localized_and_pushed(conveyor, railway, scene: str, seed: int) -> None:
    world, detector = conveyor if scene == "conveyor" else railway
    search = world.search
    result = run_robot_search(search, lambda m: make_planner("greedy", m), world, detector, seed=seed)
    episode = result.episode
    assert episode.localized and episode.correct and not episode.gone
    assert result.reached and episode.intercepted and episode.success
    assert result.reach is not None and result.reach.contact_s is not None
    assert episode.localize_seconds < result.reach.contact_s == pytest.approx(result.robot_seconds)
    assert result.summary()["robot_seconds"] == pytest.approx(result.robot_seconds)
    assert world.truth not in (search.absent_index, search.gone_index)


@pytest.mark.slow
def test_a_pin_that_leaves_gives_a_clear_gone_ending(railway) -> None:
    world, detector = railway
    search = world.search
    motion = search.motion
    last = search.placements.index(1, search.lattice.cols - 1, 0)
    truth = int(np.flatnonzero((motion.placement == last) & (motion.speed == motion.n_speeds - 1))[-1])
    result = run_robot_search(search, lambda m: make_planner("greedy", m), world, detector, seed=5, truth=truth,
                              max_snapshots=8)
    summary = result.summary()
    assert summary["gone"] is True and summary["final_truth"] == "gone" and not summary["success"]
    assert result.reach is None and not result.reached and world.truth == search.gone_index


@pytest.mark.slow
def test_the_gif_shows_the_camera_the_belief_map_and_the_arm(railway, tmp_path: Path) -> None:
    world, detector = railway
    result = run_robot_search(world.search, lambda m: make_planner("greedy", m), world, detector, seed=1001,
                              scene_views=True)
    assert result.scene_start is not None and result.scene_push is not None
    assert all(r.scene is not None and r.scene.shape == (150, 200, 3) for r in result.records)
    path = save_robot_gif(result, tmp_path / "arm.gif")
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == result.episode.snapshots + 2  # the start, each snapshot, the push
    third = frames.shape[2] // 3
    right = frames[:, :, 2 * third:]
    assert frames.shape[2] > 1000 and not np.array_equal(right[0], right[-1])  # three panels; the arm moved
    assert view_square(world.search, 0).size > 0


def test_the_arm_keeps_its_own_settle_capture_and_detect_seconds() -> None:
    config = WorldConfig(pixels=16, settle_s=0.5, capture_s=0.2, detect_s=0.3)
    with PybulletWorld(RAILWAY, config, seed=0) as world:
        assert (world.timing.settle_s, world.timing.capture_s, world.timing.detect_s) == (0.5, 0.2, 0.3)
        assert world.timing.camera_speed_m_s == RAILWAY.timing.camera_speed_m_s
        world.place(0)

        class Blind:
            def detect(self, image, view_blocks):  # type: ignore[no-untyped-def]
                from armsearch.robot.interfaces import Detection

                return Detection(False, 0.0)

        reading = RobotSensor(RAILWAY, world, Blind()).observe(3, now_s=1.0)
        assert reading.picture_s == pytest.approx(1.0 + world.arm.last_move_s + 0.5)
        assert reading.done_s == pytest.approx(reading.picture_s + 0.5)
    with pytest.raises(ValueError, match="settle_s"):
        WorldConfig(settle_s=-1.0)
