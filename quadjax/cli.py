"""Command-line interface: ``quadjax demo | run | reproduce | sweep | tune | plot | validate | bench``.

Bad input ends with one line on stderr, ``quadjax: error: FILE: key: problem``, and exit status 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Monte-Carlo studies of a high-gain observer + sliding-mode controller for a quadrotor.",
)

SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a key: --set observer.theta=4 (repeatable)."),
]


@app.callback()
def _setup() -> None:
    """Before JAX starts: 64-bit floats, one CPU device per core, the compilation cache."""
    from .runtime import configure_from_environment

    configure_from_environment()


def _fail(message: str) -> None:
    typer.echo(f"quadjax: error: {message}", err=True)
    raise typer.Exit(2)


def _print_metrics(label: str, metrics: dict) -> None:
    keys = [
        "final_position_error", "final_yaw_error", "settling_time_position", "settling_time_yaw",
        "position_rms_window", "estimation_rms_position", "peak_tilt", "peak_thrust",
    ]  # fmt: skip
    status = (
        f"DIVERGED ({metrics['divergence_reason']} at t={metrics['divergence_time']:.2f} s)"
        if metrics["diverged"]
        else "ok"
    )
    typer.echo(f"{label}: {status}")
    for key in keys:
        value = metrics[key]
        typer.echo(f"  {key:<24} {'n/a' if value is None else f'{value:.4g}'}")


def _run_config(path: Path | None, overrides: list[str], out: Path, title: str) -> dict:
    from .api import write_run
    from .config.files import ConfigError
    from .config.scenario import load_scenario

    try:
        config = load_scenario(path, overrides)
    except ConfigError as exc:
        _fail(str(exc))
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        _fail(f"{out}: output folder is not writable ({exc.strerror})")
    result = write_run(config, out, title=title)
    _print_metrics(title, result["metrics"])
    typer.echo(
        f"  wrote {out}/trajectory.nc, metrics.json, config.yaml, {len(result['figures'])} figures"
    )
    return result


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help="Scenario YAML file.")],
    set_: SetOption = None,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("results/run"),
) -> None:
    """Run one scenario; write trajectory.nc, metrics.json, config.yaml and figures."""
    _run_config(config, set_ or [], out, title=config.stem)


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("results/paper"),
    set_: SetOption = None,
) -> None:
    """Reproduce the paper's section 6 (configs/paper.yaml) with and without sensor noise."""
    from .config.files import shipped_config

    paper = shipped_config("paper.yaml")
    overrides = set_ or []
    _run_config(paper, overrides, out, title="paper (noise 0.2)")
    _run_config(
        paper, [*overrides, "sensor.noise_std=0"], out / "noise_free", title="paper (noise-free)"
    )


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Folder for paper/ and demo/.")] = Path("results"),
    seeds: Annotated[
        int | None,
        typer.Option(
            min=1, help="Noise seeds per cell of the sweep (default: configs/demo.yaml's)."
        ),
    ] = None,
) -> None:
    """The built-in default study: the paper reproduced, a separation-region sweep (Theta x
    initial-error size), its heatmaps, Theorem 1 evaluated, and the HTML report."""
    import time

    from .api import plot
    from .config.files import shipped_config
    from .config.study import load_study
    from .engine.runner import run_sweep

    start = time.perf_counter()
    reproduce(out=out / "paper", set_=None)
    study = load_study(shipped_config("demo.yaml"), [] if seeds is None else [f"n_seeds={seeds}"])
    typer.echo(f"demo: sweeping {study.n_trajectories} trajectories into {out / 'demo'}")
    run_sweep(study, out / "demo", force=True)
    made = plot(out / "demo", theorem1=True)
    rates = made["figures"][0].with_suffix(".csv")
    typer.echo(
        f"demo: {len(made['figures'])} figures with their numbers in {out / 'demo' / 'figures'}"
    )
    typer.echo(f"demo: success rate per cell in {rates}")
    typer.echo(
        f"demo: done in {time.perf_counter() - start:.0f} s; open the report: {made['report']}"
    )


@app.command()
def sweep(
    study: Annotated[
        Path, typer.Argument(help="Study YAML file, or a sweep's results folder (its study.yaml).")
    ],
    set_: SetOption = None,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Output folder (default results/<name>; a results folder given as "
            "STUDY is its own)."
        ),
    ] = None,
    chunk_size: Annotated[int, typer.Option(min=1, help="Trajectories per compiled batch.")] = 1024,
    force: Annotated[
        bool, typer.Option("--force", help="Start over in an existing folder.")
    ] = False,
    spmd: Annotated[
        bool, typer.Option("--spmd", help="One program sharded over the devices (not bitwise).")
    ] = False,
    coordinator: Annotated[
        str | None, typer.Option(help="host:port of process 0, for a multi-process run.")
    ] = None,
    num_processes: Annotated[int | None, typer.Option(min=1)] = None,
    process_id: Annotated[int | None, typer.Option(min=0)] = None,
    refine: Annotated[
        bool,
        typer.Option("--refine", help="Add seeds to undecided cells (the study's refine: key)."),
    ] = False,
    repair: Annotated[
        bool,
        typer.Option(
            "--repair",
            help="Check OUT's parts and stores; recompute only what is damaged or missing.",
        ),
    ] = False,
) -> None:
    """Run a Monte-Carlo study; resume it if OUT already holds part of it."""
    from .config.files import ConfigError
    from .config.study import load_study
    from .engine.store import MANIFEST, StoreError

    if study.is_dir():
        if not (study / "study.yaml").exists() or not (study / MANIFEST).exists():
            _fail(f"{study}: holds no sweep (no study.yaml and {MANIFEST}); give a study file")
        out = out or study
        study = study / "study.yaml"
    try:
        spec = load_study(study, set_ or [])
        if refine and spec.adaptive is not None:
            _fail(f"{study}: --refine adds seeds to a grid's cells; an adaptive map (adaptive:) "
                  "decides its points sequentially already")  # fmt: skip
        if refine and spec.config.refine is None:
            spec = load_study(study, [*(set_ or []), "refine={}"])
    except ConfigError as exc:
        _fail(str(exc))
    if coordinator is not None or num_processes is not None:
        _start_distributed(coordinator, num_processes, process_id)
    from .analysis.summary import success_by_axis
    from .engine.runner import run_sweep

    out = out or Path("results") / spec.config.name
    try:
        report = run_sweep(spec, out, chunk_size=chunk_size, force=force, spmd=spmd,
                           repair=repair)  # fmt: skip
    except StoreError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        typer.echo(
            f"quadjax: interrupted; finished chunks are kept in {out}/parts, "
            "rerun the same command to resume",
            err=True,
        )
        raise typer.Exit(130) from None
    for line in report.repaired or []:
        typer.echo(f"repair: {line}")
    rate = report.computed / report.wall_time_s if report.computed else float("nan")
    typer.echo(
        f"{spec.config.name}: {report.n_trajectories} trajectories "
        f"({report.computed} computed now, {rate:.1f} traj/s)"
    )
    if report.dataset_path is not None and spec.adaptive is not None:
        import xarray as xr

        with xr.open_zarr(report.dataset_path) as ds:
            for line in _map_lines(ds, spec.adaptive):
                typer.echo(line)
        typer.echo(f"wrote {report.dataset_path}, {out}/points.csv, {out}/study.yaml")
    elif report.dataset_path is not None:
        import xarray as xr

        with xr.open_zarr(report.dataset_path) as ds:
            for line in success_by_axis(ds, spec):
                typer.echo(line)
            if "valid" in ds:
                used, most = int(ds["valid"].sum()), int(ds["n"].max())
                uniform = spec.n_points * most
                typer.echo(
                    f"refinement: {used} trajectories, {int(ds['n'].min())}-{most} per cell; a "
                    f"uniform grid of {most} seeds needs {uniform} ({uniform - used} saved)"
                )
        typer.echo(f"wrote {report.dataset_path}, {out}/summary.csv, {out}/study.yaml")


def _map_lines(ds, adaptive) -> list[str]:
    """What an adaptive map found: its points, their seeds and their decisions per level."""
    import collections
    import json

    info = json.loads(ds.attrs["adaptive"])
    n = ds["n"].values
    lines = [
        f"map: {info['points']} points ({info['initial_points']} initial, {info['rounds']} "
        f"rounds), {int(n.min())}-{int(n.max())} seeds a point; stopped: {info['stop']}"
    ]
    for level in adaptive.levels:
        counts = collections.Counter(ds[f"label_{level:g}"].values.tolist())
        said = ", ".join(f"{label} {counts.get(label, 0)}" for label in
                         ("holds", "fails", "undecided"))  # fmt: skip
        lines.append(f"  level {level:g}: {said}")
    return lines


@app.command()
def tune(
    tuning: Annotated[Path, typer.Argument(help="Tuning YAML file.")],
    set_: SetOption = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default results/<name>).")
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Start over in a folder holding another run.")
    ] = False,
) -> None:
    """Tune gains (optax through the solve, or CMA-ES); resume from OUT's checkpoints."""
    from .config.files import ConfigError
    from .tuning.config import load_tuning

    try:
        spec = load_tuning(tuning, set_ or [])
    except ConfigError as exc:
        _fail(str(exc))
    from .tuning.optimize import TuneError
    from .tuning.optimize import tune as run_tuning
    from .tuning.report import summary_lines

    out = out or Path("results") / spec.config.name
    try:
        result = run_tuning(spec, out, force=force, progress=None)
    except TuneError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        typer.echo(
            f"quadjax: interrupted; checkpoints are kept in {out}/checkpoints, "
            "rerun the same command to resume",
            err=True,
        )
        raise typer.Exit(130) from None
    for method, run in result.runs.items():
        typer.echo(
            f"{method}: {run.step} steps, {run.trajectories} training trajectories, "
            f"best validation cost {run.best_validation:.4g} (step {run.best_step}), "
            f"{run.wall_s:.1f} s" + (", stopped early" if run.stopped_early else "")
        )
    typer.echo(f"held-out test set ({spec.config.test.n_seeds} seeds):")
    for line in summary_lines(result):
        typer.echo(line)
    typer.echo(f"  wrote {out}/tuned.yaml, history.csv, heldout.csv, report.html")


def _start_distributed(coordinator, num_processes, process_id) -> None:
    import jax

    # Collectives across CPU processes (the final barrier); no effect on GPU backends.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
    )


@app.command()
def plot(
    results: Annotated[Path, typer.Argument(help="A sweep's output folder.")],
    x: Annotated[str | None, typer.Option("--x", help="Axis along x (a dotted key).")] = None,
    y: Annotated[str | None, typer.Option("--y", help="Axis along y.")] = None,
    metric: Annotated[
        str | None, typer.Option(help="Also draw this metric's median and 95th percentile.")
    ] = None,
    where: Annotated[
        list[str] | None, typer.Option("--where", help="Fix an axis: --where key=value.")
    ] = None,
    level: Annotated[
        list[float] | None, typer.Option("--level", help="Success level (repeatable).")
    ] = None,
    confidence: Annotated[float, typer.Option(help="Confidence of the intervals.")] = 0.95,
    format_: Annotated[str, typer.Option("--format", help="png, svg or pdf.")] = "png",
    theorem1: Annotated[
        bool, typer.Option("--theorem1", help="Evaluate the paper's Theorem 1 (simulates again).")
    ] = False,
    certificate: Annotated[
        bool,
        typer.Option(
            "--certificate",
            help="Evaluate the local certificate (one-period "
            "map at the reference) at every grid point (every point of an adaptive map, without "
            "level sets): RESULTS/certificate.csv.",
        ),
    ] = False,
) -> None:
    """Heatmaps (with their CSVs) and the HTML report of a sweep's results."""
    from .analysis.theorem1 import NotApplicable
    from .api import ResultsError, plot
    from .config.files import ConfigError

    fixed = {}
    for item in where or []:
        key, sep, value = item.partition("=")
        try:
            float(value)
        except ValueError:
            if key.strip() != "variant":
                _fail(f"--where {item}: expected key=number (or variant=LABEL)")
        fixed[key.strip()] = value.strip()  # as typed: an error message quotes it
        if not sep:
            _fail(f"--where {item}: expected key=number")
    if format_ not in ("png", "svg", "pdf"):
        _fail(f"--format {format_}: expected png, svg or pdf")
    try:
        made = plot(results, x, y, metric, fixed, tuple(level or (0.5, 0.9)), confidence,
                    format_, theorem1, certificate)  # fmt: skip
    except (ConfigError, ResultsError, NotApplicable) as exc:  # SelectionError is a ConfigError
        _fail(str(exc))
    except OSError as exc:  # the folder or a figure cannot be written
        _fail(f"{exc.filename or results}: cannot write ({exc.strerror or exc})")
    typer.echo(f"wrote {len(made['figures'])} figures and their CSVs to {results}/figures/")
    if made["theorem1"] is not None:
        typer.echo(f"wrote {results}/theorem1.csv")
    if made["certificate"] is not None:
        typer.echo(f"wrote {results}/certificate.csv")
    typer.echo(f"report: {made['report']}")


def _drawn_phrase(randomize) -> str:
    return f"; drawn per seed: {', '.join(sorted(randomize))}" if randomize else ""


@app.command()
def validate(
    path: Annotated[Path, typer.Argument(help="Study, tuning or scenario YAML file.")],
    set_: SetOption = None,
) -> None:
    """Check a study, tuning or scenario file without running it."""
    from .config.files import ConfigError, read_yaml
    from .config.scenario import load_scenario
    from .config.study import StudyConfig, load_study
    from .tuning.config import load_tuning

    try:
        data = read_yaml(path)
        study_only = set(StudyConfig.model_fields) - {"seed", "metrics"}
        is_study = isinstance(data, dict) and bool(set(data) & study_only)
        if isinstance(data, dict) and "free" in data:
            spec = load_tuning(path, set_ or [])
            typer.echo(
                f"{path}: ok: tuning {spec.config.name!r}, {spec.gains.size} free values "
                f"({', '.join(g.key for g in spec.gains.free)}), {' and '.join(spec.config.methods)}"
                + _drawn_phrase(spec.config.randomize)
            )
        elif is_study and isinstance(data.get("adaptive"), dict):
            spec = load_study(path, set_ or [])
            box = spec.adaptive
            typer.echo(
                f"{path}: ok: adaptive map {spec.config.name!r} over {', '.join(box.axes)}: "
                f"{box.initial} initial points x {spec.config.n_seeds} seeds, up to "
                f"{box.budget} trajectories, levels {', '.join(f'{v:g}' for v in box.levels)}"
            )
        elif is_study:
            spec = load_study(path, set_ or [])
            shape = " x ".join(f"{d.name}[{d.size}]" for d in spec.dimensions) or "1 point"
            typer.echo(
                f"{path}: ok: study {spec.config.name!r}, {shape} x {spec.config.n_seeds} seeds "
                f"= {spec.n_trajectories} trajectories" + _drawn_phrase(spec.config.randomize)
            )
            for label, keys in spec.unread_axes().items():
                if keys and spec.n_variants > 1:
                    typer.echo(f"  variant {label} does not read the axes {', '.join(keys)}")
        else:
            load_scenario(path, set_ or [])
            typer.echo(f"{path}: ok: scenario")
    except ConfigError as exc:
        _fail(str(exc))


@app.command(
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    add_help_option=False,  # --help passes through to the benchmark's own
)
def bench(ctx: typer.Context) -> None:
    """Run the benchmark (the package studies/benchmark of a source checkout); options pass
    through (quadjax bench --help lists them)."""
    import runpy

    for root in (Path.cwd(), Path(__file__).resolve().parent.parent):
        package = root / "studies" / "benchmark"
        if (package / "__main__.py").exists():
            sys.argv = [str(package), *ctx.args]
            runpy.run_path(str(package), run_name="__main__")
            return
    _fail("studies/benchmark/ not found: run quadjax bench from a quadjax source checkout")


_default_showwarning = None


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    from .config.files import ConfigWarning

    if issubclass(category, ConfigWarning):
        print(f"quadjax: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


def main() -> None:
    import warnings

    from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError

    global _default_showwarning
    _default_showwarning = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        code = app(standalone_mode=False, prog_name="quadjax")
    except NoArgsIsHelpError as exc:  # `quadjax` alone: the help
        exc.show()
        sys.exit(2)
    except UsageError as exc:  # an unknown option, a value of the wrong type, a missing argument
        where = exc.ctx.command_path if exc.ctx is not None else "quadjax"
        message = " ".join(exc.format_message().split())
        typer.echo(f"quadjax: error: {where}: {message} (see {where} --help)", err=True)
        sys.exit(2)
    except ClickException as exc:
        typer.echo(f"quadjax: error: {' '.join(exc.format_message().split())}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        typer.echo("quadjax: interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
