"""bpromp-jax: active learning of Bayesian probabilistic movement primitives in JAX.

Kulak, Girgin, Odobez & Calinon, "Active Learning of Bayesian Probabilistic Movement
Primitives", IEEE RA-L 2021. The functional core lives in the submodules
(:mod:`bpromp_jax.bgmm`, :mod:`bpromp_jax.kmeans`, :mod:`bpromp_jax.promp`,
:mod:`bpromp_jax.predictive`, :mod:`bpromp_jax.entropy`, :mod:`bpromp_jax.acquisition`); the
estimators users import follow scikit-learn's conventions.

The estimators are imported on first use (``from bpromp_jax import BayesianProMP``), so that a
light module (``bpromp_jax.progress``, ``bpromp_jax.io``) imports without JAX or scikit-learn.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from bpromp_jax._version import __version__ as __version__

if TYPE_CHECKING:
    from bpromp_jax.bayesian_promp import PAPER_SETTINGS, BayesianProMP
    from bpromp_jax.mixture import BayesianGaussianMixture
    from bpromp_jax.session import TeachingSession

__all__ = ["PAPER_SETTINGS", "BayesianGaussianMixture", "BayesianProMP", "TeachingSession"]

_HOMES = {
    "BayesianGaussianMixture": "bpromp_jax.mixture",
    "BayesianProMP": "bpromp_jax.bayesian_promp",
    "PAPER_SETTINGS": "bpromp_jax.bayesian_promp",
    "TeachingSession": "bpromp_jax.session",
}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        value = getattr(importlib.import_module(_HOMES[name]), name)
        globals()[name] = value  # once
        return value
    raise AttributeError(f"module 'bpromp_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOMES])
