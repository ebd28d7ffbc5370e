"""Search for the next context in a 3-D context box: grid vs projected gradient vs TPE.

The paper found the 3-D task's next context with a tree-structured Parzen estimator
(hyperopt; its authors' follow-up used 100 TPE iterations). This script compares, on fitted
Bayesian ProMPs (3-D contexts, weight dimension 20 or 120, K = 5):

* ``grid``: H_lower on a 20^3 grid (8,000 contexts) in one vmapped call, argmax;
* ``gradient``: :func:`bpromp_jax.acquisition.continuous_search`, 32 random starts x 100
  projected Adam steps (vmapped), jitted;
* ``grid+gradient``: the grid's best point polished by the gradient search (8 more starts);
* ``tpe``: hyperopt's TPE, 100 evaluations of a jitted H_lower (skipped if hyperopt is
  missing: ``pip install .[tpe]``).

It reports the best H_lower found and the time (compile separately). Usage::

    python benchmarks/bench_acquisition.py [--float32] [--json out.json] [--seeds 3]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import provenance
from bpromp_jax.io import save_json


def fitted_model(n: int, dw: int, seed: int):
    from bpromp_jax import BayesianGaussianMixture, predictive
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    rng = np.random.default_rng(seed)
    c = rng.uniform(0.0, 1.0, size=(n, 3))
    a = rng.normal(size=(3, dw))
    w = np.sin(3.0 * c @ a) + 0.05 * rng.normal(size=(n, dw))
    X = np.concatenate([c, w], axis=1)
    prior = paper_covariance_prior(3, dw)
    est = BayesianGaussianMixture(n_components=5, covariance_prior=prior, random_state=seed).fit(X)
    return predictive.conditional_model(est.state_, est.config_, n_context=3)


def timed(fn):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    return time.perf_counter() - t, out


def run_case(dw: int, seed: int, dtype, tpe_evals: int) -> dict:
    from bpromp_jax import acquisition, entropy

    model = fitted_model(12, dw, seed)
    model = jax.tree_util.tree_map(lambda a: a.astype(dtype) if a.dtype.kind == "f" else a, model)
    bounds = jnp.asarray([[0.0, 1.0]] * 3, dtype)
    grid = jnp.asarray(acquisition.box_grid([[0.0, 1.0]] * 3, 20), dtype)
    row: dict = {"weight_dim": dw, "seed": seed}

    select = jax.jit(lambda m, g: acquisition.select_from_grid(m, g)[1:])
    t_c, _ = timed(lambda: select(model, grid))
    t, (_, values) = timed(lambda: select(model, grid))
    row["grid"] = dict(value=float(jnp.max(values)), seconds=t, compile_s=t_c, evaluations=8000)

    def search():
        return acquisition.continuous_search(jax.random.key(seed), model, bounds, 32, 100)

    t_c, _ = timed(search)
    t, (_, value) = timed(search)
    row["gradient"] = dict(value=float(value), seconds=t, compile_s=t_c, evaluations=32 * 101)

    # Grid first, then gradient ascent started from the grid's best point.
    def refine():
        best, _ = select(model, grid)
        return acquisition.continuous_search(
            jax.random.key(seed), model, bounds, 8, 100, initial=best[None]
        )

    t_c, _ = timed(refine)
    t, (_, value) = timed(refine)
    row["grid+gradient"] = dict(
        value=float(value), seconds=t, compile_s=t_c, evaluations=8000 + 9 * 101
    )

    try:
        import hyperopt
    except ImportError:
        row["tpe"] = None
        return row
    geom = entropy.pair_geometry(model)
    h_one = jax.jit(lambda c: entropy.entropy_at(model, geom, c))
    jax.block_until_ready(h_one(grid[0]))
    space = [hyperopt.hp.uniform(f"c{i}", 0.0, 1.0) for i in range(3)]
    t = time.perf_counter()
    trials = hyperopt.Trials()
    hyperopt.fmin(
        lambda c: -float(h_one(jnp.asarray(c, dtype))),
        space,
        algo=hyperopt.tpe.suggest,
        max_evals=tpe_evals,
        trials=trials,
        rstate=np.random.default_rng(seed),
        show_progressbar=False,
    )
    row["tpe"] = dict(
        value=-min(trials.losses()), seconds=time.perf_counter() - t, evaluations=tpe_evals
    )
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Grid vs gradient vs TPE for the next context.")
    parser.add_argument("--float32", action="store_true")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--tpe-evals", type=int, default=100)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    with jax.enable_x64(not args.float32):
        dtype = jnp.float32 if args.float32 else jnp.float64
        rows = [
            run_case(dw, seed, dtype, args.tpe_evals)
            for dw in (20, 120)
            for seed in range(args.seeds)
        ]
    for r in rows:
        parts = [f"D_w={r['weight_dim']:3d} seed={r['seed']}"]
        for name in ("grid", "gradient", "grid+gradient", "tpe"):
            if r.get(name):
                parts.append(
                    f"{name}: H={r[name]['value']:9.3f} in {r[name]['seconds'] * 1e3:8.1f} ms"
                )
        print(" | ".join(parts))
    out = dict(
        device=provenance.device(),
        versions=provenance.versions(),
        dtype=str(jnp.dtype(dtype)),
        rows=rows,
    )
    if args.json:
        save_json(args.json, out)


if __name__ == "__main__":
    main()
