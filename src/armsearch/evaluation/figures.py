"""Pictures of a search: the belief as a heat map over blocks, each view's footprint drawn on it; the GIF
beside the camera's pictures and a third-person view of the robot, when given."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import imageio.v2 as imageio
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Rectangle
from matplotlib.text import Text

from armsearch.evaluation.episode import Episode, Step
from armsearch.search.stopping import block_marginals
from armsearch.search.structured import SearchModel


def _view_rectangle(search: SearchModel, step: Step) -> Rectangle:
    """The (clipped) square of blocks the snapshot saw, in block coordinates."""
    radius = (int(search.viewpoints.view_blocks[step.viewpoint]) - 1) // 2
    row, col = step.block
    top, left = max(0, row - radius), max(0, col - radius)
    bottom = min(search.lattice.rows - 1, row + radius)
    right = min(search.lattice.cols - 1, col + radius)
    colour = "lime" if step.observation == "O1" else "white"
    return Rectangle((left - 0.5, top - 0.5), right - left + 1, bottom - top + 1, fill=False, lw=2.5,
                     edgecolor=colour)


def _draw(ax: Axes, search: SearchModel, belief: np.ndarray, title: str, step: Step | None,
          truth: int | None) -> None:
    grid = block_marginals(search, belief).reshape(search.lattice.shape)
    ax.imshow(grid, cmap="magma", vmin=0.0, vmax=max(1e-9, float(grid.max())), interpolation="nearest")
    if truth is not None and truth not in (search.absent_index, search.gone_index):
        for block in search.placements.blocks_of(int(search.motion.placement[truth])):
            r, c = search.lattice.row_col(int(block))
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, lw=1.2, ls="--", edgecolor="cyan"))
    if step is not None:
        ax.add_patch(_view_rectangle(search, step))
        ax.plot(step.block[1], step.block[0], marker="+", color="lime" if step.observation == "O1" else "white",
                ms=10, mew=2)
    ax.set_title(title, fontsize=8)
    ax.set_xticks(range(search.lattice.cols))
    ax.set_yticks(range(search.lattice.rows))
    ax.tick_params(labelsize=6)


def _titles(search: SearchModel, episode: Episode) -> list[tuple[np.ndarray, str, Step | None]]:
    frames: list[tuple[np.ndarray, str, Step | None]] = [
        (episode.prior, f"prior  P(absent)={episode.prior[search.absent_index]:.2f}", None)]
    for step in episode.steps:
        frames.append((step.belief, f"{step.index}: zoom {step.zoom} at r{step.block[0]}c{step.block[1]} -> "
                                    f"{step.observation}\nmax b={step.max_belief:.2f}  H={step.entropy_bits:.1f} bits",
                       step))
    return frames


def save_search_png(search: SearchModel, episode: Episode, path: str | Path, columns: int = 5) -> Path:
    """All steps side by side: block-coverage probability, the view (white: O2, green: O1), the truth."""
    frames = _titles(search, episode)
    rows = math.ceil(len(frames) / columns)
    aspect = search.lattice.rows / search.lattice.cols
    fig, axes = plt.subplots(rows, columns, figsize=(3.0 * columns, 3.0 * rows * aspect + 0.8), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, (belief, title, step) in zip(axes.ravel(), frames, strict=False):
        ax.set_axis_on()
        _draw(ax, search, belief, title, step, episode.truth)
    declared = episode.declaration.as_json()
    fig.suptitle(f"{search.name}: declared {declared} ({'correct' if episode.correct else 'wrong'}) after "
                 f"{episode.snapshots} snapshots; dashed cyan = true placement", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_search_gif(search: SearchModel, episode: Episode, path: str | Path, seconds_per_frame: float = 0.8,
                    camera_images: list[np.ndarray] | None = None, camera_titles: list[str] | None = None,
                    banners: list[str] | None = None, scene_images: list[np.ndarray] | None = None,
                    scene_titles: list[str] | None = None, truths: list[int] | None = None) -> Path:
    """An animated GIF of the belief, step by step: the prior's frame, then one per snapshot. With
    ``camera_images`` (one per snapshot) the picture is drawn left of the belief map, titled by
    ``camera_titles``; with ``scene_images`` (a third-person view of the robot, one per frame, or one more
    for a last frame after the search, e.g. the push) right of it, titled by ``scene_titles``; ``banners``
    (one per frame) head the frames. The true placement is outlined on the map: ``episode.truth``, or
    ``truths[k]`` in frame k (one per frame: a moving object's). One figure is redrawn frame by frame."""
    frames = _titles(search, episode)
    snapshots = len(frames) - 1
    for name, given in (("camera_images", camera_images), ("camera_titles", camera_titles)):
        if given is not None and len(given) != snapshots:
            raise ValueError(f"{name}: one per snapshot ({snapshots}), got {len(given)}")
    if scene_images is not None:
        if len(scene_images) not in (len(frames), len(frames) + 1):
            raise ValueError(f"scene_images: one per frame ({len(frames)}) or one more, got {len(scene_images)}")
        frames += [frames[-1]] * (len(scene_images) - len(frames))
        if scene_titles is not None and len(scene_titles) != len(scene_images):
            raise ValueError(f"scene_titles: one per scene image ({len(scene_images)}), got {len(scene_titles)}")
    for name, given in (("banners", banners), ("truths", truths)):
        if given is not None and len(given) != len(frames):
            raise ValueError(f"{name}: one per frame ({len(frames)}), got {len(given)}")
    animation = _Animation(search, episode, camera_images, scene_images, banners is not None)
    images = []
    for k, (belief, title, step) in enumerate(frames):
        animation.belief(belief, title, step, episode.truth if truths is None else truths[k])
        shot = min(k, snapshots) - 1
        if camera_images is not None and shot >= 0:
            animation.camera(camera_images[shot], None if camera_titles is None else camera_titles[shot])
        if scene_images is not None:
            animation.scene(scene_images[k], None if scene_titles is None else scene_titles[k])
        images.append(animation.draw(None if banners is None else banners[k]))
    path = Path(path)
    imageio.mimsave(path, images, duration=seconds_per_frame, loop=0)
    return path


class _Animation:
    """One figure of the GIF: camera | belief map | scene panels (the ones given), redrawn per frame."""

    def __init__(self, search: SearchModel, episode: Episode, camera_images: list[np.ndarray] | None,
                 scene_images: list[np.ndarray] | None, banners: bool) -> None:
        self.search = search
        panels = 1 + (camera_images is not None) + (scene_images is not None)
        self.fig = Figure(figsize=(4.2 * panels, 3.6), dpi=90)
        self.canvas = FigureCanvasAgg(self.fig)
        axes = list(self.fig.subplots(1, panels, squeeze=False)[0])
        self._camera = self._picture(axes.pop(0), camera_images, "camera") if camera_images is not None else None
        self._scene = self._picture(axes.pop(), scene_images, "robot") if scene_images is not None else None
        ax = axes[0]
        grid = block_marginals(search, episode.prior).reshape(search.lattice.shape)
        self._map = ax.imshow(grid, cmap="magma", vmin=0.0, vmax=max(1e-9, float(grid.max())),
                              interpolation="nearest")
        self._truth = [ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, lw=1.2, ls="--", edgecolor="cyan",
                                              visible=False)) for _ in range(max(search.placements.size_blocks))]
        self._view = ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, lw=2.5, edgecolor="white", visible=False))
        (self._marker,) = ax.plot([], [], marker="+", ms=10, mew=2, ls="none")
        ax.set_xticks(range(search.lattice.cols))
        ax.set_yticks(range(search.lattice.rows))
        ax.tick_params(labelsize=6)
        self._map_title = ax.set_title("two-line\nroom", fontsize=8)  # the layout keeps room for the longest titles
        self._banner = self.fig.suptitle("room" if banners else "", fontsize=9)
        self.fig.tight_layout(rect=(0, 0.02, 1, 0.95) if banners else (0, 0, 1, 1))

    @staticmethod
    def _picture(ax: Axes, images: list[np.ndarray], title: str) -> tuple[AxesImage, Text]:
        handle = ax.imshow(np.zeros_like(np.asarray(images[0])), interpolation="nearest")
        ax.set_axis_off()
        return handle, ax.set_title(title, fontsize=8)

    def belief(self, belief: np.ndarray, title: str, step: Step | None, truth: int) -> None:
        search = self.search
        placement = -1 if truth in (search.absent_index, search.gone_index) else int(search.motion.placement[truth])
        blocks = [] if placement < 0 else [int(b) for b in search.placements.blocks_of(placement)]
        for k, patch in enumerate(self._truth):
            patch.set_visible(k < len(blocks))
            if k < len(blocks):
                r, c = search.lattice.row_col(blocks[k])
                patch.set_xy((c - 0.5, r - 0.5))
        grid = block_marginals(self.search, belief).reshape(self.search.lattice.shape)
        self._map.set_data(grid)
        self._map.set_clim(0.0, max(1e-9, float(grid.max())))
        self._map_title.set_text(title)
        if step is not None:
            shape = _view_rectangle(self.search, step)
            self._view.set_bounds(*shape.get_xy(), shape.get_width(), shape.get_height())
            self._view.set_edgecolor(shape.get_edgecolor())
            self._view.set_visible(True)
            self._marker.set_data([step.block[1]], [step.block[0]])
            self._marker.set_color(shape.get_edgecolor())

    def camera(self, image: np.ndarray, title: str | None) -> None:
        self._set(self._camera, image, title)

    def scene(self, image: np.ndarray, title: str | None) -> None:
        self._set(self._scene, image, title)

    @staticmethod
    def _set(panel: tuple[AxesImage, Text] | None, image: np.ndarray, title: str | None) -> None:
        assert panel is not None
        panel[0].set_data(np.asarray(image))
        if title is not None:
            panel[1].set_text(title)

    def draw(self, banner: str | None) -> np.ndarray:
        if banner is not None:
            self._banner.set_text(banner)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
