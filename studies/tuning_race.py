"""The gradient method against CMA-ES in wall time: interleaved repeats of both on one tuning.

    python studies/tuning_race.py [TUNING ...] [--repeats 3] [--adam-steps 60]
        [--out results/tuning_race]

For each tuning file (default: ``configs/tune_paper.yaml`` and ``configs/tune_vehicle.yaml``),
each round runs ``quadjax tune`` once with Adam alone and once with CMA-ES alone (A, B, A, B,
...), each a fresh process and output folder, all sharing one compilation cache that a warm-up
run fills first, so that no round pays for compilation. Both see the file's objective, training
stream, validation set and CMA-ES' budget of training trajectories (``steps x train.n_seeds`` of
the file: Adam is stopped after ``--adam-steps`` steps, more than it needs to reach the target,
by its own patience otherwise). The target is CMA-ES' best validation cost of that round; the
time to reach it is the ``seconds`` column of ``history.csv`` at the first validation at or
below it (each method's wall time, validations included). Writes ``OUT/race.csv`` (one row per
file, round and method) and ``OUT/race.md`` (medians with min and max over the rounds).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from quadjax.tuning.config import load_tuning
from quadjax.tuning.report import first_reaching

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = [ROOT / "configs" / "tune_paper.yaml", ROOT / "configs" / "tune_vehicle.yaml"]


def tune(path: Path, out: Path, method: str, budget: int, adam_steps: int, env: dict) -> float:
    """One ``quadjax tune`` process of one method; its whole wall time (s)."""
    import time

    overrides = [f"method={method}", "baseline=null", f"budget={budget}"]
    if method == "adam":
        overrides.append(f"steps={adam_steps}")
    command = [sys.executable, "-m", "quadjax", "tune", str(path), "--out", str(out), "--force"]
    for item in overrides:
        command += ["--set", item]
    started = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - started


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tunings", nargs="*", type=Path, default=DEFAULT)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--adam-steps", type=int, default=60)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "tuning_race")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        env = {**os.environ, "QUADJAX_CACHE_DIR": str(scratch / "cache")}
        for path in args.tunings:
            tuning = load_tuning(path)
            config, name = tuning.config, tuning.config.name
            budget = config.trajectory_budget
            population = config.cmaes.population or 4 + int(3 * np.log(tuning.gains.size))
            print(f"{name}: warm-up (fills the compilation cache)", flush=True)
            for method in ("adam", "cmaes"):  # one step, one generation
                warm = scratch / f"{name}-warm-{method}"
                tune(path, warm, method, population * config.train.n_seeds, 1, env)
            for round_ in range(args.repeats):
                histories = {}
                for method in ("adam", "cmaes"):
                    out = scratch / f"{name}-{round_}-{method}"
                    process = tune(path, out, method, budget, args.adam_steps, env)
                    histories[method] = (pd.read_csv(out / "history.csv"), process)
                target = histories["cmaes"][0]["validation_cost"].min()
                for method, (history, process) in histories.items():
                    reached = first_reaching(history, method, target)
                    rows.append({
                        "tuning": name, "round": round_, "method": method, "target": target,
                        "best_validation": history["validation_cost"].min(),
                        "trajectories_to_target": None if reached is None else int(reached["trajectories"]),
                        "seconds_to_target": None if reached is None else float(reached["seconds"]),
                        "method_seconds": float(history["seconds"].max()),
                        "process_seconds": process,
                    })  # fmt: skip
                    print(f"{name} round {round_} {method}: target {target:.4g} reached after "
                          f"{rows[-1]['trajectories_to_target']} trajectories, "
                          f"{rows[-1]['seconds_to_target']} s", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(rows)
    table.to_csv(args.out / "race.csv", index=False)
    (args.out / "race.md").write_text(summary(table))
    print(summary(table))
    return 0


def summary(table: pd.DataFrame) -> str:
    lines = ["| tuning | method | trajectories to target | seconds to target (median, min-max) | "
             "rounds reaching it |", "|---|---|---|---|---|"]  # fmt: skip
    for (name, method), rows in table.groupby(["tuning", "method"], sort=False):
        reached = rows.dropna(subset=["seconds_to_target"])
        if reached.empty:
            lines.append(f"| {name} | {method} | never | never | 0 of {len(rows)} |")
            continue
        s = reached["seconds_to_target"]
        t = reached["trajectories_to_target"]
        lines.append(f"| {name} | {method} | {t.median():.0f} ({t.min():.0f}-{t.max():.0f}) | "
                     f"{s.median():.1f} ({s.min():.1f}-{s.max():.1f}) | {len(reached)} of "
                     f"{len(rows)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
