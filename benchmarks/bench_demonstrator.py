"""Batched demonstrations: the JAX demonstrator over MJX against the MuJoCo C one, one JSON.

Demonstrates ``--batch`` contexts of a task in one jitted call
(``envs.batched_demonstrator.demonstrate_mjx``: the policy in ``lax.scan`` over MJX) and
reports the compile time, the time of a call after it and demonstrations per second; then
``--compare`` of those contexts, evenly spread over the batch, with the MuJoCo C
demonstrator (``envs.demonstrator``, the same seeded variability), with the host's time per
demonstration, and per context both final mug counts, their difference and each
demonstrator's own cost |in_mug - desired|.

The contexts are ``--batch`` evenly spread contexts of the task's database grid
(``envs.datasets``: 100 in 1-D, 20 x 20 in 2-D), or the grid repeated to ``--batch``.

Examples::

    python benchmarks/bench_demonstrator.py --task 2d --batch 400 --compare 24 --out demo.json
    python benchmarks/bench_demonstrator.py --impl warp --task 2d --batch 400   # .[warp]
    python benchmarks/bench_demonstrator.py --tiny                  # CPU smoke configuration
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.physics import PRESETS


def _args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="2d", choices=["1d", "2d"])
    ap.add_argument("--batch", type=int, default=400, help="contexts demonstrated in one call")
    ap.add_argument("--compare", type=int, default=24, help="of them also in MuJoCo C (0: none)")
    ap.add_argument("--physics", default="faster", choices=sorted(PRESETS))
    ap.add_argument("--impl", default="jax", choices=["jax", "warp"])
    ap.add_argument("--repeats", type=int, default=2, help="timed calls after the first (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-particles", type=int, default=100)
    ap.add_argument("--duration", type=float, default=None, help="s (default: the task's 6 s)")
    ap.add_argument("--tiny", action="store_true", help="small CPU smoke configuration")
    ap.add_argument("--out", default=None, help="JSON file (default: stdout only)")
    a = ap.parse_args(argv)
    if a.batch < 1 or a.compare < 0 or a.repeats < 0:
        ap.error("--batch must be >= 1, --compare and --repeats >= 0")
    if a.tiny:
        a.batch, a.compare, a.repeats, a.n_particles, a.duration = 2, 2, 1, 6, 0.1
    a.compare = min(a.compare, a.batch)
    return a


def contexts(task: str, batch: int) -> np.ndarray:
    """(batch, D_c): ``batch`` evenly spread contexts of the task's database grid, or the grid
    repeated to ``batch``."""
    from envs.datasets import database_contexts

    grid = database_contexts(task)
    if batch <= len(grid):
        return grid[np.linspace(0, len(grid) - 1, batch).round().astype(int)]
    return np.resize(grid, (batch, grid.shape[1]))


def main(argv=None) -> dict:
    a = _args(argv)
    from benchmarks import provenance
    from envs.demonstrator import demonstrate
    from envs.pouring import DURATION, PouringEnv

    kw = dict(physics=a.physics, n_particles=a.n_particles, duration=a.duration or DURATION)
    if a.tiny:
        kw["mug_capacity"] = 3
    env = PouringEnv(a.task, "mjx", impl=a.impl, **kw)
    c = contexts(a.task, a.batch)
    t0 = time.perf_counter()
    got = demonstrate(env, c, seed=a.seed)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        demonstrate(env, c, seed=a.seed)
        times.append(time.perf_counter() - t0)
    call_s = float(np.median(times)) if times else None
    steps = a.batch * env.n_steps * env.n_substeps
    report = {
        "settings": {k: v for k, v in vars(a).items() if k != "out"},
        "versions": provenance.versions(),
        "device": provenance.device(),
        "mjx": {
            "batch": a.batch,
            "first_call_s": first_s,
            "call_s": call_s,
            "call_s_all": times,
            "demonstrations_per_s": a.batch / call_s if call_s else None,
            "env_steps_per_s": steps / call_s if call_s else None,
            "cost_mean": float(np.abs(got.in_mug - got.desired).mean()),
        },
    }
    if a.compare:
        cpu_env = PouringEnv(a.task, "cpu", **kw)
        idx = np.unique(np.linspace(0, a.batch - 1, a.compare).round().astype(int))
        t0 = time.perf_counter()
        ref = demonstrate(cpu_env, c[idx], params=_subset(got.params, idx))
        cpu_s = time.perf_counter() - t0
        n = len(idx)
        diff = got.in_mug[idx] - ref.in_mug
        report["mujoco_c"] = {
            "batch": n,
            "call_s": cpu_s,
            "demonstrations_per_s": n / cpu_s,
            "cost_mean": float(np.abs(ref.in_mug - ref.desired).mean()),
        }
        report["comparison"] = {
            "contexts": c[idx].tolist(),
            "desired": ref.desired.tolist(),
            "in_mug_mjx": got.in_mug[idx].tolist(),
            "in_mug_c": ref.in_mug.tolist(),
            "mean_abs_count_difference": float(np.abs(diff).mean()),
            "max_abs_count_difference": int(np.abs(diff).max()),
            "phase_agreement": float((got.phase[idx] == ref.phase).mean()),
        }
    provenance.emit(report, a.out)
    return report


def _subset(params, idx):
    """The parameter sets ``idx`` of a DemoParams."""
    from dataclasses import fields, replace

    return replace(params, **{f.name: getattr(params, f.name)[idx] for f in fields(params)})


if __name__ == "__main__":
    main()
