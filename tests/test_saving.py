"""BayesianProMP.save / load: the loaded model is the saved one (no refit, same precision, the
same predictions, entropies and requests); other files are refused clearly; no pickle."""

import json

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from bpromp_jax import BayesianGaussianMixture, BayesianProMP, io, saving


def _demos(dtype, n=9):
    rng = np.random.default_rng(4)
    c = rng.uniform(0.1, 0.9, size=(n, 1))
    t = np.linspace(0.0, 1.0, 40)[None, :, None]
    tr = (1.0 + c[:, :, None]) * np.sin(np.pi * t) ** 2 + 0.02 * rng.normal(size=(n, 40, 1))
    return c.astype(dtype), tr.astype(dtype)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize(
    "options", [{}, {"mean_precision_prior": "auto", "prediction": "top_component"}]
)
def test_a_loaded_model_is_the_saved_one(tmp_path, monkeypatch, dtype, options):
    model = BayesianProMP(n_basis=6, context_bounds=[[0.0, 1.0]], random_state=2, **options)
    model.fit(*_demos(dtype))
    path = tmp_path / "model.npz"
    model.save(path)

    def no_fit(*args, **kwargs):
        raise AssertionError("load refitted")

    monkeypatch.setattr(BayesianGaussianMixture, "fit", no_fit)
    loaded = BayesianProMP.load(path)
    assert loaded.get_params() == model.get_params()
    assert loaded.model_.schur.dtype == model.model_.schur.dtype == dtype
    assert loaded.mean_precision_prior_ == model.mean_precision_prior_
    grid = np.linspace(0.0, 1.0, 13, dtype=dtype)[:, None]
    np.testing.assert_array_equal(loaded.epistemic_entropy(grid), model.epistemic_entropy(grid))
    a, b = loaded.predict_distribution(grid), model.predict_distribution(grid)
    for field in ("mean", "total_std", "aleatoric_std", "epistemic_std"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(loaded.next_context(grid=grid), model.next_context(grid=grid))
    np.testing.assert_array_equal(loaded.contexts_, model.contexts_)
    np.testing.assert_array_equal(
        loaded.mixture_.score_samples(np.c_[model.contexts_, model.weights_]),
        model.mixture_.score_samples(np.c_[model.contexts_, model.weights_]),
    )
    # every entry loads without pickle
    with np.load(path, allow_pickle=False) as f:
        assert {"contexts", "weights", "meta_json"} <= set(f.files)


def test_other_files_are_refused_clearly(tmp_path):
    model = BayesianProMP(n_basis=4, random_state=0).fit(*_demos(np.float64))
    path = tmp_path / "model.npz"
    model.save(path)
    arrays = io.load_npz(path)
    meta = json.loads(str(arrays.pop("meta_json")))
    io.save_npz(
        tmp_path / "v2.npz", {**arrays, "meta_json": json.dumps({**meta, "format_version": 1})}
    )
    with pytest.raises(ValueError, match="format version 1; this bpromp-jax reads version 2"):
        BayesianProMP.load(tmp_path / "v2.npz")
    io.save_npz(tmp_path / "other.npz", {"x": np.zeros(3)})
    with pytest.raises(ValueError, match="not a saved BayesianProMP"):
        BayesianProMP.load(tmp_path / "other.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not a saved BayesianProMP"):
        BayesianProMP.load(tmp_path / "text.npz")
    with pytest.raises(NotFittedError):
        BayesianProMP().save(tmp_path / "unfitted.npz")
    seeded = BayesianProMP(n_basis=4, random_state=np.random.RandomState(0))
    with pytest.raises(ValueError, match="random_state"):
        seeded.fit(*_demos(np.float64)).save(tmp_path / "rs.npz")
    assert saving.FORMAT_VERSION == 2
