"""Tests of the shipped demonstration databases (envs/datasets.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs import datasets as D
from envs.pouring import PouringEnv


@pytest.mark.parametrize("task, n", [("1d", 100), ("2d", 400)])
def test_load_shapes_and_contexts(task, n):
    contexts, traj = D.load(task)
    env = PouringEnv(task)
    assert contexts.shape == (n, env.context_dim)
    assert traj.shape == (n, env.n_steps, env.control_dim)
    np.testing.assert_allclose(contexts, D.database_contexts(task))
    assert np.isfinite(traj).all()
    env.check_contexts(contexts)  # inside the box
    data = D.load_file(D.path_for(task))
    np.testing.assert_array_equal(
        data["in_mug"] + data["in_pitcher"] + data["spilled"], env.n_active(contexts)
    )


def test_database_contexts():
    c1 = D.database_contexts("1d")
    assert c1[0, 0] == pytest.approx(0.05) and c1[-1, 0] == pytest.approx(1.0)
    c2 = D.database_contexts("2d")
    assert len(np.unique(c2[:, 0])) == 20 and len(np.unique(c2[:, 1])) == 20
    with pytest.raises(ValueError):
        D.database_contexts("3d")


def test_regenerating_entries_reproduces_shipped_file():
    shipped = D.load_file(D.path_for("1d"))
    meta = D.metadata("1d", shipped["metadata"]["seed"])
    assert meta == shipped["metadata"]  # same scene hash, settings, seed, format
    # one batch of D.BATCH demonstrations is simulated: the first, nearly empty pitchers
    # (fill 0.05-0.08), whose demonstrations are not chaotic. At high fill the closed-loop
    # demonstrator is: 3e-7 rad of noise on its IK (the float32 round-off, which differs
    # between CPUs) changed entries 97 and 98's tilt by 9 and 16 deg RMS (seed 1 instead of 0
    # changes entries 1 and 2 by 3.5 and 16) and left entries 1 and 2 bit for bit the same,
    # so this exact comparison holds on any CPU.
    idx = [1, 2]
    regen = D.generate("1d", shipped["metadata"]["seed"], indices=idx, progress=False)
    np.testing.assert_array_equal(regen["trajectories"], shipped["trajectories"][idx])
    np.testing.assert_array_equal(regen["in_mug"], shipped["in_mug"][idx])


def test_save_is_atomic_and_round_trips(tmp_path):
    data = {
        "contexts": np.zeros((2, 1)),
        "trajectories": np.ones((2, 3, 1)),
        "metadata": {"format_version": D.FORMAT_VERSION, "task": "1d"},
    }
    path = tmp_path / "x.npz"
    D.save(data, path)
    back = D.load_file(path)
    np.testing.assert_array_equal(back["trajectories"], data["trajectories"])
    assert back["metadata"] == data["metadata"]
    assert [p.name for p in tmp_path.iterdir()] == ["x.npz"]  # no temporary left


def test_mujoco_is_pinned_to_the_recording_release_and_others_warn(monkeypatch):
    import tomllib
    import warnings

    import mujoco

    root = Path(__file__).resolve().parents[1]
    deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]
    assert f"mujoco=={D.RECORDED_WITH_MUJOCO}" in deps
    assert mujoco.__version__ == D.RECORDED_WITH_MUJOCO  # the pinned install
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        D.load("1d")
    monkeypatch.setattr(mujoco, "__version__", "4.1.0")
    with pytest.warns(UserWarning, match=r"MuJoCo 4\.1\.0 is not .* recorded with \(4\.0\.1\)"):
        D.load("1d")
