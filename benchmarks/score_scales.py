"""How far each term of the information-density score moves over the context box.

For a finished active-learning run (``benchmarks/active_learning.py``), refits the BGMM of each
repetition's first N demonstrations of ``--strategy`` (float64) and reports, per N, the median
over repetitions of the range (max - min over an evenly spaced grid of the box) of the epistemic
entropy bound H_lower(c) and of the context log density log p(c) (docs/method.md, Sec. 11). The
score H_lower + lambda log p can only move a request where lambda times the second range is
comparable with the first.

Usage::

    python benchmarks/score_scales.py benchmarks/results/al_1d_density --n-demos 6,10,22
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def score_scales(
    results: dict,
    strategy: str,
    n_demos: list[int],
    per_dim: int | None = None,
    repetitions: int | None = None,
) -> dict:
    """{N: {"entropy_range": median nats, "log_density_range": median nats}} over the first
    ``repetitions`` repetitions (default all), on a grid of ``per_dim`` points per axis
    (default 100 in 1-D, 30 in 2-D, 12 above)."""
    import jax
    import jax.numpy as jnp

    from bpromp_jax import entropy, predictive
    from bpromp_jax.acquisition import box_grid
    from bpromp_jax.bayesian_promp import paper_covariance_prior
    from bpromp_jax.strategies import make_strategy

    names = [str(s) for s in results["strategies"]]
    if strategy not in names:
        raise SystemExit(f"error: the run has no strategy {strategy!r}; it has {names}")
    X = np.asarray(results["X"])[names.index(strategy)][:repetitions]  # (R, N_max, d)
    bounds = np.asarray(results["bounds"], float)
    dc = len(bounds)
    per_dim = per_dim or {1: 100, 2: 30}.get(dc, 12)
    out = {}
    with jax.enable_x64(True):
        grid = jnp.asarray(box_grid(bounds, per_dim))
        model_of = make_strategy("ours", dc)
        prior = jnp.asarray(paper_covariance_prior(dc, X.shape[-1] - dc))
        log_p = jax.jit(jax.vmap(predictive.context_log_density, in_axes=(None, 0)))
        for n in n_demos:
            h_range, p_range = [], []
            for rep, x in enumerate(X):
                model = model_of.fit(jax.random.key(rep), jnp.asarray(x), jnp.asarray(n), prior)
                h = np.asarray(entropy.epistemic_entropy(model, grid))
                lp = np.asarray(log_p(model, grid))
                h_range.append(h.max() - h.min())
                p_range.append(lp.max() - lp.min())
            out[int(n)] = {
                "entropy_range": float(np.median(h_range)),
                "log_density_range": float(np.median(p_range)),
            }
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="run folder (or its results.npz)")
    ap.add_argument("--strategy", default="ours_density", help="whose demonstrations")
    ap.add_argument("--n-demos", default="6,10,22", help="numbers of demonstrations")
    a = ap.parse_args(argv)
    from bpromp_jax import experiment

    path = a.run / experiment.RESULTS if a.run.is_dir() else a.run
    if not path.is_file():
        raise SystemExit(f"error: {path} not found (is the run complete?)")
    n_demos = [int(n) for n in a.n_demos.split(",")]
    report = score_scales(experiment.load_results(path), a.strategy, n_demos)
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
