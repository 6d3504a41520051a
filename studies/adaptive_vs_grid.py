"""An adaptive map against grids on a box where a dense grid is affordable.

    python studies/adaptive_vs_grid.py [--out results/adaptive_vs_grid] [--budgets 1000 2000 ...]
                                       [--cells 24] [--seeds 128]

The box is that of ``configs/theta_noise_map.yaml`` (Theta x noise level, both log, the paper's
15 s horizon). The dense grid has CELLS x CELLS points at the centres of equal cells in the box's
unit coordinates, SEEDS seeds each; its answer at a level is each cell's Clopper-Pearson label
at 95 % (holds, fails, undecided). The probe points are the cell centres whose dense label is
decided. Against them:

- the adaptive map at each budget (the same study with ``adaptive.budget`` set), labelling each
  probe point with ``quadjax.region(map, level).predict``;
- uniform grids of m x m points with s seeds (a subset of the dense grid's cells and seeds, so no
  extra trajectory is run), labelling each probe point with the success rate of its nearest grid
  point against the level.

Every map and the grid use the study's seed (common random numbers) and the same step and
precision (the reference, ``pilot: false``), so only where the trajectories go differs. Writes
``OUT/comparison.csv`` (method, trajectories, level, share of probe points labelled as the dense
grid labels them), ``OUT/comparison.png``, ``OUT/dense_cells.csv`` and each map's ``points.csv``
under ``OUT/map_BUDGET/``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

import quadjax

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "configs" / "theta_noise_map.yaml"
LEVELS = (0.5, 0.9)


def dense_grid(study, cells: int, seeds: int, work: Path):
    """The dense grid's dataset: cell centres of the box, ``seeds`` seeds each."""
    import yaml

    from quadjax.config.adaptive import to_values

    centres = (np.arange(cells) + 0.5) / cells
    unit = np.stack(np.meshgrid(centres, centres, indexing="ij"), -1).reshape(-1, 2)
    values = to_values(study.adaptive, unit)
    keys = list(study.adaptive.axes)
    doc = yaml.safe_load(STUDY.read_text())
    doc.pop("adaptive")
    doc.update({
        "name": "theta_noise_dense",
        "base": str(ROOT / "configs" / "paper.yaml"),
        "axes": {keys[0]: sorted(set(values[keys[0]].tolist())),
                 keys[1]: sorted(set(values[keys[1]].tolist()))},
        "n_seeds": seeds,
        "pilot": False,
    })  # fmt: skip
    path = work / "dense.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return quadjax.sweep(path, out=work / "dense", progress=True)


def cell_rates(ds, seeds: int | None = None):
    """(successes, n) per cell of a grid dataset, over its first ``seeds`` seeds."""
    ok = quadjax.success(ds)
    if seeds is not None:
        ok = ok.isel(seed=slice(0, seeds))
    return ok.sum("seed").values, ok.sizes["seed"]


def run_map(budget: int, out: Path):
    overrides = [f"adaptive.budget={budget}", "pilot=false"]
    quadjax.sweep(STUDY, out=out, overrides=overrides, progress=True)
    return out


def main(argv=None) -> int:
    import pandas as pd

    from quadjax.analysis.cells import clopper_pearson, label_cells
    from quadjax.config.adaptive import to_values
    from quadjax.config.study import load_study

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "adaptive_vs_grid")
    parser.add_argument("--budgets", type=int, nargs="+", default=[1000, 2000, 4000, 7000])
    parser.add_argument("--cells", type=int, default=24)
    parser.add_argument("--seeds", type=int, default=128)
    parser.add_argument("--work", type=Path, default=None,
                        help="folder for the dense grid's store (default: a temporary one)")  # fmt: skip
    args = parser.parse_args(argv)
    quadjax.configure()
    study = load_study(STUDY)
    keys = list(study.adaptive.axes)
    args.out.mkdir(parents=True, exist_ok=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="quadjax-dense-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        dense = dense_grid(study, args.cells, args.seeds, work)
        k, n = cell_rates(dense)  # (cells, cells) over (theta, noise)
        low, high = clopper_pearson(k, n, 0.95)
        centres = (np.arange(args.cells) + 0.5) / args.cells
        unit = np.stack(np.meshgrid(centres, centres, indexing="ij"), -1).reshape(-1, 2)
        values = to_values(study.adaptive, unit)
        dense_table = pd.DataFrame({keys[0]: values[keys[0]], keys[1]: values[keys[1]],
                                    "n": n, "successes": k.ravel(), "success_rate": k.ravel() / n,
                                    "ci_low": low.ravel(), "ci_high": high.ravel()})  # fmt: skip
        for level in LEVELS:
            dense_table[f"label_{level:g}"] = label_cells(low, high, level).ravel()
        dense_table.to_csv(args.out / "dense_cells.csv", index=False)
        rows = []
        dense_trajectories = args.cells**2 * args.seeds
        for level in LEVELS:
            truth = dense_table[f"label_{level:g}"].values
            decided = truth != "undecided"
            rows.append({"method": "dense grid", "points": args.cells**2, "seeds": args.seeds,
                         "trajectories": dense_trajectories, "level": level,
                         "probes": int(decided.sum()), "accuracy": 1.0})  # fmt: skip
            # uniform grids: m x m of the dense cells (the cell nearest each coarse centre)
            for m in (4, 6, 8, 12, args.cells):
                if args.cells % m:
                    continue
                pick = np.arange(m) * (args.cells // m) + (args.cells // m - 1) // 2
                for s in (8, 16, 32, args.seeds):
                    ks, _ = cell_rates(dense, s)
                    rate = ks[np.ix_(pick, pick)] / s
                    coarse = (pick + 0.5) / args.cells
                    ia = np.abs(unit[:, 0, None] - coarse[None, :]).argmin(1)
                    ib = np.abs(unit[:, 1, None] - coarse[None, :]).argmin(1)
                    label = np.where(rate[ia, ib] >= level, "holds", "fails")
                    rows.append({"method": "uniform grid", "points": m * m, "seeds": s,
                                 "trajectories": m * m * s, "level": level,
                                 "probes": int(decided.sum()),
                                 "accuracy": float(np.mean(label[decided] == truth[decided]))})  # fmt: skip
        for budget in args.budgets:
            folder = args.out / f"map_{budget}"
            run_map(budget, work / f"map_{budget}")
            folder.mkdir(exist_ok=True)
            shutil.copy(work / f"map_{budget}" / "points.csv", folder / "points.csv")
            ds = quadjax.open_results(work / f"map_{budget}")
            spent = int(ds["n"].sum())
            for level in LEVELS:
                truth = dense_table[f"label_{level:g}"].values
                decided = truth != "undecided"
                label = quadjax.region(ds, level).predict(values)["label"]
                rows.append({"method": "adaptive map", "points": int(ds.sizes["point"]),
                             "seeds": f"{int(ds['n'].min())}-{int(ds['n'].max())}",
                             "trajectories": spent, "level": level, "probes": int(decided.sum()),
                             "accuracy": float(np.mean(label[decided] == truth[decided]))})  # fmt: skip
            if budget == max(args.budgets):
                quadjax.plot(work / f"map_{budget}")
                figures = folder / "figures"
                shutil.copytree(work / f"map_{budget}" / "figures", figures, dirs_exist_ok=True)
        table = pd.DataFrame(rows)
        table.to_csv(args.out / "comparison.csv", index=False)
        comparison_figure(table, dense_trajectories, args.out / "comparison.png")
        print(table.to_string(index=False))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


def comparison_figure(table, dense_trajectories: int, path: Path) -> None:
    import matplotlib.pyplot as plt

    figure, panels = plt.subplots(1, len(LEVELS), figsize=(10, 4), sharey=True,
                                  constrained_layout=True)  # fmt: skip
    for axes, level in zip(panels, LEVELS):
        rows = table[table["level"] == level]
        grids = rows[rows["method"] == "uniform grid"]
        for seeds, group in grids.groupby("seeds"):
            group = group.sort_values("trajectories")
            axes.plot(group["trajectories"], group["accuracy"], "o--", ms=4,
                      label=f"uniform grid, {seeds} seeds a point")  # fmt: skip
        maps = rows[rows["method"] == "adaptive map"].sort_values("trajectories")
        axes.plot(maps["trajectories"], maps["accuracy"], "k*-", ms=9, label="adaptive map")
        axes.axvline(dense_trajectories / 10, color="grey", lw=0.8, ls=":")
        axes.axhline(0.95, color="grey", lw=0.8, ls=":")
        axes.set_xscale("log")
        axes.set_xlabel("trajectories")
        axes.set_title(f"level {level:g}: {int(rows['probes'].iloc[0])} probe points")
    panels[0].set_ylabel("share of probe points labelled as the dense grid does")
    panels[-1].legend(fontsize=7, loc="lower right")
    figure.suptitle(f"adaptive map against uniform grids (dense grid: {dense_trajectories} "
                    "trajectories; dotted: a tenth of it, 95 %)", fontsize=10)  # fmt: skip
    figure.savefig(path, dpi=130)
    plt.close(figure)


if __name__ == "__main__":
    raise SystemExit(main())
