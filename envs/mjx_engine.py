"""MJX engine of the pouring environment: MJX's JAX implementation or MuJoCo Warp.

``MjxEngine(spec)`` (``PouringEnv.spec``) builds the ``mjx.Model`` once, compiles
``jit(vmap(episode))`` per recording flag (and per batch size for Warp, whose contact buffer
spans the batch), splits a batch across JAX devices (``shard_batch``) and dispatches a rollout
asynchronously (``start``). MuJoCo Warp's overflow flags are checked after every episode
(``check_warp_overflow``): a buffer too small never drops contacts silently.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike
from numpy.typing import ArrayLike

from envs import kinematics, particles, scene
from envs.pour_spec import PourSpec

if TYPE_CHECKING:
    from mujoco import mjx

#: MuJoCo Warp's overflow flags of a buffer that is too small (its ``OverflowType``; the
#: solver's iteration-limit flags are not overflows), with the PhysicsConfig field to raise
WARP_BUFFER_OVERFLOWS = {
    1 << 0: "constraint rows (nefc > njmax): raise warp_rows_per_world",
    1 << 1: "Jacobian entries (njmax_nnz): raise warp_rows_per_world",
    1 << 2: "broad-phase pairs: raise warp_contacts_per_world",
    1 << 3: "contacts (nacon > naconmax): raise warp_contacts_per_world",
    1 << 4: "CCD buffer (naccdmax)",
    1 << 7: "island dofs (nvmax)",
    1 << 8: "EPA horizon buffer",
}


def check_warp_overflow(flags: ArrayLike) -> None:
    """RuntimeError naming every MuJoCo Warp buffer that overflowed in any environment of a
    batch (``flags``: the episodes' overflow bit masks); contacts are never dropped silently."""
    flags = np.asarray(flags, dtype=np.int64)
    per_env = np.bitwise_or.reduce(flags.reshape(len(flags), -1), axis=1) & sum(
        WARP_BUFFER_OVERFLOWS
    )
    bits = int(np.bitwise_or.reduce(per_env, initial=0))
    hit = [(bit, why) for bit, why in WARP_BUFFER_OVERFLOWS.items() if bits & bit]
    if hit:
        worlds = np.flatnonzero(per_env)
        raise RuntimeError(
            "MuJoCo Warp ran out of buffer space in environments "
            f"{worlds.tolist()} (the counts would miss contacts): "
            + "; ".join(why for _, why in hit)
            + " (envs/physics.py PhysicsConfig, PouringEnv(physics=...))"
        )


def check_warp_available() -> None:
    """Raise RuntimeError naming what MJX's Warp implementation lacks on this machine:
    warp-lang (``pip install 'mujoco-mjx[warp]'``; bpromp-jax's ``warp`` extra) or MJX's MuJoCo
    Warp bindings. Warp runs on a CUDA GPU, or on the CPU where JAX sees no GPU (MJX picks the
    device; warp-lang's CPU compiler builds the kernels once, cached in ~/.cache/warp).
    Returns None when all is there."""
    try:
        from mujoco.mjx import warp as mjxw  # prints "Failed to import warp" if absent
    except ImportError as e:  # pragma: no cover - mujoco-mjx is a dependency
        raise RuntimeError(f"impl='warp' needs mujoco-mjx, which does not import: {e}") from e
    if not mjxw.WARP_INSTALLED:
        missing = "warp-lang (pip install 'mujoco-mjx[warp]')"
    elif mjxw.mujoco_warp is None:
        missing = "MJX's MuJoCo Warp bindings (mujoco.mjx.third_party.mujoco_warp)"
    else:
        return
    raise RuntimeError(
        f"PouringEnv(backend='mjx', impl='warp') needs MuJoCo Warp; missing: {missing}. "
        "Use impl='jax' (or None) to run MJX's JAX implementation instead."
    )


def episode_start(
    mx: mjx.Model,
    d_template: mjx.Data,
    body_pos: jax.Array,
    qpos0: jax.Array,
    q_init: jax.Array,
) -> tuple[mjx.Model, mjx.Data]:
    """One environment's model and first state: the pitcher body moved to its grasp height
    (``body_pos`` (3,)), the state ``qpos0`` (nq,) holding the arm at ``q_init`` (7,)."""
    m = mx.replace(body_pos=mx.body_pos.at[scene.PITCHER_BODY_ID].set(body_pos))
    return m, d_template.replace(qpos=qpos0, ctrl=q_init)


def advance(
    m: mjx.Model, d: mjx.Data, q_prev: jax.Array, q_next: jax.Array, n_substeps: int
) -> mjx.Data:
    """One control period of MJX physics: ``n_substeps`` ``mjx.step`` calls (``lax.scan``)
    with the servo targets interpolated linearly from q_prev (7,) to q_next (7,), as
    ``mujoco_c.ctrl_schedule`` does for MuJoCo C."""
    from mujoco import mjx

    def substep(d, k):
        w = (k + 1).astype(q_prev.dtype) / n_substeps
        d = d.replace(ctrl=q_prev + w * (q_next - q_prev))
        return mjx.step(m, d), None

    d, _ = jax.lax.scan(substep, d, jnp.arange(n_substeps))
    return d


def final_counts(
    m: mjx.Model, d: mjx.Data, n_active: jax.Array, warp: bool
) -> tuple[jax.Array, jax.Array]:
    """(counts (3,) [in_mug, in_pitcher, spilled] of the first ``n_active`` particles at the
    end of an episode, MuJoCo Warp's overflow flags (0 for the JAX implementation))."""
    from mujoco import mjx

    d = mjx.kinematics(m, d)
    pos, mat = particles.pitcher_pose(d, scene.PITCHER_BODY_ID)
    counts = particles.count_masked(particles.particle_positions(d.qpos), pos, mat, n_active)
    # MuJoCo Warp ORs its overflow flags into d.overflow at every step (never cleared)
    overflow = d._impl.overflow if warp else jnp.zeros((), jnp.int32)
    return jnp.stack(counts), overflow


class MjxEngine:
    """MJX pours of a :class:`envs.pouring.PouringEnv` (its ``spec``): ``jit(vmap(episode))``
    with ``lax.scan`` over control steps and substeps (state in, state out), the compiled
    episodes cached per (recording, batch size for Warp)."""

    def __init__(self, spec: PourSpec) -> None:
        self.spec = spec
        self._model = None
        self._fns: dict[tuple, object] = {}

    def put_model(self) -> mjx.Model:
        """The ``mjx.Model`` of the scene (built once)."""
        if self._model is None:
            from mujoco import mjx

            kw = {} if self.spec.impl is None else {"impl": self.spec.impl}
            mode = self.spec.physics.warp_graph_mode
            if self.spec.impl == "warp" and mode is not None:
                import warp

                kw["graph_mode"] = getattr(warp.JaxCallableGraphMode, mode)
            mx = mjx.put_model(self.spec.model, **kw)
            broadphase = self.spec.physics.warp_broadphase
            if self.spec.impl == "warp" and broadphase is not None:
                from mujoco.mjx.third_party.mujoco_warp import BroadphaseType

                opt = mx.opt._impl.replace(broadphase=int(getattr(BroadphaseType, broadphase)))
                mx = mx.replace(opt=mx.opt.replace(_impl=opt))
            self._model = mx
        return self._model

    def cached(self, key: tuple, build: Callable[[], Any]) -> Any:
        """The compiled program under ``key``, built by ``build()`` on first use."""
        if key not in self._fns:
            self._fns[key] = build()
        return self._fns[key]

    def episode_fn(
        self, record: bool, batch: int | None = None
    ) -> Callable[..., tuple[jax.Array, jax.Array | None, jax.Array]]:
        """jit(vmap(episode)): (body_pos (B, 3), qpos0 (B, nq), q_init (B, 7),
        targets (B, T, 7), n_active (B,)) -> (counts (B, 3), qpos (B, T, nq) or None,
        overflow (B, ...) int: MuJoCo Warp's overflow flags after the episode, 0 for JAX).

        ``batch`` = B is needed for ``impl="warp"`` only (its contact buffer spans the
        batch); the JAX implementation serves any B.
        """
        warp = self.spec.impl == "warp"
        if warp and batch is None:
            raise ValueError("impl='warp' needs the batch size")

        def build():
            mx = self.put_model()
            d_template = self.data_template(batch)
            n_sub = self.spec.n_substeps

            def episode(body_pos, qpos0, q_init, targets, n_active):
                m, d = episode_start(mx, d_template, body_pos, qpos0, q_init)

                def control_step(carry, q_next):
                    d, q_prev = carry
                    d = advance(m, d, q_prev, q_next, n_sub)
                    return (d, q_next), (d.qpos if record else None)

                (d, _), rec = jax.lax.scan(control_step, (d, q_init), targets)
                counts, overflow = final_counts(m, d, n_active, warp)
                return counts, rec, overflow

            return jax.jit(jax.vmap(episode))

        return self.cached((record, batch if warp else None), build)

    def data_template(self, batch: int | None = None) -> mjx.Data:
        """The ``mjx.Data`` every episode starts from (its qpos and ctrl are replaced).
        MuJoCo Warp sizes its buffers for ``batch`` worlds (``PhysicsConfig.warp_sizes``)."""
        from mujoco import mjx

        if self.spec.impl == "warp":  # Warp's make_data takes the MjModel and explicit sizes
            sizes = self.spec.physics.warp_sizes(batch)
            return mjx.make_data(self.spec.model, impl="warp", **sizes)
        kw = {} if self.spec.impl is None else {"impl": self.spec.impl}
        return mjx.make_data(self.put_model(), **kw)

    @staticmethod
    def float_dtype() -> DTypeLike:
        """The episodes' float type: float32 unless x64 is on."""
        return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32

    def start_inputs(
        self, h: ArrayLike, qpos0: ArrayLike, q_init: ArrayLike
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``episode_start``'s device arrays for a batch: body_pos (B, 3) of the grasp
        heights ``h`` (B,), qpos0 (B, nq), q_init (B, 7)."""
        f = self.float_dtype()
        bp = np.stack([kinematics.pitcher_body_pos(x) for x in h])
        return jnp.asarray(bp, f), jnp.asarray(qpos0, f), jnp.asarray(q_init, f)

    def device_inputs(
        self,
        n_active: ArrayLike,
        h: ArrayLike,
        q_init: ArrayLike,
        targets: ArrayLike,
        qpos0: ArrayLike,
    ) -> tuple[jax.Array, ...]:
        """Device arrays for ``episode_fn`` (float32 unless x64 is on): body_pos (B, 3),
        qpos0 (B, nq), q_init (B, 7), targets (B, T, 7) and n_active (B,) int32."""
        return (
            *self.start_inputs(h, qpos0, q_init),
            jnp.asarray(targets, self.float_dtype()),
            jnp.asarray(n_active, jnp.int32),
        )

    def shard_batch(self, arrays: tuple) -> tuple[tuple, int]:
        """Split the batch axis of ``arrays`` across all JAX devices (JAX implementation).

        With one device (or ``impl="warp"``, whose contact buffer spans one device's batch)
        the arrays are returned as they are. Otherwise the batch is padded with copies of its
        last environment to a multiple of the device count and placed with a
        ``NamedSharding``; the jitted episode then runs data-parallel on every device.
        Returns the arrays and the number of padding environments.
        """
        devices = jax.devices()
        if len(devices) < 2 or self.spec.impl == "warp":
            return arrays, 0
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        pad = -arrays[0].shape[0] % len(devices)
        if pad:
            arrays = tuple(jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) for a in arrays)
        sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
        return tuple(jax.device_put(a, sharding) for a in arrays), pad

    def start(
        self,
        n_active: ArrayLike,
        h: ArrayLike,
        q_init: ArrayLike,
        targets: ArrayLike,
        qpos0: np.ndarray,
        record_every: int | None,
    ) -> Callable[[], tuple[np.ndarray, np.ndarray | None]]:
        """Dispatch an MJX rollout; returns ``finish() -> (counts (B, 3), qpos or None)``,
        which waits for it (JAX dispatch is asynchronous: the host is free until then)."""
        b = len(qpos0)
        inputs, pad = self.shard_batch(self.device_inputs(n_active, h, q_init, targets, qpos0))
        fn = self.episode_fn(bool(record_every), b + pad)
        counts, rec, overflow = fn(*inputs)

        def finish():
            check_warp_overflow(np.asarray(overflow)[:b])
            out = np.asarray(counts, dtype=int)[:b]
            if not record_every:
                return out, None
            r = np.asarray(rec[:b], dtype=float)[:, record_every - 1 :: record_every]
            return out, np.concatenate([qpos0[:, None], r], axis=1)

        return finish
