"""Demonstration databases of the pouring task (paper Sec. V-A1/2), shipped as ``.npz``.

* ``"1d"``: 100 contexts ``0.05 + 0.95 k / 99`` (k = 0..99), one demonstration each.
* ``"2d"``: the 20 x 20 grid ``linspace(0.05, 1, 20)^2`` (pitcher_fill major), 400 demos.
  (The paper writes the 2-D grid with ``/99``, a typo for a 20-point grid.)

``load(task)`` returns ``(contexts (N, D_c), trajectories (N, T, D))`` from
``envs/data/pouring_{task}.npz``. ``generate(task, seed)`` re-creates a database with the
scripted demonstrator (MuJoCo C, ``mujoco.rollout`` threads, batches with a tqdm bar).
Each demonstration i uses the seed ``seed`` and its batch's index; batches are fixed
(``BATCH``) so that any entry can be regenerated alone (``generate(..., indices=...)``).

File format (``FORMAT_VERSION`` 1): arrays ``contexts``, ``trajectories`` (float64),
``in_mug``, ``in_pitcher``, ``spilled``, ``desired`` (int) and ``metadata`` (a JSON
string: format version, task, seed, scene sha256 = sha256 of the MJCF string, settings).
Writes are atomic (temporary file + ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from bpromp_jax import io

if TYPE_CHECKING:
    from envs.pouring import PouringEnv

FORMAT_VERSION = 1
DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_SEED = 0
#: demonstrations simulated together; entry i belongs to batch i // BATCH.
BATCH = 4
#: the MuJoCo release the shipped databases were recorded with (pinned in pyproject.toml):
#: pours are chaotic, and MuJoCo 4.1.0 already replays a database pour ~1 ball differently.
RECORDED_WITH_MUJOCO = "4.0.1"


def database_contexts(task: str) -> np.ndarray:
    """(N, D_c) contexts of the shipped databases."""
    if task == "1d":
        return (0.05 + 0.95 * np.arange(100) / 99)[:, None]
    if task == "2d":
        g = np.linspace(0.05, 1.0, 20)
        a, b = np.meshgrid(g, g, indexing="ij")
        return np.stack([a.ravel(), b.ravel()], axis=1)
    raise ValueError(f"databases exist for tasks '1d' and '2d', got {task!r}")


def scene_hash(env: PouringEnv) -> str:
    """sha256 of the environment's MJCF string."""
    return hashlib.sha256(env.xml.encode()).hexdigest()


def path_for(task: str, data_dir: Path | str | None = None) -> Path:
    """``pouring_{task}.npz`` in ``data_dir`` (default: the shipped ``envs/data``)."""
    return Path(data_dir or DATA_DIR) / f"pouring_{task}.npz"


def _env(task: str):
    from envs.pouring import PouringEnv

    return PouringEnv(task, "cpu")


def metadata(task: str, seed: int, env: PouringEnv | None = None) -> dict:
    """The metadata a database of ``task`` generated with ``seed`` carries."""
    env = env or _env(task)
    return {
        "format_version": FORMAT_VERSION,
        "task": task,
        "seed": int(seed),
        "batch": BATCH,
        "scene_sha256": scene_hash(env),
        "settings": {
            "n_particles": env.n_particles,
            "mug_capacity": env.mug_capacity,
            "control_dt": env.control_dt,
            "duration": env.duration,
            "n_steps": env.n_steps,
            "timestep": float(env.model.opt.timestep),
            "particle_damping": env.physics.particle_damping,
            "ik_iterations": env.ik_iterations,
            "demonstrator": "envs.demonstrator.demonstrate",
        },
    }


def generate(
    task: str,
    seed: int = DEFAULT_SEED,
    *,
    indices: ArrayLike | None = None,
    progress: bool = True,
) -> dict:
    """Generate the database (or only its entries ``indices``) with the demonstrator.

    Returns a dict with ``contexts`` (N, D_c), ``trajectories`` (N, T, D), the final counts
    (N,) and ``metadata``.
    """
    from tqdm.auto import tqdm

    from envs.demonstrator import demonstrate

    env = _env(task)
    contexts = database_contexts(task)
    idx = np.arange(len(contexts)) if indices is None else np.asarray(indices, dtype=int)
    out = {k: [] for k in ("trajectories", "in_mug", "in_pitcher", "spilled", "desired")}
    batches = sorted(set((idx // BATCH).tolist()))
    for k in tqdm(batches, desc=f"pouring {task} demos", disable=not progress):
        members = np.arange(k * BATCH, min((k + 1) * BATCH, len(contexts)))
        # the whole batch is simulated (same seeds whatever subset is asked for)
        res = demonstrate(env, contexts[members], seed=seed * 1_000_003 + k)
        keep = np.isin(members, idx)
        out["trajectories"].append(res.trajectories[keep])
        for name in ("in_mug", "in_pitcher", "spilled", "desired"):
            out[name].append(getattr(res, name)[keep])
    # batches ascend and so do their members: the concatenation is sorted by index
    data = {k: np.concatenate(v) for k, v in out.items()}
    data["contexts"] = contexts[np.sort(idx)]
    data["indices"] = np.sort(idx)
    data["metadata"] = metadata(task, seed, env)
    return data


def save(data: dict, path: Path | str) -> None:
    """Write ``data`` (from ``generate``) atomically to ``path``."""
    arrays = {k: v for k, v in data.items() if k != "metadata"}
    io.save_npz(path, {**arrays, "metadata": json.dumps(data["metadata"], sort_keys=True)})


def load_file(path: Path | str) -> dict:
    """Every array of a database file, ``metadata`` parsed from JSON."""
    with np.load(path, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    data["metadata"] = json.loads(str(data["metadata"]))
    if data["metadata"].get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported format version {data['metadata']}")
    return data


def check_mujoco_version() -> bool:
    """Warn (UserWarning) unless MuJoCo is the release the databases were recorded with;
    returns whether it is."""
    import mujoco

    if mujoco.__version__ == RECORDED_WITH_MUJOCO:
        return True
    warnings.warn(
        f"MuJoCo {mujoco.__version__} is not the release the shipped pouring databases were "
        f"recorded with ({RECORDED_WITH_MUJOCO}): replayed demonstrations will not reproduce "
        "their ball counts exactly (pours are chaotic; a ball or so). Install "
        f"mujoco=={RECORDED_WITH_MUJOCO} (as pyproject.toml pins it) to compare with "
        "benchmarks/RESULTS.md.",
        stacklevel=2,
    )
    return False


def load(task: str, data_dir: Path | str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(contexts (N, D_c), trajectories (N, T, D)) of the shipped database of ``task``.

    Warns when MuJoCo is not the release the databases were recorded with
    (:func:`check_mujoco_version`)."""
    if task not in ("1d", "2d"):
        raise ValueError(f"databases exist for tasks '1d' and '2d', got {task!r}")
    data = load_file(path_for(task, data_dir))
    check_mujoco_version()
    return data["contexts"], data["trajectories"]


def evenly_spaced_entries(data: dict, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` evenly spaced entries of a loaded database (all, if it holds fewer): their indices
    (n,), contexts (n, D_c) and recorded trajectories (n, T, D)."""
    total = len(data["contexts"])
    idx = np.unique(np.linspace(0, total - 1, min(n, total)).round().astype(int))
    return idx, data["contexts"][idx], data["trajectories"][idx]


def main(argv: list[str] | None = None) -> None:
    """``python -m envs.datasets 1d 2d``: generate and write the databases."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tasks", nargs="+", choices=("1d", "2d"))
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", default=str(DATA_DIR))
    args = ap.parse_args(argv)
    for task in args.tasks:
        data = generate(task, args.seed)
        save(data, path_for(task, args.out))
        err = np.abs(data["in_mug"] - data["desired"])
        print(f"{task}: {len(err)} demos, mean |in_mug - desired| = {err.mean():.2f}")


if __name__ == "__main__":
    main()
