"""The executive: plan, move, capture, detect, update the belief, log; stop; then reach.

As in Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects" (section 2), the
executive drives the eye-in-hand arm through the snapshots the planner picks, feeds the detector's
O1/O2 into the belief update of :func:`armsearch.evaluation.episode.run_episode`, and, once a block
is declared, reaches for the object: the end effector is brought down onto it and the contact is
confirmed (a push, as for the coupler pin of the paper's railway application).

Time. The arm keeps the robot clock of the episode loop. A snapshot starting at ``now_s`` takes the
arm's own joint-space seconds for the move (``arm.last_move_s``; an arm that does not report them is
charged the scenario's Cartesian ``travel / camera_speed``), then the world's ``settle_s`` (its
``timing``: its own settle, capture and detection seconds; else the scenario's); the
picture is taken then, with the world run to that time (``world.advance_to``: a moving object is
pictured where it is), and the detection is done ``capture_s + detect_s`` later. The push
(:func:`armsearch.search.interception.plan_reach`: the fingertips at ``plan.target_m`` by
``plan.arrive_s``, waiting for a moving object there) starts at the declaration and takes the arm's
own travel time: a static object is pressed (``arm.press``); for a moving one the fingertips come down
onto its line of travel just below its top and hold until it runs into them (``arm.wait_for``), the
point moved on along the axis at the plan's speed by however much later than the plan the arm
arrives, so that it keeps the plan's lead on the object. The sensor returns the contact and its
time (:class:`~armsearch.search.interception.Contact`); an arm without ``wait_for`` gets
``arm.reach(point)``. The search starts with the camera at the planning model's home pose
(``world.home_pose()``), where the model's first interval starts.

Faults: every stage of a snapshot (move, capture, detect) is retried ``retries`` times on a
:class:`~armsearch.robot.interfaces.RobotError`, an empty or black picture, or any detector
exception; then the snapshot is skipped (:class:`~armsearch.evaluation.episode.SnapshotSkipped`),
the belief is left alone and the planner replans. Viewpoints the arm cannot reach within tolerance
are removed from the action set before planning (``SearchModel.restricted``), with a warning.

The world is used by duck typing (:class:`armsearch.robot.world.PybulletWorld` or a fake):
``place(h, rng)``, ``set_zoom(v)``, ``viewpoint_pose(v)``, ``reachable_viewpoints()``, ``arm``,
``camera`` and ``frame``; when it has them, ``truth``, ``advance_to(t)``, ``home_pose()``,
``known_object`` and ``scene_image()`` (the third-person view of the GIF).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armsearch.evaluation.episode import Episode, Reading, SnapshotSkipped, Step, run_episode, sample_truth
from armsearch.planners.base import Planner
from armsearch.robot.geometry import view_square
from armsearch.robot.interfaces import CameraImage, CameraPose, Detection, Detector, ReachResult, RobotError
from armsearch.robot.runlog import RunLog
from armsearch.search.detection import NOT_SEEN, SEEN
from armsearch.search.interception import Contact, ReachPlan
from armsearch.search.stopping import block_marginals
from armsearch.search.structured import HOME, SearchModel

#: A picture whose brightest channel value is below this is "black" (no light, lens cap, dead sensor).
BLACK_LEVEL = 8
#: How far below a moving object's top face the fingertips wait for it (at most half its height).
HOLD_BELOW_TOP_M = 0.008

PlannerFactory = Callable[[SearchModel], Planner]


@dataclass(frozen=True)
class SnapshotRecord:
    """What one successful snapshot produced: the pose reached, the picture and the verdict."""

    attempt: int
    viewpoint: int  # index in the planning model
    world_viewpoint: int  # index in the world's (full) model
    pose: CameraPose
    image: CameraImage = field(repr=False)
    detection: Detection
    #: the third-person view at the picture (when the sensor records them)
    scene: np.ndarray | None = field(default=None, repr=False)
    #: the world's true hypothesis at the picture (None: the world does not say)
    truth: int | None = None

    @property
    def observation(self) -> int:
        return SEEN if self.detection.seen else NOT_SEEN


def image_problem(image: Any) -> str | None:
    """Why a capture is unusable (``"empty image"``, ``"black image"``, a bad shape), or None when fine."""
    rgb = getattr(image, "rgb", None)
    if rgb is None:
        return "empty image (no pixel data)"
    rgb = np.asarray(rgb)
    if rgb.size == 0:
        return "empty image (0 pixels)"
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        return f"image of shape {rgb.shape}, expected (height, width, 3)"
    if int(rgb.max()) < BLACK_LEVEL:
        return f"black image (brightest value {int(rgb.max())} < {BLACK_LEVEL})"
    return None


class RobotSensor:
    """The :class:`~armsearch.evaluation.episode.Sensor` of a world: move, capture, detect (each retried).

    ``search`` is the planning model; ``viewpoints[v]`` is the world's index of its viewpoint ``v``
    (default: the same index). Every failed try goes to ``log`` (run ``run_id``) and to ``on_fault``
    as ``(attempt, world viewpoint, kind, outcome, message)``.
    """

    def __init__(self, search: SearchModel, world: Any, detector: Detector, *, log: RunLog | None = None,
                 run_id: int | None = None, retries: int = 1, viewpoints: np.ndarray | None = None,
                 on_fault: Callable[[int, int, str, str, str], None] | None = None, scene_views: bool = False) -> None:
        if retries < 0:
            raise RobotError(f"RobotSensor: retries must be >= 0, got {retries}")
        if log is not None and run_id is None:
            raise RobotError("RobotSensor: a log needs the run_id of RunLog.start_run")
        self.search = search
        self.world = world
        self.detector = detector
        self.log = log
        self.run_id = run_id
        self.retries = int(retries)
        self.viewpoints = (np.arange(search.n_viewpoints) if viewpoints is None
                           else np.asarray(viewpoints, dtype=np.int64))
        if self.viewpoints.shape != (search.n_viewpoints,):
            raise RobotError(f"RobotSensor: viewpoints maps {self.viewpoints.shape} indices, the planning model "
                             f"has {search.n_viewpoints} viewpoints")
        self.on_fault = on_fault
        self.scene_views = bool(scene_views) and callable(getattr(world, "scene_image", None))
        self.attempts = 0
        self.records: list[SnapshotRecord] = []
        self.fault_count = 0
        self.pose = HOME
        self.reach_result: ReachResult | None = None
        self.reach_target_m: tuple[float, float, float] | None = None
        #: robot clock at the end of the push (None before it)
        self.reach_done_s: float | None = None
        #: third-person views at the start and at the end of the push (with ``scene_views``)
        self.scene_start: np.ndarray | None = self._scene()
        self.scene_push: np.ndarray | None = None

    @property
    def truth(self) -> int:
        """The world's current true hypothesis (what the episode loop judges the declaration against)."""
        return int(self.world.truth)

    @property
    def last(self) -> SnapshotRecord | None:
        return self.records[-1] if self.records else None

    def _scene(self) -> np.ndarray | None:
        return np.asarray(self.world.scene_image()) if self.scene_views else None

    def _advance(self, t: float) -> None:
        advance = getattr(self.world, "advance_to", None)
        if advance is not None:
            advance(t)

    def _fault(self, viewpoint: int, kind: str, outcome: str, message: str) -> None:
        self.fault_count += 1
        if self.log is not None and self.run_id is not None:
            self.log.log_fault(self.run_id, attempt=self.attempts, viewpoint=viewpoint, kind=kind, outcome=outcome,
                               message=message)
        if self.on_fault is not None:
            self.on_fault(self.attempts, viewpoint, kind, outcome, message)

    def _tries(self, viewpoint: int, kind: str, action: Callable[[], Any], reached: bool,
               at_s: Callable[[], float | None] = lambda: None) -> Any:
        """``action()`` up to 1 + retries times; its failures are logged, the last one skips the snapshot
        (``at_s()`` is the robot clock then)."""
        name = self.search.viewpoint_names[viewpoint]
        for attempt in range(self.retries + 1):
            try:
                return action()
            except _Unusable as exc:
                message = str(exc)
            except RobotError as exc:
                message = f"{type(exc).__name__}: {exc}"
            except Exception as exc:
                if kind != "detector":
                    raise
                message = f"{type(exc).__name__}: {exc}"
            last = attempt == self.retries
            self._fault(int(self.viewpoints[viewpoint]), kind, "skipped" if last else "retried",
                        f"{name}: {message}")
            if last:
                raise SnapshotSkipped(f"{kind} at {name}: {message}", kind=kind, reached=reached, at_s=at_s())
        raise AssertionError("unreachable")  # pragma: no cover

    def _move_seconds(self, viewpoint: int) -> float:
        """The arm's seconds for the move just made (its joint-space time, else the model's Cartesian one)."""
        seconds = getattr(self.world.arm, "last_move_s", None)
        if seconds is None:
            return float(self.search.timing.travel_s(self.search.travel_m(self.pose, viewpoint)))
        return float(seconds)

    def observe(self, viewpoint: int, now_s: float = 0.0) -> Reading:
        """Move, capture, detect at planning viewpoint ``viewpoint`` starting at robot time ``now_s``; the
        Reading carries the arm's times (module docstring)."""
        self.attempts += 1
        v = int(viewpoint)
        world_v = int(self.viewpoints[v])
        timing = getattr(self.world, "timing", self.search.timing)
        clock = {"now": float(now_s)}

        def move() -> CameraPose:
            self.world.set_zoom(world_v)
            return self.world.arm.move_camera(self.world.viewpoint_pose(world_v))

        def capture() -> CameraImage:
            self._advance(clock["now"])
            clock["now"] += timing.capture_s
            image = self.world.camera.capture()
            problem = image_problem(image)
            if problem is not None:
                raise _Unusable(problem)
            return image

        self._advance(now_s)
        pose = self._tries(v, "arm", move, reached=False)
        clock["now"] = now_s + self._move_seconds(v) + timing.settle_s
        image = self._tries(v, "camera", capture, reached=True, at_s=lambda: clock["now"])
        picture = clock["now"] - timing.capture_s  # a retried capture is a later picture
        blocks = view_square(self.search, v)

        def detect() -> Detection:
            clock["now"] += timing.detect_s
            return self.detector.detect(image, blocks)

        detection = self._tries(v, "detector", detect, reached=True, at_s=lambda: clock["now"])
        self.records.append(SnapshotRecord(self.attempts, v, world_v, pose, image, detection, self._scene(),
                                           getattr(self.world, "truth", None)))
        self.pose = v
        return Reading(SEEN if detection.seen else NOT_SEEN, picture, clock["now"])

    def _push_point(self, plan: ReachPlan, start_s: float) -> tuple[np.ndarray, float]:
        """The world point of the push and the arm's own arrival time there. A static object's point is on the
        table (the press comes down on whatever stands there); a moving object's is on its line of travel
        ``HOLD_BELOW_TOP_M`` below its top (at most half its height), and keeps the plan's lead on the
        object: when the arm arrives later than the plan (its joint-space travel is not the model's), the
        point moves on along the axis at the plan's speed by the delay (fixed point)."""
        frame = self.world.frame
        target = frame.to_world(np.array(plan.target_m, dtype=float))
        arrival = getattr(self.world.arm, "arrival_s", None)
        if self.search.is_static or arrival is None:
            return target, plan.arrive_s
        known = getattr(self.world, "known_object", None)
        height = 0.0 if known is None else known.height_m
        target[2] += height - min(HOLD_BELOW_TOP_M, height / 2)
        axis = frame.axis_world(self.search.motion.axis)
        point, arrive = target, plan.arrive_s
        for _ in range(4):
            arrive = arrival(point, start_s)
            point = target + axis * plan.speed_m_s * max(arrive - plan.arrive_s, 0.0)
        return point, arrive

    def _patience_s(self, plan: ReachPlan) -> float:
        """How long the arm holds a moving object's push point past its arrival: until the slowest object
        the scenario allows would have come the planned distance and one block more."""
        speeds = [v for v in self.search.motion.speeds_m_s if v > 0]
        distance = max(plan.contact_s - plan.arrive_s, 0.0) * plan.speed_m_s + self.search.lattice.block_m
        return distance / min(speeds) if speeds else 0.0

    def reach(self, plan: ReachPlan) -> Contact:
        """Push the object of ``plan`` (retried on an arm fault): from the declaration (``plan.arrive_s -
        plan.seconds``) the arm brings its fingertips to the push point in its own travel time; a static
        object is pressed, a moving one waited for on its line of travel (module docstring). Whether the
        fingertips touched it and the robot clock then (or when the arm gave up)."""
        start = plan.arrive_s - plan.seconds
        self._advance(start)
        point, arrive = self._push_point(plan, start)
        self.reach_target_m = (float(point[0]), float(point[1]), float(point[2]))
        message = ""
        for attempt in range(self.retries + 1):
            try:
                if not hasattr(self.world.arm, "wait_for"):
                    self.reach_result = self.world.arm.reach(self.reach_target_m)
                elif self.search.is_static:
                    self.reach_result = self.world.arm.press(point, start)
                else:
                    self.reach_result = self.world.arm.wait_for(point, start, until_s=arrive + self._patience_s(plan))
                break
            except RobotError as exc:
                message = f"{type(exc).__name__}: {exc}"
                self._fault(-1, "reach", "failed" if attempt == self.retries else "retried", message)
        else:
            self.reach_result = ReachResult(False, self.reach_target_m, f"reach failed: {message}")
        result = self.reach_result
        at = result.contact_s if result.contact_s is not None else result.end_s
        self.reach_done_s = plan.contact_s if at is None else float(at)
        self.scene_push = self._scene()
        return Contact(bool(result.contact), self.reach_done_s)


class _Unusable(Exception):  # noqa: N818
    """A capture that returned a picture the detector cannot use."""


@dataclass
class RobotEpisode:
    """One robot search: the episode (on the planning model), the reach, what was removed and recorded.

    ``robot_seconds`` is the arm's clock at the end of the run (the end of its push, when there was one);
    ``scene_start`` and ``scene_push`` are the third-person views at the start and after the push (when
    the run recorded them, see :func:`run_robot_search`)."""

    episode: Episode
    search: SearchModel
    reached: bool
    reach: ReachResult | None
    removed_viewpoints: tuple[str, ...]
    records: list[SnapshotRecord] = field(repr=False)
    run_id: int | None = None
    reach_target_m: tuple[float, float, float] | None = None
    fault_events: int = 0
    robot_seconds: float = 0.0
    scene_start: np.ndarray | None = field(default=None, repr=False)
    scene_push: np.ndarray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        """The model backend's summary plus ``reached``, ``faults``, ``removed_viewpoints`` and ``contact_s``
        (the arm's contact time, None without one); ``robot_seconds`` is the arm's clock at the end."""
        contact = None if self.reach is None else self.reach.contact_s
        return self.episode.summary(self.search) | {
            "reached": self.reached, "faults": len(self.episode.faults),
            "removed_viewpoints": list(self.removed_viewpoints), "robot_seconds": round(self.robot_seconds, 6),
            "contact_s": None if contact is None else round(contact, 6)}


def _is_planner(planner: Any) -> bool:
    return (not isinstance(planner, type) and callable(getattr(planner, "plan", None))
            and callable(getattr(planner, "reset", None)))


def restrict_to_reachable(search: SearchModel, reachable: np.ndarray
                          ) -> tuple[SearchModel, np.ndarray, tuple[str, ...]]:
    """The planning model without the unreachable viewpoints, its map to the full model's indices, and the
    removed names (warned about). Raises :class:`RobotError` when no viewpoint is reachable."""
    keep = np.asarray(reachable, dtype=bool)
    if keep.shape != (search.n_viewpoints,):
        raise RobotError(f"world.reachable_viewpoints() gave shape {keep.shape}, the scenario {search.name} has "
                         f"{search.n_viewpoints} viewpoints")
    if not keep.any():
        heights = sorted({float(h) for h in search.viewpoints.height_m})
        raise RobotError(f"{search.name}: the arm reaches none of the {search.n_viewpoints} viewpoints within "
                         f"tolerance; bring the lattice closer to the arm's base or lower the zoom heights "
                         f"(now {', '.join(f'{h:g}' for h in heights)} m)")
    if keep.all():
        return search, np.arange(search.n_viewpoints), ()
    removed = tuple(search.viewpoint_names[i] for i in np.flatnonzero(~keep))
    shown = ", ".join(removed[:12]) + (f", ... ({len(removed)} in all)" if len(removed) > 12 else "")
    warnings.warn(f"{search.name}: removed {len(removed)} viewpoint(s) the arm cannot reach within tolerance "
                  f"from the action set: {shown}", stacklevel=2)
    restricted = search.restricted(keep, "not reachable by the arm within tolerance")
    mapping = np.flatnonzero(keep)
    names = tuple(search.viewpoint_names[i] for i in mapping)
    if tuple(restricted.viewpoint_names) != names:
        raise RobotError(f"{search.name}: SearchModel.restricted changed the viewpoint order or names")
    return restricted, mapping, removed


def run_robot_search(search: SearchModel, planner: Planner | PlannerFactory, world: Any, detector: Detector, *,
                     seed: int, log: RunLog | None = None, image_dir: str | Path | None = None,
                     max_snapshots: int | None = None, on_step: Callable[[Step, SnapshotRecord], None] | None = None,
                     on_fault: Callable[[int, int, str, str, str], None] | None = None, retries: int = 1,
                     planner_name: str | None = None, backend: str = "pybullet", truth: int | None = None,
                     scene_views: bool = False) -> RobotEpisode:
    """One search and reach in ``world``, the camera starting at the model's home pose.

    ``planner`` is a planner for ``search`` or a factory ``SearchModel -> Planner`` (needed when the arm
    cannot reach every viewpoint: the planner must be built on the restricted model). The true
    hypothesis is drawn from the prior with ``default_rng(seed)`` (unless ``truth`` is given) and
    placed in the world with the same generator. ``log`` gets the run, every step (with its image
    under ``image_dir`` when given, else under the log's image folder) and every fault; a
    KeyboardInterrupt marks the run ``interrupted`` and propagates, any other error marks it
    ``failed``. ``scene_views`` records a third-person view of the world at the start, at every
    snapshot and after the push (for :func:`save_robot_gif`).
    """
    plan_search, mapping, removed = restrict_to_reachable(search, world.reachable_viewpoints())
    if _is_planner(planner):
        if removed:
            raise RobotError(f"{len(removed)} viewpoint(s) are unreachable, so the planner must be built on the "
                             f"restricted model: pass a factory SearchModel -> Planner instead of a planner")
        the_planner: Planner = planner  # type: ignore[assignment]
    else:
        the_planner = planner(plan_search)  # type: ignore[operator]
    rng = np.random.default_rng(seed)
    truth = sample_truth(search, rng) if truth is None else int(truth)
    world.place(truth, rng)
    name = planner_name or getattr(the_planner, "name", type(the_planner).__name__)
    run_id = None
    if log is not None:
        run_id = log.start_run(scenario=search.name, planner=str(name), seed=seed, backend=backend)
        if image_dir is not None:
            log.image_dir = Path(image_dir)
        for viewpoint in removed:
            log.log_fault(run_id, attempt=0, viewpoint=search.viewpoint_names.index(viewpoint), kind="arm",
                          outcome="removed", message=f"{viewpoint}: not reachable within tolerance")
    home = getattr(world, "home_pose", None)
    if home is not None:
        world.arm.put_camera(home())
    sensor = RobotSensor(plan_search, world, detector, log=log, run_id=run_id, retries=retries, viewpoints=mapping,
                         on_fault=on_fault, scene_views=scene_views)

    def step_done(step: Step) -> None:
        record = sensor.last
        assert record is not None and record.attempt == step.attempt
        if log is not None and run_id is not None:
            _log_step(log, run_id, plan_search, step, record)
        if on_step is not None:
            on_step(step, record)

    status = "failed"
    episode: Episode | None = None
    try:
        episode = run_episode(plan_search, the_planner, sensor, truth, max_snapshots=max_snapshots,
                              on_step=step_done)
        status = "done"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        if log is not None and run_id is not None:
            _log_finish(log, run_id, plan_search, episode if status == "done" else None, sensor.reach_result, status)
    assert episode is not None
    reach = sensor.reach_result
    seconds = max(episode.localize_seconds, sensor.reach_done_s if sensor.reach_done_s is not None
                  else episode.robot_seconds)
    return RobotEpisode(episode, plan_search, bool(reach is not None and reach.contact), reach, removed,
                        sensor.records, run_id, sensor.reach_target_m, sensor.fault_count, seconds,
                        sensor.scene_start, sensor.scene_push)


def _log_step(log: RunLog, run_id: int, search: SearchModel, step: Step, record: SnapshotRecord) -> None:
    lattice = search.lattice
    marginals = block_marginals(search, step.belief)
    mode = int(np.argmax(marginals))
    mode_name = "absent" if step.belief[search.absent_index] > marginals[mode] else lattice.block_name(mode)
    log.log_step(run_id, step=step.index, attempt=step.attempt, viewpoint=record.world_viewpoint,
                 name=step.name, zoom=step.zoom, pose_m=record.pose.position_m, observation=step.observation,
                 confidence=record.detection.confidence,
                 detected_blocks=[lattice.block_name(int(b)) for b in record.detection.blocks],
                 max_belief=step.max_belief, entropy_bits=step.entropy_bits, mode_block=mode_name,
                 travel_m=step.travel_m, plan_seconds=step.plan_seconds, image=record.image.rgb)


def _log_finish(log: RunLog, run_id: int, search: SearchModel, episode: Episode | None, reach: ReachResult | None,
                status: str) -> None:
    if episode is None:
        log.finish(run_id, status, detail="Ctrl-C" if status == "interrupted" else "error")
        return
    lattice = search.lattice
    target = episode.declaration.target
    declared = lattice.block_name(lattice.index(*target)) if isinstance(target, tuple) else str(target)
    log.finish(run_id, "done", declared=declared, correct=episode.correct,
               reached=bool(reach is not None and reach.contact),
               detail=f"stopped by the {episode.stopped_by}" + ("" if reach is None else f"; reach: {reach.detail}"))


def save_robot_gif(robot_episode: RobotEpisode, path: str | Path, seconds_per_frame: float = 0.8) -> Path:
    """An animated GIF (:func:`armsearch.evaluation.figures.save_search_gif`): the camera image, the belief
    map and, when the run recorded them (``run_robot_search(..., scene_views=True)``), a third-person view
    of the arm and the scene; one frame for the start, one per snapshot and, after a push, one for it. The
    last frames name the declaration and the reach."""
    from armsearch.evaluation.figures import save_search_gif

    search, episode = robot_episode.search, robot_episode.episode
    records = robot_episode.records
    if not records:
        raise RobotError(f"{path}: no snapshot was taken, so there is no camera image to animate")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reach = robot_episode.reach
    outcome = ("no reach" if reach is None else
               f"reach: contact at {reach.contact_s:.1f} s" if robot_episode.reached and reach.contact_s is not None
               else "reach: contact" if robot_episode.reached else "reach: no contact")
    if episode.gone:
        outcome += " (the object left the workspace)"
    ending = (f"declared {episode.declaration.as_json()} ({'correct' if episode.correct else 'wrong'}) after "
              f"{episode.snapshots} snapshots, {episode.localize_seconds:.1f} s; {outcome}")
    banners = [f"{search.name}: search in the simulated world",
               *(f"{search.name}: snapshot {step.index} at {step.picture_s:.1f} s" for step in episode.steps[:-1]),
               ending]
    titles = [f"camera {step.name}: confidence {record.detection.confidence:.2f} -> {step.observation}"
              for step, record in zip(episode.steps, records, strict=True)]
    scenes: list[np.ndarray] | None = None
    scene_titles: list[str] | None = None
    if robot_episode.scene_start is not None and all(record.scene is not None for record in records):
        scenes = [robot_episode.scene_start, *(record.scene for record in records)]  # type: ignore[list-item]
        scene_titles = ["robot at 0.0 s", *(f"robot at {step.picture_s:.1f} s" for step in episode.steps)]
        if robot_episode.scene_push is not None:
            scenes.append(robot_episode.scene_push)
            scene_titles.append(f"the push, until {robot_episode.robot_seconds:.1f} s")
            banners.append(ending)
    truths = [episode.truth, *(episode.truth if r.truth is None else r.truth for r in records)]
    truths += [episode.final_truth if episode.final_truth is not None else truths[-1]] * (len(banners) - len(truths))
    return save_search_gif(search, episode, path, seconds_per_frame,
                           camera_images=[np.asarray(record.image.rgb) for record in records],
                           camera_titles=titles, banners=banners, scene_images=scenes, scene_titles=scene_titles,
                           truths=truths)


def build_world_and_detector(search: SearchModel, *, pixels: int = 96, seed: int = 0, config: Any = None
                             ) -> tuple[Any, Detector]:
    """The pybullet world of the scenario (its scene by :func:`armsearch.robot.scene.scene_name`) and the
    colour/shape detector of its known object (``world.known_object``: the box, or the coupler's painted
    pin head; a moving object is seen only over a view block's centre) with the scenario's cue
    network (``detection.network``; the default network when the scenario has none). ``config`` (a
    :class:`~armsearch.robot.world.WorldConfig`, default ``WorldConfig(pixels=pixels)``) sets the world."""
    from armsearch.robot.bayesnet import CueNetwork
    from armsearch.robot.detector import ColourShapeDetector
    from armsearch.robot.world import PybulletWorld, WorldConfig

    world = PybulletWorld(search, WorldConfig(pixels=pixels) if config is None else config, seed=seed)
    try:
        tables = search.scenario.detection.network if search.scenario is not None else None
        network = CueNetwork.default() if tables is None else CueNetwork.from_dict(tables)
        known = world.known_object
        detector = ColourShapeDetector(world.frame, known.size_m, object_rgb=known.rgb, network=network,
                                       object_height_m=known.height_m, object_shape=known.shape,
                                       block_centres=not search.is_static)
    except BaseException:
        world.close()
        raise
    return world, detector
