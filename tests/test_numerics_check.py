"""studies/numerics_check.py's totals, on a table whose counts are worked out by hand."""

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "studies"))
import numerics_check  # noqa: E402


def test_the_totals_count_pairs_flips_and_the_points_near_the_boundary():
    # three points: one near the boundary (reference rate 0.5), one of 100 seeds
    frame = pd.DataFrame({
        "study": ["a", "a", "b"], "n": [10, 10, 100], "in_totals": [True, True, True],
        "rate_reference": [0.5, 1.0, 0.05], "rate_new": [0.6, 1.0, 0.07],
        "ref_only": [1, 0, 0], "new_only": [2, 0, 2], "extra_divergences": [0, 1, 0],
        "dt_ms": [10.0, 10.0, 5.0], "precision": [32, 32, 64],
        "solver": ["heun", "rk4", "rk4"],
        # each point's paired relative shifts of a metric (two pairs each, for the quantiles)
        "position_rms_window_shifts": [np.array([0.0, 0.1]), np.array([0.02, 0.02]),
                                       np.array([0.0, 0.04])],
    })  # fmt: skip
    lines = numerics_check.summary(frame)
    # 120 pairs, 5 flips; shift (4 gained - 1 lost) / 120; largest point shift 0.1
    assert lines[2] == "| every point | 120 | 5 | 4.17% | +2.50% | 0.100 | 1 |"
    # near the boundary: the first point alone, 3 flips of 10, (2 - 1) / 10
    assert lines[3] == (
        "| near the boundary (reference rate in [0.1, 0.9]: 1 points) | 10 | 3 | 30.00% | "
        "+10.00% | 0.100 | 0 |"
    )
    # pooled: median of (0, 0, .02, .02, .04, .1) = .02, its 95th percentile .04 + .75 x .06;
    # near the boundary (the first point): .05 and .095
    assert "| position_rms_window | 2.00% | 8.50% | 5.00% | 9.50% |" in lines
    (largest,) = [line for line in lines if line.startswith("Largest")]
    assert "0.020 at 1 points of 100 seeds or more" in largest
    assert "| a | heun, rk4 | 10 | 32 | 2 | 20 | 1 + 2 | 1 |" in lines
    assert "| b | rk4 | 5 | 64 | 1 | 100 | 0 + 2 | 0 |" in lines
    # a study rerun with more seeds (--extra) replaces its shipped run in the totals
    extra = frame.assign(in_totals=[False, False, True])
    assert (
        numerics_check.summary(extra)[2] == "| every point | 100 | 2 | 2.00% | +2.00% | 0.020 | 0 |"
    )
