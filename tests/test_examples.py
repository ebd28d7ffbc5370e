"""The examples run (small sizes) and show what they claim."""

from __future__ import annotations

import numpy as np

from examples import active_loop, fit_promp


def test_fit_promp_example_extrapolation_is_epistemic(tmp_path):
    out = fit_promp.main(tmp_path, n_demos=10, n_steps=40)
    assert (tmp_path / "fit_promp.png").stat().st_size > 0
    assert (tmp_path / "fit_promp.pdf").stat().st_size > 0
    # demonstrations only in [0, 0.5]: far outside, the epistemic std dominates
    assert out["0.90"]["epistemic"] > 3 * out["0.25"]["epistemic"]
    assert out["0.90"]["epistemic"] > out["0.90"]["aleatoric"]


def test_active_loop_example_lowers_the_entropy():
    out = active_loop.main(n_rounds=4, grid_size=6)
    h = out["mean_entropy"]
    assert len(h) == 4 and np.all(np.isfinite(h))
    assert h[-1] < h[0]
    assert all(np.isfinite(v) and v < 1.0 for v in out["errors"].values())


def test_density_of_interest_example_asks_where_the_user_density_is():
    from examples import density_of_interest

    out = density_of_interest.main(n_rounds=4)
    assert np.all((out["ours_density"] > 0.65) & (out["ours_density"] < 0.95)), out
    border = (out["ours"] < 0.1) | (out["ours"] > 0.9)
    assert border.sum() >= 2, out  # the paper's acquisition: the ends of the box
