"""The colour/shape detector on synthetic downward pictures drawn with the geometry of robot.geometry.

Each picture is the table seen from a snapshot's camera pose: a pixel shows the highest object whose
top face (at its own height) contains the pixel centre's ray, else the table; lighting scales the
whole picture and Gaussian noise is added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.robot.bayesnet import CueNetwork, Variable
from armsearch.robot.detector import CUE_STATES, DEFAULT_OBJECT_RGB, ColourShapeDetector
from armsearch.robot.geometry import (
    TableFrame,
    pixel_blocks,
    pixel_to_table,
    view_square,
    viewpoint_intrinsics,
    viewpoint_pose,
)
from armsearch.robot.interfaces import CameraImage, CameraPose, Detector, DetectorFault, RobotError
from armsearch.search.scenario import default_scenario
from armsearch.search.structured import SearchModel

SEARCH = SearchModel.from_scenario(default_scenario())
FRAME = TableFrame.centred_at(SEARCH, (0.5, 0.0), 0.0)
BLOCK = FRAME.block_m
COLS = FRAME.cols
GREEN = DEFAULT_OBJECT_RGB
GREY, BROWN = (0.55, 0.52, 0.5), (0.55, 0.42, 0.3)
RED, BLUE, YELLOW = (0.8, 0.1, 0.1), (0.1, 0.2, 0.85), (0.9, 0.85, 0.1)
BOX_HEIGHT = 0.03


@dataclass(frozen=True)
class Thing:
    """A flat-topped rectangle: centre (table frame, m), size along its own axes, colour, height."""

    centre: tuple[float, float]
    size: tuple[float, float]
    rgb: tuple[float, float, float] = GREEN
    height: float = BOX_HEIGHT
    angle_deg: float = 0.0
    textured: bool = False
    disc: bool = False  # a disc of diameter size[0] (the coupler's pin head) instead of a rectangle


def box_on(h: int, rgb: tuple[float, float, float] = GREEN) -> Thing:
    """The 2x1 box exactly on placement ``h``'s blocks."""
    rows, cols = np.divmod(SEARCH.placements.blocks_of(h), COLS)
    x0, x1, y0, y1 = cols.min() * BLOCK, (cols.max() + 1) * BLOCK, rows.min() * BLOCK, (rows.max() + 1) * BLOCK
    return Thing(((x0 + x1) / 2, (y0 + y1) / 2), (x1 - x0, y1 - y0), rgb)


def on_block(block: int, size: tuple[float, float], rgb: tuple[float, float, float] = GREEN,
             height: float = BOX_HEIGHT, **kw: object) -> Thing:
    row, col = divmod(block, COLS)
    return Thing(((col + 0.5) * BLOCK, (row + 0.5) * BLOCK), size, rgb, height, **kw)


def footprint(viewpoint: int, thing: Thing, pixels: int = 96) -> np.ndarray:
    """Pixels whose centre ray meets the top face of ``thing``."""
    intr, pose = viewpoint_intrinsics(SEARCH, viewpoint, pixels), viewpoint_pose(SEARCH, FRAME, viewpoint)
    v, u = np.mgrid[0:pixels, 0:pixels] + 0.5
    top = CameraPose((pose.position_m[0], pose.position_m[1], pose.position_m[2] - thing.height))
    xy = pixel_to_table(intr, top, FRAME, u, v) - np.asarray(thing.centre)
    a = np.radians(thing.angle_deg)
    along = xy[..., 0] * np.cos(a) + xy[..., 1] * np.sin(a)
    across = -xy[..., 0] * np.sin(a) + xy[..., 1] * np.cos(a)
    if thing.disc:
        return along**2 + across**2 <= (thing.size[0] / 2) ** 2
    return (np.abs(along) <= thing.size[0] / 2) & (np.abs(across) <= thing.size[1] / 2)


def render(viewpoint: int, things: list[Thing] | tuple[Thing, ...] = (), *, pixels: int = 96, light: float = 1.0,
           table: tuple[float, float, float] = GREY, noise: float = 3.0, seed: int = 0) -> CameraImage:
    intr, pose = viewpoint_intrinsics(SEARCH, viewpoint, pixels), viewpoint_pose(SEARCH, FRAME, viewpoint)
    img = np.empty((pixels, pixels, 3), np.float32)
    img[:] = np.asarray(table, np.float32) * 255
    v, u = np.mgrid[0:pixels, 0:pixels]
    for t in sorted(things, key=lambda t: t.height):
        inside = footprint(viewpoint, t, pixels)
        colour = np.asarray(t.rgb, np.float32) * 255
        if t.textured:
            checker = np.where((u // 2 + v // 2) % 2 == 0, 1.0, 0.55).astype(np.float32)
            img[inside] = colour * checker[inside][:, None]
        else:
            img[inside] = colour
    img *= light
    img += np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return CameraImage(np.clip(img, 0, 255).astype(np.uint8), intr, pose)


@pytest.fixture(scope="module")
def detector() -> ColourShapeDetector:
    return ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))


def named(det: ColourShapeDetector, cues: dict[str, int]) -> dict[str, str]:
    return {k: det.network.states(k)[i] for k, i in cues.items()}


def detect(det: ColourShapeDetector, viewpoint: int, things: list[Thing], **kw: object):
    return det.detect(render(viewpoint, things, **kw), view_square(SEARCH, viewpoint))


H_ROW = SEARCH.placements.index(2, 3, 0)  # r2c3, r2c4 (horizontal)
H_COL = SEARCH.placements.index(1, 3, 90)  # r1c3, r2c3 (vertical)
V3 = SEARCH.viewpoints.index((2, 3), 3)  # 5x5 view: rows 0-4, cols 1-5


def test_implements_the_detector_protocol(detector: ColourShapeDetector) -> None:
    assert isinstance(detector, Detector)


@pytest.mark.parametrize("h", [H_ROW, H_COL])
def test_box_fully_in_view_at_zoom_3_is_seen_on_its_blocks(detector: ColourShapeDetector, h: int) -> None:
    det = detect(detector, V3, [box_on(h)])
    cues = named(detector, det.cues)
    assert det.seen and det.confidence > 0.9
    assert set(det.blocks) == set(SEARCH.placements.blocks_of(h).tolist())
    assert cues["colour"] == "strong" and cues["shape_size"] == "match" and cues["texture"] == "uniform"
    assert cues["orientation"] == "aligned" and cues["lighting"] == "normal"
    # each block gets about half of the box's pixels, sorted by count
    assert list(det.pixels) == sorted(det.pixels, reverse=True)
    assert sum(det.pixels) == footprint(V3, box_on(h)).sum()
    assert min(det.pixels) > 0.4 * sum(det.pixels)


def test_box_partially_in_view_at_zoom_1_is_seen_on_that_block(detector: ColourShapeDetector) -> None:
    blocks = SEARCH.placements.blocks_of(H_ROW)
    kept = [b for b in blocks.tolist() if f"snap-r{b // COLS}c{b % COLS}z1" in SEARCH.viewpoint_names]
    assert kept, "space reduction keeps a zoom-1 view over one block of every placement"
    v1 = SEARCH.viewpoints.index(kept[0], 1)
    det = detect(detector, v1, [box_on(H_ROW)])
    assert det.seen
    assert det.blocks == (kept[0],)
    assert det.pixels == (96 * 96,)  # the close-up shows only the box
    assert named(detector, det.cues)["shape_size"] == "partial"
    assert "lighting" not in det.cues  # no table visible: lighting unknown, summed out


def test_box_cut_by_the_zoom_2_view_border_is_partial_and_seen(detector: ColourShapeDetector) -> None:
    v2 = SEARCH.viewpoints.index((2, 2), 2)  # view cols 1-3: the box on cols 3-4 is cut
    det = detect(detector, v2, [box_on(H_ROW)])
    assert det.seen and det.blocks == (19,)
    assert named(detector, det.cues)["shape_size"] == "partial"


@pytest.mark.parametrize("colour", [RED, BLUE, YELLOW], ids=["red", "blue", "yellow"])
def test_a_box_of_another_colour_is_not_seen(detector: ColourShapeDetector, colour: tuple[float, float, float]) -> None:
    det = detect(detector, V3, [box_on(H_ROW, colour)])
    assert not det.seen and det.blocks == ()
    assert named(detector, det.cues)["colour"] == "none"
    assert det.confidence < 0.1


@pytest.mark.parametrize(("what", "level", "thing"), [
    ("tiny cube", 3, on_block(19, (0.015, 0.015), height=0.015)),
    ("tiny cube", 2, on_block(19, (0.015, 0.015), height=0.015)),
    ("tiny cube", 1, on_block(20, (0.015, 0.015), height=0.015)),
    ("plate", 3, on_block(19, (3 * BLOCK, 3 * BLOCK), height=0.005)),
    ("plate", 2, on_block(19, (3 * BLOCK, 3 * BLOCK), height=0.005)),
])
def test_same_colour_object_of_a_very_different_size_is_not_seen(detector: ColourShapeDetector, what: str,
                                                                 level: int, thing: Thing) -> None:
    block = 20 if level == 1 else 19
    v = SEARCH.viewpoints.index(block, level)
    det = detect(detector, v, [thing])
    cues = named(detector, det.cues)
    assert cues["colour"] == "strong", what
    assert cues["shape_size"] == "mismatch", what
    assert not det.seen and det.blocks == ()


def test_a_plate_cut_by_the_view_border_is_too_large_for_a_part_of_the_box(detector: ColourShapeDetector) -> None:
    v2 = SEARCH.viewpoints.index((2, 2), 2)  # view cols 1-3; the plate covers cols 3-5, rows 1-3
    det = detect(detector, v2, [on_block(20, (3 * BLOCK, 3 * BLOCK), height=0.005)])
    cues = named(detector, det.cues)
    assert cues["shape_size"] == "mismatch"  # the visible strip spans the whole picture: longer than the box
    assert not det.seen


@pytest.mark.parametrize(("noise", "step"), [(0.0, 0.03), (3.0, 0.2)])
def test_box_beside_a_same_colour_plate_is_told_apart_by_the_colour_step(noise: float, step: float) -> None:
    """The box on r2c3-r2c4 touches a plate on rows 3-5, cols 2-4: one green blob, cut along the colour
    step between them (the two greens differ by ``step``, as two jittered paints do)."""
    det = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    plate_rgb = (GREEN[0], GREEN[1] * (1 - step), GREEN[2])
    things = [box_on(H_ROW), Thing((3.5 * BLOCK, 4.5 * BLOCK), (3 * BLOCK, 3 * BLOCK), plate_rgb, 0.005)]
    v = SEARCH.viewpoints.index((3, 3), 3)
    image = render(v, things, noise=noise)
    found = det.detect(image, view_square(SEARCH, v))
    assert found.seen and set(found.blocks) == {19, 20}
    assert found.pixels[0] + found.pixels[1] == pytest.approx(footprint(v, things[0]).sum(), abs=3)
    pieces = [c for c in det.components(image, view_square(SEARCH, v))[0] if c.piece]
    assert len(pieces) == 2  # the blob's two parts; the whole blob is a mismatch
    # the same colour exactly: nothing to cut, the merged blob is rejected
    same = [things[0], Thing(things[1].centre, things[1].size, GREEN, 0.005)]
    assert not det.detect(render(v, same, noise=noise), view_square(SEARCH, v)).seen


@pytest.mark.parametrize(("light", "table", "label"), [
    (0.45, GREY, "dim"), (1.0, GREY, "normal"), (1.6, GREY, "bright"),
    (0.45, BROWN, "dim"), (1.0, BROWN, "normal"), (1.7, BROWN, "bright"),
])
def test_empty_table_is_not_seen_under_any_lighting(detector: ColourShapeDetector, light: float,
                                                    table: tuple[float, float, float], label: str) -> None:
    det = detect(detector, V3, [], light=light, table=table)
    assert not det.seen and det.blocks == () and det.confidence < 0.1
    assert named(detector, det.cues) == {"lighting": label, "colour": "none", "shape_size": "none",
                                         "texture": "none"}


@settings(max_examples=25, deadline=None)
@given(jitter=st.tuples(*[st.floats(-0.1, 0.1)] * 3), light=st.floats(0.45, 1.6), seed=st.integers(0, 1000),
       table=st.sampled_from([GREY, BROWN]))
def test_box_is_seen_under_colour_and_lighting_jitter(jitter: tuple[float, float, float], light: float, seed: int,
                                                      table: tuple[float, float, float]) -> None:
    det = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    rgb = tuple(float(np.clip(c * (1 + j), 0, 1)) for c, j in zip(GREEN, jitter, strict=True))
    found = det.detect(render(V3, [box_on(H_COL, rgb)], light=light, table=table, seed=seed, noise=5.0),
                       view_square(SEARCH, V3))
    assert found.seen
    assert set(found.blocks) == set(SEARCH.placements.blocks_of(H_COL).tolist())
    assert named(det, found.cues)["shape_size"] == "match"


@settings(max_examples=30, deadline=None)
@given(h=st.integers(0, SEARCH.placements.n_placements - 1), v=st.integers(0, SEARCH.n_viewpoints - 1))
def test_seen_iff_the_placement_is_in_view_and_blocks_lie_on_it(h: int, v: int) -> None:
    det = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    view = set(view_square(SEARCH, v).tolist())
    placed = set(SEARCH.placements.blocks_of(h).tolist())
    found = det.detect(render(v, [box_on(h)], seed=h), view_square(SEARCH, v))
    assert found.seen == bool(placed & view)
    assert set(found.blocks) <= placed & view
    assert found.seen == bool(found.blocks)


def test_box_among_distractors_is_seen_on_its_own_blocks(detector: ColourShapeDetector) -> None:
    things = [box_on(H_ROW), on_block(9, (0.03, 0.03), YELLOW), on_block(11, (0.04, 0.02), BLUE, angle_deg=30),
              on_block(27, (0.015, 0.015), height=0.015), on_block(34, (0.1, 0.05), RED)]
    det = detect(detector, V3, things)
    assert det.seen and set(det.blocks) == {19, 20}
    components, _ = detector.components(render(V3, things), view_square(SEARCH, V3))
    assert len(components) == 2  # the box and the green cube; other colours give no component


def test_only_pixels_on_the_view_blocks_count(detector: ColourShapeDetector) -> None:
    image = render(V3, [box_on(H_ROW)])
    view = np.setdiff1d(view_square(SEARCH, V3), [20])  # the box's block r2c4 is not on the view blocks
    det = detector.detect(image, view)
    _, mask = detector.cues(image, view)
    top = CameraPose((image.pose.position_m[0], image.pose.position_m[1], image.pose.position_m[2] - BOX_HEIGHT))
    under = pixel_blocks(image.intrinsics, top, FRAME)
    assert det.seen and det.blocks == (19,)
    assert det.pixels[0] == (footprint(V3, box_on(H_ROW)) & (under == 19)).sum()
    assert not (mask & (under == 20)).any()
    assert named(detector, det.cues)["shape_size"] == "partial"  # cut by the border of the view blocks


def test_box_hanging_off_the_table_only_counts_lattice_pixels(detector: ColourShapeDetector) -> None:
    v = SEARCH.viewpoints.index((0, 0), 3)  # at the corner: part of the picture is off the lattice
    hanging = Thing((0.0, 0.5 * BLOCK), (2 * BLOCK, BLOCK))  # half of it beyond the x = 0 table edge
    det = detect(detector, v, [hanging])
    assert det.seen and det.blocks == (0,)
    intr, pose = viewpoint_intrinsics(SEARCH, v, 96), viewpoint_pose(SEARCH, FRAME, v)
    under = pixel_blocks(intr, CameraPose((*pose.position_m[:2], pose.position_m[2] - BOX_HEIGHT)), FRAME)
    assert det.pixels[0] == footprint(v, hanging)[under == 0].sum()
    assert footprint(v, hanging)[under == -1].sum() > 0.3 * footprint(v, hanging).sum()  # really hangs off



def test_cues_mask_is_the_box(detector: ColourShapeDetector) -> None:
    _, mask = detector.cues(render(V3, [box_on(H_ROW), on_block(34, (0.015, 0.015), height=0.015)]),
                            view_square(SEARCH, V3))
    truth = footprint(V3, box_on(H_ROW))
    assert (mask & truth).sum() / (mask | truth).sum() > 0.97


def test_orientation_and_texture_cues() -> None:
    det = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    box = box_on(H_ROW)
    oblique = named(det, det.detect(render(V3, [Thing(box.centre, box.size, angle_deg=30)]),
                                    view_square(SEARCH, V3)).cues)
    textured = named(det, det.detect(render(V3, [Thing(box.centre, box.size, textured=True)]),
                                     view_square(SEARCH, V3)).cues)
    square = named(det, det.detect(render(V3, [on_block(19, (0.05, 0.05))]), view_square(SEARCH, V3)).cues)
    assert oblique["orientation"] == "oblique" and oblique["shape_size"] == "match"
    assert textured["texture"] == "textured" and named(det, detect(det, V3, [box]).cues)["texture"] == "uniform"
    assert "orientation" not in square  # no principal axis: unknown, summed out
    assert square["shape_size"] == "mismatch"


def test_confidence_is_the_network_posterior_and_threshold_decides() -> None:
    image = render(V3, [box_on(H_ROW)])
    loose = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    det = loose.detect(image, view_square(SEARCH, V3))
    assert det.confidence == pytest.approx(loose.network.posterior(det.cues), abs=1e-12)
    strict = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK), threshold=min(1.0, det.confidence + 1e-6))
    assert not strict.detect(image, view_square(SEARCH, V3)).seen
    # a network that learned that strong colour means nothing and matches are as common without the object
    records = [({"colour": c, "shape_size": s, "texture": "uniform", "lighting": "normal"}, p)
               for c in ("none", "weak", "strong") for s in ("none", "mismatch", "partial", "match")
               for p in (False, True)]
    flat = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK), network=CueNetwork.fit(records))
    assert flat.detect(image, view_square(SEARCH, V3)).confidence == pytest.approx(0.5, abs=1e-9)


def test_unusable_pictures_raise_detector_fault(detector: ColourShapeDetector) -> None:
    good = render(V3, [box_on(H_ROW)])
    view = view_square(SEARCH, V3)
    bad = [
        (CameraImage(good.rgb.astype(np.float32) / 255, good.intrinsics, good.pose), "uint8"),
        (CameraImage(good.rgb[..., 0], good.intrinsics, good.pose), "RGB array"),
        (CameraImage(np.dstack([good.rgb, good.rgb[..., :1]]), good.intrinsics, good.pose), "RGB array"),
        (CameraImage(good.rgb[:64], good.intrinsics, good.pose), "intrinsics"),
        (CameraImage(good.rgb, good.intrinsics, CameraPose((0.5, 0.0, 0.02))), "top face"),
    ]
    for image, words in bad:
        with pytest.raises(DetectorFault, match=words):
            detector.detect(image, view)
    with pytest.raises(DetectorFault, match="view_blocks"):
        detector.detect(good, np.array([48]))
    with pytest.raises(DetectorFault, match="view_blocks"):
        detector.detect(good, np.array([], dtype=int))
    with pytest.raises(DetectorFault, match="CameraImage"):
        detector.detect(good.rgb, view)  # type: ignore[arg-type]


def test_a_network_that_rules_the_cues_out_raises_detector_fault() -> None:
    d = CueNetwork.default().to_dict()
    d["tables"]["colour"] = [[[1.0, 0.0, 0.0]] * 3] * 2  # hand-edited: a blob of the hue is impossible
    det = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK), network=CueNetwork.from_dict(d))
    with pytest.raises(DetectorFault, match="probability 0"):
        det.detect(render(V3, [box_on(H_ROW)]), view_square(SEARCH, V3))


PIN_RGB = (0.95, 0.75, 0.05)


@pytest.mark.parametrize("zoom", [2, 3])
def test_the_pin_head_is_a_disc_and_a_same_size_square_is_not(zoom: int) -> None:
    disc = ColourShapeDetector(FRAME, (BLOCK, BLOCK), PIN_RGB, object_shape="disc")
    v = SEARCH.viewpoints.index((2, 3), zoom)
    head = on_block(SEARCH.lattice.index(2, 3), (BLOCK, BLOCK), PIN_RGB, disc=True)
    seen = detect(disc, v, [head])
    assert seen.seen and named(disc, seen.cues)["shape_size"] == "match"
    assert SEARCH.lattice.index(2, 3) in seen.blocks
    square = detect(disc, v, [on_block(SEARCH.lattice.index(2, 3), (BLOCK, BLOCK), PIN_RGB)])
    assert not square.seen and named(disc, square.cues)["shape_size"] == "mismatch"  # fills its square: a plate
    assert not detect(disc, v, [on_block(SEARCH.lattice.index(2, 3), (BLOCK, BLOCK), RED, disc=True)]).seen


def test_block_centres_rule_out_an_object_passing_in_from_a_neighbour() -> None:
    """A moving object is seen only over a view block's centre: a box reaching 0.35 blocks into the
    close-up of the block next to its own shows a strip that the plain detector takes for a part of the
    box; with ``block_centres`` it is left out (nothing seen). Over the centre, or in a wide view that
    holds its own blocks, it is seen."""
    plain = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK))
    gated = ColourShapeDetector(FRAME, (2 * BLOCK, BLOCK), block_centres=True)
    v1 = SEARCH.viewpoints.index((2, 4), 1)  # the close-up of r2c4 (x in [4, 5] blocks)
    blocks = view_square(SEARCH, v1)
    passing = Thing(((4.35 - 1.0) * BLOCK, 2.5 * BLOCK), (2 * BLOCK, BLOCK))  # x in [2.35, 4.35] blocks
    over = Thing(((4.6 + 1.0) * BLOCK, 2.5 * BLOCK), (2 * BLOCK, BLOCK))  # x in [4.6, 6.6]: not c4's centre
    centred = Thing(((4.4 + 1.0) * BLOCK, 2.5 * BLOCK), (2 * BLOCK, BLOCK))  # x in [4.4, 6.4]: over it
    image = render(v1, [passing])
    assert plain.detect(image, blocks).seen
    gated_view = gated.detect(image, blocks)
    assert not gated_view.seen and named(gated, gated_view.cues)["colour"] == "none"
    assert not gated.detect(render(v1, [over]), blocks).seen
    assert gated.detect(render(v1, [centred]), blocks).seen
    grazing = Thing(((4.49 + 1.0) * BLOCK, 2.5 * BLOCK), (2 * BLOCK, BLOCK))  # 0.5 mm past the centre: a boundary
    assert plain.detect(render(v1, [grazing]), blocks).seen and not gated.detect(render(v1, [grazing]), blocks).seen
    wide = SEARCH.viewpoints.index((2, 3), 3)  # a 5 x 5 view over cols 1-5: the box's own blocks' centres
    assert gated.detect(render(wide, [passing]), view_square(SEARCH, wide)).seen


def test_bad_configuration_raises_robot_error() -> None:
    with pytest.raises(RobotError, match="grey"):
        ColourShapeDetector(FRAME, (0.1, 0.05), object_rgb=(0.5, 0.5, 0.5))
    with pytest.raises(RobotError, match="object_size_m"):
        ColourShapeDetector(FRAME, (0.1, 0.0))
    with pytest.raises(RobotError, match="threshold"):
        ColourShapeDetector(FRAME, (0.1, 0.05), threshold=1.5)
    tiny = CueNetwork.fit([({"colour": 1}, True), ({"colour": 0}, False)],
                          structure=(Variable("present", ("absent", "present")),
                                     Variable("colour", CUE_STATES["colour"], ("present",))))
    with pytest.raises(RobotError, match="lighting"):
        ColourShapeDetector(FRAME, (0.1, 0.05), network=tiny)


def test_with_the_pybullet_world_when_available() -> None:
    world_mod = pytest.importorskip("armsearch.robot.world")
    try:
        world = world_mod.PybulletWorld(SEARCH, world_mod.WorldConfig(pixels=96), seed=3)
    except Exception as exc:  # the world is another helper's work in progress
        pytest.skip(f"pybullet world unavailable: {exc}")
    with world:
        det = ColourShapeDetector(world.frame, (2 * BLOCK, BLOCK), object_rgb=world.config.object_rgb,
                                  object_height_m=world.config.object_height_m)
        world.place(H_ROW, np.random.default_rng(0))
        taken = set(SEARCH.placements.blocks_of(H_ROW).tolist())
        for d in world.distractors:
            taken |= set(d.blocks)
        away = next(v for v in range(SEARCH.n_viewpoints) if SEARCH.viewpoints.level[v] == 2
                    and not set(view_square(SEARCH, v).tolist()) & taken)
        results = {}
        for name, v in (("over", V3), ("close", SEARCH.viewpoints.index(20, 1)), ("away", away)):
            world.set_zoom(v)
            world.arm.move_camera(world.viewpoint_pose(v))
            results[name] = det.detect(world.camera.capture(), view_square(SEARCH, v))
        assert results["over"].seen and set(results["over"].blocks[:2]) == {19, 20}
        assert sum(results["over"].pixels[:2]) >= 0.95 * sum(results["over"].pixels)
        assert results["close"].seen and results["close"].blocks == (20,)
        assert not results["away"].seen and named(det, results["away"].cues)["colour"] == "none"
