"""Simulation throughput of the pouring scene: MJX batches vs MuJoCo C, one JSON report.

Measures environment steps per second (physics steps of 2 ms, summed over the batch) and
complete pours per second (a pour = ``envs.pouring.DURATION`` s = 3000 physics steps) for

* MuJoCo C, one thread (``mj_step`` loop);
* ``mujoco.rollout`` with all threads (a batch of ``--cpu-batch`` environments);
* MJX, ``jax.jit(jax.vmap(episode))`` at each ``--batch-sizes`` (compile time reported
  apart, timing over ``--repeats`` runs after a warm-up run);
* with ``--hybrid-batch B``: ``PouringEnv(backend="hybrid")`` on a batch of B, the last
  ``--cpu-share`` of it on MuJoCo C threads while MJX pours the rest, timed together and
  each part alone (the overlap: sum of the parts / together; 2 = perfect).

Every environment pours the same scripted tilt (0 -> ``--tilt`` deg over the episode)
from a pitcher with ``--fill`` of ``--n-particles``. Runs offline (nothing downloaded).

Examples::

    python benchmarks/bench_sim.py --batch-sizes 1,32,256,1024,4096 --out results/sim.json
    python benchmarks/bench_sim.py --impl warp --solver CG   # .[warp]: GPU, else CPU
    python benchmarks/bench_sim.py --tiny                    # CPU smoke test
    python benchmarks/bench_sim.py --hybrid-batch 720 --batch-sizes 360   # GPU host
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.physics import WARP_BROADPHASES, WARP_GRAPH_MODES, PhysicsConfig


def _args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", default=None, help="default 1,32,256,1024,4096")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated s per episode")
    ap.add_argument("--n-particles", type=int, default=100)
    ap.add_argument("--fill", type=float, default=1.0)
    ap.add_argument("--tilt", type=float, default=100.0, help="final tilt (deg)")
    ap.add_argument("--impl", default=None, help="mjx.put_model impl: jax | warp")
    ap.add_argument("--solver", default="Newton")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--ls-iterations", type=int, default=10)
    ap.add_argument("--timestep", type=float, default=0.002, help="physics step (s)")
    ap.add_argument("--max-contact-points", type=int, default=None)
    ap.add_argument("--max-geom-pairs", type=int, default=None)
    ap.add_argument(
        "--flag",
        action="append",
        default=[],
        metavar="NAME=enable|disable",
        help="a MuJoCo <flag> setting (PhysicsConfig.mujoco_flags), e.g. sleep=enable; repeatable",
    )
    ap.add_argument(
        "--support-condim",
        type=int,
        default=3,
        choices=[1, 3],
        help="contact dimensionality of the table and the floor (1: frictionless)",
    )
    ap.add_argument("--cpu-steps", type=int, default=1000, help="steps of the C baselines")
    ap.add_argument("--cpu-batch", type=int, default=None, help="default: 4 x threads")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--skip-mjx", action="store_true")
    ap.add_argument("--hybrid-batch", type=int, default=None, help="also time backend=hybrid")
    ap.add_argument("--cpu-share", type=float, default=0.5, help="hybrid: MuJoCo C's share")
    ap.add_argument(
        "--graph-mode",
        default=None,
        choices=[m for m in WARP_GRAPH_MODES if m],
        help="--impl warp: MuJoCo Warp's CUDA graph capture (default: MJX's)",
    )
    ap.add_argument(
        "--broadphase",
        default=None,
        choices=[m for m in WARP_BROADPHASES if m],
        help="--impl warp: MuJoCo Warp's broad phase (default: its own choice, NXN here)",
    )
    ap.add_argument(
        "--freeze-parked",
        action="store_true",
        help="MuJoCo C baselines: the parked particles collide with nothing and float "
        "(PhysicsConfig.freeze_parked); needs --skip-mjx",
    )
    ap.add_argument("--tiny", action="store_true", help="small CPU smoke configuration")
    ap.add_argument("--out", default=None, help="JSON file (default: stdout only)")
    a = ap.parse_args(argv)
    if any("=" not in f for f in a.flag):
        ap.error(f"--flag expects NAME=enable|disable, got {a.flag}")
    a.flag = [tuple(f.split("=", 1)) for f in a.flag]
    if a.freeze_parked and (not a.skip_mjx or a.hybrid_batch):
        ap.error(
            "--freeze-parked is a MuJoCo C setting (MJX steps one model): "
            "add --skip-mjx, drop --hybrid-batch"
        )
    try:
        PhysicsConfig(mujoco_flags=a.flag)  # names and values checked before any work
    except ValueError as e:
        ap.error(f"--flag: {e}")
    if a.tiny:
        a.batch_sizes = a.batch_sizes or "1,2"
        a.duration, a.n_particles, a.cpu_steps, a.repeats = 0.04, 6, 100, 1
    a.batch_sizes = a.batch_sizes or "1,32,256,1024,4096"
    return a


def _env(a, backend, **extra):
    from envs.pouring import PouringEnv

    kw = dict(
        solver=a.solver,
        iterations=a.iterations,
        ls_iterations=a.ls_iterations,
        timestep=a.timestep,
        support_condim=a.support_condim,
        mujoco_flags=tuple(a.flag),
        freeze_parked=a.freeze_parked,
    )
    if a.max_contact_points is not None:
        kw["max_contact_points"] = a.max_contact_points
    if a.max_geom_pairs is not None:
        kw["max_geom_pairs"] = a.max_geom_pairs
    if a.graph_mode is not None:
        kw["warp_graph_mode"] = a.graph_mode
    if a.broadphase is not None:
        kw["warp_broadphase"] = a.broadphase
    return PouringEnv(
        "1d", backend, n_particles=a.n_particles, duration=a.duration, impl=a.impl, **kw, **extra
    )


def _commands(env, a, batch):
    """(contexts (batch, 1), trajectories (batch, T, 1)): the scripted tilt of every pour."""
    t = (np.arange(env.n_steps) + 1) / env.n_steps
    th = np.deg2rad(a.tilt) * t
    return np.full((batch, 1), a.fill), np.tile(th[None, :, None], (batch, 1, 1))


def _inputs(env, a, batch):
    return env.prepare(*_commands(env, a, batch))  # contexts, n_active, h, q_init, targets, qpos0


def bench_cpu(a) -> dict:
    import mujoco
    from mujoco import rollout

    from envs import mujoco_c

    env = _env(a, "cpu")
    nthread = os.cpu_count() or 1
    _, n_active, h, q_init, targets, qpos0 = _inputs(env, a, 1)
    # controls for cpu_steps physics steps (the episode's schedule, repeated if shorter)
    ctrl = mujoco_c.pour_schedule(env.spec, q_init, targets, None)[0][0]
    ctrl = np.resize(ctrl, (a.cpu_steps, ctrl.shape[1]))
    m = env.model_for(float(h[0]), int(n_active[0]))  # the model MuJoCo C steps
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0[0]
    d.ctrl[:] = q_init[0]
    mujoco.mj_forward(m, d)
    t0 = time.perf_counter()
    for i in range(a.cpu_steps):
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, d)
    single = a.cpu_steps / (time.perf_counter() - t0)

    batch = a.cpu_batch or 4 * nthread
    state = mujoco_c.initial_state(env.spec, qpos0, q_init, h)
    state = np.repeat(state, batch, axis=0)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with rollout.Rollout(nthread=nthread) as r:
        r.rollout(m, datas, state, ctrl[None, :10], nstep=10)  # warm-up (threads)
        t0 = time.perf_counter()
        r.rollout(m, datas, state, ctrl[None], nstep=a.cpu_steps)
        dt = time.perf_counter() - t0
    threaded = batch * a.cpu_steps / dt
    return {
        "mujoco_c_single_thread": {"steps_per_s": single},
        "mujoco_rollout_threads": {
            "threads": nthread,
            "batch": batch,
            "steps_per_s": threaded,
        },
    }


def bench_mjx(a) -> list[dict]:
    import jax

    from envs.mjx_engine import check_warp_overflow

    env = _env(a, "mjx")
    steps = env.n_steps * env.n_substeps
    out = []
    for batch in [int(b) for b in a.batch_sizes.split(",") if b]:
        fn = env.mjx.episode_fn(record=False, batch=batch)  # Warp: one program per batch size
        _, n_active, h, q_init, targets, qpos0 = _inputs(env, a, batch)
        args = env.mjx.device_inputs(n_active, h, q_init, targets, qpos0)
        t0 = time.perf_counter()
        compiled = fn.lower(*args).compile()
        t_compile = time.perf_counter() - t0
        jax.block_until_ready(compiled(*args))  # warm-up
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            counts, _, overflow = compiled(*args)
            jax.block_until_ready(counts)
            times.append(time.perf_counter() - t0)
        check_warp_overflow(overflow)  # no throughput of pours that lost contacts
        best = min(times)
        out.append(
            {
                "batch": batch,
                "compile_s": t_compile,
                "run_s": best,
                "steps_per_s": batch * steps / best,
                "counts_env0": [int(v) for v in np.asarray(counts)[0]],
            }
        )
        print(f"mjx batch {batch}: {batch * steps / best:.3g} steps/s", file=sys.stderr)
    return out


def bench_hybrid(a) -> dict:
    """One hybrid batch (IK included, as in an evaluation): together and each part alone."""
    env = _env(a, "hybrid", cpu_share=a.cpu_share)
    b = a.hybrid_batch
    c, x = _commands(env, a, b)
    on_cpu = env.cpu_mask(b)
    runs = {
        "hybrid": lambda: env.rollout(c, x, on_cpu=on_cpu),
        "mjx_part_alone": lambda: env.rollout(c[~on_cpu], x[~on_cpu], on_cpu=on_cpu[~on_cpu]),
        "cpu_part_alone": lambda: env.rollout(c[on_cpu], x[on_cpu], on_cpu=on_cpu[on_cpu]),
    }
    best = {}
    for name, fn in runs.items():
        fn()  # compile (IK for this batch; the MJX part has the same batch alone) and warm up
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        best[name] = min(times)
    steps = env.n_steps * env.n_substeps
    out = {"batch": b, "cpu_share": a.cpu_share, "n_cpu": int(on_cpu.sum())}
    out.update({f"{k}_s": v for k, v in best.items()})
    out["steps_per_s"] = b * steps / best["hybrid"]
    out["overlap"] = (best["mjx_part_alone"] + best["cpu_part_alone"]) / best["hybrid"]
    print(f"hybrid batch {b}: {out['steps_per_s']:.3g} steps/s", file=sys.stderr)
    return out


def main(argv=None) -> dict:
    a = _args(argv)
    from benchmarks import provenance
    from envs.pouring import DURATION

    env = _env(a, "cpu")
    pour_steps = round(DURATION / float(env.model.opt.timestep))
    report = {
        "settings": {k: v for k, v in vars(a).items() if k != "out"},
        "physics": {
            "timestep": float(env.model.opt.timestep),
            "substeps_per_control": env.n_substeps,
            "episode_physics_steps": env.n_steps * env.n_substeps,
            "pour_physics_steps": pour_steps,
            "n_active": int(env.n_active(np.array([[a.fill]]))[0]),
            "nq": env.nq,
        },
        "versions": provenance.versions(),
        "device": provenance.device(),
    }
    report.update(bench_cpu(a))
    if not a.skip_mjx:
        report["mjx"] = bench_mjx(a)
    if a.hybrid_batch:
        report["hybrid"] = bench_hybrid(a)
    single = ("mujoco_c_single_thread", "mujoco_rollout_threads", "hybrid")
    for entry in [report[k] for k in single if k in report] + report.get("mjx", []):
        entry["pours_per_s"] = entry["steps_per_s"] / pour_steps
    base = report["mujoco_c_single_thread"]["steps_per_s"]
    for entry in report.get("mjx", []):
        entry["speedup_vs_c_single"] = entry["steps_per_s"] / base
    provenance.emit(report, a.out)
    return report


if __name__ == "__main__":
    main()
