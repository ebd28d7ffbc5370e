"""bpromp-jax: active learning of Bayesian probabilistic movement primitives in JAX.

Kulak, Girgin, Odobez & Calinon, "Active Learning of Bayesian Probabilistic Movement
Primitives", IEEE RA-L 2021. The functional core lives in the submodules
(:mod:`bpromp_jax.bgmm`, :mod:`bpromp_jax.kmeans`, :mod:`bpromp_jax.promp`); the estimators
users import follow scikit-learn's conventions.
"""

from bpromp_jax.mixture import BayesianGaussianMixture

__all__ = ["BayesianGaussianMixture"]
__version__ = "0.1.0"
