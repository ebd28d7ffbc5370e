"""Saving a fitted :class:`bpromp_jax.BayesianProMP` without pickle.

One ``.npz`` file (written atomically, :mod:`bpromp_jax.io`): the demonstrations' contexts and
ProMP weights, the mixture's variational posterior over every component slot
(:class:`bpromp_jax.bgmm.BGMMState`) and its priors (:class:`bpromp_jax.bgmm.BGMMPriors`) as
arrays in the model's precision, and one JSON entry with the format version, the estimator's
and the mixture's parameters and the fit's scalars. Loading rebuilds the fitted estimator from
them, in the precision it was fitted in, without refitting: its predictions, entropies and
requests equal the saved model's. A file of another format version, or not written by
:func:`save_model`, is refused with a ValueError. (Pickling a fitted model also works and keeps
its precision; unlike this format it ties the file to the library's classes.)
"""

from __future__ import annotations

import json
import os
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from bpromp_jax import bgmm, io, promp

#: the estimator class a file is loaded into (``BayesianProMP``, which imports this module)
Model = TypeVar("Model", bound=BaseEstimator)

#: the format :func:`save_model` writes and :func:`load_model` reads
FORMAT_VERSION = 1
_KIND = "bpromp_jax.BayesianProMP"


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray | jax.Array):
        return np.asarray(value).tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_model(model: BaseEstimator, path: str | os.PathLike, extra: dict | None = None) -> None:
    """Write the fitted ``model`` to ``path`` (a ``.npz``; see the module docstring), with
    ``extra`` (JSON-ready) stored beside it for :func:`saved_extra`.

    Raises:
        sklearn.exceptions.NotFittedError: the model is not fitted.
        ValueError: a ``random_state`` that is not an int or None (it cannot be written).
    """
    check_is_fitted(model)
    params = model.get_params(deep=False)
    if params["random_state"] is not None and not isinstance(params["random_state"], int):
        raise ValueError("only an int or None random_state can be saved; set one before fitting")
    mixture = model.mixture_
    meta = {
        "kind": _KIND,
        "format_version": FORMAT_VERSION,
        "params": {k: _jsonable(v) for k, v in params.items()},
        "mixture_params": {k: _jsonable(v) for k, v in mixture.get_params(deep=False).items()},
        "component_slots": mixture._component_slots,
        "n_features_in": int(mixture.n_features_in_),
        "n_iter": int(mixture.n_iter_),
        "converged": bool(mixture.converged_),
        "lower_bound": float(mixture.lower_bound_),
        "lower_bounds": [float(v) for v in mixture.lower_bounds_],
        "n_steps": int(model.n_steps_),
        "n_dims": int(model.n_dims_),
        "mean_precision_prior": float(model.mean_precision_prior_),
        "dtype": np.dtype(model._dtype()).name,
        "extra": dict(extra or {}),
    }
    arrays = {"contexts": model.contexts_, "weights": model.weights_}
    for name, value in mixture._slot_state._asdict().items():
        arrays[f"state.{name}"] = np.asarray(value)
    for name, value in mixture.priors_._asdict().items():
        arrays[f"priors.{name}"] = np.asarray(value)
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
    from bpromp_jax.mixture import BayesianGaussianMixture, _first_components

    meta, arrays = _meta(path)
    dtype = np.dtype(meta["dtype"])
    model = cls(**meta["params"])
    mixture = BayesianGaussianMixture(**meta["mixture_params"])
    mixture._component_slots = meta["component_slots"]
    mixture.n_features_in_ = meta["n_features_in"]
    with jax.enable_x64(dtype == np.float64):
        slot_state = bgmm.BGMMState(
            **{f: jnp.asarray(arrays[f"state.{f}"]) for f in bgmm.BGMMState._fields}
        )
        priors = bgmm.BGMMPriors(
            **{f: jnp.asarray(arrays[f"priors.{f}"]) for f in bgmm.BGMMPriors._fields}
        )
        config = mixture._config(mixture.n_init)
        bounds = np.full(mixture.max_iter, np.nan)
        bounds[: len(meta["lower_bounds"])] = meta["lower_bounds"]
        result = bgmm.FitResult(
            state=_first_components(slot_state, mixture.n_components, config),
            lower_bound=jnp.asarray(meta["lower_bound"], dtype),
            n_iter=jnp.asarray(meta["n_iter"]),
            converged=jnp.asarray(meta["converged"]),
            lower_bounds=jnp.asarray(bounds, dtype),
        )
        mixture._set_fitted(result, priors, config, dtype)
        mixture._slot_state = slot_state
        model.mixture_ = mixture
        model.mean_precision_prior_ = meta["mean_precision_prior"]
        contexts, weights = arrays["contexts"].astype(dtype), arrays["weights"].astype(dtype)
        basis = promp.rbf_basis(
            meta["n_steps"], model.n_basis, meta["n_dims"], normalize=model.normalize_basis,
            dtype=dtype,
        )  # fmt: skip
        return model._set_derived(contexts, weights, basis, meta["n_steps"], meta["n_dims"])
