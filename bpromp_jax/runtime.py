"""Process-wide JAX settings for the command-line entry points and the tests (never on import).

The XLA:CPU deadlock (JAX 0.10.2; the native stacks of a hung process show it, and
``tests/test_runtime.py`` runs the remedy on a program that has it): jaxlib's LAPACK kernels
(``lapack_dpotrf_ffi``, the batched Cholesky behind ``jnp.linalg.cholesky``, and the other
batched factorizations) split a large batch (batch x flops per matrix >= 2e5) into chunks,
schedule them on XLA's intra-op thread pool and block until they finish. The kernel itself runs
on a worker of that same pool whenever the thunk executor runs independent operations
concurrently. With as many independent batched factorizations in flight as the pool has workers
(2 on a 2-core machine; a vmapped BGMM fit per strategy is enough), every worker waits for
chunks that only a free worker could run: all threads sleep, the main thread waits in
``CpuPjRtRawLoadedExecutable::Execute`` forever.

An intra-op pool of one thread (``PJRT_NPROC=1``, read when the CPU client is created) makes
the kernels run their batch inline, so nothing waits on the pool. It costs XLA's intra-op
parallelism on the CPU, which the entry points here do not need: the tests run two worker
processes on two cores, and the experiment runner spends its time in MuJoCo's own threads.
Library users on a CPU who vmap many factorizations at once should set it too.
"""

from __future__ import annotations

import os
import warnings

import jax

INTRA_OP_THREADS_VARIABLE = "PJRT_NPROC"


def _cpu_client_exists() -> bool:
    from jax._src import xla_bridge

    return bool(getattr(xla_bridge, "backends_are_initialized", lambda: False)())


def configure_cpu_runtime() -> None:
    """One XLA:CPU intra-op thread (unless ``PJRT_NPROC`` is set) and inline dispatch.

    Must run before JAX's first computation (the CPU client is created then, and child
    processes inherit the variable); warns, changing nothing, if the client already exists.
    Results are identical either way.
    """
    if _cpu_client_exists():
        warnings.warn(
            "configure_cpu_runtime() called after JAX created its backends: no effect",
            RuntimeWarning,
            stacklevel=2,
        )
        return
    os.environ.setdefault(INTRA_OP_THREADS_VARIABLE, "1")
    # Computations run in the calling thread, so a traceback points at the call that failed.
    jax.config.update("jax_cpu_enable_async_dispatch", False)
