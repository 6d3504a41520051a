"""Benchmark of quadjax on the paper's scenario (10 s horizon, noise on, output feedback).

    python studies/benchmark [--quick] [--out DIR] [--only SECTION ...] [--skip SECTION ...]
                             [--batches N ...] [--horizon S] [--compare REV ...]
    quadjax bench [same options]                                  (from a source checkout)

Writes ``benchmark.json`` and ``benchmark.md`` of this run alone into DIR (default
results/benchmark), stamped with the commit, the date, the machine, the versions and the
command line; they are rewritten after each section, so that a run cut off keeps what it
measured, and list the sections not run. Sections, in order: throughput, designs,
kernel_profile, sustained, compile, demo, memory, work_precision, float32, tuning_gradient, baselines, and compare (only with
``--compare REV``: this tree against commit REV, alternating, in the same run).

JAX is set up as the command line does (64-bit unless ``QUADJAX_X64=0``, ``QUADJAX_CPU_DEVICES``
CPU devices, default one per core), with the persistent compilation cache off in this process:
only the sections that measure it use one, in their child processes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import traceback
from pathlib import Path

if not __package__:  # run as a script (python studies/benchmark, runpy.run_path): as a package
    _HERE = Path(__file__).resolve().parent
    sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != _HERE]
    sys.path.insert(0, str(_HERE.parent))
    __package__ = "benchmark"  # PEP 366: the relative imports below resolve in the package

from .common import Setup, jax_settings, solver_name  # noqa: E402

SECTIONS = (
    "throughput", "designs", "kernel_profile", "sustained", "compile", "demo", "memory",
    "work_precision", "float32", "tuning_gradient", "baselines", "compare",
)  # fmt: skip
ALIASES = {"startup": "compile", "gradient": "tuning_gradient"}  # the modules' names


class Interrupted(Exception):
    """SIGTERM (``timeout``) during a section."""


def _section(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in SECTIONS:
        raise argparse.ArgumentTypeError(f"unknown section {name!r} (one of {', '.join(SECTIONS)})")
    return name


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python studies/benchmark", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--skip", nargs="*", type=_section, default=[], help="sections to skip")
    parser.add_argument("--only", nargs="*", type=_section, default=[], help="sections to run")
    parser.add_argument("--batches", nargs="*", type=int, help="batch sizes for throughput")
    parser.add_argument("--horizon", type=float, default=10.0, help="simulated seconds (10)")
    compare = parser.add_argument_group("compare (off unless --compare is given)")
    compare.add_argument("--compare", metavar="REV", help="an earlier commit to compare with")
    compare.add_argument("--compare-seeds", type=int,
                         help="seeds of the big sweep (default 16384; --quick: 1024)")  # fmt: skip
    compare.add_argument("--repeats", type=int, default=3, help="rounds of the comparison (3)")
    compare.add_argument("--compare-precisions", nargs="+", type=int, choices=(64, 32),
                         default=[64, 32], help="bits of the compared runs (64 32)")  # fmt: skip
    compare.add_argument("--compare-set", action="append", default=[], metavar="KEY=VALUE",
                         help="a --set override passed to both trees' sweeps (repeatable)")  # fmt: skip
    compare.add_argument("--compare-current-study", action="append", default=[],
                         metavar="YAML",
                         help="a third arm: this tree again, this line added to its study")  # fmt: skip
    args = parser.parse_args(argv)
    if "compare" in args.only and not args.compare:
        parser.error("--only compare needs --compare REV")
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    return args


def statuses(args) -> dict[str, str]:
    """Each section's status before the run: ``pending`` (to run) or why it will not run."""
    out = {}
    for name in SECTIONS:
        if name in args.skip:
            out[name] = "skipped"
        elif name == "compare" and not args.compare:
            out[name] = "off: no --compare"
        elif args.only and name not in args.only:
            out[name] = "not selected: --only"
        else:
            out[name] = "pending"
    return out


def sections(args, setup: Setup) -> dict:
    """Section name -> a function that measures it."""
    from .baselines import baselines
    from .compare import compare
    from .demo import demo_times
    from .designs import designs
    from .float32 import float32_mode
    from .gradient import tuning_gradient
    from .kernel_profile import kernel_profile
    from .memory import sweep_memory
    from .startup import compile_times
    from .sustained import sustained
    from .throughput import throughput
    from .work_precision import work_precision

    quick, horizon = args.quick, setup.horizon_s
    batches = args.batches or ([1, 16, 64] if quick else [1, 16, 64, 256, 1024, 4096, 16384])
    return {
        "throughput": lambda: throughput(setup, batches),
        "designs": lambda: designs(setup, 64 if quick else 1024),
        "kernel_profile": lambda: kernel_profile(setup, 64 if quick else 1024),
        "sustained": lambda: sustained(setup, 4096 if quick else 100_000),
        "compile": lambda: compile_times(setup, piloted=2048 if quick else 10_000),
        "demo": lambda: demo_times(4 if quick else None),
        "memory": lambda: (
            [sweep_memory(1000, horizon)]
            if quick
            else [sweep_memory(10_000, horizon), sweep_memory(100_000, min(1.0, horizon))]
        ),
        "work_precision": lambda: work_precision(setup, 8 if quick else 64),
        "float32": lambda: float32_mode(setup, 8 if quick else 64),
        "tuning_gradient": lambda: (
            tuning_gradient(setup, 16, (1.0, 2.0), 2) if quick else tuning_gradient(setup)
        ),
        "baselines": lambda: baselines(setup),
        "compare": lambda: compare(
            setup,
            args.compare,
            big=args.compare_seeds or (1024 if quick else 16384),
            repeats=args.repeats,
            precisions=tuple(args.compare_precisions),
            sets=args.compare_set,
            current_study=args.compare_current_study,
        ),  # fmt: skip
    }


def write(report: dict, out: Path) -> None:
    """``benchmark.json`` and ``benchmark.md`` of ``report`` (each replaced atomically)."""
    from .report import markdown

    report["not_run"] = [name for name, status in report["sections"].items() if status != "run"]
    out.mkdir(parents=True, exist_ok=True)
    for name, text in (
        ("benchmark.json", json.dumps(report, indent=2) + "\n"),
        ("benchmark.md", markdown(report)),
    ):
        partial = out / f".{name}.partial"
        partial.write_text(text)
        os.replace(partial, out / name)


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    import quadjax

    from .gradient import default_adjoint_precision
    from .stamp import stamp

    quadjax.configure(**jax_settings())
    # `quadjax bench` has turned the persistent cache on: off here, as for `python studies/benchmark`
    jax.config.update("jax_compilation_cache_dir", None)
    setup = Setup(horizon_s=args.horizon, quick=args.quick)
    _, _, spec = setup.paper()
    report = {
        "stamp": stamp(),
        "settings": {
            "solver": solver_name(spec),
            "dt": spec.dt,
            "horizon_s": spec.t_final,
            "x64": bool(jax.config.jax_enable_x64),
            "devices": jax.local_device_count(),
            "platform": jax.local_devices()[0].platform,
            "adjoint_precision": default_adjoint_precision(),
            "quick": args.quick,
        },
        "sections": statuses(args),
    }
    status = report["sections"]
    write(report, args.out)  # the stamp at once, every section pending

    def terminate(signum, frame):
        raise Interrupted

    signal.signal(signal.SIGTERM, terminate)
    measure = sections(args, setup)
    failed = False
    for name in SECTIONS:
        if status[name] != "pending":
            continue
        print(f"{name}:", flush=True)
        try:
            report[name] = measure[name]()
            status[name] = "run"
        except (Interrupted, KeyboardInterrupt):
            status[name] = "interrupted"
            for other, state in status.items():
                if state == "pending":
                    status[other] = "not reached: interrupted"
            write(report, args.out)
            print(f"interrupted; wrote {args.out}/benchmark.json and benchmark.md", flush=True)
            sys.stderr.flush()
            os._exit(130)  # at once: XLA's threads may be mid-computation, and would abort
        except Exception as exc:  # the run goes on; the files say what failed
            traceback.print_exc()
            status[name] = "failed"
            report.setdefault("errors", {})[name] = f"{type(exc).__name__}: {exc}"[-3000:]
            failed = True
        write(report, args.out)
    print(f"wrote {args.out}/benchmark.json and benchmark.md", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
