"""The pilot compiled with its own XLA options chooses what the shipped pilots chose.

    python studies/pilot_options_check.py [NAME ...] [--out results/numerics/pilot_options]

The pilot's programs compile with :data:`quadjax.engine.pilot.COMPILER_OPTIONS` (XLA's loop
emitters, LLVM at level 1, its expensive passes off), which changes its paired outcomes by
rounding. For each shipped study with a ``results/NAME/pilot.json`` (default: all of them) this
runs the study's pilot afresh on ``configs/NAME.yaml`` (this process's devices, the sweep's
default chunk of 1024) and compares it with the shipped file, row by row: the choice, the
pairs, the flips each way, the extra divergences, acceptance, and the largest change of a
metric's paired shift (median or 95th percentile). Writes ``OUT/pilots.json`` and prints one
line per study.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COUNTED = ("pairs", "ref_only", "candidate_only", "extra_divergences", "accepted", "chosen")


def row_key(row: dict) -> tuple:
    return row["variant"], row["solver"], row["dt"], row["precision"]


def choices(numerics: dict) -> dict:
    """A pilot's chosen numerics per variant, the method spelled out (older files omit it)."""
    from quadjax.config.study import DEFAULT_SOLVER

    return {label: {"sim.solver": DEFAULT_SOLVER, **n} for label, n in numerics.items()}


def check(name: str, devices) -> dict:
    from dataclasses import asdict

    from quadjax.config.study import load_study
    from quadjax.engine import pilot

    shipped = pilot.read_pilot(ROOT / "results" / name)
    start = time.perf_counter()
    result = pilot.run_pilot(load_study(ROOT / "configs" / f"{name}.yaml"), devices, 1024,
                             log=lambda line: None)  # fmt: skip
    seconds = time.perf_counter() - start
    old = {row_key(row): row for row in map(asdict, shipped.rows)}
    differences, shift_change = [], 0.0
    for row in map(asdict, result.rows):
        before = old.get(row_key(row))
        if before is None:
            differences.append(f"{row_key(row)}: not in the shipped table")
            continue
        differences += [f"{row_key(row)} {field}: {before[field]} -> {row[field]}"
                        for field in COUNTED if before[field] != row[field]]  # fmt: skip
        for metric, now in row["metric_shifts"].items():
            was = before["metric_shifts"].get(metric, [float("nan")] * 2)
            shift_change = max(shift_change, *(abs(a - b) for a, b in zip(now, was)))
    return {
        "study": name,
        "same_choice": choices(result.numerics) == choices(shipped.numerics),
        "rows": len(result.rows),
        "differences": differences,
        "largest_shift_change": shift_change,
        "seconds": seconds,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*")
    parser.add_argument("--out", type=Path, default=ROOT / "results/numerics/pilot_options")
    args = parser.parse_args(argv)
    import jax

    import quadjax

    quadjax.configure()
    names = args.names or sorted(p.parent.name for p in (ROOT / "results").glob("*/pilot.json"))
    rows = []
    for name in names:
        rows.append(check(name, jax.local_devices()))
        r = rows[-1]
        print(f"{name}: same choice {r['same_choice']}; {r['rows']} rows, "
              f"{len(r['differences'])} differing counts; largest change of a metric shift "
              f"{r['largest_shift_change']:.1e}; {r['seconds']:.1f} s", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    from benchmark.stamp import stamp

    from quadjax.engine.pilot import COMPILER_OPTIONS

    doc = {"stamp": stamp(), "options": COMPILER_OPTIONS, "studies": rows}
    (args.out / "pilots.json").write_text(json.dumps(doc, indent=2) + "\n")
    return 0 if all(r["same_choice"] and not r["differences"] for r in rows) else 1


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(ROOT / "studies"))
    raise SystemExit(main())
