import os
import shutil
import tempfile

# One CPU device unless a test asks for more: chunk layouts then do not depend on the machine's
# core count (tests of several devices set QUADJAX_CPU_DEVICES in their subprocesses).
os.environ.setdefault("QUADJAX_CPU_DEVICES", "1")

# Most of the suite's time is XLA compiling programs. XLA's CPU loop emitters (its MLIR fusion
# emitters off, as the tuning gradient's programs run in production), LLVM's optimisation level 1
# and its expensive passes off compile this project's programs in well under half the time, and
# every process the suite starts inherits the options. Results move by rounding only:
# tests/test_runtime.py compares a run under XLA's defaults.
SUITE_XLA_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_backend_optimization_level=1",
    "--xla_llvm_disable_expensive_passes=true",
)
_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join(
    [_flags, *(f for f in SUITE_XLA_FLAGS if f not in _flags)]
).strip()

# One persistent compilation cache for the whole test session, shared by the test workers and
# the command-line processes they start (they inherit the environment): a program compiled by one
# test is loaded by the next. Tests of the cache itself give their processes a folder of their own.
_SESSION_CACHE = None
if "QUADJAX_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    _SESSION_CACHE = tempfile.mkdtemp(prefix="quadjax-test-cache-")
    os.environ["QUADJAX_CACHE_DIR"] = _SESSION_CACHE

import jax  # noqa: E402
import pytest  # noqa: E402

import quadjax  # noqa: E402

quadjax.configure(x64=True, cpu_devices=1, compilation_cache=os.environ["QUADJAX_CACHE_DIR"])
jax.config.update("jax_numpy_rank_promotion", "raise")


def pytest_unconfigure(config):
    if _SESSION_CACHE is not None:
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def paper():
    """The paper's scenario (section 6) as a validated Scenario."""
    return quadjax.load_scenario()


# -- scheduling over test workers (pytest -n auto, --dist loadgroup) ---------------------------
#
# Most of the suite's time is XLA compiling programs, and a worker compiles each program once:
# the tests of a module share its programs and module fixtures, so each module (or each
# xdist_group a test names) is one unit of work, run by one worker. The units are handed out
# longest first (pyproject.toml's --no-loadscope-reorder keeps this order), so that no long
# unit starts last. Estimated seconds of the longest units on a 2-core machine; a unit not
# listed counts one second a test.
UNIT_SECONDS = {
    "tests/engine/test_sweep.py": 350,
    "tests/engine/test_variants.py": 280,
    "tests/test_cli.py": 270,
    "api": 200,
    "tune": 180,
    "report": 150,
    "tests/engine/test_adaptive.py": 150,
    "objective-differences": 100,
    "tests/engine/test_reliability.py": 100,
    "closed-loop-gradients": 90,
    "pilot": 90,
    "tests/model/test_rival_controllers.py": 80,
    "sweep-chunks-of-seven": 70,
    "tests/test_walkthrough.py": 70,
    "tests/model/test_controller.py": 60,
    "tests/simulation/test_closed_loop.py": 60,
    "tests/simulation/test_floquet.py": 70,
    "tests/simulation/test_twin.py": 50,
    "refine": 50,
    "tests/model/test_rival_observers.py": 50,
    "tests/model/test_wind.py": 50,
    "tests/analysis/test_theorem1.py": 45,
    "tests/model/test_actuators.py": 40,
    "tests/model/test_observer.py": 35,
    "tests/test_benchmark.py": 35,
}


def _unit(item) -> str:
    groups = sorted(str(m.args[0] if m.args else m.kwargs.get("name", "default"))
                    for m in item.iter_markers("xdist_group"))  # fmt: skip
    return "_".join(groups) if groups else item.nodeid.split("::")[0]


def pytest_collection_modifyitems(config, items):
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return  # one process: pytest's own order, module by module
    units, first = {}, {}
    for index, item in enumerate(items):
        unit = _unit(item)
        if not any(item.iter_markers("xdist_group")):
            item.add_marker(pytest.mark.xdist_group(unit))
        units[unit] = units.get(unit, 0) + 1
        first.setdefault(unit, index)
    seconds = {unit: UNIT_SECONDS.get(unit, count) for unit, count in units.items()}
    items.sort(key=lambda item: (-seconds[_unit(item)], first[_unit(item)]))
