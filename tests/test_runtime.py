"""The XLA:CPU batched-LAPACK deadlock and its fix (bpromp_jax/runtime.py), in subprocesses.

Sixteen independent batched Cholesky factorizations in one jitted function (what a vmapped BGMM
fit per strategy amounts to) deadlock XLA's intra-op pool of two threads within a few hundred
calls; one intra-op thread (``PJRT_NPROC=1``, what ``configure_cpu_runtime`` sets) runs 1000
calls through. A watchdog thread reports a call that makes no progress for 10 s.
"""

import os
import subprocess
import sys

PROGRAM = r"""
import os, sys, threading, time
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
a = jax.random.normal(jax.random.key(0), (8, 200, 21, 21))
s = a @ jnp.swapaxes(a, -1, -2) + 21 * jnp.eye(21)

@jax.jit
def f(s):
    return [jnp.linalg.cholesky(s[i] * (1.0 + 0.1 * j)).sum() for i in range(8) for j in range(2)]

done = [0]
def watchdog():
    last, since = -1, time.time()
    while True:
        time.sleep(0.5)
        if done[0] != last:
            last, since = done[0], time.time()
        elif time.time() - since > 10:
            print(f"DEADLOCK after {done[0]} calls", flush=True)
            os._exit(3)
threading.Thread(target=watchdog, daemon=True).start()
for _ in range(int(sys.argv[1])):
    jax.block_until_ready(f(s))
    done[0] += 1
print(f"COMPLETED {done[0]} calls", flush=True)
"""


def _run(threads: str, calls: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, PJRT_NPROC=threads)
    env.pop("XLA_FLAGS", None)
    return subprocess.run(
        [sys.executable, "-c", PROGRAM, str(calls)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_one_intra_op_thread_runs_concurrent_batched_choleskys_through():
    proc = _run("1", 1000)
    assert proc.returncode == 0 and "COMPLETED 1000 calls" in proc.stdout, (
        proc.stdout + proc.stderr[-2000:]
    )
