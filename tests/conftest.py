"""Shared fixtures. Float64 is switched on per test (``x64``), never globally."""

import jax
import pytest

# XLA's CPU client dispatches asynchronously by default; in long test processes (hundreds of
# compiled programs, MuJoCo threads beside) it twice deadlocked waiting for a buffer whose
# computation never ran (all XLA threads asleep, tests/test_entropy.py). Inline execution
# removes that race; results are identical. Tests only: the library leaves the setting alone.
jax.config.update("jax_cpu_enable_async_dispatch", False)


@pytest.fixture
def x64():
    """Run the test body with ``jax_enable_x64`` on (parity tests run in float64)."""
    with jax.enable_x64(True):
        yield
