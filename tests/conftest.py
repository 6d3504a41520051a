import os
import shutil
import tempfile

# One CPU device unless a test asks for more: chunk layouts then do not depend on the machine's
# core count (tests of several devices set QUADJAX_CPU_DEVICES in their subprocesses).
os.environ.setdefault("QUADJAX_CPU_DEVICES", "1")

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
