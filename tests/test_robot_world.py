"""The pybullet world of the robot layer (Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to
Known Objects"): camera geometry against the rendered pictures, placements, IK, the reach, faults."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.robot import geometry
from armsearch.robot.interfaces import (
    Arm,
    Camera,
    CameraFault,
    CameraPose,
    DetectorFault,
    RobotError,
    UnreachablePose,
)
from armsearch.robot.world import PybulletWorld, WorldConfig, WorldConfigError
from armsearch.search.scenario import default_scenario
from armsearch.search.structured import SearchModel

PIXELS = 64


@pytest.fixture(scope="module")
def search() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


@pytest.fixture(scope="module")
def world(search: SearchModel):
    with PybulletWorld(search, WorldConfig(pixels=PIXELS), seed=3) as w:
        yield w


@pytest.fixture(scope="module")
def clean_world(search: SearchModel):
    """No same-colour decoy: every green pixel is the object's."""
    with PybulletWorld(search, WorldConfig(pixels=PIXELS, decoy="none"), seed=4) as w:
        yield w


def green_mask(rgb: np.ndarray) -> np.ndarray:
    c = rgb.astype(int)
    return (c[..., 1] > 40) & (c[..., 1] > 1.5 * c[..., 0]) & (c[..., 1] > 1.5 * c[..., 2])


def snapshot(w: PybulletWorld, v: int):
    w.set_zoom(v)
    w.arm.move_camera(w.viewpoint_pose(v))
    return w.camera.capture()


def object_blocks_from_aabb(w: PybulletWorld, body: int) -> set[int]:
    lo, hi = (np.asarray(a) for a in p.getAABB(body, physicsClientId=w.client))
    xs = np.arange(lo[0] + 0.001, hi[0] - 0.001 + 1e-9, 0.005)
    ys = np.arange(lo[1] + 0.001, hi[1] - 0.001 + 1e-9, 0.005)
    pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    return set(w.frame.block_of(w.frame.to_table(pts)).tolist())


def test_protocols_and_config(world: PybulletWorld) -> None:
    assert isinstance(world.arm, Arm) and isinstance(world.camera, Camera)
    with pytest.raises(WorldConfigError, match="camera_offset_m"):
        WorldConfig(camera_offset_m=0.105)
    with pytest.raises(WorldConfigError, match="decoy"):
        WorldConfig(decoy="ball")  # type: ignore[arg-type]
    with pytest.raises(RobotError, match="out of range"):
        world.place(world.search.n_hypotheses)


def test_view_corners_match_the_view_square_at_every_zoom(world: PybulletWorld, search: SearchModel) -> None:
    vp, b = search.viewpoints, search.lattice.block_m
    for zoom in vp.zooms:
        v = vp.index((2, 4), zoom.level)  # r2c4 is kept at zoom 1 and lies away from the edge at every zoom
        world.set_zoom(v)
        reached = world.arm.move_camera(world.viewpoint_pose(v))
        assert np.linalg.norm(reached.array - world.viewpoint_pose(v).array) < 1e-3
        corners = geometry.view_corners_on_table(world.camera.intrinsics, reached, world.frame)
        r, c = divmod(int(vp.centre[v]), search.lattice.cols)
        k = zoom.radius
        x0, x1, y0, y1 = (c - k) * b, (c + k + 1) * b, (r - k) * b, (r + k + 1) * b
        # top-left, top-right, bottom-right, bottom-left; the image top is +y
        expected = np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]])
        np.testing.assert_allclose(corners, expected, atol=0.003)
        assert len(geometry.view_square(search, v)) == zoom.view_blocks ** 2


def test_rendered_object_matches_the_projection(clean_world: PybulletWorld, search: SearchModel) -> None:
    w = clean_world
    h = search.placements.index(2, 3, 0)  # r2c3-r2c4, horizontal
    w.place(h)
    blocks = set(search.placements.blocks_of(h).tolist())

    # zoom 1 over one of its blocks: the object's top fills the picture
    im = snapshot(w, search.viewpoints.index((2, 4), 1))
    assert green_mask(im.rgb).mean() > 0.9

    # zoom 1 over a block far away (and free of the decoy-free distractors' green): no object pixels
    im = snapshot(w, search.viewpoints.index((5, 1), 1))
    assert not (w.camera.last_segmentation == w.object_body).any()
    assert green_mask(im.rgb).sum() == 0

    # zoom 3 over it: green pixels lie on the object's blocks -- all of them when mapped at the height of its
    # top face (the camera is right above it, so no side face shows), most of them at the table top (the
    # ring of edge pixels moves outwards by the parallax of its 3 cm height)
    im = snapshot(w, search.viewpoints.index((2, 3), 3))
    green = green_mask(im.rgb)
    assert green.sum() > 200
    lifted = geometry.TableFrame((*w.frame.origin_m[:2], w.frame.table_top_m + w.config.object_height_m),
                                 w.frame.rows, w.frame.cols, w.frame.block_m)
    assert set(geometry.pixel_blocks(im.intrinsics, im.pose, lifted)[green].tolist()) == blocks
    under = geometry.pixel_blocks(im.intrinsics, im.pose, w.frame)[green]
    assert np.isin(under, list(blocks)).mean() > 0.7
    xy = geometry.pixel_to_table(im.intrinsics, im.pose, w.frame, *np.nonzero(green)[::-1])
    lo, hi = np.array([3 * 0.05, 2 * 0.05]) - 0.004, np.array([5 * 0.05, 3 * 0.05]) + 0.004
    assert np.all((xy >= lo) & (xy <= hi))

    # the object's rendered pixels are exactly the pixel centres inside the projection of its box
    seg = w.camera.last_segmentation == w.object_body
    c = np.asarray(w.object_centre_m)
    half = np.array([0.05, 0.025, 0.015])
    box = np.array([c + half * (2 * np.array(s) - 1) for s in np.ndindex(2, 2, 2)])
    uv = geometry.table_to_pixel(im.intrinsics, im.pose, w.frame, box)
    cols, rows = np.arange(PIXELS) + 0.5, np.arange(PIXELS) + 0.5
    pu = np.flatnonzero((cols >= uv[:, 0].min()) & (cols <= uv[:, 0].max()))
    pv = np.flatnonzero((rows >= uv[:, 1].min()) & (rows <= uv[:, 1].max()))
    ys, xs = np.nonzero(seg)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (pu.min(), pu.max(), pv.min(), pv.max())


def test_placements_put_the_object_on_exactly_its_blocks(world: PybulletWorld, search: SearchModel) -> None:
    pl, lat = search.placements, search.lattice
    cases = [pl.index(2, 3, 0), pl.index(2, 3, 90), pl.index(0, 0, 0), pl.index(lat.rows - 2, lat.cols - 1, 90)]
    for h in cases:
        world.place(h)
        assert world.truth == h
        assert object_blocks_from_aabb(world, world.object_body) == set(pl.blocks_of(h).tolist())
        assert world.object_centre_m[2] == pytest.approx(0.015)
    world.place(search.absent_index)
    assert world.truth == search.absent_index and world.object_body is None and world.object_centre_m is None
    snapshot(world, search.viewpoints.index((2, 3), 3))
    assert not (world.camera.last_segmentation == -1).all()  # the table is there


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_distractors_stay_off_the_object_and_each_other(world: PybulletWorld, search: SearchModel,
                                                        data: st.DataObject) -> None:
    h = data.draw(st.integers(0, search.n_hypotheses - 1))
    world.place(h, np.random.default_rng(data.draw(st.integers(0, 2**32 - 1))))
    taken = set() if h == search.absent_index else set(search.placements.blocks_of(h).tolist())
    kinds = [d.kind for d in world.distractors]
    assert len(kinds) == world.config.n_distractors + 1 and kinds[0] == "decoy-cube"
    for d in world.distractors:
        covered = object_blocks_from_aabb(world, d.body)
        assert covered <= set(d.blocks)
        assert not (set(d.blocks) & taken)
        taken |= set(d.blocks)


def test_plate_decoy_is_a_same_colour_3x3_plate_off_the_object(search: SearchModel) -> None:
    with PybulletWorld(search, WorldConfig(pixels=16, n_distractors=4, decoy="plate"), seed=1) as w:
        for h in (0, search.placements.index(2, 3, 90), search.absent_index):
            w.place(h)
            plate = w.distractors[0]
            assert plate.kind == "decoy-plate" and len(plate.blocks) == 9
            assert object_blocks_from_aabb(w, plate.body) == set(plate.blocks)
            assert all(abs(x / y - 1) <= 0.1 + 1e-9 for x, y in zip(plate.rgb, w.config.object_rgb, strict=True))
            if h != search.absent_index:
                assert not set(plate.blocks) & set(search.placements.blocks_of(h).tolist())


def test_same_seed_same_world(search: SearchModel) -> None:
    h = search.placements.index(1, 2, 90)
    worlds = [PybulletWorld(search, WorldConfig(pixels=32), seed=s) for s in (11, 11, 12)]
    try:
        pictures = []
        for w in worlds:
            w.place(h)
            pictures.append(snapshot(w, search.viewpoints.index((2, 2), 3)).rgb)
        a, b, c = worlds
        assert a.distractors == b.distractors and a.lighting == b.lighting and a.object_rgb == b.object_rgb
        np.testing.assert_array_equal(pictures[0], pictures[1])
        assert a.distractors != c.distractors or a.object_rgb != c.object_rgb
        # an explicit rng decides everything, whatever the world's seed
        for w in (a, c):
            w.place(h, np.random.default_rng(5))
        assert a.distractors == c.distractors and a.lighting == c.lighting
    finally:
        for w in worlds:
            w.close()


def test_jitter_draws_lighting_and_colours(search: SearchModel) -> None:
    with PybulletWorld(search, WorldConfig(pixels=16, jitter=False), seed=0) as w:
        w.place(0)
        assert w.lighting == "normal" and w.object_rgb == WorldConfig().object_rgb
    with PybulletWorld(search, WorldConfig(pixels=16, n_distractors=0, decoy="none"), seed=0) as w:
        w.set_zoom(search.viewpoints.index((2, 2), 3))
        w.arm.move_camera(w.viewpoint_pose(search.viewpoints.index((2, 2), 3)))
        brightness: dict[str, list[float]] = {}
        rgbs = set()
        for _ in range(30):
            w.place(search.absent_index)
            rgbs.add(w.object_rgb)
            brightness.setdefault(w.lighting, []).append(float(w.camera.capture().rgb.mean()))
        assert set(brightness) == {"dim", "normal", "bright"}
        assert max(brightness["dim"]) < min(brightness["normal"]) and max(brightness["normal"]) < min(
            brightness["bright"])
        assert len(rgbs) == 30
        assert all(abs(x / y - 1) <= 0.1 + 1e-9 for rgb in rgbs for x, y in zip(rgb, WorldConfig().object_rgb,
                                                                                  strict=True))


def test_ik_far_pose_fails_and_viewpoints_are_reachable(world: PybulletWorld) -> None:
    before = world.arm.joint_positions
    far = CameraPose((2.0, 0.0, 0.3))
    with pytest.raises(UnreachablePose, match=r"\(2\.000, 0\.000, 0\.300\)"):
        world.arm.move_camera(far)
    np.testing.assert_allclose(world.arm.joint_positions, before)
    assert not world.arm.can_reach(far)
    reachable = world.reachable_viewpoints()
    assert reachable.shape == (world.search.n_viewpoints,) and reachable.all()
    np.testing.assert_allclose(world.arm.joint_positions, before)
    travel = world.arm.travel_m
    a, b = world.viewpoint_pose(0), world.viewpoint_pose(world.search.n_viewpoints - 1)
    world.arm.move_camera(a)
    world.arm.move_camera(b)
    assert world.arm.travel_m >= travel + np.linalg.norm(a.array - b.array) - 1e-3


def test_reach_touches_only_a_present_object(world: PybulletWorld, search: SearchModel) -> None:
    h = search.placements.index(2, 3, 90)
    world.place(h)
    hit = world.arm.reach(world.object_centre_m)
    assert hit.contact and "contact with the object" in hit.detail
    assert np.linalg.norm(np.array(hit.position_m[:2]) - np.array(world.object_centre_m[:2])) < 0.01
    on_table = world.arm.reach(tuple(world.frame.block_centre_world(int(search.placements.blocks_of(h)[1]))))
    assert on_table.contact  # aimed at a block centre on the table top, as the executive does
    free = [blk for blk in range(search.lattice.n_blocks)
            if blk not in set(search.placements.blocks_of(h).tolist())
            and abs(blk % 8 - 3) >= 2 and abs(blk // 8 - 2.5) >= 2]
    miss = world.arm.reach(tuple(world.frame.block_centre_world(free[0])))
    assert not miss.contact
    world.place(search.absent_index)
    block = int(search.placements.blocks_of(h)[0])
    gone = world.arm.reach(tuple(world.frame.block_centre_world(block)))
    assert not gone.contact
    if not any(block in d.blocks for d in world.distractors):
        assert gone.position_m[2] < 0.02  # it went all the way down to the table


def test_fault_hooks_fire_once(world: PybulletWorld, search: SearchModel) -> None:
    world.place(search.placements.index(2, 3, 0))
    v = search.viewpoints.index((2, 4), 2)
    pose = world.viewpoint_pose(v)
    world.set_zoom(v)
    world.faults.fail_next_ik()
    with pytest.raises(UnreachablePose, match="injected"):
        world.arm.move_camera(pose)
    world.arm.move_camera(pose)
    world.faults.black_next_image()
    with pytest.raises(CameraFault, match="black"):
        world.camera.capture()
    world.faults.empty_next_image()
    with pytest.raises(CameraFault, match="empty"):
        world.camera.capture()
    assert world.camera.capture().rgb.shape == (PIXELS, PIXELS, 3)
    world.faults.fail_next_detection()
    with pytest.raises(DetectorFault):
        world.faults.raise_if("detector")
    world.faults.raise_if("detector")


def test_close_disconnects(search: SearchModel) -> None:
    with PybulletWorld(search, WorldConfig(pixels=16)) as w:
        clients = (w.client, w.render_client)
        assert p.getConnectionInfo(physicsClientId=clients[0])["isConnected"]
    assert not any(p.getConnectionInfo(physicsClientId=c)["isConnected"] for c in clients)
    w.close()  # idempotent


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@given(st.data())
def test_a_press_touches_the_box_exactly_on_its_own_blocks(world: PybulletWorld, search: SearchModel,
                                                           data: st.DataObject) -> None:
    """The push presses a block's centre and counts only a press from above on the box: it touches on the
    box's blocks, and never on a block beside them, where a finger may brush a side of the box (the
    declaration is wrong there). Checked once on every placement and its neighbours (812 presses)."""
    pl, lat = search.placements, search.lattice
    h = data.draw(st.integers(0, pl.n_placements - 1))
    world.place(h, np.random.default_rng(data.draw(st.integers(0, 2**31))))
    own = set(pl.blocks_of(h).tolist())
    rows, cols = np.divmod(np.array(sorted(own)), lat.cols)
    near = {int(r * lat.cols + c) for r in range(rows.min() - 1, rows.max() + 2)
            for c in range(cols.min() - 1, cols.max() + 2) if 0 <= r < lat.rows and 0 <= c < lat.cols}
    for block in sorted(near):
        assert world.arm.reach(tuple(world.frame.block_centre_world(block))).contact == (block in own), block
