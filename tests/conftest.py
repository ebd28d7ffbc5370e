"""Shared fixtures. Float64 is switched on per test (``x64``), never globally."""

import jax
import pytest


@pytest.fixture
def x64():
    """Run the test body with ``jax_enable_x64`` on (parity tests run in float64)."""
    with jax.enable_x64(True):
        yield
