"""Process-wide JAX settings for the command-line entry points (never applied on import).

XLA's CPU client dispatches computations asynchronously by default. On the development
machine (JAX 0.10.2, 2 cores) long processes occasionally deadlocked: the main thread waited
for a result buffer while every XLA thread slept (seen with py-spy in the test suite and in
the experiment runner, after hundreds of compiled programs with MuJoCo threads beside them).
Running CPU computations inline removes the race; results are identical and, for this
workload of mostly small programs, the speed is the same. The console scripts call
:func:`use_inline_cpu_dispatch` first; library users who see a hang on the CPU can too.
"""

from __future__ import annotations

import jax


def use_inline_cpu_dispatch() -> None:
    """Make XLA:CPU run computations inline. Takes effect only before JAX's first computation
    (the CPU client is created then); later calls change nothing."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)
