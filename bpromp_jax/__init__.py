"""bpromp-jax: active learning of Bayesian probabilistic movement primitives in JAX.

Kulak, Girgin, Odobez & Calinon, "Active Learning of Bayesian Probabilistic Movement
Primitives", IEEE RA-L 2021. The functional core lives in the submodules
(:mod:`bpromp_jax.bgmm`, :mod:`bpromp_jax.kmeans`, :mod:`bpromp_jax.promp`,
:mod:`bpromp_jax.predictive`, :mod:`bpromp_jax.entropy`, :mod:`bpromp_jax.acquisition`); the
estimators users import follow scikit-learn's conventions.
"""

from bpromp_jax._version import __version__ as __version__
from bpromp_jax.bayesian_promp import BayesianProMP
from bpromp_jax.mixture import BayesianGaussianMixture
from bpromp_jax.session import TeachingSession

__all__ = ["BayesianGaussianMixture", "BayesianProMP", "TeachingSession"]
