"""Child of the ``compile`` section: one sweep in this fresh process, as ``quadjax sweep`` runs
it, timed from the start of this module.

    python -m benchmark.startup_child STUDY OUT     -> {"first_result_s": ..., "total_s": ...,
                                                        "pilot_s": ... (None: no pilot ran)}
    python -m benchmark.startup_child --import-only -> {"import_s": ...} (imports quadjax.cli)
"""

import time

START = time.perf_counter()


def main(argv=None) -> None:
    import argparse
    from pathlib import Path

    from .common import print_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, nargs="?")
    parser.add_argument("out", type=Path, nargs="?")
    parser.add_argument("--import-only", action="store_true")
    args = parser.parse_args(argv)
    if args.import_only:
        import quadjax.cli  # noqa: F401

        print_json({"import_s": time.perf_counter() - START})
        return

    import quadjax
    from quadjax.engine import run_sweep
    from quadjax.engine.pilot import read_pilot
    from quadjax.runtime import configure_from_environment

    configure_from_environment()  # what every quadjax command does first
    first = []
    run_sweep(quadjax.load_study(args.study), args.out, progress=False,
              on_chunk=lambda chunk: first.append(time.perf_counter() - START))  # fmt: skip
    total = time.perf_counter() - START
    pilot = read_pilot(args.out)
    ran = pilot is not None and pilot.trajectories > 0
    print_json({
        "first_result_s": first[0], "total_s": total,
        "pilot_s": pilot.seconds if ran else None,
        "pilot_trajectories": pilot.trajectories if ran else 0,
    })  # fmt: skip


if __name__ == "__main__":
    main()
