"""Shared fixtures. Float64 is switched on per test (``x64``), never globally."""

import jax
import pytest

from bpromp_jax.runtime import use_inline_cpu_dispatch

# Long test processes deadlocked in XLA's asynchronous CPU dispatch (bpromp_jax/runtime.py).
use_inline_cpu_dispatch()


@pytest.fixture
def x64():
    """Run the test body with ``jax_enable_x64`` on (parity tests run in float64)."""
    with jax.enable_x64(True):
        yield
