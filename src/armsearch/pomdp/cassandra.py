"""Cassandra's ``.pomdp`` file format: reader and writer.

Format: A. R. Cassandra, "POMDP file format" (pomdp.org/code/pomdp-file-spec.html) and the grammar of
pomdp-solve's parser (``parser.y``). The file is read as a stream of tokens (``#`` comments removed,
``:`` a token of its own, each token keeping its line number), so values may sit on any line after
their key. Parsing follows the grammar:

* preamble, in any order, before everything else: ``discount:``, ``values: reward|cost`` (cost negates
  every reward), ``states:`` / ``actions:`` / ``observations:`` as a count or a list of names;
* optional ``start:`` (a vector, ``uniform``, or one state), ``start include: ...``,
  ``start exclude: ...``; without one the start is uniform;
* ``T:``, ``O:``, ``R:`` entries, each as a single value, a row, or a whole matrix, with ``*`` wildcards
  and names or 0-based numbers anywhere an action, state or observation is expected. Entries are
  applied in file order: a later one overwrites an earlier one (wildcards included).

Normalisation policy (nothing is corrected silently): a start vector or T/O row whose sum is within
``PROBABILITY_TOLERANCE`` (1e-6, the model's own check) of 1 is kept exactly as written; one off by at
most ``RENORMALIZE_TOLERANCE`` (1e-4, numbers printed with 6 decimals) is renormalised with a
:class:`FormatWarning` naming the file and the row; a larger error is a :class:`FormatError` naming the
file and the line of the entry that last wrote the row.

Syntax errors are collected (up to ``MAX_REPORTED_ERRORS``; each faulty entry is skipped) and raised as
one :class:`FormatError` carrying the first one's line and listing every message.

``R(s, a, s', z)`` entries are resolved (last write wins) only on the outcomes that can happen
(T(s'|s,a) O(z|s',a) > 0), sparsely: memory grows with the entries and nnz(T), never with A S^2 Z. The
model keeps R(s, a) = sum_{s',z} T O R as ``rewards``; it also keeps the dense (A, S, S, Z)
``outcome_rewards`` when R really depends on ``s'`` or ``z`` (differs between possible outcomes) and the
table has at most ``MAX_OUTCOME_REWARD_ENTRIES`` entries. A larger such model keeps only ``rewards``, with
a :class:`FormatWarning`: simulators then pay R(s, a), so expected returns are unchanged.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import FormatError, ModelError
from armsearch.pomdp.model import PROBABILITY_TOLERANCE, TabularPOMDP, default_names, expected_rewards

__all__ = [
    "RENORMALIZE_TOLERANCE",
    "FormatWarning",
    "format_pomdp",
    "parse_pomdp",
    "read_pomdp",
    "write_pomdp",
]

#: Largest |sum - 1| of a start vector or T/O row that is renormalised (with a warning) instead of refused.
RENORMALIZE_TOLERANCE = 1e-4
#: Largest dense R(s, a, s', z) table (A * S * S * Z entries) the reader keeps as ``outcome_rewards``; a larger
#: model with s'/z-dependent rewards keeps only their expectation R(s, a) (with a :class:`FormatWarning`).
MAX_OUTCOME_REWARD_ENTRIES = 20_000_000
#: Outcomes (s, s', z) resolved at once when R(s, a) is accumulated from s'/z-dependent ``R:`` entries.
REWARD_CHUNK_OUTCOMES = 1 << 18
#: Syntax errors collected (each entry is skipped and parsing resumes) before giving up.
MAX_REPORTED_ERRORS = 10


class FormatWarning(UserWarning):
    """A file was read, but something in it was adjusted or assumed (a renormalised row, a default)."""


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INDEX = re.compile(r"\d+")
_READ_NAME = re.compile(r"[A-Za-z_][^\s:]*")
_WRITE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")
_PREAMBLE = ("discount", "values", "states", "actions", "observations")
_ENTRIES = ("T", "O", "R")
_KEYWORDS = frozenset({*_PREAMBLE, *_ENTRIES, "start", "include", "exclude", "uniform", "identity", "reset",
                       "reward", "cost"})
_PREFIX = {"state": "s", "action": "a", "observation": "o"}
_EXPECTED = "discount:, values:, states:, actions:, observations:, start:, T:, O: or R:"

Selector = int | None  # an index, or None for the wildcard '*'


def _tokenize(text: str) -> tuple[list[str], list[int]]:
    """Whitespace-separated tokens with ``#`` comments removed and ``:`` split off, and their line numbers."""
    tokens: list[str] = []
    lines: list[int] = []
    for number, line in enumerate(text.split("\n"), start=1):
        cut = line.find("#")
        if cut >= 0:
            line = line[:cut]
        parts = line.replace(":", " : ").split()
        if parts:
            tokens.extend(parts)
            lines.extend([number] * len(parts))
    return tokens, lines


def _span(selector: Selector, size: int) -> np.ndarray:
    return np.arange(size) if selector is None else np.array([selector])


def _sel(selector: Selector) -> int | slice:
    return slice(None) if selector is None else selector


class _TransitionBuilder:
    """T(s'|s,a) assembled sparsely from entries applied in file order (last write wins).

    Each entry gets a sequence number. A row or matrix entry replaces whole rows: it records its number in
    ``cleared[a, s]`` and adds only its non-zeros; a cell survives if its number is at least the row's
    ``cleared`` mark, and of several surviving writes to one cell the latest wins.
    """

    def __init__(self, n_actions: int, n_states: int) -> None:
        self.n_actions, self.n_states = n_actions, n_states
        self.cleared = np.full((n_actions, n_states), -1, dtype=np.int64)
        self.row_line = np.zeros((n_actions, n_states), dtype=np.int64)  # 0: never written
        self.seq = 0
        self.cells: list[tuple[int, int, int, float, int]] = []  # single entries without wildcards
        self.chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]] = []

    def single(self, a: Selector, s: Selector, t: Selector, p: float, line: int) -> None:
        if a is not None and s is not None and t is not None:
            self.cells.append((a, s, t, p, self.seq))
        else:
            ai, si, ti = np.meshgrid(_span(a, self.n_actions), _span(s, self.n_states),
                                     _span(t, self.n_states), indexing="ij")
            self.chunks.append((ai.ravel(), si.ravel(), ti.ravel(), np.full(ai.size, p), self.seq))
        self.row_line[_sel(a), _sel(s)] = line
        self.seq += 1

    def rows(self, a: Selector, s: Selector, row: np.ndarray, line: int) -> None:
        ai, si = (g.ravel() for g in np.meshgrid(_span(a, self.n_actions), _span(s, self.n_states),
                                                  indexing="ij"))
        columns = np.flatnonzero(row)
        self.chunks.append((np.repeat(ai, columns.size), np.repeat(si, columns.size),
                            np.tile(columns, ai.size), np.tile(row[columns], ai.size), self.seq))
        self.cleared[_sel(a), _sel(s)] = self.seq
        self.row_line[_sel(a), _sel(s)] = line
        self.seq += 1

    def matrix(self, a: Selector, rows: np.ndarray, columns: np.ndarray, values: np.ndarray,
               line: int) -> None:
        """A whole (S, S) matrix given by its non-zeros (COO)."""
        ai = _span(a, self.n_actions)
        self.chunks.append((np.repeat(ai, rows.size), np.tile(rows, ai.size), np.tile(columns, ai.size),
                            np.tile(values, ai.size), self.seq))
        self.cleared[_sel(a), :] = self.seq
        self.row_line[_sel(a), :] = line
        self.seq += 1

    def build(self) -> sp.csr_array:
        """The stacked (A * S, S) matrix: row a * S + s holds T(. | s, a)."""
        n_a, n_s = self.n_actions, self.n_states
        parts = list(self.chunks)
        if self.cells:
            a, s, t, p, q = zip(*self.cells, strict=True)
            parts.append((np.array(a), np.array(s), np.array(t), np.array(p, dtype=float), np.array(q)))
        if not parts:
            return sp.csr_array((n_a * n_s, n_s))
        a = np.concatenate([c[0] for c in parts]).astype(np.int64)
        s = np.concatenate([c[1] for c in parts]).astype(np.int64)
        t = np.concatenate([c[2] for c in parts]).astype(np.int64)
        p = np.concatenate([c[3] for c in parts]).astype(float)
        q = np.concatenate([np.broadcast_to(c[4], c[0].shape) for c in parts]).astype(np.int64)
        alive = q >= self.cleared[a, s]
        a, s, t, p, q = a[alive], s[alive], t[alive], p[alive], q[alive]
        key = (a * n_s + s) * n_s + t
        order = np.lexsort((q, key))
        key = key[order]
        latest = np.ones(key.size, dtype=bool)
        latest[:-1] = key[1:] != key[:-1]
        keep = order[latest]
        keep = keep[p[keep] != 0.0]
        return sp.csr_array((p[keep], (a[keep] * n_s + s[keep], t[keep])), shape=(n_a * n_s, n_s))


def _possible_outcomes(t_a: sp.csr_array, obs: np.ndarray,
                       chunk: int) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """The outcomes (s, s', z) of one action with T(s'|s,a) O(z|s',a) > 0, and that probability.

    ``t_a`` is T(. | ., a) (S, S) CSR, ``obs`` is O(. | ., a) (S, Z). Yields arrays ``(s, s', z, p)`` sorted by
    ``s``, a block of observations at a time, each block of at most ``chunk`` cells (or nnz(T) when larger).
    """
    rows = np.repeat(np.arange(t_a.shape[0]), np.diff(t_a.indptr))
    columns, p = t_a.indices.astype(np.int64), t_a.data
    step = max(1, chunk // max(columns.size, 1))
    for first in range(0, obs.shape[1], step):
        weight = p[:, None] * obs[columns, first:first + step]
        i, j = np.nonzero(weight > 0.0)
        yield rows[i], columns[i], j + first, weight[i, j]


class _OutcomeRewards:
    """The ``R:`` entries as arrays, resolved only where an outcome can happen (later entries win).

    ``_OutcomeRewards(entries, n_states, n_observations, sign).summary(transitions, observation_probs)``
    gives R(s, a) = sum_{s', z} T(s'|s,a) O(z|s',a) R(s,a,s',z) and the highest and lowest R(s,a,s',z) over
    the possible outcomes, each (A, S). Memory: the entries' own numbers, per action one sorted key table
    per wildcard pattern of (s, s', z), and one chunk of outcomes; nothing of size S * S * Z.
    """

    def __init__(self, entries: list[tuple[Selector, Selector, Selector, Selector, float | np.ndarray, int]],
                 n_states: int, n_observations: int, sign: float) -> None:
        self.n_s, self.n_z = n_states, n_observations
        self.coords = np.array([[-1 if x is None else x for x in e[:4]] for e in entries],
                               dtype=np.int64).reshape(-1, 4)  # a, s, s', z; -1 is '*'
        values = [np.asarray(e[4], dtype=float) for e in entries]
        self.kind = np.array([v.ndim for v in values], dtype=np.int64)  # 0 one value, 1 row over z, 2 (s', z)
        sizes = np.array([v.size for v in values], dtype=np.int64)
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.pool = sign * np.concatenate([v.ravel() for v in values]) + 0.0
        # which of s, s', z an entry leaves open: bit 4 s, 2 s', 1 z (a row leaves z open, a matrix s' and z)
        self.pattern = (self.coords[:, 1:] < 0) @ np.array([4, 2, 1])

    def key(self, s: np.ndarray, t: np.ndarray, z: np.ndarray, pattern: int) -> np.ndarray:
        """One integer per (s, s', z) with the coordinates ``pattern`` leaves open set to 0."""
        s = np.zeros_like(s) if pattern & 4 else s
        t = np.zeros_like(t) if pattern & 2 else t
        z = np.zeros_like(z) if pattern & 1 else z
        return (s * self.n_s + t) * self.n_z + z

    def tables(self, a: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """For action ``a``, per wildcard pattern: the sorted keys its entries write and the last writer of each."""
        mine = np.flatnonzero((self.coords[:, 0] == a) | (self.coords[:, 0] < 0))
        out = []
        for pattern in np.unique(self.pattern[mine]).tolist():
            ids = mine[self.pattern[mine] == pattern]
            keys = self.key(self.coords[ids, 1], self.coords[ids, 2], self.coords[ids, 3], pattern)
            order = np.lexsort((ids, keys))
            keys, ids = keys[order], ids[order]
            last = np.ones(keys.size, dtype=bool)
            last[:-1] = keys[1:] != keys[:-1]
            out.append((pattern, keys[last], ids[last]))
        return out

    def values(self, tables: list[tuple[int, np.ndarray, np.ndarray]], s: np.ndarray, t: np.ndarray,
               z: np.ndarray) -> np.ndarray:
        """R(s, a, s', z) at the given outcomes of one action (0 where no entry writes it)."""
        writer = np.full(s.size, -1, dtype=np.int64)
        for pattern, keys, ids in tables:
            key = self.key(s, t, z, pattern)
            at = np.minimum(np.searchsorted(keys, key), keys.size - 1)
            writer = np.where(keys[at] == key, np.maximum(writer, ids[at]), writer)  # entry order is file order
        found = np.flatnonzero(writer >= 0)
        e = writer[found]
        kind, zf = self.kind[e], z[found]
        index = self.offset[e] + np.where(kind == 1, zf, 0) + np.where(kind == 2, t[found] * self.n_z + zf, 0)
        out = np.zeros(s.size)
        out[found] = self.pool[index]
        return out

    def summary(self, transitions: list[sp.csr_array],
                observation_probs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(expected, highest, lowest) R over the possible outcomes of each (a, s), each (A, S)."""
        n_a, n_s = len(transitions), self.n_s
        expected = np.zeros((n_a, n_s))
        high, low = np.full((n_a, n_s), -np.inf), np.full((n_a, n_s), np.inf)
        for a, t_a in enumerate(transitions):
            tables = self.tables(a)
            for s, t, z, p in _possible_outcomes(t_a, observation_probs[a], REWARD_CHUNK_OUTCOMES):
                if not s.size:
                    continue
                v = self.values(tables, s, t, z)
                expected[a] += np.bincount(s, weights=p * v, minlength=n_s)
                starts = np.flatnonzero(np.concatenate([[True], s[1:] != s[:-1]]))
                first = s[starts]
                high[a, first] = np.maximum(high[a, first], np.maximum.reduceat(v, starts))
                low[a, first] = np.minimum(low[a, first], np.minimum.reduceat(v, starts))
        return expected, high, low


class _Parser:
    """Recursive descent over the token stream; one method per grammar rule."""

    def __init__(self, text: str, source: str, name: str) -> None:
        self.source, self.name = source, name
        self.tokens, self.lines = _tokenize(text)
        self.pos = 0
        self.discount: float | None = None
        self.values: str | None = None
        self.names: dict[str, tuple[str, ...] | None] = dict.fromkeys(_PREFIX)
        self.lookup: dict[str, dict[str, int]] = {kind: {} for kind in _PREFIX}
        self.start: np.ndarray | None = None
        self.start_line: int | None = None
        self.body = False
        self.saw_entries = False
        self.broken: set[str] = set()  # preamble keys whose line had an error (already reported)
        self.warnings: list[str] = []  # FormatWarning messages, issued by the public functions

    # ------------------------------------------------------------------ token helpers
    def peek(self, offset: int = 0) -> str | None:
        i = self.pos + offset
        return self.tokens[i] if i < len(self.tokens) else None

    def line(self, pos: int | None = None) -> int | None:
        pos = self.pos if pos is None else pos
        if not self.lines:
            return None
        return self.lines[min(pos, len(self.lines) - 1)]

    def fail(self, message: str, pos: int | None = None) -> FormatError:
        return FormatError(message, source=self.source, line=self.line(pos))

    def is_statement(self, i: int) -> bool:
        tok = self.tokens[i]
        nxt = self.tokens[i + 1] if i + 1 < len(self.tokens) else None
        if tok in _PREAMBLE or tok in _ENTRIES:
            return nxt == ":"
        return tok == "start" and nxt in (":", "include", "exclude")

    def expect_colon(self, after: str) -> None:
        if self.peek() != ":":
            raise self.fail(f"expected ':' after {after!r}, found {self.peek()!r}")
        self.pos += 1

    def accept_colon(self) -> bool:
        if self.peek() == ":":
            self.pos += 1
            return True
        return False

    def entry_text(self, start: int) -> str:
        return " ".join(self.tokens[start:self.pos]).replace(" :", ":", 1)

    def label(self, kind: str, index: int) -> str:
        """How the file refers to an item: its quoted name, or its number when declared by count."""
        names = self.names[kind]
        assert names is not None
        return repr(names[index]) if self.lookup[kind] else str(index)

    def count(self, kind: str) -> int:
        names = self.names[kind]
        assert names is not None
        return len(names)

    # ------------------------------------------------------------------ top level
    def parse(self) -> TabularPOMDP:
        errors: list[FormatError] = []
        while self.pos < len(self.tokens) and len(errors) < MAX_REPORTED_ERRORS:
            start = self.pos
            try:
                self.statement()
                if self.pos < len(self.tokens) and not self.is_statement(self.pos):
                    raise self.fail(self.trailing_message(start))
            except _FatalError as fatal:
                if fatal.error is not None:
                    errors.append(fatal.error)
                break
            except FormatError as error:
                errors.append(error)
                self.pos = max(self.pos, start + 1)
                while self.pos < len(self.tokens) and not self.is_statement(self.pos):
                    self.pos += 1
        if not errors and not self.body:
            try:
                self.begin_body()
            except _FatalError as fatal:
                if fatal.error is not None:
                    errors.append(fatal.error)
        if errors:
            raise _combine(errors, self.source)
        return self.build()

    def trailing_message(self, start: int) -> str:
        tok = self.peek()
        text = self.entry_text(start)
        if self.tokens[start] == "start" and tok is not None and _READ_NAME.fullmatch(tok):
            listed = " ".join(self.tokens[start + 2:self.pos])
            return (f"unexpected {tok!r} after {text!r}: 'start:' takes one state, a vector or 'uniform'; "
                    f"for several start states write 'start include: {listed} {tok} ...'")
        if tok is not None and _NUMBER.fullmatch(tok):
            return f"unexpected number {tok} after {text!r}: the entry takes no more values"
        return f"unexpected {tok!r} after {text!r}; expected {_EXPECTED}"

    def statement(self) -> None:
        tok = self.tokens[self.pos]
        if not self.is_statement(self.pos):
            raise self.fail(f"unexpected {tok!r}; expected {_EXPECTED}")
        if tok in _PREAMBLE:
            if self.body:
                raise self.fail(f"'{tok}:' must come before 'start:' and every T:, O:, R: entry")
            self.pos += 2
            try:
                if tok == "discount":
                    self.discount_param()
                elif tok == "values":
                    self.values_param()
                else:
                    self.names_param(tok[:-1])
            except FormatError:
                self.broken.add(tok)
                raise
            return
        self.begin_body()
        if tok == "start":
            self.start_state()
        else:
            self.saw_entries = True
            getattr(self, f"{tok}_entry")()

    def begin_body(self) -> None:
        """The preamble is complete: check it, then set up the builders."""
        if self.body:
            return
        missing = [key for key, value in (("discount", self.discount), ("states", self.names["state"]),
                                          ("actions", self.names["action"]),
                                          ("observations", self.names["observation"])) if value is None]
        if any(key in self.broken for key in missing):
            raise _FatalError(None)  # the faulty line is reported; what follows cannot be parsed
        if missing:
            where = "the file" if self.pos >= len(self.tokens) else f"the preamble before {self.peek()!r}"
            example = {"discount": "discount: 0.95", "states": "states: 4", "actions": "actions: left right",
                       "observations": "observations: 2"}
            raise _FatalError(FormatError(
                f"{where} has no {', '.join(f'{m}:' for m in missing)} line; the preamble needs discount:, "
                f"values:, states:, actions: and observations: before any start:, T:, O:, R: "
                f"(e.g. '{example[missing[0]]}')", source=self.source,
                line=None if self.pos >= len(self.tokens) else self.line()))
        if self.values is None:
            self.warnings.append(f"{self.source}: no 'values:' line; assuming 'values: reward'")
            self.values = "reward"
        self.body = True
        n_s, n_a, n_z = self.count("state"), self.count("action"), self.count("observation")
        self.T = _TransitionBuilder(n_a, n_s)
        self.O = np.zeros((n_a, n_s, n_z))
        self.O_line = np.zeros((n_a, n_s), dtype=np.int64)
        self.R: list[tuple[Selector, Selector, Selector, Selector, float | np.ndarray, int]] = []

    # ------------------------------------------------------------------ preamble
    def discount_param(self) -> None:
        if self.discount is not None:
            raise self.fail("a second 'discount:' line", self.pos - 2)
        value = self.number("discount:")
        if not 0.0 <= value <= 1.0:
            raise self.fail(f"discount: {value:g} is not in [0, 1]", self.pos - 1)
        self.discount = value

    def values_param(self) -> None:
        tok = self.peek()
        if self.values is not None:
            raise self.fail("a second 'values:' line", self.pos - 2)
        if tok not in ("reward", "cost"):
            self.values = "invalid"
            raise self.fail(f"values: {tok!r} is not allowed; write 'values: reward' or 'values: cost'")
        self.values = tok
        self.pos += 1

    def names_param(self, kind: str) -> None:
        if self.names[kind] is not None:
            raise self.fail(f"a second '{kind}s:' line", self.pos - 2)
        tok = self.peek()
        if tok is not None and _INDEX.fullmatch(tok):
            if int(tok) < 1:
                raise self.fail(f"{kind}s: the number of {kind}s must be positive, got {tok}")
            self.names[kind] = default_names(int(tok), _PREFIX[kind])
            self.pos += 1
            return
        names: list[str] = []
        while self.pos < len(self.tokens) and not self.is_statement(self.pos):
            tok = self.tokens[self.pos]
            if self.pos + 1 < len(self.tokens) and self.tokens[self.pos + 1] == ":" and tok not in _KEYWORDS:
                break  # 'key:' that is no statement: reported as unexpected by the caller
            if tok in _KEYWORDS or tok in (":", "*"):
                raise self.fail(f"{tok!r} is a reserved word of the format and cannot be a {kind} name")
            if not _READ_NAME.fullmatch(tok):
                raise self.fail(f"{tok!r} cannot be a {kind} name: names begin with a letter "
                                f"(for numbered {kind}s write '{kind}s: N')")
            names.append(tok)
            self.pos += 1
        if not names:
            raise self.fail(f"'{kind}s:' needs a count or a list of names")
        if len(set(names)) < len(names):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            raise self.fail(f"{kind}s: duplicate names {', '.join(duplicates)}")
        self.names[kind] = tuple(names)
        self.lookup[kind] = {n: i for i, n in enumerate(names)}

    # ------------------------------------------------------------------ values and references
    def ref(self, kind: str) -> Selector:
        """An action, state or observation: '*', a 0-based number, or a name."""
        tok = self.peek()
        if tok == "*":
            self.pos += 1
            return None
        if tok is None:
            raise self.fail(f"the file ends where a {kind} is expected")
        n = self.count(kind)
        if _INDEX.fullmatch(tok):
            if int(tok) >= n:
                raise self.fail(f"{kind} number {tok} is out of range 0..{n - 1}")
            self.pos += 1
            return int(tok)
        index = self.lookup[kind].get(tok)
        if index is None:
            if not self.lookup[kind]:
                raise self.fail(f"unknown {kind} {tok!r}: the file declares {n} {kind}s by number, refer to "
                                f"them as 0..{n - 1}")
            known = ", ".join(self.names[kind][:12]) + (", ..." if n > 12 else "")  # type: ignore[index]
            raise self.fail(f"unknown {kind} {tok!r}; known {kind}s: {known}")
        self.pos += 1
        return index

    def number(self, what: str) -> float:
        tok = self.peek()
        if tok is None or not _NUMBER.fullmatch(tok):
            raise self.fail(f"expected a number after {what!r}, found {tok!r}")
        self.pos += 1
        return float(tok)

    def prob(self, start: int) -> float:
        tok = self.peek()
        if tok is None or not _NUMBER.fullmatch(tok):
            raise self.fail(f"expected a probability after {self.entry_text(start)!r}, found {tok!r}")
        value = float(tok)
        if not 0.0 <= value <= 1.0:
            raise self.fail(f"'{self.entry_text(start)} {tok}': {tok} is not a probability; "
                            "probabilities lie in [0, 1]")
        self.pos += 1
        return value

    def numbers(self, count: int, start: int, shape: str, *, probabilities: bool) -> np.ndarray:
        """Exactly ``count`` numbers (a row or matrix), converted at once."""
        tokens, i = self.tokens, self.pos
        j = i
        while j < len(tokens) and _NUMBER.fullmatch(tokens[j]):
            j += 1
        if j - i != count:
            after = f" before {tokens[j]!r}" if j < len(tokens) and not self.is_statement(j) else ""
            raise self.fail(f"{self.entry_text(start)!r} needs {count} numbers ({shape}), "
                            f"found {j - i}{after}", start)
        values = np.array(tokens[i:j], dtype=float)
        if probabilities:
            bad = np.flatnonzero((values < 0.0) | (values > 1.0))
            if bad.size:
                raise self.fail(f"{self.entry_text(start)!r}: {tokens[i + bad[0]]} is not a probability; "
                                "probabilities lie in [0, 1]", i + bad[0])
        self.pos = j
        return values

    def special(self, start: int, allowed: tuple[str, ...]) -> str | None:
        """'uniform', 'identity' or 'reset' where a row or matrix is expected, if allowed there."""
        tok = self.peek()
        if tok not in ("uniform", "identity", "reset"):
            return None
        if tok not in allowed:
            hint = {"identity": "'identity' is only defined for a whole T matrix ('T: a identity')",
                    "reset": "'reset' is only defined for a T row ('T: a : s reset')",
                    "uniform": "'uniform' is not allowed here"}[tok]
            raise self.fail(f"'{self.entry_text(start)} {tok}': {hint}")
        self.pos += 1
        return tok

    # ------------------------------------------------------------------ start state
    def start_state(self) -> None:
        start = self.pos
        self.pos += 1
        if self.start is not None:
            raise self.fail("a second 'start:' specification", start)
        if self.saw_entries:
            raise self.fail("'start:' must come before the T:, O: and R: entries", start)
        n_s = self.count("state")
        mode = self.peek()
        if mode in ("include", "exclude"):
            self.pos += 1
            self.expect_colon(f"start {mode}")
            chosen = np.zeros(n_s, dtype=bool)
            listed = 0
            while self.pos < len(self.tokens) and not self.is_statement(self.pos):
                chosen[_sel(self.ref("state"))] = True
                listed += 1
            if not listed:
                raise self.fail(f"'start {mode}:' needs at least one state", start)
            weights = chosen if mode == "include" else ~chosen
            if not weights.any():
                raise self.fail("'start exclude:' excludes every state", start)
            belief = weights / weights.sum()
        else:
            self.expect_colon("start")
            tok = self.peek()
            if self.special(start, ("uniform",)) == "uniform":
                belief = np.full(n_s, 1.0 / n_s)
            elif tok == "*":
                raise self.fail("'start: *' is not in the grammar; write 'start: uniform'")
            elif tok is not None and not _NUMBER.fullmatch(tok):
                belief = np.zeros(n_s)
                belief[self.ref("state")] = 1.0
            elif (tok is not None and n_s > 1 and _INDEX.fullmatch(tok)
                  and (self.pos + 1 >= len(self.tokens) or not _NUMBER.fullmatch(self.tokens[self.pos + 1]))):
                belief = np.zeros(n_s)  # 'start: 3', a single state by number
                belief[self.ref("state")] = 1.0
            else:
                belief = self.numbers(n_s, start, f"one probability per state, {n_s}", probabilities=True)
        self.start, self.start_line = belief, self.lines[start]

    # ------------------------------------------------------------------ T, O, R entries
    def entry_head(self) -> tuple[int, int, Selector]:
        """Past an entry's ``T:``/``O:``/``R:`` keyword: where the entry starts, its line and its action."""
        start = self.pos
        self.pos += 2
        return start, self.lines[start], self.ref("action")

    def T_entry(self) -> None:  # noqa: N802 (the format's name)
        n_s = self.count("state")
        start, line, a = self.entry_head()
        if self.accept_colon():
            s = self.ref("state")
            if self.accept_colon():
                t = self.ref("state")
                self.T.single(a, s, t, self.prob(start), line)
                return
            special = self.special(start, ("uniform", "reset"))
            if special == "uniform":
                row = np.full(n_s, 1.0 / n_s)
            elif special == "reset":
                row = self.start if self.start is not None else np.full(n_s, 1.0 / n_s)
            else:
                row = self.numbers(n_s, start, f"one probability per end state, {n_s}", probabilities=True)
            self.T.rows(a, s, row, line)
            return
        special = self.special(start, ("uniform", "identity"))
        if special == "identity":
            diagonal = np.arange(n_s)
            self.T.matrix(a, diagonal, diagonal, np.ones(n_s), line)
            return
        if special == "uniform":
            matrix = np.full((n_s, n_s), 1.0 / n_s)
        else:
            matrix = self.numbers(n_s * n_s, start, f"a {n_s} x {n_s} matrix",
                                  probabilities=True).reshape(n_s, n_s)
        rows, columns = np.nonzero(matrix)
        self.T.matrix(a, rows, columns, matrix[rows, columns], line)

    def O_entry(self) -> None:  # noqa: N802 (the format's name)
        n_s, n_z = self.count("state"), self.count("observation")
        start, line, a = self.entry_head()
        if self.accept_colon():
            s = self.ref("state")
            if self.accept_colon():
                z = self.ref("observation")
                self.O[_sel(a), _sel(s), _sel(z)] = self.prob(start)
            elif self.special(start, ("uniform",)) == "uniform":
                self.O[_sel(a), _sel(s), :] = 1.0 / n_z
            else:
                self.O[_sel(a), _sel(s), :] = self.numbers(n_z, start, f"one probability per observation, "
                                                           f"{n_z}", probabilities=True)
            self.O_line[_sel(a), _sel(s)] = line
            return
        if self.special(start, ("uniform",)) == "uniform":
            self.O[_sel(a)] = 1.0 / n_z
        else:
            self.O[_sel(a)] = self.numbers(n_s * n_z, start, f"a {n_s} x {n_z} matrix, end states by "
                                           "observations", probabilities=True).reshape(n_s, n_z)
        self.O_line[_sel(a), :] = line

    def R_entry(self) -> None:  # noqa: N802 (the format's name)
        n_s, n_z = self.count("state"), self.count("observation")
        start, line, a = self.entry_head()
        if not self.accept_colon():
            raise self.fail(f"{self.entry_text(start)!r}: a reward entry names at least the action and the "
                            "start state ('R: a : s : s2 : z value', 'R: a : s : s2' + row, "
                            "'R: a : s' + matrix)")
        s = self.ref("state")
        if self.accept_colon():
            t = self.ref("state")
            if self.accept_colon():
                z = self.ref("observation")
                self.R.append((a, s, t, z, self.number(self.entry_text(start)), line))
            else:
                row = self.numbers(n_z, start, f"one reward per observation, {n_z}", probabilities=False)
                self.R.append((a, s, t, None, row, line))
            return
        matrix = self.numbers(n_s * n_z, start, f"a {n_s} x {n_z} matrix, end states by observations",
                              probabilities=False)
        self.R.append((a, s, None, None, matrix.reshape(n_s, n_z), line))

    # ------------------------------------------------------------------ assembling the model
    def build(self) -> TabularPOMDP:
        states, actions = self.names["state"], self.names["action"]
        observations = self.names["observation"]
        assert states is not None and actions is not None and observations is not None
        n_a, n_s = len(actions), len(states)
        stacked = self.T.build()
        t_sums = np.asarray(stacked.sum(axis=1)).reshape(n_a, n_s)
        empty_everywhere = np.flatnonzero(np.all(t_sums == 0.0, axis=0))
        if empty_everywhere.size:
            shown = ", ".join(self.label("state", s) for s in empty_everywhere[:5])
            example = self.label("state", empty_everywhere[0]).strip("'")
            raise FormatError(
                f"no transition row for state {shown} under any action: T(. | s, a) sums to 0 for all {n_a} "
                f"actions ({empty_everywhere.size} such state(s)); give its rows, e.g. "
                f"'T: * : {example} : {example} 1.0'", source=self.source)
        t_scale = self.row_scale(t_sums, self.T.row_line, "T", "state")
        if t_scale is not None:
            stacked.data *= np.repeat(t_scale.ravel(), np.diff(stacked.indptr))
        transitions = [stacked[a * n_s:(a + 1) * n_s] for a in range(n_a)]
        o_scale = self.row_scale(self.O.sum(axis=2), self.O_line, "O", "end state")
        observation_probs = self.O if o_scale is None else self.O * o_scale[:, :, None]
        belief = self.start_belief(n_s)
        rewards, outcome = self.rewards(transitions, observation_probs)
        try:
            return TabularPOMDP.from_arrays(states, actions, observations, transitions, observation_probs,
                                            rewards, float(self.discount or 0.0), belief,
                                            outcome_rewards=outcome, name=self.name)
        except ModelError as error:
            raise FormatError(str(error), source=self.source) from error

    def row_scale(self, sums: np.ndarray, lines: np.ndarray, key: str, state_kind: str) -> np.ndarray | None:
        """Check T/O row sums (A, S) against the normalisation policy; the rescaling factors, or None."""
        off = np.abs(sums - 1.0)
        bad = np.argwhere(off > RENORMALIZE_TOLERANCE)
        if bad.size:
            a, s = bad[0]
            line = int(lines[a, s]) or None
            more = f" ({len(bad) - 1} more such row(s))" if len(bad) > 1 else ""
            if sums[a, s] == 0.0 and line is None:
                what = f"has no {key}: entry at all"
            else:
                what = (f"sums to {sums[a, s]:.9g}, not 1 (off by more than {RENORMALIZE_TOLERANCE:g}, "
                        "the most this reader renormalises)")
            raise FormatError(f"{key} row for action {self.label('action', a)}, {state_kind} "
                              f"{self.label('state', s)} {what}{more}",
                              source=self.source, line=line)
        fix = np.argwhere(off > PROBABILITY_TOLERANCE)
        if not fix.size:
            return None
        a, s = fix[0]
        self.warnings.append(
            f"{self.source}: renormalised {len(fix)} {key} row(s) whose sums were off by more than "
            f"{PROBABILITY_TOLERANCE:g} but at most {RENORMALIZE_TOLERANCE:g} (first: action "
            f"{self.label('action', a)}, {state_kind} {self.label('state', s)}, line {int(lines[a, s])}, "
            f"sum {sums[a, s]:.9g})")
        scale = np.ones_like(sums)
        scale[fix[:, 0], fix[:, 1]] = 1.0 / sums[fix[:, 0], fix[:, 1]]
        return scale

    def start_belief(self, n_s: int) -> np.ndarray:
        if self.start is None:
            return np.full(n_s, 1.0 / n_s)
        total = float(self.start.sum())
        off = abs(total - 1.0)
        if off > RENORMALIZE_TOLERANCE:
            raise FormatError(f"the start vector sums to {total:.9g}, not 1 (off by more than "
                              f"{RENORMALIZE_TOLERANCE:g}, the most this reader renormalises)",
                              source=self.source, line=self.start_line)
        if off > PROBABILITY_TOLERANCE:
            self.warnings.append(f"{self.source}: renormalised the start vector (line {self.start_line}), "
                                 f"which sums to {total:.9g}")
            return self.start / total
        return self.start

    def rewards(self, transitions: list[sp.csr_array],
                observation_probs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """R(s, a) (A, S), and R(s, a, s', z) (A, S, S, Z) when it really depends on s' or z and fits.

        s'/z-dependent entries are resolved sparsely on the possible outcomes (:class:`_OutcomeRewards`);
        the dense table is built only for a model with at most ``MAX_OUTCOME_REWARD_ENTRIES`` entries.
        """
        n_a, n_s, n_z = observation_probs.shape
        sign = -1.0 if self.values == "cost" else 1.0
        simple = all(t is None and z is None and np.ndim(v) == 0 for _, _, t, z, v, _ in self.R)
        if simple:
            rewards = np.zeros((n_a, n_s))
            for a, s, _, _, v, _ in self.R:
                rewards[_sel(a), _sel(s)] = v
            return sign * rewards + 0.0, None
        expected, high, low = _OutcomeRewards(self.R, n_s, n_z, sign).summary(transitions, observation_probs)
        if np.array_equal(high, low):
            return high, None
        size = n_a * n_s * n_s * n_z
        if size > MAX_OUTCOME_REWARD_ENTRIES:
            first = next(line for _, _, t, z, v, line in self.R if t is not None or z is not None or np.ndim(v))
            self.warnings.append(
                f"{self.source}: the R: entries (from line {first}) depend on the end state or observation; a "
                f"dense R(s,a,s',z) would hold {size} entries (A x S x S x Z), more than "
                f"{MAX_OUTCOME_REWARD_ENTRIES}, so the model keeps only the expected reward R(s,a): "
                "simulators pay R(s,a), which leaves every expected return unchanged")
            return expected, None
        table = np.zeros((n_a, n_s, n_s, n_z))
        for a, s, t, z, v, _ in self.R:
            table[_sel(a), _sel(s), _sel(t), _sel(z)] = v
        table = sign * table + 0.0
        return expected_rewards(transitions, observation_probs, table), table


class _FatalError(Exception):
    """An error after which parsing cannot go on (the preamble is incomplete)."""

    def __init__(self, error: FormatError | None) -> None:
        super().__init__(str(error))
        self.error = error


def _combine(errors: list[FormatError], source: str) -> FormatError:
    """One FormatError for several: the first one's line, every message listed."""
    first = errors[0]
    if len(errors) == 1:
        return first
    body = str(first).removeprefix(f"{source}:{first.line}: " if first.line else f"{source}: ")
    others = "\n".join(f"  {e}" for e in errors[1:])
    limit = " (stopped after this many)" if len(errors) >= MAX_REPORTED_ERRORS else ""
    return FormatError(f"{body}\n{len(errors) - 1} more error(s){limit}:\n{others}", source=source,
                       line=first.line)


# ---------------------------------------------------------------------- public reader

def parse_pomdp(text: str, source: str = "<string>", *, name: str | None = None) -> TabularPOMDP:
    """Parse the text of a ``.pomdp`` file; ``source`` names it in errors and warnings.

    The model's name is ``name``, or else the stem of ``source`` (empty for ``"<string>"``).
    Raises :class:`FormatError` with the line of the offending entry; warns with :class:`FormatWarning`.
    """
    if name is None:
        name = "" if source.startswith("<") else Path(source).stem
    model, notes = _parse(text, source, name)
    for note in notes:
        warnings.warn(note, FormatWarning, stacklevel=2)
    return model


def _parse(text: str, source: str, name: str) -> tuple[TabularPOMDP, list[str]]:
    parser = _Parser(text, source, name)
    return parser.parse(), parser.warnings


def read_pomdp(path: str | Path) -> TabularPOMDP:
    """Read a ``.pomdp`` file; the model is named after the file's stem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise FormatError(f"cannot read the file: {error.strerror or error}", source=str(path)) from error
    model, notes = _parse(text, str(path), path.stem)
    for note in notes:
        warnings.warn(note, FormatWarning, stacklevel=2)
    return model


# ---------------------------------------------------------------------- writer

def _number(x: float) -> str:
    """Shortest repr that reads back exactly, with the digit.digit mantissa the grammar asks for."""
    if x == 0.0:
        return "0.0"
    text = repr(float(x))
    mantissa, e, exponent = text.partition("e")
    if e and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text


def _check_writable(model: TabularPOMDP) -> None:
    for kind, names in (("state", model.states), ("action", model.actions),
                        ("observation", model.observations)):
        for n in names:
            if not _WRITE_NAME.fullmatch(n) or n in _KEYWORDS:
                raise ModelError(f"{kind} name {n!r} cannot be written in the .pomdp format: names must "
                                 "match [A-Za-z][A-Za-z0-9_-]* and not be a keyword of the format (T, O, R, "
                                 "start, uniform, ...); rename it")
    check_standard_model(model, "the .pomdp format", stacklevel=4)


def check_standard_model(model: TabularPOMDP, file_format: str, stacklevel: int) -> None:
    """What any standard-POMDP file needs of a model (shared by the .pomdp and POMDPX writers)."""
    if model.has_belief_rewards:
        raise ModelError(f"model {model.name!r} has belief-dependent (rho-POMDP) rewards, which {file_format} "
                         "cannot express")
    if model.outcome_rewards is not None:
        expected = expected_rewards(model.transitions, model.observation_probs, model.outcome_rewards)
        if not np.allclose(expected, model.rewards, rtol=1e-9, atol=1e-9):
            raise ModelError(f"model {model.name!r}: rewards is not the expectation of outcome_rewards, and "
                             f"{file_format} cannot store both; make them consistent")
    if model.terminal is not None and model.terminal.any():
        warnings.warn(f"model {model.name!r}: the terminal-state mask is not part of {file_format} and is not "
                      "written", FormatWarning, stacklevel=stacklevel + 1)


def format_pomdp(model: TabularPOMDP) -> str:
    """The model as ``.pomdp`` text that :func:`parse_pomdp` reads back exactly (floats written by repr)."""
    _check_writable(model)
    S, A, Z = model.states, model.actions, model.observations
    out = [f"# {model.name or 'POMDP'}: {len(S)} states, {len(A)} actions, {len(Z)} observations "
           "(written by armsearch)",
           "",
           f"discount: {_number(model.discount)}",
           "values: reward",
           f"states: {' '.join(S)}",
           f"actions: {' '.join(A)}",
           f"observations: {' '.join(Z)}",
           "",
           "start:"]
    belief = [_number(x) for x in model.initial_belief]
    out += [" ".join(belief[i:i + 16]) for i in range(0, len(belief), 16)]
    out.append("")
    for a, t in enumerate(model.transitions):
        t = sp.csr_array(t)
        if not t.has_canonical_format:
            t = t.copy()
            t.sum_duplicates()
        rows = np.repeat(np.arange(len(S)), np.diff(t.indptr))
        out += [f"T: {A[a]} : {S[s]} : {S[e]} {_number(p)}"
                for s, e, p in zip(rows, t.indices, t.data, strict=True) if p != 0.0]
    out.append("")
    for a in range(len(A)):
        out += [f"O: {A[a]} : {S[e]} " + " ".join(_number(p) for p in row)
                for e, row in enumerate(model.observation_probs[a])]
    out.append("")
    if model.outcome_rewards is None:
        out += [f"R: {A[a]} : {S[s]} : * : * {_number(model.rewards[a, s])}"
                for a, s in np.argwhere(model.rewards != 0.0)]
    else:
        nonzero = np.any(model.outcome_rewards != 0.0, axis=3)
        out += [f"R: {A[a]} : {S[s]} : {S[e]} " + " ".join(_number(v) for v in model.outcome_rewards[a, s, e])
                for a, s, e in np.argwhere(nonzero)]
    return "\n".join(out) + "\n"


def write_pomdp(model: TabularPOMDP, path: str | Path) -> None:
    """Write the model as a ``.pomdp`` file (see :func:`format_pomdp`)."""
    Path(path).write_text(format_pomdp(model), encoding="utf-8")
