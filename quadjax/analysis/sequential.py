"""Sequential decisions of a success probability against a level, valid under repeated looks.

Seeds are added to a point in rounds, and after each round (a *look*) its success probability p
is decided against a level: ``holds`` (p >= level), ``fails`` (p < level) or, not yet,
``undecided``. Re-checking a fixed-n interval after every round would spend the error rate once
per look. Here look j of a point uses the Clopper-Pearson interval at confidence
$1 - \\alpha_j$ with the error spent across looks,

$$\\alpha_j = \\alpha\\,\\frac{6}{\\pi^2 j^2},\\qquad \\sum_{j\\ge1}\\alpha_j = \\alpha,$$

so that, for each point and level, the probability of *any* wrong decision (``holds`` while
p < level, or ``fails`` while p >= level), over all looks whatever their number, is at most
$\\alpha = 1 - $ ``confidence``: a wrong decision needs p outside the interval of some look j,
which has probability at most $\\alpha_j$ (the union bound). This holds when the sample size of
look j is fixed before the data are seen, as in refinement rounds (``n_seeds`` at look 1, then
``round_seeds`` more a round, up to ``max_seeds``) and in adaptive maps (each look doubles the
seeds, up to ``max_seeds``); a point stops being looked at once decided, and which points are
looked at may depend on anything.
``tests/analysis/test_sequential.py`` checks the guarantee on Bernoulli draws of known p.
"""

from __future__ import annotations

import math

import numpy as np


def look_confidence(confidence: float, look) -> np.ndarray:
    """The confidence of look ``look`` (1, 2, ...): $1 - (1 - c)\\,6 / (\\pi^2 j^2)$."""
    look = np.asarray(look, float)
    if np.any(look < 1):
        raise ValueError("looks are numbered from 1")
    return 1.0 - (1.0 - confidence) * 6.0 / (math.pi**2 * look**2)


def refinement_looks(n, n_seeds: int, round_seeds: int) -> np.ndarray:
    """The look a point of a refinement is at after ``n`` seeds: 1 after the base ``n_seeds``,
    one more for each round (the last round may add fewer than ``round_seeds``, up to the cap)."""
    extra = np.maximum(np.asarray(n) - n_seeds, 0)
    return 1 + -(-extra // round_seeds)


def doubling_looks(n, n_seeds: int) -> np.ndarray:
    """The look a point of an adaptive map is at after ``n`` seeds: each look doubles its seeds
    (``n_seeds``, 2 ``n_seeds``, 4 ``n_seeds``, ..., the last one up to the cap)."""
    ratio = np.maximum(np.asarray(n, float) / n_seeds, 1.0)
    return 1 + np.ceil(np.log2(ratio) - 1e-9).astype(int)


def sequential_labels(successes, n, look, level: float, confidence: float) -> np.ndarray:
    """``holds`` / ``fails`` / ``undecided`` of each point at its look (elementwise)."""
    from .cells import clopper_pearson, label_cells

    successes, n, look = np.broadcast_arrays(successes, n, look)
    per_look = look_confidence(confidence, look)
    low, high = np.empty(n.shape), np.empty(n.shape)
    for c in np.unique(per_look):  # clopper_pearson takes one confidence at a time
        mask = per_look == c
        low[mask], high[mask] = clopper_pearson(successes[mask], n[mask], float(c))
    return label_cells(low, high, level)
