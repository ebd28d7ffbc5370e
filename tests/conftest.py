"""Shared fixtures. Float64 is switched on per test (``x64``), never globally."""

import datetime
import gc
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

# The suite is bound by XLA compiles: a persistent cache lets the xdist workers and the
# subprocesses of the CLI tests reuse each other's programs (set before jax is imported; the
# subprocesses inherit it).
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")

# The tests compile hundreds of small programs and run each a few times, so XLA:CPU compiles
# them cheaply: LLVM at -O0, the classic elemental emitters, one codegen thread per module (the
# workers already fill the cores) and the plain scheduler. Measured on 2 cores, a BGMM fit
# compiles in 0.7 s instead of 2.7 s and runs in 1.4 instead of 0.7 ms; the last two flags take
# another 20 % off the compile-bound tests/test_one_path.py and tests/test_batch_requests.py
# (149 -> 120 s, both beside the same background job). The same code is computed (results
# agree to float rounding), and user programs keep XLA's defaults. BPROMP_TEST_XLA_DEFAULTS=1
# runs the suite with XLA's defaults.
TEST_XLA_FLAGS = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_parallel_codegen_split_count=1",
    "--xla_cpu_enable_concurrency_optimized_scheduler=false",
)


def _xla_accepts(flags: str) -> bool:
    """Whether this jaxlib's XLA knows ``flags`` (it aborts the process on an unknown flag)."""
    probe = "import jax, jax.numpy as jnp; jax.jit(jnp.sin)(jnp.ones(2)).block_until_ready()"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, timeout=120, check=False
    )
    return done.returncode == 0


def _use_test_xla_flags() -> None:
    """Add TEST_XLA_FLAGS to XLA_FLAGS once (xdist workers and subprocesses inherit it): all of
    them when this jaxlib knows them all, else those it knows, one probe each."""
    current = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("BPROMP_TEST_XLA_DEFAULTS") or all(f in current for f in TEST_XLA_FLAGS):
        return
    wanted = [f for f in TEST_XLA_FLAGS if f not in current]
    if not _xla_accepts(" ".join([current, *wanted])):
        wanted = [f for f in wanted if _xla_accepts(f"{current} {f}")]
    os.environ["XLA_FLAGS"] = " ".join([current, *wanted]).strip()


_use_test_xla_flags()

import jax  # noqa: E402  (after the XLA settings above)
import pytest  # noqa: E402

from bpromp_jax.runtime import configure_cpu_runtime  # noqa: E402

# One XLA:CPU intra-op thread: the batched-LAPACK deadlock (bpromp_jax/runtime.py).
configure_cpu_runtime()

# Tracing a JAX program allocates millions of short-lived objects; at CPython's default
# thresholds (700, 10, 10) the cyclic collector rescans a worker's large, long-lived heap (jax,
# MuJoCo, the compiled programs) again and again: 10 % of a profile of the runner's compiles.
# Young collections 70 times rarer take ~10 % off the CPU time of two compile-bound test files
# at the same peak memory (README "Development").
GC_THRESHOLDS = (50_000, 20, 100)
gc.set_threshold(*GC_THRESHOLDS)

# Native stacks of a hung test (a safety net: the one deadlock found is avoided above): pytest-
# timeout kills the worker at its timeout (pyproject.toml) and prints Python frames only, so
# shortly before that gdb writes every thread's C++ stack here; .ci/run prints the files.
HANG_DIR = Path(__file__).resolve().parents[1] / ".pytest-hangs"
HANG_MARGIN_S = 150.0  # gdb needs up to ~100 s on a loaded machine (jaxlib's symbols)


def _dump_native_stacks(nodeid: str, pid: int | None = None) -> Path:
    """Write gdb's backtraces of every thread of ``pid`` (default: this process)."""
    pid = os.getpid() if pid is None else pid
    HANG_DIR.mkdir(exist_ok=True)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = HANG_DIR / f"{stamp}-{pid}.txt"
    with open(path, "w") as f:
        f.write(f"{nodeid} still running; native stacks of pid {pid}:\n")
        f.flush()
        try:
            subprocess.run(
                ["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt 40"],
                stdout=f,
                stderr=subprocess.STDOUT,
                timeout=HANG_MARGIN_S - 20,
                check=False,
            )
        except subprocess.TimeoutExpired:
            f.write("gdb did not finish in time\n")
    return path


@pytest.fixture(autouse=True)
def _native_stacks_before_timeout(request):
    timeout = request.config.getoption("timeout", None)
    if not timeout or shutil.which("gdb") is None or timeout <= 2 * HANG_MARGIN_S:
        yield
        return
    timer = threading.Timer(timeout - HANG_MARGIN_S, _dump_native_stacks, [request.node.nodeid])
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


@pytest.fixture(scope="session")
def computed_once(tmp_path_factory, pytestconfig):
    """``computed_once(name, compute)``: ``compute()``'s result, computed by the first xdist
    worker of the run that asks for ``name`` and read back (pickled) by the others.

    A module-scoped fixture runs once in every worker that runs a test of its module, and
    worksteal spreads a module's tests over the workers: this keeps an expensive fixture (a
    MuJoCo C demonstration, a whole run) to one computation per test run. The workers share the
    parent of their base temporary folders; a lock file orders them, and the pickle is written
    atomically. A worker that has waited for the lock until its test's timeout less twice
    HANG_MARGIN_S (300 s of the suite's 600 s; the computing worker may hang) computes the value
    itself and keeps it to itself, so that one hang costs one worker, not every waiting one.
    """
    import contextlib
    import pickle
    import time

    from bpromp_jax import io

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the folder all workers of this run share
    timeout = pytestconfig.getoption("timeout", None) or 0
    wait_s = max(timeout - 2 * HANG_MARGIN_S, 60.0) if timeout else float("inf")

    def get(name: str, compute):
        path = root / f"computed-once-{name}.pickle"
        deadline = time.monotonic() + wait_s
        with contextlib.ExitStack() as held:
            while True:
                try:  # only taking the lock is retried, not compute()'s own errors
                    held.enter_context(io.folder_lock(root, f"computed-once-{name}.lock"))
                    break
                except io.FolderInUse:
                    if time.monotonic() > deadline:
                        return compute()  # the computing worker hangs: no pickle from here
                    time.sleep(0.2)
            if path.exists():
                return pickle.loads(path.read_bytes())
            value = compute()
            with io.atomic_write(path) as f:
                pickle.dump(value, f)
            return value

    return get


@pytest.fixture
def x64():
    """Run the test body with ``jax_enable_x64`` on (parity tests run in float64)."""
    with jax.enable_x64(True):
        yield


def pytest_collection_modifyitems(config, items):
    """The ``slow`` tests (one to three minutes each) first: spread over the workers from the
    start instead of one of them running them alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
