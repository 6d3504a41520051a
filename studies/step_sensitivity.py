"""A tuned scenario's metrics against the step: does its cost rest on the discretisation?

    python studies/step_sensitivity.py SCENARIO.yaml [...] [--dt 0.0025 0.00125 0.000625]
        [--seeds 64] [--out results/tune_paper/step_sensitivity.csv]

Each scenario file (a tuned.yaml, say) is swept over the same 64 seeds at each step, RK4 in 64
bits, with the largest h|lambda| of its fast modes against RK4's stability limit
(quadjax.engine.pilot.design_modes): a loop whose reaching mode leaves the stability region at
a step may still give that step's statistics, and this says whether it does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="+", type=Path)
    parser.add_argument("--dt", type=float, nargs="+", default=[0.0025, 0.00125, 0.000625])
    parser.add_argument("--seeds", type=int, default=64)
    parser.add_argument(
        "--out", type=Path, default=ROOT / "results" / "tune_paper" / "step_sensitivity.csv"
    )
    args = parser.parse_args(argv)

    import pandas as pd

    import quadjax
    from quadjax.engine.pilot import design_modes

    quadjax.configure(x64=True, compilation_cache=True)
    rows = []
    for path in args.scenarios:
        for dt in args.dt:
            scenario = quadjax.load_scenario(path, overrides=[f"sim.dt={dt}", "sim.precision=64"])
            spec = scenario.spec()
            modes = design_modes(spec, scenario.params(array=np.asarray))
            worst = max(
                modes,
                key=lambda name: (
                    dt * abs(modes[name]) / spec.solver.tableau.stability_limit(modes[name])
                ),
            )
            rate = modes[worst]
            study = {"name": "step_sensitivity", "base": str(path.resolve()), "n_seeds": args.seeds,
                     "seed": 0, "pilot": False, "scenario": {"sim.dt": dt, "sim.precision": 64},
                     "axes": {"sensor.noise_std": [scenario.sensor.noise_std]}}  # fmt: skip
            ds = quadjax.sweep(study)
            rows.append({"scenario": str(path), "dt": dt, "fastest_mode": worst,
                         "h_lambda": dt * abs(rate),
                         "stability_limit": spec.solver.tableau.stability_limit(rate),
                         "ise_position_mean": float(np.mean(ds["ise_position"].values)),
                         "position_rms_window_median": float(np.median(ds["position_rms_window"].values)),
                         "diverged": int(ds["diverged"].values.sum())})  # fmt: skip
            print(rows[-1], flush=True)
    frame = pd.DataFrame(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(args.out, index=False)
    print(frame.to_string(index=False, float_format=lambda v: f"{v:.6g}"))


if __name__ == "__main__":
    main()
