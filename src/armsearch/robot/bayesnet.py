"""The detector's cue network: a small discrete Bayesian network, learned by counting.

Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects", section 2.1 and
Figure 2, sketch a belief network for detecting a known object from camera signals interpreted as
shape, colour and texture, "in the presence of various orientations and lighting conditions". This
module is that network, with conditional probability tables (CPTs) learned from the calibration
measurements (``armsearch calibrate fit``); its posterior P(present | cues) is the detection
confidence of :class:`armsearch.robot.detector.ColourShapeDetector`.

Variables (listed parents first) and why these states:

* ``present`` = absent | present: the object is in the picture (calibration: a block of the
  placement lies in the snapshot's view square). The query variable.
* ``lighting`` = dim | normal | bright: the picture's background brightness in three bins. Three
  bins are the coarsest that separate "too dark for the hue test" from "saturated highlights"; it
  is a parent of every cue because both ends degrade the colour, size and texture measurements.
* ``orientation`` = aligned | oblique: the blob's principal axis within 15 degrees of a lattice axis
  or not. The lattice model lays the object at 0/90 degrees, so an oblique blob is either a clipped
  part or something else; it changes only how the size measurement behaves (parent of ``shape_size``).
  Unknown for blobs without a principal axis (square, or none): marginalised.
* ``colour`` = none | weak | strong: no blob of the object's hue; a blob in the hue band whose median
  hue or saturation is off; a blob of the object's colour.
* ``shape_size`` = none | mismatch | partial | match: no blob; a blob whose metric size or fill is
  incompatible with the object (a tiny cube, a large plate, or a visible part already larger than
  the object); a blob cut by the view border whose visible part fits inside the object (its size is
  only a lower bound: the zoom-1 close-up always sees part of the box); a blob fully in view of the
  object's length, width and rectangular fill.
* ``texture`` = none | uniform | textured: no blob; a plain surface (the box); surface detail
  (Laplacian energy) inside the blob.

Arcs: ``present`` -> each cue, ``lighting`` -> each cue, ``orientation`` -> ``shape_size`` (the
figure's dependencies; lighting and orientation are root nodes, co-parents of the cues with
``present``: the light does not make the object more or less likely to be in the picture, and the
orientation, the blob's, has no meaning without one) and, in :data:`STRUCTURE`, ``colour`` ->
``shape_size`` and ``colour`` -> ``texture``. The last two are needed because shape and texture are
measured on the colour blob: without a blob of the object's hue they are "none" too. Without these
arcs (:data:`NAIVE_STRUCTURE`) the network counts "there is a green blob" three times, and a
same-colour distractor of the wrong size (strong colour, uniform texture) beats its size mismatch;
with them, shape and texture are judged given that a blob of that colour was found.

Inference is exact enumeration over the (at most a few hundred entry) joint table; unobserved
variables, including an unknown orientation or lighting, are summed out. Fitting counts records with
a symmetric Dirichlet prior (``prior_count`` per CPT cell); records with unobserved variables
contribute expected counts (EM, run to convergence), which reduces to plain counting for complete
records.
"""

from __future__ import annotations

import math
import string
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from armsearch.pomdp.errors import ArmsearchError

#: The ``format`` tag of :meth:`CueNetwork.to_dict`.
FORMAT = "armsearch-cue-network/1"
#: The query variable every network must have.
PRESENT = "present"
#: Tolerance on a CPT row's sum in :meth:`CueNetwork.from_dict`.
SUM_TOLERANCE = 1e-6

CueValue = int | str | None


class NetworkError(ArmsearchError, ValueError):
    """A cue network or its evidence is malformed (names the table or cue and the fix)."""


@dataclass(frozen=True)
class Variable:
    """A discrete node: its ``states`` and its ``parents`` (names of earlier variables)."""

    name: str
    states: tuple[str, ...]
    parents: tuple[str, ...] = ()


_PRESENT = Variable(PRESENT, ("absent", "present"))
_LIGHTING = Variable("lighting", ("dim", "normal", "bright"))
_ORIENTATION = Variable("orientation", ("aligned", "oblique"))
_COLOUR = Variable("colour", ("none", "weak", "strong"), (PRESENT, "lighting"))

#: The default structure: Figure 2's arcs plus colour -> shape_size and colour -> texture.
STRUCTURE: tuple[Variable, ...] = (
    _PRESENT, _LIGHTING, _ORIENTATION, _COLOUR,
    Variable("shape_size", ("none", "mismatch", "partial", "match"), (PRESENT, "lighting", "orientation", "colour")),
    Variable("texture", ("none", "uniform", "textured"), (PRESENT, "lighting", "colour")),
)

#: Figure 2's arcs only (each cue depends on present and lighting; shape_size also on orientation).
NAIVE_STRUCTURE: tuple[Variable, ...] = (
    _PRESENT, _LIGHTING, _ORIENTATION, _COLOUR,
    Variable("shape_size", ("none", "mismatch", "partial", "match"), (PRESENT, "lighting", "orientation")),
    Variable("texture", ("none", "uniform", "textured"), (PRESENT, "lighting")),
)


class CueNetwork:
    """A discrete Bayesian network over ``variables`` (topologically ordered) with one CPT each.

    ``tables[name]`` has shape ``(*parent sizes, own size)`` (parents in the variable's order) and
    every row sums to 1. Build it with :meth:`fit`, :meth:`default` or :meth:`from_dict`.
    """

    def __init__(self, variables: Sequence[Variable], tables: Mapping[str, Any], *, description: str = "",
                 records: int = 0) -> None:
        self._variables = tuple(variables)
        self._by_name = {v.name: v for v in self._variables}
        self._tables = _checked_tables(self._variables, tables)
        self.description = str(description)
        self.records = int(records)
        self._joint = _joint_table(self._variables, self._tables)

    # ----------------------------------------------------------------------------- access
    @property
    def variables(self) -> tuple[Variable, ...]:
        return self._variables

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self._variables)

    def states(self, name: str) -> tuple[str, ...]:
        return self._variable(name).states

    def table(self, name: str) -> np.ndarray:
        """A copy of the CPT of ``name``, shape ``(*parent sizes, own size)``."""
        self._variable(name)
        return self._tables[name].copy()

    def state_index(self, name: str, value: int | str) -> int:
        """The index of ``value`` (a state name or an index) of variable ``name``."""
        var = self._variable(name)
        if isinstance(value, str):
            if value not in var.states:
                raise NetworkError(f"cue {name!r}: unknown state {value!r}; the states are {list(var.states)}")
            return var.states.index(value)
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise NetworkError(f"cue {name!r}: state must be a state name or an index, got {value!r}")
        if not 0 <= int(value) < len(var.states):
            raise NetworkError(f"cue {name!r}: state index {int(value)} out of range 0..{len(var.states) - 1} "
                               f"({list(var.states)})")
        return int(value)

    def _variable(self, name: str) -> Variable:
        try:
            return self._by_name[name]
        except KeyError:
            raise NetworkError(f"unknown cue {name!r}; the network's variables are {list(self.names)}") from None

    def _evidence(self, cues: Mapping[str, CueValue], *, allow_present: bool = False) -> tuple[int, ...]:
        """Per variable its state index, -1 when unobserved (missing or None)."""
        if not isinstance(cues, Mapping):
            raise NetworkError(f"cues must be a mapping of cue name -> state, got {type(cues).__name__}")
        index = [-1] * len(self._variables)
        position = {v.name: i for i, v in enumerate(self._variables)}
        for name, value in cues.items():
            if name == PRESENT and not allow_present:
                raise NetworkError(f"cues must not contain {PRESENT!r}: it is what the network infers (pass it as "
                                   "the record's label when fitting)")
            self._variable(name)
            if value is not None:
                index[position[name]] = self.state_index(name, value)
        return tuple(index)

    # ----------------------------------------------------------------------------- inference
    def posterior(self, cues: Mapping[str, CueValue]) -> float:
        """P(present | the observed cues), exact; cues missing or None (e.g. unknown orientation) are summed out."""
        evidence = self._evidence(cues)
        p = _present_marginal(self._joint, evidence, self.names.index(PRESENT))
        total = float(p.sum())
        if not total > 0.0:
            shown = {n: self._variables[i].states[s] for i, (n, s) in enumerate(zip(self.names, evidence, strict=True))
                     if s >= 0}
            about = self.description or "no description"
            raise NetworkError(f"cues {shown} have probability 0 under the network ({about}): its tables rule this "
                               "combination out; refit with prior_count > 0")
        return float(p[1] / total)

    # ----------------------------------------------------------------------------- learning
    @classmethod
    def fit(cls, records: Iterable[tuple[Mapping[str, CueValue], bool]], prior_count: float = 1.0, *,
            structure: Sequence[Variable] = STRUCTURE, max_iterations: int = 500,
            tolerance: float = 1e-9) -> CueNetwork:
        """Learn every CPT from ``records`` = (cues, present) by Dirichlet-smoothed counting.

        Each CPT cell gets ``prior_count`` pseudo-counts (> 0), so unseen combinations keep a small
        probability. Records with unobserved cues add expected counts under the current tables (EM,
        iterated until the tables move less than ``tolerance``); complete records are plain counts.
        """
        if isinstance(prior_count, bool) or not (isinstance(prior_count, int | float) and math.isfinite(prior_count)
                                                 and prior_count > 0):
            raise NetworkError(f"prior_count must be a positive number (1.0 is Laplace smoothing), got {prior_count!r}")
        shell = cls(structure, _uniform_tables(structure), description="structure")
        pattern_counts: Counter[tuple[int, ...]] = Counter()
        pos = shell.names.index(PRESENT)
        for i, record in enumerate(records):
            try:
                cues, present = record
            except (TypeError, ValueError):
                raise NetworkError(f"record {i}: expected a (cues dict, present bool) pair, got {record!r}") from None
            if isinstance(present, bool | np.bool_) or (isinstance(present, int | np.integer) and present in (0, 1)):
                label = int(bool(present))
            else:
                raise NetworkError(f"record {i}: present must be a bool (or 0/1), got {present!r}")
            try:
                evidence = list(shell._evidence(cues))
            except NetworkError as exc:
                raise NetworkError(f"record {i}: {exc}") from None
            evidence[pos] = label
            pattern_counts[tuple(evidence)] += 1
        n = sum(pattern_counts.values())
        if n == 0:
            raise NetworkError("no calibration records to fit the cue network: collect measurements first "
                               "(`armsearch calibrate collect`)")
        shape = shell._joint.shape
        complete = np.zeros(shape)
        cells: list[np.ndarray] = []  # flat joint cells consistent with each incomplete pattern
        weights: list[int] = []
        grid = np.arange(complete.size).reshape(shape)
        for pattern, count in pattern_counts.items():
            if min(pattern) >= 0:
                complete[pattern] += count
            else:
                cells.append(grid[tuple(slice(None) if s < 0 else s for s in pattern)].ravel())
                weights.append(count)
        tables = _tables_from_counts(structure, complete, prior_count)
        if cells:
            flat = np.concatenate(cells)
            owner = np.repeat(np.arange(len(cells)), [c.size for c in cells])
            count_of = np.asarray(weights, dtype=float)
            for _ in range(max_iterations):
                mass = _joint_table(structure, tables).ravel()[flat]
                total = np.bincount(owner, weights=mass, minlength=len(cells))
                expected = complete + np.bincount(flat, weights=count_of[owner] * mass / total[owner],
                                                  minlength=complete.size).reshape(shape)
                new = _tables_from_counts(structure, expected, prior_count)
                change = max(float(np.max(np.abs(new[k] - tables[k]))) for k in tables)
                tables = new
                if change < tolerance:
                    break
        missing = sum(weights)
        description = (f"fitted by counting {n} records (Dirichlet prior_count={prior_count:g}"
                       + (f"; {missing} with unobserved cues, by EM" if missing else "") + ")")
        return cls(structure, tables, description=description, records=n)

    # ----------------------------------------------------------------------------- defaults
    @classmethod
    def default(cls) -> CueNetwork:
        """A hand-set PRIOR GUESS used before calibration; ``armsearch calibrate fit`` replaces it.

        The numbers encode: present and absent equally likely a priori; a picture without the
        object mostly has no blob of its hue (80 %); when a same-hue blob appears without the
        object it is mostly of the wrong size (80 % mismatch); the object itself is seen with its
        colour (90 % strong in normal light, less when dim or bright), either partially (cut by the
        view border) or matching in size, and rarely mis-sized (2-7 %); its surface is plain (90 %).
        """
        e = 0.01
        no_blob_shape = [1 - 3 * e, e, e, e]
        no_blob_texture = [0.97, 0.015, 0.015]
        colour = [  # [present][lighting] -> none, weak, strong
            [[0.80, 0.12, 0.08], [0.80, 0.08, 0.12], [0.80, 0.10, 0.10]],
            [[0.05, 0.25, 0.70], [0.03, 0.07, 0.90], [0.04, 0.16, 0.80]],
        ]
        distractor_shape = [0.02, 0.80, 0.12, 0.06]
        object_shape = {  # lighting -> orientation -> none, mismatch, partial, match
            "dim": [[0.03, 0.05, 0.47, 0.45], [0.03, 0.07, 0.60, 0.30]],
            "normal": [[0.02, 0.02, 0.48, 0.48], [0.02, 0.04, 0.62, 0.32]],
            "bright": [[0.02, 0.02, 0.48, 0.48], [0.02, 0.04, 0.62, 0.32]],
        }
        distractor_texture = [0.02, 0.68, 0.30]
        object_texture = {"dim": [0.02, 0.88, 0.10], "normal": [0.02, 0.90, 0.08], "bright": [0.02, 0.85, 0.13]}
        lights = _LIGHTING.states
        shape_size = [[[[no_blob_shape if c == 0 else (object_shape[light][o] if p else distractor_shape)
                         for c in range(3)] for o in range(2)] for light in lights] for p in range(2)]
        texture = [[[no_blob_texture if c == 0 else (object_texture[light] if p else distractor_texture)
                     for c in range(3)] for light in lights] for p in range(2)]
        tables = {PRESENT: [0.5, 0.5], "lighting": [0.25, 0.5, 0.25], "orientation": [0.8, 0.2],
                  "colour": colour, "shape_size": shape_size, "texture": texture}
        return cls(STRUCTURE, tables, description="hand-set prior guess (CueNetwork.default); replaced by the tables "
                   "`armsearch calibrate fit` learns")

    # ----------------------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML types only (str, int, float, lists, nested dicts; no None, no list of dicts)."""
        return {
            "format": FORMAT,
            "description": self.description,
            "records": self.records,
            "order": list(self.names),
            "states": {v.name: list(v.states) for v in self._variables},
            "parents": {v.name: list(v.parents) for v in self._variables},
            "tables": {v.name: self._tables[v.name].tolist() for v in self._variables},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CueNetwork:
        """The network of :meth:`to_dict` output; a malformed table raises :class:`NetworkError` naming it."""
        where = "cue network"
        if not isinstance(data, Mapping):
            raise NetworkError(f"{where}: expected a table (dict), got {type(data).__name__}")
        required = {"format", "order", "states", "parents", "tables"}
        allowed = required | {"description", "records"}
        if missing := sorted(required - set(data)):
            raise NetworkError(f"{where}: missing keys {missing}; write it with CueNetwork.to_dict() "
                               "(`armsearch calibrate fit`)")
        if unknown := sorted(set(data) - allowed):
            raise NetworkError(f"{where}: unknown keys {unknown}; the keys are {sorted(allowed)}")
        if data["format"] != FORMAT:
            raise NetworkError(f"{where}: format {data['format']!r} is not {FORMAT!r}; refit with `armsearch "
                               "calibrate fit`")
        order = data["order"]
        if not (isinstance(order, list | tuple) and all(isinstance(n, str) for n in order)):
            raise NetworkError(f"{where}: 'order' must be a list of variable names, got {order!r}")
        for key in ("states", "parents", "tables"):
            if not isinstance(data[key], Mapping) or set(data[key]) != set(order):
                got = sorted(data[key]) if isinstance(data[key], Mapping) else data[key]
                raise NetworkError(f"{where}: '{key}' must have exactly one entry per variable of 'order' "
                                   f"{list(order)}, got {got!r}")
        variables = []
        for name in order:
            states, parents = data["states"][name], data["parents"][name]
            for key, value in (("states", states), ("parents", parents)):
                if not (isinstance(value, list | tuple) and all(isinstance(s, str) for s in value)):
                    raise NetworkError(f"{where}: {key} of {name!r} must be a list of names, got {value!r}")
            variables.append(Variable(name, tuple(states), tuple(parents)))
        records = data.get("records", 0)
        if isinstance(records, bool) or not isinstance(records, int) or records < 0:
            raise NetworkError(f"{where}: 'records' must be a count (int >= 0), got {records!r}")
        description = data.get("description", "")
        if not isinstance(description, str):
            raise NetworkError(f"{where}: 'description' must be a string, got {description!r}")
        return cls(variables, data["tables"], description=description, records=records)

    def __repr__(self) -> str:
        return f"CueNetwork({list(self.names)}, records={self.records}, description={self.description!r})"


# --------------------------------------------------------------------------------- helpers
def _checked_tables(variables: tuple[Variable, ...], tables: Mapping[str, Any]) -> dict[str, np.ndarray]:
    seen: dict[str, Variable] = {}
    for v in variables:
        if not isinstance(v, Variable):
            raise NetworkError(f"variables must be Variable instances, got {v!r}")
        if v.name in seen:
            raise NetworkError(f"variable {v.name!r} is listed twice")
        if len(v.states) < 2 or len(set(v.states)) != len(v.states):
            raise NetworkError(f"variable {v.name!r}: needs at least two distinct states, got {list(v.states)}")
        for parent in v.parents:
            if parent not in seen:
                raise NetworkError(f"variable {v.name!r}: parent {parent!r} must be a variable listed before it "
                                   f"(list parents first); listed so far: {list(seen)}")
        if len(set(v.parents)) != len(v.parents):
            raise NetworkError(f"variable {v.name!r}: a parent is listed twice in {list(v.parents)}")
        seen[v.name] = v
    if PRESENT not in seen or len(seen[PRESENT].states) != 2:
        raise NetworkError(f"the network needs a two-state variable {PRESENT!r} (absent, present), the query")
    if len(variables) > len(string.ascii_letters):
        raise NetworkError(f"at most {len(string.ascii_letters)} variables, got {len(variables)}")
    if set(tables) != set(seen):
        raise NetworkError(f"tables must be given for exactly the variables {list(seen)}, got {sorted(tables)}")
    checked = {}
    for v in variables:
        shape = (*(len(seen[p].states) for p in v.parents), len(v.states))
        layout = f"({', '.join([*v.parents, v.name])})"
        try:
            table = np.array(tables[v.name], dtype=float)
        except (TypeError, ValueError):
            raise NetworkError(f"table {v.name!r}: not a rectangular array of numbers; give nested lists of shape "
                               f"{list(shape)} indexed {layout}") from None
        if table.shape != shape:
            raise NetworkError(f"table {v.name!r}: shape {list(table.shape)} should be {list(shape)} (indexed "
                               f"{layout}); give one row of {len(v.states)} probabilities {list(v.states)} per "
                               "parent combination")
        if not np.all(np.isfinite(table)) or np.any(table < 0):
            raise NetworkError(f"table {v.name!r}: probabilities must be finite and >= 0")
        sums = table.sum(axis=-1)
        wrong = np.abs(sums - 1.0) > SUM_TOLERANCE
        if np.any(wrong):
            bad = np.argwhere(np.atleast_1d(wrong))
            idx = tuple(int(i) for i in bad[0]) if v.parents else ()
            given = ", ".join(f"{p}={seen[p].states[i]}" for p, i in zip(v.parents, idx, strict=True))
            raise NetworkError(f"table {v.name!r}: the row {given or '(no parents)'} sums to {float(sums[idx]):.6g}, "
                               f"not 1 ({bad.shape[0]} such rows); fix the numbers so that each row over "
                               f"{list(v.states)} sums to 1, or refit with `armsearch calibrate fit`")
        table.setflags(write=False)
        checked[v.name] = table
    return checked


def _uniform_tables(variables: Sequence[Variable]) -> dict[str, np.ndarray]:
    sizes = {v.name: len(v.states) for v in variables}
    return {v.name: np.full((*(sizes[p] for p in v.parents), sizes[v.name]), 1.0 / sizes[v.name])
            for v in variables}


def _joint_table(variables: Sequence[Variable], tables: Mapping[str, np.ndarray]) -> np.ndarray:
    """The full joint distribution, one axis per variable in order (the product of the CPTs)."""
    letter = {v.name: string.ascii_letters[i] for i, v in enumerate(variables)}
    subscripts = ",".join("".join(letter[p] for p in (*v.parents, v.name)) for v in variables)
    out = "".join(letter[v.name] for v in variables)
    return np.einsum(f"{subscripts}->{out}", *(np.asarray(tables[v.name]) for v in variables))


def _tables_from_counts(variables: Sequence[Variable], counts: np.ndarray, prior_count: float
                        ) -> dict[str, np.ndarray]:
    """Dirichlet-smoothed CPTs from a joint count table (one axis per variable in order)."""
    axis = {v.name: i for i, v in enumerate(variables)}
    tables = {}
    for v in variables:
        family = [axis[p] for p in v.parents] + [axis[v.name]]
        others = tuple(i for i in range(counts.ndim) if i not in family)
        marginal = counts.sum(axis=others)
        # sum keeps the remaining axes in increasing order; put them in (parents..., own) order
        kept = sorted(family)
        marginal = np.transpose(marginal, [kept.index(i) for i in family]) + prior_count
        tables[v.name] = marginal / marginal.sum(axis=-1, keepdims=True)
    return tables


def _present_marginal(joint: np.ndarray, evidence: tuple[int, ...], present_axis: int) -> np.ndarray:
    """Unnormalised P(present, evidence): slice the observed axes, sum the rest but ``present``."""
    where = tuple(slice(None) if (s < 0 or i == present_axis) else s for i, s in enumerate(evidence))
    block = joint[where]
    free = [i for i, s in enumerate(evidence) if s < 0 or i == present_axis]
    keep = free.index(present_axis)
    return block.sum(axis=tuple(i for i in range(block.ndim) if i != keep))
