"""Martingale control variates: the luck of an episode, and the regression estimator that removes it.

Henderson and Glynn, "Approximating martingales for variance reduction in Markov process simulation"
(Math. Oper. Res. 27(2), 2002); Zinkevich, Bowling, Bard, Kan and Billings, "Optimal unbiased
estimators for evaluating agent performance" (AAAI 2006).

In a simulated search the truth is drawn from the prior and every observation from the detection
model, so given the history the next observation has exactly the predictive distribution
P(o | b_t, v_t) of the planner's own (exact Bayesian) belief b_t. For any feature phi of the belief,

    L_phi = sum_t [ phi(b_{t+1}) - sum_o P(o | b_t, v_t) phi(b_t^{v_t, o}) ]

is a sum of martingale differences, so E[L_phi] = 0 whatever the planner does (the search stops
within the budget, so optional stopping holds). A metric minus any fixed combination c . L therefore
keeps its expectation; when c . phi(b) approximates the metric still to come from b, it loses most of
its variance: L measures how lucky the observations were (an early positive, a run of misses) and the
estimator takes that luck out. Paired differences between planners gain the most, because after two
planners' paths part their luck is no longer shared.

Features (:data:`FEATURES`): phi(b) = (1, H(b), H(b)^2) while the search goes on and 0 once an
observation ends it (a zoom-1 positive, or the stop rule): a quadratic in the entropy, in bits, of
the snapshots to come. The coefficients c are fitted by least squares of the metric on L and
*cross-fitted*: episodes are split into folds by episode number, and each fold is adjusted with the
coefficients fitted on the other folds, so no adjusted value depends on its own noise and each keeps
the expectation of the plain one. With too few episodes to fit (fewer than ``MIN_FIT`` per fold's
training set) no controlled estimate is made.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from armsearch.pomdp.belief import entropy
from armsearch.search.detection import NOT_SEEN, SEEN
from armsearch.search.stopping import rule_stop
from armsearch.search.structured import SearchModel

#: What the luck of an episode is measured on (phi above), in this order.
FEATURES: tuple[str, ...] = ("going_on", "entropy_bits", "entropy_bits_squared")
#: Folds of the cross-fitting, and the fewest episodes a fold's coefficients are fitted on.
FOLDS = 5
MIN_FIT = 20


def _features(search: SearchModel, belief: np.ndarray, viewpoint: int, observation: int) -> np.ndarray:
    if rule_stop(search, belief, viewpoint, observation) is not None:
        return np.zeros(len(FEATURES))
    h = entropy(belief)
    return np.array([1.0, h, h * h])


def episode_luck(search: SearchModel, prior: np.ndarray, steps: Sequence[tuple[int, int] | tuple[int, int, float]]
                 ) -> tuple[float, ...]:
    """L_phi of the module docstring for one episode: ``steps`` are its (viewpoint, observation) pairs
    in order, observations as :data:`~armsearch.search.detection.SEEN` / ``NOT_SEEN``, each with the
    seconds the object drifted since the previous picture (a third entry; needed when it moves)."""
    belief = np.asarray(prior, dtype=float)
    luck = np.zeros(len(FEATURES))
    for step in steps:
        viewpoint, observation = int(step[0]), int(step[1])
        if len(step) > 2:
            belief = search.predict(belief, float(step[2]))  # type: ignore[misc]
        seen = search.likelihood(viewpoint, SEEN)
        joint = {SEEN: belief * seen, NOT_SEEN: belief * (1.0 - seen)}
        expected = np.zeros(len(FEATURES))
        actual = None
        for o, part in joint.items():
            p = float(part.sum())
            if p <= 0:
                continue
            phi = _features(search, part / p, viewpoint, o)
            expected += p * phi
            if o == observation:
                actual, belief = phi, part / p
        if actual is None:
            raise ValueError(f"episode_luck: observation {observation} at viewpoint {viewpoint} has "
                             "probability 0 under the belief; the steps are not an episode of this model")
        luck += actual - expected
    return tuple(float(x) for x in luck)


def controlled_values(values: np.ndarray, luck: np.ndarray, episodes: np.ndarray, folds: int = FOLDS
                      ) -> np.ndarray | None:
    """Each value minus its fitted luck, ``values[i] - c_k . luck[i]``, with c_k fitted (least squares
    with an intercept) on the episodes outside ``i``'s fold ``episodes[i] % folds``; None when a
    training set has fewer than ``MIN_FIT`` episodes or the luck is missing."""
    y = np.asarray(values, dtype=float)
    x = np.asarray(luck, dtype=float)
    if x.ndim != 2 or x.shape[0] != y.size or x.shape[1] == 0:
        return None
    fold = np.asarray(episodes, dtype=np.int64) % folds
    adjusted = y.copy()
    for k in range(folds):
        test, train = fold == k, fold != k
        if not test.any():
            continue
        if np.count_nonzero(train) < max(MIN_FIT, x.shape[1] + 2):
            return None
        design = np.column_stack([np.ones(np.count_nonzero(train)), x[train]])
        coef, *_ = np.linalg.lstsq(design, y[train], rcond=None)
        adjusted[test] = y[test] - x[test] @ coef[1:]
    return adjusted
