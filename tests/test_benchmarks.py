"""The timing benchmarks' reports, on tiny cases: each also records evidence that what it timed
is right (JAX against scikit-learn and the NumPy reference), and that evidence must hold."""

from __future__ import annotations

import json

import numpy as np

from benchmarks import bench_acquisition, bench_bgmm, bench_entropy


def test_bench_bgmm_times_fits_that_reach_scikit_learns_lower_bound(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_bgmm, "CASES", [(20, 1, 20), (100, 2, 20)])
    out = tmp_path / "bgmm.json"
    bench_bgmm.main(["--iters", "3", "--repeats", "1", "--json", str(out)])
    report = json.loads(out.read_text())
    assert report["dtype"] == "float64" and report["device"]["platform"] == "cpu"
    assert [(r["n"], r["d"]) for r in report["rows"]] == [(20, 21), (100, 22)]
    for row in report["rows"]:
        # 20 fits of 3 VB iterations from the same responsibilities: equal arithmetic
        assert row["lower_bound_max_rel_diff"] < 1e-7
        assert row["jax_single_s"] > 0 and row["sklearn_batch20_s"] > 0


def test_bench_entropy_agrees_with_the_numpy_reference_loop(tmp_path):
    out = tmp_path / "entropy.json"
    argv = ["--weights", "4", "--contexts", "1", "2", "--repeats", "1", "--ref-min", "10"]
    assert bench_entropy.main([*argv, "--n-demos", "20", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["meta"]["dtype_jax"] == "float64"
    assert [c["n_context"] for c in report["cases"]] == [1, 2]
    for case in report["cases"]:
        assert case["jax_finite"] and case["reference_n_timed"] >= 10
        assert case["max_rel_diff"] < 1e-8  # an independent per-context loop (SciPy/NumPy)


def test_bench_acquisition_polishing_the_grid_never_loses_its_best_point(tmp_path):
    out = tmp_path / "acquisition.json"
    bench_acquisition.main(["--seeds", "1", "--tpe-evals", "3", "--json", str(out)])
    report = json.loads(out.read_text())
    assert [r["weight_dim"] for r in report["rows"]] == [20, 120]
    for row in report["rows"]:
        values = {k: row[k]["value"] for k in ("grid", "gradient", "grid+gradient")}
        assert np.all(np.isfinite(list(values.values())))
        assert values["grid+gradient"] >= values["grid"] - 1e-9
        assert row["grid"]["evaluations"] == 8000
