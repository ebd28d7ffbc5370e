"""Which beta_0 ``mean_precision_prior="auto"`` chooses on the demonstrations of a finished run.

Refits the BGMM of :func:`bpromp_jax.acquisition.fit_model` with ``"auto"`` (one fit per value
of :data:`bpromp_jax.bgmm.MEAN_PRECISION_GRID`, the largest full evidence lower bound kept,
docs/method.md Sec. 13) on the first n demonstrations of one arm of a ``results.npz``
(:mod:`benchmarks.active_learning`), for every repetition and every n from 2 to the run's last,
with the paper's covariance prior and K = min(5, n - 1). The initialisation keys are this
script's (``--seed``), not the run's: the choice is checked, not replayed. float64.

Usage::

    python benchmarks/auto_refit.py benchmarks/results/al_3d_blocks --arm ours@auto/top_component
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def chosen_priors(results: dict, arm: str, seed: int = 0) -> np.ndarray:
    """(R, N_max - 1) chosen beta_0 per repetition and number of demonstrations 2 ... N_max."""
    from bpromp_jax import acquisition
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    names = [str(s) for s in results["strategies"]]
    if arm not in names:
        raise ValueError(f"arm {arm!r} is not in the run: {names}")
    dc = int(np.asarray(results["test_contexts"]).shape[-1])
    X = np.asarray(results["X"], np.float64)[names.index(arm)]  # (R, N_max, dc + dw)
    config = acquisition.AcquisitionConfig(n_context=dc, mean_precision_prior="auto")
    prior = jnp.asarray(paper_covariance_prior(dc, X.shape[-1] - dc))

    n_max = X.shape[1]
    out = np.zeros((X.shape[0], n_max - 1))
    for r in range(X.shape[0]):
        key, x = jax.random.key(seed + r), jnp.asarray(X[r])  # one copy per repetition
        for j, n in enumerate(range(2, n_max + 1)):
            fit = acquisition.fit_model_compiled(key, x, jnp.asarray(n), prior, config)
            out[r, j] = float(fit[1].mean_precision_prior)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="a run folder holding results.npz")
    parser.add_argument("--arm", required=True, help="the arm, as named in the results")
    parser.add_argument("--seed", type=int, default=0, help="first initialisation key")
    args = parser.parse_args(argv)
    from bpromp_jax import experiment

    results = experiment.load_results(args.run / experiment.RESULTS)
    with jax.enable_x64(True):
        priors = chosen_priors(results, args.arm, args.seed)
    values, counts = np.unique(priors, return_counts=True)
    report = {
        "arm": args.arm,
        "fits": int(priors.size),
        "repetitions_off_1": int((priors != 1.0).any(axis=1).sum()),
        "chosen": {f"{v:g}": int(c) for v, c in zip(values, counts, strict=True)},
    }
    json.dump(report, sys.stdout, indent=1)
    print()
    return report


if __name__ == "__main__":
    main()
