"""Time the epistemic entropy over context grids: JAX against the NumPy reference loop.

For each case a BGMM with K = 5 components is fitted (``bpromp_jax.BayesianGaussianMixture``,
scikit-learn-compatible, the paper's covariance prior, float64) to synthetic ``[c, w]`` data:
N = 40 demonstrations whose contexts fall into 5 clusters (so that the 5 components are really
used) and whose weights are a smooth, cluster-dependent function of the context. Then the
entropy lower bound (alpha = 1/2, the paper's acquisition function) is evaluated on a grid:

* D_c = 1: 100 contexts (linspace), D_c = 2: 400 (20 x 20), D_c = 3: 8,000 (20^3),
* weight dimensions D_w = 20 and 120,

by ``jax.jit(lambda m, c: entropy.epistemic_entropy(m, c))`` (compile time reported separately;
then the median of ``--repeats`` runs, each ended by ``block_until_ready``) and by the
independent reference ``benchmarks/reference_entropy.py`` (plain NumPy/SciPy, one context at
a time, always float64). When the reference loop would exceed ``--ref-budget`` seconds it is
timed on a random subset of the grid and extrapolated linearly to the whole grid; the output
says so. The largest deviation of JAX from the reference on the contexts the reference
evaluated is reported too.

Usage::

    python benchmarks/bench_entropy.py [--float32] [--no-reference] [--repeats 5]
        [--ref-budget 60] [--ref-min 10] [--weights 20 120] [--contexts 1 2 3] [--json out.json]

Float64 by default, inside ``with jax.enable_x64(True):`` (never a global flag flip);
``--float32`` runs JAX in float32 on the same fitted models (the reference stays float64).
``--no-reference`` times only JAX (e.g. on a GPU host). Needs no internet access.

BLAS threads: ``--blas-threads 1`` (the default) limits OpenBLAS to one thread with
threadpoolctl, for NumPy/SciPy and for JAX's CPU LAPACK calls (eigh, Cholesky), which go through
SciPy's OpenBLAS. On a loaded 2-core CPU, OpenBLAS's default 2 threads made
every 120 x 120 LAPACK call ~100x slower when the other core was busy (reference: 2.8 s instead
of 14 ms per context; JAX, D_c = 1, D_w = 120: 2.9 s instead of 21 ms per grid). ``0`` leaves
the libraries' defaults.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import statistics
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import provenance
from benchmarks import reference_entropy as ref
from bpromp_jax import BayesianGaussianMixture, entropy, predictive
from bpromp_jax.acquisition import box_grid
from bpromp_jax.io import save_json

N_COMPONENTS = 5
GRID_POINTS = {1: 100, 2: 20, 3: 20}  # per axis: 100, 20 x 20, 20^3 contexts
ATTRS = ("weights_", "means_", "covariances_", "degrees_of_freedom_", "mean_precision_")


def make_data(n: int, dc: int, dw: int, seed: int) -> np.ndarray:
    """[c, w] rows: contexts in 5 clusters in [0, 1]^dc, weights smooth in c per cluster."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.1, 0.9, size=(N_COMPONENTS, dc))
    if dc == 1:  # well separated in 1-D too
        centres[:, 0] = np.linspace(0.1, 0.9, N_COMPONENTS)
    labels = np.arange(n) % N_COMPONENTS
    c = np.clip(centres[labels] + 0.03 * rng.normal(size=(n, dc)), 0.0, 1.0)
    a = rng.normal(size=(dc, dw))
    offsets = rng.normal(size=(N_COMPONENTS, dw))
    w = np.sin(3.0 * c @ a) + 0.5 * offsets[labels] + 0.05 * rng.normal(size=(n, dw))
    return np.concatenate([c, w], axis=1)


def covariance_prior(dc: int, dw: int) -> np.ndarray:
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    return paper_covariance_prior(dc, dw)  # docs/method.md, Sec. 2


def context_grid(dc: int) -> np.ndarray:
    """The benchmark's grid over the unit box [0, 1]^dc."""
    return box_grid([[0.0, 1.0]] * dc, GRID_POINTS[dc])


def fit_model(dc: int, dw: int, n: int, seed: int):
    """Fit in float64 (the same model for both precisions)."""
    X = make_data(n, dc, dw, seed)
    with jax.enable_x64(True), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = BayesianGaussianMixture(
            n_components=N_COMPONENTS, covariance_prior=covariance_prior(dc, dw), random_state=0
        ).fit(X)
    return est


def to_float32(state):
    return type(state)(
        *(
            np.asarray(a).astype(np.float32)
            if np.issubdtype(np.asarray(a).dtype, np.floating)
            else np.asarray(a)
            for a in state
        )
    )


def device_name() -> str:
    d = provenance.device()
    if d["platform"] == "cpu":
        return f"cpu ({d['device_kind']}; {d['cpu']}, {d['cpu_count']} cores)"
    return f"{d['platform']} ({d['device_kind']}) x{len(d['jax_devices'])}"


def time_jax(model, contexts, repeats: int):
    fn = jax.jit(lambda m, c: entropy.epistemic_entropy(m, c))
    model = jax.device_put(model)
    contexts = jax.device_put(contexts)
    t = time.perf_counter()
    compiled = fn.lower(model, contexts).compile()
    compile_s = time.perf_counter() - t
    out = compiled(model, contexts).block_until_ready()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = compiled(model, contexts).block_until_ready()
        times.append(time.perf_counter() - t)
    return compile_s, statistics.median(times), np.asarray(out, dtype=np.float64)


def time_reference(
    attrs: dict, dc: int, contexts: np.ndarray, budget_s: float, min_contexts: int, seed: int
):
    """Loop the reference over the grid (random order) until done or past the budget.

    At least ``min_contexts`` contexts (or the whole grid) are timed whatever the budget.
    """
    order = np.random.default_rng(seed).permutation(contexts.shape[0])
    done, values = [], []
    t0 = time.perf_counter()
    for i in order:
        values.append(ref.reference_entropy(attrs, dc, contexts[i], alpha=0.5, bound="lower"))
        done.append(i)
        if len(done) >= min_contexts and time.perf_counter() - t0 > budget_s:
            break
    elapsed = time.perf_counter() - t0
    n_done = len(done)
    return {
        "measured_s": elapsed,
        "n_timed": n_done,
        "extrapolated": n_done < contexts.shape[0],
        "total_s": elapsed * contexts.shape[0] / n_done,
        "indices": np.array(done),
        "values": np.array(values),
    }


def run_case(dc: int, dw: int, args) -> dict:
    est = fit_model(dc, dw, args.n_demos, seed=args.seed + 10 * dc + dw)
    d = dc + dw
    n_k = np.sort(est.degrees_of_freedom_ - d)[::-1]  # N_k (default dof prior = d)
    contexts64 = context_grid(dc)
    attrs = {name: np.asarray(getattr(est, name), dtype=np.float64) for name in ATTRS}
    if args.float32:
        model = predictive.conditional_model(to_float32(est.state_), est.config_, n_context=dc)
        contexts = contexts64.astype(np.float32)
    else:
        model = predictive.conditional_model(est.state_, est.config_, n_context=dc)
        contexts = contexts64
    compile_s, run_s, h = time_jax(model, contexts, args.repeats)
    row = {
        "n_context": dc,
        "n_weights": dw,
        "n_contexts": int(contexts.shape[0]),
        "n_demos": args.n_demos,
        "n_components": N_COMPONENTS,
        "component_counts": [round(float(v), 2) for v in n_k],
        "components_used": int(np.sum(n_k >= 1.0)),
        "jax_compile_s": compile_s,
        "jax_run_s": run_s,
        "jax_finite": bool(np.all(np.isfinite(h))),
        "entropy_range": [float(np.min(h)), float(np.max(h))],
    }
    if not args.no_reference:
        r = time_reference(attrs, dc, contexts64, args.ref_budget, args.ref_min, args.seed)
        diff = np.abs(h[r["indices"]] - r["values"]) / np.maximum(1.0, np.abs(r["values"]))
        row.update(
            reference_s=r["total_s"],
            reference_measured_s=r["measured_s"],
            reference_n_timed=r["n_timed"],
            reference_extrapolated=r["extrapolated"],
            speedup=r["total_s"] / run_s,
            max_rel_diff=float(np.max(diff)),
            argmax_agrees=(
                bool(np.argmax(h[r["indices"]]) == np.argmax(r["values"]))
                if r["n_timed"] > 1
                else None
            ),
        )
    return row


def fmt_s(s: float) -> str:
    return f"{s * 1e3:.2f} ms" if s < 1.0 else f"{s:.2f} s"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--float32", action="store_true", help="JAX in float32 (default f64)")
    parser.add_argument("--no-reference", action="store_true", help="time only JAX")
    parser.add_argument("--repeats", type=int, default=5, help="timed JAX runs (median)")
    parser.add_argument(
        "--ref-budget",
        type=float,
        default=60.0,
        help="seconds per case for the reference loop; beyond, time a subset and extrapolate",
    )
    parser.add_argument(
        "--ref-min", type=int, default=10, help="contexts the reference times at least"
    )
    parser.add_argument("--weights", type=int, nargs="+", default=[20, 120], help="D_w values")
    parser.add_argument("--contexts", type=int, nargs="+", default=[1, 2, 3], help="D_c values")
    parser.add_argument("--n-demos", type=int, default=40, help="demonstrations per fit")
    parser.add_argument(
        "--blas-threads", type=int, default=1, help="OpenBLAS threads (0: library default)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=str, default=None, help="write results to this file")
    args = parser.parse_args(argv)
    if any(dc not in GRID_POINTS for dc in args.contexts):
        parser.error("--contexts must be among 1, 2, 3")

    if args.blas_threads > 0:
        limits = threadpool_limits(args.blas_threads, user_api="blas")
    else:
        limits = contextlib.nullcontext()
    with limits:
        return _run(args)


def _run(args) -> int:
    blas = ", ".join(
        f"{i['internal_api']} x{i['num_threads']}"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )
    dtype = "float32" if args.float32 else "float64"
    meta = {
        "blas_threads": blas,
        "device": device_name(),
        "versions": provenance.versions(),
        "dtype_jax": dtype,
        "dtype_reference": "float64",
        "repeats": args.repeats,
        "ref_budget_s": args.ref_budget,
        "ref_min_contexts": args.ref_min,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "call": "jax.jit(lambda m, c: entropy.epistemic_entropy(m, c)) (alpha 0.5, lower bound)",
    }
    print(
        f"device: {meta['device']}; JAX {meta['versions']['jax']}; JAX dtype {dtype}; "
        f"reference float64; BLAS threads: {blas}"
    )
    print(
        "cols: D_c D_w contexts | components used (N_k >= 1) | JAX compile | JAX run (median of "
        f"{args.repeats}) | reference loop | speed-up | max rel diff"
    )
    rows = []
    precision = contextlib.nullcontext() if args.float32 else jax.enable_x64(True)
    with precision:
        for dw in args.weights:
            for dc in args.contexts:
                row = run_case(dc, dw, args)
                rows.append(row)
                line = (
                    f"D_c={dc} D_w={dw:3d} B={row['n_contexts']:5d} | "
                    f"{row['components_used']}/{N_COMPONENTS} used | "
                    f"compile {fmt_s(row['jax_compile_s'])} | JAX {fmt_s(row['jax_run_s'])}"
                )
                if not args.no_reference:
                    ref_txt = fmt_s(row["reference_s"])
                    if row["reference_extrapolated"]:
                        ref_txt += (
                            f" (extrapolated from {row['reference_n_timed']} contexts timed in "
                            f"{row['reference_measured_s']:.1f} s)"
                        )
                    line += (
                        f" | reference {ref_txt} | x{row['speedup']:.0f}"
                        f" | diff {row['max_rel_diff']:.1e}"
                    )
                print(line, flush=True)
    if not args.no_reference and any(r["reference_extrapolated"] for r in rows):
        print(
            "note: 'extrapolated' = the reference loop was timed on a random subset of the grid "
            f"(budget {args.ref_budget:g} s per case) and scaled linearly to the whole grid."
        )
    if args.json:
        save_json(args.json, {"meta": meta, "cases": rows})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
