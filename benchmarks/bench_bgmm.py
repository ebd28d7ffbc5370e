"""Time JAX BGMM fits against scikit-learn's BayesianGaussianMixture, in one run.

Both sides do the same work: the same data, the same one-hot k-means initial responsibilities,
and a fixed number of VB iterations (``tol = 0``, ``--iters``), so a ratio compares equal
arithmetic; each batch row records the largest relative difference of the 20 fits' lower
bounds between the two sides (``lower_bound_max_rel_diff``), the evidence that the work was
equal. Cases: single fits at the paper's sizes (N = 20, 100, 400; d = 21, 22, 123; K = 5,
full covariances, the paper's covariance prior) and a batch of 20 fits (20 repetitions of an
experiment: vmapped JAX against 20 scikit-learn fits in a loop). Compile time is reported
separately from the steady-state time (median of ``--repeats`` runs).

Usage::

    python benchmarks/bench_bgmm.py [--float32] [--iters 100] [--repeats 5] [--json out.json]

Float64 by default (``jax_enable_x64`` is switched on by this script, not by the library).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from sklearn.cluster import KMeans
from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM

from benchmarks import provenance
from bpromp_jax import bgmm
from bpromp_jax.io import save_json

CASES = [(20, 1, 20), (100, 2, 20), (400, 2, 20), (100, 3, 120), (400, 3, 120)]
N_COMPONENTS = 5
BATCH = 20


def make_data(n: int, dc: int, dw: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=(n, dc))
    a = rng.normal(size=(dc, dw))
    w = np.sin(3.0 * c @ a) + 0.05 * rng.normal(size=(n, dw))
    return np.concatenate([c, w], axis=1)


def covariance_prior(dc: int, dw: int) -> np.ndarray:
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    return paper_covariance_prior(dc, dw)  # docs/method.md, Sec. 2


def kmeans_resp(X: np.ndarray, k: int) -> np.ndarray:
    return np.eye(k)[KMeans(n_clusters=k, n_init=1, random_state=0).fit(X).labels_]


class _FromResp(SklearnBGMM):
    def _initialize_parameters(self, X, random_state, xp=None):
        self._initialize(X, self.resp0_.copy())


def sklearn_fit(X, resp, prior, iters):
    model = _FromResp(n_components=resp.shape[1], covariance_prior=prior, tol=0.0, max_iter=iters)
    model.resp0_ = resp
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X)
    return model


def timed(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def jax_fitter(prior, iters, dtype):
    config = bgmm.BGMMConfig(tol=0.0, max_iter=iters)

    def one(X, resp):
        n, k = resp.shape
        sm, cm = jnp.ones(n, bool), jnp.ones(k, bool)
        pri = bgmm.default_priors(X, sm, cm, "full", covariance_prior=jnp.asarray(prior, dtype))
        return bgmm.fit_from_responsibilities(X, resp, pri, sm, cm, config).lower_bound

    return jax.jit(one), jax.jit(jax.vmap(one))


def bench_case(n: int, dc: int, dw: int, args, dtype) -> dict:
    """Time one data shape: single fit and a batch of ``BATCH`` fits, JAX vs scikit-learn."""
    prior = covariance_prior(dc, dw)
    data = [make_data(n, dc, dw, seed) for seed in range(BATCH)]
    resps = [kmeans_resp(X, N_COMPONENTS) for X in data]
    single, batched = jax_fitter(prior, args.iters, dtype)
    Xs = jnp.asarray(np.stack(data), dtype)
    Rs = jnp.asarray(np.stack(resps), dtype)

    def jax_single():
        return jax.block_until_ready(single(Xs[0], Rs[0]))

    def jax_batch():
        return jax.block_until_ready(batched(Xs, Rs))

    def sk_single():
        return sklearn_fit(data[0], resps[0], prior, args.iters)

    def sk_batch():
        return [sklearn_fit(X, r, prior, args.iters) for X, r in zip(data, resps, strict=True)]

    t = time.perf_counter()
    jax_single()
    compile_single = time.perf_counter() - t
    t = time.perf_counter()
    jax_batch()
    compile_batch = time.perf_counter() - t
    t_single, _ = timed(jax_single, args.repeats)
    t_batch, jax_bounds = timed(jax_batch, args.repeats)
    if args.no_sklearn:  # e.g. on a GPU host: compare with scikit-learn timed elsewhere
        t_sk_single = t_sk_batch = gap = float("nan")
    else:
        t_sk_single, _ = timed(sk_single, args.repeats)
        t_sk_batch, sk_models = timed(sk_batch, max(1, args.repeats // 2))
        # Equal work is only a fair ratio if both sides reach the same fit.
        sk_bounds = np.array([m.lower_bound_ for m in sk_models])
        gap = float(np.max(np.abs(np.asarray(jax_bounds) - sk_bounds) / np.abs(sk_bounds)))
    return dict(
        n=n,
        d=dc + dw,
        k=N_COMPONENTS,
        iters=args.iters,
        jax_single_s=t_single,
        sklearn_single_s=t_sk_single,
        ratio_single=t_sk_single / t_single,
        jax_batch20_s=t_batch,
        sklearn_batch20_s=t_sk_batch,
        ratio_batch20=t_sk_batch / t_batch,
        compile_single_s=compile_single,
        compile_batch20_s=compile_batch,
        lower_bound_max_rel_diff=gap,
    )


def run(args) -> dict:
    dtype = jnp.float32 if args.float32 else jnp.float64
    rows = []
    for n, dc, dw in CASES:
        row = bench_case(n, dc, dw, args, dtype)
        rows.append(row)
        print(
            f"N={n:4d} d={row['d']:4d}  single: jax {row['jax_single_s'] * 1e3:8.2f} ms  sklearn "
            f"{row['sklearn_single_s'] * 1e3:8.2f} ms  x{row['ratio_single']:6.1f} | batch of "
            f"{BATCH}: jax {row['jax_batch20_s'] * 1e3:8.2f} ms  sklearn "
            f"{row['sklearn_batch20_s'] * 1e3:9.2f} ms  x{row['ratio_batch20']:6.1f} | compile "
            f"{row['compile_single_s']:.1f} s / {row['compile_batch20_s']:.1f} s | lower bound "
            f"rel. diff {row['lower_bound_max_rel_diff']:.1e}",
            flush=True,
        )
    return dict(
        device=provenance.device(),
        versions=provenance.versions(),
        dtype=str(jnp.dtype(dtype)),
        rows=rows,
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--float32", action="store_true", help="run JAX in float32")
    parser.add_argument("--iters", type=int, default=100, help="VB iterations per fit")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions (median)")
    parser.add_argument("--json", help="write the results to this JSON file")
    parser.add_argument("--no-sklearn", action="store_true", help="time only the JAX side")
    args = parser.parse_args(argv)
    with jax.enable_x64(not args.float32):
        result = run(args)
    device = result["device"]
    print(f"device: {device['device_kind']} ({device['platform']}), dtype {result['dtype']}")
    if args.json:
        save_json(args.json, result)


if __name__ == "__main__":
    main()
