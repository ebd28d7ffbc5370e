"""Pickling that keeps an estimator's precision.

A JAX array pickles as its values and is rebuilt by ``jnp.asarray`` in the loading process,
whose default dtype is float32 unless ``jax_enable_x64`` is on there: a float64 model would
come back float32. :class:`PreservesPrecision` stores every JAX array of an estimator's state
as a NumPy array and rebuilds it with its own dtype (float64 within a scoped
``jax.enable_x64``), so ``pickle.loads(pickle.dumps(model))`` computes as the original does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


class _HostArray:
    """A JAX array's values (NumPy, dtype kept) inside a pickled state; ``key``: a PRNG key
    array, stored as its key data."""

    __slots__ = ("key", "values")

    def __init__(self, values: np.ndarray, key: bool = False):
        self.values = values
        self.key = key


def _to_host(tree):
    def host(x):
        if not isinstance(x, jax.Array):
            return x
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            return _HostArray(np.asarray(jax.random.key_data(x)), key=True)
        return _HostArray(np.asarray(x))

    return jax.tree.map(host, tree)


def _to_device(tree):
    def rebuild(x):
        if not isinstance(x, _HostArray):
            return x
        if x.key:
            return jax.random.wrap_key_data(jnp.asarray(x.values))
        with jax.enable_x64(x.values.dtype.itemsize == 8 and x.values.dtype.kind in "fiuc"):
            return jnp.asarray(x.values, dtype=x.values.dtype)

    return jax.tree.map(rebuild, tree, is_leaf=lambda x: isinstance(x, _HostArray))


class PreservesPrecision:
    """Mixin: JAX arrays in ``__dict__`` (also inside NamedTuples, lists, dicts) pickle with
    their dtype."""

    def __getstate__(self):
        state = super().__getstate__()
        return {key: _to_host(value) for key, value in state.items()}

    def __setstate__(self, state):
        super().__setstate__({key: _to_device(value) for key, value in state.items()})
