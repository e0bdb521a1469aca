"""Compact exact POMDPX tables: ``*`` for ignored parents, ``identity``, dense ``-`` rows or sparse entries.

:func:`compact_entries` writes one action's sparse table as the shortest exact, non-overlapping
``<Entry>`` list it finds, using ``identity`` and ``-`` only where APPL's parser stays linear in the
nonzeros (see :mod:`armsearch.pomdp.pomdpx`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: An ``identity`` or dense ``-`` entry may stand for at most this many values per nonzero it holds.
_DENSE_EXPANSION = 2


def format_number(value: float) -> str:
    """A float as POMDPX text: ``repr``, so it reads back bit for bit."""
    return repr(float(value))


def _independent_of(coords: np.ndarray, values: np.ndarray, sizes: Sequence[int], axis: int) -> bool:
    """Whether the sparse table (unique ``coords`` (n, k), nonzero ``values``) ignores coordinate ``axis``.

    It does when, for every setting of the other coordinates, the entries are either absent for
    every value of ``axis`` or present for all of them with one value (compared exactly).
    """
    n = values.size
    if n == 0:
        return True
    others = [i for i in range(coords.shape[1]) if i != axis]
    key = (np.ravel_multi_index(tuple(coords[:, others].T), tuple(sizes[i] for i in others)) if others
           else np.zeros(n, dtype=np.int64))
    order = np.lexsort((coords[:, axis], key))
    key, vals = key[order], values[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, n])
    return bool(np.all(counts == sizes[axis]) and np.array_equal(vals, np.repeat(vals[starts], counts)))


def _instances(prefix: str, coords: np.ndarray, axes: Sequence[np.ndarray], fixed: dict[int, str]) -> np.ndarray:
    """Instance strings: ``prefix``, then per axis the name at ``coords`` or the token ``fixed[axis]``."""
    out = np.full(coords.shape[0], prefix, dtype=object)
    for i, names in enumerate(axes):
        column = np.full(coords.shape[0], fixed[i], dtype=object) if i in fixed else names[coords[:, i]]
        out = column if i == 0 and not prefix else out + " " + column
    return out


def compact_entries(coords: np.ndarray, values: np.ndarray, axes: Sequence[np.ndarray], prefix: str, tag: str,
                     *, child: bool = True, identity: int | None = None) -> list[str]:
    """A short exact, non-overlapping ``<Entry>`` list of one action's sparse table.

    ``coords`` (n, k) index the nonzero ``values`` over ``axes`` (escaped value names): the parents,
    then the table's variable when ``child``. A parent the table does not depend on is written ``*``.
    When what is left is the identity from parent ``identity`` to the variable, one ``identity``
    entry is written (APPL: one ``-`` parent and ``-`` on the variable). Otherwise, along the axis
    that makes the file shortest, each row of the remaining axes is written either as one dense
    ``-`` entry (zeros as ``0``) or as one entry per nonzero, whichever is shorter. Absent entries
    are zero, as in APPL. APPL's parser stores every value an ``identity`` or ``-`` entry stands
    for, zeros included, before pruning (``Function::fillTables``), so both are used only where at
    most ``1 - 1/_DENSE_EXPANSION`` of those values are zero: the parse stays linear in the nonzeros.
    """
    sizes = [len(a) for a in axes]
    n_parents = len(axes) - (1 if child else 0)
    order = np.lexsort(coords.T[::-1])  # entries in the order of the values, whatever the state numbering
    coords, values = coords[order], values[order]
    wild = [i for i in range(n_parents) if _independent_of(coords, values, sizes, i)]
    if wild:
        keep = np.all(coords[:, wild] == 0, axis=1)
        coords, values = coords[keep], values[keep]
    stars = dict.fromkeys(wild, "*")
    live = [i for i in range(len(axes)) if i not in stars]
    last = len(axes) - 1
    if (identity is not None and child and live == [identity, last]
            and 1 < sizes[identity] == sizes[last] <= _DENSE_EXPANSION
            and values.size == sizes[last] and np.all(coords[:, identity] == coords[:, last])
            and np.all(values == 1.0)):
        instance = _instances(prefix, coords[:1], axes, {**stars, identity: "-", last: "-"})[0]
        return [f"<Entry><Instance>{instance}</Instance><{tag}>identity</{tag}></Entry>"]

    numbers = np.array([format_number(v) for v in values.tolist()], dtype=object)
    number_len = np.array([len(v) for v in numbers.tolist()], dtype=np.int64)
    name_len = [np.array([len(v) for v in names.tolist()], dtype=np.int64) for names in axes]
    token_len = {i: name_len[i][coords[:, i]] for i in live}
    sparse_cost = number_len + sum(token_len.values(), np.zeros(values.size, dtype=np.int64))
    # characters every entry repeats: tags, prefix, '*' tokens and spaces
    overhead = (len(f"<Entry><Instance></Instance><{tag}></{tag}></Entry>") + len(prefix) + bool(prefix)
                + len(axes) - 1 + len(stars))
    best: tuple[int, int, np.ndarray, np.ndarray] | None = None  # (cost, axis, group of each entry, dense groups)
    for d in live if values.size else []:
        rest = [i for i in live if i != d]
        key = (np.ravel_multi_index(tuple(coords[:, rest].T), tuple(sizes[i] for i in rest)) if rest
               else np.zeros(values.size, dtype=np.int64))
        _, group = np.unique(key, return_inverse=True)
        group = group.ravel()
        count = np.bincount(group)
        rest_len = np.bincount(group, weights=sparse_cost - number_len - token_len[d]) / count
        dense = 1 + rest_len + np.bincount(group, weights=number_len) + (sizes[d] - count) + (sizes[d] - 1)
        sparse = np.bincount(group, weights=sparse_cost) + overhead * (count - 1)
        dense_ok = (dense < sparse) & (sizes[d] <= _DENSE_EXPANSION * count)
        cost = int(np.where(dense_ok, dense, sparse).sum())
        if best is None or cost < best[0]:
            best = (cost, d, group, np.flatnonzero(dense_ok))
    if best is None:  # no live axis (a constant) or no entries
        dense_axis, group, dense_groups = -1, np.zeros(values.size, dtype=np.int64), np.zeros(0, dtype=np.int64)
    else:
        _, dense_axis, group, dense_groups = best
    is_dense = np.isin(group, dense_groups)
    entries: list[str] = []
    if dense_groups.size:
        members = np.flatnonzero(is_dense)
        rank = np.searchsorted(dense_groups, group[members])
        table = np.full((dense_groups.size, sizes[dense_axis]), "0", dtype=object)
        table[rank, coords[members, dense_axis]] = numbers[members]
        first = members[np.unique(rank, return_index=True)[1]]  # one member of each dense group, in group order
        for instance, row in zip(_instances(prefix, coords[first], axes, {**stars, dense_axis: "-"}).tolist(),
                                 table.tolist(), strict=True):
            entries.append(f"<Entry><Instance>{instance}</Instance><{tag}>{' '.join(row)}</{tag}></Entry>")
    single = np.flatnonzero(~is_dense)
    for instance, number in zip(_instances(prefix, coords[single], axes, stars).tolist(),
                                numbers[single].tolist(), strict=True):
        entries.append(f"<Entry><Instance>{instance}</Instance><{tag}>{number}</{tag}></Entry>")
    return entries

