"""Process-wide JAX settings for the command-line entry points (never applied on import).

XLA's CPU client dispatches computations asynchronously by default. On the development
machine (JAX 0.10.2, 2 cores) long processes occasionally hung: the main thread waited for a
result while every XLA thread slept (seen with py-spy in the test suite and in the experiment
runner). Inline dispatch removed the hangs from the test suite so far; the experiment runner
still hung with it, inside the executor itself, after MuJoCo rollouts in the same process
(README, "A known JAX issue"), where checkpoints and ``--resume`` are the remedy. The console
scripts call :func:`use_inline_cpu_dispatch` first; results are identical either way.
"""

from __future__ import annotations

import jax


def use_inline_cpu_dispatch() -> None:
    """Make XLA:CPU run computations inline. Takes effect only before JAX's first computation
    (the CPU client is created then); later calls change nothing."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)
