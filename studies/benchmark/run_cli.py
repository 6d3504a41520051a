"""Child: ``quadjax ARGS`` (the command line's ``main()``) in this fresh process, then one JSON
line: which ``quadjax`` package ran, its exit status, this process's peak memory and the
seconds ``main()`` took.

    python -m benchmark.run_cli sweep STUDY --out DIR [--set KEY=VALUE ...]

It imports nothing but ``quadjax.cli`` (and the standard library), so that it runs any commit's
tree put first on PYTHONPATH (section ``compare``); the command line configures JAX itself.
"""

import time

START = time.perf_counter()


def main(argv=None) -> int:
    import json
    import resource
    import sys

    args = sys.argv[1:] if argv is None else list(argv)
    import quadjax
    import quadjax.cli

    sys.argv = ["quadjax", *args]
    code = 0
    started = time.perf_counter()
    try:
        quadjax.cli.main()
    except SystemExit as exc:  # typer ends with sys.exit
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    result = {
        "quadjax_file": quadjax.__file__,
        "exit_code": code,
        "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "main_s": time.perf_counter() - started,
        "process_s": time.perf_counter() - START,
    }
    print(json.dumps(result), flush=True)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
