"""A short, real demonstration of the JAX BGMM on contextual ProMP data (`bpromp-bgmm-demo`).

What it does, on the CPU in about a minute:

1. Makes demonstrations like the paper's 1-D pouring task: for a pitcher fill ``c`` in
   [0.05, 1], a tilt-angle trajectory of T = 200 steps (the fuller the pitcher, the less it
   tilts), with human-like variation in timing and amplitude; projects each onto 20 RBFs
   (Eq. 2) and forms the joint vectors ``[c, w]`` (d = 21).
2. Fits ``bpromp_jax.BayesianGaussianMixture`` and scikit-learn's estimator from the same
   initial responsibilities with the paper's priors (docs/method.md, Sec. 2) and reports the
   largest relative difference of the fitted attributes.
3. Runs 20 "repetitions" of an active-learning-sized problem at once: 20 random datasets of
   N = 2..22 demonstrations, padded and masked so that ONE compiled, vmapped function fits
   them all with K = min(5, N - 1); compares the wall time with 20 scikit-learn fits.
4. Writes ``results.json`` and a figure (PNG and PDF) of the fitted mixture in the
   (context, first weight) plane, and the lower bound against iterations.

Usage::

    python benchmarks/demo_bgmm.py [--out outputs/demo_bgmm] [--float32]

Float64 by default (switched on here, never by the library).
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def make_demonstrations(n: int, seed: int, n_steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Contexts (n, 1) and tilt-angle trajectories (n, T, 1) in radians."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=n)
    t = np.linspace(0.0, 1.0, n_steps)
    peak = 2.2 - 1.2 * c + 0.05 * rng.normal(size=n)  # fuller pitcher: less tilt
    onset = 0.25 + 0.05 * rng.normal(size=n)  # human-like timing variation
    rise = 1.0 / (1.0 + np.exp(-(t[None, :] - onset[:, None]) / 0.05))
    hold = 1.0 / (1.0 + np.exp((t[None, :] - 0.8) / 0.04))
    traj = peak[:, None] * rise * (0.4 + 0.6 * hold)
    return c[:, None], traj[:, :, None]


def joint_vectors(contexts: np.ndarray, trajectories: np.ndarray) -> np.ndarray:
    from bpromp_jax import promp

    basis = promp.rbf_basis(trajectories.shape[1], 20, trajectories.shape[2])
    w = np.asarray(promp.fit_weights(basis, jnp.asarray(trajectories)))
    return np.concatenate([contexts, w], axis=1)


def covariance_prior(dc: int, dw: int) -> np.ndarray:
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    return paper_covariance_prior(dc, dw)  # docs/method.md, Sec. 2


def parity_with_sklearn(X: np.ndarray, k: int) -> dict:
    from sklearn.cluster import KMeans
    from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM

    from bpromp_jax import BayesianGaussianMixture

    resp = np.eye(k)[KMeans(n_clusters=k, n_init=1, random_state=0).fit(X).labels_]

    class SklearnFromResp(SklearnBGMM):
        def _initialize_parameters(self, X, random_state, xp=None):
            self._initialize(X, resp.copy())

    class OursFromResp(BayesianGaussianMixture):
        def _initial_responsibilities(self, X):
            return resp

    kw = dict(n_components=k, covariance_prior=covariance_prior(1, X.shape[1] - 1))
    t = time.perf_counter()
    ours = OursFromResp(**kw).fit(X)
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    ref = SklearnFromResp(**kw).fit(X)
    t_ref = time.perf_counter() - t
    diffs = {}
    for name in ["weights_", "means_", "covariances_", "precisions_cholesky_", "lower_bound_"]:
        a, b = np.asarray(getattr(ours, name)), np.asarray(getattr(ref, name))
        diffs[name] = float(np.max(np.abs(a - b)) / np.max(np.abs(b)))
    return dict(
        max_relative_difference=diffs,
        n_iter=[ours.n_iter_, ref.n_iter_],
        seconds_first_fit_incl_compile=t_ours,
        seconds_sklearn=t_ref,
        model=ours,
    )


def batched_repetitions(n_rep: int, n_max: int, seed: int) -> dict:
    from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM

    from bpromp_jax import bgmm

    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, n_max + 1, size=n_rep)
    datasets = [joint_vectors(*make_demonstrations(int(n), seed + i)) for i, n in enumerate(sizes)]
    d = datasets[0].shape[1]
    X = np.full((n_rep, n_max, d), np.nan)  # NaN padding: masked rows have no effect
    for i, data in enumerate(datasets):
        X[i, : len(data)] = data
    k_max = 5
    n_active = jnp.asarray(sizes)
    sample_mask = jnp.arange(n_max)[None, :] < n_active[:, None]
    component_mask = jnp.arange(k_max)[None, :] < jnp.minimum(5, n_active - 1)[:, None]
    prior = jnp.asarray(covariance_prior(1, d - 1))
    config = bgmm.BGMMConfig()

    def fit_one(key, x, sm, cm):
        priors = bgmm.default_priors(x, sm, cm, "full", covariance_prior=prior)
        result = bgmm.fit(key, x, priors, sm, cm, config)
        return result.lower_bound, bgmm.mixture_weights(result.state, config), result.n_iter

    fit_all = jax.jit(jax.vmap(fit_one))
    keys = jax.random.split(jax.random.key(seed), n_rep)
    args = (keys, jnp.asarray(X), sample_mask, component_mask)
    t = time.perf_counter()
    jax.block_until_ready(fit_all(*args))
    t_compile = time.perf_counter() - t
    t = time.perf_counter()
    lb, weights, n_iter = jax.block_until_ready(fit_all(*args))
    t_run = time.perf_counter() - t
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for data in datasets:
            SklearnBGMM(n_components=min(5, len(data) - 1), covariance_prior=np.asarray(prior)).fit(
                data
            )
    t_sklearn = time.perf_counter() - t
    return dict(
        sizes=sizes.tolist(),
        lower_bounds=np.asarray(lb).tolist(),
        n_iter=np.asarray(n_iter).tolist(),
        effective_components=np.sum(np.asarray(weights) > 0.01, axis=1).tolist(),
        seconds_compile_and_first_run=t_compile,
        seconds_batched=t_run,
        seconds_sklearn_loop=t_sklearn,
        speedup=t_sklearn / t_run,
    )


def plot(model, X: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    j = 1 + int(np.argmax(np.var(X[:, 1:], axis=0)))  # the most variable ProMP weight
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    ax.scatter(X[:, 0], X[:, j], s=12, c="0.3", label="demonstrations")
    for k in np.flatnonzero(model.weights_ > 0.01):
        cov = model.covariances_[k][np.ix_([0, j], [0, j])]
        vals, vecs = np.linalg.eigh(cov)
        angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
        ell = Ellipse(
            model.means_[k, [0, j]],
            *(2 * 2 * np.sqrt(vals[::-1])),
            angle=angle,
            alpha=0.25 + 0.5 * model.weights_[k],
            color=f"C{k}",
        )
        ax.add_patch(ell)
        ax.plot(*model.means_[k, [0, j]], "x", color=f"C{k}")
    ax.set_xlabel("context c (pitcher fill)")
    ax.set_ylabel(f"ProMP weight {j - 1} (the most variable)")
    ax.set_title("BGMM over [c, w]: components (2 sd)")
    axes[1].plot(np.arange(1, len(model.lower_bounds_) + 1), model.lower_bounds_, "o-")
    axes[1].set_xlabel("VB iteration")
    axes[1].set_ylabel("evidence lower bound")
    axes[1].set_title("lower bound never decreases")
    fig.tight_layout()
    for suffix in (".png", ".pdf"):
        fig.savefig(path.with_suffix(suffix), dpi=120)
    plt.close(fig)


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description="Demonstrate the JAX BGMM on ProMP data.")
    parser.add_argument("--out", default="outputs/demo_bgmm", help="output folder")
    parser.add_argument("--float32", action="store_true", help="run in float32")
    parser.add_argument("--n-demos", type=int, default=60, help="demonstrations in step 2")
    parser.add_argument("--repetitions", type=int, default=20, help="datasets in step 3")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if argv is None:  # the console script: the batched-LAPACK deadlock (bpromp_jax/runtime.py)
        from bpromp_jax.runtime import configure_cpu_runtime

        configure_cpu_runtime()
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        parser.error(f"cannot create the output folder {out}: {err}")
    with jax.enable_x64(not args.float32):  # scoped: the caller's setting is restored
        return run(args, out)


def run(args, out: Path) -> Path:
    from benchmarks import provenance
    from bpromp_jax.io import save_json

    X = joint_vectors(*make_demonstrations(args.n_demos, args.seed))
    parity = parity_with_sklearn(X, k=5)
    model = parity.pop("model")
    print(f"[1] {args.n_demos} demonstrations -> joint vectors [c, w] of dimension {X.shape[1]}")
    print(f"[2] parity with scikit-learn (same start): {parity['max_relative_difference']}")
    batch = batched_repetitions(args.repetitions, 22, args.seed + 1)
    print(
        f"[3] {args.repetitions} masked fits (N = 2..22) in one vmapped call: "
        f"{batch['seconds_batched'] * 1e3:.1f} ms "
        f"(compile {batch['seconds_compile_and_first_run']:.1f} s)"
        f"; scikit-learn loop {batch['seconds_sklearn_loop'] * 1e3:.1f} ms; x{batch['speedup']:.1f}"
    )
    plot(model, X, out / "bgmm")
    results = dict(
        dtype="float32" if args.float32 else "float64",
        device=str(jax.devices()[0].device_kind),
        versions=provenance.versions(),
        n_demos=args.n_demos,
        parity=parity,
        batched=batch,
        weights=model.weights_.tolist(),
    )
    save_json(out / "results.json", results)
    print(f"[4] wrote {out / 'results.json'}, {out / 'bgmm.png'} and {out / 'bgmm.pdf'}")
    return out


def console() -> None:
    """The ``bpromp-bgmm-demo`` console script: :func:`main`, exit status 0 once it has run (its
    return value is for programs)."""
    main()


if __name__ == "__main__":
    main()
