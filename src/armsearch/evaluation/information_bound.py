r"""An information-theoretic lower bound on the expected number of snapshots of any search.

No planner, however clever, can localize the object in fewer snapshots on average than the
information it needs divided by the most information one snapshot can deliver. The derivation,
with X the true hypothesis (placements + absent, drawn from the prior b0), Y_t in {O1, O2} the
t-th observation, T the (random) number of snapshots and D the final declaration:

1. **Information needed (Fano).** D is a function of the observations (and of the planner's own
   coins, independent of X), so by data processing I(X; Y^T) >= I(X; D) = H(X) - H(X | D). Let E
   be the event "D is wrong", P_e = P(E). Then

       H(X | D) <= H(E) + H(X | D, E) <= h(P_e) + (1 - P_e) log2 M + P_e log2 (N - 1)

   with h the binary entropy, N the number of hypotheses with positive prior and M the largest
   number of them one declaration can be right for: a declared block is right for every placement
   covering it (M = 1 for a one-block object: the classical Fano inequality), "absent" for one.
   Given a right declaration d, X is one of those <= M hypotheses; given a wrong one, X is one of
   the other <= N - 1. A search that is right with probability >= c has P_e <= 1 - c, and since
   the right-hand side increases in P_e up to P_e* = (N - 1) / (N - 1 + M) (where it equals
   log2(N - 1 + M)), the residual uncertainty it may keep is

       H_res(c) = h(e) + (1 - e) log2 M + e log2 (N - 1),   e = min(1 - c, P_e*).

2. **Information per snapshot (channel capacity).** Given the past y^{t-1} (and the planner's own
   coins) the snapshot v_t is fixed, and Y_t depends on X only through p_X = P(O1 | v_t, X) in
   {false_alarm + D[v_t, h]}. With beta the belief given the past, the information of that snapshot
   is the mutual information of a binary-output channel,

       I(X; Y_t | y^{t-1}) = h(sum_h beta(h) p_h) - sum_h beta(h) h(p_h).

   Write lo_v, hi_v for the smallest and largest P(O1 | v, h) over the hypotheses of positive
   prior (the belief never leaves them). h is concave, so on [lo_v, hi_v] it lies above its chord
   and sum_h beta(h) h(p_h) >= the chord at the mean m = sum beta p: the information is at most
   h(m) - chord(m), which is attained by putting all the mass on the two extreme detection
   probabilities. Hence one snapshot at v gives at most the capacity of the binary channel with
   crossover values lo_v and hi_v (input: "in the part of the view detected with hi_v or not"),

       C_v = max_{p in [0, 1]} h(p hi + (1 - p) lo) - p h(hi) - (1 - p) h(lo),

   the in-view mass p being the free input distribution. When every hypothesis out of view gives
   the false-alarm rate f and the view's best detection probability is q1 > f, this is
   C_v = max_p h(p q1 + (1 - p) f) - p h(q1) - (1 - p) h(f) over the belief mass p inside the view.
   The maximum is in closed form: with the chord slope s = (h(hi) - h(lo)) / (hi - lo) the optimum
   output probability solves h'(m) = log2((1 - m)/m) = s, i.e. m* = 1 / (1 + 2^s), and
   C_v = h(m*) - h(lo) - (m* - lo) s.
   Whatever view the planner picks, C = max_v C_v bounds the information of every snapshot
   (noiseless 1x1 looks, lo = 0 and hi = 1: C = 1 bit; a wider interval has a lower chord, so
   C_v grows with the spread of the view's detection probabilities).

3. **Adding up (a stopping time).** The event {T >= t} is decided by the past, so the chain rule
   gives I(X; Y^T) = sum_t E[1{T >= t} I(X; Y_t | Y^{t-1})] <= C sum_t P(T >= t) = C E[T]
   (pad the observations after T with a constant). Together:

       E[T] >= (H(b0) - H_res(c)) / C,

   clipped at 0; infinite when C = 0 but information is needed. It holds for every planner, stop
   rule and budget whose overall success probability is >= c, so compare a planner's mean
   snapshots with the bound at the success rate it achieved. It counts snapshots only (no travel),
   and it is loose where the best channel cannot be used at every step (the optimum needs the
   belief split between the extreme detection rates in the right proportion every time).

The argument needs a fixed true hypothesis: a drifting object's declaration is about where it is at
the end, not at the start, so :func:`information_bound` refuses a drifting scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from armsearch.pomdp.belief import entropy
from armsearch.pomdp.errors import ModelError
from armsearch.search.structured import SearchModel


def binary_entropy(p: float | np.ndarray) -> float | np.ndarray:
    """h(p) = -p log2 p - (1 - p) log2(1 - p) in bits, elementwise, h(0) = h(1) = 0."""
    x = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    y = 1.0 - x
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -np.where(x > 0, x * np.log2(x), 0.0) - np.where(y > 0, y * np.log2(y), 0.0)
    return float(out) if out.ndim == 0 else out


def binary_channel_capacity(low: float | np.ndarray, high: float | np.ndarray) -> float | np.ndarray:
    """Capacity in bits of the binary channel with P(Y=1 | X=0) = ``low`` and P(Y=1 | X=1) = ``high``.

    Closed form of max_p h(p high + (1-p) low) - p h(high) - (1-p) h(low), elementwise; symmetric in
    its arguments; 0 when they are equal.
    """
    a = np.asarray(low, dtype=float)
    b = np.asarray(high, dtype=float)
    a, b = np.minimum(a, b), np.maximum(a, b)
    if np.any((a < 0) | (b > 1)):
        raise ModelError("channel probabilities must lie in [0, 1]")
    width = b - a
    informative = width > 1e-15
    w = np.where(informative, width, 1.0)
    slope = (binary_entropy(b) - binary_entropy(a)) / w
    with np.errstate(over="ignore"):
        m = 1.0 / (1.0 + np.exp2(slope))
    capacity = np.where(informative, binary_entropy(m) - binary_entropy(a) - (m - a) * slope, 0.0)
    capacity = np.maximum(capacity, 0.0)
    return float(capacity) if capacity.ndim == 0 else capacity


def view_capacities(search: SearchModel) -> np.ndarray:
    """C_v in bits for every viewpoint: the capacity between its extreme detection probabilities over
    the hypotheses of positive prior, shape (V,)."""
    support = np.flatnonzero(search.prior > 0)
    excess = search.seen_excess[:, support]
    f = search.detection.false_alarm
    # sparse min / max count the implicit zeros, i.e. the hypotheses out of view at the false-alarm rate
    low = f + np.asarray(excess.min(axis=1).todense()).ravel()
    high = f + np.asarray(excess.max(axis=1).todense()).ravel()
    return np.asarray(binary_channel_capacity(np.clip(low, 0, 1), np.clip(high, 0, 1)), dtype=float)


def residual_entropy(n_hypotheses: int, max_correct: int, error: float) -> float:
    """The Fano bound H_res on H(X | D) for an error probability at most ``error`` (see the module)."""
    if not 0.0 <= error <= 1.0:
        raise ModelError(f"an error probability must lie in [0, 1], got {error}")
    if n_hypotheses <= 1:
        return 0.0
    m = max(1, int(max_correct))
    e = min(error, (n_hypotheses - 1) / (n_hypotheses - 1 + m))
    return float(binary_entropy(e)) + (1.0 - e) * math.log2(m) + e * math.log2(n_hypotheses - 1)


def max_correct_hypotheses(search: SearchModel) -> int:
    """M: the most hypotheses of positive prior a single declaration (a block, or absent) is right for."""
    n_p = search.placements.n_placements
    positive = search.prior[:n_p] > 0
    membership = search.placements.membership  # (P, N)
    per_block = np.asarray(membership.T @ positive.astype(float)).ravel()
    return max(1, round(float(per_block.max()))) if per_block.size else 1


@dataclass(frozen=True)
class InformationBound:
    """The pieces of ``E[snapshots] >= (H(b0) - H_res(c)) / C``."""

    confidence: float
    prior_entropy_bits: float
    residual_bits: float
    capacity_bits: float
    best_viewpoint: int
    hypotheses: int
    max_correct: int
    snapshots: float

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


def information_bound(search: SearchModel, confidence: float) -> InformationBound:
    """The lower bound on expected snapshots of any search right with probability >= ``confidence``."""
    if not 0.0 <= confidence <= 1.0:
        raise ModelError(f"confidence (the required probability of a right declaration) must lie in [0, 1], "
                         f"got {confidence}")
    if not search.is_static:
        raise ModelError(f"{search.name}: the information bound assumes a static object; this one drifts")
    n = int(np.count_nonzero(search.prior > 0))
    m = max_correct_hypotheses(search)
    h0 = entropy(search.prior)
    residual = residual_entropy(n, m, 1.0 - confidence)
    capacities = view_capacities(search)
    best = int(np.argmax(capacities)) if capacities.size else -1
    capacity = float(capacities[best]) if capacities.size else 0.0
    needed = max(0.0, h0 - residual)
    if needed <= 1e-12:
        snapshots = 0.0
    elif capacity <= 0.0:
        snapshots = math.inf
    else:
        snapshots = needed / capacity
    return InformationBound(confidence, h0, residual, capacity, best, n, m, snapshots)


def information_lower_bound(search: SearchModel, confidence: float) -> float:
    """E[snapshots] >= (H(b0) - H_res(confidence)) / C for every planner right with that probability."""
    return information_bound(search, confidence).snapshots
