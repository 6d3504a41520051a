# %% [markdown]
# # quadjax from Python: a walk-through
#
# Run the paper's scenario, sweep the observer gain against the initial estimate error, open
# the results with xarray, change the success threshold after the run, and plot. Runs end to
# end in about a minute on two CPU cores:
#
#     python studies/walkthrough.py [--out results/walkthrough] [--seeds 16]
#
# Each `# %%` block is a notebook cell (VS Code, Jupyter with jupytext).

# %%
import argparse
import sys
from pathlib import Path

import quadjax

parser = argparse.ArgumentParser(description="quadjax walk-through")
parser.add_argument("--out", type=Path, default=Path("results/walkthrough"))
parser.add_argument("--seeds", type=int, default=16, help="noise seeds per grid point")
args = parser.parse_args(sys.argv[1:] if __name__ == "__main__" else [])
args.out.mkdir(parents=True, exist_ok=True)

# Before any JAX computation: 64-bit floats and one CPU device per core, as the CLI does.
quadjax.configure()

# %% [markdown]
# ## 1. The paper's scenario
# `quadjax.run` takes a Scenario, a mapping of keys or a YAML path, and returns a labelled
# dataset: the trajectory over `time` plus every metric.

# %%
paper = quadjax.Scenario()  # every default is the paper's section 6
run = quadjax.run(paper)
print(run.attrs["summary"], "in", run.attrs["precision"])
print(f"final position error {float(run.final_position_error):.3f} m, "
      f"RMS estimation error {float(run.estimation_rms_position):.3f} m")  # fmt: skip
quadjax.plot_trajectory_summary(run, args.out / "paper_summary.png")

# A variant is a validated copy.
faster = paper.replace({"observer.theta": 4.0})
print("Theta = 4:", f"{float(quadjax.run(faster).estimation_rms_position):.3f} m")

# %% [markdown]
# ## 2. A small sweep from Python
# A study in the study-file form: Theta against the size of a random initial estimate error.
# With `out=` the results are written (and resumable) exactly as `quadjax sweep` writes them.

# %%
study = {
    "name": "walkthrough",
    "base": "paper.yaml",
    "scenario": {"sim.t_final": 10.0, "metrics.transient": 5.0},
    "axes": {"observer.theta": [1.0, 2.0, 4.0], "initial_error.magnitude": [0.1, 0.5, 1.5]},
    "initial_error": {"weights": [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]},
    "n_seeds": args.seeds,
    "seed": 1,
}
results = quadjax.sweep(study, out=args.out / "sweep", force=True)
print(results)

# %% [markdown]
# ## 3. Open it with xarray
# The same dataset, from disk; every metric is over (observer.theta, initial_error.magnitude,
# seed), divergence flagged with its reason and time.

# %%
results = quadjax.open_results(args.out / "sweep")
rms = results["position_rms_window"].median("seed")
print("median final-window RMS position error (m):")
print(rms.to_pandas().round(3))
print("diverged:", int(results["diverged"].sum()), "of", results["diverged"].size)

# %% [markdown]
# ## 4. Success is decided after the run
# The criterion reads stored metrics: a stricter tolerance is a new evaluation, not a new run.

# %%
default = quadjax.success(results).mean("seed")
strict = quadjax.success(results, position_tol=0.02, position_noise_factor=0.25).mean("seed")
print("success rate, the study's thresholds:")
print(default.to_pandas().round(2))
print("success rate, stricter position tolerance:")
print(strict.to_pandas().round(2))

# %% [markdown]
# ## 5. Plot

# %%
from matplotlib.figure import Figure  # noqa: E402

figure = Figure(figsize=(7, 4), layout="constrained")
axes = figure.subplots()
for magnitude in results["initial_error.magnitude"].values:
    for rate, style, label in ((default, "-", "study thresholds"), (strict, "--", "strict")):
        line = rate.sel({"initial_error.magnitude": magnitude})
        axes.plot(results["observer.theta"], line, style, marker="o",
                  label=f"|e(0)| = {magnitude:g}, {label}")  # fmt: skip
axes.set_xscale("log", base=2)
axes.set_xlabel(r"$\Theta$")
axes.set_ylabel(f"success rate ({args.seeds} seeds)")
axes.legend(fontsize="small")
figure.savefig(args.out / "success_vs_theta.png", dpi=120)
print("wrote", args.out / "paper_summary.png", "and", args.out / "success_vs_theta.png")
