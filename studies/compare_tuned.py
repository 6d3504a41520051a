"""Every design at its own best gains on the realistic vehicle of ``configs/tune_vehicle.yaml``.

    python studies/compare_tuned.py [DESIGN ...] [--out results/compare_tuned] [--set KEY=VALUE ...]

Each design (a controller or an observer swapped into the paper's loop) is tuned with the
vehicle tuning's objective, plants, seed streams and budget of training trajectories, by Adam
alone (the race against CMA-ES is the vehicle tuning's own), into ``OUT/<design>/``, resumed from
its checkpoints (a finished tuning only rewrites its outputs); the paper's design is
``results/tune_vehicle/`` when it is there (``quadjax tune configs/tune_vehicle.yaml``), tuned
here otherwise. Then every design's hand-picked gains (those of the compare_* studies) and
tuned gains are judged on the same 1024 held-out plants and seeds, and on the paper's ideal
vehicle (:func:`ideal`, the same seeds): ``OUT/compare.csv`` (cost, success with its exact 95 %
interval, divergence) and ``OUT/compare.png``.

The EKF propagates a 12 x 12 covariance: its trajectories cost about twenty times the Riccati
observer's, so its tuning gets at most ``EKF_STEPS`` optimiser steps (its wall time is in
``OUT/ekf/report.html``), fewer than the others' budget.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

import quadjax
from quadjax.tuning.config import load_tuning
from quadjax.tuning.optimize import HeldOut

ROOT = Path(__file__).resolve().parent.parent
VEHICLE = ROOT / "configs" / "tune_vehicle.yaml"
EKF_STEPS = 30

# design -> (scenario keys, free keys added, free keys removed)
DESIGNS = {
    "paper": ({}, {}, ()),
    "super_twisting": (
        {"controller.kind": "super_twisting", "controller.switching": "sign"},
        {"controller.k2_xi": [0.5, 200], "controller.k2_psi": [0.5, 200]},
        ("controller.k0",),
    ),
    "integral": (
        {"controller.kind": "integral"},
        {"controller.pole_integral_xi": [-8, -0.1], "controller.pole_integral_psi": [-8, -0.1]},
        (),
    ),
    "high_gain": ({"observer.kind": "high_gain"}, {}, ()),
    "ekf": (
        {"observer.kind": "ekf"},
        {"observer.ekf_accel_noise": [0.05, 50], "observer.ekf_measurement_noise": [0.01, 2]},
        ("observer.theta",),
    ),
}


def design_tuning(design: str, base: dict) -> dict:
    """The vehicle tuning mapping with the design's keys: same objective, plants and streams."""
    scenario, added, removed = DESIGNS[design]
    raw = copy.deepcopy(base)
    raw["name"] = f"tune_vehicle_{design}"
    raw["scenario"] = {**raw.get("scenario", {}), **scenario}
    raw["free"] = {k: v for k, v in raw["free"].items() if k not in removed} | added
    raw.pop("baseline", None)
    if design == "ekf":
        raw["steps"] = min(raw["steps"], EKF_STEPS)
    return raw


def ideal(raw: dict) -> dict:
    """The same tuning on the paper's ideal vehicle: instant unlimited rotors, no drag, no gusts,
    the nominal mass and inertias (what a design's robustness costs it there)."""
    raw = copy.deepcopy(raw)
    vehicle = ("plant.actuators", "plant.motor_tau", "plant.omega_max", "plant.aerodynamics",
               "plant.drag", "disturbance.gust_intensity")  # fmt: skip
    raw["scenario"] = {k: v for k, v in raw["scenario"].items() if k not in vehicle}
    raw.pop("randomize", None)
    return raw


def tuned_folder(design: str, out: Path) -> Path:
    shipped = ROOT / "results" / "tune_vehicle"
    if design == "paper" and (shipped / "tuned.yaml").exists():
        return shipped
    return out / design


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("designs", nargs="*", default=list(DESIGNS))
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "compare_tuned")
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    args = parser.parse_args(argv)
    base = yaml.safe_load(VEHICLE.read_text())
    rows = []
    for design in args.designs:
        raw = design_tuning(design, base)
        folder = tuned_folder(design, args.out)
        if folder.parent == args.out:  # (the shipped vehicle tuning is its own command's)
            print(f"{design}: tuning into {folder} (resumed from its checkpoints)", flush=True)
            quadjax.tune(raw, out=folder, overrides=args.overrides)
        tuning = load_tuning(raw, args.overrides)
        tuned = quadjax.Scenario.from_yaml(folder / "tuned.yaml")
        for plant, plant_raw in (("vehicle", raw), ("ideal", ideal(raw))):
            test = HeldOut(load_tuning(plant_raw, args.overrides), "test")
            for label, values in (("hand-picked", tuning.start_values()),
                                  ("tuned", tuning.gains.start(tuned))):  # fmt: skip
                summary = test.summary(tuning.gains.coordinates(values))
                gains = {k: np.round(np.asarray(v, float), 4).tolist() for k, v in values.items()}
                rows.append({"design": design, "plant": plant, "gains": label, **summary,
                             "values": gains})  # fmt: skip
                print(f"{design:15s} {plant:8s} {label:12s} success {summary['success_rate']:.3f} "
                      f"[{summary['success_ci_low']:.3f}, {summary['success_ci_high']:.3f}] "
                      f"mean cost {summary['mean_cost']:.4g}", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(rows)
    table.to_csv(args.out / "compare.csv", index=False)
    plot(table, args.out / "compare.png", tuning.config.test.n_seeds)
    print(f"wrote {args.out / 'compare.csv'}, {args.out / 'compare.png'}")
    return 0


def plot(table: pd.DataFrame, path: Path, n_test: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    designs = list(dict.fromkeys(table["design"]))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    titles = {"vehicle": f"the vehicle ({n_test} held-out plants and seeds)",
              "ideal": f"the paper's ideal vehicle ({n_test} held-out seeds)"}  # fmt: skip
    for ax, plant in zip(axes, ("vehicle", "ideal")):
        for offset, (label, color) in enumerate(
            (("hand-picked", "tab:gray"), ("tuned", "tab:blue"))
        ):
            rows = table[(table["gains"] == label) & (table["plant"] == plant)]
            rows = rows.set_index("design").reindex(designs)
            x = np.arange(len(designs)) + (offset - 0.5) * 0.38
            rate = rows["success_rate"].to_numpy()
            error = [rate - rows["success_ci_low"].to_numpy(),
                     rows["success_ci_high"].to_numpy() - rate]  # fmt: skip
            ax.bar(
                x,
                rate,
                width=0.36,
                color=color,
                yerr=error,
                capsize=3,
                label=f"{label} gains" + (" (tuned on the vehicle)" if label == "tuned" else ""),
            )
        ax.set_xticks(np.arange(len(designs)), designs)
        ax.set_ylim(0, 1)
        ax.set_title(titles[plant], fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success rate (exact 95 % intervals)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
