"""The Python API: what the command line does, as functions returning xarray datasets."""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

import jax
import numpy as np
import xarray as xr

from .analysis.datasets import (
    metric_units,
    metrics_dict,
    provenance_attrs,
    trajectory_dataset,
)
from .analysis.success import NOISE_VARIABLE, success
from .config.files import ResultsError
from .config.scenario import Scenario
from .config.study import Study, load_study
from .engine.kernel import FLAG_VARIABLES
from .engine.runner import run_sweep
from .engine.store import FORMAT_VERSION, MANIFEST, DamagedStore, load_store, read_manifest
from .runtime import precision
from .simulation.divergence import DIVERGENCE_REASONS
from .simulation.loop import simulate_jit


def _scenario(scenario, overrides) -> Scenario:
    if isinstance(scenario, str | Path):
        return Scenario.from_yaml(scenario, list(overrides))
    scenario = Scenario.coerce(scenario)
    if overrides:
        from .config.files import apply_overrides

        scenario = Scenario.from_mapping(
            apply_overrides(scenario.to_dict(only_set=True), list(overrides), "<overrides>"),
            "<overrides>",
        )
    return scenario


def run(
    scenario: Scenario | Mapping | str | Path | None = None, overrides: list[str] = ()
) -> xr.Dataset:
    """Simulate one scenario with its trajectory kept.

    **Arguments:**

    - ``scenario``: a :class:`Scenario`, a mapping of scenario keys (nested or dotted), the
      path of a scenario file, or None for the paper's section 6.
    - ``overrides``: ``dotted.key=value`` strings applied on top (as ``--set`` does).

    **Returns:**

    An ``xarray.Dataset`` over ``time`` (one row per sensor sample): ``X``, ``X_hat``, ``u``,
    ``sigma``, ``y_meas``, ``reference``, ``rotor_speed``, and the metrics and divergence flags
    as scalar variables, the variables of ``trajectory.nc`` and the keys of ``metrics.json``
    (``success`` apart: evaluate it with :func:`quadjax.success`). Its attributes hold the
    scenario (``scenario``, YAML), the success thresholds and the precision it ran in.
    """
    scenario = _scenario(scenario, overrides)
    params, spec = scenario.params(), scenario.spec(save_trajectory=True)
    result = simulate_jit(params, jax.random.key(scenario.seed), spec)
    result = jax.device_get(jax.block_until_ready(result))
    stored = {*metric_units(), *FLAG_VARIABLES}  # not the tuning cost terms
    outcomes = {name: value for name, value in result.metrics.items() if name in stored}
    outcomes[NOISE_VARIABLE] = params.noise_std
    ds = trajectory_dataset(
        jax.tree.map(lambda leaf: leaf[None], result.trajectory),
        outcomes,
        jax.tree.map(lambda leaf: leaf[None], params.plant),
        scenario.sensor.rate_hz,
        attrs={
            **provenance_attrs(scenario.success_criterion(), precision(spec)),
            "scenario": scenario.to_yaml(),
        },
    )
    reason = DIVERGENCE_REASONS[int(ds["divergence_reason"])]
    ds.attrs["summary"] = (
        f"diverged ({reason} at t = {float(ds['divergence_time']):.2f} s)"
        if bool(ds["diverged"])
        else "completed"
    )
    return ds


def write_run(
    scenario: Scenario | Mapping | str | Path | None, out_dir: str | Path, title: str | None = None
) -> dict:
    """Run a scenario and write ``trajectory.nc``, ``metrics.json``, ``config.yaml`` and the
    figures into ``out_dir``; returns ``{"metrics", "figures", "dataset"}``."""
    from .plotting import plot_paper_figures, plot_trajectory_summary

    scenario = Scenario.coerce(scenario)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ds = run(scenario)
    ds.to_netcdf(out_dir / "trajectory.nc")
    metrics = metrics_dict(ds)
    metrics["success"] = bool(success(ds))
    metrics = dict(sorted(metrics.items()))
    doc = {"metrics": metrics, "units": {k: v for k, v in metric_units().items() if k in metrics}}
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out_dir / "config.yaml").write_text(scenario.to_yaml())
    figures = plot_paper_figures(ds, out_dir, title=title)
    figures.append(plot_trajectory_summary(ds, out_dir / "summary.png"))
    return {"metrics": metrics, "figures": figures, "dataset": ds}


def sweep(
    study: Mapping | str | Path | Study,
    out: str | Path | None = None,
    overrides: list[str] = (),
    chunk_size: int = 1024,
    force: bool = False,
    progress: bool | None = False,
    spmd: bool = False,
) -> xr.Dataset:
    """Run a Monte-Carlo study and return its dataset.

    **Arguments:**

    - ``study``: the path of a study file, or a mapping in the study-file form (``axes``,
      ``n_seeds``, ``scenario``, ...; its ``base`` is relative to the working directory).
    - ``out``: a folder to write the results to, resumably, exactly as ``quadjax sweep --out``
      does (an interrupted call resumes where it stopped); None computes in memory.
    - ``overrides``: ``key=value`` strings, as ``--set``.
    - ``chunk_size``, ``force``, ``progress``, ``spmd``: as the command line's options.

    **Returns:**

    The ``results.zarr`` dataset: every metric, the divergence flags and ``noise_std`` over the
    grid dimensions (one per axis, named by its dotted key) and ``seed``, loaded in memory.
    Evaluate success with :func:`quadjax.success`.
    """
    if not isinstance(study, Study):
        study = load_study(study, list(overrides))
    if out is not None:
        report = run_sweep(study, Path(out), chunk_size=chunk_size, force=force,
                           progress=progress, spmd=spmd)  # fmt: skip
        return open_results(report.out)
    folder = Path(tempfile.mkdtemp(prefix="quadjax-sweep-"))
    try:
        run_sweep(study, folder / "out", chunk_size=chunk_size, progress=progress, spmd=spmd)
        return open_results(folder / "out")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _check_format(ds: xr.Dataset, path: Path) -> None:
    found = ds.attrs.get("format")
    if found == FORMAT_VERSION:
        return
    try:
        writer = json.loads(ds.attrs.get("versions", "{}")).get("quadjax", "an older version")
    except ValueError:
        writer = "an older version"
    raise ResultsError(
        f"{path}: written by quadjax {writer} (results format {found or 1}); this version reads "
        f"format {FORMAT_VERSION}: rerun the study with --force to recompute it"
    )


def folder_kind(path: str | Path) -> str:
    """What a folder holds: ``sweep``, ``unfinished sweep``, ``run``, ``tuning``, ``missing``
    or ``other`` (a sweep in an older results format is a ``sweep``: opening it says so)."""
    path = Path(path)
    if not path.exists():
        return "missing"
    if (path / "results.zarr").exists():
        return "sweep"
    if (path / MANIFEST).exists():
        return "unfinished sweep"
    if (path / "trajectory.nc").exists():
        return "run"
    if (path / "tune.yaml").exists() or (path / "checkpoints").is_dir():
        return "tuning"
    return "other"


def _not_results(path: Path, kind: str, wanted: str) -> ResultsError:
    """The one line for a folder that holds something else than ``wanted`` (``results``,
    ``sweep`` or ``trajectories``)."""
    if kind == "missing":
        return ResultsError(f"{path}: no such results file or folder")
    if kind == "unfinished sweep":
        manifest = read_manifest(path)
        parts = len(list((path / "parts").glob("chunk-*.npz")))
        chunks = -(-manifest.get("n_trajectories", 0) // max(manifest.get("chunk_size", 1), 1))
        return ResultsError(
            f"{path}: an unfinished sweep ({parts} of {chunks} chunks done): finish it with "
            f"quadjax sweep {path} (it resumes where it stopped)"
        )
    if kind == "tuning":
        return ResultsError(
            f"{path}: holds a tuning run (tune.yaml), not simulation results: its results are "
            "tuned.yaml, history.csv and heldout.csv (quadjax.Scenario.from_yaml reads tuned.yaml)"
        )
    if kind == "run" and wanted != "results":
        return ResultsError(
            f"{path}: holds one run of a scenario (trajectory.nc), not a sweep: quadjax plot draws "
            "a sweep's results (quadjax run wrote this run's figures beside it)"
        )
    if kind == "sweep" and wanted == "trajectories":
        return ResultsError(
            f"{path}: the sweep kept no trajectories (its study has keep_trajectories: 0); "
            "set keep_trajectories and rerun the sweep to keep some"
        )
    return ResultsError(
        f"{path}: holds no quadjax results (expected results.zarr of a sweep or trajectory.nc "
        "of a run)"
    )


def _load_checked(path: Path, folder: Path) -> xr.Dataset:
    """Load a store variable by variable, so that a damaged one is named with its remedy."""
    remedy = (
        f"rebuild it from the sweep's parts with quadjax sweep {folder} --repair"
        if (folder / MANIFEST).exists()
        else "rerun what wrote it"
    )
    try:
        return load_store(path)
    except DamagedStore as exc:
        if exc.variable is None:
            raise ResultsError(f"{path}: cannot be opened ({exc.detail}); {remedy}") from None
        raise ResultsError(
            f"{path}: variable {exc.variable!r} cannot be read ({exc.detail}); {remedy}"
        ) from None


def open_results(path: str | Path, trajectories: bool = False) -> xr.Dataset:
    """Open a results folder as a dataset (loaded in memory).

    **Arguments:**

    - ``path``: a sweep's output folder (``results.zarr``), or a run's (``trajectory.nc``), or
      the path of either file.
    - ``trajectories``: for a sweep, open its kept trajectories (``trajectories.nc``) instead.

    **Returns:** the ``xarray.Dataset``. Raises :class:`ResultsError`, one line naming the folder,
    for a folder that holds something else (a tuning run, an unfinished sweep, nothing of
    quadjax's: it says which), results in a format this version does not read, or a store that
    cannot be read (it names the store, the variable and the remedy).
    """
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    if path.is_dir():
        kind = folder_kind(path)
        names = ["trajectories.nc"] if trajectories else ["results.zarr", "trajectory.nc"]
        found = next((path / n for n in names if (path / n).exists()), None)
        if found is None:
            raise _not_results(path, kind, "trajectories" if trajectories else "results")
        path = found
    if not path.exists():
        raise ResultsError(f"{path}: no such results file or folder")
    if path.suffix not in (".zarr", ".nc"):
        raise ResultsError(f"{path}: not a results store (expected a .zarr folder or a .nc file)")
    ds = _load_checked(path, folder)
    if path.suffix == ".zarr":
        _check_format(ds, path)
    elif "success_criterion" not in ds.attrs:
        raise ResultsError(
            f"{path}: written by an older quadjax (no success criterion stored); rerun it"
        )
    return ds


def open_sweep(path: str | Path) -> xr.Dataset:
    """:func:`open_results` for a sweep's folder only (a run's folder is refused, saying so)."""
    path = Path(path)
    kind = folder_kind(path) if path.is_dir() else "sweep"
    if kind not in ("sweep",):
        raise _not_results(path, kind, "sweep")
    return open_results(path)


def plot(
    results: str | Path,
    x: str | None = None,
    y: str | None = None,
    metric: str | None = None,
    where: Mapping[str, float] | None = None,
    levels: tuple[float, ...] = (0.5, 0.9),
    confidence: float = 0.95,
    fmt: str = "png",
    theorem1: bool = False,
    certificate: bool = False,
    **thresholds,
) -> dict:
    """Figures, their CSVs and the HTML report of a sweep's results folder.

    **Arguments:**

    - ``results``: a sweep's output folder.
    - ``x``, ``y``, ``metric``, ``where``, ``levels``, ``confidence``, ``fmt``: as in
      :func:`quadjax.plotting.heatmaps.plot_cells` (``quadjax plot``'s options).
    - ``theorem1``: also evaluate the paper's Theorem 1 on the study's trajectories (with and
      without noise) and write ``RESULTS/theorem1.csv`` (kept, and reused while the study's
      hash is unchanged); a study of another observer than the paper's raises
      :class:`~quadjax.analysis.theorem1.NotApplicable`.
    - ``certificate``: also evaluate the local certificate at every grid point (the noise-free
      one-period map's spectral radius at the reference and a sampled level set,
      :func:`quadjax.engine.certificates.local_certificate_table`) and write
      ``RESULTS/certificate.csv`` (kept, and reused while the study's hash is unchanged); the
      success heatmaps mark the locally stable cells. An adaptive map gets it at every point,
      without level sets, beside the point's seeds and decisions (:func:`adaptive_certificate`).
    - ``**thresholds``: success thresholds overriding the study's.

    **Returns:** ``{"figures": [...], "report": path, "theorem1": table or None,
    "certificate": table or None}``; figures go to ``RESULTS/figures/``, the report to
    ``RESULTS/report.html``.
    """
    from .engine.pilot import read_pilot
    from .plotting.heatmaps import check_plot_options, plot_cells
    from .plotting.report import describe, write_report

    results = Path(results)
    ds = open_sweep(results)
    if "adaptive" in ds.attrs:
        return _plot_adaptive(results, ds, where, levels, fmt, theorem1, certificate)
    check_plot_options(ds, x, y, metric, where, levels, confidence, fmt)  # before writing
    theorem1_result = summary = None
    if theorem1:
        theorem1_result, summary = theorem1_table(results, ds, max(levels))
        grid = [d for d in ds["diverged"].dims if d != "seed"]
        certified = np.asarray(theorem1_result["certified"], bool).reshape(
            [ds.sizes[d] for d in grid]
        )
        ds = ds.assign(certified=(grid, certified))  # outlined on the success heatmaps
    local = local_summary = None
    if certificate:
        local, local_summary = local_certificate(results, ds, max(levels), **thresholds)
        grid = [d for d in ds["diverged"].dims if d != "seed"]
        stable = np.asarray(local["locally_stable"], bool).reshape([ds.sizes[d] for d in grid])
        ds = ds.assign(locally_stable=(grid, stable))  # marked on the success heatmaps
    figures_dir = results / "figures"
    made = plot_cells(ds, figures_dir, x, y, metric, where, levels, confidence, fmt,
                      also=["png"], with_tables=True, **thresholds)  # fmt: skip
    paths = [path for path, _, _ in made]
    captions = [
        (path.with_suffix(".png"), describe(table, quantity)) for path, table, quantity in made
    ]
    if TWIN_FLAG in ds:  # run beside the state-feedback twin: the recovery of its region
        from .plotting.separation import plot_recovery

        formats = dict.fromkeys([fmt, "png"])  # the report shows the png
        recovery, figure = plot_recovery(ds, results / "recovery.csv",
                                         [figures_dir / f"recovery.{f}" for f in formats],
                                         **thresholds)  # fmt: skip
        if figure is not None:
            paths.append(figure)
            captions.append((figure.with_suffix(".png"), _recovery_caption(recovery)))
    pilot = read_pilot(results)
    report = write_report(ds, results / "report.html", captions, theorem1_result, summary, pilot,
                          _unread_axes(results), local=local, local_summary=local_summary)  # fmt: skip
    return {"figures": paths, "report": report, "theorem1": theorem1_result, "certificate": local}


TWIN_FLAG = "twin_diverged"  # in the results of a study run beside its state-feedback twin


def _recovery_caption(table) -> str:
    """What the recovery figure shows, with its extremes (from RESULTS/recovery.csv)."""
    known = table.dropna(subset=["recovery_share"])
    text = ("Share of the state-feedback twin's successes that output feedback also succeeds on "
            "(P(output feedback succeeds | twin succeeds), exact 95 % intervals shaded), and "
            "the median over the pairs of the largest distance between the two positions.")  # fmt: skip
    if len(known):
        text += (f" Across cells the share runs from {known['recovery_share'].min():.2f} to "
                 f"{known['recovery_share'].max():.2f}; the table is recovery.csv.")  # fmt: skip
    return text


def _plot_adaptive(results: Path, ds: xr.Dataset, where, levels, fmt, theorem1,
                   certificate=False) -> dict:  # fmt: skip
    """The figures and report of an adaptive map (:mod:`quadjax.plotting.adaptive`)."""
    from .analysis.cells import SelectionError
    from .analysis.region import adaptive_section
    from .engine.pilot import read_pilot
    from .plotting.adaptive import plot_adaptive
    from .plotting.report import write_report

    adaptive = adaptive_section(ds)
    if theorem1:
        raise ResultsError(f"{results}: --theorem1 reads a grid's points; an adaptive map has none")
    if fmt not in ("png", "svg", "pdf"):
        raise SelectionError(f"--format {fmt}: expected png, svg or pdf")
    for key in where or {}:
        if key not in adaptive.axes:
            raise SelectionError(f"--where {key}: not an axis of the map; axes: "
                                 f"{', '.join(adaptive.axes)}")  # fmt: skip
        low, high = adaptive.axes[key].bounds
        if not low <= float(where[key]) <= high:
            raise SelectionError(f"--where {key}={where[key]}: outside the box "
                                 f"[{low:g}, {high:g}]")  # fmt: skip
    chosen = [level for level in levels if level in adaptive.levels] or adaptive.levels
    made = plot_adaptive(ds, results / "figures", chosen, where, fmt)
    table = local = summary = None
    if certificate:
        table, local, summary = adaptive_certificate(results, ds, adaptive)
    report = write_report(ds, results / "report.html", made, pilot=read_pilot(results),
                          adaptive=json.loads(ds.attrs["adaptive"]), local=local,
                          local_summary=summary)  # fmt: skip
    return {
        "figures": [path for path, _ in made],
        "report": report,
        "theorem1": None,
        "certificate": table,
    }


@contextlib.contextmanager
def _kept_certificate(results: Path, ds: xr.Dataset, compute):
    """``RESULTS/certificate.csv`` as a table: read back where its marker names this study's
    hash and the certificate's version, else ``compute()``; the caller adds its columns inside
    the block, and the table and marker are written when it ends."""
    import pandas as pd

    from .engine.certificates import CERTIFICATE_VERSION

    path, marker = results / "certificate.csv", results / ".certificate.hash"
    study_hash = f"{ds.attrs.get('study_hash', '')} certificate-{CERTIFICATE_VERSION}"
    if path.exists() and marker.exists() and marker.read_text() == study_hash:
        table = pd.read_csv(path, keep_default_na=False, na_values=[""])
        table["not_applicable"] = table["not_applicable"].fillna("")
    else:
        table = compute()
        marker.unlink(missing_ok=True)
    yield table
    table.to_csv(path, index=False)
    marker.write_text(study_hash)


def adaptive_certificate(results: Path, ds: xr.Dataset, adaptive, level: float = 0.9):
    """An adaptive map's ``RESULTS/certificate.csv`` (computed, or reused for the same study
    hash): each point's certificate (no level sets) beside its seeds, successes and decisions;
    a count table of certified points by their decision at ``level``, and a summary sentence."""
    import pandas as pd

    from .engine.adaptive import points_table
    from .engine.certificates import adaptive_certificate_table

    points = points_table(ds, adaptive)

    def compute():
        values = {key: points[key].to_numpy() for key in adaptive.axes}
        return adaptive_certificate_table(load_study(results / "study.yaml"), values)

    with _kept_certificate(results, ds, compute) as table:
        for column in points.columns:
            if column not in adaptive.axes:
                table[column] = points[column].to_numpy()
    stable = table["locally_stable"].astype(bool)
    applicable = table["not_applicable"] == ""
    decision = f"label_{level:g}" if f"label_{level:g}" in table else None
    counts = None
    sentence = (
        f"The local certificate (no level sets) holds at {int(stable.sum())} of {len(table)} "
        f"points of the map; {int((applicable & ~stable).sum())} applicable points are not "
        f"locally stable, {int((~applicable).sum())} not applicable"
    )
    if decision is not None:
        groups = table.assign(stable=stable).groupby(decision)["stable"]
        counts = pd.DataFrame({f"decision at {level:g}": list(groups.groups),
                               "points": groups.size().to_numpy(),
                               "locally stable": groups.sum().to_numpy().astype(int)})  # fmt: skip
        holds = table[decision] == "holds"
        fails = table[decision] == "fails"
        sentence += (f". Of the {int(holds.sum())} points decided to succeed at least "
                     f"{level:.0%} of the time it certifies {int((stable & holds).sum())}, of the "
                     f"{int(fails.sum())} decided below, {int((stable & fails).sum())}")  # fmt: skip
    return table, counts, sentence + "."


def _unread_axes(results: Path) -> dict[str, list[str]]:
    """The axes each variant of the folder's study does not read (empty if it cannot say)."""
    import warnings

    from .config.files import ConfigError, ConfigWarning

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConfigWarning)
            return load_study(results / "study.yaml").unread_axes()
    except ConfigError:
        return {}


def local_certificate(results: Path, ds: xr.Dataset, level: float = 0.9, **thresholds):
    """``RESULTS/certificate.csv`` (computed, or reused for the same study hash) with each grid
    point's empirical ``success_rate``, and a summary sentence."""
    from .analysis.success import success, valid_mask
    from .engine.certificates import local_certificate_table

    compute = lambda: local_certificate_table(load_study(results / "study.yaml"))  # noqa: E731
    with _kept_certificate(results, ds, compute) as table:
        rate = success(ds, **thresholds).sum("seed") / valid_mask(ds).sum("seed")
        table["success_rate"] = np.asarray(rate.values).ravel()
    applicable = table["not_applicable"] == ""
    stable = table["locally_stable"].astype(bool)
    reasons = sorted(set(table.loc[~applicable, "not_applicable"]))
    succeeds = table["success_rate"] >= level
    summary = (
        f"The local certificate (the noise-free one-period map's spectral radius at the reference "
        f"below 1) holds at {int(stable.sum())} of {len(table)} grid points; "
        f"{int((applicable & ~stable).sum())} applicable points are not locally stable, "
        f"{int((~applicable).sum())} not applicable"
        + (f" ({'; '.join(reasons)})" if reasons else "")
        + f". Of the {int(succeeds.sum())} points with an empirical success rate of at least "
        f"{level:.0%}, it certifies {int((stable & succeeds).sum())}; it certifies "
        f"{int((stable & ~succeeds).sum())} below that rate (a local claim, noise-free: the runs "
        "start farther and are noisy)."
    )
    return table, summary


def theorem1_table(results: Path, ds: xr.Dataset, level: float = 0.9):
    """``RESULTS/theorem1.csv`` (computed, or reused for the same study hash) and a summary."""
    import pandas as pd

    from .analysis.theorem1 import certified_table
    from .engine.certificates import theorem1_evaluations

    path = results / "theorem1.csv"
    marker = results / ".theorem1.hash"
    study_hash = ds.attrs.get("study_hash", "")
    if path.exists() and marker.exists() and marker.read_text() == study_hash:
        table = pd.read_csv(path)
    else:
        study = load_study(results / "study.yaml")
        noisy, quiet = (certified_table(study, values) for values in theorem1_evaluations(study))
        table = noisy.copy()
        for column in ("gamma_theta", "G", "certified", "success_rate"):
            table[f"{column}_noise_free"] = quiet[column].values
        table.to_csv(path, index=False)
        marker.write_text(study_hash)
    stable = table["success_rate"] >= level
    certified = table["certified"].astype(bool)
    share = float(certified[stable].mean()) if stable.any() else float("nan")
    failed = int((certified & ~stable).sum())
    failed_quiet = int(
        (
            table["certified_noise_free"].astype(bool) & (table["success_rate_noise_free"] < level)
        ).sum()
    )
    summary = (
        f"Theorem 1 certifies {int(certified.sum())} of {len(table)} grid points "
        f"({int(table['certified_noise_free'].astype(bool).sum())} without noise); of the "
        f"{int(stable.sum())} points with an empirical success rate of at least {level:.0%}, it "
        f"certifies {share:.0%}. Certified points that fail that rate: {failed} with noise, "
        f"{failed_quiet} without."
    )
    return table, summary


def tune(
    tuning: Mapping | str | Path,
    out: str | Path | None = None,
    overrides: list[str] = (),
    force: bool = False,
    progress: bool | None = False,
):
    """Tune gains as ``quadjax tune`` does, and return the run's result.

    **Arguments:**

    - ``tuning``: the path of a tuning file, or a mapping in its form (``free``, ``objective``,
      ``train``, ...; its ``base`` is relative to the working directory).
    - ``out``: the output folder (default ``results/<name>``); an interrupted call resumes
      from its checkpoints.
    - ``overrides``: ``key=value`` strings, as ``--set`` (``steps=20``, ``train.n_seeds=256``).
    - ``force``: start over in a folder that holds another tuning run.

    **Returns:**

    A :class:`quadjax.tuning.optimize.TuneResult`: ``runs`` (each method's history, best point
    and wall time), ``table`` (the held-out test rows: paper, start, tuned) and ``files``
    (``tuned.yaml``, ``history.csv``, ``heldout.csv``, ``test_trajectories.csv``,
    ``learning_curves.png``, ``report.html``). ``Scenario.from_yaml(result.out / "tuned.yaml")`` is the tuned scenario.
    """
    from .tuning.config import load_tuning
    from .tuning.optimize import tune as run_tuning

    tuning = load_tuning(tuning, list(overrides))
    out = Path(out) if out is not None else Path("results") / tuning.config.name
    return run_tuning(tuning, out, force=force, progress=progress)
