import jax
import pytest

import quadjax  # noqa: F401  (enables 64-bit floats)

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def paper():
    """The paper's scenario (section 6) as a validated config."""
    return quadjax.load_scenario()
