"""The timing benchmarks' reports, on tiny cases: each also records evidence that what it timed
is right (JAX against scikit-learn and the NumPy reference), and that evidence must hold."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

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


def test_profile_pours_reports_stage_shares_and_contact_peaks(tmp_path):
    """benchmarks/profile_pours.py on one database pour (10 control steps of `faster` physics):
    the stage shares of MuJoCo's step timer add up within the step (sub-stages within their
    stage) and cover most of it, every step is counted, the particles resting in the pitcher
    are in contact, and the report is written as JSON; an unknown preset stops before any
    work."""
    import json

    from benchmarks import profile_pours

    out = tmp_path / "profile.json"
    argv = ["--task", "1d", "--pours", "1", "--control-steps", "10", "--physics", "faster"]
    covered = []
    # the profile lasts tens of ms; the stages cover 0.98-0.99 of the step (also beside three
    # busy processes), but once in a loaded suite run 0.49: the best of three counts
    for _ in range(3):
        report = profile_pours.main([*argv, "--out", str(out)])
        assert json.loads(out.read_text()) == json.loads(json.dumps(report))
        row = report["physics"]["faster"]
        assert row["steps"] == 10 * 5  # 20 ms control steps of 4 ms
        shares = row["stage_share_of_step"]
        covered.append(sum(v for k, v in shares.items() if not k.startswith(" ")))
        assert covered[-1] <= 1.0 + 1e-9, shares
        subs = ("  kinematics", "  inertia", "  collision", "  constraint assembly", "  projection")
        assert sum(shares[k] for k in subs) <= shares["position"] + 1e-9
        assert (
            shares["    broad phase"] + shares["    narrow phase"] <= shares["  collision"] + 1e-9
        )
        assert 0 < row["ncon"]["mean"] <= row["ncon"]["max"] <= row["nefc"]["max"]
        assert sum(row["contacts_at_peak_by_geom_types"].values()) == row["ncon"]["max"]
        if covered[-1] > 0.8:
            break
    assert max(covered) > 0.8, covered
    with pytest.raises(SystemExit):
        profile_pours.main(["--physics", "fastest"])


def test_profile_pours_steps_the_midphase_it_is_told(monkeypatch):
    """--midphase: the profiled steps run with MuJoCo's midphase on; without it with it off,
    as PouringEnv steps the scene."""
    import mujoco

    from benchmarks import profile_pours

    seen = []
    real_step = mujoco.mj_step
    bit = mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    monkeypatch.setattr(
        mujoco, "mj_step", lambda m, d: (seen.append(m.opt.disableflags & bit), real_step(m, d))
    )
    argv = ["--task", "1d", "--pours", "1", "--control-steps", "2", "--physics", "faster"]
    for on in (False, True):
        seen.clear()
        report = profile_pours.main([*argv, *(["--midphase"] * on)])
        assert report["midphase"] is on and seen and set(seen) == {0 if on else bit}


def test_score_scales_of_the_shipped_density_run():
    """benchmarks/score_scales.py on the committed 1-D information-density run (two
    repetitions, N = 6): H_lower moves over the box by tens of nats, log p(c) by about one, the
    measurement RESULTS.md reports (median 78.9 and 1.3 nats over 20 repetitions)."""
    from benchmarks import score_scales
    from bpromp_jax import experiment

    results = experiment.load_results(
        Path(__file__).resolve().parents[1] / "benchmarks/results/al_1d_density/results.npz"
    )
    out = score_scales.score_scales(results, "ours_density", [6], repetitions=2)[6]
    assert 30.0 < out["entropy_range"] < 200.0
    assert 0.2 < out["log_density_range"] < 5.0
    with pytest.raises(SystemExit, match="no strategy 'gp'"):
        score_scales.score_scales(results, "gp", [6])


def test_auto_refit_fits_each_arm_repetition_and_count(x64):
    """benchmarks/auto_refit.py: the chosen beta_0 of repetition r at n demonstrations is that
    of ``acquisition.fit_model`` with ``"auto"`` on the arm's first n rows (padding past n
    ignored); an arm the run lacks is named."""
    import jax
    import jax.numpy as jnp

    from benchmarks import auto_refit
    from bpromp_jax import acquisition, bgmm
    from bpromp_jax.bayesian_promp import paper_covariance_prior
    from tests.helpers import blobs

    X = np.stack([blobs(5, 4, 2, seed=s, spread=20.0).reshape(1, 5, 4) for s in (0, 1)])
    X = np.repeat(X, 2, axis=1)  # (2 arms, 2 repetitions, 5 rows, 1 + 3)
    X[1, 1, 3:] = 1e6  # rows a fit at n <= 3 must not see
    results = {"strategies": np.array(["a", "b"]), "X": X, "test_contexts": np.zeros((3, 1))}
    got = auto_refit.chosen_priors(results, "b")
    assert got.shape == (2, 4) and set(np.unique(got)) <= set(bgmm.MEAN_PRECISION_GRID)
    config = acquisition.AcquisitionConfig(n_context=1, mean_precision_prior="auto")
    prior = jnp.asarray(paper_covariance_prior(1, 3))
    fit_model = jax.jit(acquisition.fit_model, static_argnames="config")  # the plain fit
    for r, n in ((0, 2), (1, 3), (1, 5)):
        x = jnp.asarray(X[1, r])
        fit = fit_model(jax.random.key(r), x, jnp.asarray(n), prior, config=config)[1]
        assert got[r, n - 2] == float(fit.mean_precision_prior), (r, n)
    with pytest.raises(ValueError, match=r"arm 'c' is not in the run"):
        auto_refit.chosen_priors(results, "c")
