"""A strategy of a user's own, as docs/api.md shows it ("A strategy of your own")."""

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from bpromp_jax import acquisition, strategies


@dataclasses.dataclass(frozen=True)
class FarthestContext(strategies.StrategyBase):
    """Ask where the nearest demonstrated context is farthest; predict with the BGMM."""

    name: ClassVar[str] = "farthest"
    n_context: int

    def fit(self, key, X, n_demos, covariance_prior):
        config = acquisition.AcquisitionConfig(n_context=self.n_context)
        model = strategies.bgmm_fit(key, X, n_demos, covariance_prior, config)
        shown = jnp.arange(X.shape[0]) < n_demos  # rows past n_demos are padding
        return model, X[:, : self.n_context], shown

    def predict(self, model, contexts):
        return strategies.bgmm_predict(model[0], contexts)

    def select(self, key, model, candidates, exclude):
        _, demonstrated, shown = model
        distance = jnp.linalg.norm(candidates[:, None] - demonstrated[None], axis=-1)
        scores = jnp.min(jnp.where(shown[None], distance, jnp.inf), axis=1)
        return strategies.argmax_allowed(scores, exclude), scores
