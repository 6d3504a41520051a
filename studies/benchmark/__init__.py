"""Benchmark of quadjax on the paper's scenario (10 s horizon, noise on, output feedback).

    python studies/benchmark [--quick] [--out DIR] [--only SECTION ...] [--skip SECTION ...]
    quadjax bench [same options]                                  (from a source checkout)

One module per section; each run writes ``benchmark.json`` and ``benchmark.md`` of that run
alone, stamped with the commit, the machine and the versions (:mod:`.stamp`):

- :mod:`.throughput`: throughput of the solve against batch size;
- :mod:`.designs`: each rival design's throughput and compile time;
- :mod:`.startup` (section ``compile``): cold and warm start of a sweep in fresh processes;
- :mod:`.memory`: peak memory and wall time of ``quadjax sweep`` in fresh processes;
- :mod:`.work_precision`: final-position error against speed of the solver choices;
- :mod:`.float32`: the default solver in 32-bit floats;
- :mod:`.gradient` (section ``tuning_gradient``): the tuning objective's gradient;
- :mod:`.baselines`: a SciPy loop, a NumPy RK4 and a straightforward diffrax program;
- :mod:`.compare` (off unless ``--compare REV``): this tree against commit REV, alternating;
- :mod:`.report`: the markdown.

Measurements that need a fresh process run a child module of this package,
``python -m benchmark.<child> ARGS`` (``PYTHONPATH`` holding ``studies/``), whose last line of
output is one JSON object (:func:`.common.run_child`): :mod:`.startup_child`,
:mod:`.float32_child`, :mod:`.gradient_child`, :mod:`.run_cli` (``quadjax ARGS``, for the
memory and compare sections) and :mod:`.devices` (``studies/benchmark_gpu.sh``). Importing
any module of the package changes nothing global: only the ``main()`` functions (of
``__main__`` and of each child) configure JAX.
"""
