"""Pictures of a search: the belief as a heat map over blocks, each view's footprint drawn on it."""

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
from matplotlib.patches import Rectangle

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
                    banners: list[str] | None = None) -> Path:
    """An animated GIF of the belief, step by step: the prior's frame, then one per snapshot. With
    ``camera_images`` (one per snapshot) the picture is drawn beside the belief map, titled by
    ``camera_titles``; ``banners`` (one per frame) head the frames. One figure is redrawn frame by frame."""
    frames = _titles(search, episode)
    snapshots = len(frames) - 1
    for name, given in (("camera_images", camera_images), ("camera_titles", camera_titles)):
        if given is not None and len(given) != snapshots:
            raise ValueError(f"{name}: one per snapshot ({snapshots}), got {len(given)}")
    if banners is not None and len(banners) != len(frames):
        raise ValueError(f"banners: one per frame ({len(frames)}), got {len(banners)}")
    panels = 1 if camera_images is None else 2
    fig = Figure(figsize=(4.2 * panels, 3.6), dpi=90)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    camera = cam_title = None
    if camera_images is not None:
        camera = axes[0].imshow(np.zeros_like(np.asarray(camera_images[0])), interpolation="nearest")
        axes[0].set_axis_off()
        cam_title = axes[0].set_title("camera", fontsize=8)
    ax = axes[-1]
    grid = block_marginals(search, episode.prior).reshape(search.lattice.shape)
    belief_map = ax.imshow(grid, cmap="magma", vmin=0.0, vmax=max(1e-9, float(grid.max())), interpolation="nearest")
    if episode.truth not in (search.absent_index, search.gone_index):
        for block in search.placements.blocks_of(int(search.motion.placement[episode.truth])):
            r, c = search.lattice.row_col(int(block))
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, lw=1.2, ls="--", edgecolor="cyan"))
    view = ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, lw=2.5, edgecolor="white", visible=False))
    (marker,) = ax.plot([], [], marker="+", ms=10, mew=2, ls="none")
    ax.set_xticks(range(search.lattice.cols))
    ax.set_yticks(range(search.lattice.rows))
    ax.tick_params(labelsize=6)
    map_title = ax.set_title("two-line\nroom", fontsize=8)  # the layout keeps room for the longest titles
    banner = fig.suptitle("room" if banners is not None else "", fontsize=9)
    fig.tight_layout(rect=(0, 0.02, 1, 0.95) if banners is not None else (0, 0, 1, 1))
    images = []
    for k, (belief, title, step) in enumerate(frames):
        grid = block_marginals(search, belief).reshape(search.lattice.shape)
        belief_map.set_data(grid)
        belief_map.set_clim(0.0, max(1e-9, float(grid.max())))
        map_title.set_text(title)
        if step is not None:
            shape = _view_rectangle(search, step)
            view.set_bounds(*shape.get_xy(), shape.get_width(), shape.get_height())
            view.set_edgecolor(shape.get_edgecolor())
            view.set_visible(True)
            marker.set_data([step.block[1]], [step.block[0]])
            marker.set_color(shape.get_edgecolor())
        if camera is not None and camera_images is not None and k > 0:
            camera.set_data(np.asarray(camera_images[k - 1]))
            if cam_title is not None and camera_titles is not None:
                cam_title.set_text(camera_titles[k - 1])
        if banners is not None:
            banner.set_text(banners[k])
        canvas.draw()
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    path = Path(path)
    imageio.mimsave(path, images, duration=seconds_per_frame, loop=0)
    return path
