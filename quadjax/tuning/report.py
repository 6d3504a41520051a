"""What a tuning run writes: tuned scenarios, its history, the held-out table and a report."""

from __future__ import annotations

import base64
import html
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from ..plotting.report import STYLE, table_html
from .config import Tuning, resolved_yaml

HELD_OUT_COLUMNS = {
    "gains": "gains",
    "mean_cost": "mean cost",
    "p95_cost": "95th percentile cost",
    "success_rate": "success rate",
    "success_ci_low": "95% interval low",
    "success_ci_high": "95% interval high",
    "divergence_rate": "divergence rate",
    "position_rate": "position term met",
    "yaw_rate": "yaw term met",
    "estimation_rate": "estimation term met",
    "tilt_rate": "tilt term met",
    "n": "trajectories",
}


def history_frame(runs: dict) -> pd.DataFrame:
    return pd.DataFrame([row for run in runs.values() for row in run.history])


def cost_label(config) -> str:
    """The cost per trajectory in words, e.g. ``ise_position + 1 ise_yaw``."""
    objective = config.objective
    terms = [objective.cost, *(f"{w:g} {t}" for t, w in objective.weights.items() if w)]
    kind, level = objective.risk_measure
    risk = (
        "mean" if kind == "mean" else f"CVaR {level:g}" if kind == "cvar" else f"{level:g}-quantile"
    )
    return f"{risk} of {' + '.join(terms)}"


def tuned_file(method: str, main: str) -> str:
    return "tuned.yaml" if method == main else f"tuned-{method}.yaml"


def plot_learning_curves(history: pd.DataFrame, path: Path, cost_label: str) -> Path:
    """Training and validation cost of each method against training trajectories simulated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colors = {"adam": "tab:blue", "cmaes": "tab:orange"}
    for method, rows in history.groupby("method", sort=False):
        color = colors.get(method)
        train = rows.dropna(subset=["train_cost"])
        axes[0].plot(train["trajectories"], train["train_cost"], ".", ms=3, alpha=0.5,
                     color=color, label=method)  # fmt: skip
        valid = rows.dropna(subset=["validation_cost"])
        axes[1].plot(valid["trajectories"], valid["validation_cost"], "o-", ms=3, color=color,
                     label=method)  # fmt: skip
        best = valid["validation_cost"].cummin()
        axes[1].plot(valid["trajectories"], best, "--", lw=1, color=color, alpha=0.7)
    axes[0].set_title("training minibatch")
    axes[1].set_title("validation (held-out seeds); dashed: best so far")
    for ax in axes:
        ax.set_xlabel("training trajectories simulated")
        ax.grid(alpha=0.3)
        ax.legend()
    costs = history[["train_cost", "validation_cost"]].to_numpy(dtype=float)
    costs = costs[np.isfinite(costs) & (costs > 0)]
    if costs.size and costs.max() > 10 * costs.min():  # a fall by orders of magnitude
        axes[0].set_yscale("log")
    axes[0].set_ylabel(textwrap.fill(cost_label, 48), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def first_reaching(history: pd.DataFrame, method: str, target: float) -> pd.Series | None:
    """The first validated row of ``method`` with a validation cost at or below ``target``."""
    rows = history[(history["method"] == method)].dropna(subset=["validation_cost"])
    reached = rows[rows["validation_cost"] <= target]
    return None if reached.empty else reached.iloc[0]


def race_sentence(history: pd.DataFrame, runs: dict) -> str:
    """How many trajectories, and how many seconds, each method needed to reach CMA-ES's best
    validation cost (the seconds are the history's: each method's wall time when that
    validation cost was known, validations included)."""
    if set(runs) != {"adam", "cmaes"}:
        return ""
    target = runs["cmaes"].best_validation
    adam = first_reaching(history, "adam", target)
    cmaes = first_reaching(history, "cmaes", target)
    if adam is None:
        return (
            f"The gradient method never reached CMA-ES's best validation cost ({target:.4g}); "
            f"its own best is {runs['adam'].best_validation:.4g}."
        )
    ratio = (f"{cmaes['trajectories'] / adam['trajectories']:.1f}x fewer"
             if adam["trajectories"] else "no")  # fmt: skip
    sentence = (
        f"CMA-ES's best validation cost, {target:.4g}, took it {int(cmaes['trajectories'])} "
        f"training trajectories; the gradient method reached it after "
        f"{int(adam['trajectories'])} ({ratio} trajectories)."
    )
    if "seconds" in history and pd.notna(adam.get("seconds")) and pd.notna(cmaes.get("seconds")):
        faster = "the gradient method" if adam["seconds"] < cmaes["seconds"] else "CMA-ES"
        sentence += (
            f" In wall time, validations included: {adam['seconds']:.0f} s against "
            f"{cmaes['seconds']:.0f} s ({faster} first; one run on a machine whose speed moves)."
        )
    return sentence


def bound_warnings(tuning: Tuning, table: list[dict]) -> list[str]:
    """One line per tuned gain within 1 % of a bound of its range
    (:meth:`~quadjax.tuning.gains.GainMap.at_bounds`), for each tuned gain set."""
    lines = []
    for row in table:
        if row["gains"].startswith("tuned"):
            values = _row_values(tuning, row)
            lines += [f"{row['gains']}: {phrase}" for phrase in tuning.gains.at_bounds(values)]
    return lines


def step_warnings(tuning: Tuning, runs: dict) -> list[str]:
    """One line per tuned gain set whose loop has a fast linear mode the tuning's step does not
    resolve (:func:`quadjax.engine.pilot.modes_beyond`, the pilot's margin): the discrete
    loop's equilibrium is then unstable, though the cost may not show it."""
    from ..config.study import Pilot
    from ..engine.pilot import design_modes, modes_beyond

    margin = Pilot.model_fields["stability_margin"].default
    lines = []
    for method, run in runs.items():
        scenario = tuning.tuned_scenario(run.best_z)
        spec = scenario.spec()
        modes = design_modes(spec, scenario.params(array=np.asarray))
        lines += [f"tuned ({method}) at its {spec.dt * 1e3:g} ms step: {phrase}"
                  for phrase in modes_beyond(spec.solver, modes, spec.dt, margin)]  # fmt: skip
    return lines


def _row_values(tuning: Tuning, row: dict) -> dict:
    values = {}
    for gain in tuning.gains.free:
        if gain.size == 1:
            values[gain.key] = row[gain.key]
        else:
            values[gain.key] = [row[f"{gain.key}[{i}]"] for i in range(gain.size)]
    return values


def write_outputs(tuning: Tuning, out: Path, runs: dict, table: list[dict],
                  trajectories: pd.DataFrame | None = None) -> list[Path]:  # fmt: skip
    config = tuning.config
    files = []
    for method, run in runs.items():
        path = out / tuned_file(method, config.method)
        header = (
            f"# Gains tuned by {method} from {config.name} "
            f"(validation cost {run.best_validation:.6g} at step {run.best_step}).\n"
            f"# A scenario file: quadjax run {path.name}, or base: {path.name} in a study.\n"
        )
        path.write_text(header + tuning.tuned_scenario(run.best_z).to_yaml())
        files.append(path)
    history = history_frame(runs)
    history.to_csv(out / "history.csv", index=False)
    held_out = pd.DataFrame(table)
    held_out.to_csv(out / "heldout.csv", index=False)
    files += [out / "history.csv", out / "heldout.csv"]
    if trajectories is not None:  # each test trajectory, with its drawn plant
        trajectories.to_csv(out / "test_trajectories.csv", index=False)
        files.append(out / "test_trajectories.csv")
    figure = plot_learning_curves(history, out / "learning_curves.png", cost_label(config))
    files.append(figure)
    warnings = bound_warnings(tuning, table)
    unresolved = step_warnings(tuning, runs)
    files.append(write_report(tuning, out, runs, held_out, history, figure, warnings, unresolved))
    return files


def write_report(tuning, out, runs, held_out: pd.DataFrame, history, figure, warnings=(),
                 unresolved=()) -> Path:  # fmt: skip
    config = tuning.config
    shown = held_out[list(HELD_OUT_COLUMNS)].rename(columns=HELD_OUT_COLUMNS)
    gain_columns = [c for c in held_out.columns if c not in HELD_OUT_COLUMNS and c != "cost"]
    gains = held_out[["gains", *gain_columns]]
    runs_table = pd.DataFrame([
        {
            "method": m,
            "steps or generations": r.step,
            "training trajectories": r.trajectories,
            "best validation cost": r.best_validation,
            "at step": r.best_step,
            "stopped early": r.stopped_early,
            "skipped steps": r.skipped,
            "wall time (s)": r.wall_s,
            "s per step": r.wall_s / max(r.step, 1),
        }
        for m, r in runs.items()
    ])  # fmt: skip
    data = base64.b64encode(Path(figure).read_bytes()).decode()
    paper = held_out.iloc[0]
    tuned = held_out[held_out["gains"] == f"tuned ({config.method})"].iloc[0]
    change = 1 - tuned["mean_cost"] / paper["mean_cost"]
    summary = (
        f"On {int(tuned['n'])} test seeds never used for training or early stopping, the gains "
        f"tuned by {config.method} have a mean cost of {tuned['mean_cost']:.4g} against "
        f"{paper['mean_cost']:.4g} for the paper's ({abs(change):.0%} "
        f"{'lower' if change > 0 else 'higher'}), a success rate of "
        f"{tuned['success_rate']:.3f} against {paper['success_rate']:.3f} and a divergence rate "
        f"of {tuned['divergence_rate']:.3f} against {paper['divergence_rate']:.3f}."
    )
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>quadjax tuning: {html.escape(config.name)}</title><style>{STYLE}</style></head>",
        f"<body><h1>quadjax tuning: {html.escape(config.name)}</h1>",
        f"<p>{html.escape(summary)}</p>",
        *(
            [
                f"<p class='warning'>Gains at a bound of their range (within 1 % of it; widen the "
                f"range or price what pushes them there): {html.escape('; '.join(warnings))}.</p>"
            ]
            if warnings
            else []
        ),  # fmt: skip
        *(
            [
                f"<p class='warning'>Tuned gains whose loop has a fast mode outside the solver's "
                f"stability region at the tuning's step: the discrete loop's equilibrium is "
                f"unstable there (its local certificate fails), whatever the cost shows; check "
                f"the cost at a finer step (studies/step_sensitivity.py) or narrow the range: "
                f"{html.escape('; '.join(unresolved))}.</p>"
            ]
            if unresolved
            else []
        ),  # fmt: skip
        *(
            [f"<p>Plants drawn per seed: {html.escape(_randomize_sentence(tuning))}.</p>"]
            if tuning.config.randomize
            else []
        ),  # fmt: skip
        "<h2>Held-out test set</h2>",
        table_html(shown, ("gains",)),
        table_html(gains, ("gains",)),
        "<h2>Learning curves</h2>",
        f"<figure><img alt='learning curves' src='data:image/png;base64,{data}'>"
        f"<figcaption>{html.escape(race_sentence(history, runs))}</figcaption></figure>",
        "<h2>Runs</h2>",
        table_html(runs_table, ("method",)),
        f"<details><summary>resolved tuning file</summary><pre>"
        f"{html.escape(resolved_yaml(tuning))}</pre></details>",
        "</body></html>",
    ]
    path = out / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


def _randomize_sentence(tuning: Tuning) -> str:
    draws = [spec.draw(key) for key, spec in sorted(tuning.config.randomize.items())]
    return "; ".join(f"{d.key} {d.describe()}" for d in draws)


def summary_lines(result) -> list[str]:
    """What ``quadjax tune`` prints: the held-out table, one line per gain set, then a warning
    for each tuned gain at a bound of its range."""
    lines = []
    for row in result.table:
        lines.append(
            f"  {row['gains']:<16} mean cost {row['mean_cost']:9.4g}  p95 {row['p95_cost']:9.4g}"
            f"  success {row['success_rate']:.3f} [{row['success_ci_low']:.3f}, "
            f"{row['success_ci_high']:.3f}]  diverged {row['divergence_rate']:.3f}"
        )
    lines += [f"  warning: {line}" for line in bound_warnings(result.tuning, result.table)]
    lines += [f"  warning: {line}" for line in step_warnings(result.tuning, result.runs)]
    return lines
