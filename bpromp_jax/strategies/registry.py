"""The strategies by name, and the checks of concrete inputs before a jitted call."""

from __future__ import annotations

import dataclasses

from bpromp_jax.strategies._base import Strategy
from bpromp_jax.strategies.bayesian import Ours, OursDensity, Random
from bpromp_jax.strategies.conkey19 import Conkey19
from bpromp_jax.strategies.gp import GP
from bpromp_jax.strategies.lookahead import Lookahead

# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------

#: The strategies by name.
STRATEGIES: dict[str, type] = {
    "ours": Ours,
    "random": Random,
    "gp": GP,
    "conkey19": Conkey19,
    "ours_density": OursDensity,  # beyond the paper (docs/method.md, Sec. 11)
    "lookahead": Lookahead,  # beyond the paper (docs/method.md, Sec. 14)
}


def make_strategy(name: str, n_context: int, **options) -> Strategy:
    """Build the strategy ``name`` (one of :data:`STRATEGIES`) for D_c = ``n_context``.

    ``options`` are the strategy's dataclass fields (e.g. ``noise`` for "gp", ``beta`` for
    "conkey19"); unknown names or options raise ValueError.
    """
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; choose one of {sorted(STRATEGIES)}")
    cls = STRATEGIES[name]
    allowed = {f.name for f in dataclasses.fields(cls)} - {"n_context"}
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(
            f"unknown option(s) {sorted(unknown)} for strategy {name!r}; allowed: {sorted(allowed)}"
        )
    return cls(n_context=n_context, **options)
