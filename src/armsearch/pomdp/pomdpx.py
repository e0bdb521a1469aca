"""APPL's POMDPX format: a writer for tabular models, flat or with one fully observed state factor.

POMDPX is the XML format of the APPL toolkit (SARSOP: Kurniawati, Hsu and Lee, RSS 2008). Its
factored form expresses a mixed observability MDP (MOMDP: Ong, Png, Hsu and Lee, "POMDPs for
robotic tasks with mixed observability", RSS 2009): a state s = (x, y) with x seen by the agent
and y hidden, transitions T(x', y' | x, y, a) = P(x' | x, y, a) P(y' | x, y, a), observations
O(z | a, x', y') and rewards R(a, x, y). APPL exploits the split to plan over beliefs on y alone.

Layout written here (element and attribute names from APPL's ``pomdpx.xsd`` and parser)::

    <pomdpx version="0.1" id=...>  <Discount>  <Variable> (StateVar vnamePrev/vnameCurr/fullyObs,
    ObsVar, ActionVar, RewardVar)  <InitialStateBelief>  <StateTransitionFunction>  <ObsFunction>
    <RewardFunction>

Every function is a ``<Parameter type="TBL">``. Flat files hold one ``<Entry>`` per nonzero
probability or reward (``<Instance>`` names the parent values then the variable's value). Factored
files are compact but exact, per action and table: ``*`` for each parent the table does not depend
on (``<Instance>snap-v * * pose_v</Instance>`` when the action alone sets x'), then ``identity``,
dense ``-`` rows or one entry per nonzero, whichever is shorter, never two entries for one cell (in
APPL's parser a later entry for a cell replaces an earlier one within a table, and separate reward
tables add up; we rely on neither). ``identity`` and ``-`` rows are only used where they stand for
at most twice as many values as they hold nonzeros, because APPL's parser stores every value they
imply, zeros included, before pruning: its work stays linear in the nonzeros. Values are named
with ``<ValueEnum>`` from the model's names, which must therefore be whitespace-free tokens.
Initial beliefs are one dense ``-`` row per state variable.

:func:`read_pomdpx` reads that subset back, plus the shorthands of hand-written files (``*`` and
``-`` in instances, ``identity`` and ``uniform`` tables, ``NumValues``), for one state variable or
one observed and one hidden state variable.

The code is split by idea: :mod:`~armsearch.pomdp.pomdpx_factors` (state factors and the checks a
factored model must pass), :mod:`~armsearch.pomdp.pomdpx_write` (the writer),
:mod:`~armsearch.pomdp.pomdpx_compact` (compact factored tables), :mod:`~armsearch.pomdp.pomdpx_tables`
(a parsed document's variables and tables), :mod:`~armsearch.pomdp.pomdpx_read` (the reader) and
:mod:`~armsearch.pomdp.xmlsource` (XML with element lines). This module gathers their public names.
"""

from __future__ import annotations

from armsearch.pomdp.pomdpx_factors import StateFactors, check_observed_factor, factor_transitions
from armsearch.pomdp.pomdpx_read import read_pomdpx, read_pomdpx_factored
from armsearch.pomdp.pomdpx_write import ACTION_VAR, OBS_VAR, REWARD_VAR, STATE_VAR, format_pomdpx, write_pomdpx
from armsearch.pomdp.xmlsource import parse_xml_lines

__all__ = [
    "ACTION_VAR",
    "OBS_VAR",
    "REWARD_VAR",
    "STATE_VAR",
    "StateFactors",
    "check_observed_factor",
    "factor_transitions",
    "format_pomdpx",
    "parse_xml_lines",
    "read_pomdpx",
    "read_pomdpx_factored",
    "write_pomdpx",
]
