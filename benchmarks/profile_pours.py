"""Where a MuJoCo C pour's time goes: MuJoCo's stage timers and the peak contact and constraint
counts over replayed database pours.

Replays an evenly spaced subset of a shipped database's demonstrations, one pour at a time with
``mj_step`` on one thread (the same scene, initial state and servo schedule as
``PouringEnv(backend="cpu")``; ``mujoco.rollout``'s warm-start resets are not reproduced, so
counts may differ from the database by the chaos floor), and reports for each physics preset:

* the share of a step's time in each stage of ``mjData.timer`` (position: kinematics, collision
  broad / narrow phase, constraint assembly ``make``; velocity; actuation; the constraint
  solver; advance), and the wall time and env-steps/s of the plain stepping loop;
* the number of active contacts (``ncon``) and constraint rows (``nefc``) per step: mean, 99th
  percentile and peak over all pours, and the contacts at the peak by geom-type pair (what the
  contact buffers of MJX / MuJoCo Warp must hold per world).

Example::

    python benchmarks/profile_pours.py --task 1d --pours 24 \
        --out benchmarks/results/profile_1d_cpu.json
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs import mujoco_c
from envs.pouring import PHYSICS_PRESETS

#: (report name, mjtTimer name); shares are of mjTIMER_STEP
STAGES = (
    ("position", "mjTIMER_POSITION"),
    ("  kinematics", "mjTIMER_POS_KINEMATICS"),
    ("  inertia", "mjTIMER_POS_INERTIA"),
    ("  collision", "mjTIMER_POS_COLLISION"),
    ("    broad phase", "mjTIMER_COL_BROAD"),
    ("    narrow phase", "mjTIMER_COL_NARROW"),
    ("  constraint assembly", "mjTIMER_POS_MAKE"),
    ("  projection", "mjTIMER_POS_PROJECT"),
    ("velocity", "mjTIMER_VELOCITY"),
    ("actuation", "mjTIMER_ACTUATION"),
    ("constraint solver", "mjTIMER_CONSTRAINT"),
    ("advance", "mjTIMER_ADVANCE"),
)


def _args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d"), default="1d")
    ap.add_argument("--pours", type=int, default=24, help="database entries replayed")
    ap.add_argument("--physics", default="faster,default", help="comma-separated presets")
    ap.add_argument(
        "--control-steps", type=int, default=None, help="replay only this many control steps"
    )
    ap.add_argument(
        "--midphase",
        action="store_true",
        help="step with MuJoCo's midphase on (PouringEnv turns it off; envs/SCENE.md)",
    )
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--out", default=None, help="JSON file (default: stdout only)")
    a = ap.parse_args(argv)
    a.physics = [p.strip() for p in a.physics.split(",") if p.strip()]
    unknown = sorted(set(a.physics) - set(PHYSICS_PRESETS))
    if unknown or not a.physics:
        ap.error(f"unknown --physics {unknown or a.physics}; known: {sorted(PHYSICS_PRESETS)}")
    if a.pours < 1:
        ap.error("--pours must be >= 1")
    if a.control_steps is not None and a.control_steps < 1:
        ap.error("--control-steps must be >= 1")
    return a


def _geom_type(model, g: int) -> str:
    import mujoco

    return mujoco.mjtGeom(int(model.geom_type[g])).name.removeprefix("mjGEOM_").lower()


def profile(env, contexts, trajectories, control_steps=None) -> dict:
    """Step every pour with ``mj_step``; the timer shares, loop speed and contact statistics."""
    import mujoco

    _, n_active, h, q_init, targets, qpos0 = env.prepare(contexts, trajectories)
    n_steps = env.n_steps if control_steps is None else min(control_steps, env.n_steps)
    timers = None
    ncon, nefc, in_mug = [], [], []
    peak, peak_pairs = -1, Counter()
    wall = 0.0
    for b in range(len(contexts)):
        m = env.model_for(h[b], n_active[b])  # the parked particles frozen if the physics says
        d = mujoco.MjData(m)
        d.qpos[:] = qpos0[b]
        d.ctrl[:] = q_init[b]
        q_prev = q_init[b : b + 1]
        t0 = time.perf_counter()
        for t in range(n_steps):
            schedule = mujoco_c.ctrl_schedule(env.spec, q_prev, targets[b : b + 1, t])[0]
            q_prev = targets[b : b + 1, t]
            for ctrl in schedule:
                d.ctrl[:] = ctrl
                mujoco.mj_step(m, d)
                ncon.append(d.ncon)
                nefc.append(d.nefc)
                if d.ncon > peak:
                    peak = d.ncon
                    geoms = d.contact.geom[: d.ncon]
                    peak_pairs = Counter(
                        "-".join(sorted((_geom_type(m, g1), _geom_type(m, g2)))) for g1, g2 in geoms
                    )
        wall += time.perf_counter() - t0
        durations = np.array([d.timer[i].duration for i in range(len(d.timer))])
        timers = durations if timers is None else timers + durations
        final = mujoco_c.counts(env.spec, d.qpos[None].copy(), h[b : b + 1], n_active[b : b + 1])
        in_mug.append(int(final[0, 0]))
    step_time = timers[mujoco.mjtTimer.mjTIMER_STEP]
    shares = {
        name: float(timers[getattr(mujoco.mjtTimer, key)] / step_time) for name, key in STAGES
    }
    ncon, nefc = np.asarray(ncon), np.asarray(nefc)
    steps = len(ncon)
    return {
        "timestep": float(env.model.opt.timestep),
        "steps": int(steps),
        "wall_s": wall,
        "env_steps_per_s": steps / wall,  # the Python loop included
        "mj_step_per_s": steps / step_time,  # MuJoCo's own step timer
        "stage_share_of_step": shares,
        "ncon": {
            "mean": float(ncon.mean()),
            "p99": float(np.percentile(ncon, 99)),
            "max": int(ncon.max()),
        },
        "nefc": {
            "mean": float(nefc.mean()),
            "p99": float(np.percentile(nefc, 99)),
            "max": int(nefc.max()),
        },
        "contacts_at_peak_by_geom_types": dict(peak_pairs.most_common()),
        "in_mug": in_mug,
    }


def main(argv=None) -> dict:
    a = _args(argv)
    from benchmarks import provenance
    from bpromp_jax import io
    from envs import datasets
    from envs.pouring import PouringEnv

    data = datasets.load_file(datasets.path_for(a.task, a.data_dir))
    idx, contexts, trajectories = datasets.evenly_spaced_entries(data, a.pours)
    report = {
        "task": a.task,
        "database_indices": idx.tolist(),
        "control_steps": a.control_steps,
        "host_cpu": provenance.cpu(),
        "versions": provenance.versions(),
        "midphase": a.midphase,
        "physics": {},
    }
    flags = (("midphase", "enable"),) if a.midphase else ()
    for name in a.physics:
        env = PouringEnv(a.task, "cpu", nthread=1, physics=name, mujoco_flags=flags)
        row = profile(env, contexts, trajectories, a.control_steps)
        if a.control_steps is None:  # whole pours: how far the plain loop is from the database
            d_mug = np.abs(np.asarray(row["in_mug"]) - data["in_mug"][idx])
            row["mean_abs_d_in_mug_vs_database"] = float(d_mug.mean())
        report["physics"][name] = row
        shares = ", ".join(
            f"{k.strip()} {v:.0%}"
            for k, v in row["stage_share_of_step"].items()
            if not k.startswith(" ")
        )
        print(
            f"{a.task} {name}: {row['mj_step_per_s']:,.0f} mj_step/s; {shares}; "
            f"ncon mean {row['ncon']['mean']:.0f} max {row['ncon']['max']}, "
            f"nefc max {row['nefc']['max']}"
        )
    if a.out:
        io.save_json(a.out, report)
    return report


if __name__ == "__main__":
    main()
