"""APPL SARSOP's policy XML (``pomdpsol``'s output): alpha vectors tagged with an action.

Layout (APPL's ``AlphaPlanePoolSet::writeToFile``)::

    <?xml version="1.0" encoding="ISO-8859-1"?>
    <Policy version="0.1" type="value" model="NAME" ...>
    <AlphaVector vectorLength="|Y|" numObsValue="|X|" numVectors="K">
    <Vector action="a" obsValue="x">v_0 v_1 ... </Vector>
    ...
    </AlphaVector> </Policy>

A plain POMDP has ``numObsValue="1"`` and ``vectorLength`` states. For a mixed observability
model (states (x, y), x observed) each vector covers the hidden values y of one observed value x,
and APPL maximises only over the vectors of the current x. ``<SparseVector>`` (``<Entry>i v</Entry>``
children, absent entries 0) is read as well.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from armsearch.pomdp.errors import FormatError, ModelError
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.pomdp.pomdpx_factors import StateFactors
from armsearch.pomdp.xmlsource import parse_xml_lines

_HEADER = ('<?xml version="1.0" encoding="ISO-8859-1"?>\n'
           '<Policy version="0.1" type="value" model={model} '
           'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="policyx.xsd">\n'
           '<AlphaVector vectorLength="{length}" numObsValue="{n_obs}" numVectors="{count}">\n')
_FOOTER = "</AlphaVector> </Policy>\n"


def _vector_line(action: int, obs_value: int, values: np.ndarray) -> str:
    return f'<Vector action="{action}" obsValue="{obs_value}">{" ".join(map(repr, values.tolist()))} </Vector>'


def _latin1_attr(text: str) -> str:
    try:
        text.encode("latin-1")
    except UnicodeEncodeError:
        raise ModelError(f"model name {text!r} cannot be written in the policy file's ISO-8859-1 encoding; "
                         "use Latin-1 characters") from None
    return quoteattr(text)


def format_sarsop_policy(policy: AlphaVectorPolicy, model_name: str = "") -> str:
    """The SARSOP policy XML of a plain (fully hidden state) policy."""
    lines = [_vector_line(int(a), 0, alpha) for alpha, a in zip(policy.alphas, policy.actions, strict=True)]
    header = _HEADER.format(model=_latin1_attr(model_name), length=policy.n_states, n_obs=1, count=len(policy))
    return header + "\n".join(lines) + "\n" + _FOOTER


def write_sarsop_policy(policy: AlphaVectorPolicy, path: str | Path, model_name: str = "") -> None:
    """Write ``policy`` in APPL SARSOP's policy XML (``numObsValue="1"``), values exact to the bit."""
    if not np.all(np.isfinite(policy.alphas)):
        raise ModelError("the policy has non-finite alpha entries; SARSOP's format cannot hold them")
    Path(path).write_text(format_sarsop_policy(policy, model_name), encoding="latin-1")


def write_sarsop_policy_mixed(policy: AlphaVectorPolicy, path: str | Path, factors: StateFactors,
                              model_name: str = "") -> None:
    """Write a joint-state policy as a mixed observability SARSOP policy over ``factors``.

    Each joint vector gives one vector per observed value x: its entries on the states (x, y).
    This is exact on every belief that knows x (all that the MOMDP reaches).
    """
    if policy.n_states != factors.n_states:
        raise ModelError(f"the policy has {policy.n_states} states but the factors cover {factors.n_states}")
    if not np.all(np.isfinite(policy.alphas)):
        raise ModelError("the policy has non-finite alpha entries; SARSOP's format cannot hold them")
    joint = factors.joint()  # (|X|, |Y|)
    lines = [_vector_line(int(a), x, alpha[joint[x]])
             for x in range(joint.shape[0]) for alpha, a in zip(policy.alphas, policy.actions, strict=True)]
    header = _HEADER.format(model=_latin1_attr(model_name), length=joint.shape[1], n_obs=joint.shape[0],
                            count=len(lines))
    Path(path).write_text(header + "\n".join(lines) + "\n" + _FOOTER, encoding="latin-1")


# ---------------------------------------------------------------------------------------------- reading
def _int_attribute(element: ET.Element, name: str, source: str, line: int | None, minimum: int = 0) -> int:
    raw = element.get(name)
    if raw is None:
        raise FormatError(f"<{element.tag}> has no {name} attribute", source=source, line=line)
    try:
        value = int(raw.strip())
    except ValueError:
        raise FormatError(f"<{element.tag}> {name}={raw!r} is not an integer", source=source, line=line) from None
    if value < minimum:
        raise FormatError(f"<{element.tag}> {name}={value} must be at least {minimum}", source=source, line=line)
    return value


def _read(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """(alphas (K, L), actions (K,), obs values (K,), vectorLength L, numObsValue) from a policy file."""
    path = Path(path)
    source = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read the policy file ({exc.strerror})", source=source) from exc
    root, lines = parse_xml_lines(data, source)
    if root.tag != "Policy":
        raise FormatError(f"the root element is <{root.tag}>, expected SARSOP's <Policy>", source=source, line=1)
    if root.get("type", "value") != "value":
        raise FormatError(f"policy type {root.get('type')!r}: only type=\"value\" (alpha vectors) is supported",
                          source=source, line=lines.get(id(root)))
    block = root.find("AlphaVector")
    if block is None:
        raise FormatError("no <AlphaVector> element", source=source, line=lines.get(id(root)))
    block_line = lines.get(id(block))
    length = _int_attribute(block, "vectorLength", source, block_line, minimum=1)
    n_obs_values = _int_attribute(block, "numObsValue", source, block_line, minimum=1) \
        if block.get("numObsValue") is not None else 1
    alphas: list[np.ndarray] = []
    actions: list[int] = []
    obs_values: list[int] = []
    for k, vector in enumerate(block):
        line = lines.get(id(vector))
        if vector.tag not in ("Vector", "SparseVector"):
            raise FormatError(f"unexpected <{vector.tag}> inside <AlphaVector>", source=source, line=line)
        actions.append(_int_attribute(vector, "action", source, line))
        obs_value = _int_attribute(vector, "obsValue", source, line)
        if obs_value >= n_obs_values:
            raise FormatError(f"vector {k} has obsValue={obs_value} but numObsValue={n_obs_values}",
                              source=source, line=line)
        obs_values.append(obs_value)
        if vector.tag == "Vector":
            words = (vector.text or "").split()
            if len(words) != length:
                raise FormatError(f"vector {k} has {len(words)} entries but vectorLength={length}",
                                  source=source, line=line)
            try:
                alpha = np.array(words, dtype=float)
            except ValueError:
                bad = next(w for w in words if not _is_float(w))
                raise FormatError(f"vector {k}: entry {bad[:30]!r} is not a number", source=source,
                                  line=line) from None
        else:
            alpha = np.zeros(length)
            for entry in vector.findall("Entry"):
                parts = (entry.text or "").split()
                try:
                    index, value = int(parts[0]), float(parts[1])
                    if len(parts) != 2:
                        raise ValueError
                except (ValueError, IndexError):
                    raise FormatError(f"sparse vector {k}: <Entry>{entry.text}</Entry> is not 'index value'",
                                      source=source, line=lines.get(id(entry))) from None
                if not 0 <= index < length:
                    raise FormatError(f"sparse vector {k}: index {index} outside 0..{length - 1} (vectorLength)",
                                      source=source, line=lines.get(id(entry)))
                alpha[index] = value
        if not np.all(np.isfinite(alpha)):
            raise FormatError(f"vector {k} has a non-finite entry", source=source, line=line)
        alphas.append(alpha)
    if not alphas:
        raise FormatError("the policy has no vectors", source=source, line=block_line)
    declared = block.get("numVectors")
    if declared is not None and _int_attribute(block, "numVectors", source, block_line) != len(alphas):
        raise FormatError(f"numVectors={declared} but the file holds {len(alphas)} vectors: it is truncated or "
                          "was edited", source=source, line=block_line)
    return np.vstack(alphas), np.array(actions), np.array(obs_values), length, n_obs_values


def _is_float(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def read_sarsop_policy(path: str | Path) -> AlphaVectorPolicy:
    """Read a SARSOP policy of a plain POMDP (``numObsValue="1"``) as an :class:`AlphaVectorPolicy`."""
    alphas, actions, _, _, n_obs_values = _read(path)
    if n_obs_values != 1:
        raise FormatError(f"the policy is for a mixed observability model (numObsValue={n_obs_values}); read it "
                          "with read_sarsop_policy_mixed and the model's state factors", source=str(path))
    return AlphaVectorPolicy(alphas, actions)


def read_sarsop_policy_mixed(path: str | Path, factors: StateFactors) -> AlphaVectorPolicy:
    """Read a mixed observability SARSOP policy as a policy over the joint states of ``factors``.

    A vector with ``obsValue`` x is copied onto the joint states (x, y); on the states of every
    other x it holds a finite floor, the smallest entry of the file minus max(1, its range), so
    it never wins at a belief that knows x -- the only beliefs a MOMDP reaches, since x is
    observed. At beliefs spread over several x the joint policy's value means nothing. An x with
    no vector in the file gets the floor from every vector.
    """
    alphas, actions, obs_values, length, n_obs_values = _read(path)
    n_x, n_y = len(factors.observed_values), len(factors.hidden_values)
    if length != n_y or n_obs_values != n_x:
        raise FormatError(f"the policy has vectorLength={length}, numObsValue={n_obs_values}, but the factors have "
                          f"{n_y} hidden values ({factors.hidden_name!r}) and {n_x} observed values "
                          f"({factors.observed_name!r}): it was solved for another model", source=str(path))
    low, high = float(alphas.min()), float(alphas.max())
    floor = low - max(1.0, high - low)
    if not np.isfinite(floor):
        raise FormatError("the policy's values are too large to leave room for a finite floor", source=str(path))
    joint = np.full((len(alphas), factors.n_states), floor)
    x_of, y_of = factors.observed, factors.hidden
    for x in range(n_x):  # one vectorized copy per observed value
        rows = np.flatnonzero(obs_values == x)
        states = np.flatnonzero(x_of == x)
        joint[np.ix_(rows, states)] = alphas[np.ix_(rows, y_of[states])]
    return AlphaVectorPolicy(joint, actions)
