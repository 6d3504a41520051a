import os

# One CPU device unless a test asks for more: chunk layouts then do not depend on the machine's
# core count (tests of several devices set QUADJAX_CPU_DEVICES in their subprocesses).
os.environ.setdefault("QUADJAX_CPU_DEVICES", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

import quadjax  # noqa: E402

quadjax.configure(x64=True, cpu_devices=1)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def paper():
    """The paper's scenario (section 6) as a validated Scenario."""
    return quadjax.load_scenario()
