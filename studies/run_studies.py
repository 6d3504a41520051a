"""Run the shipped studies end to end: sweep, figures with their CSVs, Theorem 1, report.

    python studies/run_studies.py [NAME ...] [--out results] [--set KEY=VALUE ...] [--sweep-only]

Each study of ``configs/`` named below goes to ``OUT/<name>/`` (resumed if already there). The
high-gain trade-off study (``theta_noise``) also gets the best Theta per noise level, its
interval and the fitted slope against the noise, in ``OUT/theta_noise/best_theta.csv`` and
``best_theta.png``; the four-dimensional adaptive map (``region_4d``) the best Theta per
(k_xi, pole, initial error) by its model, in ``OUT/region_4d/best_theta.csv``, and its model
against a direct run at the paper's gains, in ``OUT/region_4d/spot_check.csv``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

import quadjax

ROOT = Path(__file__).resolve().parent.parent
STUDIES = {
    # name: (plot options, evaluate Theorem 1)
    # every grid: the local certificate (certificate.csv, marks on the heatmaps; "not
    # applicable" with its reason where it does not apply)
    "separation_region": (
        {"x": "observer.theta", "y": "initial_error.magnitude", "certificate": True},
        True,
    ),
    "theta_noise": (
        {
            "x": "observer.theta",
            "y": "sensor.noise_std",
            "metric": "estimation_rms_position",
            "certificate": True,
        },
        True,
    ),
    "gains_k_poles": (
        {"x": "controller.k_xi", "y": "controller.poles_xi", "certificate": True},
        False,
    ),
    "robustness_mismatch": (
        {
            "x": "plant.m",
            "y": "disturbance.force_x",
            "where": {"plant.Ix": 0.0142},
            "certificate": True,
        },
        False,
    ),
    # variants: one heatmap per design (a figure never pools designs)
    "compare_controllers": (
        {"x": "plant.m", "y": "disturbance.gust_intensity", "certificate": True},
        False,
    ),
    "compare_observers": (
        {"x": "observer.theta", "y": "sensor.noise_std", "certificate": True},
        False,
    ),
    "actuators": ({"x": "plant.motor_tau", "y": "plant.omega_max", "certificate": True}, False),
    # an adaptive map: its figures are every pair of its axes
    "region_4d": ({"certificate": True}, False),
    # the sensor rate (variants) against Theta, the certificate beside the empirical success
    "sensor_rate": (
        {
            "x": "observer.theta",
            "y": "variant",
            "where": {"sensor.noise_std": 0.2},
            "certificate": True,
        },
        False,
    ),
    # beside the state-feedback twin: recovery.csv and figures/recovery.png besides the heatmaps
    "separation_recovery": (
        {
            "x": "observer.theta",
            "y": "initial_state.magnitude",
            "metric": "recovery_position_error",
            "where": {"sensor.noise_std": 0.2},  # the heatmaps at the paper's noise
            "certificate": True,
        },
        False,
    ),
}


def best_theta(results, confidence: float = 0.95):
    """Per noise level: the Theta of highest success rate (ties: lowest median position
    estimation error), its Clopper-Pearson interval, the Thetas whose intervals overlap it, and
    the Theta of lowest median position estimation error."""
    import pandas as pd

    from quadjax.analysis.cells import cell_table

    table = cell_table(results, ["observer.theta", "sensor.noise_std"], metric="estimation_rms_position",
                       confidence=confidence)  # fmt: skip
    cells = table.cells
    theta = cells["observer.theta"].values
    rows = []
    for j, noise in enumerate(cells["sensor.noise_std"].values):
        rate = cells["success_rate"].values[:, j]
        error = cells["estimation_rms_position_q50"].values[:, j]
        order = np.lexsort((np.nan_to_num(error, nan=np.inf), -rate))
        best = order[0]
        low, high = cells["ci_low"].values[:, j], cells["ci_high"].values[:, j]
        overlapping = theta[high >= low[best]]
        rows.append({
            "sensor.noise_std": noise,
            "best_theta": theta[best],
            "success_rate": rate[best],
            "ci_low": low[best],
            "ci_high": high[best],
            "theta_range_low": overlapping.min(),
            "theta_range_high": overlapping.max(),
            "theta_min_estimation_error": theta[np.nanargmin(error)] if np.isfinite(error).any() else np.nan,
            "largest_theta_succeeding": theta[rate >= 0.5].max() if (rate >= 0.5).any() else np.nan,
            "paper_theta_2_success_rate": float(rate[np.argmin(np.abs(theta - 2.0))]) if np.any(np.isclose(theta, 2.0)) else np.nan,
        })  # fmt: skip
    frame = pd.DataFrame(rows)
    slopes = {}
    for column in ("theta_min_estimation_error", "largest_theta_succeeding"):
        fit = frame.dropna(subset=[column])
        x, y = np.log(fit["sensor.noise_std"]), np.log(fit[column])
        slopes[column] = float(np.polyfit(x, y, 1)[0])
    return frame, slopes


def best_theta_4d(results, magnitudes=(0.1, 0.316), points: int = 96):
    """From an adaptive map over (Theta, k_xi, pole, initial error): per (k_xi, pole, error
    size), the Theta of highest estimated success rate and the range of Theta where the
    estimated rate is at least 0.5 and 0.9 (quadjax.region's model, on a log grid of Theta)."""
    import pandas as pd

    rows = []
    estimate = quadjax.region(results, 0.5)
    thetas = np.geomspace(0.5, 8, points)
    for k_xi, pole, magnitude in itertools.product((4, 6, 10, 20, 40), (-1.0, -1.5, -2.0, -3.0, -4.0),
                                                   magnitudes):  # fmt: skip
        rate = estimate.predict({"observer.theta": thetas, "controller.k_xi": np.full(points, k_xi),
                                 "controller.poles_xi": np.full(points, pole),
                                 "initial_error.magnitude": np.full(points, magnitude)})["success_rate"]  # fmt: skip
        row = {"controller.k_xi": k_xi, "controller.poles_xi": pole,
               "initial_error.magnitude": magnitude, "best_theta": thetas[np.argmax(rate)],
               "best_rate": rate.max()}  # fmt: skip
        for level in (0.5, 0.9):
            inside = thetas[rate >= level]
            row[f"theta_low_{level:g}"] = inside.min() if inside.size else np.nan
            row[f"theta_high_{level:g}"] = inside.max() if inside.size else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def spot_check_4d(results, magnitudes=(0.1, 0.3, 1.0), seeds: int = 128):
    """The map's model against a direct run at the paper's gains (Theta = 2, k_xi = 10, pole
    -2): ``seeds`` fresh trajectories per initial error size (the map's seed stream, step and
    precision), their rate and 95 % interval beside the model's estimate."""
    import json

    import pandas as pd

    from quadjax.analysis.cells import clopper_pearson
    from quadjax.config.study import DEFAULT_SOLVER

    study = yaml_load(results / "study.yaml")
    numerics = json.loads((results / "pilot.json").read_text())["numerics"]["base"]
    doc = {
        "name": "region_4d_spot_check",
        "base": str(ROOT / "configs" / "paper.yaml"),
        "scenario": {
            "sim.dt": numerics["sim.dt"],
            "sim.precision": numerics["sim.precision"],
            "sim.solver": numerics.get("sim.solver", DEFAULT_SOLVER),
        },
        "axes": {"initial_error.magnitude": list(magnitudes)},
        "initial_error": study["initial_error"],
        "n_seeds": seeds,
        "seed": study["seed"],
        "pilot": False,
    }
    ok = quadjax.success(quadjax.sweep(doc)).sum("seed").values
    low, high = clopper_pearson(ok, seeds)
    paper = {"observer.theta": 2.0, "controller.k_xi": 10.0, "controller.poles_xi": -2.0}
    query = {key: np.full(len(magnitudes), value) for key, value in paper.items()}
    query["initial_error.magnitude"] = np.asarray(magnitudes)
    model = quadjax.region(results, 0.9).predict(query)
    return pd.DataFrame({"initial_error.magnitude": magnitudes, "n": seeds, "successes": ok,
                         "success_rate": ok / seeds, "ci_low": low, "ci_high": high,
                         "model_success_rate": model["success_rate"],
                         "model_probability_0.9": model["probability"]})  # fmt: skip


def yaml_load(path):
    import yaml

    return yaml.safe_load(Path(path).read_text())


def best_theta_figure(frame, slopes, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from quadjax.plotting.heatmaps import axis_label, legend_below

    figure = Figure(figsize=(7.5, 5.6), layout="constrained")
    axes = figure.subplots()
    noise = frame["sensor.noise_std"]
    axes.fill_between(noise, frame["theta_range_low"], frame["theta_range_high"], alpha=0.2,
                      label="Θ whose success interval overlaps the best's")  # fmt: skip
    axes.plot(noise, frame["best_theta"], "o-", label="best Θ: highest success rate")
    axes.plot(noise, frame["largest_theta_succeeding"], "^-.",
              label=f"largest Θ succeeding in half the seeds (slope {slopes['largest_theta_succeeding']:.2f})")  # fmt: skip
    axes.plot(noise, frame["theta_min_estimation_error"], "s--",
              label=f"Θ of lowest median estimation error (slope {slopes['theta_min_estimation_error']:.2f})")  # fmt: skip
    start = frame["largest_theta_succeeding"].iloc[0]
    for power, style in ((-0.25, ":"), (-0.5, "--")):
        axes.plot(noise, start * (noise / noise.iloc[0]) ** power, style, color="grey", linewidth=0.8,
                  label=rf"$\propto\sigma^{{{power:g}}}$: high-gain theory, block order {int(-1 / power)}")  # fmt: skip
    axes.set_xscale("log")
    axes.set_yscale("log", base=2)
    axes.set_xlabel(axis_label("sensor.noise_std"))
    axes.set_ylabel(axis_label("observer.theta"))
    axes.set_title("The high-gain parameter against the noise level")
    legend_below(figure, axes, ncols=2, facecolor="white", edgecolor="0.8")
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=120)


def best_theta_on_heatmap(results, frame, path):
    """The success heatmap over (Theta, noise) with the best Theta of each noise level boxed
    (around its cell's number) and the range of Thetas whose interval overlaps it as a bar under
    the cell numbers."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from quadjax.analysis.cells import cell_table
    from quadjax.plotting.heatmaps import heatmap_figure, heatmap_grid, legend_below, outline_cells

    table = cell_table(results, ["observer.theta", "sensor.noise_std"])
    figure = heatmap_figure(results, table, "success")
    axes = figure.axes[0]
    grid = heatmap_grid(table)
    rows = grid.index("y", frame["sensor.noise_std"].to_numpy())
    best = np.zeros((grid.x.size, grid.y.size), bool)
    best[grid.index("x", frame["best_theta"].to_numpy()), rows] = True
    outline_cells(axes, grid, best, inset=(0.2, 0.27), edgecolor="magenta", linewidth=1.6,
                  label="best Θ at this noise level (highest success rate)")  # fmt: skip
    low = grid.index("x", frame["theta_range_low"].to_numpy())
    high = grid.index("x", frame["theta_range_high"].to_numpy())
    for n, (i0, i1, j) in enumerate(zip(low, high, rows)):
        (x0, x1), (y, _) = grid.point([i0, i1], [j, j], [0.15, 0.85], 0.13)
        axes.plot([x0, x1], [y, y], color="magenta", linewidth=2, marker="|", markersize=7,
                  solid_capstyle="butt", zorder=4,
                  label="Θ whose success interval overlaps the best's" if n == 0 else None)  # fmt: skip
    legend_below(figure, axes, ncols=2)
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(STUDIES))
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an override of every study (as quadjax sweep --set)")  # fmt: skip
    parser.add_argument("--sweep-only", action="store_true", help="no figures, no report")
    args = parser.parse_args(argv)
    quadjax.configure(compilation_cache=True)
    from quadjax.api import plot
    from quadjax.engine import run_sweep

    for name in args.names:
        options, theorem1 = STUDIES[name]
        out = args.out / name
        study = quadjax.load_study(ROOT / "configs" / f"{name}.yaml", args.set)
        print(f"{name}: {study.n_trajectories} trajectories", flush=True)
        report = run_sweep(study, out, progress=False)
        print(f"  {report.wall_time_s:.1f} s", flush=True)
        if args.sweep_only:
            continue
        made = plot(out, **options, theorem1=theorem1)
        print(f"  report: {made['report']}")
        if made["theorem1"] is not None:
            print(f"  {made['report'].parent / 'theorem1.csv'}")
        if made["certificate"] is not None:
            print(f"  {made['report'].parent / 'certificate.csv'}")
        if name == "region_4d":
            frame = best_theta_4d(out)
            frame.to_csv(out / "best_theta.csv", index=False)
            print(frame.round(3).to_string(index=False))
            check = spot_check_4d(out)
            check.to_csv(out / "spot_check.csv", index=False)
            print(check.round(3).to_string(index=False))
        if name == "theta_noise":
            results = quadjax.open_results(out)
            frame, slope = best_theta(results)
            frame.to_csv(out / "best_theta.csv", index=False)
            best_theta_figure(frame, slope, out / "best_theta.png")
            best_theta_on_heatmap(
                results,
                frame,
                out / "figures" / "success_by_observer.theta_x_sensor.noise_std_best_theta.png",
            )
            print(frame.round(3).to_string(index=False))
            for column, value in slope.items():
                print(f"  slope of log({column}) against log(noise): {value:.3f}")


if __name__ == "__main__":
    sys.exit(main())
