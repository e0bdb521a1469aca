"""How the object moves while the arm searches (the scenario's ``[motion]`` table), and the hypotheses
that follow from it.

Both applications of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects",
move the target: a box on a production line, the coupler pin of a carriage "being slowly pushed by
its engine". Two kinds:

* ``static``: the hypotheses are the placements and "absent", in the order of
  :class:`~armsearch.search.footprints.Placements`; nothing moves.
* ``drift``: the object rides along a lattice axis (``axis = "cols"``: towards higher column
  indices) at one of ``speeds_m_s`` (drawn once, with ``speed_probabilities``, hidden unless there
  is one). A hypothesis is (speed, placement, phase) plus "absent" and "gone": the phase tracks the
  position along the axis in ``1 / resolution`` of a block, so the anchor of hypothesis
  (k, p, phase) lies at ``along(p) + (phase + 0.5) / resolution - 0.5`` blocks (its rounding is
  ``along(p)``, the placement the camera sees). "gone" is absorbing: the object left the workspace
  past the downstream edge.

A drift of ``tau`` seconds moves an object of speed s by ``delta = s tau resolution / block_m``
sub-block steps: ``floor(delta)`` with probability 1 - frac(delta), one more with frac(delta)
(a mass-preserving split of the fractional shift), and with probability ``slip`` one block more or
less (half each). An anchor past the last position is "gone"; one before the first stays at the
first. This is one Markov step per action, used identically by the belief prediction
(:meth:`Motion.predict`), the world's truth (:meth:`Motion.sample`) and the tabular forms'
transition matrices (:meth:`Motion.transition_matrix`).

Layout of the drift hypotheses: speed-major, then footprint shape, then the index across the axis,
then the position ``u = along * resolution + phase`` along it, so that every line of positions is a
contiguous run of indices; ``absent`` and ``gone`` come last.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.search.footprints import ABSENT, Placements

GONE = "gone"
MotionKind = Literal["static", "drift"]
Axis = Literal["cols", "rows"]
#: Largest number of sub-block positions per block (``resolution``) and of speeds.
MAX_RESOLUTION = 64
MAX_SPEEDS = 64


@dataclass(frozen=True, eq=False)
class Motion:
    """The hypotheses of a scenario and how they move (see the module docstring)."""

    kind: MotionKind
    placements: Placements
    axis: Axis = "cols"
    speeds_m_s: tuple[float, ...] = (0.0,)
    speed_probabilities: tuple[float, ...] = (1.0,)
    slip: float = 0.0
    resolution: int = 1

    @classmethod
    def static(cls, placements: Placements) -> Motion:
        return cls("static", placements)

    @classmethod
    def drift(cls, placements: Placements, *, axis: Axis, speeds_m_s: Sequence[float],
              speed_probabilities: Sequence[float] | None = None, slip: float = 0.0, resolution: int = 4) -> Motion:
        """A drifting object; ``speed_probabilities`` default to uniform."""
        speeds = tuple(float(s) for s in speeds_m_s)
        if speed_probabilities is None:
            speed_probabilities = [1.0 / len(speeds)] * len(speeds) if speeds else []
        return cls("drift", placements, axis, speeds, tuple(float(p) for p in speed_probabilities), float(slip),
                   int(resolution))

    def __post_init__(self) -> None:
        if self.kind not in ("static", "drift"):
            raise ModelError(f"motion kind must be 'static' or 'drift', got {self.kind!r}")
        if self.axis not in ("cols", "rows"):
            raise ModelError(f"motion axis must be 'cols' or 'rows', got {self.axis!r}")
        speeds, probabilities = np.array(self.speeds_m_s), np.array(self.speed_probabilities)
        if not 1 <= speeds.size <= MAX_SPEEDS:
            raise ModelError(f"motion needs 1 to {MAX_SPEEDS} speeds, got {speeds.size}")
        if probabilities.shape != speeds.shape:
            raise ModelError(f"motion: {probabilities.size} speed probabilities for {speeds.size} speeds")
        if not (np.all(np.isfinite(speeds)) and np.all(speeds >= 0)):
            raise ModelError(f"motion speeds must be finite and >= 0 m/s, got {list(self.speeds_m_s)}")
        if np.any(probabilities < 0) or abs(probabilities.sum() - 1.0) > 1e-9:
            raise ModelError(f"motion speed probabilities must be >= 0 and sum to 1, got {list(probabilities)} "
                             f"(sum {probabilities.sum():.12g})")
        if not 0.0 <= self.slip <= 1.0:
            raise ModelError(f"motion slip must lie in [0, 1], got {self.slip}")
        if not 1 <= self.resolution <= MAX_RESOLUTION:
            raise ModelError(f"motion resolution must lie in 1..{MAX_RESOLUTION}, got {self.resolution}")
        if self.kind == "static" and (speeds.size != 1 or self.resolution != 1 or self.slip != 0.0):
            raise ModelError("a static motion has one speed (0), resolution 1 and no slip")

    # ------------------------------------------------------------------ sizes and indices
    @property
    def is_static(self) -> bool:
        return self.kind == "static"

    @property
    def n_speeds(self) -> int:
        return len(self.speeds_m_s)

    @property
    def n_live(self) -> int:
        """Hypotheses with the object on the table: speeds x placements x phases."""
        return self.n_speeds * self.placements.n_placements * self.resolution

    @property
    def n_hypotheses(self) -> int:
        return self.n_live + (1 if self.is_static else 2)

    @property
    def absent_index(self) -> int:
        return self.n_live

    @property
    def gone_index(self) -> int | None:
        """Index of "gone" (the object left the workspace), None when nothing moves."""
        return None if self.is_static else self.n_live + 1

    @cached_property
    def _layout(self) -> dict[str, np.ndarray]:
        """Per live hypothesis: placement, speed, phase, position u along its line, line length, start."""
        pl, r = self.placements, self.resolution
        placement, speed, phase, position, length, start = [], [], [], [], [], []
        offset = 0
        for k in range(self.n_speeds):
            for h, w, _, _ in pl.shapes:
                grid = pl.anchor_grid(h, w)
                if self.axis == "cols":
                    lines = grid[: pl.lattice.rows - h + 1, : pl.lattice.cols - w + 1]  # (cross, along)
                else:
                    lines = grid[: pl.lattice.rows - h + 1, : pl.lattice.cols - w + 1].T
                n_cross, n_along = lines.shape
                u = np.arange(n_along * r)
                for c in range(n_cross):
                    placement.append(lines[c, u // r])
                    phase.append(u % r)
                    position.append(u)
                    length.append(np.full(u.size, u.size))
                    start.append(np.full(u.size, offset))
                    speed.append(np.full(u.size, k))
                    offset += u.size
        out = {name: np.concatenate(values).astype(np.int64) for name, values in (
            ("placement", placement), ("speed", speed), ("phase", phase), ("position", position),
            ("length", length), ("start", start))}
        assert offset == self.n_live
        return out

    @cached_property
    def _runs(self) -> tuple[tuple[slice, tuple[int, int]], ...]:
        """Per footprint shape: its slice of a speed's hypotheses and the (lines, positions) it holds."""
        runs, start = [], 0
        for h, w, _, _ in self.placements.shapes:
            length = int(self._layout["length"][start])
            size = int(np.count_nonzero((self.placements.height == h) & (self.placements.width == w))) * self.resolution
            runs.append((slice(start, start + size), (size // length, length)))
            start += size
        return tuple(runs)

    @cached_property
    def placement(self) -> np.ndarray:
        """Placement index of every hypothesis, -1 for absent (and gone), shape (H,)."""
        if self.is_static:
            return np.concatenate([np.arange(self.placements.n_placements), [-1]]).astype(np.int64)
        return np.concatenate([self._layout["placement"], [-1, -1]])

    @cached_property
    def speed(self) -> np.ndarray:
        """Speed index of every hypothesis, -1 for absent and gone, shape (H,)."""
        if self.is_static:
            return np.concatenate([np.zeros(self.placements.n_placements), [-1]]).astype(np.int64)
        return np.concatenate([self._layout["speed"], [-1, -1]])

    @cached_property
    def names(self) -> tuple[str, ...]:
        """``r{top}c{left}o{orientation}`` (static), with ``v{speed}p{phase}`` appended (drift); absent, gone."""
        base = self.placements.names[:-1]
        if self.is_static:
            return (*base, ABSENT)
        lay = self._layout
        return (*(f"{base[p]}v{k}p{q}" for p, k, q in zip(lay["placement"], lay["speed"], lay["phase"], strict=True)),
                ABSENT, GONE)

    @cached_property
    def blocks(self) -> sp.csr_array:
        """B[h, block] = 1 if hypothesis ``h`` covers ``block``; sparse (H, N) (absent, gone: empty rows)."""
        membership = self.placements.membership
        if self.is_static:
            return sp.csr_array(sp.vstack([membership, sp.csr_array((1, membership.shape[1]))], format="csr"))
        live = self._layout["placement"]
        stacked = sp.vstack([membership[live], sp.csr_array((2, membership.shape[1]))], format="csr")
        return sp.csr_array(stacked)

    def expand_placements(self, table: sp.csr_array) -> sp.csr_array:
        """A (rows, placements + absent) table as (rows, hypotheses): each hypothesis takes its
        placement's column, absent and gone the absent one."""
        if self.is_static:
            return table
        columns = np.where(self.placement >= 0, self.placement, self.placements.n_placements)
        return sp.csr_array(sp.csc_array(table)[:, columns])

    def prior(self, placement_prior: np.ndarray) -> np.ndarray:
        """The prior over hypotheses from one over placements + absent: speeds by their probabilities,
        phases uniform, gone 0."""
        if self.is_static:
            return placement_prior
        lay = self._layout
        out = np.zeros(self.n_hypotheses)
        weights = np.array(self.speed_probabilities)[lay["speed"]] / self.resolution
        out[: self.n_live] = placement_prior[lay["placement"]] * weights
        out[self.absent_index] = placement_prior[-1]
        return out

    # ------------------------------------------------------------------ positions
    def along_blocks(self, hypotheses: np.ndarray) -> np.ndarray:
        """Position of the anchor along the axis, in blocks (block centres at integers), of live hypotheses."""
        h = np.asarray(hypotheses)
        if self.is_static:
            pl = self.placements
            p = self.placement[h]
            return (pl.left if self.axis == "cols" else pl.top)[p].astype(float)
        u = self._layout["position"][h]
        return (u + 0.5) / self.resolution - 0.5

    def speeds_of(self, hypotheses: np.ndarray) -> np.ndarray:
        """Speed in m/s of live hypotheses (0 when static)."""
        return np.array(self.speeds_m_s)[self.speed[np.asarray(hypotheses)]]

    # ------------------------------------------------------------------ one Markov step
    def moves(self, seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(offsets, weights)``, each (M, n, K): after ``seconds[i]`` an object of speed k moves
        ``offsets[m, i, k]`` sub-block steps with probability ``weights[m, i, k]`` (sum over m = 1)."""
        sec = np.atleast_1d(np.asarray(seconds, dtype=float))
        if not (np.all(np.isfinite(sec)) and np.all(sec >= 0)):
            bad = sec[~(np.isfinite(sec) & (sec >= 0))][0]
            raise ModelError(f"a drift lasts a finite number of seconds >= 0, got {bad}")
        lattice = self.placements.lattice
        delta = np.array(self.speeds_m_s)[None, :] * sec[:, None] * (self.resolution / lattice.block_m)
        whole = np.floor(np.minimum(delta, 1e12))
        frac = delta - whole
        whole = whole.astype(np.int64)
        stay = 1.0 - self.slip
        offsets = [whole, whole + 1]
        weights = [(1.0 - frac) * stay, frac * stay]
        if self.slip > 0:
            r = self.resolution
            half = 0.5 * self.slip
            offsets += [whole + r, whole + 1 + r, whole - r, whole + 1 - r]
            weights += [(1.0 - frac) * half, frac * half, (1.0 - frac) * half, frac * half]
        return np.stack(offsets), np.stack(weights)

    def _targets(self, hypotheses: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Where live ``hypotheses`` land after moving ``offsets`` sub-block steps (same shape); gone past the end."""
        lay = self._layout
        u = np.maximum(lay["position"][hypotheses] + offsets, 0)
        length = lay["length"][hypotheses]
        return np.where(u < length, lay["start"][hypotheses] + np.minimum(u, length - 1), self.n_live + 1)

    def predict(self, beliefs: np.ndarray, seconds: float | np.ndarray) -> np.ndarray:
        """Beliefs (H,) or rows (n, H) after drifting ``seconds`` (a number, or one per row); static: unchanged.

        Mass is conserved exactly up to rounding: what passes the downstream edge goes to "gone"."""
        b = np.asarray(beliefs, dtype=float)
        if self.is_static:
            return b
        if b.shape[-1] != self.n_hypotheses:
            raise ModelError(f"a belief needs {self.n_hypotheses} entries, got shape {b.shape}")
        rows = np.atleast_2d(b)
        n = rows.shape[0]
        if n == 0:
            return rows.copy()
        sec = np.broadcast_to(np.asarray(seconds, dtype=float), (n,))
        offsets, weights = self.moves(sec)  # (M, n, K)
        live = rows[:, : self.n_live].reshape(n, self.n_speeds, -1)
        moved = np.zeros_like(live)
        gone = np.zeros(n)
        for part, lines_shape in self._runs:
            shifted, lost = _shift_lines(live[:, :, part].reshape(n, self.n_speeds, *lines_shape), offsets, weights)
            moved[:, :, part] = shifted.reshape(n, self.n_speeds, -1)
            gone += lost
        out = np.concatenate([moved.reshape(n, -1), rows[:, self.n_live:]], axis=1)
        out[:, self.n_live + 1] += gone
        return out if b.ndim == 2 else out[0]

    def pull_back(self, table: np.ndarray, seconds: np.ndarray) -> np.ndarray:
        """``out[i, h] = sum_h' T_{seconds[i]}[h, h'] table[i, h']``: row i of a table over the hypotheses at
        the end of a drift of ``seconds[i]``, seen from the hypotheses at its start (the adjoint of
        :meth:`predict`: ``predict(b, s) @ t == b @ pull_back(t[None], [s])[0]``); shape (n, H)."""
        t = np.asarray(table, dtype=float)
        if self.is_static:
            return t
        n = t.shape[0]
        offsets, weights = self.moves(np.broadcast_to(np.asarray(seconds, dtype=float), (n,)))
        live = t[:, : self.n_live].reshape(n, self.n_speeds, -1)
        pulled = np.empty_like(live)
        gone = t[:, self.n_live + 1]
        for part, lines_shape in self._runs:
            lines = live[:, :, part].reshape(n, self.n_speeds, *lines_shape)
            pulled[:, :, part] = _pull_lines(lines, gone, offsets, weights).reshape(n, self.n_speeds, -1)
        return np.concatenate([pulled.reshape(n, -1), t[:, self.n_live:]], axis=1)

    def transition_entries(self, seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nonzeros of the transition matrices of several drifts at once: ``(matrix, row, col, value)``
        with ``matrix`` the index into ``seconds``; duplicates (two moves to the same hypothesis) are
        separate entries, to be summed (as scipy does when it builds a matrix from them)."""
        sec = np.atleast_1d(np.asarray(seconds, dtype=float))
        n = sec.size
        ends = np.array([self.absent_index] + ([] if self.is_static else [self.n_live + 1]))
        if self.is_static:
            live = np.arange(self.n_live)
            rows = np.tile(np.concatenate([live, ends]), n)
            return np.repeat(np.arange(n), rows.size // max(n, 1)), rows, rows.copy(), np.ones(rows.size)
        offsets, weights = self.moves(sec)  # (M, n, K)
        live = np.arange(self.n_live)
        k = self.speed[live]
        targets = self._targets(live[None, None, :], offsets[:, :, k])  # (M, n, L)
        values = weights[:, :, k]
        matrix = np.broadcast_to(np.arange(n)[None, :, None], targets.shape)
        rows = np.broadcast_to(live[None, None, :], targets.shape)
        keep = values > 0
        end_matrix = np.repeat(np.arange(n), ends.size)
        end_rows = np.tile(ends, n)
        return (np.concatenate([matrix[keep], end_matrix]), np.concatenate([rows[keep], end_rows]),
                np.concatenate([targets[keep], end_rows]), np.concatenate([values[keep], np.ones(end_rows.size)]))

    def transition_matrix(self, seconds: float) -> sp.csr_array:
        """T[h, h'] = P(h' after ``seconds`` | h), sparse (H, H); the identity when static."""
        _, row, col, value = self.transition_entries(np.array([seconds]))
        return sp.csr_array((value, (row, col)), shape=(self.n_hypotheses, self.n_hypotheses))

    def sample(self, hypotheses: int | np.ndarray, seconds: float | np.ndarray,
               uniforms: float | np.ndarray) -> int | np.ndarray:
        """The hypotheses after ``seconds`` of drift, each drawn by inverse CDF with its uniform in [0, 1)
        (scalars give an int)."""
        h = np.atleast_1d(np.asarray(hypotheses, dtype=np.int64))
        out = h.copy()
        live = np.flatnonzero(h < self.n_live) if not self.is_static else np.zeros(0, dtype=np.int64)
        if live.size:
            n = live.size
            sec = np.broadcast_to(np.asarray(seconds, dtype=float), h.shape)[live]
            u = np.broadcast_to(np.asarray(uniforms, dtype=float), h.shape)[live]
            offsets, weights = self.moves(sec)  # (M, n, K)
            k = self.speed[h[live]]
            rows = np.arange(n)
            cdf = np.cumsum(weights[:, rows, k], axis=0)  # (M, n)
            m = np.minimum((cdf <= u[None, :] * cdf[-1][None, :]).sum(axis=0), cdf.shape[0] - 1)
            out[live] = self._targets(h[live], offsets[m, rows, k])
        return int(out[0]) if np.ndim(hypotheses) == 0 else out

    def describe(self) -> str:
        if self.is_static:
            return "static"
        speeds = ", ".join(f"{s:g}" for s in self.speeds_m_s)
        return (f"drift along {self.axis} at {speeds} m/s (probabilities "
                f"{', '.join(f'{p:g}' for p in self.speed_probabilities)}), slip {self.slip:g}, "
                f"{self.resolution} positions per block")


def _pull_lines(lines: np.ndarray, gone: np.ndarray, offsets: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The adjoint of :func:`_shift_lines`: ``out[..., u] = sum_m weights[m] lines[..., u + offsets[m]]``
    with positions below 0 read at 0 and positions past U - 1 read as ``gone`` (n,)."""
    u_count = lines.shape[-1]
    base = offsets.min(axis=0)  # (n, K)
    extra = offsets - base[None]
    steps = [int(v) for v in np.unique(extra)]
    width = u_count + max(steps)
    position = np.arange(width)[None, None, :] + base[:, :, None]  # (n, K, width): buffer j reads u = j + base
    buffer = np.take_along_axis(lines, np.clip(position, 0, u_count - 1)[:, :, None, :], axis=-1)
    buffer = np.where((position >= u_count)[:, :, None, :], gone[:, None, None, None], buffer)
    out = np.zeros_like(lines)
    for step in steps:
        w = np.where(extra == step, weights, 0.0).sum(axis=0)  # (n, K)
        if np.any(w > 0):
            out += w[:, :, None, None] * buffer[..., step: step + u_count]
    return out


def _shift_lines(lines: np.ndarray, offsets: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Move the mass of ``lines`` (n, K, C, U) along its last axis: ``offsets[m]`` (n, K) steps with
    ``weights[m]``; mass before 0 stays at 0, mass past U - 1 is returned as lost, per row (n,).

    The offsets of one (row, speed) differ from their smallest by a few fixed steps (a fractional split
    and the slips), so the lines are gathered once, shifted by that smallest offset into a buffer with
    room on both sides, and each fixed extra step is a slice of the buffer."""
    n, _, _, u_count = lines.shape
    base = offsets.min(axis=0)  # (n, K)
    extra = offsets - base[None]  # (M, n, K) >= 0: a few values shared by every row
    steps = [int(v) for v in np.unique(extra)]
    left = max(0, -int(base.min()))  # buffer index 0 is position -left
    width = left + u_count + max(steps)
    source = np.arange(width)[None, None, :] - left - base[:, :, None]  # (n, K, width)
    valid = (source >= 0) & (source < u_count)
    buffer = np.take_along_axis(lines, np.clip(source, 0, u_count - 1)[:, :, None, :], axis=-1)
    buffer *= valid[:, :, None, :]
    # sources beyond the buffer's end are gone whatever the extra step
    lost_whole = np.maximum(lines.sum(axis=-1) - buffer.sum(axis=-1), 0.0)  # (n, K, C)
    out = np.zeros_like(lines)
    lost = np.zeros(n)
    for step in steps:
        w = np.where(extra == step, weights, 0.0).sum(axis=0)  # (n, K)
        if not np.any(w > 0):
            continue
        first = left - step  # the buffer index that lands on position 0
        lo, hi = max(first, 0), min(first + u_count, width)
        if hi > lo:
            out[..., lo - first: hi - first] += w[:, :, None, None] * buffer[..., lo:hi]
        if first > 0:  # before 0: stays at 0
            out[..., 0] += w[:, :, None] * buffer[..., :first].sum(axis=-1)
        gone = buffer[..., max(first + u_count, 0):].sum(axis=-1) + lost_whole
        lost += np.einsum("nk,nkc->n", w, gone)
    return out, lost
