"""Cheaper Runge-Kutta methods against the reference on the same seeds: why Heun is opt-in.

    python studies/method_check.py [--seeds 256] [--bench-seeds 1024]
        [--out results/numerics/methods]

Two studies, each swept at the reference (RK4 2.5 ms, 64-bit) and at RK4 and Heun at 10 ms in
32 bits, the pilot off: ``configs/separation_region.yaml`` with ``--seeds`` seeds a point (the
paper's 15 s horizon, its criterion read over the last 5 s), and the benchmark's one-point
study of the paper's scenario at Theta = 2 (10 s, the criterion over the last 5 s) with
``--bench-seeds`` seeds. Writes ``OUT/points.csv`` (one row per point and setting: both
success rates, the paired flips, the extra divergences, and the paired relative shift of each
metric the criterion reads, median and 95th percentile, as the pilot measures it) and
``OUT/methods.md`` (per study and setting: flips, the pooled shifts and the largest median
shift at a point), and prints the latter.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "studies"))

SETTINGS = (("rk4", 0.01, 32), ("heun", 0.01, 32))
REFERENCE = ("rk4", 0.0025, 64)


def studies(seeds: int, bench_seeds: int) -> dict:
    import yaml
    from benchmark.startup import study_text

    region = yaml.safe_load((ROOT / "configs" / "separation_region.yaml").read_text())
    region.update(base=str(ROOT / "configs" / "paper.yaml"), n_seeds=seeds)
    bench = yaml.safe_load(
        study_text("bench", bench_seeds, 10.0, base=ROOT / "configs" / "paper.yaml")
    )
    return {"separation_region": region, "paper_10s": bench}


def run(doc: dict, setting, out: Path):
    import quadjax

    solver, dt, bits = setting
    scenario = {**doc.get("scenario", {}), "sim.solver": solver, "sim.dt": dt,
                "sim.precision": bits}  # fmt: skip
    return quadjax.sweep({**doc, "scenario": scenario, "pilot": False}, out=out, force=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--bench-seeds", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "numerics" / "methods")
    args = parser.parse_args(argv)

    import pandas as pd
    from numerics_check import _points

    import quadjax

    quadjax.configure(compilation_cache=True)
    frames = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, doc in studies(args.seeds, args.bench_seeds).items():
            run(doc, REFERENCE, tmp / "ref" / name)
            for setting in SETTINGS:
                label = f"{setting[0]}_{setting[1] * 1e3:g}ms_{setting[2]}"
                run(doc, setting, tmp / label / name)
                frame = _points(name, tmp / label, tmp / "ref")
                frames.append(frame.assign(setting=label))
    frame = pd.concat(frames, ignore_index=True)
    shifts = [c for c in frame.columns if c.endswith("_shifts")]
    args.out.mkdir(parents=True, exist_ok=True)
    frame.drop(columns=shifts).to_csv(args.out / "points.csv", index=False)
    lines = ["# Cheaper methods against the reference", "",
             "`python studies/method_check.py "
             f"--seeds {args.seeds} --bench-seeds {args.bench_seeds}`: each study at RK4 2.5 ms "
             "64-bit (the reference) and at each setting below on the same seeds, the pilot off; "
             "paired relative shifts of the criterion's metrics as the pilot measures them (its "
             "tolerance: median 1 %, 95th percentile 5 %, pooled over its pairs).", "",
             "| study | setting | pairs | flips (ref only + new only) | extra divergences | "
             "position_rms_window shift: median, 95th pct (pooled) | its largest median at a "
             "point | peak_tilt shift: median, 95th pct |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (study, setting), group in frame.groupby(["study", "setting"], sort=False):
        cells = []
        for metric in ("position_rms_window", "peak_tilt"):
            pooled = np.concatenate(list(group[f"{metric}_shifts"]))
            pooled = pooled[np.isfinite(pooled)]
            cells.append(f"{np.median(pooled):.2%}, {np.quantile(pooled, 0.95):.2%}")
        worst = group["position_rms_window_shift_median"].max()
        lines.append(
            f"| {study} | {setting} | {int(group['n'].sum())} | {int(group['ref_only'].sum())} + "
            f"{int(group['new_only'].sum())} | {int(group['extra_divergences'].sum())} | "
            f"{cells[0]} | {worst:.2%} | {cells[1]} |"
        )
    (args.out / "methods.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
