"""Cheaper physics for the evaluation pours: what each variant costs and how far it moves counts.

The active-learning runs spend nearly all their time pouring (a 6 s pour is 3,000 physics steps
of 2 ms). This replays recorded demonstrations of a shipped database (an evenly spaced subset)
under several solver / time-step variants of the same scene and reports, per variant, the wall
time (the fastest of ``--repeats`` interleaved replays) and env-steps/s, and how the final
ball counts differ from the reference physics the database was recorded with (``default``:
Newton, 20 iterations, 2 ms) — mean and max |in_mug - in_mug_ref| and
|spilled - spilled_ref|, and whether every ball is accounted for.

A variant is usable for the experiments' task cost if it moves counts by about as much as the
demonstrator's own tolerance (a few balls) while cutting the work per pour. Steps per pour scale
with 1 / time step on every backend; the per-step cost is measured here on MuJoCo C.

Examples::

    python benchmarks/physics_variants.py --task 1d --contexts 20 --out results/physics_1d.json
    python benchmarks/physics_variants.py --variants default,faster --backend mjx   # a GPU
    python benchmarks/physics_variants.py --contexts 24 --nthread 1 --repeats 3 \
        --variants faster,faster-tol1e-5,faster-tol1e-3      # the solver's early exit
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.pouring import PHYSICS_PRESETS

_ONE_ROLLOUT = {**PHYSICS_PRESETS["faster"], "one_rollout_per_pour": True}
_ONE_ROLLOUT_SLEEP = {**_ONE_ROLLOUT, "mujoco_flags": (("sleep", "enable"),)}
_MIDPHASE = (("midphase", "enable"),)

# name -> PouringEnv scene keyword arguments (envs.scene.build_scene_xml); the presets of
# benchmarks/active_learning.py --physics, and the other points of the study
VARIANTS = {
    **PHYSICS_PRESETS,
    # the reference physics, commands moved by 1e-5 rad: the chaos floor of the counts
    "default-perturbed": {"perturb": 1e-5},
    "newton-4ms": {"timestep": 0.004},
    "fast-5ms": {"solver": "CG", "iterations": 4, "ls_iterations": 4, "timestep": 0.005},
    # the solver's early exit: ``faster`` with a looser tolerance (the preset's is 1e-8)
    **{
        f"faster-tol{t:.0e}".replace("e-0", "e-"): {**PHYSICS_PRESETS["faster"], "tolerance": t}
        for t in (1e-6, 1e-5, 1e-4, 1e-3)
    },
    # one constraint problem for the whole scene instead of one per island of touching bodies
    "faster-no-island": {**PHYSICS_PRESETS["faster"], "mujoco_flags": (("island", "disable"),)},
    # frictionless table and floor: their contacts join MJX's capped condim-1 group
    "faster-condim1-support": {**PHYSICS_PRESETS["faster"], "support_condim": 1},
    # the parked particles taken out of the simulation (no contacts, gravity compensated)
    "faster-frozen-parked": {**PHYSICS_PRESETS["faster"], "freeze_parked": True},
    # a whole pour in one mujoco.rollout call (warm start carried across control periods)
    "faster-one-rollout": _ONE_ROLLOUT,
    # ... where MuJoCo's sleeping can engage (bodies at rest skipped; per-period stepping
    # refuses it, envs/SCENE.md)
    "faster-one-rollout-sleep": _ONE_ROLLOUT_SLEEP,
    # ... with a looser sleep tolerance (MuJoCo's default 1e-3): more bodies asleep, sooner
    **{
        f"faster-one-rollout-sleep-tol{t:.0e}".replace("e-0", "e-"): {
            **_ONE_ROLLOUT_SLEEP,
            "sleep_tolerance": t,
        }
        for t in (1e-2, 5e-2)
    },
    "faster-one-rollout-frozen-parked-sleep": {**_ONE_ROLLOUT_SLEEP, "freeze_parked": True},
    # MuJoCo's midphase on (PouringEnv turns it off): its bounding-volume trees between the
    # broad and the narrow phase (the containers are bodies of 17-20 boxes)
    "default-midphase": {"mujoco_flags": _MIDPHASE},
    "faster-midphase": {**PHYSICS_PRESETS["faster"], "mujoco_flags": _MIDPHASE},
    "faster-one-rollout-sleep-midphase": {
        **_ONE_ROLLOUT_SLEEP,
        "mujoco_flags": (*_ONE_ROLLOUT_SLEEP["mujoco_flags"], *_MIDPHASE),
    },
}


def _args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d"), default="1d")
    ap.add_argument("--contexts", type=int, default=20, help="database entries replayed")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated")
    ap.add_argument("--backend", choices=("cpu", "mjx"), default="cpu")
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="timed replays of every variant, in interleaved rounds (the fastest is reported)",
    )
    ap.add_argument("--nthread", type=int, default=None, help="MuJoCo C threads (default: all)")
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--out", default=None, help="JSON file (default: stdout only)")
    a = ap.parse_args(argv)
    a.variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    unknown = sorted(set(a.variants) - set(VARIANTS))
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {sorted(VARIANTS)}")
    # the reference every variant is compared with runs first
    a.variants = ["default"] + [v for v in dict.fromkeys(a.variants) if v != "default"]
    if a.contexts < 1 or a.repeats < 1 or (a.nthread is not None and a.nthread < 1):
        ap.error("--contexts, --repeats and --nthread must be >= 1")
    return a


def replay(task, backend, contexts, trajectories, kwargs, nthread=None):
    """A function that pours every trajectory once: () -> (counts, wall s); the physics
    steps summed over the batch; the time step; and whether MuJoCo C steps with its midphase.

    ``kwargs``: PouringEnv scene keywords, plus ``perturb`` (rad): Gaussian noise of that
    size added to the commands."""
    from envs.pouring import PouringEnv

    kwargs = dict(kwargs)
    perturb = kwargs.pop("perturb", 0.0)
    if perturb:
        noise = np.random.default_rng(0).standard_normal(trajectories.shape)
        trajectories = trajectories + perturb * noise
    env = PouringEnv(task, backend, nthread=nthread, **kwargs)
    env.rollout(contexts[:1], trajectories[:1])  # warm-up (MJX compiles; IK jits)

    def pour():
        t0 = time.perf_counter()
        res = env.rollout(contexts, trajectories)
        wall = time.perf_counter() - t0
        counts = {k: np.asarray(getattr(res, k)) for k in ("in_mug", "in_pitcher", "spilled")}
        counts["n_poured"] = np.asarray(res.n_poured)
        return counts, wall

    steps = len(contexts) * env.n_steps * env.n_substeps
    midphase = env.physics.midphase if backend == "cpu" else None  # MJX has none
    return pour, steps, float(env.model.opt.timestep), midphase


def main(argv=None) -> dict:
    a = _args(argv)
    from benchmarks import provenance
    from envs import datasets

    data = datasets.load_file(datasets.path_for(a.task, a.data_dir))
    n = len(data["contexts"])
    idx, contexts, trajectories = datasets.evenly_spaced_entries(data, a.contexts)
    print(f"{a.task}: replaying {len(idx)} of {n} demonstrations on {a.backend}")

    pours = {
        name: replay(a.task, a.backend, contexts, trajectories, VARIANTS[name], a.nthread)
        for name in a.variants
    }
    walls = {name: [] for name in a.variants}
    results, identical = {}, dict.fromkeys(a.variants, True)
    for _ in range(a.repeats):  # interleaved rounds: a slow spell of the host hits every variant
        for name, (pour, *_) in pours.items():
            counts, wall = pour()
            if name in results:
                same = all(np.array_equal(counts[k], results[name][k]) for k in counts)
                identical[name] &= same
            results[name] = counts
            walls[name].append(wall)
    rows, ref = [], results["default"]
    for name in a.variants:
        counts, (_, steps, dt, midphase), wall = results[name], pours[name], min(walls[name])
        d_mug = np.abs(counts["in_mug"] - ref["in_mug"])
        d_spill = np.abs(counts["spilled"] - ref["spilled"])
        total = counts["in_mug"] + counts["in_pitcher"] + counts["spilled"]
        row = {
            "variant": name,
            "settings": VARIANTS[name],
            "timestep": dt,
            "midphase": midphase,  # MuJoCo C's midphase on (PouringEnv turns it off); MJX: None
            "steps_per_pour": steps // len(idx),
            "wall_s": wall,
            "wall_s_all": walls[name],
            "replays_identical": identical[name],
            "env_steps_per_s": steps / wall,
            "pours_per_s": len(idx) / wall,
            "mean_abs_d_in_mug": float(d_mug.mean()),
            "max_abs_d_in_mug": int(d_mug.max()),
            "mean_abs_d_spilled": float(d_spill.mean()),
            "max_abs_d_spilled": int(d_spill.max()),
            "balls_conserved": bool(np.all(total == counts["n_poured"])),
            "mean_abs_d_in_mug_vs_database": float(
                np.abs(counts["in_mug"] - data["in_mug"][idx]).mean()
            ),
            "in_mug": counts["in_mug"].tolist(),
        }
        rows.append(row)
        print(
            f"{name:>11}: dt {dt * 1e3:.0f} ms, {wall:7.1f} s, {row['pours_per_s']:.3f} pours/s, "
            f"|d in_mug| mean {row['mean_abs_d_in_mug']:.2f} max {row['max_abs_d_in_mug']}, "
            f"|d spilled| mean {row['mean_abs_d_spilled']:.2f} max {row['max_abs_d_spilled']}, "
            f"conserved {row['balls_conserved']}"
        )
    report = {
        "task": a.task,
        "backend": a.backend,
        "database_indices": idx.tolist(),
        "host": platform.node(),
        "processor": platform.processor() or platform.machine(),
        "host_cpu": provenance.cpu(),
        "nthread": a.nthread,
        "repeats": a.repeats,
        "variants": rows,
    }
    if a.out:
        from bpromp_jax.io import save_json

        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        save_json(Path(a.out), report)
        print(f"wrote {a.out}")
    return report


if __name__ == "__main__":
    main()
