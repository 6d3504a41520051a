"""Why the certificate's sampled level set is empty at Θ = 0.25 and Θ ≥ 32 (docs/separation.md).

    python studies/level_set_rounding.py [--out results/numerics/level_set_rounding.csv]

At the paper's design for each Θ, the equilibrium and its Jacobian J as the certificate finds
them (RK4 2.5 ms, 64-bit), N = the certificate's contracting periods and S its Lyapunov matrix
of J^N. On 64 directions of each of the smallest plant radii the level-set check tries, the
largest ratio V(F^N(x* + δ) - x*) / V(δ) of the loop (the check passes below 1) beside that of
the linear map J^N; and V(F^N(x*) - x*) / c, the map's own drift from x* over N periods (c the
level), with the largest entry of x*.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "results" / "numerics" / "level_set_rounding.csv"
    )
    parser.add_argument("--theta", type=float, nargs="*", default=[0.25, 4.0, 32.0])
    args = parser.parse_args(argv)

    import jax
    import pandas as pd

    import quadjax
    from quadjax.engine.certificates import PLANT_RADII, certificate_spec
    from quadjax.engine.kernel import stacked_params
    from quadjax.simulation import floquet

    quadjax.configure(x64=True, compilation_cache=True)
    rows = []
    for theta in args.theta:
        study = quadjax.load_study({"name": "level_sets", "n_seeds": 1, "pilot": False,
                                    "axes": {"observer.theta": [theta]}})  # fmt: skip
        spec = certificate_spec(study.variant_spec(0))
        params = stacked_params(study)
        found = jax.device_get(floquet.linearise_batch(params, spec, 1000))
        point = jax.tree.map(lambda leaf: leaf[0], params)
        state = jax.tree.map(lambda leaf: leaf[0], found.state)
        J = np.asarray(found.jacobian[0])
        x = np.asarray(floquet.flatten_state(state))
        n = floquet.contracting_periods(J)
        M = np.linalg.matrix_power(J, n)
        S = floquet.lyapunov_matrix(M)
        plant = floquet.plant_block(state)
        largest = np.linalg.eigvalsh(S[np.ix_(plant, plant)])[-1]
        unit = np.random.default_rng(0).standard_normal((64, len(x)))
        unit /= np.linalg.norm(unit, axis=1, keepdims=True)
        along = np.linalg.solve(np.linalg.cholesky(S).T, unit.T).T

        def mapped(rows_, point=point, spec=spec, state=state, n=n):
            return np.asarray(floquet.map_rows(rows_, point, spec, state, n))

        def quadratic(v, S=S):
            return np.einsum("ni,ij,nj->n", v, S, v)

        drift = quadratic(mapped(np.repeat(x[None], len(along), 0)) - x).max()
        for radius in PLANT_RADII[:8]:
            level = radius**2 * largest
            delta = np.sqrt(level) * along
            ratio = quadratic(mapped(x + delta) - x) / quadratic(delta)
            linear = quadratic(delta @ M.T) / quadratic(delta)
            rows.append({"observer.theta": theta, "periods": n, "plant_radius": radius,
                         "level": level, "max_ratio": float(np.max(ratio)),
                         "max_ratio_linear": float(np.max(linear)),
                         "drift_over_level": float(drift / level),
                         "largest_entry": float(np.abs(x).max())})  # fmt: skip
    frame = pd.DataFrame(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(args.out, index=False)
    print(frame.to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
