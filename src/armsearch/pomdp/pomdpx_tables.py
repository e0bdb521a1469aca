"""The tables of a POMDPX document: declared variables and ``TBL`` parameters as sparse arrays.

:class:`PomdpxDocument` parses the XML (keeping element lines for errors) and reads each
``<CondProb>`` or ``<Func>`` into a :class:`Table`, expanding ``*``, ``-``, ``identity`` and ``uniform``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import FormatError
from armsearch.pomdp.xmlsource import parse_xml_lines


@dataclass
class Var:
    """A declared variable: its name, value names and the index of each name."""

    name: str
    values: tuple[str, ...]
    lookup: dict[str, int]


@dataclass
class Table:
    """A CondProb or Func: a sparse table over its axes (parents, then the variable for a CondProb)."""

    var: str
    axes: list[Var]
    keys: np.ndarray  # linear index over the axes, unique
    values: np.ndarray
    line: int
    matrix: sp.csr_array | None = None  # (parent rows, variable values), filled by PomdpxDocument.matrix

    def sizes(self) -> tuple[int, ...]:
        return tuple(len(v.values) for v in self.axes)


class PomdpxDocument:
    """A parsed POMDPX file: ``PomdpxDocument(data, source)``; errors name ``source`` and the element's line."""

    def __init__(self, data: bytes, source: str) -> None:
        self.source = source
        self.root, self.lines = parse_xml_lines(data, source)
        if self.root.tag != "pomdpx":
            raise FormatError(f"the root element is <{self.root.tag}>, expected <pomdpx>", source=source, line=1)

    def error(self, message: str, element: ET.Element | None = None) -> FormatError:
        return FormatError(message, source=self.source,
                           line=None if element is None else self.lines.get(id(element)))

    def child(self, parent: ET.Element, tag: str) -> ET.Element:
        found = parent.find(tag)
        if found is None:
            raise self.error(f"<{parent.tag}> has no <{tag}>", parent)
        return found

    def text(self, element: ET.Element) -> str:
        return (element.text or "").strip()

    def values(self, element: ET.Element, prefix: str) -> tuple[str, ...]:
        enum = element.find("ValueEnum")
        if enum is not None:
            values = tuple(self.text(enum).split())
            if not values:
                raise self.error("empty <ValueEnum>", enum)
            if len(set(values)) != len(values):
                raise self.error("duplicate names in <ValueEnum>", enum)
            return values
        count = element.find("NumValues")
        if count is None:
            raise self.error(f"<{element.tag}> needs <ValueEnum> or <NumValues>", element)
        try:
            n = int(self.text(count))
        except ValueError:
            raise self.error(f"<NumValues> {self.text(count)!r} is not an integer", count) from None
        if n < 1:
            raise self.error(f"<NumValues> must be positive, got {n}", count)
        return tuple(f"{prefix}{i}" for i in range(n))  # APPL's implicit names

    # -------------------------------------------------------------- tables
    def table(self, element: ET.Element, variables: dict[str, Var], *, reward: bool) -> Table:
        var_name = self.text(self.child(element, "Var"))
        parent_names = self.text(self.child(element, "Parent")).split()
        if parent_names == ["null"]:
            parent_names = []
        axes: list[Var] = []
        for name in [*parent_names, *([] if reward else [var_name])]:
            if name not in variables:
                raise self.error(f"<{element.tag}> for {var_name!r} uses undeclared variable {name!r}", element)
            axes.append(variables[name])
        if not axes:
            raise self.error(f"<{element.tag}> for {var_name!r} has no parents", element)
        sizes = tuple(len(v.values) for v in axes)
        parameter = self.child(element, "Parameter")
        if parameter.get("type", "TBL") != "TBL":
            raise self.error(f"parameter type {parameter.get('type')!r} is not supported; use TBL", parameter)
        key_parts: list[np.ndarray] = []
        value_parts: list[np.ndarray] = []
        table_tag = "ValueTable" if reward else "ProbTable"
        strides = [int(np.prod(sizes[i + 1:], dtype=np.int64)) for i in range(len(sizes))]
        lookups = [(var.lookup, stride) for var, stride in zip(axes, strides, strict=True)]
        fast_keys: list[int] = []
        fast_values: list[float] = []
        for entry in parameter.findall("Entry"):
            # fast path: every instance token a value name and one number (what the writer produces)
            instance, table = entry.find("Instance"), entry.find(table_tag)
            tokens = (instance.text or "").split() if instance is not None else []
            words = (table.text or "").split() if table is not None else []
            if len(tokens) == len(axes) and len(words) == 1:
                try:
                    key = sum(lookup[token] * stride for token, (lookup, stride) in zip(tokens, lookups, strict=True))
                    value = float(words[0])
                except (KeyError, ValueError):
                    pass
                else:
                    if np.isfinite(value):
                        fast_keys.append(key)
                        fast_values.append(value)
                        continue
            if fast_keys:
                key_parts.append(np.array(fast_keys, dtype=np.int64))
                value_parts.append(np.array(fast_values))
                fast_keys, fast_values = [], []
            keys, values = self.entry(entry, axes, sizes, table_tag, var_name)
            key_parts.append(keys)
            value_parts.append(values)
        if fast_keys:
            key_parts.append(np.array(fast_keys, dtype=np.int64))
            value_parts.append(np.array(fast_values))
        if not key_parts:
            return Table(var_name, axes, np.zeros(0, dtype=np.int64), np.zeros(0), self.lines.get(id(element), 0))
        keys = np.concatenate(key_parts)[::-1]
        values = np.concatenate(value_parts)[::-1]
        unique, first = np.unique(keys, return_index=True)  # later entries overwrite earlier ones
        return Table(var_name, axes, unique, values[first], self.lines.get(id(element), 0))

    def entry(self, entry: ET.Element, axes: list[Var], sizes: tuple[int, ...], table_tag: str,
              var_name: str) -> tuple[np.ndarray, np.ndarray]:
        tokens = self.text(self.child(entry, "Instance")).split()
        if len(tokens) != len(axes):
            raise self.error(f"in the table of {var_name!r}: instance {' '.join(tokens)!r} has {len(tokens)} "
                             f"values for {len(axes)} variables ({', '.join(v.name for v in axes)})", entry)
        index: list[np.ndarray] = []
        dash_shape: list[int] = []
        for token, var in zip(tokens, axes, strict=True):
            if token in ("*", "-"):
                index.append(np.arange(len(var.values)))
                dash_shape.append(len(var.values) if token == "-" else 1)
            elif token in var.lookup:
                index.append(np.array([var.lookup[token]]))
                dash_shape.append(1)
            else:
                raise self.error(f"in the table of {var_name!r}: {token!r} is not a value of {var.name!r}", entry)
        table_element = self.child(entry, table_tag)
        words = self.text(table_element).lower().split()
        dashes = [i for i, t in enumerate(tokens) if t == "-"]
        if words == ["identity"]:
            if len(dashes) != 2 or dashes[-1] != len(tokens) - 1 or sizes[dashes[0]] != sizes[dashes[1]]:
                raise self.error("'identity' needs '-' on one parent and on the variable, of equal sizes", entry)
            table = np.eye(sizes[dashes[0]])
        elif words == ["uniform"]:
            if table_tag != "ProbTable" or tokens[-1] != "-":
                raise self.error("'uniform' needs '-' on the variable of a probability table", entry)
            table = np.full(int(np.prod([dash_shape[i] for i in dashes])), 1.0 / sizes[-1])
        else:
            try:
                table = np.array([float(w) for w in words])
            except ValueError:
                raise self.error(f"in the table of {var_name!r}: {self.text(table_element)[:60]!r} is not a list "
                                 "of numbers", table_element) from None
            expected = int(np.prod([dash_shape[i] for i in dashes])) if dashes else 1
            if table.size != expected:
                raise self.error(f"in the table of {var_name!r}, instance {' '.join(tokens)!r}: {table.size} "
                                 f"numbers where the '-' values make {expected}", table_element)
            if not np.all(np.isfinite(table)):
                raise self.error(f"in the table of {var_name!r}: a number is not finite", table_element)
        grid = np.meshgrid(*index, indexing="ij")
        values = np.broadcast_to(table.reshape(dash_shape), grid[0].shape)
        keys = np.ravel_multi_index(tuple(g.ravel() for g in grid), sizes)
        return keys.astype(np.int64), values.ravel().astype(float)

    def rows(self, parents: list[Var], query: dict[str, np.ndarray], what: str, line: int) -> np.ndarray:
        """Row key over ``parents`` of each query; ``query`` maps variable names to index arrays."""
        arrays = []
        for var in parents:
            if var.name not in query:
                raise FormatError(f"the {what} depends on {var.name!r}; this reader supports only the dependencies "
                                  f"{', '.join(query)}", source=self.source, line=line)
            arrays.append(query[var.name])
        if not parents:
            return np.zeros(next(iter(query.values())).shape, dtype=np.int64)
        return np.ravel_multi_index(tuple(arrays), tuple(len(v.values) for v in parents))

    def select(self, table: Table, query: dict[str, np.ndarray], what: str) -> sp.csr_array:
        """The rows of a CondProb for each query: a sparse (queries, variable values) matrix."""
        return self.matrix(table)[self.rows(table.axes[:-1], query, what, table.line)]

    def matrix(self, table: Table) -> sp.csr_array:
        """The table as a sparse (parent rows, variable values) matrix, built once per table."""
        if table.matrix is None:
            n_var = len(table.axes[-1].values)
            n_rows = int(np.prod([len(v.values) for v in table.axes[:-1]], dtype=np.int64))
            nonzero = table.values != 0
            keys = table.keys[nonzero]
            table.matrix = sp.csr_array((table.values[nonzero], (keys // n_var, keys % n_var)), shape=(n_rows, n_var))
        return table.matrix

