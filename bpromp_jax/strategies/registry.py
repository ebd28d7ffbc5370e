"""The strategies by name, and strategies given by name, import path, class or object."""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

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
    "ours": Ours,  # the paper's acquisition (Algorithm 1), by the paper's name
    "random": Random,
    "gp": GP,
    "conkey19": Conkey19,
    "ours_density": OursDensity,  # beyond the paper (docs/method.md, Sec. 11)
    "lookahead": Lookahead,  # beyond the paper (docs/method.md, Sec. 14)
}


#: Other names of registered strategies.
ALIASES: dict[str, str] = {"entropy": "ours"}


def canonical_name(name: str) -> str:
    """The registered name ``name`` stands for (``"entropy"`` -> ``"ours"``); ValueError for
    an unknown one."""
    name = ALIASES.get(name, name)
    if name not in STRATEGIES:
        raise ValueError(
            f"unknown strategy {name!r}; choose one of {sorted({*STRATEGIES, *ALIASES})}"
        )
    return name


def make_strategy(name: str, n_context: int, **options) -> Strategy:
    """Build the strategy ``name`` (one of :data:`STRATEGIES`) for D_c = ``n_context``.

    ``name`` may be an alias (:data:`ALIASES`: ``"entropy"`` is the paper's ``"ours"``).
    ``options`` are the strategy's dataclass fields (e.g. ``noise`` for "gp", ``beta`` for
    "conkey19"); unknown names or options raise ValueError.
    """
    name = canonical_name(name)
    allowed = strategy_options(name)
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(
            f"unknown option(s) {sorted(unknown)} for strategy {name!r}; allowed: {sorted(allowed)}"
        )
    return STRATEGIES[name](n_context=n_context, **options)


def strategy_options(spec: str | type) -> frozenset[str]:
    """The options :func:`resolve_strategy` takes for ``spec``: a registered name, an import
    path ``"package.module:Class"`` or a class, its dataclass fields but ``n_context`` (none for
    a class that is not a dataclass, or an object at an import path). ValueError for an
    unknown name or path."""
    if isinstance(spec, str):
        spec = _import(spec) if is_import_path(spec) else STRATEGIES[canonical_name(spec)]
    if not (isinstance(spec, type) and dataclasses.is_dataclass(spec)):
        return frozenset()
    return frozenset(f.name for f in dataclasses.fields(spec) if f.init) - {"n_context"}


#: What :class:`Strategy` asks of an object (its attributes and methods).
_MEMBERS = tuple(
    sorted({*Strategy.__annotations__, *(n for n in vars(Strategy) if not n.startswith("_"))})
)


def is_import_path(spec: str) -> bool:
    """Whether ``spec`` names a strategy by import path, ``package.module:Class``."""
    return ":" in spec


def _import(path: str) -> Any:
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise ValueError(f"a strategy's import path reads 'package.module:Class', got {path!r}")
    try:
        target = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"cannot import {module!r} for strategy {path!r}: {e}") from None
    for part in attr.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise ValueError(f"{module!r} has no {attr!r} (strategy {path!r})") from None
    return target


def resolve_strategy(spec: Any, n_context: int, **options) -> Strategy:
    """The strategy ``spec`` stands for, for D_c = ``n_context``.

    ``spec`` is a registered name (:data:`STRATEGIES`, built with ``options``), an import path
    ``"package.module:Class"`` (the convention of uvicorn and entry points) or a class, built
    as ``Class(n_context=n_context, **options)``, or a strategy object, used as it is (its
    ``n_context`` must equal ``n_context``; ``options`` must be empty). ValueError otherwise.
    """
    if isinstance(spec, str):
        if not is_import_path(spec):
            return make_strategy(spec, n_context, **options)
        spec = _import(spec)
    if isinstance(spec, type):
        try:
            spec = spec(n_context=n_context, **options)
        except TypeError as e:
            raise ValueError(f"cannot build strategy {spec.__name__}: {e}") from None
    elif options:
        raise ValueError(f"options {sorted(options)} given for a strategy object {spec!r}")
    if not isinstance(spec, Strategy):
        missing = [m for m in _MEMBERS if not hasattr(spec, m)]
        raise ValueError(
            f"{spec!r} is not a strategy: it lacks {', '.join(missing)} (subclass "
            "bpromp_jax.strategies.StrategyBase)"
        )
    if spec.n_context != n_context:
        raise ValueError(
            f"strategy {spec.name!r} has n_context {spec.n_context}, the data {n_context}"
        )
    try:
        hash(spec)
    except TypeError:
        raise ValueError(
            f"strategy {spec.name!r} is not hashable: make it a frozen dataclass "
            "(it is a static argument of compiled steps)"
        ) from None
    return spec


def strategy_label(spec: Any) -> str:
    """A strategy spec as text: a name or import path as given, a class or object as its
    ``module:Class`` import path."""
    if isinstance(spec, str):
        return spec
    cls = spec if isinstance(spec, type) else type(spec)
    return f"{cls.__module__}:{cls.__qualname__}"
