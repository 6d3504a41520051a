"""The shipped studies at their piloted step and precision against the reference (RK4 2.5 ms,
64-bit) on the same seeds, and against the figures they replace.

    python studies/run_studies.py --out NEW                       # the defaults: piloted
    python studies/run_studies.py --out REF --set sim.dt=0.0025 --set sim.precision=64 --sweep-only
    (a fixed step fixes the method: REF runs RK4, the base scenario's)
    python studies/numerics_check.py --new NEW --reference REF [--replaced REV]
        [--extra NEW2 REF2 ...] [--out results/numerics]

Writes ``OUT/points.csv`` (one row per grid point: both success rates, the paired flips, the
divergences, the reference's Clopper-Pearson interval, and the shipped rate of commit REV with
its interval; ``--extra`` adds the points of more paired runs, such as a study rerun with more
seeds, to the totals) and ``OUT/numerics.md`` (the totals, overall and at the points near the boundary,
reference rate in [0.1, 0.9]), and prints the latter.
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BOUNDARY = (0.1, 0.9)


def _points(name: str, new_dir: Path, ref_dir: Path):
    import json

    import pandas as pd

    import quadjax
    from quadjax.analysis.cells import clopper_pearson, grid_dims
    from quadjax.config.study import DEFAULT_SOLVER

    new, ref = quadjax.open_results(new_dir / name), quadjax.open_results(ref_dir / name)
    ok_new, ok_ref = quadjax.success(new), quadjax.success(ref)
    dims = grid_dims(new)
    numerics = json.loads(new.attrs["numerics"])
    div_new, div_ref = new["diverged"].astype(bool), ref["diverged"].astype(bool)
    n = ok_ref.sizes["seed"]
    frame = pd.DataFrame({
        "rate_reference": ok_ref.mean("seed").values.ravel(),
        "rate_new": ok_new.mean("seed").values.ravel(),
        "ref_only": (ok_ref & ~ok_new).sum("seed").values.ravel(),
        "new_only": (~ok_ref & ok_new).sum("seed").values.ravel(),
        "diverged_reference": div_ref.sum("seed").values.ravel(),
        "diverged_new": div_new.sum("seed").values.ravel(),
        "extra_divergences": (div_new & ~div_ref).sum("seed").values.ravel(),
    })  # fmt: skip
    coords = np.meshgrid(*(new[d].values for d in dims), indexing="ij")
    for d, values in zip(dims, coords, strict=True):
        frame.insert(len(frame.columns) - 7, d, values.ravel())
    label = new["variant"].values if "variant" in dims else None
    frame.insert(0, "study", name)
    frame["n"] = n
    frame["in_totals"] = True
    frame["dt_ms"] = [
        numerics[str(v) if label is not None else "base"]["dt"] * 1e3
        for v in (frame["variant"] if label is not None else ["base"] * len(frame))
    ]
    frame["precision"] = [
        numerics[str(v) if label is not None else "base"]["precision"]
        for v in (frame["variant"] if label is not None else ["base"] * len(frame))
    ]
    frame["solver"] = [
        numerics[str(v) if label is not None else "base"].get("solver", DEFAULT_SOLVER)
        for v in (frame["variant"] if label is not None else ["base"] * len(frame))
    ]
    low, high = clopper_pearson(np.round(frame["rate_reference"] * n), n)
    frame["ci_low_reference"], frame["ci_high_reference"] = low, high
    for metric, shifts in _metric_shifts(new, ref).items():
        per_point = shifts.reshape(len(frame), -1)
        frame[f"{metric}_shifts"] = list(per_point)  # kept for the totals, not written
        with warnings.catch_warnings():  # a point where every trajectory diverged: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            frame[f"{metric}_shift_median"] = np.nanmedian(per_point, axis=1)
            frame[f"{metric}_shift_q95"] = np.nanquantile(per_point, 0.95, axis=1)
    return frame


def _metric_shifts(new, ref) -> dict:
    """Per metric the pilot judges, the paired relative shift |m_new - m_ref| / max(|m_ref|,
    floor) of every trajectory, shaped (points, seeds) in the dataset's order (NaN where either
    is not finite), as :func:`quadjax.engine.pilot.compare` measures it."""
    from quadjax.engine.pilot import METRIC_FLOORS

    dims = [d for d in new["diverged"].dims if d != "seed"] + ["seed"]
    out = {}
    for metric, floor in METRIC_FLOORS.items():
        r = ref[metric].transpose(*dims).values.astype(float)
        k = new[metric].transpose(*dims).values.astype(float)
        shift = np.abs(k - r) / np.maximum(np.abs(r), floor)
        shift[~(np.isfinite(r) & np.isfinite(k))] = np.nan
        out[metric] = shift.reshape(-1, shift.shape[-1])
    return out


def _replaced(name: str, rev: str, frame):
    """The shipped rate of commit ``rev`` at each point, with its Clopper-Pearson interval."""
    import pandas as pd

    from quadjax.analysis.cells import clopper_pearson

    text = subprocess.run(["git", "show", f"{rev}:results/{name}/summary.csv"], cwd=ROOT,
                          capture_output=True, text=True, check=True).stdout  # fmt: skip
    old = pd.read_csv(io.StringIO(text))
    keys = [c for c in old.columns if c in frame.columns and c not in ("n",)]
    keys = [c for c in keys if not c.startswith("rate")]
    merged = frame.merge(old[[*keys, "n", "success_rate"]].rename(
        columns={"n": "n_replaced", "success_rate": "rate_replaced"}), on=keys, how="left")  # fmt: skip
    k = np.round(merged["rate_replaced"] * merged["n_replaced"])
    low, high = clopper_pearson(k, merged["n_replaced"])
    merged["ci_low_replaced"], merged["ci_high_replaced"] = low, high
    merged["inside_replaced_interval"] = (merged["rate_new"] >= low - 1e-12) & (
        merged["rate_new"] <= high + 1e-12
    )
    return merged


def summary(everything) -> list[str]:
    frame = everything[everything["in_totals"].astype(bool)]
    pairs = int((frame["n"]).sum())
    flips = int((frame["ref_only"] + frame["new_only"]).sum())
    shift = (frame["new_only"] - frame["ref_only"]).sum() / pairs
    near = frame[
        (frame["rate_reference"] >= BOUNDARY[0]) & (frame["rate_reference"] <= BOUNDARY[1])
    ]
    near_pairs = int(near["n"].sum())
    near_flips = int((near["ref_only"] + near["new_only"]).sum())
    point_shift = (frame["rate_new"] - frame["rate_reference"]).abs()
    big = frame[frame["n"] >= 100]
    if len(big):
        big_shift = (big["rate_new"] - big["rate_reference"]).abs()
        largest_big = f"{big_shift.max():.3f} at {len(big)} points of 100 seeds or more"
    else:
        largest_big = "no point has 100 seeds"
    lines = [
        "| | pairs | flips | flip rate | success-rate shift | largest point shift | extra divergences |",
        "|---|---|---|---|---|---|---|",
        f"| every point | {pairs} | {flips} | {flips / pairs:.2%} | {shift:+.2%} | "
        f"{point_shift.max():.3f} | {int(frame['extra_divergences'].sum())} |",
        f"| near the boundary (reference rate in [0.1, 0.9]: {len(near)} points) | {near_pairs} | "
        f"{near_flips} | {near_flips / max(near_pairs, 1):.2%} | "
        f"{(near['new_only'] - near['ref_only']).sum() / max(near_pairs, 1):+.2%} | "
        f"{(near['rate_new'] - near['rate_reference']).abs().max():.3f} | "
        f"{int(near['extra_divergences'].sum())} |",
    ]
    lines += ["", "The metrics the success criterion reads, paired relative shift over the same "
              "pairs (the pilot's measure and floors; its tolerance: median 1 %, 95th percentile "
              "5 %):", "", "| metric | median, every pair | 95th pct, every pair | median, near "
              "the boundary | 95th pct, near the boundary |", "|---|---|---|---|---|"]  # fmt: skip
    for column in [c for c in frame.columns if c.endswith("_shifts")]:
        cells = []
        for points in (frame, near):
            shifts = np.concatenate([*points[column], []])
            shifts = shifts[np.isfinite(shifts)]
            cells += [f"{np.median(shifts):.2%}", f"{np.quantile(shifts, 0.95):.2%}"] if len(
                shifts) else ["n/a", "n/a"]  # fmt: skip
        lines.append(f"| {column[: -len('_shifts')]} | " + " | ".join(cells) + " |")
    lines += ["", f"Largest success-rate shift at a point: {largest_big}. The totals count a study "
              "rerun with more seeds (`--extra`) in place of its shipped run, whose seeds it "
              "contains."]  # fmt: skip
    per_study = everything.groupby("study", sort=False).agg(
        points=("n", "size"), pairs=("n", "sum"), ref_only=("ref_only", "sum"),
        new_only=("new_only", "sum"), extra=("extra_divergences", "sum"),
        dt_ms=("dt_ms", lambda v: ", ".join(f"{x:g}" for x in sorted(set(v)))),
        precision=("precision", lambda v: ", ".join(str(x) for x in sorted(set(v)))),
        solver=("solver", lambda v: ", ".join(sorted(set(v)))),
    )  # fmt: skip
    lines += ["", "| study | method | step (ms) | bits | points | pairs | flips (ref only + new "
              "only) | extra divergences |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {name} | {r.solver} | {r.dt_ms} | {r.precision} | {r.points} | {r.pairs} | "
              f"{r.ref_only} + {r.new_only} | {r.extra} |" for name, r in per_study.iterrows()]  # fmt: skip
    frame = everything
    if "inside_replaced_interval" in frame:
        known = frame["rate_replaced"].notna()
        inside = frame["inside_replaced_interval"].astype("boolean").fillna(True).astype(bool)
        outside = frame[known & ~inside]
        lines += ["", f"Shipped rates replaced: {int(known.sum())} points; the new rate lies inside "
                  f"the 95 % Clopper-Pearson interval of the one it replaces at "
                  f"{int(known.sum()) - len(outside)} of them."]  # fmt: skip
        for _, row in outside.iterrows():
            where = ", ".join(
                f"{k} = {v:g}"
                for k, v in row.items()
                if "." in str(k) and isinstance(v, float) and v == v
            )
            lines.append(
                f"- outside: {row['study']} at {where}: {row['rate_new']:.3f} against "
                f"{row['rate_replaced']:.3f} replaced ({row['ci_low_replaced']:.3f}–"
                f"{row['ci_high_replaced']:.3f}); the reference on the same seeds: "
                f"{row['rate_reference']:.3f}"
            )
    return lines


def main(argv=None):
    import pandas as pd

    import quadjax

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--new", type=Path, required=True)
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument(
        "--replaced", metavar="REV", help="the commit whose shipped rates are replaced"
    )
    parser.add_argument(
        "--extra",
        nargs=2,
        type=Path,
        action="append",
        default=[],
        metavar=("NEW", "REF"),
        help="more paired runs, counted in the totals",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "numerics")
    parser.add_argument("names", nargs="*")
    args = parser.parse_args(argv)
    quadjax.configure()
    names = args.names or sorted(
        p.name for p in args.reference.iterdir() if (p / "results.zarr").exists()
    )
    frames = []
    for name in names:
        frame = _points(name, args.new, args.reference)
        if args.replaced:
            frame = _replaced(name, args.replaced, frame)
        frames.append(frame)
    for new_dir, ref_dir in args.extra:
        for name in sorted(p.name for p in ref_dir.iterdir() if (p / "results.zarr").exists()):
            frame = _points(name, new_dir, ref_dir)
            frame["study"] = f"{name}, {frame['n'].iloc[0]} seeds"
            # its first seeds are the shipped run's: the totals count its pairs instead
            for shipped in frames:
                shipped.loc[shipped["study"] == name, "in_totals"] = False
            frames.append(frame)
    frame = pd.concat(frames, ignore_index=True)
    args.out.mkdir(parents=True, exist_ok=True)
    frame.drop(columns=[c for c in frame.columns if c.endswith("_shifts")]).to_csv(
        args.out / "points.csv", index=False
    )
    lines = ["# Piloted step and precision against the reference", "",
             f"`python studies/numerics_check.py --new NEW --reference REF"
             f"{' --replaced ' + args.replaced if args.replaced else ''}"
             f"{''.join(' --extra NEW REF' for _ in args.extra)}`: every shipped study at the "
             "step and precision its pilot chose (NEW) against RK4 2.5 ms 64-bit (REF) on the same "
             "seeds; one row per grid point in `points.csv`.", "", *summary(frame), ""]  # fmt: skip
    (args.out / "numerics.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
