"""MuJoCo C pours on a Ray cluster (``PouringEnv(backend="ray")``).

A batch of prepared pours (``PouringEnv.prepare``) is cut into chunks; each chunk goes out as
one Ray task to a worker process, which builds its ``PouringEnv`` (MuJoCo C, one thread) once
from the environment's recipe and keeps it for every later chunk (``_worker_env``); the chunks
come back in order. A pour is the same pour wherever it runs: MuJoCo C is deterministic per
pour and the counts of a pour do not depend on its batch (``envs/mujoco_c.py``), so a Ray run
gives exactly the numbers of ``backend="cpu"``. A worker that pours imports MuJoCo and NumPy,
not JAX (``envs.pouring`` imports it where the IK or MJX needs it; the driver prepares the
pours), so it starts in a fraction of a second and stays small (docs/experiments.md has the
figures); one that runs the demonstrator (:func:`demonstrate`, whose IK is JAX) imports JAX.

Faults: a worker that dies mid-chunk costs a retry of that chunk (Ray's task retries,
:data:`TASK_RETRIES`); a cluster that is lost raises :class:`ClusterLost` in one line, and an
experiment stops at its last checkpoint (``--resume`` continues it).

Ray is an optional dependency (``pip install -e ".[ray]"``): without it ``backend="ray"``
raises ``RuntimeError`` with the install line before any work.
"""

from __future__ import annotations

import functools
import os
import pickle
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: the one line that says how to get Ray
INSTALL = 'Ray is not installed: pip install -e ".[ray]" (or pip install "ray>=2.9")'
#: retries of a chunk whose worker died (Ray's ``max_retries``)
TASK_RETRIES = 3
#: pours per chunk (a chunk is one Ray task; smaller chunks spread better and report progress
#: more often, larger ones cost less scheduling)
DEFAULT_CHUNK = 4
#: seconds a ``host:port`` address has to accept a TCP connection before Ray is asked to join it
REACH_TIMEOUT_S = 5.0


class ClusterLost(RuntimeError):
    """The Ray cluster went away while pours were out (the message is one line)."""


def require_ray() -> Any:
    """The ``ray`` module; RuntimeError(:data:`INSTALL`) without it."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(INSTALL) from None
    return ray


def connect(address: str | None = None) -> None:
    """Join Ray once per process: ``address`` None starts a local Ray with the host's cores
    (no set-up), ``"auto"`` joins the cluster this host belongs to, ``"ray://host:10001"`` or
    ``"host:6379"`` a given one. A process already connected stays as it is."""
    ray = require_ray()
    if ray.is_initialized():
        return
    if address:
        _check_reachable(address)
    # the workers import envs/ and bpromp_jax/ as this process does
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    kw: dict[str, Any] = dict(
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path}},
    )
    try:
        ray.init(address=address, **kw) if address else ray.init(**kw)
    except (ConnectionError, RuntimeError, ValueError) as err:
        message = " ".join(str(err).split())
        raise ClusterLost(
            f"cannot join the Ray cluster at {address}: {message}; a run stops at its last "
            "checkpoint, --resume continues it"
        ) from None


def _check_reachable(address: str, timeout: float = REACH_TIMEOUT_S) -> None:
    """ClusterLost in one line when nothing accepts a TCP connection at the ``host:port`` of
    ``address`` (``"host:port"`` or ``"ray://host:port"``; ``"auto"`` is Ray's to resolve).
    Ray's own join of an address that nobody answers at waits without end, or ends the process
    after ``RAY_gcs_rpc_server_reconnect_timeout_s``."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise ClusterLost(
            f"cannot join the Ray cluster at {address}: nothing answers at {host}:{port} "
            f"({reason}); a run stops at its last checkpoint, --resume continues it"
        ) from None


@functools.lru_cache(maxsize=4)
def _worker_env(recipe: bytes):
    """The worker's environment for a recipe, ``(class, keyword arguments)`` pickled (the
    class by reference: ``envs.pouring.PouringEnv``); built on its first chunk, then reused."""
    build, kwargs = pickle.loads(recipe)
    return build(**kwargs)


def _pour_chunk(recipe: bytes, arrays: tuple, record_every: int | None):
    """One chunk of prepared pours on a worker: counts (b, 3) and recorded qpos or None."""
    from envs import mujoco_c

    return mujoco_c.rollout(_worker_env(recipe).spec, *arrays, record_every)


@functools.cache
def _remote(function: Callable) -> Any:
    """``function`` as a Ray task of one CPU, retried when its worker dies."""
    ray = require_ray()
    return ray.remote(num_cpus=1, max_retries=TASK_RETRIES, retry_exceptions=False)(function)


def rollout(
    recipe: tuple,
    n_active: np.ndarray,
    h: np.ndarray,
    q_init: np.ndarray,
    targets: np.ndarray,
    qpos0: np.ndarray,
    record_every: int | None,
    *,
    address: str | None = None,
    chunk: int = DEFAULT_CHUNK,
    on_chunk: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """MuJoCo C pours of prepared inputs on Ray workers, as ``envs.mujoco_c.rollout`` returns
    them: counts (B, 3) and the recorded qpos (B, R, nq) or None.

    Args:
        recipe: what builds the environment on a worker: ``(class, keyword arguments)``,
            e.g. ``(PouringEnv, env.recipe)`` (backend "cpu").
        n_active, h, q_init, targets, qpos0: (B, ...) the prepared pours.
        record_every: as ``PouringEnv.rollout``.
        address: the cluster (:func:`connect`).
        chunk: pours per Ray task.
        on_chunk: called with the number of pours of each chunk as it comes back.

    Raises:
        ClusterLost: the cluster went away (one line).
    """
    ray = require_ray()
    connect(address)
    arrays = (n_active, h, q_init, targets, qpos0)
    n = len(qpos0)
    chunk = max(1, int(chunk))
    remote = _remote(_pour_chunk)
    try:
        recipe_ref = ray.put(pickle.dumps(recipe))
        refs = [
            remote.remote(recipe_ref, tuple(a[s : s + chunk] for a in arrays), record_every)
            for s in range(0, n, chunk)
        ]
    except ConnectionError as err:
        raise _lost(err) from None
    parts = _gather(ray, refs, [min(chunk, n - s) for s in range(0, n, chunk)], on_chunk)
    counts = np.concatenate([p[0] for p in parts])
    rec = None if parts[0][1] is None else np.concatenate([p[1] for p in parts])
    return counts, rec


def _gather(ray, refs: list, sizes: list[int], on_chunk: Callable[[int], None] | None) -> list:
    """The chunks' results in order, ``on_chunk(size)`` as each comes back; a worker's own
    error re-raised as itself, a lost cluster as :class:`ClusterLost`."""
    size_of = dict(zip(refs, sizes, strict=True))
    try:
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            if on_chunk is not None:
                on_chunk(size_of[done[0]])
        return ray.get(refs)  # in order
    except ray.exceptions.RayTaskError as err:  # the pour itself raised: its own error
        raise err.as_instanceof_cause() from None
    except (ray.exceptions.RayError, ConnectionError) as err:  # workers gone past retries
        raise _lost(err) from None


def demonstrate(
    env: Any,
    contexts: np.ndarray,
    params: Any,
    *,
    record_states: bool = False,
    chunk: int | None = None,
    local: Callable,
) -> Any:
    """``envs.demonstrator.demonstrate`` of a ``backend="ray"`` environment on the cluster's
    workers (MuJoCo C), with ``params``, the variability the caller drew for the whole batch
    (``DemoParams``, as one local call draws it). The demonstrator's closed loop is not
    independent of its batch (its float32 inverse kinematics run vectorised over the
    batch, and a pour is chaotic: a batch of 2 cut
    from one of 4 ends up to 4 balls apart), so by default the batch goes to one worker whole
    (``chunk`` None) and the demonstrations are those of ``backend="cpu"``; a ``chunk``
    spreads them over workers as other demonstrations of the same draws. ``local`` is the
    MuJoCo C demonstrator the workers run (``envs.demonstrator.demonstrate``)."""
    import dataclasses

    ray = require_ray()
    connect(env.ray_address)
    c, p = env.check_contexts(contexts), params
    n = len(c)
    chunk = n if chunk is None else max(1, int(chunk))
    starts = range(0, n, chunk)

    def take(s):
        return type(p)(**{f.name: getattr(p, f.name)[s : s + chunk] for f in dataclasses.fields(p)})

    remote = _remote(_demonstrate_chunk)
    try:
        recipe_ref = ray.put(pickle.dumps((type(env), env.recipe)))
        refs = [
            remote.remote(recipe_ref, c[s : s + chunk], take(s), record_states, local)
            for s in starts
        ]
    except ConnectionError as err:
        raise _lost(err) from None
    parts = _gather(ray, refs, [min(chunk, n - s) for s in starts], None)

    def join(values):
        if values[0] is None:
            return None
        if dataclasses.is_dataclass(values[0]):
            return type(values[0])(
                **{
                    f.name: join([getattr(v, f.name) for v in values])
                    for f in dataclasses.fields(values[0])
                }
            )
        return np.concatenate(values)

    result = type(parts[0])  # envs.demo_policy.DemoResult
    return result(
        **{f.name: join([getattr(r, f.name) for r in parts]) for f in dataclasses.fields(result)}
    )


def _demonstrate_chunk(
    recipe: bytes, contexts: np.ndarray, params: Any, record_states: bool, local: Callable
):
    """One chunk of demonstrations on a worker, with the driver's draws of the variability
    (``local``: ``envs.demonstrator.demonstrate``, passed by reference)."""
    return local(_worker_env(recipe), contexts, params=params, record_states=record_states)


def _lost(err: BaseException) -> ClusterLost:
    first = " ".join(str(err).split())[:300]
    return ClusterLost(
        f"the Ray cluster stopped answering while pours were out ({type(err).__name__}: "
        f"{first}); a run stops at its last checkpoint, --resume continues it"
    )


def wait_for_workers(n: int, timeout: float = 60.0) -> None:
    """Block until the cluster offers at least ``n`` CPUs (a cluster being joined)."""
    ray = require_ray()
    deadline = time.monotonic() + timeout
    while ray.cluster_resources().get("CPU", 0) < n:
        if time.monotonic() > deadline:
            raise ClusterLost(f"the Ray cluster offers fewer than {n} CPUs after {timeout:g} s")
        time.sleep(0.2)
