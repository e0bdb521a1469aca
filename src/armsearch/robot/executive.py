"""The executive: plan, move, capture, detect, update the belief, log; stop; then reach.

As in Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects" (section 2), the
executive drives the eye-in-hand arm through the snapshots the planner picks, feeds the detector's
O1/O2 into the belief update of :func:`armsearch.evaluation.episode.run_episode`, and, once a block
is declared, reaches for the object: the end effector is brought down onto the estimated object
centre and the contact is confirmed (a push, as for the coupler pin of the paper's railway
application).

Faults: every stage of a snapshot (move, capture, detect) is retried ``retries`` times on a
:class:`~armsearch.robot.interfaces.RobotError`, an empty or black picture, or any detector
exception; then the snapshot is skipped (:class:`~armsearch.evaluation.episode.SnapshotSkipped`),
the belief is left alone and the planner replans. Viewpoints the arm cannot reach within tolerance
are removed from the action set before planning (``SearchModel.restricted``), with a warning.

The world is used by duck typing (:class:`armsearch.robot.world.PybulletWorld` or a fake):
``place(h, rng)``, ``set_zoom(v)``, ``viewpoint_pose(v)``, ``reachable_viewpoints()``, ``arm``,
``camera`` and ``frame``.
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
from armsearch.search.interception import ReachPlan
from armsearch.search.stopping import block_marginals
from armsearch.search.structured import HOME, SearchModel

#: A picture whose brightest channel value is below this is "black" (no light, lens cap, dead sensor).
BLACK_LEVEL = 8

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
                 on_fault: Callable[[int, int, str, str, str], None] | None = None) -> None:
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
        self.attempts = 0
        self.records: list[SnapshotRecord] = []
        self.fault_count = 0
        self.pose = HOME
        self.reach_result: ReachResult | None = None
        self.reach_target_m: tuple[float, float, float] | None = None

    @property
    def last(self) -> SnapshotRecord | None:
        return self.records[-1] if self.records else None

    def _fault(self, viewpoint: int, kind: str, outcome: str, message: str) -> None:
        self.fault_count += 1
        if self.log is not None and self.run_id is not None:
            self.log.log_fault(self.run_id, attempt=self.attempts, viewpoint=viewpoint, kind=kind, outcome=outcome,
                               message=message)
        if self.on_fault is not None:
            self.on_fault(self.attempts, viewpoint, kind, outcome, message)

    def _tries(self, viewpoint: int, kind: str, action: Callable[[], Any], reached: bool) -> Any:
        """``action()`` up to 1 + retries times; its failures are logged, the last one skips the snapshot."""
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
                raise SnapshotSkipped(f"{kind} at {name}: {message}", kind=kind, reached=reached)
        raise AssertionError("unreachable")  # pragma: no cover

    def observe(self, viewpoint: int, now_s: float = 0.0) -> Reading:
        """Move, capture, detect at planning viewpoint ``viewpoint`` starting at robot time ``now_s``."""
        self.attempts += 1
        v = int(viewpoint)
        world_v = int(self.viewpoints[v])

        def move() -> CameraPose:
            self.world.set_zoom(world_v)
            return self.world.arm.move_camera(self.world.viewpoint_pose(world_v))

        def capture() -> CameraImage:
            image = self.world.camera.capture()
            problem = image_problem(image)
            if problem is not None:
                raise _Unusable(problem)
            return image

        pose = self._tries(v, "arm", move, reached=False)
        image = self._tries(v, "camera", capture, reached=True)
        blocks = view_square(self.search, v)
        detection = self._tries(v, "detector", lambda: self.detector.detect(image, blocks), reached=True)
        self.records.append(SnapshotRecord(self.attempts, v, world_v, pose, image, detection))
        timing = self.search.timing
        picture = now_s + timing.travel_s(self.search.travel_m(self.pose, v)) + timing.settle_s
        self.pose = v
        return Reading(SEEN if detection.seen else NOT_SEEN, picture, picture + timing.lag_s)

    def reach(self, plan: ReachPlan) -> bool:
        """Push at the plan's target (retried on an arm fault); whether the fingertips touched the object."""
        target = self.world.frame.to_world(np.array(plan.target_m))
        self.reach_target_m = (float(target[0]), float(target[1]), float(target[2]))
        message = ""
        for attempt in range(self.retries + 1):
            try:
                self.reach_result = self.world.arm.reach(self.reach_target_m)
                return bool(self.reach_result.contact)
            except RobotError as exc:
                message = f"{type(exc).__name__}: {exc}"
                self._fault(-1, "reach", "failed" if attempt == self.retries else "retried", message)
        self.reach_result = ReachResult(False, self.reach_target_m, f"reach failed: {message}")
        return False


class _Unusable(Exception):  # noqa: N818
    """A capture that returned a picture the detector cannot use."""


@dataclass
class RobotEpisode:
    """One robot search: the episode (on the planning model), the reach, what was removed and recorded."""

    episode: Episode
    search: SearchModel
    reached: bool
    reach: ReachResult | None
    removed_viewpoints: tuple[str, ...]
    records: list[SnapshotRecord] = field(repr=False)
    run_id: int | None = None
    reach_target_m: tuple[float, float, float] | None = None
    fault_events: int = 0

    def summary(self) -> dict[str, Any]:
        """The model backend's summary plus ``reached``, ``faults`` and ``removed_viewpoints``."""
        return self.episode.summary(self.search) | {
            "reached": self.reached, "faults": len(self.episode.faults),
            "removed_viewpoints": list(self.removed_viewpoints)}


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
                     planner_name: str | None = None, backend: str = "pybullet", truth: int | None = None
                     ) -> RobotEpisode:
    """One search and reach in ``world``.

    ``planner`` is a planner for ``search`` or a factory ``SearchModel -> Planner`` (needed when the arm
    cannot reach every viewpoint: the planner must be built on the restricted model). The true
    hypothesis is drawn from the prior with ``default_rng(seed)`` (unless ``truth`` is given) and
    placed in the world with the same generator. ``log`` gets the run, every step (with its image
    under ``image_dir`` when given, else under the log's image folder) and every fault; a
    KeyboardInterrupt marks the run ``interrupted`` and propagates, any other error marks it
    ``failed``.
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
    sensor = RobotSensor(plan_search, world, detector, log=log, run_id=run_id, retries=retries, viewpoints=mapping,
                         on_fault=on_fault)
    lattice = plan_search.lattice

    def step_done(step: Step) -> None:
        record = sensor.last
        assert record is not None and record.attempt == step.attempt
        if log is not None and run_id is not None:
            marginals = block_marginals(plan_search, step.belief)
            mode = int(np.argmax(marginals))
            mode_name = ("absent" if step.belief[plan_search.absent_index] > marginals[mode]
                         else lattice.block_name(mode))
            log.log_step(run_id, step=step.index, attempt=step.attempt, viewpoint=record.world_viewpoint,
                         name=step.name, zoom=step.zoom, pose_m=record.pose.position_m, observation=step.observation,
                         confidence=record.detection.confidence,
                         detected_blocks=[lattice.block_name(int(b)) for b in record.detection.blocks],
                         max_belief=step.max_belief, entropy_bits=step.entropy_bits, mode_block=mode_name,
                         travel_m=step.travel_m, plan_seconds=step.plan_seconds, image=record.image.rgb)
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
            if status == "done" and episode is not None:
                target_block = episode.declaration.target
                declared = (lattice.block_name(lattice.index(*target_block)) if isinstance(target_block, tuple)
                            else str(target_block))
                reach = sensor.reach_result
                log.finish(run_id, "done", declared=declared,
                           correct=episode.correct, reached=bool(reach is not None and reach.contact),
                           detail=f"stopped by the {episode.stopped_by}"
                                  + ("" if reach is None else f"; reach: {reach.detail}"))
            else:
                log.finish(run_id, status, detail="Ctrl-C" if status == "interrupted" else "error")
    assert episode is not None
    reach = sensor.reach_result
    return RobotEpisode(episode, plan_search, bool(reach is not None and reach.contact), reach, removed,
                        sensor.records, run_id, sensor.reach_target_m, sensor.fault_count)


def save_robot_gif(robot_episode: RobotEpisode, path: str | Path, seconds_per_frame: float = 0.8) -> Path:
    """An animated GIF: the camera image beside the belief map
    (:func:`armsearch.evaluation.figures.save_search_gif`), one frame per step after the prior's; the last
    frame names the declaration and the reach."""
    from armsearch.evaluation.figures import save_search_gif

    search, episode = robot_episode.search, robot_episode.episode
    records = robot_episode.records
    if not records:
        raise RobotError(f"{path}: no snapshot was taken, so there is no camera image to animate")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reach = ("no reach" if robot_episode.reach is None
             else "reach: contact" if robot_episode.reached else "reach: no contact")
    banners = [f"{search.name}: search in the simulated world",
               *(f"{search.name}: snapshot {step.index}" for step in episode.steps[:-1]),
               f"declared {episode.declaration.as_json()} ({'correct' if episode.correct else 'wrong'}) after "
               f"{episode.snapshots} snapshots; {reach}"]
    titles = [f"camera {step.name}: confidence {record.detection.confidence:.2f} -> {step.observation}"
              for step, record in zip(episode.steps, records, strict=True)]
    return save_search_gif(search, episode, path, seconds_per_frame,
                           camera_images=[np.asarray(record.image.rgb) for record in records],
                           camera_titles=titles, banners=banners)


def build_world_and_detector(search: SearchModel, *, pixels: int = 96, seed: int = 0) -> tuple[Any, Detector]:
    """The pybullet world of the scenario and the colour/shape detector with the scenario's cue network
    (``detection.network``; the default network when the scenario has none)."""
    from armsearch.robot.bayesnet import CueNetwork
    from armsearch.robot.detector import ColourShapeDetector
    from armsearch.robot.world import PybulletWorld, WorldConfig

    world = PybulletWorld(search, WorldConfig(pixels=pixels), seed=seed)
    try:
        tables = search.scenario.detection.network if search.scenario is not None else None
        network = CueNetwork.default() if tables is None else CueNetwork.from_dict(tables)
        block = search.lattice.block_m
        length, width = search.scenario.object.size_blocks if search.scenario is not None else (1, 1)
        detector = ColourShapeDetector(world.frame, (length * block, width * block),
                                       object_rgb=world.config.object_rgb, network=network,
                                       object_height_m=world.config.object_height_m)
    except BaseException:
        world.close()
        raise
    return world, detector
