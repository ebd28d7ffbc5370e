"""Saving a fitted :class:`bpromp_jax.BayesianProMP` without pickle.

One ``.npz`` file (written atomically, :mod:`bpromp_jax.io`): the demonstrations' contexts and
ProMP weights, the padded data and key of the fit, the BGMM fit
(:class:`bpromp_jax.acquisition.ModelFit`: the variational posterior over every component
slot and its priors), the conditional model p(w | c) and the strategy's model, as arrays in
the model's precision, and one JSON entry with the format version and the estimator's
parameters (its ``strategy`` a registered name or an import path). Loading rebuilds the fitted
estimator from them, in the precision it was fitted in, without refitting: its predictions,
entropies and requests equal the saved model's. A file of another format version, or not written by
:func:`save_model`, is refused with a ValueError. (Pickling a fitted model also works and keeps
its precision; unlike this format it ties the file to the library's classes.)
"""

from __future__ import annotations

import functools
import json
import os
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from bpromp_jax import acquisition, io, promp

#: the estimator class a file is loaded into (``BayesianProMP``, which imports this module)
Model = TypeVar("Model", bound=BaseEstimator)

#: the format :func:`save_model` writes and :func:`load_model` reads
FORMAT_VERSION = 2
_KIND = "bpromp_jax.BayesianProMP"


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray | jax.Array):
        return np.asarray(value).tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _leaves(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    """``{prefix.i: leaf}`` of a pytree (PRNG keys as their key data)."""
    out = {}
    for i, leaf in enumerate(jax.tree.leaves(tree)):
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
            out[f"{prefix}.key.{i}"] = np.asarray(leaf)
        else:
            out[f"{prefix}.{i}"] = np.asarray(leaf)
    return out


def _unflatten(prefix: str, arrays, like: Any) -> Any:
    """The pytree of structure ``like`` (arrays or shape structs) from :func:`_leaves`'s."""
    leaves, treedef = jax.tree.flatten(like)
    values = []
    for i, _ in enumerate(leaves):
        if f"{prefix}.key.{i}" in arrays:
            values.append(jax.random.wrap_key_data(jnp.asarray(arrays[f"{prefix}.key.{i}"])))
        else:
            values.append(jnp.asarray(arrays[f"{prefix}.{i}"]))
    return jax.tree.unflatten(treedef, values)


def save_model(model: BaseEstimator, path: str | os.PathLike, extra: dict | None = None) -> None:
    """Write the fitted ``model`` to ``path`` (a ``.npz``; see the module docstring), with
    ``extra`` (JSON-ready) stored beside it for :func:`saved_extra`.

    Raises:
        sklearn.exceptions.NotFittedError: the model is not fitted.
        ValueError: a ``random_state`` that is not an int or None, or a ``strategy`` that is
            not a registered name or an import path (they cannot be written as JSON).
    """
    check_is_fitted(model)
    params = model.get_params(deep=False)
    if params["random_state"] is not None and not isinstance(params["random_state"], int):
        raise ValueError("only an int or None random_state can be saved; set one before fitting")
    if not isinstance(params["strategy"], str):
        raise ValueError(
            "only a strategy given by name or import path ('package.module:Class') can be saved"
        )
    meta = {
        "kind": _KIND,
        "format_version": FORMAT_VERSION,
        "params": {k: _jsonable(v) for k, v in params.items()},
        "n_steps": int(model.n_steps_),
        "n_dims": int(model.n_dims_),
        "dtype": np.dtype(model._dtype()).name,
        "extra": dict(extra or {}),
    }
    arrays = {
        "contexts": model.contexts_,
        "weights": model.weights_,
        "data": np.asarray(model.data_),
        "covariance_prior": np.asarray(model.covariance_prior_),
        "key": np.asarray(jax.random.key_data(model.key_)),
        **_leaves("fit", model.model_fit_),
        **_leaves("model", model.model_),
        **_leaves("strategy", model.strategy_model_),
    }
    io.save_npz(path, {**arrays, "meta_json": json.dumps(meta)})


def _meta(path: str | os.PathLike) -> tuple[dict, Any]:
    """(meta, the open arrays) of a saved model; ValueError if it is not one of this format."""
    try:
        arrays = io.load_npz(path)
        meta = json.loads(str(arrays.pop("meta_json")))
    except Exception as e:  # a zip, key or JSON error: not a saved model
        raise ValueError(f"{path} is not a saved BayesianProMP ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("kind") != _KIND:
        raise ValueError(f"{path} is not a saved BayesianProMP")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path} has format version {meta.get('format_version')!r}; this bpromp-jax reads "
            f"version {FORMAT_VERSION}"
        )
    return meta, arrays


def saved_extra(path: str | os.PathLike) -> dict:
    """The ``extra`` a model was saved with (ValueError as :func:`load_model`)."""
    return _meta(path)[0].get("extra", {})


def load_model(path: str | os.PathLike, cls: type[Model]) -> Model:
    """The fitted model :func:`save_model` wrote to ``path``, as a ``cls``
    (:class:`bpromp_jax.BayesianProMP`; :meth:`BayesianProMP.load` passes itself).

    Raises:
        ValueError: the file cannot be read, was not written by :func:`save_model`, or has
            another format version.
    """
    meta, arrays = _meta(path)
    dtype = np.dtype(meta["dtype"])
    model = cls(**meta["params"])
    with jax.enable_x64(dtype == np.float64):
        contexts, weights = arrays["contexts"].astype(dtype), arrays["weights"].astype(dtype)
        dc = contexts.shape[1]
        strategy = model._strategy(dc)
        config = strategy.acquisition_config or model._acquisition_config(dc)
        X = jnp.asarray(arrays["data"])
        prior = jnp.asarray(arrays["covariance_prior"])
        key = jax.random.wrap_key_data(jnp.asarray(arrays["key"]))
        n = jnp.asarray(len(contexts), jnp.int32)
        k_fit, _ = jax.random.split(key)
        # the structures of the saved pytrees, traced (no fit runs)
        like_model, like_fit = jax.eval_shape(
            functools.partial(acquisition.fit_model, config=config), k_fit, X, n, prior
        )
        like_strategy = jax.eval_shape(strategy.fit, k_fit, X, n, prior)
        model.model_fit_ = _unflatten("fit", arrays, like_fit)
        model.strategy_, model.key_, model.data_, model.covariance_prior_ = strategy, key, X, prior
        model.strategy_model_ = _unflatten("strategy", arrays, like_strategy)
        conditional = _unflatten("model", arrays, like_model)
        basis = promp.rbf_basis(
            meta["n_steps"], model.n_basis, meta["n_dims"], normalize=model.normalize_basis,
            dtype=dtype,
        )  # fmt: skip
        return model._set_derived(
            contexts, weights, basis, meta["n_steps"], meta["n_dims"], conditional, config
        )
